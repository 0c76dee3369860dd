"""The thesis's problem types (chapter 4) as builders of declared problems.

Nothing here is specific to one model: names of the cost, the signals and
the design variables are arguments.

- tracking_problem      P-opt: minimise the cost J(tf)                       (4.1.1)
- sensitivity_problem   S-opt: min-max of |d(v)/d(p)(t)|, J <= 1.05 J_popt    (4.1.2-4.1.3)
- variability_problem   V-opt: min-max of V^u(t), J <= 1.05 J_popt            (4.1.4)
- tolerance_problem     T-opt: widest band [b + lower, b + upper] with
                        |J(end) - J_nom| <= 0.002 J_nom at both ends          (4.1.5)

The min-max problems bound their signal between the output times too
(``continuous=True``, the default): one epigraph row per output interval,
the largest (and for |.| the smallest) value there of the piecewise cubic
through the samples -- Hermite with the recorded der() outputs where the
FMU has them (`codesign.optimizer.peaks`, `codesign.optimizer.objectives`).  The number of rows
is fixed by the output grid and each is continuous in the design, as SLSQP
needs.  ``continuous=False`` gives the thesis's rows at the output times.
"""
from __future__ import annotations

from functools import partial

import numpy as np

from .objectives import (Epigraph, FinalValue, Linear, SensitivitySamples, Variability,
                         with_time_derivatives)
from .problem import DesignProblem, ProblemError

__all__ = ["tracking_problem", "sensitivity_problem", "variability_problem", "tolerance_problem",
           "tolerance_start", "final_value_of", "LogBands"]

BETA = "beta"           # the name of the bound variable of the min-max problems


def _with_design_vars(problem, design_vars, bounds=None, log=(), refs=None):
    bounds, refs = bounds or {}, refs or {}
    for n in design_vars:
        lo, hi = bounds.get(n, (None, None))
        ref0, ref = refs.get(n, (None, None))
        problem.add_design_var(n, lo, hi, log=n in log, ref=ref, ref0=ref0)
    return problem


def final_value_of(cost):
    """The default cost response: a factory of `FinalValue(cost)` in a given case.

    Parameters
    ----------
    cost : str
        The output whose final value is the cost (e.g. "J").

    Returns
    -------
    callable
        ``response(case="nominal")`` returns an `codesign.optimizer.objectives.FinalValue`.

    Examples
    --------
    >>> final_value_of("J")(case="upper_L").describe()
    'J(tf)'
    """
    return lambda case="nominal": FinalValue(cost, case=case)


def tracking_problem(fmu, design_vars, *, cost="J", bounds=None, log=(), refs=None,
                     name="popt", cost_response=None, **settings):
    """P-opt (thesis 4.1.1): minimise the cost over the design variables.

    Parameters
    ----------
    fmu : str or pathlib.Path or codesign.optimizer.runner.FMURunner
        The FMU (see `codesign.optimizer.problem.DesignProblem`).
    design_vars : list of str
        The FMU parameters optimised.
    cost : str, optional
        The cost output (default "J"), read at the end time.
    bounds : dict, optional
        {name: (lower, upper)}; None or a missing name: the FMU's min and max.
    log : collection of str, optional
        The variables optimised in log scale.
    refs : dict, optional
        {name: (ref0, ref)}, the scaling (default: the bounds).
    name : str, optional
        The problem's name (default "popt").
    cost_response : callable, optional
        ``cost_response(case)`` returns another cost response than the final
        value of `cost`, e.g. an `codesign.optimizer.objectives.Integral`.
    **settings
        Keyword arguments of `codesign.optimizer.problem.DesignProblem` (fixed,
        relative_tolerance, output_interval, stop_time, fd_step, gradients,
        mapper, ...).

    Returns
    -------
    codesign.optimizer.problem.DesignProblem
        The declared problem (call `setup`, or pass it to `codesign.optimizer.solve.solve`).

    Examples
    --------
    >>> p = tracking_problem(fmu_path, ["Kp", "Kd"], bounds={"Kp": (10.0, 500.0)}, log=["Kp"])
    >>> p.objective.name, [v.log for v in p.variables]
    ('J', [True, False])
    >>> p.close()
    """
    p = DesignProblem(fmu, name=name, **settings)
    _with_design_vars(p, design_vars, bounds, log, refs)
    p.add_objective(cost, (cost_response or final_value_of(cost))())
    return p


