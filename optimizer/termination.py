"""How a solve ended, decided by the project, not copied from the solver's message.

    acc = measure_accuracy(problem, x)            # one simulation per case, at a tighter tolerance
    end = classify(problem, x, acc, iteration_limit=False, solver_message="...")
    end.status                                    # converged | infeasible | iteration limit | stalled

A design is *converged* when it satisfies the first-order (KKT) conditions
and the constraints to within thresholds that the accuracy of the
simulations allows:

- the largest constraint violation, in the solver's scaled units (each
  constraint divided by its ``ref``), is at most ``feasibility_threshold``;
- the first-order residual (`kkt`) is at most ``kkt_threshold``.

Both thresholds come from `measure_accuracy`: the same design simulated again
at a tolerance a hundred times tighter (or, for an FMU's own Co-Simulation,
which may ignore the tolerance, with half the output interval) gives the
error ``eps`` of the values and the error of the exact gradients;
finite-difference gradients have the error ``eps / h + M h^2 / 6`` of central
differences with step ``h`` (`fd_step_for` balances the two), and where a gradient is differenced its truncation error is
measured by differencing again at twice the step; the first-order check then
uses the Richardson combination of the two, accurate to the noise.
The feasibility threshold is ten times ``eps``, at least a millionth of each
constraint's scale (what the solvers' own feasibility reaches); the KKT
threshold ten times
the gradients' error, but at least ``sqrt(eps)``: a line search compares
values accurate to ``eps``, and near a stationary point a step that removes a
residual ``r`` gains about ``r^2``, so no method that works on these values
can resolve a smaller residual.  Floors keep both above what double
precision resolves.

A design that violates a constraint by more than the threshold is
*infeasible* only once a search for the least violation (solve.py) found no
better point; an unconverged feasible design is *iteration limit* when the
solver ran out of iterations and *stalled* otherwise, with the reason.
"""
from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import optimize

from .evaluation import Evaluator
from .runner import SimulationError

__all__ = ["STATUSES", "Accuracy", "Termination", "KKTReport", "kkt", "measure_accuracy",
           "classify", "fd_step_for", "measured_curvature", "effective_relative_tolerance",
           "violated_constraints", "scaled_bounds"]

STATUSES = ("converged", "infeasible", "iteration limit", "stalled")

TIGHTER = 100.0            # the accuracy probe's tolerance is this much tighter
SAFETY = 10.0              # thresholds are this many times the measured errors
KKT_FLOOR = 1e-9           # the residual double precision resolves on these problems
# a constraint holds to a millionth of its scale (its ref) at least: the solvers' own
# feasibility is no better (SLSQP ends 1e-9 to 1e-8 over an active bound of a tolerance box)
FEASIBILITY_FLOOR = 1e-6
FD_STEP_RANGE = (1e-6, 1e-2)   # of each design variable's scale
# the third derivative assumed, relative to the value, per unit of a scaled variable:
# a quantity like 1/x over a factor of fifty of its range, or a gain over three decades
CURVATURE = 100.0


def scaled_bounds(problem):
    """The bounds of the scaled variables (a negative ref - ref0 swaps a pair).

    Parameters
    ----------
    problem : codesign.optimizer.problem.DesignProblem
        A declared problem.

    Returns
    -------
    tuple of numpy.ndarray
        (lower, upper) in the solver's scaled variables.
    """
    a = np.array([v.scale(v.lower) for v in problem.variables])
    b = np.array([v.scale(v.upper) for v in problem.variables])
    return np.minimum(a, b), np.maximum(a, b)


# ---- first-order optimality ---------------------------------------------------------------

