"""Smoke tests of the benchmarks of issue 6: each runs with --quick into a
temporary folder, exits 0, prints its table and writes results.json and its
plots (conventions.md).  FMUs are shared through one cache folder, the
session's (conftest.py's build_fmu)."""
import importlib
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgba

ROOT = Path(__file__).resolve().parents[2]
PNG = b"\x89PNG\r\n\x1a\n"


def benchmark(name):
    """A benchmark script as a module: its figure function draws what its PNG shows."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


@pytest.fixture(scope="module")
def cache(fmu_cache):
    """The session's FMU folder: the benchmarks reuse the FMUs the suite has built
    (and add the ones it has not)."""
    return fmu_cache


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
    assert mech["sens_accuracy_nominal"]["runs"] == mech["sens_accuracy"]["runs"]
    # every path converges: 4 decades of tolerance take its error down by 2 at least;
    # fmpy's fixed-step Euler ("h 0.02") is of order 1 in its step, CasADi's rk4
    # ("100 steps") of order 4
    groups = {}
    for r in mech["rows"]:
        if "time_s" in r and math.isfinite(r.get("state_error", math.inf)):
            a, b = r["knob"].split()
            kind, h = ("rtol", float(b)) if a == "rtol" else ("h", float(b)) if a == "h" \
                else ("steps", 1.0 / float(a))            # the tolerance, or the step
            groups.setdefault((r["path"], r["fmu"], kind), []).append((h, r))
    assert len(groups) >= 16 and {k for _, _, k in groups} >= {"rtol", "h"}
    for (path, fmu, kind), runs in groups.items():
        assert len(runs) >= 2, (path, fmu)
        (loose, a), (tight, b) = max(runs, key=lambda v: v[0]), min(runs, key=lambda v: v[0])
        for key in ("state_error", "sens_error"):
            if a.get(key) is None:
                continue
            ratio = b[key] / a[key]
            if kind == "rtol":
                assert loose / tight >= 1e4 and ratio < 1e-2, (path, fmu, key, ratio)
            else:
                order = 1 if kind == "h" else 4
                expected = (tight / loose) ** order
                assert 0.5 * expected < ratio < 2 * expected, (path, fmu, key, ratio)
    # the FMU's nominals are read: where a sensitivity stays below its nominal, the
    # nominal scale gives a smaller error
    assert any(r["sens_error_nominal"] < 0.5 * r["sens_error"] for r in mech["rows"]
               if r.get("sens_error"))
    assert "sensitivities as accurate as states" in out
    # the embedded solvers' rows: timed again after the peer, then their overhead
    # (time over their own evaluations x the C cost of one) set
    ours = [r for r in mech["rows"] if r["path"].startswith("FMU") and "time_s" in r]
    assert ours and all(r["rhs_evaluations"] > 0 and r["overhead"] > 0.5 for r in ours)
    assert all(r["c_cost_s"] == ours[0]["c_cost_s"] for r in ours if r["fmu"] == ours[0]["fmu"])
    png = tmp_path / "work_precision_double_slider_lagrange_pd.png"
    assert png.read_bytes()[:8] == PNG
    fig = benchmark("work_precision").figure(mech, mech["rows"])
    assert [a.get_title() for a in fig.axes] == [
        "states, FMU without sensitivities / CasADi without",
        "states, FMU with sensitivities / CasADi with", "sensitivities"]
    assert "double_slider_lagrange_pd" in fig.get_suptitle()
    assert fig.axes[0].get_ylabel() == "ms per simulation"
    for ax, sels, key in zip(fig.axes, [("none", "casadi"), ("all", "casadi+sens"),
                                        ("all", "casadi+sens")],
                             ["state_error", "state_error", "sens_error"]):
        expected = {}
        for r in mech["rows"]:
            if r["fmu"] in sels and "time_s" in r and r.get(key) and math.isfinite(r[key]):
                expected.setdefault(r["path"], []).append((r[key], 1e3 * r["time_s"]))
        assert {line.get_label() for line in ax.lines} == set(expected), ax.get_title()
        for line in ax.lines:         # one point per run of the path: error, ms
            assert sorted(zip(line.get_xdata(), line.get_ydata())) == sorted(
                expected[line.get_label()])
        assert ax.get_xlabel() == "max error / signal scale"
    try:
        import casadi  # noqa: F401
    except ImportError:
        assert "CasADi peer skipped" in out
    else:
        assert any(p.startswith("casadi cvodes") for p in paths)
        assert any(r["ratio"] is not None for r in mech["ratios"])


def test_work_precision_without_casadi_notes_the_skip(tmp_path, cache):
    """--no-casadi with CasADi installed (without it, test_work_precision_quick is
    this same run and checks the note: a second run would add nothing)."""
    pytest.importorskip("casadi", reason="without CasADi test_work_precision_quick covers it")
    out, data = run("work_precision.py", tmp_path, cache, "--no-casadi")
    assert "CasADi peer skipped" in out and data["casadi"].startswith("CasADi peer skipped")
    rows = data["mechanisms"]["double_slider_lagrange_pd"]["rows"]
    assert rows and not any(r["path"].startswith("casadi") for r in rows)


def test_stress_quick(tmp_path, cache):
    out, data = run("stress.py", tmp_path, cache)
    assert "scenarios ok" in out
    names = [s["scenario"] for s in data["scenarios"]]
    assert any(n.startswith("long horizon") for n in names)
    assert any(n.startswith("random") for n in names)
    assert (tmp_path / "stress.png").read_bytes()[:8] == PNG
    fig = benchmark("stress").figure(data["scenarios"])
    (ax,) = fig.axes
    bars = ax.patches
    assert [b.get_width() for b in bars] == [s["wall_s"] for s in data["scenarios"]]
    assert all(b.get_width() > 0 for b in bars)
    green, red = to_rgba("tab:green"), to_rgba("tab:red")
    assert [b.get_facecolor() for b in bars] == [green if s["ok"] else red
                                                 for s in data["scenarios"]]
    assert [t.get_text() for t in ax.get_yticklabels()] == [n[:70] for n in names]
    assert ax.get_xscale() == "log" and ax.get_title() == "stress scenarios"


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="needs valgrind (callgrind)")
def test_run_breakdown_quick(tmp_path, cache):
    """The instruction breakdown of an Adams run: its evaluations are the ones
    the same run through the runner counts, the categories add up to the run,
    and the figure stacks them."""
    from codesign.optimizer import FMURunner
    out, data = run("run_breakdown.py", tmp_path, cache)
    (row,) = data["rows"]
    assert row["solver"] == "Adams" and "| double_slider_lagrange_pd | 18 | Adams |" in out
    with FMURunner(row["fmu"], path="cs-adams") as runner:
        res = runner.simulate(outputs=["cs_rhs_evaluations"], relative_tolerance=1e-8,
                              output_interval=runner.stop_time / 100)
    assert row["evaluations_per_run"] == int(res["cs_rhs_evaluations"][-1])
    parts = row["parts_per_run"]
    # the Lagrangian form has no step check (no constraints), every other part
    assert parts["step checks"] == 0
    assert all(parts[c] > 0 for c in parts if c != "step checks")
    assert sum(parts.values()) == pytest.approx(row["instructions_per_run"], rel=1e-12)
    assert sum(row["shares"].values()) == pytest.approx(1.0, rel=1e-12)
    assert row["run_over_evaluations"] == pytest.approx(1 / row["shares"]["evaluations"])
    assert row["instructions_per_evaluation"] == pytest.approx(
        parts["evaluations"] / row["evaluations_per_run"])
    # per communication point (101 output points: 100 steps of the grid), in evaluations
    per_point = (parts["interpolation"] + parts["FMI layer"]) / 100
    assert row["point_over_evaluation"] == pytest.approx(
        per_point / row["instructions_per_evaluation"])
    assert f"| {row['point_over_evaluation']:.2f} |" in out
    assert (tmp_path / "run_breakdown.png").read_bytes()[:8] == PNG
    (ax,) = benchmark("run_breakdown").figure(data["rows"]).axes
    tops = [p.get_y() + p.get_height() for p in ax.patches]
    assert max(tops) == pytest.approx(row["run_over_evaluations"])


def test_fixed_costs_quick(tmp_path, cache):
    """The wall-time split of an Adams run: the C runs with 1 and 101 points
    and the runner's take the same evaluations (Adams interpolates at the
    points), each adds time to the one before it (the grid's points and the
    Python call are not free), and the parts add up to the run."""
    out, data = run("fixed_costs.py", tmp_path, cache)
    (row,) = data["rows"]
    assert row["solver"] == "Adams" and row["rtol"] == 1e-4
    assert row["evaluations"] == row["evaluations_one_point"] > 0
    assert row["evaluations_for_points"] == 0
    assert row["evaluations_s"] == pytest.approx(row["evaluations"] * row["c_cost_s"])
    assert row["c_one_point_s"] < row["c_grid_s"] < row["runner_s"]
    parts = row["parts"]
    assert parts["grid"] > 0 and parts["call"] > 0
    assert 1.0 + sum(parts.values()) == pytest.approx(row["run"])
    assert row["grid_and_call"] == pytest.approx(parts["grid"] + parts["call"])
    assert f"| {row['run']:.2f} | {row['grid_and_call']:.2f} |" in out
    assert (tmp_path / "fixed_costs.png").read_bytes()[:8] == PNG
    (ax,) = benchmark("fixed_costs").figure(data["rows"]).axes
    tops = [p.get_y() + p.get_height() for p in ax.patches]
    assert max(tops) == pytest.approx(row["run"])


def test_derivative_cost_quick(tmp_path, cache):
    out, data = run("derivative_cost.py", tmp_path, cache)
    row = data["rows"][0]
    assert row["c_eval_ns"] > 0 and row["derivative_evaluations"] > 0
    assert "time per derivative evaluation" in out
    assert (tmp_path / "derivative_cost.png").read_bytes()[:8] == PNG
    fig = benchmark("derivative_cost").figure(data["rows"])
    (ax,) = fig.axes
    lines = {line.get_label(): line for line in ax.lines}
    for sel in {r["sensitivities"] for r in data["rows"]}:
        rows = sorted((r for r in data["rows"] if r["sensitivities"] == sel),
                      key=lambda r: r["n_states"])
        for label, key in ((f"C eval, sens {sel}", "c_eval_ns"),
                           (f"through fmpy, sens {sel}", "fmpy_wrappers_ns")):
            line = lines.pop(label)
            assert list(line.get_xdata()) == [r["n_states"] for r in rows]
            assert list(line.get_ydata()) == [r[key] / 1e3 for r in rows]
            assert np.all(np.asarray(line.get_ydata()) > 0)
    assert not lines                                     # no other curve
    assert ax.get_ylabel() == "us per derivative evaluation"


def test_sensitivity_check_quick(tmp_path, cache):
    """The former settings fail on the four-bar just after its reference move ends,
    the defaults pass and skip the points next to it; the study's stages are
    reported; the figure draws both settings' worst differences."""
    out, data = run("sensitivity_check.py", tmp_path, cache)
    rows = {r["fmu"]: r for r in data["rows"]}
    assert set(rows) == {"double_slider_lagrange_pd", "four_bar_pd"}
    four_bar = rows["four_bar_pd"]
    assert not four_bar["former"]["passes"] and four_bar["default"]["passes"]
    assert four_bar["default"]["skipped"] == 3 and four_bar["former"]["skipped"] == 0
    assert all(r["default"]["passes"] and r["default"]["worst"] < 1e-6 for r in rows.values())
    assert [s["stage"] for s in data["study"]["stages"]] == ["popt", "sopt", "topt", "pareto"]
    assert "| four_bar_pd | 114 | 5 |" in out
    assert (tmp_path / "sensitivity_check.png").read_bytes()[:8] == PNG
    (ax,) = benchmark("sensitivity_check").figure(data["rows"]).axes
    heights = sorted(p.get_height() for p in ax.patches)
    assert heights == sorted([r[k]["worst"] for r in data["rows"] for k in ("former", "default")])


