"""From a study file's declarations to the design problems of its stages.

`StudyProblems(spec, runner)` knows the study's design variables, cost,
screens and constraints and builds, per stage, the `DesignProblem` of the
thesis's problem type (formulations.py).  It holds nothing a worker process
could not rebuild: the Pareto stage builds its problems in the workers with
the same class.

Peaks are read from the continuous trajectory, not from the output grid
(`codesign.optimizer.peaks`): the metrics' max_sensitivity, max_variability and
max_abs_<name>, and the ``peak`` constraints (one row per output interval:
the largest and the smallest value there of the piecewise cubic through the
samples, Hermite with the recorded der() outputs where the FMU has them).
"""
from __future__ import annotations

import difflib
from functools import partial

import numpy as np

from .. import formulations as F
from ..errors import StudyFileError
from ..objectives import (DesignFunction, FinalValue, Integral, Samples, Signal, Square,
                          SquaredError, peak_abs_of, sens, variability, variability_peak,
                          with_time_derivatives)
from ..peaks import UNDER_RESOLVED, der, grid_shortfall
from . import hooks
from .spec import DESIGN_STAGES

__all__ = ["StudyProblems", "integrand_of"]


def integrand_of(spec_integrand):
    """The `codesign.optimizer.objectives` integrand of a study file's integrand table.

    Parameters
    ----------
    spec_integrand : codesign.optimizer.study.spec.Integrand
        The parsed table.

    Returns
    -------
    codesign.optimizer.objectives.Signal or Square or SquaredError

    Examples
    --------
    >>> from codesign.optimizer.study.spec import Integrand
    >>> integrand_of(Integrand("squared_error", ("v1", "v1d"))).describe()
    '(v1 - v1d)^2'
    """
    kind, names = spec_integrand.kind, spec_integrand.names
    if kind == "squared_error":
        return SquaredError(*names)
    return Square(names[0]) if kind == "square" else Signal(names[0])


