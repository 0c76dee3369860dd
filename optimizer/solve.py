"""Solve declared problems (SLSQP, trust-constr or IPOPT), decide how each solve
ended, and check gradients.

    result = solve(problem, {"L": 1.0, ...}, method="SLSQP", progress=print_progress)
    result.status          # converged | infeasible | iteration limit | stalled

The solver sees scaled variables and scaled functions (problem.py).  A
design whose simulation fails (`SimulationError`) is a *bad point*: the
objective is reported as a large penalty and the constraints as violated,
so the line search steps back; the run goes on and the failure is recorded.
`gradients="fd"` replaces every gradient by central finite differences of
the function values (the reference the exact gradients are measured by).

The status is the project's, not the solver's (termination.py): the end
design is simulated again at a tighter tolerance to measure the error of
its values and gradients, and the first-order optimality residual and the
constraint violation are compared with thresholds derived from it.  A solve
that ends on an infeasible design restarts once from the best feasible
iterate, else from the end of a search for the least violation; only when
that search finds no feasible design is the result "infeasible", reported
at the least-violation design.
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
from .termination import (KKTReport, Termination, classify, effective_relative_tolerance,
                          fd_step_for, kkt, measure_accuracy, measured_curvature,
                          scaled_bounds)

# kkt, KKTReport and scaled_bounds live in termination.py; imported here for older callers
__all__ = ["solve", "OptimizationResult", "Iteration", "BadPoint", "check_gradients",
           "reference_jacobian", "GradientCheck", "check_method", "METHODS",
           "DEFAULT_TOLERANCES", "RUNS", "NoProgress", "HELD_MESSAGE"]

METHODS = ("SLSQP", "trust-constr", "IPOPT")
# the solvers' own stopping tolerances on the scaled problem when none is given:
# SLSQP's ftol (tight: the status is decided afterwards, so stopping late costs a few
# iterations, stopping early a wrong answer), trust-constr's gtol and xtol, IPOPT's tol
DEFAULT_TOLERANCES = {"SLSQP": 1e-14, "trust-constr": 1e-14, "IPOPT": 1e-8}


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
    """The outcome of `solve`: the design found, its values, how it was found, how it ended.

    Parameters
    ----------
    problem : str
        The problem's name.
    method : str
        The method used.
    gradients : str
        "exact" or "fd".
    design : dict
        The design found, {design variable: value} in physical units (for an
        infeasible problem, the least-violation design).
    objective : float
        The objective there, in physical units.
    constraints : dict
        `codesign.optimizer.problem.DesignProblem.constraint_report` there (<= 0: holds).
    values : dict
        Every response's values there.
    status : str
        "converged", "infeasible", "iteration limit" or "stalled"
        (`codesign.optimizer.termination.classify`).
    termination : codesign.optimizer.termination.Termination
        The numbers the status was decided by.
    success : bool
        The status is "converged".
    feasible : bool
        The design satisfies the constraints to the feasibility threshold.
    message : str
        The status's reason (the solver's own message is in `termination`).
    iterations : int
        The iterations reported (one `progress` call each).
    solver_iterations : int
        The solver's count (SLSQP's may skip a report).
    simulations : int
        The simulations run, the accuracy probes included.
    wall_s : float
        The wall time, in s.
    history : list of Iteration
        Every reported iteration.
    bad_points : list of BadPoint
        The designs tried that did not simulate.
    start : dict
        The start design.
    restarts : list of str
        The restarts after an infeasible end, in words.
    """
    problem: str
    method: str
    gradients: str
    design: dict
    objective: float
    constraints: dict
    values: dict = field(repr=False)
    status: str = "stalled"
    termination: Termination | None = field(default=None, repr=False)
    success: bool = False
    feasible: bool = False
    message: str = ""
    iterations: int = 0           # iterations reported (one progress call each)
    solver_iterations: int = 0    # the solver's count (SLSQP's can skip a report)
    simulations: int = 0
    wall_s: float = 0.0
    history: list = field(default_factory=list, repr=False)
    bad_points: list = field(default_factory=list, repr=False)
    start: dict = field(default_factory=dict, repr=False)
    restarts: list = field(default_factory=list, repr=False)

    def to_dict(self):
        """The result as plain data (arrays as lists), for JSON.

        Returns
        -------
        dict
        """
        d = asdict(self)
        d["values"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                       for k, v in self.values.items()}
        d["termination"] = self.termination.to_dict() if self.termination else None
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
        return json.dumps(self.to_dict(), default=_plain, **kw)


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


class _Scaled:
    """The problem as the solver sees it: w -> scaled f, c >= 0, and gradients.

    w holds the scaled values of the free variables only: a variable whose bounds
    are equal (lower = upper) is held at that value and left out of the solver's
    vector (SLSQP given no free variable returns no result to read, and a difference
    across a zero-width bound divides by zero).  `full` and `free_part` convert
    between w and the scaled vector z of every variable.
    """

    def __init__(self, problem: DesignProblem, x0, gradients):
        self.p = problem
        self.gradients = gradients
        lo, hi = scaled_bounds(problem)
        self.free = lo < hi
        self._z_held = problem.scale(np.asarray(x0, dtype=float))
        self.lo, self.hi = lo[self.free], hi[self.free]
        self.spans = np.asarray(problem.spans)[self.free]
        self.fref = problem.objective_ref(x0)
        self.bad_points = []
        self._c_good = self._gf_good = self._jc_good = None   # at the last good point
        self._worst = 1.0
        self.best = None            # (f, x) of the best strictly feasible point seen
        self.least = None           # (violation, x) of the least violating point seen

    def full(self, w):
        """The scaled vector of every variable: `w`, and the held ones at their value."""
        z = self._z_held.copy()
        z[self.free] = np.asarray(w, dtype=float)
        return z

    def free_part(self, z):
        """The solver's vector w of a scaled vector z of every variable."""
        return np.asarray(z, dtype=float)[self.free]

    def _point(self, w):
        x = self.p.unscale(self.full(w))
        try:
            point = self.p.evaluate(x)
        except SimulationError as exc:
            if not self.bad_points or not np.array_equal(self.bad_points[-1][0], x):
                self.bad_points.append((x.copy(), str(exc)))
            return None
        f = float(point.values[self.p.objective.name][0]) / self.fref
        if math.isfinite(f):
            self._worst = max(self._worst, abs(f))
            viol = self.p.violation(point)
            # strictly feasible: a fallback never exceeds a limit, not even by rounding
            if viol <= 0.0 and (self.best is None or f < self.best[0]):
                self.best = (f, x.copy())
            if self.least is None or viol < self.least[0]:
                self.least = (viol, x.copy())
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

    def gf(self, w):
        if self.gradients == "fd":
            return self._fd(w, self.f)
        x = self.p.unscale(self.full(w))
        try:
            self._gf_good = (self.p.jacobian(x, self.p.objective.name)[0] * self.p.dxdz(x)
                             / self.fref)[self.free]
        except SimulationError:
            # a gradient asked at a bad point: the last good one (the next trial decides)
            return self._gf_good if self._gf_good is not None else np.zeros(len(self.spans))
        return self._gf_good

    def jc(self, w):
        if self.gradients == "fd":
            return self._fd(w, self.c)
        x = self.p.unscale(self.full(w))
        try:
            self._jc_good = self.p.constraint_jacobian_rows(x)[:, self.free]
        except SimulationError:
            return self._jc_good
        return self._jc_good

    def _fd(self, z, fun):
        """Central differences in w (one-sided at a bound); values only."""
        z = np.asarray(z, dtype=float)
        cols = []
        for i in range(z.size):
            h = self.p.fd_step_used
            zp, zm = z.copy(), z.copy()
            zp[i] = min(z[i] + h, self.hi[i]) if math.isfinite(self.hi[i]) else z[i] + h
            zm[i] = max(z[i] - h, self.lo[i]) if math.isfinite(self.lo[i]) else z[i] - h
            cols.append((np.asarray(fun(zp)) - np.asarray(fun(zm))) / (zp[i] - zm[i]))
        return np.array(cols).T