def test_optimizer_methods_quick(tmp_path):
    """The tutorial with SLSQP and with IPOPT: every run used its method (the
    study's own results.json says so), the benchmark's numbers are the ones
    each run's results.json holds, its table has both methods' columns and a
    row per stage with a status from the allowed set, the verdict follows
    from the statuses, and the figure draws the simulations."""
    pytest.importorskip("cyipopt", reason="IPOPT needs cyipopt")
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "optimizer_methods.py"),
                           "--quick", "--output-dir", str(tmp_path)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out, data = proc.stdout, json.loads((tmp_path / "results.json").read_text())
    bench = benchmark("optimizer_methods")
    assert data["settings"]["methods"] == ["SLSQP", "IPOPT"]
    assert data["settings"]["studies"] == ["cart-pole"]
    assert {"command", "date", "machine", "git_commit"} <= set(data["meta"])
    runs = {r["method"]: r for r in data["runs"]}
    assert set(runs) == {"SLSQP", "IPOPT"} and len(data["runs"]) == 2
    for method, run in runs.items():
        study = json.loads((Path(run["output_dir"]) / "results.json").read_text())
        assert run["complete"] and run["error"] is None
        assert [s["stage"] for s in run["stages"]] == list(study)
        for row in run["stages"]:
            entry = study[row["stage"]]
            assert entry["study"]["method"] == method        # the override reached the study
            assert row["status"] == entry["status"] and row["status"] in bench.STATUSES
            assert row["simulations"] == entry["simulations"]
            assert row["wall_s"] == entry["wall_s"] and row["cost"] == entry["cost"]
            if row["type"] == "pareto":
                assert len(row["points"]) == 2              # --quick: the first two margins
                assert [p["margin"] for p in row["points"]] == [0.01, 0.02]
                assert [p["status"] for p in row["points"]] == [p["status"]
                                                                for p in entry["points"]]
                assert all(p["status"] in bench.STATUSES for p in row["points"])
                assert row["iterations"] == sum(p["iterations"] for p in entry["points"])
                counts = {}
                for p in entry["points"]:
                    counts[p["status"]] = counts.get(p["status"], 0) + 1
                assert row["point_statuses"] == counts
            else:
                assert row["iterations"] == entry["iterations"]
        assert run["simulations"] == sum(e["simulations"] for e in study.values())
        assert run["iterations"] == sum(s["iterations"] for s in run["stages"])
        every = all(e["status"] == "converged" for e in study.values()) and all(
            p["status"] == "converged" for e in study.values() for p in e.get("points", []))
        assert run["all_converged"] == every
        assert run["wall_s"] >= run["stages_wall_s"] > 0
    # the solves that used every iteration (--quick: 5) are listed, and only those
    at_limit = sorted((m, name, p.get("margin")) for m, run in runs.items()
                      for name, e in json.loads((Path(run["output_dir"]) / "results.json")
                                                .read_text()).items()
                      for p in e.get("points", [e]) if p["iterations"] >= 5)
    assert at_limit and len(data["at_iteration_limit"]) == len(at_limit)
    for m, name, margin in at_limit:
        label = name if margin is None else f"{name} margin {margin:g}"
        assert sum(line.startswith(f"- cart-pole {label}, {m}: ")
                   for line in data["at_iteration_limit"]) == 1, (m, label)
        assert f"- cart-pole {label}, {m}: " in out
    expected = [m for m in ("SLSQP", "IPOPT") if runs[m]["all_converged"]]
    assert data["converged_everywhere"] == expected and data["default_method"] == "SLSQP"
    # the printed tables: both methods' columns, a row per stage with its statuses
    assert "| status SLSQP | status IPOPT |" in out and "| all converged SLSQP |" in out
    for row_s, row_i in zip(runs["SLSQP"]["stages"], runs["IPOPT"]["stages"]):
        assert f"| cart-pole | {row_s['stage']} | {row_s['status']} | {row_i['status']} |" in out
    assert f"converged on every stage and point of cart-pole: " \
           f"{', '.join(expected) or 'no method'}" in out
    assert (tmp_path / "optimizer_methods.png").read_bytes()[:8] == PNG
    sims, wall = bench.figure(data["runs"], ["SLSQP", "IPOPT"]).axes
    for ax, key in ((sims, "simulations"), (wall, "wall_s")):
        assert [b.get_height() for b in ax.patches] == [s[key] for m in ("SLSQP", "IPOPT")
                                                        for s in runs[m]["stages"]]
        assert [b.get_hatch() or "" for b in ax.patches] == [
            "" if s["status"] == "converged" else "//" for m in ("SLSQP", "IPOPT")
            for s in runs[m]["stages"]]