@dataclass
class KKTReport:
    """First-order optimality at a design: the residual, the active set and the multipliers.

    The objective is measured relative to its size at the design, |f(x)| (1
    where that is 0), in the solver's scaled variables z: g = grad_z f / |f(x)|
    is the relative change of the objective per unit of each variable's scale.
    Active bounds and constraint rows enter g = sum lambda_i grad_z c_i with
    lambda_i >= 0 (non-negative least squares).

    Parameters
    ----------
    residual : float
        max(||P(g - sum lambda_i grad c_i)||_inf, max_i lambda_i max(c_i, 0)):
        the stationarity residual, or the complementarity one where larger.  P
        projects onto the bounds: a component that pushes a variable against a
        bound counts at most as far as the variable is from it.
    gradient_norm : float
        ||g||_inf.
    relative_residual : float
        residual / max(1, ||g||_inf): what the threshold is compared with.
    active : list of str
        The active bounds and constraint rows, as labels such as "L >= 0.25".
    multipliers : dict
        {active label: multiplier >= 0}.
    projected_gradient : numpy.ndarray
        The stationarity residual vector.
    """
    residual: float
    gradient_norm: float
    relative_residual: float
    active: list
    multipliers: dict
    projected_gradient: np.ndarray = field(repr=False)


def _objective_scale(f):
    return abs(f) if math.isfinite(f) and f != 0.0 else 1.0


def _row_labels(problem, point):
    labels = []
    for c in problem.constraints:
        m = point.values[c.name].size
        if c.upper is not None:
            labels += [f"{c.name} <= {c.upper:g}"] * m
        if c.lower is not None:
            labels += [f"{c.name} >= {c.lower:g}"] * m
    return labels


def kkt(problem, x, start=None, *, active_tol=1e-6, jacobians=None) -> KKTReport:
    """Check the first-order optimality conditions at x (see `KKTReport`).

    Parameters
    ----------
    problem : codesign.optimizer.problem.DesignProblem
        A set-up problem.
    x : array_like
        The physical design vector.
    start : array_like, optional
        Unused; kept so that older calls ``kkt(problem, x, x0)`` still work.
    active_tol : float, optional
        A bound is active within this distance in scaled units, a constraint
        row below this scaled slack (violated rows are active too); default 1e-6.
    jacobians : dict, optional
        {response name: jacobian in the physical variables} to use instead of
        the problem's (e.g. Richardson-extrapolated differences).

    Returns
    -------
    KKTReport
    """
    del start
    x = np.asarray(x, dtype=float)
    point = problem.evaluate(x)
    spans = problem.dxdz(x)

    def jac_of(name):
        if jacobians is not None and name in jacobians:
            return jacobians[name]
        return problem.jacobian(x, name)
    f = float(point.values[problem.objective.name][0])
    g = jac_of(problem.objective.name)[0] * spans / _objective_scale(f)
    z = problem.scale(x)
    cols, names, slacks = [], [], []
    los, his = scaled_bounds(problem)
    for i, v in enumerate(problem.variables):
        at_lo, at_hi = ((f"{v.name} >= {v.lower:g}", f"{v.name} <= {v.upper:g}") if v.span > 0
                        else (f"{v.name} <= {v.upper:g}", f"{v.name} >= {v.lower:g}"))
        e = np.zeros(len(z))
        if math.isfinite(los[i]) and z[i] - los[i] <= active_tol:
            e[i] = 1.0
            cols.append(e)
            names.append(at_lo)
            slacks.append(max(z[i] - los[i], 0.0))
        elif math.isfinite(his[i]) and his[i] - z[i] <= active_tol:
            e[i] = -1.0
            cols.append(e)
            names.append(at_hi)
            slacks.append(max(his[i] - z[i], 0.0))
    if problem.constraints:
        rows = problem.constraint_rows(point)
        jac = problem.constraint_jacobian_rows(x, jacobians)
        labels = _row_labels(problem, point)
        for k in np.flatnonzero(rows <= active_tol):
            cols.append(jac[k])
            names.append(labels[k])
            slacks.append(max(float(rows[k]), 0.0))
    if cols:
        G = np.array(cols).T
        lam, _ = optimize.nnls(G, g)
        r = g - G @ lam
        comp = float(max(l * s for l, s in zip(lam, slacks))) if len(lam) else 0.0
    else:
        lam, r, comp = np.zeros(0), g, 0.0
    # a residual that pushes a variable against a bound it nearly touches counts only
    # as far as the variable can still move (the projected gradient: an interior-point
    # method stops a hair inside its bounds)
    r = np.where(r > 0, np.minimum(r, z - los), np.maximum(r, z - his))
    multipliers = {}
    for n, l in zip(names, lam):
        multipliers[n] = multipliers.get(n, 0.0) + float(l)
    gn = float(np.max(np.abs(g))) if g.size else 0.0
    res = max(float(np.max(np.abs(r))) if r.size else 0.0, comp)
    return KKTReport(res, gn, res / max(1.0, gn), list(dict.fromkeys(names)), multipliers, r)


