"""Smoke tests of the benchmarks of issue 6: each runs with --quick into a
temporary folder, exits 0, prints its table and writes results.json and its
plots (conventions.md).  FMUs are shared through one cache folder."""
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("bench_fmus")


def run(script, out, cache, *extra):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), "--quick",
                           "--output-dir", str(out), "--fmu-cache", str(cache), *extra],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout, json.loads((out / "results.json").read_text())


def test_work_precision_quick(tmp_path, cache):
    out, data = run("work_precision.py", tmp_path, cache)
    mech = data["mechanisms"]["double_slider_lagrange_pd"]
    paths = {r["path"] for r in mech["rows"]}
    assert {"fmpy CVode", "fmpy Euler", "scipy RK45", "scipy DOP853", "scipy Radau",
            "scipy BDF", "scipy LSODA"} <= paths
    assert mech["ref_error"][0] < 1e-9
    assert mech["sens_accuracy"]["runs"] > 10
    # the nominal scale is at least the size scale, so its errors are never larger
    assert mech["sens_accuracy_nominal"]["runs"] == mech["sens_accuracy"]["runs"]
    for r in mech["rows"]:
        if r.get("state_error") is not None and math.isfinite(r["state_error"]):
            assert r["state_error_nominal"] <= r["state_error"] * (1 + 1e-12), r
            if r.get("sens_error") is not None:
                assert r["sens_error_nominal"] <= r["sens_error"] * (1 + 1e-12), r
    assert "sensitivities as accurate as states" in out
    assert (tmp_path / "work_precision_double_slider_lagrange_pd.png").stat().st_size > 0
    try:
        import casadi  # noqa: F401
    except ImportError:
        assert "CasADi peer skipped" in out
    else:
        assert any(p.startswith("casadi cvodes") for p in paths)
        assert any(r["ratio"] is not None for r in mech["ratios"])


def test_work_precision_without_casadi_notes_the_skip(tmp_path, cache):
    out, data = run("work_precision.py", tmp_path, cache, "--no-casadi")
    assert "CasADi peer skipped" in out and data["casadi"].startswith("CasADi peer skipped")


def test_stress_quick(tmp_path, cache):
    out, data = run("stress.py", tmp_path, cache)
    assert "scenarios ok" in out
    names = [s["scenario"] for s in data["scenarios"]]
    assert any(n.startswith("long horizon") for n in names)
    assert any(n.startswith("random") for n in names)
    assert (tmp_path / "stress.png").exists()


def test_derivative_cost_quick(tmp_path, cache):
    out, data = run("derivative_cost.py", tmp_path, cache)
    row = data["rows"][0]
    assert row["c_eval_ns"] > 0 and row["derivative_evaluations"] > 0
    assert "time per derivative evaluation" in out
    assert (tmp_path / "derivative_cost.png").exists()