@dataclass
class _Run:
    """What one run of a method returns: its end, and whether it ran out of iterations."""
    z: np.ndarray             # the solver's vector: the free variables, scaled
    message: str
    iterations: int
    iteration_limit: bool


def _run_slsqp(s, z0, maxiter, tol, callback):
    cons = [{"type": "ineq", "fun": s.c, "jac": s.jc}] if s.p.constraints else []
    res = optimize.minimize(s.f, z0, jac=s.gf, method="SLSQP",
                            bounds=optimize.Bounds(s.lo, s.hi), constraints=cons,
                            options={"maxiter": maxiter, "ftol": tol},
                            callback=lambda intermediate_result: callback(intermediate_result.x))
    return _Run(res.x, str(res.message), int(res.nit), int(res.status) == 9)


def _run_trust_constr(s, z0, maxiter, tol, callback):
    cons = []
    if s.p.constraints:
        cons = [optimize.NonlinearConstraint(s.c, 0.0, np.inf, jac=s.jc,
                                             hess=optimize.BFGS())]
    res = optimize.minimize(s.f, z0, jac=s.gf, hess=optimize.BFGS(), method="trust-constr",
                            bounds=optimize.Bounds(s.lo, s.hi), constraints=cons,
                            options={"maxiter": maxiter, "gtol": tol, "xtol": tol,
                                     "verbose": 0},
                            callback=lambda intermediate_result: callback(intermediate_result.x))
    return _Run(res.x, str(res.message), int(res.nit), int(res.status) == 0)


