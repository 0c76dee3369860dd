"""The chapter 6 chain (construction loader) from its study file through the
command line, run once per session with fewer iterations per solve and one
Pareto point; its claims are checked against independent simulations of the
written designs.  Plus the robustness pieces (log-scaled gains, the
frozen-loop screen of fmus/loader_stability.py) and the benchmark's smoke run."""
import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, check_study_report
from codesign.fmus import loader_stability as LS
from codesign.optimizer import FMURunner
from codesign.optimizer import formulations as F
from codesign.optimizer.objectives import DesignFunction
from codesign.optimizer.problem import ScreenedDesign, SimulationError
from codesign.optimizer.solve import check_gradients, solve

pytestmark = pytest.mark.slow

LOADER = ROOT / "fmus" / "loader.py"
ENTRY_KEYS = {"design", "cost", "constraints", "simulations", "wall_s"}
NOMINAL_GAINS = dict(a1=7.4e4, a2=410.0, c1=5.1e11, c2=1.4e10)
THESIS_GAINS = dict(a1=31011.33, a2=1008.88, c1=3.59432e11, c2=5.19268e10)
GAINS = LS.GAINS


def add_stability(problem, fixed, margin=0.0):
    """The screen and both margins, as studies/loader.toml declares them."""
    problem.add_screen("frozen-loop", lambda x: LS.frozen_loop_screen({**fixed, **x}))
    for which in (1, 2):
        problem.add_constraint(f"frozen-loop margin {which}", DesignFunction(
            LS.frozen_loop_margin, LS.frozen_loop_margin_gradient, base=fixed,
            options={"which": which}), lower=margin, ref=1.0)
    return problem


def run(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=timeout)


@pytest.fixture(scope="session")
def loader_fmu(build_fmu):
    return build_fmu(LOADER, "minimal", "all").path


@pytest.fixture(scope="session")
def study_fmu(build_fmu):
    """The study's own form (maximal coordinates); the claims are checked on the
    minimal one (`loader_fmu`), an independent formulation."""
    return build_fmu(LOADER, "nominal", "all").path


@pytest.fixture(scope="session")
def study(study_fmu, tmp_path_factory):
    out = tmp_path_factory.mktemp("loader_study")
    proc = run("study", "loader", "--fmu", str(study_fmu), "--output-dir", str(out),
               "--workers", "2", "--max-iterations", "12", "--samples", "16",
               "--override", "stage.pareto.margins=[0.05]", "--override",
               "stage.pareto.chains=1")
    assert proc.returncode == 0, proc.stderr
    return out, json.loads((out / "results.json").read_text()), proc.stdout


def _simulate(fmu, design, outputs):
    with FMURunner(fmu) as r:
        return r.simulate(design, outputs, relative_tolerance=1e-9, output_interval=0.01)


# ---- robustness pieces (no study) ---------------------------------------------------------

def test_frozen_loop_screen_matches_the_poles():
    for gains, stable in ((NOMINAL_GAINS, True), (THESIS_GAINS, True),
                          (dict(a1=1e4, a2=100.0, c1=2e12, c2=1e11), False),
                          (dict(a1=1e4, a2=2000.0, c1=2e12, c2=2e9), False)):
        g = [gains[n] for n in GAINS]
        assert LS.stable(*g) is stable
        assert bool(np.max(np.real(LS.poles(*g))) < 0) is stable
        assert (LS.frozen_loop_screen(gains) is None) is stable
        assert (LS.frozen_loop_poles_max_real(gains) < 0) is stable
    m1, m2 = LS.margins(*(THESIS_GAINS[n] for n in GAINS))
    assert 0 < m2 < 0.1 < m1            # the thesis gains: stable, lightly damped