class StudyProblems:
    r"""The design problems of a study's stages on one runner.

    It knows the study's design variables, cost, screens and constraints, and
    builds each stage's `codesign.optimizer.problem.DesignProblem` with the builders of
    `codesign.optimizer.formulations`.  It holds nothing a worker process could not
    rebuild: the Pareto stage builds its problems in the workers with it.

    Parameters
    ----------
    spec : codesign.optimizer.study.spec.StudySpec
        The study.
    runner : codesign.optimizer.runner.FMURunner
        A runner of the study's FMU (or of a lean FMU of it).
    mapper : optional
        The map for the problems' simulations (with [parallel] simulations).
    on_simulation : callable, optional
        Called after every simulation of its problems.

    Raises
    ------
    codesign.optimizer.errors.StudyFileError
        If [design] or [fixed] names something that is not a parameter of the FMU.

    Examples
    --------
    >>> from codesign.optimizer.runner import FMURunner
    >>> from codesign.optimizer.study.spec import parse_study
    >>> spec = parse_study("[model]\nfmu = 'x.fmu'\n[design]\nL = {}\nKp = { start = 200.0 }\n"
    ...                    "[[stage]]\nname = 'popt'\ntype = 'popt'\n", "study.toml")
    >>> with FMURunner(fmu_path, path="auto") as runner:
    ...     problems = StudyProblems(spec, runner)
    ...     problems.nominal(), problems.cost_name()
    ({'L': 1.0, 'Kp': 200.0}, 'J')
    """

    def __init__(self, spec, runner, *, mapper=None, on_simulation=None):
        self.spec, self.runner = spec, runner
        self.mapper, self.on_simulation = mapper, on_simulation
        self._check_design()
        self._check_cost()

    # ---- what the study declares, resolved against the FMU ---------------------------------
    def _check_cost(self):
        """The cost's outputs exist, named as [cost] names them (before any other table's
        outputs are checked: the cost is what every stage reads)."""
        c = self.spec.cost
        key = "output" if c.kind == "final" else "integrand"
        for n in self.runner.missing(self.cost_outputs()):
            close = difflib.get_close_matches(n, list(self.runner.variables), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise StudyFileError(f"{self.spec.path}: [cost] {key}: {n!r} is not a variable of "
                                 f"{self.runner.path.name}{hint}")

    def _check_design(self):
        params = self.runner.parameters
        name = self.runner.path.name
        for n in list(self.spec.design) + list(self.spec.fixed):
            if n not in params:
                dv = ", ".join(self.runner.design_variables) or "none with min, max, nominal"
                raise StudyFileError(f"{self.spec.path}: [design]/[fixed] name {n!r}, which is "
                                     f"not a parameter of {name} (its design variables: {dv})")

    @property
    def design_names(self):
        """The [design] variables, in the file's order."""
        return list(self.spec.design)

    def nominal(self):
        """The nominal design: the [design] starts, else the held values, else the FMU's.

        A variable with equal bounds is held at their value (`held_value`).

        Returns
        -------
        dict

        Raises
        ------
        codesign.optimizer.errors.StudyFileError
            If a variable has neither.
        """
        out = {}
        for n, d in self.spec.design.items():
            held = self.held_value(n)
            if d.start is not None:
                out[n] = d.start
            elif held is not None:
                out[n] = held
            elif self.runner.parameters[n].start is not None:
                out[n] = float(self.runner.parameters[n].start)
            else:
                raise StudyFileError(f"{self.spec.path}: [design] {n}: the FMU gives no start "
                                     f"value; give start = ...")
        return out

    def held_value(self, name):
        """The value a design variable is held at by equal bounds (lower = upper), else None.

        The bounds are the [design] table's, else the FMU's min and max; a stage's
        solve leaves such a variable out of the solver's vector
        (`codesign.optimizer.solve.solve`).

        Parameters
        ----------
        name : str
            A [design] variable.

        Returns
        -------
        float or None
        """
        d, v = self.spec.design[name], self.runner.parameters[name]
        lower = d.lower if d.lower is not None else (None if v.min is None else float(v.min))
        upper = d.upper if d.upper is not None else (None if v.max is None else float(v.max))
        return lower if lower is not None and lower == upper else None

    def cost_name(self):
        """The cost's label: the output's name, or ``integral of <integrand>``.

        Returns
        -------
        str
        """
        c = self.spec.cost
        return c.output if c.kind == "final" else f"integral of {c.integrand.describe()}"

    def cost_response(self):
        """The cost response of the study, as a factory of the case it reads.

        Returns
        -------
        callable
            ``response(case="nominal")``: a `FinalValue` or an `Integral`.
        """
        c = self.spec.cost
        if c.kind == "final":
            return F.final_value_of(c.output)
        integrand = integrand_of(c.integrand)
        return lambda case="nominal": Integral(integrand, case=case)

    def cost_outputs(self):
        """The outputs the cost reads.

        Returns
        -------
        list of str
        """
        c = self.spec.cost
        return [c.output] if c.kind == "final" else integrand_of(c.integrand).outputs([])

    def cost_value(self, traj):
        """The cost of one trajectory.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            A simulation with the `cost_outputs`.

        Returns
        -------
        float
        """
        if self.spec.cost.kind == "final":
            return float(traj[self.spec.cost.output][-1])
        return float(self.cost_response()().value(traj, {})[0])

    def variations(self, vspec):
        """A variability's variations in absolute units.

        Parameters
        ----------
        vspec : codesign.optimizer.study.spec.VariabilitySpec
            The variability (relative variations are fractions of the FMU's
            nominal of each parameter).

        Returns
        -------
        dict
            {parameter: (lower, upper)} in the parameter's unit.

        Raises
        ------
        codesign.optimizer.errors.StudyFileError
            If a varied name is not a parameter, or a relative variation's
            parameter has no nominal.
        """
        out = {}
        for p, (lo, hi) in vspec.variations.items():
            if p not in self.runner.parameters:
                raise StudyFileError(f"{self.spec.path}: variability: {p!r} is not a parameter "
                                     f"of {self.runner.path.name}")
            scale = 1.0
            if vspec.relative:
                nominal = self.runner.parameters[p].nominal
                if nominal is None:
                    raise StudyFileError(f"{self.spec.path}: variability: {p!r} has no nominal "
                                         f"in {self.runner.path.name}; give relative = false "
                                         f"and absolute variations")
                scale = abs(float(nominal))
            out[p] = (lo * scale, hi * scale)
        return out

    def settings(self, stage=None):
        """The simulation settings of a stage: [simulation], then the stage's own overrides.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec, optional
            The stage (None: the study's settings).

        Returns
        -------
        dict
            relative_tolerance (for the runner's kind of path), output_interval
            and stop_time.
        """
        sim = self.spec.simulation
        rtol, interval = sim.relative_tolerance, sim.output_interval
        if stage is not None:
            rtol = stage.simulation.get("relative_tolerance", rtol)
            interval = stage.simulation.get("output_interval", interval)
        if isinstance(rtol, dict):
            rtol = rtol.get("me" if self.runner.path_choice == "me" else "cs")
        return {"relative_tolerance": rtol, "output_interval": interval,
                "stop_time": sim.stop_time}

    def _problem_settings(self, stage, base, names):
        """Keyword arguments of the DesignProblem of `stage`: the simulation
        settings, the parameters held (the other design variables at `base`,
        and [fixed]), the gradient options."""
        fixed = {n: v for n, v in base.items() if n not in names}
        fixed.update(self.spec.fixed)
        return dict(self.settings(stage), fixed=fixed,
                    gradients=self.spec.stage_option(stage, "gradients"),
                    fd_step=self.spec.stage_option(stage, "fd_step"),
                    mapper=self.mapper if self.spec.parallel.simulations else None,
                    on_simulation=self.on_simulation)

    def _variables(self, names):
        bounds, log, refs = {}, [], {}
        for n in names:
            d = self.spec.design[n]
            bounds[n] = (d.lower, d.upper)
            refs[n] = (d.ref0, d.ref)
            if d.log:
                log.append(n)
        return dict(bounds=bounds, log=log, refs=refs)

    def stage_design(self, stage):
        """The design variables a stage optimises (default: all of [design]).

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.

        Returns
        -------
        list of str
        """
        return list(stage.design or self.spec.design)

    def _applies(self, entry, stage):
        return (stage.name in entry.stages) if entry.stages is not None \
            else stage.type in DESIGN_STAGES

    def _finish(self, problem, stage, base):
        """The study's screens and global constraints that apply to `stage`."""
        spec = self.spec
        for s in spec.screens:
            if self._applies(s, stage):
                where = f"{spec.path}: [[screen]] {s.name!r}"
                fn = hooks.resolve(s.function, spec.folder, where, s.options)
                problem.add_screen(s.name, _Screen(fn, base, s.options, s.function, where))
        for c in spec.constraints:
            if not self._applies(c, stage):
                continue
            bounds = [b for b in (c.lower, c.upper) if b is not None]
            ref = c.ref or max(abs(b) for b in bounds) or 1.0
            if c.kind == "function":
                where = f"{spec.path}: [[constraint]] {c.name!r}"
                fn = hooks.resolve(c.function, spec.folder, where, c.options)
                grad = hooks.resolve(c.gradient, spec.folder, where, c.options) \
                    if c.gradient else None
                response = DesignFunction(fn, grad, base=base, options=c.options, label=c.name)
                problem.add_constraint(c.name, response, lower=c.lower, upper=c.upper, ref=ref)
            elif c.kind == "final":
                problem.add_constraint(c.name, FinalValue(c.output), lower=c.lower,
                                       upper=c.upper, ref=ref)
            elif c.kind == "samples":
                problem.add_constraint(c.name, Samples(c.output), lower=c.lower, upper=c.upper,
                                       ref=ref)
            else:   # peak: |output(t)| <= upper, between the output times too
                signal = with_time_derivatives(partial(Samples, c.output, continuous=True),
                                               self.runner.variables)
                problem.add_constraint(c.name, signal, lower=-c.upper, upper=c.upper, ref=ref)
        return problem

    # ---- the problems --------------------------------------------------------------------
    def popt(self, stage, base):
        """The P-opt problem of a stage: minimise the cost.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.
        base : dict
            The start design: every design variable's value; those the stage does
            not optimise are held there.

        Returns
        -------
        codesign.optimizer.problem.DesignProblem
            The declared problem, with the study's screens and constraints that
            apply to the stage.
        """
        names = self.stage_design(stage)
        p = F.tracking_problem(self.runner, names, cost=self.cost_name(), name=stage.name,
                               cost_response=self.cost_response(), **self._variables(names),
                               **self._problem_settings(stage, base, names))
        return self._finish(p, stage, base)

    def signals(self, stage):
        """The (output, parameter) pairs of a sensitivity stage (default: [metrics] sensitivities).

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.

        Returns
        -------
        list of tuple
        """
        return list(stage.signals or self.spec.metrics.sensitivities)

    def variability_spec(self, stage):
        """The variability of a vopt stage (default: [metrics.variability]).

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.

        Returns
        -------
        codesign.optimizer.study.spec.VariabilitySpec or None
        """
        return stage.variability or self.spec.metrics.variability

    def sopt(self, stage, base, cost_limit, beta_ref):
        """The S-opt problem of a stage: minimise the peak sensitivity with the cost bounded.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.
        base : dict
            The start design: every design variable's value; those the stage does
            not optimise are held there.
        cost_limit : float
            The largest cost allowed.
        beta_ref : float
            The scale of the bound beta (the peak at the start).

        Returns
        -------
        codesign.optimizer.problem.DesignProblem
            The declared problem, with the study's screens and constraints that
            apply to the stage.
        """
        names = self.stage_design(stage)
        p = F.sensitivity_problem(self.runner, names, self.signals(stage),
                                  cost=self.cost_name(), cost_limit=cost_limit,
                                  beta_ref=beta_ref, name=stage.name,
                                  cost_response=self.cost_response(), **self._variables(names),
                                  **self._problem_settings(stage, base, names))
        return self._finish(p, stage, base)

    def vopt(self, stage, base, cost_limit, beta_ref):
        """The V-opt problem of a stage: minimise the peak variability with the cost bounded.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.
        base : dict
            The start design: every design variable's value; those the stage does
            not optimise are held there.
        cost_limit : float
            The largest cost allowed.
        beta_ref : float
            The scale of the bound beta (the peak at the start).

        Returns
        -------
        codesign.optimizer.problem.DesignProblem
            The declared problem, with the study's screens and constraints that
            apply to the stage.
        """
        names = self.stage_design(stage)
        v = self.variability_spec(stage)
        p = F.variability_problem(self.runner, names, integrand_of(v.integrand),
                                  self.variations(v), cost=self.cost_name(),
                                  cost_limit=cost_limit, beta_ref=beta_ref, name=stage.name,
                                  bound=stage.bound, cost_response=self.cost_response(),
                                  **self._variables(names),
                                  **self._problem_settings(stage, base, names))
        return self._finish(p, stage, base)

    def topt(self, stage, nominal, nominal_cost, points=(), cost_limit=None):
        """The T-opt problem of a stage: the widest tolerance box around a design.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.
        nominal : dict
            The full design at the centre of the box.
        nominal_cost : float
            The cost there.
        points : sequence of tuple, optional
            Further constraint points, as fractions of the bands.
        cost_limit : float, optional
            A cost budget instead of the band around the nominal cost (a
            tolerance front).

        Returns
        -------
        codesign.optimizer.problem.DesignProblem
        """
        toleranced = list(stage.toleranced)
        n = len(toleranced)
        settings = self._problem_settings(stage, nominal, [])
        settings.pop("fixed")
        return F.tolerance_problem(
            self.runner, nominal, toleranced, cost=self.cost_name(), nominal_cost=nominal_cost,
            change=stage.change, spans=dict(stage.spans), corners=stage.corners and n > 1,
            points=list(points), objective=stage.objective, cost_limit=cost_limit,
            cost_response=self.cost_response(), name=stage.name, fixed=dict(self.spec.fixed),
            **settings)

    def band_start(self, stage, nominal):
        """The small box T-opt starts from: ``start_band``, else 1e-4 of each value.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.
        nominal : dict
            The design at the centre of the box.

        Returns
        -------
        dict
            {``lower_<p>``: -half-width, ``upper_<p>``: +half-width}.
        """
        start = {}
        for t in stage.toleranced:
            s = stage.start_band.get(t, 1e-4 * (abs(nominal[t]) or 1.0))
            start[f"lower_{t}"], start[f"upper_{t}"] = -s, s
        return start

    # ---- what every design is reported with ------------------------------------------------
    def peak_outputs(self, names):
        """Outputs whose peaks are read, with the der() outputs the FMU has of them.

        With ``der(name)`` recorded, a peak is read by the Hermite rule
        (`codesign.optimizer.peaks`); without, by the four-point cubic.

        Parameters
        ----------
        names : list of str
            States or outputs (e.g. sensitivity outputs).

        Returns
        -------
        list of str
            `names`, then the der() of those the FMU has.
        """
        return list(names) + [der(n) for n in names if der(n) in self.runner.variables]

    def variability_outputs(self, vspec):
        """The outputs a variability's peak reads, with the der() outputs the FMU has.

        Parameters
        ----------
        vspec : codesign.optimizer.study.spec.VariabilitySpec
            The variability.

        Returns
        -------
        list of str
        """
        integrand, params = integrand_of(vspec.integrand), list(vspec.variations)
        rates = integrand.rate_outputs(params)
        have = all(n in self.runner.variables for n in rates)
        return integrand.outputs(params) + (rates if have else [])

    def metric_outputs(self):
        """The outputs every design is reported with: the cost's and the [metrics]'.

        With the der() outputs the FMU has of the signals whose peaks are
        reported (`peak_outputs`).

        Returns
        -------
        list of str
        """
        m = self.spec.metrics
        outs = list(self.cost_outputs())
        outs += self.peak_outputs([sens(v, p) for v, p in m.sensitivities])
        if m.variability is not None:
            outs += self.variability_outputs(m.variability)
        outs += self.peak_outputs(list(m.peaks))
        return list(dict.fromkeys(outs))

    def metrics(self, traj, design):
        """The figures of one design: cost, sensitivities, variability, peaks, functions.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The design's simulation, with the `metric_outputs`.
        design : dict
            The design (passed to the reported functions).

        Returns
        -------
        dict
            "J" (the cost), and as [metrics] asks: "max_sensitivity" and
            "peak_sensitivities", "max_variability", "max_abs_<name>", and each
            function's value under its name.  The peaks are those of the
            continuous trajectory (`codesign.optimizer.peaks`); with any, also
            "peak_resolution", {signal: how much the continuous peak exceeds
            the largest sample, relative}, and "under_resolved", the signals
            where that exceeds `codesign.optimizer.peaks.UNDER_RESOLVED` (5 %): their
            peaks fall between the output times, and a finer output_interval
            is needed to trust them.
        """
        spec = self.spec.metrics
        out = {"J": self.cost_value(traj)}
        shortfall = {}

        def continuous_abs_peak(name):
            value = peak_abs_of(traj, name)
            shortfall[name] = grid_shortfall(float(np.max(np.abs(traj[name]))), value)
            return value

        if spec.sensitivities:
            peaks = {sens(v, p): continuous_abs_peak(sens(v, p)) for v, p in spec.sensitivities}
            out["max_sensitivity"] = max(peaks.values())
            out["peak_sensitivities"] = peaks
        if spec.variability is not None:
            integrand = integrand_of(spec.variability.integrand)
            variations = self.variations(spec.variability)
            out["max_variability"] = variability_peak(traj, integrand, variations)
            vu, _ = variability(traj, integrand, variations)
            shortfall[f"V^u[{integrand.describe()}]"] = grid_shortfall(float(np.max(vu)),
                                                                       out["max_variability"])
        for n in spec.peaks:
            out[f"max_abs_{n}"] = continuous_abs_peak(n)
        if shortfall:
            out["peak_resolution"] = shortfall
            coarse = [n for n, v in shortfall.items() if v > UNDER_RESOLVED]
            if coarse:
                out["under_resolved"] = coarse
        for f in spec.functions:
            fn = hooks.resolve(f.function, self.spec.folder,
                               f"{self.spec.path}: [metrics] function {f.name!r}", f.options)
            value = fn(dict(design), **f.options)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out


class _Screen:
    """A screen function applied to the full design (base updated with x); one that
    fails or returns no reason is a StudyFileError naming it (`hooks.call_screen`)."""

    def __init__(self, function, base, options, reference, where):
        self.function, self.base, self.options = function, dict(base), dict(options)
        self.reference, self.where = reference, where

    def __call__(self, x):
        return hooks.call_screen(self.function, {**self.base, **x}, self.options,
                                 self.reference, self.where)
