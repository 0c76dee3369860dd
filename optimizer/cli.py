"""codesign: the command line of the optimiser layer.

Subcommands:
  simulate   generate a model's FMU (or take an .fmu), simulate it with fmpy,
             print a summary, write trajectories (CSV), a summary (JSON) and
             a plot (PNG)
  study      run a co-design study declared in a TOML file (the shipped
             double-slider and loader ones, or your own): P-opt, V-opt, S-opt,
             T-opt with sampling, Pareto fronts; write results.json, CSV and PNG
  check      compare an FMU's sensitivity outputs with finite differences
  animate    play a mechanism's motion (an FMU's designs, or a study's) in a
             self-contained HTML page, or render it as a GIF or MP4
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from .errors import OptimizerError, StudyFileError
from .objectives import split_sens
from .runner import PATHS
from .simulate_plots import MAX_PANELS, chosen_panels, default_panels, trajectories_figure

__all__ = ["main", "resolve_study", "shipped_studies", "version"]

EPILOG = textwrap.dedent("""\
    examples:
      codesign simulate double_slider --variant lagrange-pd --output-dir results/sim
      codesign simulate results/sim/fmu/double_slider_lagrange_pd.fmu --set L=1.2 --set Kp=200
      codesign study double-slider --output-dir results/double-slider
      codesign study my_study.toml --output-dir results/mine
      codesign animate results/double-slider --output results/double-slider/motion.gif
    """)

ANIMATE_EPILOG = textwrap.dedent("""\
    SOURCE is an .fmu with a visual description (every FMU generate-fmu builds
    from a model with geometry) or a study's output folder (results.json and
    its trajectories_<stage>.csv).

    From an FMU, each --design is one parameter set, simulated and overlaid in
    its own colour (none: the FMU's start values); --set applies to every
    design.  From a study folder, the designs are its stages' (P-opt to
    T-opt, the T-opt box's corners as the tolerance envelope); --design names
    the stages to show.

    The page plays the motion (play/pause, a time slider, the speed) with a
    legend; it needs no network.  A .gif (Pillow) or .mp4 (ffmpeg) renders the
    same frames through matplotlib.

    examples:
      codesign animate double_slider_lagrange_pd.fmu --design L=0.8 --design L=1.2,Kp=300
      codesign animate results/double-slider --output motion.html
      codesign animate results/loader --design popt --design topt --output loader.gif
    """)

STUDY_EPILOG = textwrap.dedent("""\
    A study file declares the FMU (an .fmu, or a model file to generate it
    from), the design variables, the cost, optional screens and constraints,
    and the stages in order:
      popt      minimise the cost over the design variables
      vopt      minimise the peak variability of an integrand (eq. 4.2-4.5),
                cost <= (1 + margin) x the reference stage's cost
      sopt      minimise the peak |d(output)/d(parameter)| of the signals,
                cost <= (1 + margin) x the reference stage's cost
      topt      the widest box of tolerances around a design with the cost
                within `change` (0.2 %) of nominal, checked by sampling
      sampling  the cost at samples of a box around a design
      pareto    a front: cost margin against peak sensitivity, peak variability
                or tolerance band, one point per margin
    Gradients come from the FMU's d(v)/d(p) outputs where it has them, else
    from central finite differences (any FMI 2.0 FMU); responses built from
    sensitivities are differentiated by finite differences of those outputs.
    Every key: codesign study --reference; the user guide shows a complete
    study file.

    The study is checked against its FMU before anything runs (every
    problem listed at once; --check does only that).

    Writes DIR/results.json (one entry per stage, rewritten after each
    stage: --resume continues an interrupted study), trajectories_<stage>.csv,
    one PNG per design, comparison.png, tables.txt, and per pareto stage
    <stage>.csv and <stage>.png.

    Shipped studies (codesign study --list):
      double-slider  thesis chapter 5: P-opt, V-opt, S-opt, T-opt, Pareto
      four-bar       a crank-rocker's revolution: P-opt, S-opt, T-opt, Pareto
      loader         thesis chapter 6: P-opt, P-opt int, S-opt int, T-opt, Pareto

    examples:
      codesign study double-slider --output-dir results/double-slider
      codesign study loader --output-dir results/loader --resume
      codesign study studies/loader.toml --override stage.pareto.margins=[0.0,0.05]
      codesign study my_study.toml --check
      codesign study double-slider --method trust-constr --quiet --output-dir out
      codesign study double-slider --scheduler tcp://127.0.0.1:8786 --output-dir out
    """)


def version():
    """The installed package's version.

    Returns
    -------
    str
        The version of the installed distribution codesign-fmi, or
        "(not installed)" when run from a source tree that is not installed.
    """
    from importlib.metadata import PackageNotFoundError, version as installed
    try:
        return installed("codesign-fmi")
    except PackageNotFoundError:
        return "(not installed)"


def _parse_assignments(items):
    values = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: expected NAME=VALUE")
        try:
            values[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--set {item!r}: {value!r} is not a number") from None
    return values


def animate_command(args):
    """Run ``codesign animate``: an FMU's designs or a study's, as a page, a GIF or an MP4.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    int
        The exit status, 0.

    Raises
    ------
    codesign.optimizer.animate.AnimationError
        If the source cannot be animated (no visual description, not a study folder, an
        unknown stage or parameter, an empty parameter set), naming it.
    FileNotFoundError
        If the source does not exist.
    """
    from .animate import (AnimationError, parse_design, scene_from_fmu, scene_from_results,
                          write_animation)
    source = Path(args.source)
    if not source.exists():
        raise FileNotFoundError(f"SOURCE {source} does not exist (an .fmu or a study's output "
                                f"folder)")
    t0 = time.perf_counter()
    if source.is_dir():
        if args.set:
            raise AnimationError(f"--set {args.set[0]!r}: a study folder's designs are its "
                                 f"stages'; --set is for an .fmu")
        stages = []
        for d in args.design or []:
            if "=" in d or not d.strip():
                raise AnimationError(f"--design {d!r}: for a study folder, name a stage "
                                     f"(NAME=VALUE sets are for an .fmu)")
            stages.append(d.strip())
        scene = scene_from_results(source, stages or None)
        output = Path(args.output) if args.output else source / "animation.html"
    else:
        if source.suffix.lower() != ".fmu":
            raise AnimationError(f"SOURCE {source}: not an .fmu nor a study's output folder")
        common = {}
        for item in args.set or []:
            common.update(parse_design(item, "--set"))
        designs = [parse_design(d) for d in args.design or []]
        _check_tolerance(args.tolerance)
        for what, value in (("--stop-time", args.stop_time),
                            ("--output-interval", args.output_interval)):
            if value is not None and not value > 0:
                raise AnimationError(f"{what} {value:g}: must be positive (seconds)")
        scene = scene_from_fmu(source, designs, common=common, stop_time=args.stop_time,
                               output_interval=args.output_interval,
                               relative_tolerance=args.tolerance, path=args.path)
        output = Path(args.output) if args.output else Path(f"{source.stem}_motion.html")
    written = write_animation(scene, output, fps=args.fps)
    size = written.stat().st_size
    print(f"wrote {written} ({size / 1e6:.2f} MB): {len(scene.designs)} design(s) "
          f"({', '.join(d.label for d in scene.designs)}), 0 .. {scene.duration():g} s"
          + (", with the tolerance envelope" if scene.envelope else "")
          + (", the declared initial pose as a ghost" if scene.ghost else "")
          + f", in {time.perf_counter() - t0:.1f} s")
    return 0


def _check_tolerance(value):
    """Check ``--tolerance`` (None: the FMU's own)."""
    from .runner import check_relative_tolerance
    if value is not None:
        check_relative_tolerance(value, "--tolerance")


def check_command(args):
    """Run ``codesign check``: an FMU's sensitivity outputs against finite differences.

    The tolerance and the step default to the ones the threshold needs
    (`codesign.optimizer.check.reference_tolerance`, `finite_difference_step`); both
    are printed.  A failed check prints what to try
    (`codesign.optimizer.check.format_advice`).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    int
        The exit status: 0 if every check is within the threshold, else 1.

    Raises
    ------
    ValueError
        If the threshold or the step is not positive, the tolerance is not a
        relative tolerance, or a ``--set`` is malformed.
    """
    from .check import (check_sensitivities, finite_difference_step, format_advice,
                        format_report, outputs_at_steps, passes, reference_tolerance)
    from .runner import FMURunner, check_relative_tolerance
    if not args.threshold > 0:
        raise ValueError(f"--threshold must be positive, got {args.threshold}")
    if args.step is not None and not args.step > 0:
        raise ValueError(f"--step must be positive, got {args.step}")
    check_relative_tolerance(args.tolerance, "--tolerance")
    rtol = args.tolerance if args.tolerance is not None else reference_tolerance(args.threshold)
    values = _parse_assignments(args.set)
    with FMURunner(args.fmu, path=args.path) as runner:
        at_steps = outputs_at_steps(runner)
        step = args.step if args.step is not None else finite_difference_step(rtol, at_steps)
        names = args.parameters.split(",") if args.parameters else None
        reports = check_sensitivities(runner, values, names=names, step=step,
                                      relative_tolerance=rtol)
        used = runner.describe_last_path()
    why_rtol = ("--tolerance" if args.tolerance is not None
                else f"threshold x 1e-3; --tolerance to change")
    why_step = ("--step" if args.step is not None
                else "balances truncation and noise at that tolerance, outputs "
                     f"{'at the solver steps' if at_steps else 'interpolated'}; --step to change")
    print(f"{Path(args.fmu).name}: every d(v)/d(p) output against central differences "
          f"(Richardson) of the FMU, {used}")
    print(f"simulations at rtol {rtol:g} ({why_rtol}); relative step {step:.3g} ({why_step})")
    print(format_report(reports, args.threshold))
    ok = passes(reports, args.threshold)
    print(f"{'all within' if ok else 'NOT all within'} the threshold {args.threshold:g}")
    if not ok:
        print(format_advice(reports, args.threshold, relative_tolerance=rtol,
                            step_given=args.step is not None, outputs_at_steps=at_steps))
    return 0 if ok else 1


def simulate_command(args):
    """Run ``codesign simulate``: generate (or take) an FMU, simulate it, write the results.

    Writes ``trajectories.csv``, ``summary.json`` and (unless ``--no-plot``)
    ``trajectories.png`` into the output folder, the generated FMU into its
    ``fmu`` subfolder, and prints a summary.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    int
        The exit status, 0.

    Raises
    ------
    ValueError
        If the tolerance or a ``--set`` is malformed, or a ``--plot`` pattern
        matches no variable (`codesign.optimizer.simulate_plots.PlotSelectionError`).
    FileNotFoundError
        If an .fmu given does not exist.
    codesign.optimizer.runner.SimulationError
        If the simulation fails.
    """
    from codesign.generator.build import generate_fmu
    from codesign.generator.loading import load_model
    from .runner import FMURunner, check_relative_tolerance

    check_relative_tolerance(args.tolerance, "--tolerance")
    if args.plot and args.no_plot:
        raise ValueError("--plot and --no-plot exclude each other: --plot chooses the "
                         "panels of the PNG that --no-plot skips")
    out = Path(args.output_dir)
    t0 = time.perf_counter()
    if str(args.model).endswith(".fmu"):
        fmu_path = Path(args.model)
        if not fmu_path.is_file():
            raise FileNotFoundError(f"FMU {fmu_path} " + ("is a folder, not an FMU file (an "
                                    ".fmu is one zip archive)" if fmu_path.is_dir()
                                    else "does not exist"))
        gen_s = 0.0
    else:
        model = load_model(args.model, args.variant)
        built = generate_fmu(model, sensitivities=args.sensitivities,
                             output_dir=out / "fmu")
        fmu_path = built.path
        gen_s = time.perf_counter() - t0
        print(f"generated {fmu_path} ({built.n_states} states, {built.n_outputs} outputs) "
              f"in {gen_s:.2f} s")
    with FMURunner(fmu_path, path=args.path) as runner:
        md = runner.model_description
        # checked before the run, so that a mistyped name costs no simulation
        panels, left_out = ((chosen_panels(md, args.plot, fmu=fmu_path.name), []) if args.plot
                            else default_panels(md))
        names = [v.name for v in md.modelVariables if v.causality in ("output", "input")]
        names += [n for p in panels for n in p.signals if n not in names]
        t1 = time.perf_counter()
        res = runner.simulate(_parse_assignments(args.set), outputs=names,
                              relative_tolerance=args.tolerance)
        sim_s = time.perf_counter() - t1
        design = {n: float(v.start) for n, v in runner.design_variables.items()}
        used = runner.describe_last_path()
        runner_units = {n: v.unit for n, v in runner.variables.items()}
    _make_output_dir(out)
    _write_csv(out / "trajectories.csv", res)
    final = {n: float(res[n][-1]) for n in res.dtype.names if n != "time"}
    summary = {"fmu": str(fmu_path), "generation_s": gen_s, "simulation_s": sim_s,
               "design": design, "set": _parse_assignments(args.set),
               "path": used, "final_values": final}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"simulated 0 .. {res['time'][-1]:g} s ({used}) in {sim_s * 1e3:.1f} ms, "
          f"{len(res)} output points")
    # the figure's signals (costs, declared outputs, inputs, coordinates; or --plot's), so
    # that the table and the plot follow one rule (simulate_plots.default_panels)
    shown = [n for p in panels if not p.normalised for n in p.signals][:SHOWN]
    width = max((len(n) for n in shown), default=8)
    for n in shown:
        print(f"  {n:{width}s} at end: {final[n]: .6g}")
    more = sum(1 for n in final if n not in shown and split_sens(n)[0] is None)
    n_sens = sum(1 for n in final if split_sens(n)[0] is not None)
    print(f"  ({f'{more} more signals and ' if more > 0 else ''}{n_sens} sensitivity outputs "
          f"d(v)/d(p) in trajectories.csv and summary.json)")
    if not args.no_plot:
        png = _plot(res, runner_units, panels, out / "trajectories.png", fmu_path.stem)
        if left_out:
            print(f"  the plot leaves out {len(left_out)} signals ({', '.join(left_out[:4])}"
                  f"{', ...' if len(left_out) > 4 else ''}): --plot NAME ... chooses the panels")
        print(f"wrote {out / 'trajectories.csv'}, {out / 'summary.json'}, {png}")
    return 0


SHOWN = 12            # signals whose end values codesign simulate prints


def _make_output_dir(out):
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--output-dir {out} is an existing file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"--output-dir {out}: cannot create the folder: "
                      f"{exc.strerror or exc}") from None


