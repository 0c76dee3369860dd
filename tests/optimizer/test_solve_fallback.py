"""What solve reports when its solver ends on an infeasible design: the best design
it saw that satisfies every constraint with no violation at all (never one that
exceeds a limit by a rounding), with the status its own numbers give."""
import numpy as np
import pytest

from conftest import DOUBLE_SLIDER
from codesign.optimizer import FMURunner
from codesign.optimizer.formulations import sensitivity_problem, tracking_problem
from codesign.optimizer.objectives import FinalValue
from codesign.optimizer.solve import _Scaled, solve

DESIGN = ["L", "k", "c", "Kp", "Kd"]


@pytest.fixture(scope="module")
def runner(build_fmu):
    with FMURunner(build_fmu(DOUBLE_SLIDER, "lagrange-pd").path, path="auto") as r:
        yield r


@pytest.fixture(scope="module")
def popt(runner):
    nominal = {n: float(runner.design_variables[n].start) for n in DESIGN}
    return solve(tracking_problem(runner, DESIGN, relative_tolerance=1e-7).setup(), nominal)


def test_a_design_over_its_limit_by_a_rounding_is_no_fallback(runner):
    nominal = {n: float(runner.design_variables[n].start) for n in DESIGN}
    J1 = float(runner.simulate(nominal, ["J"], relative_tolerance=1e-7)["J"][-1])
    # a limit the nominal design exceeds by 1e-9 of itself: infeasible, if only just
    p = (tracking_problem(runner, DESIGN, relative_tolerance=1e-7)
         .add_constraint("J <= limit", FinalValue("J"), upper=J1 * (1 - 1e-9), ref=J1).setup())
    x1 = p.vector(nominal)
    s = _Scaled(p, x1, "exact")
    s._point(p.scale(x1))
    assert 0 < p.violation(p.evaluate(x1)) < 1e-8 and s.best is None
    x2 = x1.copy()
    x2[DESIGN.index("Kp")] *= 1.5                  # a better tracking: under the limit
    s._point(p.scale(x2))
    assert s.best is not None and np.array_equal(s.best[1], x2)


def test_an_sopt_cut_short_reports_a_design_within_its_limits(runner, popt):
    p = sensitivity_problem(runner, DESIGN, [("theta", "L")], cost_limit=1.05 * popt.objective,
                            beta_ref=0.02, relative_tolerance=1e-7).setup()
    x0 = p.vector({**popt.design, "beta": 0.0})
    peak = float(np.max(p.evaluate(x0).values["|d(theta)/d(L)| <= beta"]))
    res = solve(p, {**popt.design, "beta": peak * (1 + 1e-6)}, maxiter=3)
    assert res.status == "iteration limit", res.message
    assert res.restarts == ["restarted from the best feasible design the solver saw"]
    assert "the best feasible design it saw is reported" in res.message
    assert all(v <= 0.0 for v in res.constraints.values()), res.constraints
    assert res.feasible and not res.success
