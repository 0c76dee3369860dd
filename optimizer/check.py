"""The thesis's own check of a sensitivity FMU: every d(v)/d(p) output against
central finite differences of the FMU itself (thesis eq. 3.11-3.12).

    reports = check_sensitivities(FMURunner("x.fmu"), parameters={"L": 1.2})

For each design variable p with sensitivity outputs, the FMU is simulated at
p + h and p - h, and at p +- h/2 (Richardson extrapolation: error O(h^4));
each output v with a d(v)/d(p) output is differenced over the whole
trajectory and compared with it.  The difference is relative to the signal's
size: the largest |d(v)/d(p)(t)|, but at least 1e-3 of the sensitivity's FMU
nominal or, where it has none, of max |v(t)| / max(|p|, nominal(p)) (the
nominal the generator would give it, from v's measured size), so that a
sensitivity that stays near zero is not judged against nothing.

How accurate the simulations are, and the step, follow from the threshold
the differences are held to:

* **Tolerance.**  The simulations run at ``rtol = threshold x 1e-3``,
  clipped to [1e-13, 1e-6] (`reference_tolerance`): their error, and the
  sensitivity outputs', about rtol relative to each signal, is then far
  below what is checked.  On this project's FMUs every output point ends an
  internal step of the embedded solver (``cs_interpolate = false``): the
  outputs are the solver's steps, not its dense-output polynomial, and no
  step straddles a non-smooth time on the output grid.
* **Step.**  h = s x max(|p|, nominal(p)).  With the step s relative to the
  parameter's size, the Richardson difference's truncation error is
  ``s^4 f5 / 480`` relative to f' (f5: the fifth derivative in the scaled
  parameter, relative to the response's size).  The simulations' error
  eps = rtol differs between p + h and p - h only by its part that is not
  smooth in p, a fraction B of it, which reaches the difference as noise of
  about ``2 B eps / s``.  For a response analytic within a relative change
  r of the parameter (its n-th scaled derivative about n! / r^n), the sum
  is least at ``s = r (2 B eps)^(1/5)`` (`finite_difference_step`), where it
  is about ``(5/4) (2 B eps)^(4/5) / r``.  r = 1/8 (measured: 1/20 for the
  slider-crank's joint reactions at the sharp turn of its free swing, 1/8
  for the chain's after 5 s of its chaotic swing, 1/2 for the four-bar's
  coupler length).  B = 1e-3 when every output point ends a step (measured
  at most 2.4e-4 on the shipped models: the step sizes vary smoothly with
  p), B = 1 for an FMU without ``cs_interpolate`` or on Model Exchange
  (interpolated outputs).  At the default threshold 1e-5: rtol 1e-8,
  s = 9.1e-4, about 3e-8 (the sensitivity outputs' own error, about 10
  rtol, is then the larger part).
* **Non-smooth times.**  A model declares the times where an input or a
  reference is not smooth (`codesign.generator.model.Model.non_smooth_time`; a
  `quintic_blend` reference its ends), and its FMU lists them as
  expressions of parameters (`declared_non_smooth_times`).  The output points
  within one output interval of such a time, wherever the time is for p and
  its perturbed values (a time that depends on p moves with it), are
  skipped: a finite difference across a kink is not a derivative.  Each
  report counts the points skipped.

A failed check names, with `format_advice`, where it failed relative to the
non-smooth times, and what to try.
"""
from __future__ import annotations

import ast
import math
import operator
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import OptimizerError
from .objectives import sens, split_sens

__all__ = ["check_sensitivities", "sensitivity_pairs", "ParameterCheck", "NonSmoothTime",
           "declared_non_smooth_times", "evaluate_time_expression", "reference_tolerance",
           "finite_difference_step", "outputs_at_steps", "format_report", "format_advice",
           "passes", "DEFAULT_THRESHOLD"]

