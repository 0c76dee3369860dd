"""The shipped four-bar study (studies/four_bar.toml, `codesign study four-bar`)
end to end: every stage converges, and each stage's claim holds in independent
simulations of the designs it wrote."""
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, check_study_report
from codesign.optimizer import FMURunner

pytestmark = pytest.mark.slow

FOUR_BAR = ROOT / "fmus" / "four_bar.py"
SIGNAL = "d(theta_rocker)/d(L_coupler)"


@pytest.fixture(scope="module")
def study(build_fmu, tmp_path_factory):
    fmu = build_fmu(FOUR_BAR, "pd").path
    out = tmp_path_factory.mktemp("four-bar")
    proc = subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", "study", "four-bar", "--fmu",
                           str(fmu), "--output-dir", str(out), "--workers", "2"],
                          capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert proc.returncode == 0, proc.stderr
    return fmu, json.loads((out / "results.json").read_text()), out


def _simulate(fmu, design, tolerance=1e-10):
    with FMURunner(fmu, path="auto") as r:
        res = r.simulate(design, ["J", SIGNAL], relative_tolerance=tolerance,
                         output_interval=0.01)
    return float(res["J"][-1]), float(np.max(np.abs(res[SIGNAL])))


def test_every_stage_converges_to_distinct_designs(study):
    _, res, out = study
    assert list(res) == ["popt", "sopt", "topt", "pareto"]
    check_study_report(out, res)        # its page shows the four-bar moving at each design
    for stage in ("popt", "sopt", "topt"):
        assert res[stage]["success"], (stage, res[stage]["message"])
    points = res["pareto"]["points"]
    assert [p["margin"] for p in points] == [0.02, 0.1, 0.2, 0.4]
    assert all(p["success"] for p in points)
    lengths = [res["popt"]["design"]["L_coupler"]] + [p["design"]["L_coupler"] for p in points]
    assert np.all(np.diff(lengths) < -1e-3)        # a shorter coupler for every margin
    peaks = [p["value"] for p in points]
    assert np.all(np.diff(peaks) < 0)


def test_the_designs_do_what_the_stages_claim(study):
    fmu, res, _ = study
    start_cost, _ = _simulate(fmu, res["popt"]["start"])
    cost_p, peak_p = _simulate(fmu, res["popt"]["design"])
    assert cost_p < 0.05 * start_cost               # tracking 20x better than nominal
    assert cost_p == pytest.approx(res["popt"]["cost"], rel=1e-5)
    cost_s, peak_s = _simulate(fmu, res["sopt"]["design"])
    assert cost_s <= 1.05 * cost_p * (1 + 1e-5) and peak_s < peak_p
    for point in res["pareto"]["points"]:
        cost, peak = _simulate(fmu, point["design"])
        assert cost <= (1 + point["margin"]) * cost_p * (1 + 1e-5)
        assert peak == pytest.approx(point["value"], rel=1e-4)
    # T-opt: the cost at both ends of the coupler's band is within 0.2 % of the centre's
    centre = res["topt"]["design"]
    lower, upper = res["topt"]["tolerances"]["L_coupler"]
    assert lower < 0 < upper
    cost_c, _ = _simulate(fmu, centre)
    for offset in (lower, upper):
        cost, _ = _simulate(fmu, {**centre, "L_coupler": centre["L_coupler"] + offset})
        assert abs(cost - cost_c) <= 0.002 * cost_c * (1 + 1e-3)
