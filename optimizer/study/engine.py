"""Run a declared study: its stages in order, results on disk after each.

    results = run_study(load_study("studies/loader.toml"), "out/loader", resume=True)

The FMU comes from the study file (an .fmu, or a model file generated into
OUTPUT_DIR/fmu).  One study at a time writes a folder (folder.py's lock).
Every stage's entry is written to OUTPUT_DIR/results.json as soon as it is
finished (atomically), each carrying the run's hash (`run_hashes`: the
study file's content after overrides, the FMU's bytes, the Python files it
names, the run options that change results) and its own digest:
`resume=True` keeps the finished stages of an earlier run with the same
hash, as they were written, and runs the rest.  A stage that fails leaves
the finished ones on disk and raises `StageError` naming it.  At the end:
trajectory CSVs, one figure per design, a comparison figure, the tables
(tables.txt), report.html (report_html.py).
"""
from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import time
from pathlib import Path

from ..errors import OptimizerError, ProblemError, StageError, StudyFileError
from ..evaluation import Evaluator
from ..objectives import sens
from ..runner import FMURunner, SimulationError
from ..solve import solve
from .folder import (DIGEST_KEY, StudyLock, entry_digest, kept_stages, read_results,
                     write_results, write_text, writing)
from .preflight import check_study
from .problems import StudyProblems
from .spec import STAGE_TITLES, SamplingSpec
from .stages import STAGES

__all__ = ["run_study", "StudyContext", "obtain_fmu", "cost_sample", "file_sha256",
           "run_hashes", "describe_tolerance"]

HEARTBEAT_S = 10.0          # a progress line at least this often during long silences


def file_sha256(path):
    """The SHA-256 digest of a file's bytes.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.

    Returns
    -------
    str
        The hexadecimal digest.
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def obtain_fmu(spec, out, log, fmu=None):
    """The study's FMU: an override, the file's ``fmu``, or one generated from its model file.

    Parameters
    ----------
    spec : codesign.optimizer.study.spec.StudySpec
        The study.
    out : pathlib.Path
        The output folder; a generated FMU goes into ``out/fmu``.
    log : callable
        Called with a line when an FMU is generated.
    fmu : str or pathlib.Path, optional
        An .fmu that replaces the study file's model.

    Returns
    -------
    pathlib.Path
        The .fmu file.

    Raises
    ------
    codesign.optimizer.errors.StudyFileError
        If the named .fmu does not exist.
    """
    if fmu is not None or spec.model.fmu is not None:
        path = Path(fmu) if fmu is not None else spec.resolve(spec.model.fmu)
        if not path.is_file():
            raise StudyFileError(f"{spec.path}: [model] fmu: {path} does not exist")
        return path
    from codesign.generator.build import generate_fmu
    from codesign.generator.loading import load_model
    m = spec.model
    model_file = spec.resolve(m.file)
    t0 = time.perf_counter()
    built = generate_fmu(load_model(model_file if model_file.is_file() else m.file, m.variant),
                         sensitivities=m.sensitivities, output_dir=out / "fmu",
                         nominals=m.nominals)
    log(f"generated {built.path} ({built.n_states} states, {built.n_outputs} outputs) in "
        f"{time.perf_counter() - t0:.1f} s")
    return built.path


def cost_sample(runner, item):
    """Task: the cost (and end values of outputs) of one design on one of the study's FMUs.

    Parameters
    ----------
    runner : codesign.optimizer.runner.FMURunner
        The worker's runner (unused: the item names the FMU).
    item : tuple
        (parameters, cost, settings, path, outputs, fmu, max_wall_time): the
        design's parameter values, the [cost] table, the simulation settings,
        the path, the outputs reported, the .fmu, the budget in s.

    Returns
    -------
    dict
        {"cost": value, output: end value, ...}, or {"error": message} for a
        design that does not simulate.
    """
    from ..parallel import worker_runner
    from .problems import integrand_of as _integrand
    params, cost, settings, path, outputs, fmu, budget = item
    runner = worker_runner(fmu, path)
    final = cost.kind == "final"
    names = ([cost.output] if final else _integrand(cost.integrand).outputs([])) + list(outputs)
    interval = settings["output_interval"]
    if final and runner.steps_independent_of_the_grid(path):
        # only end values: one communication step where that gives the same steps
        interval = settings["stop_time"] or runner.stop_time_for(params)
    try:
        res = runner.simulate(params, list(dict.fromkeys(names)),
                              relative_tolerance=settings["relative_tolerance"],
                              stop_time=settings["stop_time"], output_interval=interval,
                              path=path, max_wall_time=budget)
    except SimulationError as exc:
        return {"error": str(exc)}
    if final:
        value = float(res[cost.output][-1])
    else:
        from scipy.integrate import trapezoid
        value = float(trapezoid(_integrand(cost.integrand).value(res), res["time"]))
    return {"cost": value, **{n: float(res[n][-1]) for n in outputs}}


class _DeferredMap:
    """The context's parallel map, created on first use."""

    def __init__(self, ctx):
        self.ctx = ctx

    def map(self, task, items):
        return self.ctx.mapper.map(task, items)


