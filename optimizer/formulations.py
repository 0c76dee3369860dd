"""The thesis's problem types (chapter 4) as builders of declared problems.

Nothing here is specific to one model: names of the cost, the signals and
the design variables are arguments.

- tracking_problem      P-opt: minimise the cost J(tf)                       (4.1.1)
- sensitivity_problem   S-opt: min-max of |d(v)/d(p)(t_k)|, J <= 1.05 J_popt  (4.1.2-4.1.3)
- variability_problem   V-opt: min-max of V^u(t_k), J <= 1.05 J_popt          (4.1.4)
- tolerance_problem     T-opt: widest band [b + lower, b + upper] with
                        |J(end) - J_nom| <= 0.002 J_nom at both ends          (4.1.5)
"""
from __future__ import annotations

import numpy as np

from .objectives import (Epigraph, FinalValue, Linear, SensitivitySamples, Variability)
from .problem import DesignProblem, ProblemError

BETA = "beta"


def _with_design_vars(problem, design_vars, bounds=None, log=(), refs=None):
    bounds, refs = bounds or {}, refs or {}
    for n in design_vars:
        lo, hi = bounds.get(n, (None, None))
        ref0, ref = refs.get(n, (None, None))
        problem.add_design_var(n, lo, hi, log=n in log, ref=ref, ref0=ref0)
    return problem


def final_value_of(cost):
    """The default cost response: `cost` at the end time, in a given case."""
    return lambda case="nominal": FinalValue(cost, case=case)


def tracking_problem(fmu, design_vars, *, cost="J", bounds=None, log=(), refs=None,
                     name="popt", cost_response=None, **settings):
    """P-opt: minimise cost(tf) over the design variables (`log`: those optimised
    in log scale; `cost_response(case)`: another cost response than the final
    value of `cost`, e.g. an `Integral`)."""
    p = DesignProblem(fmu, name=name, **settings)
    _with_design_vars(p, design_vars, bounds, log, refs)
    p.add_objective(cost, (cost_response or final_value_of(cost))())
    return p


def _min_max(name, fmu, design_vars, signals, *, cost, cost_limit, beta_ref, bounds, settings,
             log=(), refs=None, cost_response=None):
    p = DesignProblem(fmu, name=name, **settings)
    _with_design_vars(p, design_vars, bounds, log, refs)
    p.add_auxiliary_var(BETA, 0.0, np.inf, ref=beta_ref, ref0=0.0)
    p.add_objective(BETA, Linear({BETA: 1.0}), ref=beta_ref)
    for label, signal, absolute in signals:
        p.add_constraint(label, Epigraph(signal, BETA, absolute=absolute), upper=0.0,
                         ref=beta_ref)
    # performance kept within 5 % of the tracking optimum (thesis 4.1.2)
    p.add_constraint(f"{cost} <= limit", (cost_response or final_value_of(cost))(),
                     upper=cost_limit, ref=cost_limit)
    return p


def sensitivity_problem(fmu, design_vars, signals, *, cost="J", cost_limit, beta_ref=1.0,
                        bounds=None, log=(), refs=None, name="sopt", cost_response=None,
                        **settings):
    """S-opt: minimise beta s.t. |d(v)/d(p)(t_k)| <= beta for (v, p) in signals,
    cost <= cost_limit.  Start with beta at the largest signal (feasible)."""
    sig = [(f"|d({v})/d({w})| <= beta", SensitivitySamples(v, w), True) for v, w in signals]
    return _min_max(name, fmu, design_vars, sig, cost=cost, cost_limit=cost_limit,
                    beta_ref=beta_ref, bounds=bounds, settings=settings, log=log, refs=refs,
                    cost_response=cost_response)


def variability_problem(fmu, design_vars, integrand, variations, *, cost="J", cost_limit,
                        beta_ref=1.0, bounds=None, log=(), refs=None, name="vopt",
                        bound="upper", cost_response=None, **settings):
    """V-opt: minimise beta s.t. V^u(t_k) <= beta (eq. 4.2, 4.4), cost <= cost_limit
    (`bound="lower"`: -V^l(t_k) <= beta, eq. 4.3, 4.5)."""
    v = Variability(integrand, variations, bound=bound)
    sig = [(f"{v.describe()} <= beta", v, False)]
    return _min_max(name, fmu, design_vars, sig, cost=cost, cost_limit=cost_limit,
                    beta_ref=beta_ref, bounds=bounds, settings=settings, log=log, refs=refs,
                    cost_response=cost_response)


def tolerance_problem(fmu, nominal, toleranced, *, cost="J", nominal_cost, change=0.002,
                      max_fraction=0.25, spans=None, corners=False, points=(), objective="sum",
                      cost_limit=None, cost_response=None, name="topt", **settings):
    """T-opt: design variables `lower_<p>` in [-span_p, 0] and `upper_<p>` in
    [0, span_p] around the nominal design (span_p = spans[p], default
    max_fraction |b_p|); maximise sum(upper - lower) s.t. |cost(b_p + offset) -
    nominal_cost| <= change * nominal_cost at each end (one simulation per end;
    exact gradients from d(cost)/d(p) there).  With `corners` (several
    toleranced variables) also at every corner of the box of bands, where all
    of them are off nominal at once, and at each of `points`: fractions
    (a_p in [0, 1] per toleranced variable, in order) of the box, i.e. b_p +
    (1 - a_p) lower_p + a_p upper_p (interior points where sampling found the
    cost non-monotone).  Other parameters stay at `nominal`.

    objective: "sum" maximises sum(upper - lower); "log" maximises
    sum(log(upper - lower)), the log-volume of the box, which widens every band
    rather than trading one away for another (offsets then stay at least
    1e-6 span away from 0).

    cost_limit: instead of the band around nominal_cost, the cost at every
    point must stay below this value (the box a cost budget allows)."""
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
    """-sum_p log(upper_p - lower_p), of the design vector only; exact gradient."""
    case = None

    def __init__(self, toleranced):
        self.toleranced = list(toleranced)

    def value(self, traj, x):
        return np.array([-sum(np.log(x[f"upper_{t}"] - x[f"lower_{t}"])
                              for t in self.toleranced)])

    def x_jacobian(self, x, names, m):
        jac = np.zeros((1, len(names)))
        for t in self.toleranced:
            w = 1.0 / (x[f"upper_{t}"] - x[f"lower_{t}"])
            jac[0, names.index(f"upper_{t}")] = -w
            jac[0, names.index(f"lower_{t}")] = w
        return jac

    def describe(self):
        return "-sum log(upper - lower)"


def tolerance_start(nominal, toleranced, fraction=1e-4):
    """A small band to start T-opt from (inside the constraints for smooth costs)."""
    x = {}
    for t in toleranced:
        s = fraction * (abs(nominal[t]) or 1.0)
        x[f"lower_{t}"], x[f"upper_{t}"] = -s, s
    return x
