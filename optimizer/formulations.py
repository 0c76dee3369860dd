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


def _with_design_vars(problem, design_vars, bounds=None):
    bounds = bounds or {}
    for n in design_vars:
        lo, hi = bounds.get(n, (None, None))
        problem.add_design_var(n, lo, hi)
    return problem


def tracking_problem(fmu, design_vars, *, cost="J", bounds=None, **settings):
    """P-opt: minimise cost(tf) over the design variables."""
    p = DesignProblem(fmu, name="popt", **settings)
    _with_design_vars(p, design_vars, bounds)
    p.add_objective(cost, FinalValue(cost))
    return p


def _min_max(name, fmu, design_vars, signals, *, cost, cost_limit, beta_ref, bounds, settings):
    p = DesignProblem(fmu, name=name, **settings)
    _with_design_vars(p, design_vars, bounds)
    p.add_auxiliary_var(BETA, 0.0, np.inf, ref=beta_ref, ref0=0.0)
    p.add_objective(BETA, Linear({BETA: 1.0}), ref=beta_ref)
    for label, signal, absolute in signals:
        p.add_constraint(label, Epigraph(signal, BETA, absolute=absolute), upper=0.0,
                         ref=beta_ref)
    # performance kept within 5 % of the tracking optimum (thesis 4.1.2)
    p.add_constraint(f"{cost} <= limit", FinalValue(cost), upper=cost_limit, ref=cost_limit)
    return p


def sensitivity_problem(fmu, design_vars, signals, *, cost="J", cost_limit, beta_ref=1.0,
                        bounds=None, **settings):
    """S-opt: minimise beta s.t. |d(v)/d(p)(t_k)| <= beta for (v, p) in signals,
    cost <= cost_limit.  Start with beta at the largest signal (feasible)."""
    sig = [(f"|d({v})/d({w})| <= beta", SensitivitySamples(v, w), True) for v, w in signals]
    return _min_max("sopt", fmu, design_vars, sig, cost=cost, cost_limit=cost_limit,
                    beta_ref=beta_ref, bounds=bounds, settings=settings)


def variability_problem(fmu, design_vars, integrand, variations, *, cost="J", cost_limit,
                        beta_ref=1.0, bounds=None, **settings):
    """V-opt: minimise beta s.t. V^u(t_k) <= beta (eq. 4.2, 4.4), cost <= cost_limit."""
    sig = [(f"V^u[{integrand.describe()}] <= beta", Variability(integrand, variations), False)]
    return _min_max("vopt", fmu, design_vars, sig, cost=cost, cost_limit=cost_limit,
                    beta_ref=beta_ref, bounds=bounds, settings=settings)


def tolerance_problem(fmu, nominal, toleranced, *, cost="J", nominal_cost, change=0.002,
                      max_fraction=0.25, **settings):
    """T-opt: design variables `lower_<p>` in [-max_fraction |b_p|, 0] and
    `upper_<p>` in [0, max_fraction |b_p|] around the nominal design; maximise
    sum(upper - lower) s.t. |cost(b_p + offset) - nominal_cost| <= change *
    nominal_cost at each end (one simulation per end; exact gradients from
    d(cost)/d(p) there).  Other parameters stay at `nominal`."""
    for t in toleranced:
        if t not in nominal:
            raise ProblemError(f"toleranced variable {t!r} is not in the nominal design "
                               f"({', '.join(nominal)})")
    p = DesignProblem(fmu, name="topt", **settings)
    coeff = {}
    for t in toleranced:
        span = max_fraction * abs(nominal[t]) or max_fraction
        p.add_auxiliary_var(f"lower_{t}", -span, 0.0, ref0=0.0, ref=-span)
        p.add_auxiliary_var(f"upper_{t}", 0.0, span, ref0=0.0, ref=span)
        coeff[f"upper_{t}"], coeff[f"lower_{t}"] = -1.0, 1.0
    p.add_objective("-band", Linear(coeff), ref=sum(max_fraction * abs(nominal[t]) or 1.0
                                                    for t in toleranced))
    band = change * abs(nominal_cost)
    for t in toleranced:
        for end in ("lower", "upper"):
            case = f"{end}_{t}"
            p.add_case(case, base=dict(nominal), terms={t: {case: 1.0}})
            p.add_constraint(f"|{cost}({t} {end}) - {cost}_nom|", FinalValue(cost, case=case),
                             lower=nominal_cost - band, upper=nominal_cost + band, ref=band)
    return p


def tolerance_start(nominal, toleranced, fraction=1e-4):
    """A small band to start T-opt from (inside the constraints for smooth costs)."""
    x = {}
    for t in toleranced:
        s = fraction * (abs(nominal[t]) or 1.0)
        x[f"lower_{t}"], x[f"upper_{t}"] = -s, s
    return x