class StudyContext:
    """What the stages of a study share: the spec, the runner, the problems, the results.

    It also holds the evaluators (cached simulations per output set and
    settings), the lean FMUs, the parallel map (created on first use) and the
    logging.

    Parameters
    ----------
    spec : codesign.optimizer.study.spec.StudySpec
        The study.
    out : str or pathlib.Path
        The output folder.
    fmu : str or pathlib.Path
        The study's .fmu.
    runner : codesign.optimizer.runner.FMURunner
        A runner of it (owned by the caller).
    log : callable
        ``log(line)`` gets every line of the report.
    progress : callable or None
        ``progress(label, Iteration)`` gets every solver iteration.
    max_iterations : int, optional
        A cap on every solve's iterations.
    workers : int, optional
        The local pool's processes (default: [parallel] workers).
    scheduler : str, optional
        A Dask scheduler address (default: [parallel] scheduler).
    heartbeat_s : float, optional
        During a stage, a progress line at least this often (default 10 s).

    Attributes
    ----------
    results : dict
        {stage name: results.json entry} of the finished stages.
    problems : codesign.optimizer.study.problems.StudyProblems
        The problems on the study's FMU.
    nominal : dict
        The nominal design.

    Raises
    ------
    codesign.optimizer.errors.StudyFileError
        If [metrics] or [report] name outputs the FMU does not have, or a
        panel's unit does not convert.
    """

    def __init__(self, spec, out, fmu, runner, *, log, progress, max_iterations=None,
                 workers=None, scheduler=None, heartbeat_s=HEARTBEAT_S):
        self.spec, self.out, self.fmu, self.runner = spec, Path(out), Path(fmu), runner
        self.log_line, self.progress, self.heartbeat_s = log, progress, heartbeat_s
        self.max_iterations = max_iterations
        self._workers = workers if workers is not None else spec.parallel.workers
        self._scheduler = scheduler if scheduler is not None else spec.parallel.scheduler
        self._mapper = None
        self._last_line = time.perf_counter()
        self._stage, self._stage_t0 = None, self._last_line
        self._simulations = self._stage_sims0 = 0
        self.results = {}
        self.problems = StudyProblems(spec, runner, mapper=_DeferredMap(self),
                                      on_simulation=self._heartbeat)
        self.nominal = self.problems.nominal()
        self._evaluators = {}
        self._lean = {}
        self.fmu_generated = False
        self.visual, self.visual_problem = _read_visual(runner)
        self.inspect_outputs = self._inspect_outputs()
        from .plots import check_units
        check_units(self)

    # ---- logging -----------------------------------------------------------------------------
    def log(self, message):
        """Report a line (and note the time, for the heartbeat).

        Parameters
        ----------
        message : str
            The line.
        """
        self._last_line = time.perf_counter()
        self.log_line(message)

    def _heartbeat(self, evaluator):
        """After every simulation (of any of the study's evaluators)."""
        self._simulations += 1
        now = time.perf_counter()
        if now - self._last_line >= self.heartbeat_s and self._stage is not None:
            self.log(f"  {self._stage.name}: {self._simulations - self._stage_sims0} "
                     f"simulations so far, {now - self._stage_t0:.0f} s")

    def begin(self, stage):
        """Mark the start of a stage (for the heartbeat's counts).

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.
        """
        self._stage, self._stage_t0 = stage, time.perf_counter()
        self._stage_sims0 = self._simulations

    @staticmethod
    def default_sampling():
        """The sampling of a topt stage that declares none.

        Returns
        -------
        codesign.optimizer.study.spec.SamplingSpec
            The defaults of the ``sampling`` table.
        """
        return SamplingSpec()

    # ---- names -------------------------------------------------------------------------------
    @property
    def cost_label(self):
        """The cost's label in the report: its output's name, or "cost" for an integral."""
        return self.problems.cost_name() if self.spec.cost.kind == "final" else "cost"

    def title(self, stage):
        """A stage's title in tables and figures.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec or str
            The stage, its name, or "nominal".

        Returns
        -------
        str
            The stage's ``title``, else its type's (P-opt, V-opt, ...).
        """
        if isinstance(stage, str):
            if stage == "nominal":
                return "nominal"
            stage = self.spec.stage(stage)
        return stage.title or STAGE_TITLES[stage.type]

    def last_design_stage(self, stage):
        """The name of the last popt, vopt or sopt stage before a stage.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.

        Returns
        -------
        str

        Raises
        ------
        IndexError
            If there is none (the study file's checks prevent it).
        """
        before = self.spec.stages[:self.spec.stages.index(stage)]
        return [s.name for s in before if s.type in ("popt", "vopt", "sopt")][-1]

    def design_of(self, name):
        """The design of a finished stage, or the nominal design.

        Parameters
        ----------
        name : str
            A finished stage's name, or "nominal".

        Returns
        -------
        dict
            A copy of the design.
        """
        if name == "nominal":
            return dict(self.nominal)
        return dict(self.results[name]["design"])

    def cost_of(self, name):
        """The cost of a finished stage's design, or of the nominal design.

        Parameters
        ----------
        name : str
            A finished stage's name, or "nominal".

        Returns
        -------
        float
        """
        if name == "nominal":
            return self.metrics(self.nominal)["J"]
        return float(self.results[name]["cost"])

    # ---- simulations -------------------------------------------------------------------------
    def _inspect_outputs(self):
        rep = self.spec.report
        names = self.problems.metric_outputs() + list(rep.outputs) + list(rep.compare)
        for panel in rep.plots:
            names += list(panel.signals) + [n for n in (panel.x, panel.y) if n]
            if panel.band and self.spec.metrics.variability is not None:
                v = self.spec.metrics.variability
                for s in panel.signals:
                    names += [sens(s, p) for p in v.variations]
        missing = self.runner.missing(names)
        if missing:
            sens_missing = [n for n in missing if n.startswith("d(")]
            hint = (" (sensitivity outputs: generate the FMU with these sensitivities)"
                    if sens_missing else "")
            raise StudyFileError(f"{self.spec.path}: [metrics]/[report] name output(s) "
                                 f"{', '.join(missing)} that {self.runner.path.name} does not "
                                 f"have{hint}")
        if self.visual is not None:          # recorded for the animation (report.html)
            names += self.visual.variables()
        return list(dict.fromkeys(names))

    def require(self, outputs, why):
        """Refuse a stage whose outputs the FMU does not have, saying why it needs them.

        Parameters
        ----------
        outputs : list of str
            The outputs needed.
        why : str
            Why, for the message.

        Raises
        ------
        codesign.optimizer.errors.ProblemError
            Naming the missing outputs.
        """
        missing = self.runner.missing(outputs)
        if missing:
            raise ProblemError(f"{self.runner.path.name} lacks the output(s) "
                               f"{', '.join(missing)} ({why})")

    def evaluator(self, outputs, settings=None, runner=None):
        """The cached evaluator of a set of outputs and settings (one per combination).

        Parameters
        ----------
        outputs : list of str
            The outputs recorded.
        settings : dict, optional
            The simulation settings (default: the study's).
        runner : codesign.optimizer.runner.FMURunner, optional
            The runner (default: the study's).

        Returns
        -------
        codesign.optimizer.evaluation.Evaluator
        """
        settings = settings or self.problems.settings()
        runner = runner or self.runner
        key = (str(runner.path), tuple(outputs), tuple(sorted(settings.items())))
        if key not in self._evaluators:
            self._evaluators[key] = Evaluator(runner, list(outputs),
                                              fixed=dict(self.spec.fixed),
                                              on_simulation=self._heartbeat, **settings)
        return self._evaluators[key]

    def trajectory(self, design, outputs=None):
        """A design's trajectory at the study's settings.

        Parameters
        ----------
        design : dict
            The design.
        outputs : list of str, optional
            The outputs needed (default: those of the metrics and the report, whose
            evaluator is used whenever it records them).

        Returns
        -------
        codesign.optimizer.evaluation.Trajectory

        Raises
        ------
        codesign.optimizer.runner.SimulationError
            If the design does not simulate.
        """
        if outputs is None or set(outputs) <= set(self.inspect_outputs):
            return self.evaluator(self.inspect_outputs).trajectory(design)
        return self.evaluator(list(outputs)).trajectory(design)

    def plot_trajectory(self, design):
        """A design's trajectory on the figures' grid ([report] plot_interval).

        Parameters
        ----------
        design : dict
            The design.

        Returns
        -------
        codesign.optimizer.evaluation.Trajectory
        """
        settings = self.problems.settings()
        if self.spec.report.plot_interval:
            settings["output_interval"] = self.spec.report.plot_interval
        return self.evaluator(self.inspect_outputs, settings).trajectory(design)

    def metrics(self, design):
        """The metrics of a design (`StudyProblems.metrics` of its trajectory).

        Parameters
        ----------
        design : dict
            The design.

        Returns
        -------
        dict
        """
        return self.problems.metrics(self.trajectory(design), design)

    def cost_at(self, design, settings, stage=None):
        """The cost of a design at given settings, on a stage's FMU.

        Parameters
        ----------
        design : dict
            The design.
        settings : dict
            The simulation settings.
        stage : codesign.optimizer.study.spec.StageSpec, optional
            The stage (its lean FMU; default: the study's FMU).

        Returns
        -------
        float
        """
        runner = self.problems_for(stage).runner if stage is not None else self.runner
        return self.problems.cost_value(
            self.evaluator(self.problems.cost_outputs(), settings, runner).trajectory(design))

    def sample_values(self, designs, settings, outputs=(), stage=None):
        """The cost (and end values of some outputs) of many designs, through the parallel map.

        Parameters
        ----------
        designs : list of dict
            The designs.
        settings : dict
            The simulation settings.
        outputs : sequence of str, optional
            Outputs reported besides the cost.
        stage : codesign.optimizer.study.spec.StageSpec, optional
            The stage (its lean FMU; default: the study's FMU).

        Returns
        -------
        list
            {"cost": ..., output: ...} per design, None for one that does not simulate.
        """
        fmu = str(self.problems_for(stage).runner.path) if stage is not None else str(self.fmu)
        items = [({**self.spec.fixed, **d}, self.spec.cost, settings, self.runner.path_choice,
                  list(outputs), fmu, self.spec.simulation.max_wall_time) for d in designs]
        return [None if "error" in r else r for r in self.mapper.map(cost_sample, items)]

    def sample_costs(self, designs, settings, stage=None):
        """The costs of many designs, through the parallel map.

        Parameters
        ----------
        designs : list of dict
            The designs.
        settings : dict
            The simulation settings.
        stage : codesign.optimizer.study.spec.StageSpec, optional
            The stage (its lean FMU).

        Returns
        -------
        list
            The cost per design, None for one that does not simulate.
        """
        return [None if r is None else r["cost"]
                for r in self.sample_values(designs, settings, stage=stage)]

    # ---- lean FMUs ---------------------------------------------------------------------------
    def lean_sensitivities(self, stage):
        """The sensitivities a stage needs, when it can run on a leaner FMU than the study's.

        Only for a generated FMU with [model] lean: topt and tolerance fronts need
        the toleranced variables' sensitivities, sampling none.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.

        Returns
        -------
        list of str or None
            The design variables, or None: the study's FMU.
        """
        if not (self.spec.model.lean and self.spec.model.file is not None
                and self.fmu_generated):
            return None
        if stage.type in ("topt",) or (stage.type == "pareto" and stage.front == "tolerance"):
            need = list(stage.toleranced)
        elif stage.type == "sampling":
            need = []
        else:
            return None
        have = [n for n in self.runner.design_variables
                if f"d({self.problems.cost_outputs()[0]})/d({n})" in self.runner.variables]
        need = [n for n in have if n in need]
        return None if need == have else need

    def problems_for(self, stage):
        """The problems of a stage: on a lean FMU where it can (generated once), else the study's.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec or None
            The stage (None: the study's problems).

        Returns
        -------
        codesign.optimizer.study.problems.StudyProblems
        """
        need = None if stage is None else self.lean_sensitivities(stage)
        if need is None:
            return self.problems
        key = ",".join(need) or "none"
        if key not in self._lean:
            from codesign.generator.build import generate_fmu
            from codesign.generator.loading import load_model
            m = self.spec.model
            model_file = self.spec.resolve(m.file)
            t0 = time.perf_counter()
            built = generate_fmu(load_model(model_file if model_file.is_file() else m.file,
                                            m.variant), sensitivities=key,
                                 output_dir=self.out / "fmu", nominals=m.nominals)
            self.log(f"  generated {built.path} for {stage.name} (sensitivities: "
                     f"{', '.join(need) or 'none'}) in {time.perf_counter() - t0:.1f} s")
            runner = FMURunner(built.path, path=self.runner.path_choice,
                               max_wall_time=self.spec.simulation.max_wall_time)
            self._lean[key] = StudyProblems(self.spec, runner, mapper=_DeferredMap(self),
                                            on_simulation=self._heartbeat)
        return self._lean[key]

    @property
    def mapper(self):
        """The study's parallel map (`codesign.optimizer.parallel.make_map`), created on first use."""
        if self._mapper is None:
            from ..parallel import make_map
            self._mapper = make_map(self.fmu, workers=self._workers, scheduler=self._scheduler)
        return self._mapper

    @property
    def workers(self):
        """The number of workers of the map (the planned number before it exists)."""
        if self._mapper is not None:
            return self._mapper.workers
        return self._workers or os.cpu_count() or 1      # make_map's default: the cores

    def close(self):
        """Close the map and the runners of the lean FMUs."""
        if self._mapper is not None:
            self._mapper.close()
            self._mapper = None
        for problems in self._lean.values():
            problems.runner.close()
        self._lean.clear()

    # ---- solving -----------------------------------------------------------------------------
    def maxiter(self, stage):
        """A stage's iteration limit, capped by ``max_iterations``.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.

        Returns
        -------
        int
        """
        n = self.spec.stage_option(stage, "maxiter")
        return min(n, self.max_iterations) if self.max_iterations else n

    def solve(self, stage, problem, start, label=None):
        """Solve a stage's problem with the stage's solver options, reporting progress.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.
        problem : codesign.optimizer.problem.DesignProblem
            The problem.
        start : dict
            The start design.
        label : str, optional
            The label of the progress lines (default: the stage's name).

        Returns
        -------
        codesign.optimizer.solve.OptimizationResult
        """
        label = label or stage.name

        def progress(it):
            self._last_line = time.perf_counter()
            self.progress(label, it)
        return solve(problem, start, method=self.spec.stage_option(stage, "method"),
                     maxiter=self.maxiter(stage), tol=self.spec.stage_option(stage, "tol"),
                     progress=progress if self.progress is not None else None)

    # ---- files -------------------------------------------------------------------------------
    def write_csv(self, name, rows):
        """Write rows of dicts as a CSV file in the output folder.

        Parameters
        ----------
        name : str
            The file's name.
        rows : list of dict
            The rows; the columns are every key, in order of first appearance.
        """
        keys = list(dict.fromkeys(k for r in rows for k in r))
        with writing(self.out / name, newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            for r in rows:
                w.writerow({k: r.get(k, "") for k in keys})

    def write_pareto(self, stage, entry):
        """Write a Pareto stage's CSV and figure.

        Parameters
        ----------
        stage : codesign.optimizer.study.spec.StageSpec
            The stage.
        entry : dict
            The stage's results entry.
        """
        from .report import write_pareto_csv
        write_pareto_csv(self.out / f"{stage.name}.csv", entry, self.spec)
        from .plots import plot_pareto
        plot_pareto(self.out / f"{stage.name}.png", entry, self)


def _read_visual(runner):
    """(the FMU's visual description or None, why there is none): a drawing that cannot be
    read costs the study its animation, not its results."""
    from ..animate import AnimationError, read_visual
    try:
        visual = read_visual(runner.unzipdir)
    except AnimationError as exc:
        return None, str(exc)
    missing = runner.missing(visual.variables()) if visual is not None else []
    if missing:
        return None, (f"{visual.source} names output(s) {', '.join(missing[:3])} that "
                      f"{runner.path.name} does not have")
    return visual, None


def describe_tolerance(runner, relative_tolerance):
    """What the simulations' tolerance is, in words, on the runner's last path.

    Parameters
    ----------
    runner : codesign.optimizer.runner.FMURunner
        The runner, after a simulation.
    relative_tolerance : float or None
        The study's tolerance (None: none given).

    Returns
    -------
    str
        "at rtol 1e-08"; on an FMU's own Co-Simulation, which may or may not
        use the tolerance it is given, "at the FMU's own step control (...)".
    """
    de = runner.model_description.defaultExperiment
    rtol, whose = relative_tolerance, ""
    if rtol is None and de is not None and de.tolerance:
        rtol, whose = float(de.tolerance), " (the FMU's default experiment)"
    if runner.last_path == "cs":
        # fmi2SetupExperiment hands the tolerance over; nothing says the FMU uses it
        given = (f"tolerance {rtol:g}{whose} passed to it, used only if its solver reads it"
                 if rtol is not None else "no tolerance given")
        return f"at the FMU's own step control ({given})"
    if rtol is None:
        return "at the solver's default tolerance (none given)"
    return f"at rtol {rtol:g}{whose}"


def _hook_files(spec):
    """The Python files the study file names ("file.py:name"): their content decides results."""
    found = []

    def walk(value):
        if isinstance(value, dict):
            for v in value.values():
                walk(v)
        elif isinstance(value, list):
            for v in value:
                walk(v)
        elif isinstance(value, str) and ".py:" in value:
            found.append(spec.resolve(value.rsplit(":", 1)[0]))
    walk(spec.raw)
    return sorted(set(found))


def run_hashes(spec, fmu_path, max_iterations=None):
    """What a kept stage is checked against: the digests of what decides the results.

    The study file after overrides (`StudySpec.content_hash`, which leaves out
    [parallel]), the FMU's bytes, the Python files the study names, and the
    run options that change results but are not in the file.  Workers, the
    scheduler, the output and the verbosity do not change results and are
    left out.

    Parameters
    ----------
    spec : codesign.optimizer.study.spec.StudySpec
        The study.
    fmu_path : str or pathlib.Path
        Its .fmu.
    max_iterations : int, optional
        The cap on every solve's iterations (``--max-iterations``).

    Returns
    -------
    tuple
        (hash, parts, run_options): the run's hash, {part: digest} and
        {option: value}, as results.json's ``study`` table keeps them.
    """
    hooks = hashlib.sha256()
    for path in _hook_files(spec):
        hooks.update(str(path.name).encode())
        hooks.update(file_sha256(path).encode() if path.is_file() else b"missing")
    parts = {"study_file": spec.content_hash(), "fmu": file_sha256(fmu_path),
             "hook_files": hooks.hexdigest()}
    run_options = {"max_iterations": max_iterations}
    digest = hashlib.sha256(json.dumps([parts, run_options], sort_keys=True).encode())
    return digest.hexdigest(), parts, run_options


def run_study(spec, output_dir, *, fmu=None, resume=False, log=print, progress=None,
              max_iterations=None, workers=None, scheduler=None, heartbeat_s=HEARTBEAT_S):
    """Run every stage of a study in order; results.json is written after each.

    The output folder is locked while the study runs: another study (another
    process) on it is refused.  Each stage's entry goes to
    ``OUTPUT_DIR/results.json`` as soon as it is finished, with the run's hash
    (`run_hashes`) and its own digest: `resume` keeps the finished stages of
    an earlier run with the same hash whose entries are unchanged, and runs
    the rest (a line says why a stage is not kept).  At the end come the
    trajectory CSVs, the tables (tables.txt) and the figures.  A study that
    fails before its first stage's results writes no results.json, and
    leaves no folder it created.

    Parameters
    ----------
    spec : codesign.optimizer.study.spec.StudySpec
        The study (`codesign.optimizer.study.spec.load_study`).
    output_dir : str or pathlib.Path
        The output folder (created).
    fmu : str or pathlib.Path, optional
        An .fmu that replaces the study file's model.
    resume : bool, optional
        Keep the finished stages of an earlier run (default False).
    log : callable, optional
        ``log(line)`` gets every line of the report (default `print`).
    progress : callable, optional
        ``progress(stage name, Iteration)`` gets every solver iteration.
    max_iterations : int, optional
        A cap on every solve's iterations.
    workers : int, optional
        The local pool's processes (default: [parallel] workers).
    scheduler : str, optional
        A Dask scheduler address (default: [parallel] scheduler).
    heartbeat_s : float, optional
        During a stage, a line at least this often says how many simulations
        it has run (default 10 s).

    Returns
    -------
    tuple
        (results, wall_s, files, tables): {stage name: entry}, the wall time
        in s, the CSV and PNG files written, the tables as text.

    Raises
    ------
    codesign.optimizer.errors.StageError
        If a stage fails (the finished ones are in results.json).
    codesign.optimizer.errors.OptimizerError
        If the output folder cannot be created or another study is writing
        it, the nominal design does not simulate, a file cannot be written
        (naming it), or `resume` finds another study's results or a damaged
        results.json (naming it).
    codesign.optimizer.errors.StudyFileError
        If the study does not fit its FMU.

    Examples
    --------
    >>> from codesign.optimizer.study.spec import parse_study
    >>> spec = parse_study('''
    ... [model]
    ... fmu = "double_slider.fmu"
    ... [design]
    ... k = {}
    ... [[stage]]
    ... name = "popt"
    ... type = "popt"
    ... ''', "mine.toml")
    >>> results, wall_s, files, tables = run_study(spec, "out", fmu=fmu_path,
    ...                                            log=lambda line: None)
    >>> results["popt"]["cost"] < results["popt"]["start_cost"]
    True
    >>> sorted(f.name for f in files if f.suffix in (".png", ".csv", ".html"))
    ['popt.png', 'report.html', 'trajectories_popt.csv']
    """
    out = Path(output_dir)
    created = None if out.exists() else out      # the first folder this run creates
    while created is not None and not created.parent.exists():
        created = created.parent
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OptimizerError(f"cannot create the output folder {out}: {exc.strerror}") from None
    # one study at a time in a folder: a second one is refused, naming the first
    lock = StudyLock(out, spec.study.name, log)
    try:
        lock.acquire()
    except BaseException:
        if created is not None:
            shutil.rmtree(created, ignore_errors=True)
        raise
    try:
        return _run(spec, out, fmu, resume, log, progress, max_iterations, workers, scheduler,
                    heartbeat_s)
    except BaseException:
        # a study that ends before its first stage's results leaves no folder behind
        if created is not None and not (out / "results.json").exists():
            shutil.rmtree(created, ignore_errors=True)
        raise
    finally:
        lock.release()


def _run(spec, out, fmu, resume, log, progress, max_iterations, workers, scheduler,
         heartbeat_s):
    t0 = time.perf_counter()
    # every stage's needs, checked against the FMU (or the one to be generated) before
    # anything is generated or simulated: all problems in one StudyFileError (preflight.py)
    check_study(spec, fmu=fmu, log=log)
    fmu_path = obtain_fmu(spec, out, log, fmu)
    digest, hashes, run_options = run_hashes(spec, fmu_path, max_iterations)
    results_path = out / "results.json"
    kept = {}
    if resume:
        kept = kept_stages(read_results(results_path), spec, digest, results_path, log,
                           hashes=hashes, run_options=run_options)
    runner = FMURunner(fmu_path, path=spec.simulation.path,
                       max_wall_time=spec.simulation.max_wall_time)
    ctx = None
    try:
        ctx = StudyContext(spec, out, fmu_path, runner, log=log, progress=progress,
                           max_iterations=max_iterations, workers=workers, scheduler=scheduler,
                           heartbeat_s=heartbeat_s)
        ctx.fmu_generated = fmu is None and spec.model.fmu is None
        settings = ctx.problems.settings()
        try:
            m0 = ctx.metrics(ctx.nominal)
        except SimulationError as exc:
            raise OptimizerError(f"the nominal design does not simulate: {exc}") from None
        ctx.log(f"simulating with {runner.describe_last_path()} "
                f"{describe_tolerance(runner, settings['relative_tolerance'])} (--path, "
                f"--tolerance); nominal design: {ctx.cost_label} {m0['J']:.6g}" + (
                    f", peak sensitivity {m0['max_sensitivity']:.6g}"
                    if "max_sensitivity" in m0 else ""))

        def save(wall=None):
            meta = _meta(spec, ctx, fmu_path, (digest, hashes, run_options), m0,
                         time.perf_counter() - t0 if wall is None else wall)
            write_results(results_path, _with_meta(ctx.results, meta))

        for stage in spec.stages:
            if stage.name in kept:
                ctx.results[stage.name] = kept[stage.name]
                ctx.log(f"{ctx.title(stage)}: kept from {results_path} (--resume)")
                continue
            ctx.begin(stage)
            try:
                entry = STAGES[stage.type](ctx, stage)
            except StageError:
                if ctx.results:           # no results.json of {}: a study that failed at once
                    save()
                raise
            except Exception as exc:      # anything (a lost Dask scheduler too): keep the rest
                if ctx.results:
                    save()
                text = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
                where = (f"; the {len(ctx.results)} finished stage(s) are in {results_path} "
                         f"(--resume continues)" if ctx.results else "")
                raise StageError(stage.name, f"{text}{where}") from exc
            ctx.results[stage.name] = entry
            save()
        from .report import format_tables, table_rows, write_trajectories
        files = write_trajectories(ctx)
        tables = format_tables(ctx)
        for name, row in table_rows(ctx).items():
            ctx.results[name]["table"] = row
        wall = time.perf_counter() - t0
        save(wall)
        write_text(out / "tables.txt", tables + "\n")
        from .plots import plot_study
        try:
            files += plot_study(ctx)
        except OSError as exc:
            raise OptimizerError(f"cannot write the figures in {out}: "
                                 f"{exc.strerror or exc}") from None
        from .report_html import write_report_html
        files += write_report_html(ctx, files, tables)
        return ctx.results, wall, files, tables
    finally:
        if ctx is not None:
            ctx.close()
        runner.close()


def _with_meta(results, meta):
    for entry in results.values():
        entry["study"] = meta
        entry[DIGEST_KEY] = entry_digest(entry, meta["hash"])
    return results


def _meta(spec, ctx, fmu_path, hashed, m0, wall):
    settings = ctx.problems.settings()
    digest, hashes, run_options = hashed
    meta = {"file": str(spec.path.resolve()), "name": spec.study.name, "title": spec.study.title,
            "hash": digest, "hashes": hashes, "run_options": run_options,
            "fmu": str(Path(fmu_path).resolve()), "variant": spec.model.variant,
            "method": spec.optimizer.method,
            "relative_tolerance": settings["relative_tolerance"],
            "output_interval": settings["output_interval"], "path": ctx.runner.last_path,
            "path_description": ctx.runner.describe_last_path(),
            "log_scaled": [n for n, d in spec.design.items() if d.log],
            "nominal_design": dict(ctx.nominal), "nominal_cost": m0["J"],
            "nominal_metrics": {k: v for k, v in m0.items() if k != "J"}, "wall_s": wall}
    if spec.metrics.variability is not None:
        meta["variation"] = {p: list(v) for p, v in
                             ctx.problems.variations(spec.metrics.variability).items()}
    return meta