# ---- the accuracy of the simulations ------------------------------------------------------

def effective_relative_tolerance(problem):
    """The relative tolerance the problem's simulations run at.

    Parameters
    ----------
    problem : codesign.optimizer.problem.DesignProblem
        A problem.

    Returns
    -------
    float or None
        The problem's, else the runner's default, else the FMU's
        DefaultExperiment tolerance; None if none is declared.
    """
    for r in (problem.relative_tolerance, problem.runner.relative_tolerance):
        if r is not None:
            return float(r)
    de = problem.runner.default_experiment
    return float(de.tolerance) if de is not None and de.tolerance else None


@dataclass
class Accuracy:
    """How accurate a problem's values and gradients are at one design, and the thresholds.

    Parameters
    ----------
    relative_tolerance : float or None
        The simulations' tolerance.
    probe : str
        How the errors were measured (e.g. "rtol 1e-9 against 1e-7").
    objective_error : float
        |f - f_probe| / |f|.
    constraint_error : float
        The largest |c - c_probe| over the constraint rows, scaled by each ref.
    gradient_error : float
        The error of the gradients the optimality check uses, relative to max(1,
        their size): measured for exact gradients; for differenced ones the
        noise of their Richardson combination, 1.5 eps / h.
    gradients : str
        "exact", "fd" or "exact, fd for sensitivity-based responses".
    fd_step : float or None
        The finite-difference step, as a fraction of each variable's scale.
    kkt_threshold : float
        The larger of SAFETY x gradient_error and the square root of the values'
        error (what a line search on values that accurate can resolve), at least
        KKT_FLOOR.
    feasibility_threshold : float
        SAFETY x the value errors (at least FEASIBILITY_FLOOR).
    simulations : int
        The simulations the probe and the second differences ran.
    truncation_error : float
        The truncation error of the differenced gradients at the step used,
        measured (|D(h) - D(2h)| / 3, relative like `gradient_error`); the check
        uses their Richardson combination, so it is reported, not thresholded.
    jacobians : dict
        {response: Richardson-extrapolated jacobian} of the responses taken by
        finite differences (what `classify` checks optimality with).
    """
    relative_tolerance: float | None
    probe: str
    objective_error: float
    constraint_error: float
    gradient_error: float
    gradients: str
    fd_step: float | None
    kkt_threshold: float
    feasibility_threshold: float
    simulations: int = 0
    truncation_error: float = 0.0
    jacobians: dict = field(default_factory=dict, repr=False)

    def to_dict(self):
        """The accuracy as plain data (without the jacobians).

        Returns
        -------
        dict
        """
        d = asdict(self)
        d.pop("jacobians")
        return d


def _probe_settings(problem):
    """(relative tolerance, output interval, words) of the accuracy probe."""
    rtol = effective_relative_tolerance(problem)
    runner = problem.runner
    interval = problem.evaluator.output_interval
    own_solver = runner.last_path == "cs" or rtol is None
    if own_solver:
        # an FMU's own Co-Simulation may ignore the tolerance: halve its steps instead
        stop = float(problem.stop_time or runner.stop_time)
        base = interval or runner.output_interval or stop / 500
        tight = None if rtol is None else max(rtol / TIGHTER, 1e-14)
        return tight, base / 2, (f"output interval {base / 2:g} s against {base:g} s"
                                 + (f", rtol {tight:g} against {rtol:g}" if rtol else ""))
    tight = max(rtol / TIGHTER, 1e-14)
    return tight, interval, f"rtol {tight:g} against {rtol:g}"


def _probe_problem(problem, rtol, interval):
    """A copy of the problem whose simulations run at other settings (same runner)."""
    probe = copy.copy(problem)
    probe._point = None
    probe.relative_tolerance = rtol
    probe.evaluator = Evaluator(problem.runner, problem.evaluator.outputs,
                                fixed=problem.fixed, relative_tolerance=rtol,
                                stop_time=problem.stop_time, output_interval=interval)
    return probe


