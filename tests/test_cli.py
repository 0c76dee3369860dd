"""The command lines: generate-fmu and codesign simulate, and the benchmark smoke run."""
import json
import subprocess
import sys

import fmpy

from conftest import DOUBLE_SLIDER, ROOT


def run(*args):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=ROOT)


def test_list_variants():
    proc = run("-m", "generator.cli", str(DOUBLE_SLIDER), "--list-variants")
    assert proc.returncode == 0
    assert [line.split()[0] for line in proc.stdout.splitlines()] == \
        ["lagrange-pd", "lagrange-generic", "multibody-pd", "multibody-generic",
         "multibody-minimal-pd"]


def test_help_teaches():
    proc = run("-m", "generator.cli", "--help")
    assert proc.returncode == 0 and "--sensitivities" in proc.stdout and "examples" in proc.stdout


def test_generate_fmu_prints_the_path(tmp_path):
    proc = run("-m", "generator.cli", "double_slider", "--variant", "lagrange-pd",
               "--sensitivities", "none", "--output-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    path = proc.stdout.strip()
    assert path.endswith("double_slider_lagrange_pd_nosens.fmu")
    md = fmpy.read_model_description(path)
    assert md.numberOfContinuousStates == 3


def test_codesign_simulate_writes_results(tmp_path):
    proc = run("-m", "optimizer.cli", "simulate", "double_slider", "--variant", "lagrange-pd",
               "--sensitivities", "L", "--output-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["final_values"]["J"] > 0
    assert (tmp_path / "trajectories.csv").read_text().startswith("time,")
    assert (tmp_path / "trajectories.png").stat().st_size > 10_000


def test_pipeline_benchmark_quick(tmp_path):
    proc = run("benchmarks/pipeline.py", "--quick", "--output-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((tmp_path / "results.json").read_text())["rows"]
    assert {r["sensitivities"] for r in rows} == {"none", "L", "all"}
    assert all(r["sim_runner_ms"] > 0 for r in rows)