def _sampled(make, runner, continuous):
    """The signal `make(...)` builds, read on the output grid or continuous (with the
    Hermite rule where the FMU records the der() outputs it needs)."""
    if not continuous:
        return make(continuous=False)
    return with_time_derivatives(partial(make, continuous=True), runner.variables)


def _min_max(name, fmu, design_vars, signals, *, cost, cost_limit, beta_ref, bounds, settings,
             log=(), refs=None, cost_response=None, continuous=True):
    p = DesignProblem(fmu, name=name, **settings)
    _with_design_vars(p, design_vars, bounds, log, refs)
    p.add_auxiliary_var(BETA, 0.0, np.inf, ref=beta_ref, ref0=0.0)
    p.add_objective(BETA, Linear({BETA: 1.0}), ref=beta_ref)
    for label, make, absolute in signals:
        signal = _sampled(make, p.runner, continuous)
        p.add_constraint(label, Epigraph(signal, BETA, absolute=absolute), upper=0.0,
                         ref=beta_ref)
    # performance kept within 5 % of the tracking optimum (thesis 4.1.2)
    p.add_constraint(f"{cost} <= limit", (cost_response or final_value_of(cost))(),
                     upper=cost_limit, ref=cost_limit)
    return p


def sensitivity_problem(fmu, design_vars, signals, *, cost="J", cost_limit, beta_ref=1.0,
                        bounds=None, log=(), refs=None, name="sopt", cost_response=None,
                        continuous=True, **settings):
    """S-opt (thesis 4.1.2-4.1.3): minimise the peak |d(v)/d(p)(t)| with the cost bounded.

    Minimises beta subject to |d(v)/d(p)(t)| <= beta for every (v, p) in
    `signals`, and cost <= `cost_limit`; beta is the auxiliary design
    variable `BETA`.  Start it at the largest signal (feasible).  The bound
    holds on the interpolant between the output times (`continuous`, the
    default: per output interval its largest and smallest value), or at the
    output times only.

    Parameters
    ----------
    fmu : str or pathlib.Path or codesign.optimizer.runner.FMURunner
        The FMU (see `codesign.optimizer.problem.DesignProblem`).
    design_vars : list of str
        The FMU parameters optimised.
    signals : list of (str, str)
        The (output, parameter) pairs whose sensitivities are bounded.
    cost : str, optional
        The cost output (default "J").
    cost_limit : float
        The largest cost allowed, e.g. 1.05 times P-opt's.
    beta_ref : float, optional
        The scale of beta (default 1; the signals' peak at the start is a
        good one).
    bounds : dict, optional
        {name: (lower, upper)}; None or a missing name: the FMU's min and max.
    log : collection of str, optional
        The variables optimised in log scale.
    refs : dict, optional
        {name: (ref0, ref)}, the scaling (default: the bounds).
    name : str, optional
        The problem's name (default "sopt").
    cost_response : callable, optional
        As in `tracking_problem`.
    continuous : bool, optional
        Bound the signals between the output times (default True) or at them only.
    **settings
        Keyword arguments of `codesign.optimizer.problem.DesignProblem` (fixed,
        relative_tolerance, output_interval, stop_time, fd_step, gradients,
        mapper, ...).

    Returns
    -------
    codesign.optimizer.problem.DesignProblem

    Examples
    --------
    >>> p = sensitivity_problem(fmu_path, ["Kp", "Kd"], [("theta", "L")], cost_limit=1.0)
    >>> signal = p.constraints[0].response.signal
    >>> signal.describe(), signal.outputs([])
    ('d(theta)/d(L)(t)', ['d(theta)/d(L)', 'der(d(theta)/d(L))'])
    >>> p.close()
    """
    sig = [(f"|d({v})/d({w})| <= beta", partial(SensitivitySamples, v, w), True)
           for v, w in signals]
    return _min_max(name, fmu, design_vars, sig, cost=cost, cost_limit=cost_limit,
                    beta_ref=beta_ref, bounds=bounds, settings=settings, log=log, refs=refs,
                    cost_response=cost_response, continuous=continuous)