def fd_step_for(error, curvature=CURVATURE):
    """The central-difference step for values with a relative error `error`.

    Central differences err by M h^2 / 6 (truncation, M the third derivative
    relative to the value, taken as `CURVATURE` per unit of a scaled variable
    unless measured) plus error / h (noise); h = (3 error / M)^(1/3) minimises
    the sum.  Clipped to FD_STEP_RANGE.

    Parameters
    ----------
    error : float
        The relative error of the simulated values.
    curvature : float, optional
        M, e.g. as `measured_curvature` gives it (default `CURVATURE`).

    Returns
    -------
    float
        The step, as a fraction of each design variable's scale.

    Examples
    --------
    >>> f"{fd_step_for(1e-9):.3g}"
    '0.000311'
    """
    lo, hi = FD_STEP_RANGE
    return float(min(hi, max(lo, (3.0 * error / curvature) ** (1.0 / 3.0))))


def measured_curvature(accuracy):
    """The third derivative M that the measured truncation error implies, at least `CURVATURE`.

    The two differences D(h) and D(2h) differ by about 3 M h^2 / 6, so
    M = 6 truncation_error / h^2 (`Accuracy.truncation_error` is |D(h) - D(2h)| / 3).

    Parameters
    ----------
    accuracy : Accuracy
        A measurement with a finite-difference step.

    Returns
    -------
    float
    """
    h = accuracy.fd_step or 0.0
    if h <= 0:
        return CURVATURE
    return max(CURVATURE, 6.0 * accuracy.truncation_error / (h * h))


def _fd_error(error, h):
    """The error of central differences with step h of values accurate to `error`."""
    return error / h + CURVATURE * h * h / 6.0


def _rel_rows(a, b):
    """max |a - b| / max(1, |a|) row by row of two jacobians."""
    if a.size == 0:
        return 0.0
    scale = np.maximum(1.0, np.max(np.abs(a), axis=1))
    return float(np.max(np.max(np.abs(a - b), axis=1) / scale))