def _remove_empty_folders(folder, keep):
    """Remove `folder` and its empty parents if it is empty, up to `keep`
    (folders that existed before the command)."""
    folder = Path(folder)
    while folder not in keep and folder.is_dir():
        try:
            folder.rmdir()
        except OSError:
            return
        folder = folder.parent


def _write_csv(path, res):
    names = list(res.dtype.names)
    data = np.column_stack([res[n] for n in names])
    header = ",".join(f'"{n}"' if "," in n else n for n in names)
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.12g")


def _plot(res, units, panels, path, title):
    """Draw `trajectories_figure` into `path` (a PNG) and close it; returns the path."""
    fig = trajectories_figure(res, units, panels, title)     # selects the Agg backend
    import matplotlib.pyplot as plt
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def shipped_studies():
    """The study files shipped in the package ``studies``.

    Returns
    -------
    dict
        {short name: path}, e.g. {"double-slider": .../studies/double_slider.toml}.
    """
    import codesign.studies
    folder = Path(codesign.studies.__file__).parent
    return {p.stem.replace("_", "-"): p for p in sorted(folder.glob("*.toml"))}


def resolve_study(name):
    """The study file a command line names.

    Parameters
    ----------
    name : str
        An existing .toml path, or a shipped study's short name
        ("double-slider" and "double_slider" both work).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    codesign.optimizer.errors.StudyFileError
        If a .toml path does not exist, or the name is no shipped study.

    Examples
    --------
    >>> resolve_study("double_slider").name
    'double_slider.toml'
    """
    path = Path(name)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise StudyFileError(f"study file {path} " + ("is a folder, not a file"
                                                           if path.is_dir() else "does not exist"))
        return path
    shipped = shipped_studies()
    key = name.replace("_", "-")
    if key in shipped:
        return shipped[key]
    raise StudyFileError(f"unknown study {name!r}: give a study file (.toml) or a shipped "
                         f"study: {', '.join(shipped)}")


