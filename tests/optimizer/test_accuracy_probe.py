"""The accuracy probe that the statuses' thresholds come from (optimizer/termination.py):
its errors are the differences to a simulation a hundred times tighter, measured here
without it, and it leaves the runner's account of the problem's own runs as it was."""
import pytest

from conftest import DOUBLE_SLIDER
from codesign.optimizer import FMURunner
from codesign.optimizer.formulations import tracking_problem
from codesign.optimizer.solve import solve
from codesign.optimizer.termination import FEASIBILITY_FLOOR, SAFETY, measure_accuracy

DESIGN = ["L", "k", "c", "Kp", "Kd"]


@pytest.fixture(scope="module")
def runner(build_fmu):
    with FMURunner(build_fmu(DOUBLE_SLIDER, "lagrange-pd").path, path="auto") as r:
        yield r


def test_the_probe_measures_the_difference_to_a_tighter_run(runner):
    nominal = {n: float(runner.design_variables[n].start) for n in DESIGN}
    p = tracking_problem(runner, DESIGN, relative_tolerance=1e-6).setup()
    x = p.vector(nominal)
    acc = measure_accuracy(p, x)
    J6 = runner.simulate(nominal, ["J"], relative_tolerance=1e-6)["J"][-1]
    J8 = runner.simulate(nominal, ["J"], relative_tolerance=1e-8)["J"][-1]
    assert acc.probe == "rtol 1e-08 against 1e-06"
    assert acc.objective_error == pytest.approx(max(abs(J6 - J8) / abs(J6), 1e-8), rel=1e-6)
    assert acc.feasibility_threshold == max(FEASIBILITY_FLOOR, SAFETY * acc.objective_error)
    assert acc.gradient_error > 0
    assert acc.kkt_threshold >= max(SAFETY * acc.gradient_error, acc.objective_error ** 0.5)


def test_the_probe_leaves_the_path_of_the_problems_own_runs(runner):
    """auto picks DOP853 at the probe's rtol 1e-9 and Dormand-Prince at the study's 1e-7:
    a study reports the latter (a probe that changed it once misled the reports)."""
    nominal = {n: float(runner.design_variables[n].start) for n in DESIGN}
    p = tracking_problem(runner, DESIGN, relative_tolerance=1e-7).setup()
    res = solve(p, nominal, maxiter=5)
    assert res.termination.accuracy.probe == "rtol 1e-09 against 1e-07"
    assert runner.last_path == "cs-dopri"
    runner.simulate(nominal, ["J"], relative_tolerance=1e-9)
    assert runner.last_path == "cs-dop853"           # what the probe's own run used