def test_log_scaled_gains_and_the_screen(loader_fmu):
    """Gains in log scale: exact gradient by the chain rule (vs FD); an unstable gain
    trial is a bad point that is never simulated."""
    p = F.tracking_problem(loader_fmu, list(GAINS), log=GAINS, relative_tolerance=1e-10,
                           output_interval=0.03)
    add_stability(p, NOMINAL_GAINS)
    p.setup()
    assert all(v.log for v in p.variables)
    z = p.scale(p.vector(NOMINAL_GAINS))
    assert np.allclose(p.unscale(z), p.vector(NOMINAL_GAINS), rtol=1e-14)
    checks = {c.name: c.relative_error for c in check_gradients(p, p.vector(NOMINAL_GAINS))}
    assert checks["J"] < 1e-5, checks
    assert max(checks[f"frozen-loop margin {i}"] for i in (1, 2)) < 1e-6, checks
    sims = p.simulations
    bad = dict(a1=1e4, a2=100.0, c1=2e12, c2=1e11)
    with pytest.raises(ScreenedDesign, match="frozen loop"):
        p.evaluate(p.vector(bad))
    assert p.simulations == sims and p.screened == 1
    assert LS.frozen_loop_screen(bad) and LS.frozen_loop_screen(NOMINAL_GAINS) is None
    with pytest.raises(ValueError):
        LS.frozen_loop_margin(NOMINAL_GAINS, 3)


def test_unstable_start_of_a_solve_is_refused(loader_fmu):
    p = F.tracking_problem(loader_fmu, list(GAINS), log=GAINS, output_interval=0.03)
    add_stability(p, NOMINAL_GAINS)
    with pytest.raises(SimulationError, match="does not simulate.*unstable frozen loop"):
        solve(p, dict(a1=1e4, a2=100.0, c1=2e12, c2=1e11), maxiter=2)


def test_controller_state_nominals_fit_their_scale(loader_fmu):
    """CVode's absolute tolerance is rtol x nominal: the nominals of xc1, xc2 must be of
    the size of the states (~1e4 N of holding force over c1, c2), not 1."""
    with FMURunner(loader_fmu) as r:
        nom = {n: float(r.variables[n].nominal) for n in ("xc1", "xc2")}
        tr = r.simulate({}, ["xc1", "xc2"], relative_tolerance=1e-8, output_interval=0.01)
    for n, scale in (("xc1", 1e4 / 5.1e11), ("xc2", 1e4 / 1.4e10)):
        size = float(np.max(np.abs(tr[n])))
        assert 0.1 < nom[n] / size < 10, (n, nom[n], size)
        assert 0.1 < nom[n] / scale < 10, (n, nom[n], scale)


# ---- the study ------------------------------------------------------------------------------

def test_results_layout(study):
    out, res, stdout = study
    assert list(res) == ["popt", "popt_int", "sopt_int", "topt", "pareto"]
    check_study_report(out, res)
    for key, entry in res.items():
        assert ENTRY_KEYS <= set(entry), key
        assert entry["simulations"] > 0 and entry["wall_s"] > 0
        assert all(isinstance(v, float) for v in entry["constraints"].values())
    assert set(res["popt"]["design"]) == set(GAINS) | {"x_A", "y_A"}
    t = res["topt"]
    assert set(t["tolerances"]) == {"x_A", "y_A"}
    assert all(len(v) == 2 and v[0] <= 0 <= v[1] for v in t["tolerances"].values())
    assert t["sampling"]["samples"] == 16
    assert isinstance(t["sampling"]["largest_relative_cost_change"], float)
    for name in ("popt", "popt_int", "sopt_int", "topt", "comparison", "pareto"):
        assert (out / f"{name}.png").is_file()
    for name in ("popt", "popt_int", "sopt_int", "topt"):
        with open(out / f"trajectories_{name}.csv") as f:
            header = next(csv.reader(f))
        assert header[0] == "time" and {"th2", "th7", "u", "d(th7)/d(x_A)",
                                        "d(th7)/d(y_A)"} <= set(header)
    assert "Table 6.2" in stdout and "Table 6.3" in stdout and "iter" in stdout
    # every stage and every Pareto point converged, by the project's own check
    for key, entry in res.items():
        assert entry["status"] == "converged", (key, entry.get("message"))
        if "points" not in entry:                           # a front: its points below
            assert entry["kkt_residual"] <= entry["termination"]["kkt_threshold"], key
    points = res["pareto"]["points"]
    assert [p["status"] for p in points] == ["converged"] * len(points), [
        p.get("message") for p in points]
    assert (out / "tables.txt").read_text().startswith("Table 6.2")