def variability_problem(fmu, design_vars, integrand, variations, *, cost="J", cost_limit,
                        beta_ref=1.0, bounds=None, log=(), refs=None, name="vopt",
                        bound="upper", cost_response=None, continuous=True, **settings):
    """V-opt (thesis 4.1.4): minimise the peak variability of an integrand with the cost bounded.

    Minimises beta subject to V^u(t) <= beta (eq. 4.2, 4.4), or with
    ``bound="lower"`` -V^l(t) <= beta (eq. 4.3, 4.5), and cost <= `cost_limit`;
    between the output times too (`continuous`, the default: every branch's
    largest value on each output interval), or at the output times only.

    Parameters
    ----------
    fmu : str or pathlib.Path or codesign.optimizer.runner.FMURunner
        The FMU (see `codesign.optimizer.problem.DesignProblem`).
    design_vars : list of str
        The FMU parameters optimised.
    integrand : codesign.optimizer.objectives.Signal or Square or SquaredError
        The varied function.
    variations : dict
        {parameter: (lower, upper)}, lower <= 0 <= upper, in the parameter's unit.
    cost : str, optional
        The cost output (default "J").
    cost_limit : float
        The largest cost allowed.
    beta_ref : float, optional
        The scale of beta (default 1).
    bounds : dict, optional
        {name: (lower, upper)}; None or a missing name: the FMU's min and max.
    log : collection of str, optional
        The variables optimised in log scale.
    refs : dict, optional
        {name: (ref0, ref)}, the scaling (default: the bounds).
    name : str, optional
        The problem's name (default "vopt").
    bound : {"upper", "lower"}, optional
        Which variability (default "upper").
    cost_response : callable, optional
        As in `tracking_problem`.
    continuous : bool, optional
        Bound the variability between the output times (default True) or at them only.
    **settings
        Keyword arguments of `codesign.optimizer.problem.DesignProblem` (fixed,
        relative_tolerance, output_interval, stop_time, fd_step, gradients,
        mapper, ...).

    Returns
    -------
    codesign.optimizer.problem.DesignProblem
    """
    make = partial(Variability, integrand, variations, bound=bound)
    sig = [(f"{make().describe()} <= beta", make, False)]
    return _min_max(name, fmu, design_vars, sig, cost=cost, cost_limit=cost_limit,
                    beta_ref=beta_ref, bounds=bounds, settings=settings, log=log, refs=refs,
                    cost_response=cost_response, continuous=continuous)