def _study_overrides(args, spec_path):
    """The study options given on the command line, as --override items."""
    items = list(args.override or [])
    if args.variant:
        items.append(f"model.variant={json.dumps(args.variant)}")
    if args.method:
        items.append(f"optimizer.method={json.dumps(args.method)}")
    if args.tolerance is not None:
        items.append(f"simulation.relative_tolerance={args.tolerance!r}")
    if args.path is not None:
        items.append(f"simulation.path={json.dumps(args.path)}")
    if args.samples is not None:
        from .study.spec import load_study
        for stage in load_study(spec_path).stages:
            if stage.type in ("topt", "sampling"):
                items.append(f"stage.{stage.name}.sampling.samples={args.samples}")
    return items


def study_command(args):
    """Run ``codesign study``: a study file's stages, or ``--list`` or ``--reference``.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    int
        The exit status: 0 when every stage and Pareto point converged, 1 when
        the study finished with some that did not (named on stderr).

    Raises
    ------
    codesign.optimizer.errors.OptimizerError
        If the study file is malformed or a stage fails.
    ValueError
        If an option is out of range.
    FileNotFoundError
        If the ``--fmu`` given does not exist.
    """
    from .study import load_study, run_study
    from .study.spec import MAX_SAMPLES, MIN_SAMPLES, format_reference, stage_keys_reference
    if args.reference:
        print(_format_reference(format_reference(), stage_keys_reference()))
        return 0
    if args.list:
        for name, path in shipped_studies().items():
            print(f"{name:16s} {path}")
        return 0
    if args.name is None:
        raise StudyFileError("give a study file (.toml) or a shipped study name "
                             f"({', '.join(shipped_studies())}); see codesign study --help")
    if args.samples is not None and not MIN_SAMPLES <= args.samples <= MAX_SAMPLES:
        # the limits of a study file's `samples` (spec.py), which --samples overrides
        raise ValueError(f"--samples must be at least {MIN_SAMPLES} (both band ends) and at "
                         f"most {MAX_SAMPLES} (each a simulation), got {args.samples}")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    if args.max_iterations is not None and args.max_iterations < 1:
        raise ValueError(f"--max-iterations must be at least 1, got {args.max_iterations}")
    if args.fmu and not Path(args.fmu).is_file():
        raise FileNotFoundError(f"--fmu {args.fmu} " + ("is a folder, not an FMU file (an .fmu "
                                "is one zip archive)" if Path(args.fmu).is_dir()
                                else "does not exist"))
    path = resolve_study(args.name)
    spec = load_study(path, overrides=_study_overrides(args, path))
    out = Path(args.output_dir or Path("results") / spec.study.name)
    quiet = args.quiet

    def log(msg):
        if not quiet:
            print(msg, flush=True)

    if args.check:
        # a dry run: the checks every run makes first, and nothing else
        from .study.preflight import check_study
        report = check_study(spec, fmu=args.fmu, log=log)
        how = ("planned from the model file, not generated" if report.planned
               else "read from its modelDescription.xml")
        log(f"{path}: {len(spec.stages)} stage(s) checked against {report.fmu} ({how}) in "
            f"{report.wall_s:.2f} s: no problems")
        return 0

    def progress(stage, it):
        log(f"  {stage:8s} iter {it.iteration:3d}  objective {it.objective: .6e}  "
            f"violation {it.violation:.1e}  sims {it.simulations:4d}  {it.elapsed_s:6.2f} s"
            + (f"  {it.note}" if it.note else ""))

    log(f"study {spec.study.name}: {path}" + (f" ({spec.study.title})" if spec.study.title
                                               else ""))
    results, wall, files, tables = run_study(
        spec, out, fmu=args.fmu, resume=args.resume, log=log,
        progress=None if quiet else progress, max_iterations=args.max_iterations,
        workers=args.workers, scheduler=args.scheduler)
    log("")
    log(tables)
    log(f"\nstudy wall time {wall:.1f} s; wrote {out / 'results.json'}, tables.txt, report.html, "
        f"{sum(1 for f in files if f.suffix == '.csv')} CSV and "
        f"{sum(1 for f in files if f.suffix == '.png')} PNG files")
    unconverged = not_converged(results)
    if unconverged:
        print(f"codesign: {len(unconverged)} result(s) did not converge: "
              + "; ".join(unconverged) + f" (see {out / 'results.json'})", file=sys.stderr)
        return 1
    return 0


