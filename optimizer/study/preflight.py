"""Check a study against its FMU before anything is generated or simulated.

    report = check_study(spec, fmu=None, log=print)

Every stage's needs are checked when the study is loaded, against the
FMU's variables: read from the .fmu's modelDescription.xml (``[model] fmu``
or ``--fmu``), or, for ``[model] file``, planned from the model's equations
without generating the FMU (`codesign.generator.model_description.declared_variables`:
the names it will declare, its sensitivities included).  Checked: the
[design] and [fixed] names (parameters of the FMU), the bounds and start of
every variable a stage optimises (finite, inside the FMU's min/max, positive
for log-scaled ones; equal bounds hold a variable, a note), the output grids
against the FMU's default stop time where the file gives none, the cost's outputs, the outputs [metrics], [report],
[[constraint]] and the sampling stages name, the sensitivity outputs
each stage reads (an S-opt's signals, a V-opt's integrand by the varied
parameters, exact gradients where ``gradients = "exact"``; with ``"auto"``
a missing one means finite differences, a note, not an error), the
functions the file names, and the ``[model] sensitivities`` selection.
References between stages and to [design] are checked by spec.py.

Every problem is gathered and reported in one `StudyFileError`, one line
each; an unknown name suggests the closest one.  The checks that run later
(`StudyProblems`, `DesignProblem`, `StudyContext`) stay: they protect
callers of the API.
"""
from __future__ import annotations

import difflib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import StudyFileError
from ..objectives import FinalValue, Integral, Samples, sens, split_sens
from . import hooks
from .problems import integrand_of
from .spec import DESIGN_STAGES, MAX_STOP_TIME, time_grid_problem, time_grids

__all__ = ["check_study", "PreflightReport", "FMUInterface", "read_fmu_interface"]

# stages that optimise design variables within their bounds (and pareto, but for a
# tolerance front, which optimises a box's offsets)
_BOUNDED = ("popt", "vopt", "sopt")


@dataclass
class FMUInterface:
    """The variables of a study's FMU, by name: read from an .fmu or planned from a model.

    Parameters
    ----------
    label : str
        The FMU in messages: the .fmu's file name, or the model identifier
        of the FMU a model file will generate.
    variables : dict
        {name: variable}: objects with ``name``, ``causality``, ``type``,
        ``start``, ``min``, ``max`` and ``nominal`` (fmpy's ``ScalarVariable``
        or `codesign.generator.model_description.DeclaredVariable`).
    sensitivities : list of str or None, optional
        For a planned FMU, the design variables it will have sensitivities
        for (None for a read .fmu: its outputs say).
    stop_time : float, optional
        Its default stop time in s (the DefaultExperiment's; 1 s, as fmpy,
        where it has none).
    """
    label: str
    variables: dict
    sensitivities: list = None
    stop_time: float = 1.0

    @property
    def parameters(self):
        """{name: variable} of the parameters."""
        return {n: v for n, v in self.variables.items() if v.causality == "parameter"}

    @property
    def design_variables(self):
        """The parameters with min, max and nominal (what the runner calls design variables)."""
        return [n for n, v in self.parameters.items()
                if v.min is not None and v.max is not None and v.nominal is not None]

    def missing(self, names):
        """The names that are not variables of the FMU, in order and once each.

        Parameters
        ----------
        names : iterable of str
            Variable names.

        Returns
        -------
        list of str
        """
        return [n for n in dict.fromkeys(names) if n not in self.variables]


def read_fmu_interface(path):
    """The variables of an existing .fmu, from its modelDescription.xml (nothing is unzipped).

    Parameters
    ----------
    path : str or pathlib.Path
        The .fmu.

    Returns
    -------
    FMUInterface

    Raises
    ------
    codesign.optimizer.runner.FMUFileError
        If the file is not an FMU (as `codesign.optimizer.runner.FMURunner` says).
    codesign.optimizer.errors.StudyFileError
        If fmpy cannot read its model description but the runner can.
    """
    import fmpy
    path = Path(path)
    try:
        md = fmpy.read_model_description(str(path))
    except Exception as exc:   # zipfile's, lxml's and fmpy's validation errors alike
        # the runner's diagnosis says what is wrong with the file (truncated, no XML, ...)
        from ..runner import FMURunner
        FMURunner(path).close()
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise StudyFileError(f"{path}: not a readable FMU ({text})") from None
    de = md.defaultExperiment
    stop = float(de.stopTime) if de is not None and de.stopTime is not None else 1.0
    return FMUInterface(path.name, {v.name: v for v in md.modelVariables}, stop_time=stop)


