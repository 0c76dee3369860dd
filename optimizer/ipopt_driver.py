"""Minimise a smooth function under bounds and inequalities c(z) >= 0 with IPOPT.

    result = minimize(f, grad, z0, lo, hi, c, jac_c, maxiter=100, tol=1e-8)

A back end of the solvers (solve.py calls it for ``method="IPOPT"``): IPOPT,
an interior-point method with a filter line search, through cyipopt's
low-level `cyipopt.Problem`, an optional dependency (the ``ipopt`` extra;
`available`, `require`).  IPOPT gets exact first derivatives from the
caller and builds a limited-memory quasi-Newton approximation of the
Hessian of the Lagrangian, as SLSQP does.  Its bounds are not relaxed
(``bound_relax_factor = 0``; IPOPT's default widens them by 1e-8): every
point it asks for is strictly inside them, where a simulation is allowed.

The tolerance `tol` is IPOPT's own: the largest of the scaled KKT errors
(dual infeasibility and complementarity, divided by a factor >= 1 that
grows with the multipliers, and the constraint violation) at which it
declares a point optimal.  It is not SLSQP's ``ftol`` (a change of f
between iterations).  On a problem scaled to f ~ 1 and z in [0, 1] (as
solve.py's is), 1e-8, IPOPT's default, gives stationarity to about 1e-10
relative to the start's gradient; a tolerance finer than the gradients'
accuracy supports ends at IPOPT's "acceptable" level (1e-6, held for 15
iterations; `IpoptResult.success` counts it) after more iterations.  A
solved end has a constraint violation below `tol` (below 1e-6 at the
acceptable level), and neither is above `constraint_tol` (IPOPT's
``constr_viol_tol`` and ``acceptable_constr_viol_tol``; default 1e-6): a
caller with a tighter feasibility threshold passes it there.

Bad points.  A trial point where the functions cannot be evaluated (a
simulation that fails) is best reported by a non-finite value: nan or inf
from `fun`, a non-finite entry (or None) in `cons`.  The driver passes it to
IPOPT as an evaluation error (IPOPT does the same with a nan or inf it
receives), and IPOPT's line search shortens the step: the value never
enters its filter or its quasi-Newton update.  A finite penalty (a large f,
violated constraints: what solve.py's `_Scaled` returns) also works, IPOPT's filter
rejects it as a worse point, but the filter then takes it for a real value:
where a region of failures lies across the path to the optimum, the line
search stalled at the region's edge with the penalty and went past it with
nan (Rosenbrock's function failing for 0.2 < z0 < 0.5), and elsewhere
the two cost about the same number of evaluations.  Gradients are asked for
at accepted points only; a non-finite gradient stops IPOPT (status -13,
invalid number).

Errors.  An exception raised in `fun`, `grad`, `cons`, `cons_jac` or
`callback` stops IPOPT at once (no function is called again) and is raised
again, the same object, from `minimize` (cyipopt alone would note it, carry
on to the end of the iteration with an undefined value, then raise it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ProblemError

__all__ = ["available", "require", "minimize", "IpoptResult", "INSTALL_HINT",
           "ITERATION_LIMIT", "SUCCESS_STATUSES", "MINIMUM_IPOPT"]

#: the line `require` raises without cyipopt (the extra of pyproject.toml)
INSTALL_HINT = 'method \'IPOPT\' needs cyipopt, which is not installed: ' \
               'pip install "codesign-fmi[ipopt]"'
#: IPOPT's Solve_Succeeded and Solved_To_Acceptable_Level
SUCCESS_STATUSES = (0, 1)
#: IPOPT's Maximum_Iterations_Exceeded
ITERATION_LIMIT = -1
#: the oldest Ipopt whose iterates a callback can read (GetIpoptCurrentIterate)
MINIMUM_IPOPT = (3, 14, 0)

# IPOPT's ApplicationReturnStatus names (IpReturnCodes_inc.h), for messages
_STATUS_NAMES = {
    0: "Solve_Succeeded", 1: "Solved_To_Acceptable_Level", 2: "Infeasible_Problem_Detected",
    3: "Search_Direction_Becomes_Too_Small", 4: "Diverging_Iterates", 5: "User_Requested_Stop",
    6: "Feasible_Point_Found", -1: "Maximum_Iterations_Exceeded", -2: "Restoration_Failed",
    -3: "Error_In_Step_Computation", -4: "Maximum_CpuTime_Exceeded",
    -5: "Maximum_WallTime_Exceeded", -10: "Not_Enough_Degrees_Of_Freedom",
    -11: "Invalid_Problem_Definition", -12: "Invalid_Option", -13: "Invalid_Number_Detected",
    -100: "Unrecoverable_Exception", -101: "NonIpopt_Exception_Thrown",
    -102: "Insufficient_Memory", -199: "Internal_Error",
}


def _import_cyipopt():
    """cyipopt, or None where it is not installed."""
    try:
        import cyipopt
    except ImportError:
        return None
    return cyipopt


def available() -> bool:
    """Whether IPOPT can be used: cyipopt imports, built on Ipopt `MINIMUM_IPOPT` or newer.

    Returns
    -------
    bool
    """
    cyipopt = _import_cyipopt()
    return cyipopt is not None and tuple(getattr(cyipopt, "IPOPT_VERSION", ())) >= MINIMUM_IPOPT


def require():
    """cyipopt, or a `ProblemError` that says how to install it.

    Returns
    -------
    module
        The ``cyipopt`` module.

    Raises
    ------
    codesign.optimizer.errors.ProblemError
        If cyipopt is not installed (the message is `INSTALL_HINT`), or is
        built on an Ipopt older than `MINIMUM_IPOPT` (a system Ipopt).
    """
    cyipopt = _import_cyipopt()
    if cyipopt is None:
        raise ProblemError(INSTALL_HINT)
    version = tuple(getattr(cyipopt, "IPOPT_VERSION", (0, 0, 0)))
    if version < MINIMUM_IPOPT:
        # the iterate of each iteration comes from Ipopt 3.14's GetIpoptCurrentIterate
        raise ProblemError(
            f"method 'IPOPT' needs Ipopt {'.'.join(map(str, MINIMUM_IPOPT[:2]))} or newer; "
            f"cyipopt is built on Ipopt {'.'.join(map(str, version))}: "
            f'pip install "codesign-fmi[ipopt]" (wheels with their own Ipopt) instead')
    return cyipopt


@dataclass
class IpoptResult:
    """The outcome of `minimize`.

    IPOPT's Lagrangian is f + mult_g . c - mult_x_L . z + mult_x_U . z: at a
    solution grad f + J^T mult_g - mult_x_L + mult_x_U = 0, so an active
    constraint c_i(z) >= 0 has mult_g[i] <= 0; `multipliers` gives them as
    lambda = -mult_g >= 0, with grad f = J^T lambda + mult_x_L - mult_x_U.

    Parameters
    ----------
    x : numpy.ndarray
        The last iterate (within the bounds).
    fun : float
        The objective there, as IPOPT last evaluated it.
    status : int
        IPOPT's return status (0: solved, 1: solved to the acceptable level,
        -1: iteration limit, ...).
    message : str
        The status's name and IPOPT's description of it.
    nit : int
        IPOPT's iterations (restoration-phase iterations included).
    success : bool
        IPOPT solved the problem (status 0) or solved it to the acceptable
        level (status 1).
    iteration_limit : bool
        IPOPT stopped at `maxiter` iterations (status -1).
    constraints : numpy.ndarray
        c(x) as IPOPT last evaluated it (empty without constraints).
    mult_g : numpy.ndarray
        IPOPT's constraint multipliers (<= 0 at an active c_i >= 0).
    mult_x_L, mult_x_U : numpy.ndarray
        IPOPT's multipliers of the lower and upper bounds (>= 0).
    nfev, njev, ncev, ncjev : int
        The calls of `fun`, `grad`, `cons` and `cons_jac` (each asked once per
        point: IPOPT's repeated requests at one point reuse the answer).
    bad_evaluations : int
        The points where `fun` or `cons` returned a non-finite value (bad points).
    """
    x: np.ndarray
    fun: float
    status: int
    message: str
    nit: int
    success: bool
    iteration_limit: bool
    constraints: np.ndarray = field(repr=False)
    mult_g: np.ndarray = field(repr=False)
    mult_x_L: np.ndarray = field(repr=False)
    mult_x_U: np.ndarray = field(repr=False)
    nfev: int = 0
    njev: int = 0
    ncev: int = 0
    ncjev: int = 0
    bad_evaluations: int = 0

    @property
    def multipliers(self):
        """The constraint multipliers lambda >= 0 of grad f = J^T lambda + ... (-mult_g)."""
        return -self.mult_g


class _Callbacks:
    """The problem object cyipopt calls: asks each function once per point, turns
    non-finite values into evaluation errors, and stops everything after the
    first exception."""

    def __init__(self, cyipopt, fun, grad, cons, cons_jac, callback, m, n):
        self._evaluation_error = cyipopt.CyIpoptEvaluationError
        self._functions = {"fun": fun, "grad": grad, "cons": cons, "cons_jac": cons_jac}
        self._shapes = {"fun": (), "grad": (n,), "cons": (m,), "cons_jac": (m, n)}
        self._callback = callback
        self._last = {}               # name -> (z, value) of its last call
        self.calls = dict.fromkeys(self._functions, 0)
        self.problem = None           # the cyipopt.Problem (for get_current_iterate)
        self.error = None             # the first exception a caller's function raised
        self.iterations = 0
        self.bad = 0
        self._last_bad = None

    def _value(self, name, z):
        """The function's value at z as a float array, or an evaluation error.

        IPOPT asks for a value again at the same z (up to five times at a
        rejected trial point) and cyipopt passes each request on: the last
        answer of each function is reused.
        """
        if self.error is not None:
            # an exception is on its way to the caller: no further call, and IPOPT
            # told the point is bad until its next iteration check stops it
            raise self._evaluation_error("a callback raised")
        last = self._last.get(name)
        if last is not None and np.array_equal(last[0], z):
            value = last[1]
        else:
            self.calls[name] += 1
            try:
                value = self._functions[name](np.array(z, dtype=float))
            except BaseException as exc:      # KeyboardInterrupt too: stop IPOPT first
                self.error = exc
                raise self._evaluation_error("a callback raised") from None
            # None: _Scaled.c's answer at a bad point before any good one
            value = None if value is None else np.asarray(value, dtype=float)
            if value is not None and value.size == int(np.prod(self._shapes[name])):
                value = value.reshape(self._shapes[name])
            if value is not None and value.shape != self._shapes[name]:
                self.error = ValueError(f"{name} returned an array of shape {value.shape}, "
                                        f"not {self._shapes[name]}")
                raise self._evaluation_error("wrong shape")
            if (name in ("fun", "cons") and (value is None or not np.all(np.isfinite(value)))
                    and not (self._last_bad is not None and np.array_equal(self._last_bad, z))):
                self.bad += 1                 # a bad point (once for fun and cons at it)
                self._last_bad = np.array(z, dtype=float)
            self._last[name] = (np.array(z, dtype=float), value)
        if value is None or not np.all(np.isfinite(value)):
            # a bad point (fun, cons: IPOPT cuts the step) or a non-finite
            # derivative (grad, cons_jac: IPOPT stops, invalid number)
            raise self._evaluation_error(f"{name} is not finite")
        return value

    def remember(self, name, z, value):
        """Take value as the answer of `name` at z, as if asked (one call)."""
        self.calls[name] += 1
        value = np.asarray(value, dtype=float).reshape(self._shapes[name])
        self._last[name] = (np.array(z, dtype=float), value)

    def objective(self, z):
        return float(self._value("fun", z))

    def gradient(self, z):
        return self._value("grad", z)

    def constraints(self, z):
        return self._value("cons", z)

    def jacobian(self, z):
        return self._value("cons_jac", z).reshape(-1)    # dense, row-major: cyipopt's default

    def intermediate(self, alg_mod, iter_count, *_):
        if self.error is not None:
            return False                       # stop: the exception goes to the caller
        self.iterations = iter_count
        if iter_count == 0 or self._callback is None:
            return True                        # iteration 0 is the start point
        try:
            # x of the original problem, in the restoration phase (alg_mod 1) too
            iterate = self.problem.get_current_iterate(scaled=False)
            self._callback(np.array(iterate["x"], dtype=float))
        except BaseException as exc:
            self.error = exc
            return False
        return True


def minimize(fun, grad, z0, lo, hi, cons=None, cons_jac=None, *, maxiter, tol,
             callback=None, constraint_tol=1e-6, options=None) -> IpoptResult:
    """Minimise fun(z) subject to lo <= z <= hi and cons(z) >= 0 with IPOPT.

    Exact first derivatives from `grad` and `cons_jac` (dense), a
    limited-memory quasi-Newton Hessian; IPOPT prints nothing.  A bad point is
    a non-finite value of `fun` or `cons` (IPOPT shortens the step, see the
    module docstring); an exception in any function stops IPOPT and is raised
    again here.

    Parameters
    ----------
    fun : callable
        f(z) -> float.
    grad : callable
        grad f(z) -> array of shape (n,).
    z0 : array_like
        The start, shape (n,).  IPOPT moves it inside the bounds first (by
        its ``bound_push``, 1e-2 of the range at most).
    lo, hi : array_like
        The bounds on z, shape (n,) (-inf, inf: none).
    cons : callable, optional
        c(z) -> array of shape (m,), to be >= 0 (None: bounds only).  It is
        called once at `z0` to learn m.
    cons_jac : callable, optional
        The Jacobian of `cons`, z -> array of shape (m, n); required with `cons`.
    maxiter : int
        IPOPT's ``max_iter`` (restoration-phase iterations count).
    tol : float
        IPOPT's ``tol``: the scaled KKT error of an optimum (not SLSQP's ftol;
        see the module docstring).
    callback : callable, optional
        Called with a copy of the iterate z after every iteration (not at the start).
    constraint_tol : float, optional
        The largest constraint violation of a solution (default 1e-6): IPOPT's
        ``constr_viol_tol`` and ``acceptable_constr_viol_tol``.
    options : dict, optional
        Further IPOPT options ({name: value}), set last.

    Returns
    -------
    IpoptResult

    Raises
    ------
    codesign.optimizer.errors.ProblemError
        If cyipopt is not installed, or `cons` is given without `cons_jac`.
    ValueError
        If z0, lo and hi differ in length, or a function returns the wrong shape.
    Exception
        Whatever `fun`, `grad`, `cons`, `cons_jac` or `callback` raised.

    Examples
    --------
    The point of the unit disk nearest (2, 2) with z_1 <= 0.5 is
    (sqrt(3)/2, 1/2), where the disk's edge and the bound are both active:

    >>> import numpy as np
    >>> r = minimize(lambda z: (z[0] - 2) ** 2 + (z[1] - 2) ** 2, lambda z: 2 * (z - 2),
    ...              [0.0, 0.0], [-3.0, -3.0], [3.0, 0.5],
    ...              cons=lambda z: np.array([1 - z @ z]), cons_jac=lambda z: -2 * z[None, :],
    ...              maxiter=100, tol=1e-10)
    >>> r.success, np.allclose(r.x, [np.sqrt(3) / 2, 0.5])
    (True, True)
    >>> print(f"{r.multipliers[0]:.6f} {r.mult_x_U[1]:.6f}")   # 4/sqrt(3) - 1, 4 - 4/sqrt(3)
    1.309401 1.690599
    """
    cyipopt = require()
    z0 = np.array(z0, dtype=float).reshape(-1)
    lo = np.array(lo, dtype=float).reshape(-1)
    hi = np.array(hi, dtype=float).reshape(-1)
    n = z0.size
    if lo.shape != (n,) or hi.shape != (n,):
        raise ValueError(f"z0 has {n} entries, lo {lo.size}, hi {hi.size}: they must agree")
    if cons is not None and cons_jac is None:
        raise ProblemError("minimize: cons needs its Jacobian cons_jac")
    c0 = None if cons is None else cons(z0.copy())
    if cons is not None and c0 is None:
        raise ValueError("cons returned None at the start: it must be a point where the "
                         "constraints can be evaluated")
    m = 0 if c0 is None else int(np.asarray(c0, dtype=float).size)
    calls = _Callbacks(cyipopt, fun, grad, cons if m else None, cons_jac if m else None,
                       callback, m, n)
    if m:
        calls.remember("cons", z0, c0)         # IPOPT's first request is usually at z0
    # IPOPT's "no bound" is +-1e19 or beyond; inf is beyond
    problem = cyipopt.Problem(n=n, m=m, problem_obj=calls, lb=lo, ub=hi,
                              cl=np.zeros(m), cu=np.full(m, 2e19))
    calls.problem = problem
    # bound_relax_factor 0: every point asked for is within the bounds (IPOPT's
    # default widens them by 1e-8, and an FMU may refuse a parameter past its max)
    settings = {"hessian_approximation": "limited-memory", "max_iter": int(maxiter),
                "bound_relax_factor": 0.0,
                "tol": float(tol), "constr_viol_tol": float(constraint_tol),
                "acceptable_constr_viol_tol": float(constraint_tol),
                "print_level": 0, "sb": "yes"}
    settings.update(options or {})
    for name, value in settings.items():
        problem.add_option(name, value)
    try:
        x, info = problem.solve(z0)
    finally:
        problem.close()
    if calls.error is not None:
        raise calls.error
    status = int(info["status"])
    text = info["status_msg"]
    text = text.decode() if isinstance(text, bytes) else str(text)
    return IpoptResult(
        x=np.array(x, dtype=float), fun=float(info["obj_val"]), status=status,
        message=f"{_STATUS_NAMES.get(status, f'status {status}')}: {text}",
        nit=calls.iterations, success=status in SUCCESS_STATUSES,
        iteration_limit=status == ITERATION_LIMIT,
        constraints=np.array(info["g"], dtype=float), mult_g=np.array(info["mult_g"], dtype=float),
        mult_x_L=np.array(info["mult_x_L"], dtype=float),
        mult_x_U=np.array(info["mult_x_U"], dtype=float),
        nfev=calls.calls["fun"], njev=calls.calls["grad"], ncev=calls.calls["cons"],
        ncjev=calls.calls["cons_jac"],
        bad_evaluations=calls.bad)