DEFAULT_THRESHOLD = 1e-5
# the simulations' tolerance per unit of threshold, and the range the solvers reach
# (DOP853 below 1e-9 on the auto path; rounding below 1e-13)
TOLERANCE_PER_THRESHOLD = 1e-3
TOLERANCE_RANGE = (1e-13, 1e-6)
# the relative change of a parameter within which a response is assumed analytic
ANALYTIC_RADIUS = 0.125
# the part of the simulations' error that is not smooth in the parameter: outputs at the
# solver's steps (cs_interpolate = false), or interpolated (any other FMU, Model Exchange)
NOISE_FRACTION = {True: 1e-3, False: 1.0}
# the tool's name in the FMU's vendor annotations (generator/model_description.py)
ANNOTATION_TOOL = "codesign-fmi"

_FUNCTIONS = {"sqrt": math.sqrt, "exp": math.exp, "log": math.log, "sin": math.sin,
              "cos": math.cos, "tan": math.tan, "asin": math.asin, "acos": math.acos,
              "atan": math.atan, "atan2": math.atan2, "Abs": abs, "Min": min, "Max": max}
_CONSTANTS = {"pi": math.pi, "E": math.e}
_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow}
_UNARY = {ast.USub: operator.neg, ast.UAdd: operator.pos}


def reference_tolerance(threshold):
    """The relative tolerance of the check's simulations for a threshold.

    Parameters
    ----------
    threshold : float
        The largest relative difference allowed.

    Returns
    -------
    float
        ``threshold x 1e-3``, clipped to [1e-13, 1e-6].

    Examples
    --------
    >>> reference_tolerance(1e-5), reference_tolerance(1e-12)
    (1e-08, 1e-13)
    """
    low, high = TOLERANCE_RANGE
    return min(max(threshold * TOLERANCE_PER_THRESHOLD, low), high)


def finite_difference_step(relative_tolerance, outputs_at_steps=True):
    """The relative step that balances truncation and noise at a tolerance.

    See the module docstring: ``s = r (2 B eps)^(1/5)`` with ``r = 1/8``,
    ``eps`` the simulations' relative tolerance and B the part of their error
    that is not smooth in the parameter.

    Parameters
    ----------
    relative_tolerance : float
        The simulations' relative tolerance eps.
    outputs_at_steps : bool, optional
        Whether every output point ends an internal step of the solver
        (``cs_interpolate = false``; B = 1e-3), rather than being interpolated
        (B = 1).

    Returns
    -------
    float
        The step s, relative to the parameter's size max(|p|, nominal(p)).

    Examples
    --------
    >>> round(finite_difference_step(1e-8), 5), round(finite_difference_step(1e-8, False), 5)
    (0.00091, 0.00361)
    """
    noise = NOISE_FRACTION[bool(outputs_at_steps)]
    return ANALYTIC_RADIUS * (2 * noise * relative_tolerance) ** 0.2


def outputs_at_steps(runner, path=None):
    """Whether the check's simulations of an FMU give the solver's steps at the outputs.

    True for this project's FMUs (they have ``cs_interpolate``, which the check
    sets false) on the embedded solvers' paths, False on Model Exchange
    (``me``) or for another tool's FMU.

    Parameters
    ----------
    runner : codesign.optimizer.runner.FMURunner
        The FMU's runner.
    path : str, optional
        The simulation path (default: the runner's).

    Returns
    -------
    bool
    """
    return "cs_interpolate" in runner.parameters and (path or runner.path_choice) != "me"


@dataclass
class NonSmoothTime:
    """A time the FMU declares as not smooth (an input's or a reference's kink).

    Parameters
    ----------
    expression : str
        The time, an expression of the FMU's parameters (``t_move``, ``tf / 2``).
    value : float
        Its value at the FMU's start values, in s.
    description : str
        What is not smooth there.
    """
    expression: str
    value: float
    description: str = ""