class _Plan:
    """The FMU a model file will generate: its equations, and the variables of any
    sensitivity selection (the lean FMUs of topt and sampling stages too)."""

    def __init__(self, spec):
        from codesign.generator.closed_loop import build_system
        from codesign.generator.loading import load_model
        m = spec.model
        model_file = spec.resolve(m.file)      # as obtain_fmu finds it
        self.model = load_model(model_file if model_file.is_file() else m.file, m.variant)
        self.system = build_system(self.model)
        self.design = [p for p in self.system.parameters if p.is_design_variable]

    def interface(self, names):
        """The FMU generated with the sensitivities of `names` (design variables)."""
        from codesign.generator.build import model_identifier_for
        from codesign.generator.model_description import declared_variables
        selected = [p for p in self.design if p.name in names]
        label = model_identifier_for(self.model.name, selected, self.design)
        variables = declared_variables(self.system, selected)
        return FMUInterface(label, {v.name: v for v in variables},
                            sensitivities=[p.name for p in selected],
                            stop_time=float(self.model.stop_time_value()))


@dataclass
class PreflightReport:
    """What `check_study` found when nothing was wrong.

    Parameters
    ----------
    fmu : str
        The FMU checked against (its label).
    planned : bool
        True if the FMU was planned from a model file (not generated yet).
    notes : list of str
        Lines for the log, e.g. a stage whose gradients will be finite
        differences because the FMU lacks the sensitivity outputs.
    wall_s : float
        The time the check took, in s.
    """
    fmu: str
    planned: bool
    notes: list = field(default_factory=list)
    wall_s: float = 0.0


def _quote_list(names, limit=6):
    names = list(names)
    shown = ", ".join(names[:limit])
    return shown + (f", ... ({len(names)} in all)" if len(names) > limit else "")


