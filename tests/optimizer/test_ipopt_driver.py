"""The IPOPT back end (optimizer/ipopt_driver.py), against independent references.

- HS071 (Hock & Schittkowski 1981, problem 71; the example of IPOPT's own
  documentation): the published optimum and multipliers, and stationarity of
  IPOPT's Lagrangian recomputed here from the problem's own derivatives.
- A bound-constrained quadratic: the reference is the exact solution found
  by enumerating every active set (a linear solve each).
- An active nonlinear inequality, alone and with an active bound: the closed
  KKT points and multipliers of the unit disk's point nearest (2, 2).
- The iteration limit is reported as such; the callback gets every iterate
  (restoration-phase ones too); IPOPT prints nothing.
- A function that raises: the same exception object reaches the caller and
  nothing is called after it.  A function that is nan (inf, a penalty) in a
  region: IPOPT steps back and reaches the optimum, with nan also past a
  band of failures across its path.
- Without cyipopt, `require` gives the one line that names the extra.
- On a real FMU (the hand-written oscillator of tests/third_party): P-opt of
  its damping through solve.py's scaled problem reaches the closed form
  c* = sqrt(k), also with a screen that makes a band of designs bad points.
"""
import itertools
import math
import sys

try:
    import tomllib
except ImportError:          # Python 3.10
    import tomli as tomllib

import numpy as np
import pytest

from conftest import ROOT
from codesign.optimizer import ipopt_driver
from codesign.optimizer.errors import ProblemError
from codesign.optimizer.ipopt_driver import minimize

pytestmark = pytest.mark.skipif(not ipopt_driver.available(), reason="cyipopt not installed")


def rosenbrock(z):
    return (1 - z[0]) ** 2 + 100 * (z[1] - z[0] ** 2) ** 2


def rosenbrock_gradient(z):
    return np.array([-2 * (1 - z[0]) - 400 * z[0] * (z[1] - z[0] ** 2),
                     200 * (z[1] - z[0] ** 2)])


# ---- HS071 ------------------------------------------------------------------------------
# min x0 x3 (x0 + x1 + x2) + x2  s.t.  x0 x1 x2 x3 >= 25,  sum x^2 = 40,  1 <= x <= 5;
# the equality as two inequalities (the driver takes c(z) >= 0)

def hs071_f(x):
    return x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2]


def hs071_grad(x):
    return np.array([x[3] * (2 * x[0] + x[1] + x[2]), x[0] * x[3], x[0] * x[3] + 1.0,
                     x[0] * (x[0] + x[1] + x[2])])


def hs071_c(x):
    return np.array([np.prod(x) - 25.0, 40.0 - x @ x, x @ x - 40.0])


def hs071_jac(x):
    return np.array([np.prod(x) / x, -2 * x, 2 * x])


def hs071_kkt_point():
    """HS071's KKT point by a second formulation: x0 at its lower bound 1 and Newton
    (fsolve) on the stationarity of x1..x3 and the two active constraints."""
    from scipy.optimize import fsolve

    def equations(u):
        x, (lam_prod, lam_sum) = np.concatenate([[1.0], u[:3]]), u[3:]
        # grad f = lam_prod grad(prod x) + lam_sum grad(sum x^2)
        r = hs071_grad(x) - lam_prod * np.prod(x) / x - lam_sum * 2 * x
        return np.concatenate([r[1:], [np.prod(x) - 25.0, x @ x - 40.0]])
    u = fsolve(equations, [4.7, 3.8, 1.4, 0.5, -0.2], xtol=1e-14)
    assert np.max(np.abs(equations(u))) < 1e-12
    x = np.concatenate([[1.0], u[:3]])
    bound_multiplier = (hs071_grad(x) - u[3] * np.prod(x) / x - u[4] * 2 * x)[0]
    return x, u[3], u[4], bound_multiplier