def tolerance_problem(fmu, nominal, toleranced, *, cost="J", nominal_cost, change=0.002,
                      max_fraction=0.25, spans=None, corners=False, points=(), objective="sum",
                      cost_limit=None, cost_response=None, name="topt", **settings):
    """T-opt (thesis 4.1.5): the widest box of tolerances around a design with the cost bounded.

    The design variables are the offsets ``lower_<p>`` in [-span_p, 0] and
    ``upper_<p>`` in [0, span_p] of each toleranced variable p around the
    nominal design; the cost is constrained to |cost - nominal_cost| <=
    change * nominal_cost at both ends of every band (one case each, exact
    gradients from d(cost)/d(p) there), at every corner of the box with
    `corners`, and at each of `points`.  The other parameters stay at `nominal`.

    Parameters
    ----------
    fmu : str or pathlib.Path or codesign.optimizer.runner.FMURunner
        The FMU.
    nominal : dict
        The nominal design, {parameter: value}.
    toleranced : list of str
        The variables given tolerances.
    cost : str, optional
        The cost output (default "J").
    nominal_cost : float
        The cost at the nominal design.
    change : float, optional
        The allowed relative change of the cost (default 0.002, 0.2 %).
    max_fraction : float, optional
        The default span of a band, as a fraction of |value| (default 0.25).
    spans : dict, optional
        {variable: largest offset}, in its unit.
    corners : bool, optional
        Also constrain the cost at every corner of the box (default False).
    points : sequence of tuple, optional
        Further points, as fractions a_p in [0, 1] of each band, in the order
        of `toleranced` (b_p + (1 - a_p) lower_p + a_p upper_p).
    objective : {"sum", "log"}, optional
        Maximise the sum of the bands (default), or the box's log-volume
        sum(log(upper - lower)), which widens every band (the offsets then stay
        at least 1e-6 span from 0).
    cost_limit : float, optional
        Instead of the band around `nominal_cost`, keep the cost at every point
        below this value (the box a cost budget allows).
    cost_response : callable, optional
        As in `tracking_problem`.
    name : str, optional
        The problem's name (default "topt").
    **settings
        Keyword arguments of `codesign.optimizer.problem.DesignProblem` (fixed,
        relative_tolerance, output_interval, stop_time, fd_step, gradients,
        mapper, ...).

    Returns
    -------
    codesign.optimizer.problem.DesignProblem

    Raises
    ------
    codesign.optimizer.errors.ProblemError
        If `objective` is unknown, a toleranced variable is not in `nominal`, a
        span is not positive, or a point is not one fraction in [0, 1] per
        toleranced variable.

    Examples
    --------
    >>> p = tolerance_problem(fmu_path, {"L": 1.0, "k": 100.0}, ["L", "k"], nominal_cost=0.01,
    ...                       corners=True)
    >>> p.names
    ['lower_L', 'upper_L', 'lower_k', 'upper_k']
    >>> len(p.cases), len(p.constraints)        # 4 band ends and 4 corners
    (8, 8)
    >>> p.close()
    """
    if objective not in ("sum", "log"):
        raise ProblemError(f"tolerance objective must be 'sum' or 'log', not {objective!r}")
    import itertools
    for t in toleranced:
        if t not in nominal:
            raise ProblemError(f"toleranced variable {t!r} is not in the nominal design "
                               f"({', '.join(nominal)})")
    spans = dict(spans or {})
    p = DesignProblem(fmu, name=name, **settings)
    coeff = {}
    total = 0.0
    for t in toleranced:
        span = float(spans.get(t, max_fraction * abs(nominal[t]) or max_fraction))
        if not span > 0:
            raise ProblemError(f"tolerance span of {t!r} must be positive, got {span:g}")
        total += span
        inner = 1e-6 * span if objective == "log" else 0.0
        p.add_auxiliary_var(f"lower_{t}", -span, -inner, ref0=0.0, ref=-span)
        p.add_auxiliary_var(f"upper_{t}", inner, span, ref0=0.0, ref=span)
        coeff[f"upper_{t}"], coeff[f"lower_{t}"] = -1.0, 1.0
    if objective == "log":
        p.add_objective("-log(band volume)", LogBands(toleranced), ref=1.0)
    else:
        p.add_objective("-band", Linear(coeff), ref=total)
    band = change * abs(nominal_cost)
    response = cost_response or final_value_of(cost)

    def limit(case, label):
        if cost_limit is not None:
            p.add_constraint(f"{cost}({label}) <= limit", response(case), upper=cost_limit,
                             ref=abs(cost_limit) or 1.0)
        else:
            p.add_constraint(f"|{cost}({label}) - {cost}_nom|", response(case),
                             lower=nominal_cost - band, upper=nominal_cost + band, ref=band)

    for t in toleranced:
        for end in ("lower", "upper"):
            case = f"{end}_{t}"
            p.add_case(case, base=dict(nominal), terms={t: {case: 1.0}})
            limit(case, f"{t} {end}")
    if corners and len(toleranced) > 1:
        for ends in itertools.product(("lower", "upper"), repeat=len(toleranced)):
            offsets = [f"{e}_{t}" for e, t in zip(ends, toleranced)]
            case = "corner_" + "_".join(offsets)
            p.add_case(case, base=dict(nominal),
                       terms={t: {o: 1.0} for t, o in zip(toleranced, offsets)})
            limit(case, ", ".join(f"{t} {e}" for e, t in zip(ends, toleranced)))
    for k, point in enumerate(points):
        if len(point) != len(toleranced) or not all(0.0 <= a <= 1.0 for a in point):
            raise ProblemError(f"tolerance point {point!r}: one fraction in [0, 1] per "
                               f"toleranced variable ({', '.join(toleranced)})")
        case = f"point_{k}"
        p.add_case(case, base=dict(nominal),
                   terms={t: {f"lower_{t}": 1.0 - a, f"upper_{t}": a}
                          for t, a in zip(toleranced, point)})
        limit(case, ", ".join(f"{t} at {a:.3f} of the band" for t, a in zip(toleranced, point)))
    return p