def not_converged(results):
    """The results of a study whose status is not "converged", in words.

    Parameters
    ----------
    results : dict
        {stage name: results.json entry}.

    Returns
    -------
    list of str
        E.g. ``["topt: stalled", "pareto margin 1 %: infeasible"]``; sampling
        stages (no solve) have no status.
    """
    out = []
    for name, e in results.items():
        if "points" in e and "front" in e:
            out += [f"{name} margin {100 * p['margin']:g} %: {p['status']}"
                    for p in e["points"] if p.get("status") != "converged"]
        elif e.get("status", "converged") != "converged":
            out.append(f"{name}: {e['status']}")
    return out


def _format_reference(rows, stage_keys):
    lines = []
    table = None
    for title, key, kind, default, doc in rows:
        if title != table:
            lines.append(f"\n{title}")
            table = title
        d = "" if default is None else f" (default {default!r})" if default != "required" \
            else " (required)"
        lines.append(f"  {key:20s} {kind}{d}")
        lines.append(textwrap.fill(doc, width=88, initial_indent=" " * 6,
                                   subsequent_indent=" " * 6))
    lines.append("\nkeys of each [[stage]] type:")
    for t, keys in stage_keys.items():
        lines.append(textwrap.fill(", ".join(keys), width=88, initial_indent=f"  {t:9s}",
                                   subsequent_indent=" " * 11))
    return "\n".join(lines).lstrip("\n")