def test_hs071_reaches_the_published_optimum():
    r = minimize(hs071_f, hs071_grad, [1.0, 5.0, 5.0, 1.0], [1.0] * 4, [5.0] * 4,
                 hs071_c, hs071_jac, maxiter=100, tol=1e-10)
    assert r.success and r.status == 0 and not r.iteration_limit
    assert r.message.startswith("Solve_Succeeded")
    # Hock & Schittkowski's x* and f*, to the 7 digits published
    assert r.x == pytest.approx([1.0, 4.7429994, 3.8211503, 1.3794082], abs=5e-7)
    assert r.fun == pytest.approx(17.0140173, abs=1e-7)
    # the KKT point to full precision, and its multipliers; IPOPT's signs: L = f + mult_g.c
    x, lam_prod, lam_sum, bound_multiplier = hs071_kkt_point()
    assert r.x == pytest.approx(x, abs=1e-8)
    assert r.mult_g[0] == pytest.approx(-lam_prod, abs=1e-8)     # -0.552294 in IPOPT's docs
    # the two halves of the equality share its multiplier (0.161469 in IPOPT's docs)
    assert r.mult_g[1] - r.mult_g[2] == pytest.approx(lam_sum, abs=1e-8)
    assert r.mult_x_L[0] == pytest.approx(bound_multiplier, abs=1e-8)   # 1.087871
    # stationarity of IPOPT's Lagrangian, from the problem's own derivatives
    residual = (hs071_grad(r.x) + hs071_jac(r.x).T @ r.mult_g - r.mult_x_L + r.mult_x_U)
    assert np.max(np.abs(residual)) < 1e-8
    assert r.constraints == pytest.approx(hs071_c(r.x), abs=1e-12)
    assert r.nfev > 0 and r.njev > 0 and r.ncev > 0 and r.ncjev > 0


# ---- a bound-constrained quadratic ------------------------------------------------------

A = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, -1.0], [0.5, -1.0, 2.0]])
B = np.array([9.0, -6.0, 1.0])
LO, HI = np.array([0.0, -1.0, -2.0]), np.array([2.0, 1.0, 2.0])


def quadratic(z):
    return 0.5 * z @ A @ z - B @ z


def quadratic_gradient(z):
    return A @ z - B


def box_qp_by_active_sets():
    """The minimiser of the convex quadratic on the box: the one active set whose
    free-variable solve is inside the box and whose bound multipliers are >= 0."""
    n = len(B)
    found = []
    for choice in itertools.product(("free", "lo", "hi"), repeat=n):
        z = np.where(np.array(choice) == "lo", LO, np.where(np.array(choice) == "hi", HI, 0.0))
        free = [i for i in range(n) if choice[i] == "free"]
        if free:
            fixed = [i for i in range(n) if i not in free]
            rhs = B[free] - A[np.ix_(free, fixed)] @ z[fixed]
            z[free] = np.linalg.solve(A[np.ix_(free, free)], rhs)
        g = A @ z - B
        inside = np.all(z >= LO - 1e-12) and np.all(z <= HI + 1e-12)
        signs = all(g[i] >= 0 for i in range(n) if choice[i] == "lo") and \
            all(g[i] <= 0 for i in range(n) if choice[i] == "hi")
        if inside and signs:
            found.append((z, g, choice))
    assert len(found) == 1, found            # strictly convex: one KKT point
    return found[0]


def test_bound_constrained_quadratic_matches_the_active_set_solution():
    z_ref, g_ref, choice = box_qp_by_active_sets()
    assert set(choice) == {"free", "lo", "hi"}          # the test exercises both bounds
    r = minimize(quadratic, quadratic_gradient, np.zeros(3), LO, HI, maxiter=100, tol=1e-10)
    assert r.success
    assert r.x == pytest.approx(z_ref, abs=1e-8)
    assert np.all(r.x >= LO) and np.all(r.x <= HI)
    # bound multipliers: grad f = mult_x_L - mult_x_U
    for i, kind in enumerate(choice):
        if kind == "lo":
            assert r.mult_x_L[i] == pytest.approx(g_ref[i], abs=1e-7)
        elif kind == "hi":
            assert r.mult_x_U[i] == pytest.approx(-g_ref[i], abs=1e-7)
    assert r.ncev == 0 and r.constraints.size == 0


