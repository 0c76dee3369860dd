"""Gradient check: every objective and constraint type against
Richardson-extrapolated central finite differences of its values, at a
design that is not an optimum.  The second-order responses (sensitivity and
variability signals, differentiated by FD of the FMU's exact first-order
sensitivities) are also checked against the symmetry of second derivatives,
an estimate that differentiates different outputs in a different direction."""
import numpy as np
import pytest

from conftest import DOUBLE_SLIDER
from codesign.optimizer import FMURunner
from codesign.optimizer.formulations import (sensitivity_problem, tolerance_problem, tolerance_start,
                                    tracking_problem, variability_problem)
from codesign.optimizer.objectives import FinalValue, Samples, SquaredError, sens
from codesign.optimizer.solve import check_gradients

DESIGN = ["L", "k", "c", "Kp", "Kd"]
POINT = {"L": 0.8, "k": 120.0, "c": 15.0, "Kp": 150.0, "Kd": 20.0}
TOL = 1e-5


@pytest.fixture(scope="module")
def runner(build_fmu):
    with FMURunner(build_fmu(DOUBLE_SLIDER, "lagrange-pd").path) as r:
        yield r


def problems(runner):
    # the min-max problems' rows at the output times (continuous=False): their
    # second-order gradient machinery is what is checked here; the rows of the
    # continuous peaks, piecewise smooth, are checked in test_peaks.py
    p = tracking_problem(runner, DESIGN)
    p.add_constraint("theta(t_k)", Samples("theta"), upper=2.0, ref=1.0)     # a state
    p.add_constraint("u(t_k)", Samples("u"), lower=-300.0, upper=300.0, ref=100.0)  # an output
    p.add_constraint("x1(tf)", FinalValue("x1"), upper=2.0)
    s = sensitivity_problem(runner, DESIGN, [("theta", "L"), ("dtheta", "L")],
                            cost_limit=0.05, beta_ref=0.1, continuous=False)
    v = variability_problem(runner, DESIGN, SquaredError("v1", "v1d"), {"L": (-0.01, 0.01)},
                            cost_limit=0.05, beta_ref=1e-3, continuous=False)
    t = tolerance_problem(runner, POINT, ["L"], nominal_cost=0.02)
    return [(p, POINT), (s, {**POINT, "beta": 0.05}), (v, {**POINT, "beta": 1e-3}),
            (t, {"lower_L": -0.02, "upper_L": 0.03})]


def test_every_response_type_matches_finite_differences(runner):
    kinds = set()
    for prob, x in problems(runner):
        prob.setup()
        for c in check_gradients(prob, prob.vector(x)):
            r = dict(prob.responses)[c.name]
            kinds.add(type(getattr(r, "signal", r)).__name__)
            assert c.relative_error < TOL, (prob.name, c)
    assert kinds == {"FinalValue", "Samples", "SensitivitySamples", "Variability", "Linear"}


def test_second_order_gradient_matches_symmetric_estimate(runner):
    """d/dp [d(theta)/d(L)](t_k) from the problem (FD in p of the output
    d(theta)/d(L)) equals d/dL [d(theta)/d(p)](t_k) (FD in L of the outputs
    d(theta)/d(p)): mixed second derivatives commute."""
    s = sensitivity_problem(runner, DESIGN, [("theta", "L")], cost_limit=0.05,
                            beta_ref=0.1, continuous=False).setup()
    x = s.vector({**POINT, "beta": 0.05})
    jac = s.jacobian(x, "|d(theta)/d(L)| <= beta")
    m = jac.shape[0] // 2
    ours = jac[:m, :len(DESIGN)]                    # rows s - beta, design columns
    h = 1e-4 * 2.25
    outs = [sens("theta", p) for p in DESIGN]
    plus = runner.simulate({**POINT, "L": POINT["L"] + h}, outs, relative_tolerance=1e-10)
    minus = runner.simulate({**POINT, "L": POINT["L"] - h}, outs, relative_tolerance=1e-10)
    other = np.column_stack([(plus[o] - minus[o]) / (2 * h) for o in outs])
    err = np.max(np.abs(ours - other)) / np.max(np.abs(other))
    assert err < TOL, err


def test_the_check_detects_a_wrong_gradient(runner):
    class Wrong(FinalValue):
        def param_jacobian(self, traj, x, params):          # d(J)/d(k) in place of d(J)/d(L)
            j = super().param_jacobian(traj, x, params)
            j[0, 0] = j[0, 1]
            return j
    p = tracking_problem(runner, DESIGN)
    p.add_constraint("wrong", Wrong("J"), upper=1.0)
    p.setup()
    checks = {c.name: c.relative_error for c in check_gradients(p, p.vector(POINT))}
    assert checks["J"] < TOL and checks["wrong"] > 1e-2