class LogBands(Linear):
    """Minus the log-volume of a box of bands, -sum_p log(upper_p - lower_p); exact gradient.

    A function of the design vector alone (the T-opt objective with
    ``objective="log"``).

    Parameters
    ----------
    toleranced : list of str
        The toleranced variables p (the design has ``lower_<p>`` and ``upper_<p>``).

    Examples
    --------
    >>> f = LogBands(["L"])
    >>> x = {"lower_L": -0.5, "upper_L": 0.5}
    >>> f.value(None, x), f.x_jacobian(x, ["lower_L", "upper_L"], 1)
    (array([-0.]), array([[ 1., -1.]]))
    """
    case = None

    def __init__(self, toleranced):
        self.toleranced = list(toleranced)

    def value(self, traj, x):
        """-sum_p log(upper_p - lower_p).

        Parameters
        ----------
        traj : None
            Unused (no simulation).
        x : dict
            The design, with every ``lower_<p>`` and ``upper_<p>``.

        Returns
        -------
        numpy.ndarray
            Shape (1,).
        """
        return np.array([-sum(np.log(x[f"upper_{t}"] - x[f"lower_{t}"])
                              for t in self.toleranced)])

    def x_jacobian(self, x, names, m):
        """The derivative in the offsets: +-1 / (upper_p - lower_p).

        Parameters
        ----------
        x : dict
            The design.
        names : list of str
            The problem's design variables, in order.
        m : int
            The number of values (1).

        Returns
        -------
        numpy.ndarray
            Shape (1, len(names)).
        """
        jac = np.zeros((1, len(names)))
        for t in self.toleranced:
            w = 1.0 / (x[f"upper_{t}"] - x[f"lower_{t}"])
            jac[0, names.index(f"upper_{t}")] = -w
            jac[0, names.index(f"lower_{t}")] = w
        return jac

    def describe(self):
        """The label ``-sum log(upper - lower)``.

        Returns
        -------
        str
        """
        return "-sum log(upper - lower)"


def tolerance_start(nominal, toleranced, fraction=1e-4):
    """A small band to start T-opt from, inside the constraints for a smooth cost.

    Parameters
    ----------
    nominal : dict
        The nominal design.
    toleranced : list of str
        The toleranced variables.
    fraction : float, optional
        The half-width as a fraction of |value| (of 1 for a value of 0),
        default 1e-4.

    Returns
    -------
    dict
        {``lower_<p>``: -half-width, ``upper_<p>``: +half-width}.

    Examples
    --------
    >>> tolerance_start({"L": 2.0, "c": 0.0}, ["L", "c"], fraction=0.01)
    {'lower_L': -0.02, 'upper_L': 0.02, 'lower_c': -0.01, 'upper_c': 0.01}
    """
    x = {}
    for t in toleranced:
        s = fraction * (abs(nominal[t]) or 1.0)
        x[f"lower_{t}"], x[f"upper_{t}"] = -s, s
    return x