# ---- an active nonlinear inequality -----------------------------------------------------

def nearest_to_22(z):
    return (z[0] - 2) ** 2 + (z[1] - 2) ** 2


def nearest_to_22_gradient(z):
    return 2 * (np.asarray(z) - 2)


def unit_disk(z):
    return np.array([1.0 - z @ z])


def unit_disk_jacobian(z):
    return -2 * np.asarray(z)[None, :]


def test_active_nonlinear_inequality_matches_the_kkt_point():
    # the disk alone: z* = (1, 1)/sqrt(2); 2 (z - 2) = -2 lambda z gives lambda = 2 sqrt(2) - 1
    r = minimize(nearest_to_22, nearest_to_22_gradient, [0.0, -0.5], [-3.0, -3.0], [3.0, 3.0],
                 unit_disk, unit_disk_jacobian, maxiter=100, tol=1e-10)
    assert r.success
    assert r.x == pytest.approx([1 / math.sqrt(2)] * 2, abs=1e-8)
    assert r.multipliers[0] == pytest.approx(2 * math.sqrt(2) - 1, rel=1e-7)
    assert r.mult_g[0] == pytest.approx(-(2 * math.sqrt(2) - 1), rel=1e-7)
    assert unit_disk(r.x)[0] >= -1e-9


def test_active_nonlinear_inequality_and_bound_match_the_kkt_point():
    # with z1 <= 1/2: z* = (sqrt(3)/2, 1/2); grad f = lambda grad c - mu e1 gives
    # lambda = 4/sqrt(3) - 1, mu = 3 - lambda
    r = minimize(nearest_to_22, nearest_to_22_gradient, [0.0, 0.0], [-3.0, -3.0], [3.0, 0.5],
                 unit_disk, unit_disk_jacobian, maxiter=100, tol=1e-10)
    lam = 4 / math.sqrt(3) - 1
    assert r.success
    assert r.x == pytest.approx([math.sqrt(3) / 2, 0.5], abs=1e-8)
    assert r.multipliers[0] == pytest.approx(lam, rel=1e-7)
    assert r.mult_x_U[1] == pytest.approx(3 - lam, rel=1e-7)
    assert r.mult_x_U[0] == pytest.approx(0.0, abs=1e-8)
    assert np.all(r.x <= [3.0, 0.5])                  # the bound is not relaxed


# ---- iterations, callback, output ---------------------------------------------------------

def test_the_iteration_limit_is_reported_as_such():
    r = minimize(rosenbrock, rosenbrock_gradient, [-1.2, 1.0], [-2.0, -2.0], [2.0, 2.0],
                 maxiter=3, tol=1e-10)
    assert r.status == -1 and r.iteration_limit and not r.success
    assert r.nit == 3
    assert r.message.startswith("Maximum_Iterations_Exceeded")
    full = minimize(rosenbrock, rosenbrock_gradient, [-1.2, 1.0], [-2.0, -2.0], [2.0, 2.0],
                    maxiter=200, tol=1e-10)
    assert full.success and not full.iteration_limit and full.nit > 3
    assert full.x == pytest.approx([1.0, 1.0], abs=1e-8)


def test_success_and_the_iteration_limit_follow_ipopts_status():
    box = dict(lo=[-2.0, -2.0], hi=[2.0, 2.0], maxiter=200)
    # an unreachable tol, and "acceptable" after one iteration at 1e-2: status 1, a success
    acceptable = minimize(rosenbrock, rosenbrock_gradient, [-1.2, 1.0], tol=1e-30,
                          options={"acceptable_tol": 1e-2, "acceptable_iter": 1}, **box)
    assert acceptable.status == 1 and acceptable.success and not acceptable.iteration_limit
    assert acceptable.message.startswith("Solved_To_Acceptable_Level")
    # a nan gradient: IPOPT stops at once (invalid number), neither
    invalid = minimize(rosenbrock, lambda z: np.full(2, math.nan), [-1.2, 1.0], tol=1e-8, **box)
    assert invalid.status == -13 and not invalid.success and not invalid.iteration_limit
    assert invalid.message.startswith("Invalid_Number_Detected")