def test_optimizer_methods_verdict_counts_every_point():
    """A study converges only where every stage and every point of its fronts
    did: a stalled point of a front whose stage says converged still counts."""
    bench = benchmark("optimizer_methods")
    stage = {"stage": "popt", "status": "converged"}
    front = {"stage": "pareto", "status": "converged",
             "points": [{"status": "converged"}, {"status": "stalled"}]}
    sampling = {"stage": "sampling", "status": None}
    assert bench.converged_everywhere([stage, sampling])
    assert not bench.converged_everywhere([stage, front])
    assert not bench.converged_everywhere([dict(stage, status="iteration limit")])
    runs = [{"study": "a", "method": "SLSQP", "all_converged": True},
            {"study": "b", "method": "SLSQP", "all_converged": True},
            {"study": "a", "method": "IPOPT", "all_converged": True},
            {"study": "b", "method": "IPOPT", "all_converged": False}]
    assert bench.everywhere(runs, ["SLSQP", "IPOPT"]) == ["SLSQP"]
    assert bench.everywhere(runs[2:], ["SLSQP", "IPOPT"]) == []
    assert bench.verdict(runs, ["SLSQP", "IPOPT"]).startswith(
        "converged on every stage and point of a, b: SLSQP;")


@pytest.mark.parametrize("option, value, named", [
    ("--methods", "SLSQP,BFGS", "'BFGS' is not one of SLSQP, trust-constr, IPOPT"),
    ("--studies", "nowhere", "'nowhere' is neither a study"),
    ("--override", "stage.nope.maxiter=3", "has no stage 'nope'"),
])
def test_optimizer_methods_bad_input(tmp_path, option, value, named):
    """A wrong option is one line naming it, before anything runs."""
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "optimizer_methods.py"),
                           "--quick", "--methods", "SLSQP", option, value,
                           "--output-dir", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2 and named in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "out").exists()


def test_optimizer_methods_failed_run(tmp_path):
    """A study whose model cannot be built is one failed run in the report, its
    first stage "failed" with the model's error, and the benchmark goes on."""
    (tmp_path / "broken.py").write_text(
        "def broken():\n    raise TypeError('no joint named hinge')\n\n"
        "VARIANTS = {'v': broken}\n")
    study = tmp_path / "broken.toml"
    study.write_text('[study]\nname = "broken"\n[model]\nfile = "broken.py"\nvariant = "v"\n'
                     '[design]\nk = { lower = 1, upper = 2 }\n[cost]\noutput = "J"\n'
                     '[[stage]]\nname = "popt"\ntype = "popt"\n')
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "optimizer_methods.py"),
                           "--methods", "SLSQP", "--studies", str(study),
                           "--output-dir", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    (run,) = json.loads((tmp_path / "out" / "results.json").read_text())["runs"]
    assert run["study"] == "broken" and not run["complete"] and not run["all_converged"]
    assert "no joint named hinge" in run["error"]
    assert [(s["stage"], s["status"]) for s in run["stages"]] == [("popt", "failed")]
    assert "| broken | popt | failed |" in proc.stdout
    assert "| broken | " in proc.stdout and " | no (failed) |" in proc.stdout