def test_integrated_design_beats_controller_only(study, loader_fmu):
    _, res, _ = study
    popt, pint = res["popt"], res["popt_int"]
    assert popt["design"]["x_A"] == 0.4211 and popt["design"]["y_A"] == -0.0288
    J = {k: float(_simulate(loader_fmu, res[k]["design"], ["J"])["J"][-1])
         for k in ("popt", "popt_int")}
    assert J["popt"] < 0.6 * res["popt"]["start_cost"]       # the nominal gains: much worse
    assert J["popt_int"] < J["popt"] * (1 - 1e-3)            # the pin helps
    assert pint["cost"] == pytest.approx(J["popt_int"], rel=1e-6)
    for k in ("popt", "popt_int", "sopt_int"):
        assert LS.stable(*(res[k]["design"][n] for n in GAINS))
        assert res[k]["frozen_loop_margins"] == pytest.approx(
            list(LS.margins(*(res[k]["design"][n] for n in GAINS))))


def test_sopt_lowers_the_peak_pin_sensitivity_within_the_cost_bound(study, loader_fmu):
    _, res, _ = study
    outs = ["J", "d(th7)/d(x_A)", "d(th7)/d(y_A)"]
    peak, J = {}, {}
    for k in ("popt_int", "sopt_int"):
        tr = _simulate(loader_fmu, res[k]["design"], outs)
        peak[k] = max(np.max(np.abs(tr[n])) for n in outs[1:])
        J[k] = tr["J"][-1]
    assert peak["sopt_int"] < 0.85 * peak["popt_int"]
    assert J["sopt_int"] <= 1.05 * J["popt_int"] * (1 + 1e-6)
    assert res["sopt_int"]["max_sensitivity"] == pytest.approx(peak["sopt_int"], rel=1e-4)


def test_topt_band_far_beyond_a_millimetre_and_sampling_confirms(study, loader_fmu):
    _, res, _ = study
    t = res["topt"]
    for p, (lo, hi) in t["tolerances"].items():
        assert hi - lo > 10 * 2e-3, (p, lo, hi)                 # far beyond +-1 mm
    s = t["sampling"]
    assert s["largest_relative_cost_change"] <= 0.002 * (1 + 1e-3)
    # independent check at the four corners
    d = t["design"]
    J0 = float(_simulate(loader_fmu, d, ["J"])["J"][-1])
    (lx, ux), (ly, uy) = t["tolerances"]["x_A"], t["tolerances"]["y_A"]
    for dx in (lx, ux):
        for dy in (ly, uy):
            J = float(_simulate(loader_fmu, {**d, "x_A": d["x_A"] + dx, "y_A": d["y_A"] + dy},
                                ["J"])["J"][-1])
            assert abs(J - J0) / J0 <= 0.002 * (1 + 2e-3)


def test_pareto_point_at_the_sopt_margin_is_the_sopt_design(study):
    """The front's 5 % point is S-opt int's problem from the same start, solved
    in a worker process: the same peak sensitivity."""
    _, res, _ = study
    (point,) = res["pareto"]["points"]
    assert point["margin"] == 0.05 and "error" not in point
    assert point["cost"] <= 1.05 * res["popt_int"]["cost"] * (1 + 1e-6)
    assert point["value"] == pytest.approx(res["sopt_int"]["max_sensitivity"], rel=1e-3)
    assert LS.stable(*(point["design"][n] for n in GAINS))


def test_cli_refuses_bad_study_options(tmp_path):
    proc = run("study", "double-slider", "--max-iterations", "0", "--output-dir",
               str(tmp_path))
    assert proc.returncode != 0 and "max-iterations" in proc.stderr
    assert "Traceback" not in proc.stderr


# ---- benchmark smoke test -------------------------------------------------------------------

def test_loader_benchmark_quick(tmp_path, loader_fmu):
    proc = subprocess.run([sys.executable, "benchmarks/loader_studies.py", "--quick",
                           "--output-dir", str(tmp_path), "--minimal-fmu", str(loader_fmu)],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    res = json.loads((tmp_path / "results.json").read_text())
    sim = {r["form"]: r for r in res["simulation"]}
    assert set(sim) == {"minimal"}              # --quick: the maximal form is skipped
    assert sim["minimal"]["states"] == 35 and sim["minimal"]["derivative_calls"] > 100
    assert sim["minimal"]["time_s"] > 0
    assert "simulation" in proc.stdout and (tmp_path / "loader_studies.png").exists()
    chain = res["chains"]["minimal"]
    assert math.isfinite(chain["wall_s"]) and list(chain["stages"]) == ["popt", "popt_int",
                                                                      "sopt_int", "topt"]