class Recorder:
    """Wraps a function and keeps every point it is called at."""

    def __init__(self, function):
        self.function, self.points = function, []

    def __call__(self, z):
        self.points.append(np.array(z))
        return self.function(z)

    def saw(self, z):
        return any(np.array_equal(z, p) for p in self.points)


def test_the_callback_gets_every_iterate():
    fun = Recorder(rosenbrock)
    iterates = []
    r = minimize(fun, rosenbrock_gradient, [-1.2, 1.0], [-2.0, -2.0], [2.0, 2.0],
                 maxiter=200, tol=1e-10, callback=iterates.append)
    assert r.success
    assert len(iterates) == r.nit                     # once per iteration, not at the start
    assert all(fun.saw(z) for z in iterates)          # each an evaluated, accepted point
    assert not np.array_equal(iterates[0], [-1.2, 1.0])
    assert np.array_equal(iterates[-1], r.x)
    assert len({tuple(z) for z in iterates}) == len(iterates)
    # IPOPT asks again at one point (a rejected trial, up to five times): asked once
    assert r.nfev == len(fun.points)
    assert not any(np.array_equal(a, b) for a, b in zip(fun.points, fun.points[1:]))


def test_the_callback_gets_restoration_iterates():
    # a disk nobody reaches together with z1^3 >= 1/2: IPOPT's restoration phase ends in
    # "infeasible"; its iterates are points of the original problem too
    cons = Recorder(lambda z: np.array([0.01 - (z[0] - 1) ** 2 - z[1] ** 2, z[1] ** 3 - 0.5]))
    iterates = []
    r = minimize(lambda z: z @ z, lambda z: 2 * z, [-3.0, -3.0], [-5.0, -5.0], [5.0, 5.0],
                 cons, lambda z: np.array([[-2 * (z[0] - 1), -2 * z[1]], [0.0, 3 * z[1] ** 2]]),
                 maxiter=200, tol=1e-8, callback=iterates.append)
    assert r.status == 2 and not r.success and not r.iteration_limit   # infeasible
    assert len(iterates) == r.nit > 0
    assert all(z.shape == (2,) and cons.saw(z) for z in iterates)


def test_ipopt_prints_nothing(capfd):
    minimize(hs071_f, hs071_grad, [1.0, 5.0, 5.0, 1.0], [1.0] * 4, [5.0] * 4,
             hs071_c, hs071_jac, maxiter=100, tol=1e-8)
    out, err = capfd.readouterr()                     # the C library's streams too
    assert out == "" and err == ""


# ---- errors and bad points ----------------------------------------------------------------

class Boom(Exception):
    pass


@pytest.mark.parametrize("where", ["fun", "grad", "cons", "cons_jac", "callback",
                                   "fun at the start", "cons at the start"])
def test_an_exception_reaches_the_caller_and_stops_every_call(where):
    state = {"calls": 0, "after": 0, "raised": None}

    def guarded(name, function):
        def wrapped(z):
            if state["raised"] is not None:
                state["after"] += 1
            state["calls"] += 1
            if where == f"{name} at the start" or (where == name and state["calls"] > 12):
                state["raised"] = Boom(f"{name} failed")
                raise state["raised"]
            return function(z)
        return wrapped

    with pytest.raises(Boom) as info:
        minimize(guarded("fun", rosenbrock), guarded("grad", rosenbrock_gradient),
                 [-0.5, 0.5], [-2.0, -2.0], [2.0, 2.0],
                 guarded("cons", lambda z: np.array([1.62 - z @ z])),
                 guarded("cons_jac", lambda z: -2 * z[None, :]), maxiter=300, tol=1e-10,
                 callback=guarded("callback", lambda z: None))
    assert info.value is state["raised"]               # the same object, its traceback
    assert state["after"] == 0                         # no simulation after the error