def evaluate_time_expression(expression, values):
    """Evaluate a non-smooth time's expression at parameter values.

    The expressions are the generator's printing of SymPy expressions of
    parameters: numbers, names, ``+ - * / **``, ``pi``, ``E`` and the functions
    sqrt, exp, log, sin, cos, tan, asin, acos, atan, atan2, Abs, Min, Max.
    Nothing else is evaluated.

    Parameters
    ----------
    expression : str
        The expression.
    values : dict
        {parameter name: value}.

    Returns
    -------
    float
        Its value, in s.

    Raises
    ------
    codesign.optimizer.errors.OptimizerError
        If the expression uses anything else, or cannot be evaluated.

    Examples
    --------
    >>> evaluate_time_expression("tf/2 + Max(0, t0)", {"tf": 3.0, "t0": 0.25})
    1.75
    """
    def fail(why):
        raise OptimizerError(f"non-smooth time {expression!r}: {why}")

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and type(node.value) in (int, float):
            return float(node.value)
        if isinstance(node, ast.Name):
            if node.id in values:
                return float(values[node.id])
            if node.id in _CONSTANTS:
                return _CONSTANTS[node.id]
            fail(f"{node.id!r} is not a parameter of the FMU")
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            return _BINARY[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
            return _UNARY[type(node.op)](ev(node.operand))
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id in _FUNCTIONS and not node.keywords):
            return float(_FUNCTIONS[node.func.id](*[ev(a) for a in node.args]))
        fail(f"{ast.dump(node)[:60]} is not allowed (numbers, parameters, + - * / **, "
             f"pi, E, {', '.join(_FUNCTIONS)})")

    try:
        tree = ast.parse(expression, mode="eval")
    except SyntaxError:
        fail("not an expression")
    try:
        value = ev(tree)
    except (ValueError, ZeroDivisionError, OverflowError, TypeError) as exc:
        fail(f"cannot be evaluated at {values} ({exc})")
    if not math.isfinite(value):
        fail(f"it is {value}, not a finite time")
    return value


def declared_non_smooth_times(runner):
    """The non-smooth times an FMU of this generator declares.

    They are in modelDescription.xml, ``<VendorAnnotations><Tool
    name="codesign-fmi"><Experiment><NonSmoothTimes><Time expression= value=
    description=/>``; an FMU without them (any other tool's) declares none.

    Parameters
    ----------
    runner : codesign.optimizer.runner.FMURunner
        The FMU's runner.

    Returns
    -------
    list of NonSmoothTime
        In the FMU's order.

    Raises
    ------
    codesign.optimizer.runner.FMUFileError
        If an entry has no expression, or its value is not a number.
    """
    from .runner import FMUFileError
    path = Path(runner.unzipdir) / "modelDescription.xml"
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return []
    out = []
    for node in root.findall(f"VendorAnnotations/Tool[@name='{ANNOTATION_TOOL}']"
                             "/Experiment/NonSmoothTimes/Time"):
        expression = node.get("expression")
        try:
            value = float(node.get("value", "nan"))
        except ValueError:
            value = math.nan
        if not expression or not math.isfinite(value):
            raise FMUFileError(f"{runner.path.name}: a NonSmoothTimes entry needs an "
                               f"expression and a finite value, got "
                               f"expression={expression!r} value={node.get('value')!r}")
        out.append(NonSmoothTime(expression, value, node.get("description", "")))
    return out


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
        The largest relative difference over its signals (points not skipped).
    signal : str
        The sensitivity output where it occurs.
    time : float
        And when, in s.
    signals : dict, optional
        {sensitivity output: its largest relative difference}.
    relative_step : float, optional
        h / max(|p|, nominal(p)).
    points : int, optional
        The output points of the trajectory.
    skipped : int, optional
        Those left out: within one output interval of a non-smooth time.
    skipped_times : tuple of float, optional
        The non-smooth times (at the checked design) that left points out.
    non_smooth_times : tuple, optional
        Every non-smooth time the check knew of, (expression, value at the
        checked design) pairs.
    """
    parameter: str
    step: float
    worst: float                  # largest relative difference over its signals
    signal: str                   # where it occurs
    time: float                   # and when
    signals: dict = field(default_factory=dict)   # d(v)/d(p) -> relative difference
    relative_step: float = math.nan
    points: int = 0
    skipped: int = 0
    skipped_times: tuple = ()
    non_smooth_times: tuple = ()


def sensitivity_pairs(runner, names=None):
    """The FMU's sensitivity outputs, grouped by parameter.

    Parameters
    ----------
    runner : codesign.optimizer.runner.FMURunner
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
    >>> from codesign.optimizer.runner import FMURunner
    >>> with FMURunner(fmu_path) as runner:
    ...     sorted(sensitivity_pairs(runner, ["L"])["L"])[:3]
    ['J', 'dtheta', 'energy']
    """
    pairs = {}
    for n in runner.variables:
        v, p = split_sens(n)
        if v in runner.variables and p in runner.parameters and (names is None or p in names):
            pairs.setdefault(p, []).append(v)
    return pairs


def _start_values(runner):
    """The FMU's parameters that have a numeric start value, {name: value}."""
    values = {}
    for name, var in runner.parameters.items():
        try:
            values[name] = float(var.start)
        except (TypeError, ValueError):
            pass
    return values