def measure_accuracy(problem, x, *, gradients=True, fd=None):
    """The error of the problem's values and gradients at x, from one more simulation per case.

    The design is simulated again at a tolerance `TIGHTER` times tighter (with
    half the output interval on an FMU's own Co-Simulation, which may ignore
    the tolerance); the differences are the errors.  Where a difference is
    smaller than a hundredth of the tolerance it is taken as that (a
    difference can vanish by chance).

    Parameters
    ----------
    problem : codesign.optimizer.problem.DesignProblem
        A set-up problem whose design x simulates.
    x : array_like
        The physical design vector.
    gradients : bool, optional
        Also measure the exact gradients' error (default True).
    fd : bool, optional
        The solver differences every response (default: the problem's
        gradient mode says).

    Returns
    -------
    Accuracy

    Raises
    ------
    codesign.optimizer.runner.SimulationError
        If x does not simulate.
    """
    x = np.asarray(x, dtype=float)
    point = problem.evaluate(x)
    rtol_used = effective_relative_tolerance(problem)
    rtol, interval, words = _probe_settings(problem)
    probe = _probe_problem(problem, rtol, interval)
    floor = max(1e-15, 0.01 * rtol_used) if rtol_used else 1e-15
    f = float(point.values[problem.objective.name][0])
    fs = _objective_scale(f)
    rows = problem.constraint_rows(point)
    runner = problem.runner
    # the probe shares the runner: what it reports of its last run (the path "auto"
    # chose, say) stays that of the problem's own simulations
    last = (runner.last_path, runner._last_interface)
    try:
        tight = probe.evaluate(x)
    except SimulationError:
        tight = None
    runner.last_path, runner._last_interface = last
    if tight is None:
        f_err = c_err = max(floor, rtol_used or 1e-6)
        words += " (the probe did not simulate: the tolerance is taken as the error)"
    else:
        f_err = max(floor, abs(float(tight.values[problem.objective.name][0]) - f) / fs)
        c_err = max(floor, float(np.max(np.abs(problem.constraint_rows(tight) - rows)))
                    if rows.size else 0.0)
    second = [name for name, r in problem.responses
              if r.case is not None and r.second_order]
    fd = problem.gradient_mode == "fd" if fd is None else fd
    fd_step = problem.fd_step_used if (fd or second) else None
    value_error = max(f_err, c_err)
    spans = problem.dxdz(x)
    scales = {problem.objective.name: fs, **{c.name: c.ref for c in problem.constraints}}
    g_err, kind, extrapolated, sims, trunc = floor, "exact", {}, 0, 0.0
    if gradients:
        sims0 = problem.simulations
        for name, r in problem.responses:
            a = problem.jacobian(x, name)
            if name in point.differenced:
                # the truncation error, measured: the same differences at twice the step;
                # the Richardson combination (4 D(h) - D(2h)) / 3 is what the KKT check uses
                b = problem.jacobian(x, name, step=2.0 * problem.fd_step_used)
                extrapolated[name] = (4.0 * a - b) / 3.0
                trunc = max(trunc, _rel_rows(a * spans / scales[name],
                                             b * spans / scales[name]) / 3.0)
                # the combination's own error: the values' noise through its weights
                g_err = max(g_err, 1.5 * value_error / problem.fd_step_used)
            elif tight is not None and r.case is not None:
                b = probe.jacobian(x, name)
                g_err = max(g_err, _rel_rows(a * spans / scales[name],
                                             b * spans / scales[name]))
        sims = problem.simulations - sims0
        if point.differenced:
            kind = ("fd" if all(name in point.differenced for name, r in problem.responses
                                if r.case is not None)
                    else "exact, fd for sensitivity-based responses")
    if fd and not point.differenced:
        # the solver differences the scaled functions itself (a reference run)
        g_err, kind = max(g_err, _fd_error(value_error, fd_step)), "fd (by the solver)"
    sims += probe.simulations
    # a line search compares values accurate to value_error: near a stationary point a
    # step that removes a first-order residual r gains about r^2, so below r ~ sqrt(error)
    # progress cannot be told from noise, whatever the gradients' own accuracy
    kkt_threshold = max(KKT_FLOOR, SAFETY * g_err, math.sqrt(value_error))
    return Accuracy(rtol_used, words, f_err, c_err, g_err, kind, fd_step, kkt_threshold,
                    max(FEASIBILITY_FLOOR, SAFETY * value_error), sims, trunc, extrapolated)


# ---- the status -------------------------------------------------------------------------

def violated_constraints(problem, point, tol):
    """The constraints violated by more than `tol` (scaled) at a point.

    Parameters
    ----------
    problem : codesign.optimizer.problem.DesignProblem
        A set-up problem.
    point : codesign.optimizer.problem.Point
        A point from `evaluate`.
    tol : float
        The feasibility threshold in scaled units.

    Returns
    -------
    list of dict
        {"name", "value" (the worst value), "limit", "bound" ("upper" or
        "lower"), "violation" (in the constraint's unit)} per violated constraint.
    """
    out = []
    for c in problem.constraints:
        g = np.asarray(point.values[c.name], dtype=float)
        worst = None
        if c.upper is not None:
            k = int(np.argmax(g))
            if g[k] - c.upper > tol * c.ref:
                worst = {"name": c.name, "value": float(g[k]), "limit": c.upper,
                         "bound": "upper", "violation": float(g[k] - c.upper)}
        if c.lower is not None:
            k = int(np.argmin(g))
            if c.lower - g[k] > tol * c.ref and (worst is None or
                                                 c.lower - g[k] > worst["violation"]):
                worst = {"name": c.name, "value": float(g[k]), "limit": c.lower,
                         "bound": "lower", "violation": float(c.lower - g[k])}
        if worst is not None:
            out.append(worst)
    return out