def test_a_wrong_shape_is_a_clear_error():
    with pytest.raises(ValueError, match=r"grad returned an array of shape \(3,\), not \(2,\)"):
        minimize(rosenbrock, lambda z: np.zeros(3), [0.0, 0.0], [-1.0, -1.0], [1.0, 1.0],
                 maxiter=10, tol=1e-8)
    with pytest.raises(ProblemError, match="cons needs its Jacobian cons_jac"):
        minimize(rosenbrock, rosenbrock_gradient, [0.0, 0.0], [-1.0, -1.0], [1.0, 1.0],
                 cons=unit_disk, maxiter=10, tol=1e-8)


def failing_beyond(z0_limit, value):
    """Rosenbrock's function, failing (`value`) where z0 > z0_limit: the full step
    from (-1.2, 1) overshoots into that region first."""
    def f(z):
        return value(z) if z[0] > z0_limit else rosenbrock(z)
    return Recorder(f)


@pytest.mark.parametrize("signal", ["nan", "inf", "penalty"])
def test_a_function_that_fails_in_a_region_steps_back_to_the_optimum(signal):
    worst = [1.0]

    def bad(z):
        if signal == "penalty":                      # solve.py's scheme for scipy
            return 1e3 * worst[0]
        return math.nan if signal == "nan" else math.inf

    fun = failing_beyond(1.02, bad)
    iterates = []
    r = minimize(fun, rosenbrock_gradient, [-1.2, 1.0], [-2.0, -2.0], [2.0, 2.0],
                 maxiter=200, tol=1e-10, callback=iterates.append)
    hits = [z for z in fun.points if z[0] > 1.02]
    assert hits, "the test's failure region was never tried"
    assert r.success and r.x == pytest.approx([1.0, 1.0], abs=1e-8)
    assert all(z[0] <= 1.02 for z in iterates)       # no bad point is ever an iterate
    assert r.bad_evaluations == (0 if signal == "penalty" else len(hits))


def test_nan_gets_past_a_region_of_failures_across_the_path():
    # Rosenbrock's valley from (-1.2, 1) to (1, 1) crosses the band 0.2 < z0 < 0.5: only a
    # step that jumps the band gets through (the module docstring's comparison)
    fun = Recorder(lambda z: math.nan if 0.2 < z[0] < 0.5 else rosenbrock(z))
    r = minimize(fun, rosenbrock_gradient, [-1.2, 1.0], [-2.0, -2.0], [2.0, 2.0],
                 maxiter=300, tol=1e-10)
    assert r.success and r.x == pytest.approx([1.0, 1.0], abs=1e-8)
    assert r.bad_evaluations == sum(0.2 < z[0] < 0.5 for z in fun.points) > 0


def test_constraints_that_fail_in_a_region_step_back_to_the_optimum():
    # Rosenbrock in the disk |z|^2 <= 1.62, c nan (or None, solve.py's answer before any good
    # point) where z1 > 1.1: the optimum (0.931465, 0.867394) is on the circle
    r2 = 1.62
    for bad in (lambda z: np.array([math.nan]), lambda z: None):
        cons = Recorder(lambda z, bad=bad: bad(z) if z[1] > 1.1 else np.array([r2 - z @ z]))
        r = minimize(rosenbrock, rosenbrock_gradient, [-0.5, 0.5], [-2.0, -2.0], [2.0, 2.0],
                     cons, unit_disk_jacobian, maxiter=300, tol=1e-10)
        hits = [z for z in cons.points if z[1] > 1.1]
        assert hits and r.bad_evaluations == len(hits)
        assert r.success
        # on the circle z0^2 + z1^2 = r2 where grad f is parallel to z (the KKT point)
        z = r.x
        assert z @ z == pytest.approx(r2, abs=1e-8)
        g = rosenbrock_gradient(z)
        assert g[0] * z[1] - g[1] * z[0] == pytest.approx(0.0, abs=1e-7)
        assert g @ z < 0                              # the constraint pushes outward: active