def _suggest(name, candidates):
    """'; did you mean 'X'?' for the closest candidate, else ''."""
    close = difflib.get_close_matches(name, list(candidates), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


class _Checker:
    """Gathers the problems of one study against one FMU interface."""

    def __init__(self, spec, fmu_interface, plan):
        self.spec, self.fmu, self.plan = spec, fmu_interface, plan
        self.problems, self.notes = [], []
        self._stage_fmus = {}

    # ---- helpers -----------------------------------------------------------------------------
    def problem(self, where, text):
        self.problems.append(f"{where} {text}")

    def names_exist(self, where, names, fmu=None):
        """Each name is a variable of the FMU (a state, an output or a parameter)."""
        fmu = fmu or self.fmu
        missing = fmu.missing(names)
        self.sensitivities_exist(where, [n for n in missing if split_sens(n)[0]], "",
                                 fmu)
        for n in missing:
            if not split_sens(n)[0]:
                self.problem(where, f"{n!r} is not a variable of {fmu.label}"
                                    f"{_suggest(n, fmu.variables)}")

    def sensitivities_exist(self, where, names, why, fmu=None):
        """The sensitivity outputs d(v)/d(p) exist; else why not: v, p, or the selection."""
        fmu = fmu or self.fmu
        unselected, absent = [], []
        for n in fmu.missing(names):
            v, p = split_sens(n)
            if v not in fmu.variables:
                self.problem(where, f"{n} reads {v!r}, which is not a variable of "
                                    f"{fmu.label}{_suggest(v, fmu.variables)}")
            elif p not in fmu.parameters:
                self.problem(where, f"{n} differentiates by {p!r}, which is not a parameter of "
                                    f"{fmu.label}{_suggest(p, fmu.parameters)}")
            elif fmu.sensitivities is None:
                absent.append(n)
            elif p not in fmu.sensitivities:
                unselected.append(n)
            else:       # p is selected: v is an output the model does not differentiate
                self.problem(where, f"needs {n}{why}, which {fmu.label} will not have: the "
                                    f"model does not differentiate {v!r}")
        if absent:
            params = list(dict.fromkeys(split_sens(n)[1] for n in absent))
            self.problem(where, f"needs {_quote_list(absent)}{why}, which {fmu.label} does "
                                f"not have (an FMU generated with the sensitivities of "
                                f"{_quote_list(repr(p) for p in params)} has them)")
        if unselected:
            params = list(dict.fromkeys(split_sens(n)[1] for n in unselected))
            if fmu is self.fmu:
                fix = (f"[model] sensitivities = {_selection(self.spec.model.sensitivities)} "
                       f"leaves out {_quote_list(repr(p) for p in params)} (add "
                       f"{'it' if len(params) == 1 else 'them'}, or \"all\")")
            else:
                fix = ("the stage runs on a lean FMU with only the toleranced variables' "
                       "sensitivities ([model] lean = false runs it on the study's FMU)")
            self.problem(where, f"needs {_quote_list(unselected)}{why}, which {fmu.label} "
                                f"will not have: {fix}")

    def stage_fmu(self, stage):
        """The FMU a stage runs on: a lean one for topt, sampling and tolerance fronts
        of a generated FMU with [model] lean (as StudyContext.lean_sensitivities)."""
        if self.plan is None or not self.spec.model.lean:
            return self.fmu
        if stage.type == "topt" or (stage.type == "pareto" and stage.front == "tolerance"):
            need = list(stage.toleranced)
        elif stage.type == "sampling":
            need = []
        else:
            return self.fmu
        cost0 = _cost_outputs(self.spec)[0]
        have = [n for n in self.fmu.design_variables if sens(cost0, n) in self.fmu.variables]
        need = [n for n in have if n in need]
        if need == have:
            return self.fmu
        key = tuple(need)
        if key not in self._stage_fmus:
            self._stage_fmus[key] = self.plan.interface(need)
        return self._stage_fmus[key]

    # ---- the study's tables ------------------------------------------------------------------
    def check_names(self):
        params = self.fmu.parameters
        for table, names in (("[design]", self.spec.design), ("[fixed]", self.spec.fixed)):
            for n in names:
                if n not in params:
                    pool = self.fmu.design_variables or list(params)
                    hint = _suggest(n, pool) or _suggest(n, params) or (
                        f" (its design variables: {_quote_list(self.fmu.design_variables)})"
                        if self.fmu.design_variables else "")
                    self.problem(table, f"{n!r} is not a parameter of {self.fmu.label}{hint}")
                elif params[n].type != "Real":
                    self.problem(table, f"{n!r} is a {params[n].type} parameter of "
                                        f"{self.fmu.label}; only Real parameters can be "
                                        f"{'optimised' if table == '[design]' else 'set'}")

    def check_selection(self):
        """[model] sensitivities names design variables of the model (planned FMU only)."""
        sel = self.spec.model.sensitivities
        if self.plan is None or sel in ("all", "none"):
            return
        design = [p.name for p in self.plan.design]
        for n in sel.split(","):
            if n not in design:
                self.problem("[model] sensitivities:", f"{n!r} is not a design variable of "
                             f"{self.fmu.label}{_suggest(n, design)} (its design variables: "
                             f"{_quote_list(design)})")

    def check_bounds_and_starts(self):
        """Every variable a stage optimises has finite bounds inside the FMU's range, a
        positive range if log-scaled, and a start; a stage from the nominal design starts
        inside the bounds."""
        params = self.fmu.parameters
        users = {}
        for stage in self.spec.stages:
            if stage.type in _BOUNDED or (stage.type == "pareto" and stage.front != "tolerance"):
                for n in stage.design or self.spec.design:
                    users.setdefault(n, []).append(stage.name)
        for n, d in self.spec.design.items():
            if n not in params or params[n].type != "Real":
                continue                    # check_names reports it
            v = params[n]
            start = d.start if d.start is not None else _number(v.start)
            if start is None and not (d.lower is not None and d.lower == d.upper):
                self.problem(f"[design] {n!r}:", f"{self.fmu.label} gives no start value; "
                                                 f"give start = ...")
            if n not in users:
                continue
            fmin, fmax = _number(v.min), _number(v.max)
            fmin = -math.inf if fmin is None else fmin
            fmax = math.inf if fmax is None else fmax
            lower = fmin if d.lower is None else d.lower
            upper = fmax if d.upper is None else d.upper
            stages = f" (optimised by {_quote_list(repr(s) for s in users[n])})"
            if not (math.isfinite(lower) and math.isfinite(upper)):
                self.problem(f"[design] {n!r}", f"needs finite bounds{stages}: "
                                                f"{self.fmu.label} declares [{fmin:g}, {fmax:g}]; "
                                                f"give lower and upper")
                continue
            if lower > upper:
                self.problem(f"[design] {n!r}:", f"lower {lower:g} > upper {upper:g} (one of "
                                                 f"them from {self.fmu.label}'s min/max)")
                continue
            if lower < fmin or upper > fmax:
                self.problem(f"[design] {n!r}:", f"bounds [{lower:g}, {upper:g}] leave "
                                                 f"{self.fmu.label}'s range [{fmin:g}, {fmax:g}]")
            if lower == upper:
                # equal bounds hold the variable (as scipy's lb == ub): no start needed
                if d.start is not None and d.start != lower:
                    self.problem(f"[design] {n!r}:", f"lower = upper = {lower:g} holds it at "
                                 f"{lower:g}, but start = {d.start:g}; remove start (or "
                                 f"make it {lower:g}), or widen the bounds")
                    continue
                self.notes.append(f"[design] {n!r}: lower = upper = {lower:g}: held at "
                                  f"{lower:g}, left out of the optimisation of "
                                  f"{_quote_list(repr(s) for s in users[n])}")
                continue
            if d.log:
                refs = [r for r in (d.ref0, d.ref) if r is not None]
                if lower <= 0 or any(r <= 0 for r in refs):
                    self.problem(f"[design] {n!r}:", f"log = true needs positive bounds and "
                                 f"references, got [{lower:g}, {upper:g}]"
                                 + (f" (ref0 = {d.ref0:g})" if d.ref0 is not None else "")
                                 + (f" (ref = {d.ref:g})" if d.ref is not None else ""))
            nominal_start = [s for s in self.spec.stages if s.name in users[n]
                             and (s.start or ("nominal" if s.type == "popt" else None))
                             == "nominal"]
            if nominal_start and start is not None and not lower <= start <= upper:
                self.problem(f"[design] {n!r}:", f"the start {start:g} is outside the bounds "
                             f"[{lower:g}, {upper:g}], and {_quote_list(repr(s.name) for s in nominal_start)} "
                             f"start(s) from the nominal design")

    def check_outputs(self):
        spec = self.spec
        self.names_exist("[cost] output:" if spec.cost.kind == "final" else "[cost] integrand:",
                         _cost_outputs(spec))
        m = spec.metrics
        self.sensitivities_exist("[metrics] sensitivities:", [sens(v, p) for v, p in
                                                              m.sensitivities], "")
        self.names_exist("[metrics] peaks:", m.peaks)
        if m.variability is not None:
            self.check_variability("[metrics.variability]", m.variability)
        rep = spec.report
        self.names_exist("[report] outputs:", rep.outputs)
        self.names_exist("[report] compare:", rep.compare)
        for k, panel in enumerate(rep.plots):
            where = f"[report] plots item {k + 1}" + (f" ({panel.title!r})" if panel.title
                                                      else "") + ":"
            self.names_exist(where, list(panel.signals) + [n for n in (panel.x, panel.y) if n])
            if panel.band and m.variability is not None:
                self.sensitivities_exist(where, [sens(s, p) for s in panel.signals
                                                 for p in m.variability.variations],
                                         " (its variability band)")
        for c in spec.constraints:
            if c.output is not None:
                self.names_exist(f"[[constraint]] {c.name!r}: output", [c.output])

    def check_variability(self, where, vspec):
        params = self.fmu.parameters
        for p in vspec.variations:
            if p not in params:
                self.problem(f"{where} variations:", f"{p!r} is not a parameter of "
                                                     f"{self.fmu.label}{_suggest(p, params)}")
            elif vspec.relative and params[p].nominal is None:
                self.problem(f"{where} variations:", f"{p!r} has no nominal in "
                             f"{self.fmu.label}; give relative = false and absolute variations")
        integrand = integrand_of(vspec.integrand)
        self.names_exist(f"{where} integrand:", integrand.outputs([]))
        varied = [p for p in vspec.variations if p in params]
        needed = [n for n in integrand.outputs(varied) if n not in integrand.outputs([])]
        self.sensitivities_exist(f"{where}:", needed, " (the variability is built from the "
                                 "integrand's sensitivities to the varied parameters)")

    def check_functions(self):
        spec = self.spec
        refs = [(s.function, f"[[screen]] {s.name!r}", s.options) for s in spec.screens]
        refs += [(f.function, f"[metrics] function {f.name!r}", f.options)
                 for f in spec.metrics.functions]
        for c in spec.constraints:
            refs += [(r, f"[[constraint]] {c.name!r}", c.options)
                     for r in (c.function, c.gradient) if r]
        for ref, where, options in refs:
            try:
                # each is called f(design, **options): its signature must take them
                hooks.resolve(ref, spec.folder, where, options)
            except StudyFileError as exc:
                self.problems.append(str(exc))

    def check_time_grids(self):
        """The output grids fit the limits with the FMU's stop time, where the file gives
        none (spec.py checks them against a stop time the file gives)."""
        sim = self.spec.simulation
        if sim.stop_time is not None:
            return
        stop = self.fmu.stop_time
        if stop > MAX_STOP_TIME:
            self.problem("[simulation]", f"{self.fmu.label}'s default stop time {stop:g} s is "
                                         f"above {MAX_STOP_TIME:g} s; give stop_time = ...")
            return
        grids = [("[simulation]", "output_interval", sim.output_interval)] \
            if sim.output_interval is not None else []
        for where, what, interval in grids + time_grids(self.spec):
            problem = time_grid_problem(stop, interval, what,
                                        f"{self.fmu.label}'s default stop time")
            if problem:
                self.problem(f"{where}:", problem)

    # ---- the stages --------------------------------------------------------------------------
    def check_stages(self):
        spec = self.spec
        for stage in spec.stages:
            where = f"[[stage]] {stage.name!r}:"
            fmu = self.stage_fmu(stage)
            if stage.type == "sopt" or (stage.type == "pareto" and stage.front == "sensitivity"):
                signals = list(stage.signals or spec.metrics.sensitivities)
                self.sensitivities_exist(where, [sens(v, p) for v, p in signals],
                                         " (its signals)", fmu)
            if stage.type == "vopt" or (stage.type == "pareto" and stage.front == "variability"):
                vspec = stage.variability or spec.metrics.variability
                if stage.variability is not None:
                    self.check_variability(f"{where[:-1]} variability", vspec)
                else:
                    integrand = integrand_of(vspec.integrand)
                    needed = integrand.outputs([p for p in vspec.variations
                                                if p in self.fmu.parameters])
                    self.sensitivities_exist(where, needed, " (its variability, from "
                                             "[metrics.variability])", fmu)
            if stage.type == "sampling":         # (a topt records no sampling outputs)
                self.names_exist(f"{where[:-1]} sampling outputs:", stage.sampling.outputs, fmu)
            self.check_gradients(stage, where, fmu)

    def check_gradients(self, stage, where, fmu):
        """Exact gradients read d(response)/d(p) of the parameters the stage varies."""
        if stage.type == "sampling":
            return
        mode = self.spec.stage_option(stage, "gradients")
        if mode == "fd":
            return
        tolerance = stage.type == "topt" or (stage.type == "pareto"
                                             and stage.front == "tolerance")
        varied = list(stage.toleranced) if tolerance else list(stage.design or self.spec.design)
        varied = [p for p in varied if p in self.fmu.parameters]
        responses = [_cost_response(self.spec)]
        if not tolerance:
            for c in self.spec.constraints:
                applies = (stage.name in c.stages) if c.stages is not None \
                    else stage.type in DESIGN_STAGES
                if applies and c.output is not None:
                    responses.append(FinalValue(c.output) if c.kind == "final"
                                     else Samples(c.output))
        values = [n for r in responses for n in r.outputs([])]
        needed = [n for r in responses for n in r.outputs(varied) if n not in values]
        if not fmu.missing(values) and fmu.missing(needed):
            lacking = fmu.missing(needed)
            if mode == "exact":
                self.sensitivities_exist(where, lacking, " for exact gradients (gradients = "
                                         "\"exact\"; \"auto\" takes finite differences)", fmu)
            else:
                self.notes.append(f"{stage.name}: gradients by finite differences: "
                                  f"{fmu.label} has no {_quote_list(lacking, 3)} "
                                  f"(gradients = \"auto\")")


def _selection(value):
    """[model] sensitivities as the file writes it."""
    if value in ("all", "none"):
        return f'"{value}"'
    return "[" + ", ".join(f'"{n}"' for n in value.split(",")) + "]"


def _number(value):
    return None if value is None else float(value)


def _cost_outputs(spec):
    c = spec.cost
    return [c.output] if c.kind == "final" else integrand_of(c.integrand).outputs([])


def _cost_response(spec):
    c = spec.cost
    return FinalValue(c.output) if c.kind == "final" else Integral(integrand_of(c.integrand))


def check_study(spec, fmu=None, log=None):
    """Check every stage's needs against the study's FMU, before anything runs.

    With ``[model] fmu`` (or `fmu`), the .fmu's modelDescription.xml is read;
    with ``[model] file``, the model is loaded and its equations built to
    know the variables the generated FMU will have (its sensitivities
    included), without generating it.

    Parameters
    ----------
    spec : codesign.optimizer.study.spec.StudySpec
        The study.
    fmu : str or pathlib.Path, optional
        An .fmu that replaces the study file's model (``--fmu``).
    log : callable, optional
        Called with each note (e.g. a stage whose gradients will be finite
        differences).

    Returns
    -------
    PreflightReport
        The FMU checked against and the notes.

    Raises
    ------
    codesign.optimizer.errors.StudyFileError
        Listing every problem found, one per line, each naming the table or
        stage, the name and what is allowed (the closest name for an unknown
        one); or naming the .fmu that does not exist.
    codesign.optimizer.runner.FMUFileError
        If the .fmu is not an FMU.
    codesign.generator.errors.GeneratorError
        If the model file cannot be loaded (as generating the FMU would).

    Examples
    --------
    >>> from codesign.optimizer.study.spec import parse_study
    >>> spec = parse_study('''
    ... [model]
    ... fmu = "double_slider.fmu"
    ... [design]
    ... Kpp = {}
    ... [[stage]]
    ... name = "popt"
    ... type = "popt"
    ... ''', "mine.toml")
    >>> check_study(spec, fmu=fmu_path)
    Traceback (most recent call last):
    ...
    codesign.optimizer.errors.StudyFileError: mine.toml: [design] 'Kpp' is not a parameter of double_slider_lagrange_pd.fmu; did you mean 'Kp'?
    """
    t0 = time.perf_counter()
    plan = None
    if fmu is not None or spec.model.fmu is not None:
        path = Path(fmu) if fmu is not None else spec.resolve(spec.model.fmu)
        if not path.is_file():
            what = "--fmu" if fmu is not None else "[model] fmu:"
            why = ("is a folder, not an FMU file (an .fmu is one zip archive)" if path.is_dir()
                   else "does not exist")
            raise StudyFileError(f"{spec.path}: {what} {path} {why}")
        interface = read_fmu_interface(path)
    else:
        plan = _Plan(spec)
        sel = spec.model.sensitivities
        names = ([p.name for p in plan.design] if sel == "all" else
                 [] if sel == "none" else sel.split(","))
        interface = plan.interface(names)
    checker = _Checker(spec, interface, plan)
    checker.check_selection()
    checker.check_names()
    checker.check_bounds_and_starts()
    checker.check_outputs()
    checker.check_time_grids()
    checker.check_stages()
    checker.check_functions()
    problems = list(dict.fromkeys(checker.problems))
    if len(problems) == 1:
        raise StudyFileError(f"{spec.path}: {problems[0]}")
    if problems:
        raise StudyFileError(f"{spec.path}: {len(problems)} problems (checked against "
                             f"{interface.label} before running anything):\n"
                             + "\n".join(f"  {spec.path}: {p}" for p in problems))
    for note in checker.notes:
        if log is not None:
            log(note)
    return PreflightReport(interface.label, plan is not None, checker.notes,
                           time.perf_counter() - t0)
