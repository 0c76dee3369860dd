"""The thesis's own check of a sensitivity FMU: every d(v)/d(p) output against
central finite differences of the FMU itself (thesis eq. 3.11-3.12).

    report = check_sensitivities(FMURunner("x.fmu"), parameters={"L": 1.2})

For each design variable p with sensitivity outputs, the FMU is simulated at
p + h and p - h (and at +-h/2: Richardson extrapolation, error O(h^4)), with
h = step x max(|p|, nominal(p)); each output v with a d(v)/d(p) output is
differenced over the whole trajectory and compared with it.  The difference
is relative to the signal's size (the largest |d(v)/d(p)(t)|, at least
1e-3 of its FMU nominal, so that a sensitivity that stays near zero is not
judged against nothing).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import OptimizerError
from .objectives import sens

__all__ = ["check_sensitivities", "sensitivity_pairs", "ParameterCheck", "format_report",
           "passes"]


@dataclass
class ParameterCheck:
    """The check of every sensitivity output with respect to one parameter.

    Parameters
    ----------
    parameter : str
        The design variable p.
    step : float
        The finite-difference step h, in p's unit.
    worst : float
        The largest relative difference over its signals.
    signal : str
        The sensitivity output where it occurs.
    time : float
        And when, in s.
    signals : dict, optional
        {sensitivity output: its largest relative difference}.
    """
    parameter: str
    step: float
    worst: float                  # largest relative difference over its signals
    signal: str                   # where it occurs
    time: float                   # and when
    signals: dict = field(default_factory=dict)   # d(v)/d(p) -> relative difference


def sensitivity_pairs(runner, names=None):
    """The FMU's sensitivity outputs, grouped by parameter.

    Parameters
    ----------
    runner : optimizer.runner.FMURunner
        The FMU's runner.
    names : collection of str, optional
        Only these parameters (default: every parameter with sensitivity outputs).

    Returns
    -------
    dict
        {p: [v, ...]} for every output ``d(v)/d(p)`` whose v is a variable and
        p a parameter of the FMU.

    Examples
    --------
    >>> from optimizer.runner import FMURunner
    >>> with FMURunner(fmu_path) as runner:
    ...     sorted(sensitivity_pairs(runner, ["L"])["L"])[:3]
    ['J', 'dtheta', 'energy']
    """
    pairs = {}
    for n in runner.variables:
        if n.startswith("d(") and ")/d(" in n and n.endswith(")"):
            v, p = n[2:-1].split(")/d(", 1)
            if v in runner.variables and p in runner.parameters and (names is None
                                                                       or p in names):
                pairs.setdefault(p, []).append(v)
    return pairs


def check_sensitivities(runner, parameters=None, *, names=None, step=1e-4,
                        relative_tolerance=1e-10, path=None, simulate=None):
    """Check every d(v)/d(p) output against central differences of the FMU itself.

    See the module docstring for the steps and the measure.

    Parameters
    ----------
    runner : optimizer.runner.FMURunner
        The FMU's runner.
    parameters : dict, optional
        The checked design, {parameter: value} (default: the start values).
    names : collection of str, optional
        Only these design variables (default: every one with sensitivity outputs).
    step : float, optional
        The relative step: h = step * max(|p|, nominal(p)) (default 1e-4).
    relative_tolerance : float, optional
        The tolerance of the simulations (default 1e-10).
    path : str, optional
        The simulation path (default: the runner's).
    simulate : callable, optional
        ``simulate(params, outputs)`` returns a structured result (default: the
        runner's `simulate` at `relative_tolerance` on `path`).

    Returns
    -------
    list of ParameterCheck
        One per design variable.

    Raises
    ------
    optimizer.errors.OptimizerError
        If the FMU has no sensitivity outputs to check.

    Examples
    --------
    >>> from optimizer.runner import FMURunner
    >>> with FMURunner(fmu_path, path="auto") as runner:
    ...     reports = check_sensitivities(runner, {"L": 1.2}, names=["L", "k"])
    >>> [r.parameter for r in reports], passes(reports, 1e-5)
    (['L', 'k'], True)
    """
    parameters = dict(parameters or {})
    pairs = sensitivity_pairs(runner, names)
    if not pairs:
        raise OptimizerError(f"{runner.path.name} has no sensitivity outputs d(v)/d(p) "
                             f"to check")
    if simulate is None:
        def simulate(params, outputs):
            return runner.simulate(params, outputs, relative_tolerance=relative_tolerance,
                                   path=path)
    reports = []
    for p, values in pairs.items():
        var = runner.parameters[p]
        x0 = parameters.get(p, float(var.start))
        scale = max(abs(x0), abs(float(var.nominal)) if var.nominal is not None else 0.0) or 1.0
        h = step * scale
        outputs = list(values) + [sens(v, p) for v in values]
        base = simulate(parameters, outputs)

        def diff(hh):
            up = simulate({**parameters, p: x0 + hh}, values)
            down = simulate({**parameters, p: x0 - hh}, values)
            return {v: (up[v] - down[v]) / (2 * hh) for v in values}
        d1, d2 = diff(h), diff(h / 2)
        per, worst = {}, (-1.0, "", 0.0)
        for v in values:
            fd = (4 * d2[v] - d1[v]) / 3
            exact = base[sens(v, p)]
            nominal = runner.variables[sens(v, p)].nominal
            floor = 1e-3 * float(nominal) if nominal is not None else 0.0
            size = max(float(np.max(np.abs(exact))), floor, 1e-300)
            err = np.abs(fd - exact) / size
            k = int(np.argmax(err))
            per[sens(v, p)] = float(err[k])
            if err[k] > worst[0]:
                worst = (float(err[k]), sens(v, p), float(base["time"][k]))
        reports.append(ParameterCheck(p, h, worst[0], worst[1], worst[2], per))
    return reports


def format_report(reports, threshold):
    """The checks as a table, one line per parameter, flagging those above the threshold.

    Parameters
    ----------
    reports : list of ParameterCheck
        The checks.
    threshold : float
        The largest relative difference allowed.

    Returns
    -------
    str
    """
    lines = [f"{'parameter':12s}{'step':>12s}{'worst rel. diff':>17s}  where"]
    for r in reports:
        flag = "" if r.worst <= threshold else "   ABOVE THE THRESHOLD"
        lines.append(f"{r.parameter:12s}{r.step:12.3g}{r.worst:17.3e}  {r.signal} at t = "
                     f"{r.time:g}{flag}")
    return "\n".join(lines)


def passes(reports, threshold):
    """Whether every check is finite and within the threshold.

    Parameters
    ----------
    reports : list of ParameterCheck
        The checks.
    threshold : float
        The largest relative difference allowed.

    Returns
    -------
    bool
    """
    return all(math.isfinite(r.worst) and r.worst <= threshold for r in reports)