def main(argv=None):
    """The ``codesign`` command: parse the arguments and run the subcommand.

    Errors of the user's input, of the FMU or of a simulation are printed as
    one line ``codesign: error: ...`` on stderr (set ``CODESIGN_TRACEBACK`` to
    see the traceback instead); a failed run removes the empty folders it
    created.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status: 0 on success, 1 for a failed check, a study with
        results that did not converge, or no command, 2 for an error.

    Examples
    --------
    >>> main(["study", "--list"])
    double-slider    .../studies/double_slider.toml
    ...
    0
    """
    parser = argparse.ArgumentParser(
        prog="codesign", description="Control-structure co-design on FMUs with "
        "exact sensitivities.", epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"codesign {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sim = sub.add_parser("simulate", help="generate (or load) an FMU, simulate it, "
                         "write CSV/JSON/PNG", epilog=EPILOG,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    sim.add_argument("model", help="model file or shipped model name (double_slider), "
                                   "or an existing .fmu")
    sim.add_argument("--variant", help="model variant (generate-fmu MODEL --list-variants)")
    sim.add_argument("--sensitivities", default="all", help="all, none or P1,P2,...")
    sim.add_argument("--set", action="append", metavar="NAME=VALUE",
                     help="parameter value for this run (repeatable)")
    sim.add_argument("--tolerance", type=float, default=None,
                     help="relative tolerance of the solver (default: the FMU's)")
    sim.add_argument("--path", choices=PATHS, default="auto",
                     help="how to simulate: auto (default: the FMU's embedded solvers, "
                          "Model Exchange if they fail), cs-dopri, cs-rosenbrock, cs-dop853 "
                          "(order 8, for tight tolerances), cs-adams (variable order, the "
                          "fewest evaluations on small non-stiff models), cs (any FMU's "
                          "own), or me "
                          "(fmpy's CVode)")
    sim.add_argument("--output-dir", default="results", metavar="DIR")
    sim.add_argument("--plot", nargs="+", metavar="NAME",
                     help="the panels of trajectories.png, one per variable: names or glob "
                          "patterns of outputs, inputs or local variables, e.g. --plot theta "
                          "u 'd(J)/d(*)' 'lambda_*' (at most %d panels). Default: the cost "
                          "integrals, the outputs the model declares, the inputs, then the "
                          "coordinates (not velocities or sensitivity states), and one "
                          "panel of the first cost's sensitivities, at most %d panels; the "
                          "multibody diagnostics (constraint_norm, constraint_velocity_norm, "
                          "lambda_*) only when named" % (MAX_PANELS, MAX_PANELS))
    sim.add_argument("--no-plot", action="store_true", help="skip the PNG")
    st = sub.add_parser("study", help="run a declared co-design study (a .toml study file "
                        "or a shipped one: double-slider, four-bar, loader)",
                        description="Run a co-design study declared in a TOML study file: "
                        "its stages (P-opt, V-opt, S-opt, T-opt with sampling, sampling, "
                        "Pareto front) in order, writing DIR/results.json after each stage, "
                        "then trajectory CSVs, PNG figures and tables.",
                        epilog=STUDY_EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    st.add_argument("name", metavar="STUDY", nargs="?",
                    help="a study file (.toml) or a shipped study: double-slider, four-bar, "
                         "loader")
    st.add_argument("--output-dir", default=None, metavar="DIR",
                    help="where results.json, CSV and PNG files go (default: "
                         "results/<study name>)")
    st.add_argument("--resume", action="store_true",
                    help="keep the stages already in DIR/results.json and run the rest: "
                         "only stages of the same study file (after --override), FMU, "
                         "Python files it names and --max-iterations, unedited since "
                         "written (each entry's digest); the log says why any is not kept")
    st.add_argument("--override", action="append", metavar="KEY=VALUE",
                    help="change one key of the study file for this run (repeatable), e.g. "
                         "stage.topt.samples=8 or simulation.relative_tolerance=1e-9; "
                         "VALUE is a TOML value")
    st.add_argument("--fmu", help="use this .fmu instead of the study file's model")
    st.add_argument("--variant", default=None, help="the model variant to generate "
                    "(default: the study file's)")
    st.add_argument("--method", default=None, choices=["SLSQP", "trust-constr", "IPOPT"],
                    help="solver of every stage: SLSQP or trust-constr (scipy), IPOPT "
                         "(cyipopt; the extra codesign-fmi[ipopt]); default: the study "
                         "file's, else SLSQP")
    st.add_argument("--samples", type=int, default=None,
                    help="samples of every topt and sampling stage (default: the study "
                         "file's, else 32)")
    st.add_argument("--workers", type=int, default=None,
                    help="processes of the local pool for sampling, Pareto points and "
                         "finite differences (default: the study file's, else all cores)")
    st.add_argument("--scheduler", metavar="ADDRESS",
                    help="a Dask scheduler address (tcp://host:port) instead of the local pool")
    st.add_argument("--tolerance", type=float, default=None,
                    help="relative tolerance of the simulations (default: the study file's)")
    st.add_argument("--path", choices=PATHS, default=None,
                    help="how the FMU is simulated: auto (the FMU's embedded Dormand-Prince, "
                         "on a step failure its Rosenbrock method, then Model Exchange), "
                         "cs-dopri, cs-rosenbrock, cs-dop853 (order 8, for tight tolerances), "
                         "cs-adams (variable order, small non-stiff models), "
                         "cs (any FMU's own Co-Simulation), me "
                         "(fmpy's CVode); default: the study file's")
    st.add_argument("--max-iterations", type=int, default=None, metavar="N",
                    help="at most N iterations per solve (default: the study file's; fewer "
                         "for a quick run)")
    st.add_argument("--quiet", action="store_true", help="print nothing but errors")
    st.add_argument("--check", action="store_true",
                    help="check the study against its FMU and exit: names, bounds, outputs "
                         "and the sensitivity outputs every stage needs, all problems listed "
                         "(an FMU a model file would generate is planned from the model, not "
                         "generated; nothing is simulated)")
    st.add_argument("--list", action="store_true", help="list the shipped studies and exit")
    st.add_argument("--reference", action="store_true",
                    help="print every key of the study-file format and exit")
    ck = sub.add_parser("check", help="check an FMU's sensitivity outputs against finite "
                        "differences of the FMU itself",
                        description="Compare every d(v)/d(p) output of an FMU with central "
                        "finite differences of the FMU itself (Richardson-extrapolated, "
                        "step STEP x max(|p|, nominal(p)) per design variable), over the "
                        "whole trajectory, relative to each signal's size.  The simulations' "
                        "tolerance follows from the threshold (threshold x 1e-3, within "
                        "[1e-13, 1e-6]) and the step from the tolerance (the balance of "
                        "truncation and noise); both are printed.  Output points within one "
                        "output interval of a non-smooth time the FMU declares (the end of a "
                        "reference move) are skipped and counted.  Prints the worst "
                        "difference per design variable and where it occurs; exits 1, with "
                        "what to try, if one is above the threshold.",
                        epilog="examples:\n  codesign check results/sim/fmu/cart_pole.fmu "
                        "--set l=0.5\n  codesign check four_bar_pd.fmu --parameters Kd "
                        "--tolerance 1e-11\n",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ck.add_argument("fmu", metavar="FMU", help="an .fmu with sensitivity outputs")
    ck.add_argument("--set", action="append", metavar="NAME=VALUE",
                    help="parameter value of the checked design (repeatable; default: the "
                         "FMU's start values)")
    ck.add_argument("--parameters", metavar="P1,P2,...",
                    help="check only these design variables (default: every one with "
                         "sensitivity outputs)")
    ck.add_argument("--threshold", type=float, default=1e-5,
                    help="largest relative difference allowed (default: 1e-5)")
    ck.add_argument("--step", type=float, default=None,
                    help="relative finite-difference step (default: (2 B rtol)^(1/5) / 8, "
                         "B = 1e-3 when the outputs are the embedded solver's steps, else 1; "
                         "9.1e-4 at the default tolerance)")
    ck.add_argument("--tolerance", type=float, default=None,
                    help="relative tolerance of the simulations (default: threshold x 1e-3 "
                         "within [1e-13, 1e-6], 1e-8 at the default threshold)")
    ck.add_argument("--path", choices=PATHS, default="auto",
                    help="how to simulate (default: auto)")
    an = sub.add_parser("animate", help="play a mechanism's motion (an FMU's designs or a "
                        "study's) in a self-contained HTML page, or as a GIF or MP4",
                        description="Animate a mechanism from its FMU's visual description: "
                        "one or more designs overlaid, played in an HTML page with no network "
                        "access, or rendered as a GIF or MP4.", epilog=ANIMATE_EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    an.add_argument("source", metavar="SOURCE", help="an .fmu, or a study's output folder")
    an.add_argument("--design", action="append", metavar="SPEC",
                    help="an .fmu: one design as NAME=VALUE[,NAME=VALUE...] (repeatable, one "
                         "colour each); a study folder: a stage to show (repeatable)")
    an.add_argument("--set", action="append", metavar="NAME=VALUE",
                    help="a parameter value for every design of an .fmu (repeatable)")
    an.add_argument("--output", metavar="FILE",
                    help="FILE.html (default: <fmu>_motion.html, or DIR/animation.html for a "
                         "study), FILE.gif or FILE.mp4")
    an.add_argument("--stop-time", type=float, default=None, metavar="T",
                    help="end of the simulations of an .fmu (default: the FMU's)")
    an.add_argument("--output-interval", type=float, default=None, metavar="DT",
                    help="time between the frames' data (default: the end time / 400)")
    an.add_argument("--tolerance", type=float, default=None,
                    help="relative tolerance of the simulations (default: the FMU's)")
    an.add_argument("--path", choices=PATHS, default="auto", help="how to simulate "
                    "(default: auto)")
    an.add_argument("--fps", type=float, default=25,
                    help="frames per second of a GIF or MP4 (default 25)")
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 1

    from codesign.generator.errors import GeneratorError
    from .runner import FMUFileError, SimulationError
    out = Path(getattr(args, "output_dir", None) or ".")
    existed = {p for p in [out, *out.parents] if p.exists()}
    try:
        if args.command == "study":
            return study_command(args)
        if args.command == "check":
            return check_command(args)
        if args.command == "animate":
            return animate_command(args)
        return simulate_command(args)
    except BrokenPipeError:             # the reader went away (| head): not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (GeneratorError, SimulationError, OptimizerError, FMUFileError, ValueError, KeyError,
            FileNotFoundError, OSError) as exc:
        if os.environ.get("CODESIGN_TRACEBACK"):      # for developers: the whole story
            raise
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"codesign: error: {msg}", file=sys.stderr)
        _remove_empty_folders(out / "fmu", existed)   # a failed run leaves no empty folder
        _remove_empty_folders(out, existed)
        return 2


if __name__ == "__main__":
    sys.exit(main())