def _run_ipopt(s, z0, maxiter, tol, callback):
    from . import ipopt_driver
    res = ipopt_driver.minimize(s.f, s.gf, z0, s.lo, s.hi,
                                s.c if s.p.constraints else None,
                                s.jc if s.p.constraints else None,
                                maxiter=maxiter, tol=tol, callback=callback)
    return _Run(np.asarray(res.x, dtype=float), str(res.message), int(res.nit),
                bool(res.iteration_limit))


# the solver's message of a solve whose every design variable has equal bounds
HELD_MESSAGE = ("every design variable is held by equal bounds (lower = upper): nothing to "
                "optimise")


class NoProgress(StopIteration):
    """Raised by the progress monitor: the objective stopped improving beyond its accuracy.

    scipy's methods end their run when a callback raises StopIteration; IPOPT's
    driver passes it on.  Either way the monitor keeps the iterate it stopped at.
    """


class _Monitor:
    """Stops a run whose objective has stayed within its accuracy, relative, over the
    last `WINDOW` feasible iterations: the simulations cannot tell such moves from
    noise, and a method that works on them can circle for its whole iteration limit
    (the status is decided afterwards, from the numbers)."""

    WINDOW = 20

    def __init__(self, accuracy):
        self.accuracy = max(accuracy, 1e-12)
        self.last_z = None
        self.reset()

    def reset(self):
        """Forget the iterates of an earlier run."""
        self.values, self.stopped = [], None

    def __call__(self, z, objective, violation, feasibility):
        self.last_z = np.array(z, dtype=float)
        ok = math.isfinite(objective) and violation <= feasibility
        self.values.append(objective if ok else math.nan)
        w = self.WINDOW
        recent = self.values[-w - 1:]
        if len(recent) <= w or any(math.isnan(v) for v in recent):
            return
        # flat: every one of the last iterates within the values' accuracy of the others
        if max(recent) - min(recent) <= self.accuracy * max(abs(recent[-1]), 1e-300):
            self.stopped = (f"no progress: the objective stayed within its accuracy "
                            f"({self.accuracy:.1e}, relative) over the last {w} iterations")
            raise NoProgress(self.stopped)


RUNS = {"SLSQP": _run_slsqp, "trust-constr": _run_trust_constr, "IPOPT": _run_ipopt}


def check_method(method):
    """Refuse an unknown method, or one whose package is not installed.

    Parameters
    ----------
    method : str
        "SLSQP", "trust-constr" or "IPOPT".

    Raises
    ------
    codesign.optimizer.errors.ProblemError
        Naming the methods allowed, or how to install IPOPT's.
    """
    if method not in METHODS:
        raise ProblemError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if method == "IPOPT":
        from . import ipopt_driver
        ipopt_driver.require()


def _least_violation(s, z, maxiter, callback):
    """Minimise the largest scaled violation t: c(z) + t >= 0, t >= 0, from z (SLSQP)."""
    n = len(z)
    c0 = s.c(z)
    t0 = float(max(0.0, -np.min(c0))) if c0 is not None and len(c0) else 0.0

    def fun(w):
        return w[n]

    def grad(w):
        g = np.zeros(n + 1)
        g[n] = 1.0
        return g

    def cons(w):
        c = s.c(w[:n])
        return c + w[n]

    def cons_jac(w):
        j = s.jc(w[:n])
        return np.hstack([j, np.ones((j.shape[0], 1))])

    lo = np.append(s.lo, 0.0)
    hi = np.append(s.hi, np.inf)
    res = optimize.minimize(fun, np.append(z, t0 * 1.0001 + 1e-12), jac=grad, method="SLSQP",
                            bounds=optimize.Bounds(lo, hi),
                            constraints=[{"type": "ineq", "fun": cons, "jac": cons_jac}],
                            options={"maxiter": maxiter, "ftol": 1e-14},
                            callback=lambda intermediate_result: callback(
                                intermediate_result.x[:n]))
    return np.clip(res.x[:n], s.lo, s.hi), int(res.nit)