def _skipped_points(time, times, values, p, perturbed):
    """The output points within one output interval of a non-smooth time, for the
    parameter p at each of its perturbed values; and the times that skip points."""
    skip = np.zeros(len(time), dtype=bool)
    if len(time) < 2:
        return skip, ()
    interval = float(np.max(np.diff(time)))
    first, last = float(time[0]), float(time[-1])
    causes = []
    for n in times:
        where = [evaluate_time_expression(n.expression, {**values, p: x}) for x in perturbed]
        low, high = min(where), max(where)
        if high <= first or low >= last:      # at or outside the ends: nothing is crossed
            continue
        near = (time >= low - interval * (1 + 1e-9)) & (time <= high + interval * (1 + 1e-9))
        if near.any():
            skip |= near
            causes.append(evaluate_time_expression(n.expression, values))
    return skip, tuple(causes)


def check_sensitivities(runner, parameters=None, *, names=None, step=None,
                        relative_tolerance=None, threshold=DEFAULT_THRESHOLD, path=None,
                        simulate=None, non_smooth_times=None):
    """Check every d(v)/d(p) output against central differences of the FMU itself.

    See the module docstring for the steps, the measure and the defaults.

    Parameters
    ----------
    runner : codesign.optimizer.runner.FMURunner
        The FMU's runner.
    parameters : dict, optional
        The checked design, {parameter: value} (default: the start values).
    names : collection of str, optional
        Only these design variables (default: every one with sensitivity outputs).
    step : float, optional
        The relative step s: h = s * max(|p|, nominal(p)) (default:
        `finite_difference_step` of the tolerance, for outputs at the solver's
        steps where `outputs_at_steps`).
    relative_tolerance : float, optional
        The tolerance of the simulations (default: `reference_tolerance` of the
        threshold).
    threshold : float, optional
        The largest relative difference the check will be held to (default
        1e-5); it sets the default tolerance.
    path : str, optional
        The simulation path (default: the runner's).
    simulate : callable, optional
        ``simulate(params, outputs)`` returns a structured result (default: the
        runner's `simulate` at `relative_tolerance` on `path`, every output
        point ending an internal step where the FMU has ``cs_interpolate``).
    non_smooth_times : list of NonSmoothTime, optional
        The times next to which points are skipped (default: the FMU's
        declared ones, `declared_non_smooth_times`).

    Returns
    -------
    list of ParameterCheck
        One per design variable.

    Raises
    ------
    codesign.optimizer.errors.OptimizerError
        If the FMU has no sensitivity outputs to check (or none with respect
        to a name of `names`), or a step or tolerance is not a positive number.

    Examples
    --------
    >>> from codesign.optimizer.runner import FMURunner
    >>> with FMURunner(fmu_path, path="auto") as runner:
    ...     reports = check_sensitivities(runner, {"L": 1.2}, names=["L", "k"])
    >>> [r.parameter for r in reports], passes(reports, 1e-5)
    (['L', 'k'], True)
    """
    parameters = dict(parameters or {})
    if relative_tolerance is None:
        relative_tolerance = reference_tolerance(threshold)
    if step is None:
        step = finite_difference_step(relative_tolerance, outputs_at_steps(runner, path))
    for what, value in (("step", step), ("relative_tolerance", relative_tolerance)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise OptimizerError(f"{what} = {value!r} is not allowed: it must be a positive "
                                 f"number")
    pairs = sensitivity_pairs(runner)
    if not pairs:
        raise OptimizerError(f"{runner.path.name} has no sensitivity outputs d(v)/d(p) "
                             f"to check")
    if names is not None:
        unknown = [n for n in names if n not in pairs]
        if unknown:
            raise OptimizerError(
                f"parameters {', '.join(unknown)}: {runner.path.name} has no sensitivity "
                f"outputs with respect to {'it' if len(unknown) == 1 else 'them'}; it has "
                f"them for {', '.join(pairs)}")
        pairs = {p: v for p, v in pairs.items() if p in names}
    if simulate is None:
        # the solver's own steps at every output point, not its dense output
        settings = {"cs_interpolate": False} if "cs_interpolate" in runner.parameters else {}

        def simulate(params, outputs):
            return runner.simulate({**settings, **params}, outputs,
                                   relative_tolerance=relative_tolerance, path=path)
    if non_smooth_times is None:
        non_smooth_times = declared_non_smooth_times(runner)
    values = {**_start_values(runner), **parameters}
    at_design = tuple((n.expression, evaluate_time_expression(n.expression, values))
                      for n in non_smooth_times)
    reports = []
    for p, signals in pairs.items():
        var = runner.parameters[p]
        x0 = parameters.get(p, float(var.start))
        scale = max(abs(x0), abs(float(var.nominal)) if var.nominal is not None else 0.0) or 1.0
        h = step * scale
        outputs = list(signals) + [sens(v, p) for v in signals]
        base = simulate(parameters, outputs)
        time = np.asarray(base["time"], dtype=float)
        skip, causes = _skipped_points(time, non_smooth_times, values, p,
                                       [x0 + d for d in (-h, -h / 2, 0.0, h / 2, h)])
        keep = ~skip

        def diff(hh):
            up = simulate({**parameters, p: x0 + hh}, signals)
            down = simulate({**parameters, p: x0 - hh}, signals)
            return {v: (up[v] - down[v]) / (2 * hh) for v in signals}
        d1, d2 = diff(h), diff(h / 2)
        per, worst = {}, (-1.0, "", math.nan)
        if not keep.any():
            raise OptimizerError(f"{p}: every output point is within one output interval of "
                                 f"a non-smooth time; give a finer output grid")
        for v in signals:
            fd = (4 * d2[v] - d1[v]) / 3
            exact = base[sens(v, p)]
            nominal = runner.variables[sens(v, p)].nominal
            # without a nominal: the generator's rule, nominal(v) / nominal(p), from v's size
            nominal = (float(nominal) if nominal is not None
                       else float(np.max(np.abs(base[v]))) / scale)
            size = max(float(np.max(np.abs(exact))), 1e-3 * nominal, 1e-300)
            err = np.where(keep, np.abs(fd - exact) / size, -1.0)
            if not np.all(np.isfinite(err)):      # a NaN anywhere is the worst difference
                err = np.where(np.isfinite(err), err, np.inf)
            k = int(np.argmax(err))
            per[sens(v, p)] = float(err[k])
            if err[k] > worst[0]:
                worst = (float(err[k]), sens(v, p), float(time[k]))
        reports.append(ParameterCheck(p, h, worst[0], worst[1], worst[2], per,
                                      relative_step=step, points=len(time),
                                      skipped=int(skip.sum()), skipped_times=causes,
                                      non_smooth_times=at_design))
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
        The table, then a line on the skipped points where there are any.
    """
    lines = [f"{'parameter':12s}{'step':>11s}{'rel. step':>11s}{'skipped':>9s}"
             f"{'worst rel. diff':>17s}  where"]
    for r in reports:
        flag = "" if r.worst <= threshold else "   ABOVE THE THRESHOLD"
        lines.append(f"{r.parameter:12s}{r.step:11.3g}{r.relative_step:11.3g}"
                     f"{r.skipped:9d}{r.worst:17.3e}  {r.signal} at t = {r.time:g}{flag}")
    skipped = [r for r in reports if r.skipped]
    if skipped:
        times = sorted({t for r in skipped for t in r.skipped_times})
        counts = sorted({(r.skipped, r.points) for r in skipped})
        lines.append(
            "skipped: " + ", ".join(f"{n} of {m}" for n, m in counts) + " output points, "
            f"within one output interval of the non-smooth time(s) t = "
            f"{', '.join(f'{t:g}' for t in times)} declared by the FMU (finite differences "
            f"across a kink are not derivatives)")
    return "\n".join(lines)


def format_advice(reports, threshold, *, relative_tolerance, step_given=False,
                  outputs_at_steps=True):
    """What to try when a check fails: where it failed, and which option to change.

    Parameters
    ----------
    reports : list of ParameterCheck
        The checks.
    threshold : float
        The largest relative difference allowed.
    relative_tolerance : float
        The tolerance the simulations ran at.
    step_given : bool, optional
        Whether the step was given (``--step``) rather than chosen.
    outputs_at_steps : bool, optional
        Whether the outputs were the solver's steps (`outputs_at_steps`);
        interpolated ones add the advice to use the embedded solvers.

    Returns
    -------
    str
        Empty if every check passes.
    """
    failed = [r for r in reports if not (math.isfinite(r.worst) and r.worst <= threshold)]
    if not failed:
        return ""
    lines = ["what to try:"]
    for r in failed:
        where = f"  {r.parameter}: {r.signal} at t = {r.time:g}"
        if r.non_smooth_times and math.isfinite(r.time):
            expression, value = min(r.non_smooth_times, key=lambda n: abs(r.time - n[1]))
            gap = r.time - value
            where += (f", {abs(gap):.3g} s {'after' if gap >= 0 else 'before'} the non-smooth "
                      f"time {expression} = {value:g}")
        else:
            where += " (the FMU declares no non-smooth time)"
        lines.append(where)
    floor = TOLERANCE_RANGE[0]
    if relative_tolerance > floor:
        tighter = max(relative_tolerance / 100, floor)
        lines.append(f"  - a tighter --tolerance (now {relative_tolerance:g}; try {tighter:g}): "
                     f"a difference that shrinks with it is the simulations' error, not the "
                     f"sensitivity's")
    else:
        lines.append(f"  - the tolerance is {relative_tolerance:g}, as tight as the solvers go: "
                     f"a larger --threshold (the simulations' own error is about 10 x rtol)")
    s = failed[0].relative_step
    lines += [
        f"  - another --step (now {s:.3g}{'' if step_given else ', chosen for the tolerance'}; "
        f"try {s / 4:.3g} and {s * 4:.3g}): a difference that changes with the step is the "
        f"finite differences' truncation (larger steps) or noise (smaller steps); one that "
        f"stays is in the sensitivity output",
        f"  - --parameters {failed[0].parameter} to check one alone (faster), --set to check "
        f"another design",
        "  - if an input or a reference of the model is not smooth at the time named, declare "
        "the time in the model (Model.non_smooth_time, or quintic_blend(..., model=m)) so "
        "that the check skips the points next to it",
    ]
    if not outputs_at_steps:
        lines.append("  - the FMU's embedded solvers (--path auto), if it has them: there every "
                     "output point ends a solver step, here the outputs are interpolated, and "
                     "their error is not smooth in the parameters")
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
