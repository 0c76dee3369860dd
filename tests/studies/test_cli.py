"""The command lines: generate-fmu and codesign simulate, and the benchmark smoke run."""
import csv
import json
import subprocess
import sys

import fmpy
import numpy as np
import pytest

from conftest import DOUBLE_SLIDER, ROOT
from codesign.optimizer import FMURunner
from codesign.optimizer.cli import SHOWN, trajectories_figure


def run(*args):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=ROOT)


def test_list_variants():
    proc = run("-m", "codesign.generator.cli", str(DOUBLE_SLIDER), "--list-variants")
    assert proc.returncode == 0
    assert [line.split()[0] for line in proc.stdout.splitlines()] == \
        ["lagrange-pd", "lagrange-generic", "multibody-pd", "multibody-generic",
         "multibody-minimal-pd"]


def test_help_teaches():
    proc = run("-m", "codesign.generator.cli", "--help")
    assert proc.returncode == 0 and "--sensitivities" in proc.stdout and "examples" in proc.stdout


def test_generate_fmu_prints_the_path(tmp_path):
    proc = run("-m", "codesign.generator.cli", "double_slider", "--variant", "lagrange-pd",
               "--sensitivities", "none", "--output-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    path = proc.stdout.strip()
    assert path.endswith("double_slider_lagrange_pd_nosens.fmu")
    md = fmpy.read_model_description(path)
    assert md.numberOfContinuousStates == 3


def read_csv(path):
    """trajectories.csv as a structured array, as the command had it."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    names, values = rows[0], np.array(rows[1:], dtype=float)
    return np.rec.fromarrays(values.T, dtype=[(n, float) for n in names])


def test_codesign_simulate_writes_results(tmp_path):
    proc = run("-m", "codesign.optimizer.cli", "simulate", "double_slider", "--variant", "lagrange-pd",
               "--sensitivities", "L", "--output-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["final_values"]["J"] > 0
    assert (tmp_path / "trajectories.csv").read_text().startswith("time,")
    assert (tmp_path / "trajectories.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the figure's content, drawn by the function that drew the PNG from the same data
    res = read_csv(tmp_path / "trajectories.csv")
    assert res["J"][-1] == pytest.approx(summary["final_values"]["J"], rel=1e-10)
    with FMURunner(summary["fmu"]) as runner:
        units = {n: v.unit for n, v in runner.variables.items()}
        states = [d.variable.derivative.name for d in runner.model_description.derivatives]
    fig = trajectories_figure(res, units, states, "double slider")
    axes = [a for a in fig.axes if a.get_visible()]
    signals = [n for n in res.dtype.names[1:] if not n.startswith(("d(", "cs_", "visual."))]
    assert signals[:3] == ["theta", "dtheta", "J"] and len(signals) < SHOWN
    assert [a.get_title() for a in axes] == signals + ["sensitivities of J, each over its "
                                                       "largest size"]
    for ax, name in zip(axes, signals):
        (line,) = ax.lines
        assert np.array_equal(line.get_xdata(), res["time"])
        assert np.array_equal(line.get_ydata(), res[name])          # the signal, unscaled
        assert np.all(np.isfinite(line.get_ydata()))
        assert ax.get_xlabel() == "t [s]" and ax.get_ylabel() == (units[name] or "")
    assert axes[0].get_ylabel() == "rad" and axes[2].get_ylabel() == "m2/s"
    (line,) = axes[-1].lines                                        # d(J)/d(L) / its size
    scale = np.max(np.abs(res["d(J)/d(L)"]))
    assert np.allclose(line.get_ydata(), res["d(J)/d(L)"] / scale, rtol=0, atol=1e-15)
    assert np.max(np.abs(line.get_ydata())) == pytest.approx(1.0)
    assert line.get_label().startswith("d(J)/d(L) / ")
    assert fig.get_suptitle() == "double slider: trajectories"


def test_pipeline_benchmark_quick(tmp_path):
    proc = run("benchmarks/pipeline.py", "--quick", "--output-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((tmp_path / "results.json").read_text())["rows"]
    assert {r["sensitivities"] for r in rows} == {"none", "L", "all"}
    assert all(r["sim_runner_ms"] > 0 for r in rows)