def solve(problem: DesignProblem, start, *, method="SLSQP", gradients="exact",
          maxiter=300, tol=None, progress=None) -> OptimizationResult:
    """Optimise a declared problem from a start design, and say how the solve ended.

    The solver sees scaled variables and functions.  A design whose
    simulation fails is a bad point: a penalty for the objective and violated
    constraints, so the line search steps back; the failure is recorded.  The
    end design's status is decided by `codesign.optimizer.termination.classify` (see
    the module docstring); an infeasible end restarts once from the best
    strictly feasible iterate or from the least-violation design.

    A design variable with equal bounds (lower = upper) is held at that value:
    the solver's vector leaves it out, and with every variable held the start is
    judged without a run (`HELD_MESSAGE` is the solver's message).

    Parameters
    ----------
    problem : codesign.optimizer.problem.DesignProblem
        The problem (`setup` is called if needed).  With its ``fd_step`` None,
        the finite-difference step of its gradients is chosen from the error
        of the start design's simulation (`codesign.optimizer.termination.fd_step_for`).
    start : dict
        A start value for every design variable, within its bounds.
    method : {"SLSQP", "trust-constr", "IPOPT"}, optional
        The method (default "SLSQP"; "IPOPT" needs cyipopt).
    gradients : {"exact", "fd"}, optional
        "exact" (default): the problem's jacobians; "fd": central differences
        of the scaled function values with the problem's step (the reference the
        exact gradients are measured by).
    maxiter : int, optional
        The iteration limit (default 300).
    tol : float, optional
        The method's own stopping tolerance on the scaled problem: SLSQP's ftol,
        trust-constr's gtol and xtol, IPOPT's tol (default
        `DEFAULT_TOLERANCES`).  The status does not depend on it.
    progress : callable, optional
        Called with an `Iteration` after every iteration (None: quiet).

    Returns
    -------
    OptimizationResult

    Raises
    ------
    codesign.optimizer.errors.ProblemError
        If `method` or `gradients` is unknown, IPOPT is asked for without
        cyipopt, or the start is incomplete or outside the bounds.
    codesign.optimizer.runner.SimulationError
        If the start design does not simulate, or no design simulates after it.

    Examples
    --------
    >>> from codesign.optimizer.formulations import tracking_problem
    >>> p = tracking_problem(fmu_path, ["L", "c"])
    >>> result = solve(p, {"L": 1.0, "c": 10.0})
    >>> result.status, round(result.design["L"], 9), f"{result.design['c']:.4g}"
    ('converged', 0.25, '28.12')
    >>> kkt(p, p.vector(result.design)).active       # the rod as short as allowed
    ['L >= 0.25']
    >>> p.close()
    """
    check_method(method)
    if gradients not in ("exact", "fd"):
        raise ProblemError(f"gradients must be 'exact' or 'fd', not {gradients!r}")
    tol = DEFAULT_TOLERANCES[method] if tol is None else tol
    if problem.evaluator is None:
        problem.setup()
    x0 = problem.vector(start)
    problem.check_start(x0)
    sims0 = problem.simulations
    count = {"iterations": 0, "probes": 0}        # the solver's, and the accuracy probes'
    t0 = time.perf_counter()
    try:
        problem.evaluate(x0)
    except SimulationError as exc:
        raise SimulationError(f"{problem.name}: the start design does not simulate ({exc})") \
            from None
    fd = gradients == "fd" or problem.gradient_mode == "fd"
    acc0 = None
    if problem.fd_step is None and (fd or any(
            r.second_order for _, r in problem.responses if r.case is not None)):
        acc0 = measure_accuracy(problem, x0, gradients=False, fd=fd)
        count["probes"] += acc0.simulations
        problem.choose_fd_step(fd_step_for(max(acc0.objective_error, acc0.constraint_error)))
    s = _Scaled(problem, x0, gradients)
    history = []
    # the accuracy of the values until it is measured at the end: the start's probe,
    # else ten times the tolerance
    rtol = effective_relative_tolerance(problem)
    value_error = (max(acc0.objective_error, acc0.constraint_error) if acc0 is not None
                   else 10 * rtol if rtol else 1e-6)
    monitor = _Monitor(value_error)

    def solver_vector(x):
        """The solver's vector (the free variables, scaled) of a physical design."""
        return s.free_part(problem.scale(x))

    def record(wk):
        x = problem.unscale(s.full(wk))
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
                       problem.simulations - sims0 + count["probes"], note)
        history.append(it)
        if progress is not None:
            progress(it)
        monitor(wk, f, viol, 10 * value_error)

    lower = [v.lower for v in problem.variables]
    upper = [v.upper for v in problem.variables]

    def end_of(run):
        """The design a run ended on: its end if it simulates, else the best seen."""
        x = np.clip(problem.unscale(s.full(run.z)), lower, upper)
        if s._point(solver_vector(x)) is not None:
            return x
        if s.best is not None:
            return s.best[1]
        if s.least is not None:
            return s.least[1]
        raise SimulationError(f"{problem.name}: no design simulated after the start")

    def judge(x, run, **kw):
        """The accuracy at a design (one more simulation per case) and its status."""
        acc = measure_accuracy(problem, x, fd=fd)
        count["probes"] += acc.simulations
        kw.setdefault("iteration_limit", run.iteration_limit)
        kw.setdefault("solver_message", run.message)
        return acc, classify(problem, x, acc, **kw)

    def run_from(w):
        """A run from w, its end design, accuracy and status; a stop by the monitor
        ends the run at the monitor's iterate."""
        monitor.reset()
        if not s.free.any():               # every variable held: nothing to run
            run = _Run(w, HELD_MESSAGE, 0, False)
        else:
            try:
                run = RUNS[method](s, w, maxiter, tol, record)
            except NoProgress:             # IPOPT's driver passes the stop on
                run = None
        if monitor.stopped:
            run = _Run(monitor.last_z, monitor.stopped, len(monitor.values), False)
        count["iterations"] += run.iterations
        x = end_of(run)
        return (x, run, *judge(x, run))

    x, run, acc, end = run_from(solver_vector(x0))
    restarts = []
    if end.max_violation > end.feasibility_threshold and not s.free.any():
        # nothing can move: the start is the least violation there is
        acc, end = judge(x, run, least_violation=True)
    elif end.max_violation > end.feasibility_threshold:
        # an infeasible end: restart once, from the best feasible iterate if there is
        # one, else from the end of a search for the least violation
        least = False
        if s.best is not None:
            w_restart = solver_vector(s.best[1])
            restarts.append("restarted from the best feasible design the solver saw")
        else:
            monitor.reset()
            w_restart, n_least = _least_violation(s, solver_vector(x), maxiter, record)
            count["iterations"] += n_least
            x = np.clip(problem.unscale(s.full(w_restart)), lower, upper)
            acc, end = judge(x, run, least_violation=True, iteration_limit=False,
                             solver_message=f"least violation search after: {run.message}")
            least = end.status == "infeasible"
            restarts.append("searched for the least violation" + (
                ": none feasible" if least else ", then restarted from a feasible design"))
        if not least:
            x, run, acc, end = run_from(w_restart)
            if end.max_violation > end.feasibility_threshold and s.best is not None:
                x = s.best[1]
                acc, end = judge(x, run)
                end.reason = ("the solver ended on infeasible designs twice: the best "
                              "feasible design it saw is reported; " + end.reason)
    if end.status == "stalled" and problem.fd_step is None and acc.fd_step and s.free.any():
        # the step was chosen from the error at the start, with an assumed curvature;
        # where the error and the truncation measured at the end ask for another one,
        # the differenced gradients were biased: polish once with it
        step = fd_step_for(max(acc.objective_error, acc.constraint_error),
                           measured_curvature(acc))
        if not 0.5 <= step / acc.fd_step <= 2.0:
            problem.choose_fd_step(step)
            restarts.append(f"polished with the finite-difference step {step:.3g} that the "
                            f"error and the curvature measured at the end ask for (was "
                            f"{acc.fd_step:.3g})")
            x, run, acc, end = run_from(solver_vector(x))
    point = problem.evaluate(x)
    feasible = end.max_violation <= end.feasibility_threshold
    return OptimizationResult(
        problem=problem.name, method=method, gradients="fd" if fd else "exact",
        design=problem.as_dict(x), objective=float(point.values[problem.objective.name][0]),
        constraints=problem.constraint_report(point),
        values={k: v.copy() for k, v in point.values.items()},
        status=end.status, termination=end, success=end.status == "converged",
        feasible=feasible, message=end.reason,
        iterations=len(history), solver_iterations=count["iterations"],
        simulations=problem.simulations - sims0 + count["probes"],
        wall_s=time.perf_counter() - t0, history=history,
        bad_points=[BadPoint(problem.as_dict(bx), msg) for bx, msg in s.bad_points],
        start=problem.as_dict(x0), restarts=restarts)


# ---- optimality and gradient checks ------------------------------------------------------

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
    `codesign.optimizer.problem.DesignProblem.jacobian`.

    Parameters
    ----------
    problem : codesign.optimizer.problem.DesignProblem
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
    problem : codesign.optimizer.problem.DesignProblem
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
    >>> from codesign.optimizer.formulations import tracking_problem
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