@dataclass
class Termination:
    """How a solve ended: the status and the numbers that decide it.

    Parameters
    ----------
    status : str
        One of `STATUSES`.
    reason : str
        The decision in words.
    kkt_residual : float
        `KKTReport.relative_residual` at the design.
    kkt_threshold : float
        What it is compared with.
    max_violation : float
        The largest scaled constraint violation.
    feasibility_threshold : float
        What it is compared with.
    solver_message : str
        The solver's own message.
    active : list of str
        The active bounds and constraints.
    multipliers : dict
        Their multipliers.
    violated : list of dict
        `violated_constraints` (infeasible designs).
    accuracy : Accuracy
        The errors the thresholds come from.
    """
    status: str
    reason: str
    kkt_residual: float
    kkt_threshold: float
    max_violation: float
    feasibility_threshold: float
    solver_message: str
    active: list = field(default_factory=list)
    multipliers: dict = field(default_factory=dict)
    violated: list = field(default_factory=list)
    accuracy: Accuracy | None = None

    @property
    def converged(self):
        """True when the status is "converged"."""
        return self.status == "converged"

    def to_dict(self):
        """The termination as plain data (for results.json).

        Returns
        -------
        dict
        """
        d = asdict(self)
        d["accuracy"] = self.accuracy.to_dict() if self.accuracy else None
        return d


def _advice(accuracy):
    tips = []
    if accuracy is not None and "fd" in accuracy.gradients:
        tips.append("finite-difference gradients: a tighter relative_tolerance lowers their "
                    "error")
    tips.append("more iterations (maxiter), or another start")
    return "; ".join(tips)


def classify(problem, x, accuracy, *, iteration_limit=False, solver_message="",
             least_violation=None):
    """The status of a design a solve ended on.

    Parameters
    ----------
    problem : codesign.optimizer.problem.DesignProblem
        A set-up problem.
    x : array_like
        The physical design vector (it must simulate).
    accuracy : Accuracy
        The thresholds (`measure_accuracy`).
    iteration_limit : bool, optional
        The solver stopped at its iteration limit.
    solver_message : str, optional
        The solver's message, kept in the report.
    least_violation : bool, optional
        True when x is the end of a search for the least violation that found
        no feasible point: an infeasible x is then reported "infeasible"
        (otherwise "stalled", since a feasible point may exist).

    Returns
    -------
    Termination
    """
    x = np.asarray(x, dtype=float)
    point = problem.evaluate(x)
    viol = problem.violation(point)
    tol_f = accuracy.feasibility_threshold
    k = kkt(problem, x, active_tol=max(1e-6, tol_f), jacobians=accuracy.jacobians)
    common = dict(kkt_residual=k.relative_residual, kkt_threshold=accuracy.kkt_threshold,
                  max_violation=viol, feasibility_threshold=tol_f,
                  solver_message=solver_message, active=k.active, multipliers=k.multipliers,
                  accuracy=accuracy)
    if viol > tol_f:
        violated = violated_constraints(problem, point, tol_f)
        listed = "; ".join(f"{v['name']} = {v['value']:.6g} against the limit {v['limit']:g}"
                           for v in violated)
        if least_violation:
            return Termination("infeasible", f"no design found satisfies the constraints: "
                               f"the least violation {viol:.3g} (scaled) is above the "
                               f"threshold {tol_f:.1e}; {listed} (a local search: starts = N "
                               f"looks elsewhere)", violated=violated, **common)
        return Termination("stalled", f"the solver stopped on an infeasible design "
                           f"(violation {viol:.3g} > {tol_f:.1e}: {listed}); "
                           + _advice(accuracy), violated=violated, **common)
    if k.relative_residual <= accuracy.kkt_threshold:
        return Termination("converged", f"first-order optimal: KKT residual "
                           f"{k.relative_residual:.2e} <= {accuracy.kkt_threshold:.1e}, "
                           f"violation {viol:.2e} <= {tol_f:.1e}", **common)
    why = (f"KKT residual {k.relative_residual:.2e} above the threshold "
           f"{accuracy.kkt_threshold:.1e} that the gradients' error "
           f"{accuracy.gradient_error:.1e} allows")
    if iteration_limit:
        return Termination("iteration limit", f"the iteration limit was reached with the {why}",
                           **common)
    return Termination("stalled", f"the solver stopped ({solver_message}) with the {why}; "
                       + _advice(accuracy), **common)