# ---- without cyipopt ----------------------------------------------------------------------

def test_without_cyipopt_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "cyipopt", None)       # import cyipopt -> ImportError
    assert not ipopt_driver.available()
    expected = ('method \'IPOPT\' needs cyipopt, which is not installed: '
                'pip install "codesign-fmi[ipopt]"')
    with pytest.raises(ProblemError) as info:
        ipopt_driver.require()
    assert str(info.value) == expected
    with pytest.raises(ProblemError, match=r"needs cyipopt"):
        minimize(rosenbrock, rosenbrock_gradient, [0.0, 0.0], [-1.0, -1.0], [1.0, 1.0],
                 maxiter=10, tol=1e-8)
    # the extra the message names exists, and installs the binding the test extra has too
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert any(req.startswith("cyipopt-wheels") for req in extras["ipopt"])
    assert any(req.startswith("cyipopt-wheels") for req in extras["test"])


def test_an_ipopt_older_than_3_14_is_refused_by_name(monkeypatch):
    import cyipopt
    monkeypatch.setattr(cyipopt, "IPOPT_VERSION", (3, 11, 9))   # Debian 12's system Ipopt
    assert not ipopt_driver.available()
    with pytest.raises(ProblemError) as info:
        ipopt_driver.require()
    assert str(info.value) == (
        "method 'IPOPT' needs Ipopt 3.14 or newer; cyipopt is built on Ipopt 3.11.9: "
        'pip install "codesign-fmi[ipopt]" (wheels with their own Ipopt) instead')
    monkeypatch.setattr(cyipopt, "IPOPT_VERSION", (3, 14, 0))
    assert ipopt_driver.require() is cyipopt


# ---- on a real FMU ------------------------------------------------------------------------

K = 4.0


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    from third_party.build import build_oscillator_fmu
    return build_oscillator_fmu(tmp_path_factory.mktemp("oscillator"))


@pytest.mark.parametrize("screened", [None, (2.3, 3.0)], ids=["plain", "bad band"])
def test_popt_of_the_oscillator_reaches_the_closed_form_optimum(oscillator, screened):
    from codesign.optimizer import DesignProblem, FinalValue
    from codesign.optimizer.solve import _Scaled

    problem = (DesignProblem(oscillator, name="popt", fixed={"k": K})
               .add_design_var("c", 0.2, 10.0).add_objective("J", FinalValue("J")))
    if screened:
        # designs in the band are bad points (a ScreenedDesign, as a failed simulation):
        # the first steps from c = 0.5 overshoot into it
        problem.add_screen("band", lambda d: "in the band"
                           if screened[0] < d["c"] < screened[1] else None)
    problem.setup()
    try:
        x0 = problem.vector({"c": 0.5})
        problem.evaluate(x0)
        scaled = _Scaled(problem, x0, "exact")      # FD gradients: the FMU has none
        iterates = []
        r = minimize(scaled.f, scaled.gf, problem.scale(x0), scaled.lo, scaled.hi,
                     maxiter=100, tol=1e-10, callback=iterates.append)
        c = problem.unscale(r.x)[0]
        # J(inf) = c / (2k) + 1 / (2c): least at c = sqrt(k), J = 1/sqrt(k)
        assert r.success
        assert c == pytest.approx(math.sqrt(K), rel=1e-5)
        assert r.fun * scaled.fref == pytest.approx(1 / math.sqrt(K), rel=1e-8)
        assert len(iterates) == r.nit
        if screened:
            assert scaled.bad_points, "the band was never tried"
            assert all(not screened[0] < problem.unscale(z)[0] < screened[1] for z in iterates)
        else:
            assert not scaled.bad_points
    finally:
        problem.close()
