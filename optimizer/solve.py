"""Solve declared problems with scipy (SLSQP or trust-constr), check KKT
conditions and gradients.

    result = solve(problem, {"L": 1.0, ...}, method="SLSQP", progress=print_progress)

The solver sees scaled variables and scaled functions (problem.py).  A
design whose simulation fails (`SimulationError`) is a *bad point*: the
objective is reported as a large penalty and the constraints as violated,
so the line search steps back; the run goes on and the failure is recorded.
`gradients="fd"` replaces every gradient by central finite differences of
the function values (the reference the exact gradients are measured by).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import optimize

from .problem import DesignProblem, ProblemError, ScreenedDesign
from .runner import SimulationError

__all__ = ["solve", "OptimizationResult", "Iteration", "BadPoint", "kkt", "KKTReport",
           "check_gradients", "reference_jacobian", "GradientCheck", "scaled_bounds"]

METHODS = ("SLSQP", "trust-constr")


@dataclass
class Iteration:
    """One solver iteration, as reported to `progress`.

    Parameters
    ----------
    iteration : int
        Its number, from 1.
    objective : float
        The objective at the iterate, in physical units (nan at a bad point).
    violation : float
        The largest scaled constraint violation (inf at a bad point).
    elapsed_s : float
        The wall time since the solve began, in s.
    simulations : int
        The simulations run since the solve began.
    note : str, optional
        Why the reported point is bad, if it is.
    """
    iteration: int
    objective: float          # physical units
    violation: float          # largest scaled constraint violation
    elapsed_s: float
    simulations: int
    note: str = ""            # e.g. why the reported point is bad


@dataclass
class BadPoint:
    """A design the solver tried whose simulation failed (or that a screen refused).

    Parameters
    ----------
    design : dict
        The design, {design variable: value}.
    message : str
        The failure's message.
    """
    design: dict
    message: str


@dataclass
class OptimizationResult:
    """The outcome of `solve`: the design found, its values, and how it was found.

    Parameters
    ----------
    problem : str
        The problem's name.
    method : str
        The scipy method used.
    gradients : str
        "exact" or "fd".
    design : dict
        The design found, {design variable: value} in physical units.
    objective : float
        The objective there, in physical units.
    constraints : dict
        `optimizer.problem.DesignProblem.constraint_report` there (<= 0: holds).
    values : dict
        Every response's values there.
    success : bool
        The solver converged and the design is feasible.
    feasible : bool
        The design satisfies the constraints (to 1e-6, scaled).
    message : str
        The solver's message (and a note if the best feasible point is reported).
    iterations : int
        The iterations reported (one `progress` call each).
    solver_iterations : int
        scipy's count (SLSQP's may skip a report).
    simulations : int
        The simulations run.
    wall_s : float
        The wall time, in s.
    history : list of Iteration
        Every reported iteration.
    bad_points : list of BadPoint
        The designs tried that did not simulate.
    start : dict
        The start design.
    """
    problem: str
    method: str
    gradients: str
    design: dict
    objective: float
    constraints: dict
    values: dict = field(repr=False)
    success: bool = False
    feasible: bool = False
    message: str = ""
    iterations: int = 0           # iterations reported (one progress call each)
    solver_iterations: int = 0    # scipy's count (SLSQP's can skip a report)
    simulations: int = 0
    wall_s: float = 0.0
    history: list = field(default_factory=list, repr=False)
    bad_points: list = field(default_factory=list, repr=False)
    start: dict = field(default_factory=dict, repr=False)

    def to_dict(self):
        """The result as plain data (arrays as lists), for JSON.

        Returns
        -------
        dict
        """
        d = asdict(self)
        d["values"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                       for k, v in self.values.items()}
        return d

    def to_json(self, **kw):
        """The result as a JSON text.

        Parameters
        ----------
        **kw
            Keyword arguments of `json.dumps` (e.g. ``indent=2``).

        Returns
        -------
        str
        """
        return json.dumps(self.to_dict(), **kw)


def scaled_bounds(problem):
    """The bounds of the scaled variables (a negative ref - ref0 swaps a pair).

    Parameters
    ----------
    problem : optimizer.problem.DesignProblem
        A declared problem.

    Returns
    -------
    tuple of numpy.ndarray
        (lower, upper) in the solver's scaled variables.
    """
    a = np.array([v.scale(v.lower) for v in problem.variables])
    b = np.array([v.scale(v.upper) for v in problem.variables])
    return np.minimum(a, b), np.maximum(a, b)


class _Scaled:
    """The problem as the solver sees it: z -> scaled f, c >= 0, and gradients."""

    def __init__(self, problem: DesignProblem, x0, gradients, fd_step):
        self.p = problem
        self.spans = problem.spans
        self.gradients = gradients
        self.fd_step = fd_step
        self.lo, self.hi = scaled_bounds(problem)
        self.fref = problem.objective_ref(x0)
        self.bad_points = []
        self._c_good = self._gf_good = self._jc_good = None   # at the last good point
        self._worst = 1.0
        self.best = None            # (f, x) of the best feasible point seen
        self.ctol = 1e-6

    def _point(self, z):
        x = self.p.unscale(np.asarray(z, dtype=float))
        try:
            point = self.p.evaluate(x)
        except SimulationError as exc:
            if not self.bad_points or not np.array_equal(self.bad_points[-1][0], x):
                self.bad_points.append((x.copy(), str(exc)))
            return None
        f = float(point.values[self.p.objective.name][0]) / self.fref
        if math.isfinite(f):
            self._worst = max(self._worst, abs(f))
            if self.p.violation(point) <= self.ctol and (self.best is None or f < self.best[0]):
                self.best = (f, x.copy())
        return point

    def f(self, z):
        point = self._point(z)
        if point is None:
            # bad point: a penalty far above anything seen makes the line search step back
            return 1e3 * self._worst
        return float(point.values[self.p.objective.name][0]) / self.fref

    def c(self, z):
        point = self._point(z)
        if point is None:
            # bad point: every constraint violated by at least one (scaled) unit
            return np.minimum(self._c_good, 0.0) - 1.0 if self._c_good is not None else None
        self._c_good = self.p.constraint_rows(point)
        return self._c_good

    def gf(self, z):
        if self.gradients == "fd":
            return self._fd(z, self.f)
        x = self.p.unscale(np.asarray(z, dtype=float))
        try:
            self._gf_good = (self.p.jacobian(x, self.p.objective.name)[0] * self.p.dxdz(x)
                             / self.fref)
        except SimulationError:
            # a gradient asked at a bad point: the last good one (the next trial decides)
            return self._gf_good if self._gf_good is not None else np.zeros(len(self.spans))
        return self._gf_good

    def jc(self, z):
        if self.gradients == "fd":
            return self._fd(z, self.c)
        x = self.p.unscale(np.asarray(z, dtype=float))
        try:
            self._jc_good = self.p.constraint_jacobian_rows(x)
        except SimulationError:
            return self._jc_good
        return self._jc_good

    def _fd(self, z, fun):
        """Central differences in z (one-sided at a bound); values only."""
        z = np.asarray(z, dtype=float)
        cols = []
        for i in range(z.size):
            h = self.fd_step
            zp, zm = z.copy(), z.copy()
            zp[i] = min(z[i] + h, self.hi[i]) if math.isfinite(self.hi[i]) else z[i] + h
            zm[i] = max(z[i] - h, self.lo[i]) if math.isfinite(self.lo[i]) else z[i] - h
            cols.append((np.asarray(fun(zp)) - np.asarray(fun(zm))) / (zp[i] - zm[i]))
        return np.array(cols).T


def solve(problem: DesignProblem, start, *, method="SLSQP", gradients="exact",
          maxiter=300, tol=1e-14, fd_step=1e-4, progress=None) -> OptimizationResult:
    """Optimise a declared problem from a start design with scipy.

    The solver sees scaled variables and functions.  A design whose
    simulation fails is a bad point: a penalty for the objective and violated
    constraints, so the line search steps back; the failure is recorded.  If
    the solver stops on a bad or infeasible point, the best feasible point it
    saw is reported.

    Parameters
    ----------
    problem : optimizer.problem.DesignProblem
        The problem (`setup` is called if needed).
    start : dict
        A start value for every design variable, within its bounds.
    method : {"SLSQP", "trust-constr"}, optional
        The scipy method (default "SLSQP").
    gradients : {"exact", "fd"}, optional
        "exact" (default): the problem's jacobians; "fd": central differences
        of the scaled function values with step `fd_step` (the reference the
        exact gradients are measured by).
    maxiter : int, optional
        The iteration limit (default 300).
    tol : float, optional
        SLSQP's ftol, or trust-constr's gtol and xtol, on the scaled problem
        (default 1e-14).
    fd_step : float, optional
        The step of ``gradients="fd"`` in the scaled variables (default 1e-4).
    progress : callable, optional
        Called with an `Iteration` after every iteration (None: quiet).

    Returns
    -------
    OptimizationResult

    Raises
    ------
    optimizer.errors.ProblemError
        If `method` or `gradients` is unknown, or the start is incomplete or
        outside the bounds.
    optimizer.runner.SimulationError
        If the start design does not simulate, or no design simulates after it.

    Examples
    --------
    >>> from optimizer.formulations import tracking_problem
    >>> p = tracking_problem(fmu_path, ["L", "c"])
    >>> result = solve(p, {"L": 1.0, "c": 10.0})
    >>> result.success, round(result.design["L"], 9), f"{result.design['c']:.4g}"
    (True, 0.25, '28.12')
    >>> kkt(p, p.vector(result.design)).active       # the rod as short as allowed
    ['L >= 0.25']
    >>> p.close()
    """
    if method not in METHODS:
        raise ProblemError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if gradients not in ("exact", "fd"):
        raise ProblemError(f"gradients must be 'exact' or 'fd', not {gradients!r}")
    if problem.evaluator is None:
        problem.setup()
    x0 = problem.vector(start)
    problem.check_start(x0)
    sims0 = problem.simulations
    t0 = time.perf_counter()
    try:
        problem.evaluate(x0)
    except SimulationError as exc:
        raise SimulationError(f"{problem.name}: the start design does not simulate ({exc})") \
            from None
    s = _Scaled(problem, x0, gradients, fd_step)
    z0 = problem.scale(x0)
    bounds = optimize.Bounds(s.lo, s.hi)
    history = []

    def record(zk):
        x = problem.unscale(np.asarray(zk, dtype=float))
        note = ""
        try:
            point = problem.evaluate(x)
            f, viol = float(point.values[problem.objective.name][0]), problem.violation(point)
        except SimulationError as exc:
            # SLSQP reports the trial point of its next line search: a bad one is
            # refused there and the step shortened
            f, viol = math.nan, math.inf
            note = "bad trial point (screened)" if isinstance(exc, ScreenedDesign) \
                else "bad trial point (simulation failed)"
        it = Iteration(len(history) + 1, f, viol, time.perf_counter() - t0,
                       problem.simulations - sims0, note)
        history.append(it)
        if progress is not None:
            progress(it)

    if method == "SLSQP":
        cons = [{"type": "ineq", "fun": s.c, "jac": s.jc}] if problem.constraints else []
        res = optimize.minimize(s.f, z0, jac=s.gf, method="SLSQP", bounds=bounds,
                                constraints=cons,
                                options={"maxiter": maxiter, "ftol": tol},
                                callback=lambda intermediate_result: record(intermediate_result.x))
        nit = int(res.nit)
    else:
        cons = []
        if problem.constraints:
            cons = [optimize.NonlinearConstraint(s.c, 0.0, np.inf, jac=s.jc,
                                                 hess=optimize.BFGS())]
        res = optimize.minimize(s.f, z0, jac=s.gf, hess=optimize.BFGS(), method="trust-constr",
                                bounds=bounds, constraints=cons,
                                options={"maxiter": maxiter, "gtol": tol, "xtol": tol,
                                         "verbose": 0},
                                callback=lambda intermediate_result: record(intermediate_result.x))
        nit = int(res.nit)

    x = np.clip(problem.unscale(res.x), [v.lower for v in problem.variables],
                [v.upper for v in problem.variables])
    point = s._point(problem.scale(x))
    message = str(res.message)
    if (point is None or problem.violation(point) > s.ctol) and s.best is not None:
        # the solver stopped on a bad or infeasible point: report the best feasible one
        x = s.best[1]
        point = problem.evaluate(x)
        message += " (final point bad or infeasible: best feasible point reported)"
    elif point is None:
        raise SimulationError(f"{problem.name}: no design simulated after the start")
    feasible = problem.violation(point) <= s.ctol
    result = OptimizationResult(
        problem=problem.name, method=method, gradients=gradients,
        design=problem.as_dict(x), objective=float(point.values[problem.objective.name][0]),
        constraints=problem.constraint_report(point),
        values={k: v.copy() for k, v in point.values.items()},
        success=bool(res.success) and feasible, feasible=feasible, message=message,
        iterations=len(history), solver_iterations=nit,
        simulations=problem.simulations - sims0,
        wall_s=time.perf_counter() - t0, history=history,
        bad_points=[BadPoint(problem.as_dict(bx), msg) for bx, msg in s.bad_points],
        start=problem.as_dict(x0))
    return result


# ---- optimality and gradient checks ------------------------------------------------------

@dataclass
class KKTReport:
    """First-order optimality at a design: the stationarity residual and the multipliers.

    Parameters
    ----------
    residual : float
        ||grad f - sum lambda_i grad c_i||_inf in the scaled problem.
    gradient_norm_start : float
        ||grad f||_inf at the start (or at the design, without a start).
    relative_residual : float
        residual / gradient_norm_start.
    active : list of str
        The active bounds and constraint rows, as labels such as "L >= 0.25".
    multipliers : dict
        {active label: multiplier >= 0}.
    projected_gradient : numpy.ndarray
        The residual vector.
    """
    residual: float            # || grad f - sum lambda grad c ||_inf (scaled)
    gradient_norm_start: float
    relative_residual: float   # residual / ||grad f(start)||_inf
    active: list               # names of the active bounds / constraint blocks
    multipliers: dict          # active name -> multiplier (>= 0)
    projected_gradient: np.ndarray


def kkt(problem: DesignProblem, x, start=None, *, active_tol=1e-6) -> KKTReport:
    """Check first-order optimality at x in the scaled problem.

    Active bounds (z within `active_tol` of a bound) and active constraint
    rows (scaled c <= `active_tol`) enter grad f = sum lambda_i grad c_i with
    lambda_i >= 0, solved by non-negative least squares.

    Parameters
    ----------
    problem : optimizer.problem.DesignProblem
        A set-up problem.
    x : array_like
        The physical design vector.
    start : array_like, optional
        The start vector: the objective's scale, and the gradient the residual
        is relative to.
    active_tol : float, optional
        The activity threshold in scaled units (default 1e-6).

    Returns
    -------
    KKTReport
    """
    x = np.asarray(x, dtype=float)
    spans = problem.dxdz(x)
    fref = problem.objective_ref(start if start is not None else x)
    g = problem.jacobian(x, problem.objective.name)[0] * spans / fref
    z = problem.scale(x)
    cols, names = [], []
    los, his = scaled_bounds(problem)
    for i, v in enumerate(problem.variables):
        lo, hi = los[i], his[i]
        at_lo, at_hi = ((f"{v.name} >= {v.lower:g}", f"{v.name} <= {v.upper:g}") if v.span > 0
                        else (f"{v.name} <= {v.upper:g}", f"{v.name} >= {v.lower:g}"))
        e = np.zeros(len(z))
        if math.isfinite(lo) and z[i] - lo <= active_tol:
            e[i] = 1.0
            cols.append(e)
            names.append(at_lo)
        elif math.isfinite(hi) and hi - z[i] <= active_tol:
            e[i] = -1.0
            cols.append(e)
            names.append(at_hi)
    if problem.constraints:
        point = problem.evaluate(x)
        rows = problem.constraint_rows(point)
        jac = problem.constraint_jacobian_rows(x)
        labels = []
        for c in problem.constraints:
            m = point.values[c.name].size
            if c.upper is not None:
                labels += [f"{c.name} <= {c.upper:g}"] * m
            if c.lower is not None:
                labels += [f"{c.name} >= {c.lower:g}"] * m
        for k in np.flatnonzero(rows <= active_tol):
            cols.append(jac[k])
            names.append(labels[k])
    if cols:
        G = np.array(cols).T
        lam, _ = optimize.nnls(G, g)
        r = g - G @ lam
    else:
        lam, r = np.zeros(0), g
    multipliers = {}
    for n, l in zip(names, lam):
        multipliers[n] = multipliers.get(n, 0.0) + float(l)
    g0 = g
    if start is not None:
        xs = np.asarray(start, float)
        g0 = problem.jacobian(xs, problem.objective.name)[0] * problem.dxdz(xs) / fref
    gn = float(np.max(np.abs(g0)))
    res = float(np.max(np.abs(r)))
    return KKTReport(res, gn, res / gn if gn else res, list(dict.fromkeys(names)),
                     multipliers, r)


@dataclass
class GradientCheck:
    """How one response's gradient compares with its reference.

    Parameters
    ----------
    name : str
        The response's name.
    kind : str
        "exact" or "second-order FD" (a response built from sensitivities).
    relative_error : float
        max |gradient - reference| / `largest`.
    largest : float
        The largest entry of the reference that comes through the simulation.
    """
    name: str
    kind: str                  # 'exact' or 'second-order FD'
    relative_error: float      # max |exact - reference| / max |reference|
    largest: float


def reference_jacobian(problem, x, name, step=1e-3):
    """Richardson-extrapolated central differences of a response, error O(h^4).

    (4 D(h/2) - D(h)) / 3 of the response's values in the scaled variables,
    converted to physical units: an independent reference for
    `optimizer.problem.DesignProblem.jacobian`.

    Parameters
    ----------
    problem : optimizer.problem.DesignProblem
        A set-up problem.
    x : array_like
        The physical design vector.
    name : str
        The objective's or a constraint's name.
    step : float, optional
        h in the scaled variables (default 1e-3).

    Returns
    -------
    numpy.ndarray
        Shape (number of values, number of design variables), physical units.
    """
    x = np.asarray(x, dtype=float)
    z = problem.scale(x)
    spans = problem.dxdz(x)

    def d(h):
        cols = []
        for i in range(z.size):
            zp, zm = z.copy(), z.copy()
            zp[i] += h
            zm[i] -= h
            vp = problem.evaluate(problem.unscale(zp)).values[name]
            vm = problem.evaluate(problem.unscale(zm)).values[name]
            cols.append((vp - vm) / (2 * h) / spans[i])
        return np.array(cols).T
    ref = (4 * d(step / 2) - d(step)) / 3
    problem.evaluate(x)
    return ref


def check_gradients(problem: DesignProblem, x, *, step=1e-3):
    """Compare every response's gradient with `reference_jacobian`.

    The error is relative to the largest entry of the reference that comes
    through the simulation: a direct, trivially exact dependence on the design
    vector (the -1 of beta in an epigraph row) is left out of the scale, so it
    cannot hide an error in the sensitivity part.

    Parameters
    ----------
    problem : optimizer.problem.DesignProblem
        A set-up problem.
    x : array_like
        The physical design vector.
    step : float, optional
        The reference's step in the scaled variables (default 1e-3).

    Returns
    -------
    list of GradientCheck
        One per response, the objective first.

    Examples
    --------
    >>> from optimizer.formulations import tracking_problem
    >>> p = tracking_problem(fmu_path, ["L", "Kp"])
    >>> [(c.name, c.kind, c.relative_error < 1e-5)
    ...  for c in check_gradients(p, p.vector({"L": 1.0, "Kp": 100.0}))]
    [('J', 'exact', True)]
    >>> p.close()
    """
    x = np.asarray(x, dtype=float)
    out = []
    for name, r in problem.responses:
        exact = problem.jacobian(x, name).copy()
        ref = reference_jacobian(problem, x, name, step)
        direct = r.x_jacobian(problem.as_dict(x), problem.names, ref.shape[0])
        through = ref - direct if direct is not None and r.case is not None else ref
        scale = float(np.max(np.abs(through))) or float(np.max(np.abs(ref))) or 1.0
        err = float(np.max(np.abs(exact - ref))) / scale
        out.append(GradientCheck(name, "second-order FD" if r.second_order else "exact",
                                 err, scale))
    return out
