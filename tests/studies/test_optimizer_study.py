"""The chapter 5 chain from its study file (studies/double_slider.toml) through
the command line: the results.json layout, the published numbers, and the
claims of every stage checked against independent simulations of the
written designs; the Pareto front."""
import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import DOUBLE_SLIDER, ROOT, check_study_report
from codesign.optimizer import FMURunner
from codesign.optimizer.evaluation import Trajectory
from codesign.optimizer.objectives import SquaredError, peak_abs_of, variability_peak
from codesign.optimizer.peaks import der

pytestmark = pytest.mark.slow

ENTRY_KEYS = {"design", "cost", "constraints", "simulations", "wall_s"}
STAGES = ["popt", "vopt", "sopt", "topt", "pareto"]


def run(*args):
    return subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=900)


@pytest.fixture(scope="module")
def study(build_fmu, tmp_path_factory):
    fmu = build_fmu(DOUBLE_SLIDER, "lagrange-pd").path
    out = tmp_path_factory.mktemp("study")
    proc = run("study", "studies/double_slider.toml", "--fmu", str(fmu), "--output-dir",
               str(out), "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    return fmu, out, json.loads((out / "results.json").read_text()), proc.stdout


def test_results_layout(study):
    _, out, res, stdout = study
    assert list(res) == STAGES
    check_study_report(out, res)
    for key, entry in res.items():
        assert ENTRY_KEYS <= set(entry), key
        assert set(entry["design"]) == {"L", "k", "c", "Kp", "Kd"}
        assert entry["simulations"] > 0 and entry["wall_s"] > 0
        assert all(isinstance(v, float) for v in entry["constraints"].values())
        assert entry["study"]["hash"] == res["popt"]["study"]["hash"]
    for key in ("popt", "vopt", "sopt"):
        assert res[key]["gradients"].startswith("exact")
    t = res["topt"]
    assert set(t["tolerances"]) == {"L"} and len(t["tolerances"]["L"]) == 2
    assert set(t["sampling"]) >= {"samples", "largest_relative_cost_change"}
    assert t["sampling"]["samples"] == 32
    for name in ("popt", "vopt", "sopt", "topt", "comparison", "pareto"):
        assert (out / f"{name}.png").is_file()
    for name in ("popt", "vopt", "sopt", "topt"):
        with open(out / f"trajectories_{name}.csv") as f:
            header = next(csv.reader(f))
        assert header[0] == "time" and "d(theta)/d(L)" in header and "u" in header
    assert "Table 5.1" in stdout and "Table 5.2" in stdout and "iter" in stdout
    # every stage and every Pareto point converged, by the project's own check
    for key, entry in res.items():
        assert entry["status"] == "converged", (key, entry.get("message"))
        if "points" not in entry:                           # a front: its points below
            assert entry["kkt_residual"] <= entry["termination"]["kkt_threshold"], key
    points = res["pareto"]["points"]
    assert [p["status"] for p in points] == ["converged"] * len(points), [
        p.get("message") for p in points]
    assert (out / "tables.txt").read_text().startswith("Table 5.1")


def test_published_numbers(study):
    """The chain's designs to 4 significant digits (the README and user guide
    quote them)."""
    _, _, res, _ = study
    p = res["popt"]
    assert p["cost"] == pytest.approx(8.951e-8, rel=5e-4)
    assert p["design"]["L"] == pytest.approx(0.25) and p["design"]["Kp"] == pytest.approx(500)
    assert p["design"]["Kd"] == pytest.approx(500)
    assert res["sopt"]["max_sensitivity"] == pytest.approx(0.01937, rel=5e-4)
    assert sum(res["topt"]["bands"].values()) == pytest.approx(2.926e-4, rel=5e-4)


def _settings(res):
    """The path and tolerance the study simulated with (results.json says)."""
    study = res["popt"]["study"]
    return study["path"], study["relative_tolerance"]


SENS = ["d(theta)/d(L)", "d(dtheta)/d(L)"]


def _evaluate(fmu, design, dL, settings, derivatives=True, output_interval=None):
    """J, the peak |d(theta)/d(L)|, |d(dtheta)/d(L)| and the peak V^u of an independent
    simulation: the peaks of the continuous trajectory, as the study reads them
    (optimizer/peaks.py; Hermite with the der() outputs of the sensitivity states, or
    without them the four-point cubic)."""
    outs = ["J", "v1", "v1d", "d(v1)/d(L)", "d(v1d)/d(L)"] + SENS
    outs += [der(n) for n in SENS] if derivatives else []
    path, rtol = settings
    with FMURunner(fmu, path=path) as r:
        tr = Trajectory.from_result(design, r.simulate(design, outs, relative_tolerance=rtol,
                                                       output_interval=output_interval))
    vu = variability_peak(tr, SquaredError("v1", "v1d"), {"L": (-dL, dL)})
    smax = max(peak_abs_of(tr, n) for n in SENS)
    grid = max(float(np.max(np.abs(tr[n]))) for n in SENS)
    return float(tr["J"][-1]), float(smax), float(vu), grid


def _closer_to_the_true_peak(fmu, design, dL, settings):
    """The continuous peak is nearer the peak of a 1e-5 s grid than the samples' is."""
    _, smax, _, grid = _evaluate(fmu, design, dL, settings)
    _, _, _, true = _evaluate(fmu, design, dL, settings, output_interval=1e-5)
    return abs(smax - true) <= abs(grid - true)


def test_chain_claims(study):
    fmu, _, res, _ = study
    dL = res["popt"]["study"]["variation"]["L"][1]
    assert dL == pytest.approx(0.01)                          # +-1 % of the nominal L = 1 m
    settings = _settings(res)
    assert settings[0] in ("cs-dopri", "cs-rosenbrock", "me")    # a concrete path
    J_nom, _, _, _ = _evaluate(fmu, res["popt"]["start"], dL, settings)
    Jp, sp, vp, _ = _evaluate(fmu, res["popt"]["design"], dL, settings)
    Jv, sv, vv, _ = _evaluate(fmu, res["vopt"]["design"], dL, settings)
    Js, ss, vs, _ = _evaluate(fmu, res["sopt"]["design"], dL, settings)
    assert Jp < J_nom and Jp == pytest.approx(res["popt"]["cost"], rel=1e-9)
    # min-max designs keep the cost within 5 % of J_popt ...
    assert Jv <= 1.05 * Jp * (1 + 1e-6) and Js <= 1.05 * Jp * (1 + 1e-6)
    # ... and lower what they minimise, compared with the P-opt design
    assert vv < vp * (1 - 1e-3)
    assert ss < sp * (1 - 1e-2)
    assert res["vopt"]["max_variability"] == pytest.approx(vv, rel=1e-8)
    assert res["sopt"]["max_sensitivity"] == pytest.approx(ss, rel=1e-8)
    for stage in ("popt", "sopt"):
        assert _closer_to_the_true_peak(fmu, res[stage]["design"], dL, settings), stage


def test_tolerance_band_and_sampling(study):
    fmu, _, res, _ = study
    t = res["topt"]
    lo, hi = t["tolerances"]["L"]
    plo, phi = t["popt_tolerances"]["L"]
    assert lo < 0 < hi
    assert hi - lo > phi - plo                                # wider than P-opt tolerates
    J_nom = t["cost"]
    # independent re-evaluation of the band ends and of 8 interior points
    L0 = t["design"]["L"]
    path, rtol = _settings(res)
    with FMURunner(fmu, path=path) as r:
        Js = [r.simulate({**t["design"], "L": L0 + d}, ["J"], relative_tolerance=rtol)["J"][-1]
              for d in np.linspace(lo, hi, 10)]
    change = np.abs(np.array(Js) - J_nom) / J_nom
    assert change.max() <= 0.002 * (1 + 1e-5)
    assert change[[0, -1]].max() > 0.002 * 0.99              # the band is as wide as allowed
    assert t["sampling"]["largest_relative_cost_change"] <= 0.002 * (1 + 1e-5)
    assert t["sampling"]["within_bound"]


def test_pareto_front(study):
    """Cost margin against peak sensitivity: every point within its cost bound,
    the peak falling as the margin grows, the 5 % point the S-opt stage's
    optimum (reached from another start), each value re-simulated."""
    fmu, out, res, _ = study
    front = res["pareto"]
    assert front["front"] == "sensitivity" and front["reference"] == "popt"
    pts = front["points"]
    assert [p["margin"] for p in pts] == [0.005, 0.01, 0.02, 0.05, 0.1, 0.2]
    Jp = res["popt"]["cost"]
    values = []
    dL = res["popt"]["study"]["variation"]["L"][1]
    for p in pts:
        assert "error" not in p
        J, smax, _, _ = _evaluate(fmu, p["design"], dL, _settings(res))
        assert J <= (1 + p["margin"]) * Jp * (1 + 1e-6)
        assert p["value"] == pytest.approx(smax, rel=1e-8)
        values.append(smax)
    assert all(b <= a * (1 + 1e-6) for a, b in zip(values, values[1:]))
    assert values[-1] < 0.9 * values[0]
    five = pts[[p["margin"] for p in pts].index(0.05)]
    assert five["value"] == pytest.approx(res["sopt"]["max_sensitivity"], rel=1e-4)
    assert set(front["marks"]) == {"popt", "vopt", "sopt"}
    with open(out / "pareto.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(pts) and "peak sensitivity" in rows[0]
    assert float(rows[3]["peak sensitivity"]) == pytest.approx(five["value"])


def test_help():
    top = run("--help")
    assert top.returncode == 0 and "simulate" in top.stdout and "study" in top.stdout
    st = run("study", "--help")
    assert st.returncode == 0
    for word in ("popt", "vopt", "sopt", "topt", "pareto", "--output-dir", "--resume",
                 "--override", "--quiet", "--scheduler", "finite differences", "examples",
                 "double-slider", "loader"):
        assert word in st.stdout, word


def test_quiet(build_fmu, tmp_path):
    """--quiet: nothing on stdout or stderr, the results all the same (the first
    stage of the shipped file only)."""
    fmu = build_fmu(DOUBLE_SLIDER, "lagrange-pd").path
    text = (ROOT / "studies" / "double_slider.toml").read_text()
    first = text.split("[[stage]]")
    study = tmp_path / "first_stage.toml"
    study.write_text(first[0] + "[[stage]]" + first[1] + "\n[report]\n" +
                     text.split("[report]", 1)[1])
    proc = run("study", str(study), "--fmu", str(fmu), "--output-dir", str(tmp_path / "out"),
               "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == ""
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert list(res) == ["popt"] and res["popt"]["cost"] == pytest.approx(8.951e-8, rel=5e-4)
