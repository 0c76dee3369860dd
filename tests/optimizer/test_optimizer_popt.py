"""P-opt on the double slider (set A): convergence to a KKT point from the
nominal design, the same optimum with finite-difference gradients (at a
counted extra cost), and with trust-constr."""
import numpy as np
import pytest

from conftest import DOUBLE_SLIDER
from codesign.optimizer import FMURunner
from codesign.optimizer.formulations import tracking_problem
from codesign.optimizer.solve import kkt, solve

DESIGN = ["L", "k", "c", "Kp", "Kd"]
KKT_TOL = 1e-6        # stationarity residual relative to the gradient at the start


@pytest.fixture(scope="module")
def runner(build_fmu):
    with FMURunner(build_fmu(DOUBLE_SLIDER, "lagrange-pd").path) as r:
        yield r


@pytest.fixture(scope="module")
def nominal(runner):
    return {n: float(runner.design_variables[n].start) for n in DESIGN}


@pytest.fixture(scope="module")
def exact(runner, nominal):
    p = tracking_problem(runner, DESIGN).setup()
    return p, solve(p, nominal)


def test_popt_converges_to_a_kkt_point(exact, nominal):
    p, res = exact
    assert res.status == "converged" and res.success, res.message
    J0 = p.evaluate(p.vector(nominal)).values["J"][0]
    assert res.objective < 1e-3 * J0                 # much better tracking than nominal
    k = kkt(p, p.vector(res.design))
    assert k.relative_residual == pytest.approx(res.termination.kkt_residual)
    assert k.relative_residual <= res.termination.kkt_threshold
    # every active bound carries a multiplier well clear of zero (strict complementarity)
    assert k.active and all(m > 10 * k.residual for m in k.multipliers.values()), k.multipliers
    # independently of kkt(): interior variables have a vanishing gradient (relative to
    # the gradient at the start), bound ones the sign that pushes against their bound
    z = p.scale(p.vector(res.design))
    ref = p.objective_ref(p.vector(nominal))
    g = p.jacobian(p.vector(res.design), "J")[0] * p.spans / ref
    g0 = p.jacobian(p.vector(nominal), "J")[0] * p.spans / ref
    for zi, gi in zip(z, g):
        if zi <= 1e-9:
            assert gi > 0
        elif zi >= 1 - 1e-9:
            assert gi < 0
        else:
            assert abs(gi) < KKT_TOL * np.max(np.abs(g0))


@pytest.mark.parametrize("where", ["problem", "solver"])
def test_fd_gradients_reach_the_same_optimum_with_more_simulations(exact, runner, nominal,
                                                                   where):
    """Central differences instead of the sensitivity outputs: of each FMU
    parameter by the problem (what a study does on an FMU without
    sensitivities), or of the scaled functions by the solver; step 1e-4 of
    each variable's scale (CVode's J at rtol 1e-10 is too noisy for 1e-6)."""
    p, res = exact
    if where == "problem":
        pf = tracking_problem(runner, DESIGN, gradients="fd").setup()
        assert pf.gradient_mode == "fd" and "d(J)/d(L)" not in pf.evaluator.outputs
        fd = solve(pf, nominal)
    else:
        pf = tracking_problem(runner, DESIGN).setup()
        fd = solve(pf, nominal, gradients="fd")
    assert fd.success, fd.message
    assert abs(fd.objective - res.objective) < 1e-4 * res.objective
    za, zb = p.scale(p.vector(res.design)), p.scale(p.vector(fd.design))
    assert np.max(np.abs(za - zb)) < 5e-3           # same point, in scaled variables
    assert fd.simulations > 5 * res.simulations
    print(f"\nP-opt exact gradients: {res.simulations} simulations, {res.wall_s:.2f} s; "
          f"finite differences: {fd.simulations} simulations, {fd.wall_s:.2f} s "
          f"({fd.simulations / res.simulations:.1f} x)")


def test_trust_constr_agrees(exact, runner, nominal):
    p, res = exact
    pt = tracking_problem(runner, DESIGN).setup()
    tc = solve(pt, nominal, method="trust-constr")
    assert tc.success, tc.message
    assert abs(tc.objective - res.objective) < 1e-4 * res.objective


def test_progress_callback_reports_iterations(runner, nominal):
    p = tracking_problem(runner, DESIGN).setup()
    seen = []
    res = solve(p, nominal, progress=seen.append, maxiter=5)
    assert len(seen) == res.iterations == 5
    assert all(b.elapsed_s >= a.elapsed_s for a, b in zip(seen, seen[1:]))
    J0 = p.evaluate(p.vector(nominal)).values["J"][0]
    assert all(it.objective < J0 for it in seen) and seen[-1].violation == 0
