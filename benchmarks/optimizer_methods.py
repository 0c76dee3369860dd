"""Optimisation methods side by side: the shipped studies and the tutorial run
once per method (SLSQP and IPOPT by default), each into its own folder, as
`codesign study FILE --method METHOD` runs them.

Per study, method and stage: the status the project gives the solve
(optimizer/termination.py: converged, infeasible, iteration limit, stalled;
a Pareto stage's is its worst point's), the iterations, the simulations, the
wall time and the cost; per point of a Pareto front its margin, status,
iterations and simulations, and the count of points per status; per study
the wall time of the run (FMU generation, report and figures included) and
of its stages, the simulations and iterations of its stages, and whether
every stage and every point converged.  Stages without a solve (sampling)
have no status and do not count against a study.  At the end, the methods
that converged on every stage and point of every study run, and the default
method of a study file ([optimizer] method).

The studies, by name (or give a study file's path):

  double-slider  studies/double_slider.toml   (thesis chapter 5)
  loader         studies/loader.toml          (thesis chapter 6)
  cart-pole      examples/cart_pole/cart_pole.toml  (the tutorial)
  four-bar       studies/four_bar.toml        (skipped with a note when absent)

    python benchmarks/optimizer_methods.py [--quick] [--methods SLSQP,IPOPT]
        [--studies double-slider,loader] [--override KEY=VALUE ...]
        [--max-iterations N] [--workers N] [--output-dir DIR] [--record]

Each run writes into OUTPUT/<study>/<method>/ what the command line writes
(results.json, tables, figures) and generates its FMUs there, so each run's
wall time includes one generation; its stages' wall times do not.  Every
stage runs with the method: [optimizer] method is set as `--method` sets it,
and so is the method of a stage that declares its own.

--quick runs the tutorial only, with at most 5 iterations per solve, the
first two margins of each Pareto front, 4 samples per sampling and no T-opt
refinement: its statuses are mostly "iteration limit"; it checks the
benchmark, not the methods.  --record writes the tables, and how the run was
made, to benchmarks/results/optimizer_methods.md (and .json).
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import ROOT, run_metadata, save_results  # noqa: E402

from codesign.generator.errors import GeneratorError  # noqa: E402
from codesign.optimizer.errors import OptimizerError  # noqa: E402
from codesign.optimizer.runner import FMUFileError, SimulationError  # noqa: E402
from codesign.optimizer.study import load_study, run_study  # noqa: E402
from codesign.optimizer.study.spec import METHODS, OptimizerSpec, SamplingSpec  # noqa: E402

STUDIES = {"double-slider": ROOT / "studies" / "double_slider.toml",
           "loader": ROOT / "studies" / "loader.toml",
           "cart-pole": ROOT / "examples" / "cart_pole" / "cart_pole.toml",
           "four-bar": ROOT / "studies" / "four_bar.toml"}
OPTIONAL = ("four-bar",)              # in the default list only where its file exists
QUICK_STUDIES = ["cart-pole"]
DEFAULT_METHODS = ["SLSQP", "IPOPT"]
QUICK_MAX_ITERATIONS = 5
QUICK_MARGINS = 2                     # the first margins of each front, in --quick
QUICK_SAMPLES = 4
# what ends a run of a study without ending the benchmark (codesign study reports the same)
RUN_ERRORS = (OptimizerError, GeneratorError, SimulationError, FMUFileError)
# what a stage or point may end with (termination.STATUSES, a front's point's, a run's)
STATUSES = ("converged", "infeasible", "iteration limit", "stalled", "dominated", "failed")


def log(msg):
    print(msg, file=sys.stderr, flush=True)


# ---- what to run ---------------------------------------------------------------------------
def quick_overrides(path):
    """The overrides that make a study a smoke run: the first margins of every
    Pareto front, a few samples wherever a stage samples, no refinement rounds."""
    spec = load_study(path)
    items = []
    for stage in spec.stages:
        if stage.type == "pareto" and len(stage.margins) > QUICK_MARGINS:
            margins = ", ".join(repr(m) for m in sorted(stage.margins)[:QUICK_MARGINS])
            items.append(f"stage.{stage.name}.margins=[{margins}]")
        sampling = stage.sampling or (SamplingSpec() if stage.type in ("topt", "sampling")
                                      else None)
        if sampling is not None and sampling.samples > QUICK_SAMPLES:
            items.append(f"stage.{stage.name}.sampling.samples={QUICK_SAMPLES}")
        if stage.type == "topt" and stage.refine_rounds:
            items.append(f"stage.{stage.name}.refine_rounds=0")
    return items


def method_overrides(path, method):
    """The overrides that run every stage of a study with `method`: [optimizer]
    method, as `codesign study --method` sets it, and the method of each stage
    that declares its own (which --method leaves alone)."""
    spec = load_study(path)
    return [f'optimizer.method="{method}"'] + [
        f'stage.{s.name}.method="{method}"' for s in spec.stages if s.method is not None]


def choose_studies(parser, text, quick):
    """[(name, path)] from --studies (names or study files), or the defaults;
    and the notes on the studies left out."""
    notes = []
    if text is None:
        names = QUICK_STUDIES if quick else list(STUDIES)
        chosen = []
        for name in names:
            if name in OPTIONAL and not STUDIES[name].is_file():
                notes.append(f"{name}: skipped, {STUDIES[name].relative_to(ROOT)} does not "
                             f"exist in this checkout")
                continue
            chosen.append((name, STUDIES[name]))
        return chosen, notes
    chosen = []
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        if item in STUDIES:
            path = STUDIES[item]
            if not path.is_file():
                parser.error(f"--studies: {item!r}: {path.relative_to(ROOT)} does not exist in "
                             f"this checkout")
            chosen.append((item, path))
        elif item.endswith(".toml") and Path(item).is_file():
            chosen.append((Path(item).stem.replace("_", "-"), Path(item).resolve()))
        else:
            parser.error(f"--studies: {item!r} is neither a study ({', '.join(STUDIES)}) nor an "
                         f"existing .toml file")
    if not chosen:
        parser.error("--studies: name at least one study")
    return chosen, notes


def choose_methods(parser, text):
    """The methods of --methods, checked (IPOPT needs cyipopt)."""
    methods = [m.strip() for m in (text or ",".join(DEFAULT_METHODS)).split(",") if m.strip()]
    for m in methods:
        if m not in METHODS:
            parser.error(f"--methods: {m!r} is not one of {', '.join(METHODS)}")
    if len(set(methods)) != len(methods) or not methods:
        parser.error(f"--methods {text!r}: name each method once, e.g. SLSQP,IPOPT")
    if "IPOPT" in methods:
        from codesign.optimizer import ipopt_driver
        if not ipopt_driver.available():
            parser.error(f"--methods: {ipopt_driver.INSTALL_HINT}")
    return methods


# ---- one run's numbers -----------------------------------------------------------------------
def _status_numbers(entry):
    """The numbers a status was decided by, where the entry has them."""
    t = entry.get("termination") or {}
    return {"kkt_residual": entry.get("kkt_residual"), "kkt_threshold": t.get("kkt_threshold"),
            "max_violation": entry.get("max_violation"),
            "feasibility_threshold": t.get("feasibility_threshold"),
            "solver_message": t.get("solver_message"), "message": entry.get("message")}


def point_row(point):
    """A Pareto point's margin, status, iterations, simulations, wall time, cost, value."""
    return {"margin": point["margin"], "status": point["status"],
            "iterations": int(point.get("iterations", 0)),
            "simulations": int(point.get("simulations", 0)),
            "wall_s": float(point.get("wall_s", 0.0)), "cost": point.get("cost"),
            "value": point.get("value"), **_status_numbers(point),
            **({"error": point["error"]} if "error" in point else {})}


def stage_row(name, stage_type, entry, maxiter):
    """A stage's status (None without a solve), iterations, simulations, wall time, cost,
    the iteration limit of its solves (`maxiter`, None without a solve); a Pareto stage's
    points and its count of points per status."""
    row = {"stage": name, "type": stage_type, "status": entry.get("status"),
           "simulations": int(entry["simulations"]), "wall_s": float(entry["wall_s"]),
           "cost": entry.get("cost"), "maxiter": maxiter if "status" in entry else None,
           **_status_numbers(entry)}
    if stage_type == "pareto":
        row["points"] = [point_row(p) for p in entry["points"]]
        row["point_statuses"] = dict(entry["point_statuses"])
        row["iterations"] = sum(p["iterations"] for p in row["points"])
    else:
        row["iterations"] = int(entry.get("iterations", 0))
    return row


def converged_everywhere(stages):
    """True when every stage that solves, and every point of every front, converged."""
    return all(s["status"] == "converged" for s in stages if s["status"] is not None) and all(
        p["status"] == "converged" for s in stages for p in s.get("points", []))


def run_one(name, path, method, overrides, out, max_iterations, workers):
    """Run one study with one method into `out` (emptied first); its numbers, also
    when it fails: the finished stages, then the stage that failed with status
    "failed" and the error."""
    spec = load_study(path, list(overrides) + method_overrides(path, method))
    types = {s.name: s.type for s in spec.stages}
    limits = {s.name: min(spec.stage_option(s, "maxiter"), max_iterations or math.inf)
              for s in spec.stages}
    if out.exists():           # a run of its own: nothing kept from an earlier one
        shutil.rmtree(out)
    error, t0 = None, time.perf_counter()
    try:
        results, _, _, _ = run_study(spec, out, log=lambda line: log(f"  {line}"),
                                     max_iterations=max_iterations, workers=workers)
    except RUN_ERRORS as exc:       # a failed stage, model or nominal design: the rest is on disk
        error = str(exc)
        results_path = out / "results.json"
        results = json.loads(results_path.read_text()) if results_path.is_file() else {}
    wall = time.perf_counter() - t0
    stages = [stage_row(n, types[n], results[n], limits[n]) for n in types if n in results]
    if error is not None:
        unfinished = [n for n in types if n not in results]
        if unfinished:         # the stages run in order: the first unfinished one failed
            stages.append({"stage": unfinished[0], "type": types[unfinished[0]],
                           "status": "failed", "iterations": 0, "simulations": 0,
                           "wall_s": 0.0, "cost": None, "maxiter": None, "message": error})
    return {"study": name, "file": str(path), "method": method, "output_dir": str(out),
            "error": error, "wall_s": wall,
            "stages_wall_s": sum(s["wall_s"] for s in stages),
            "simulations": sum(s["simulations"] for s in stages),
            "iterations": sum(s["iterations"] for s in stages),
            "complete": error is None,
            "all_converged": error is None and converged_everywhere(stages),
            "stages": stages}


# ---- tables ----------------------------------------------------------------------------------
def _fmt(value, spec):
    return "-" if value is None else format(value, spec)


def _side_by_side(header, methods, cells):
    """One markdown table: the key columns, then each quantity's column per method."""
    head = "| " + " | ".join(header) + " | " + " | ".join(
        f"{q} {m}" for q, _ in cells for m in methods) + " |"
    return head, "|" + "---|" * (len(header) + len(cells) * len(methods))


def tables(runs, methods):
    """(stages, Pareto points, studies, verdict): the text of the report's tables."""
    by = {(r["study"], r["method"]): r for r in runs}
    studies = list(dict.fromkeys(r["study"] for r in runs))

    def stage_of(study, method, stage):
        r = by.get((study, method))
        return next((s for s in r["stages"] if s["stage"] == stage), None) if r else None

    cells = [("status", lambda s: s["status"] or "(no solve)"),
             ("iterations", lambda s: str(s["iterations"])),
             ("simulations", lambda s: str(s["simulations"])),
             ("wall s", lambda s: f"{s['wall_s']:.1f}"),
             ("cost", lambda s: _fmt(s["cost"], ".6g"))]
    head, rule = _side_by_side(["study", "stage"], methods, cells)
    stage_lines = [head, rule]
    point_cells = [("status", lambda p: p["status"]),
                   ("iterations", lambda p: str(p["iterations"])),
                   ("simulations", lambda p: str(p["simulations"])),
                   ("value", lambda p: _fmt(p["value"], ".6g"))]
    head, rule = _side_by_side(["study", "stage", "margin"], methods, point_cells)
    point_lines = [head, rule]
    count_lines = ["| study | stage | " + " | ".join(f"points {m}" for m in methods) + " |",
                   "|---|---|" + "---|" * len(methods)]
    for study in studies:
        names = list(dict.fromkeys(s["stage"] for m in methods if (study, m) in by
                                   for s in by[(study, m)]["stages"]))
        for stage in names:
            per = [stage_of(study, m, stage) for m in methods]
            stage_lines.append(f"| {study} | {stage} | " + " | ".join(
                "-" if s is None else f(s) for _, f in cells for s in per) + " |")
            if not any(s is not None and "points" in s for s in per):
                continue
            margins = sorted({p["margin"] for s in per if s is not None
                              for p in s.get("points", [])})
            for margin in margins:
                pts = [None if s is None else next(
                    (p for p in s.get("points", []) if p["margin"] == margin), None) for s in per]
                point_lines.append(f"| {study} | {stage} | {margin:g} | " + " | ".join(
                    "-" if p is None else f(p) for _, f in point_cells for p in pts) + " |")
            count_lines.append(f"| {study} | {stage} | " + " | ".join(
                "-" if s is None else ", ".join(f"{n} {st}" for st, n in sorted(
                    s.get("point_statuses", {}).items())) for s in per) + " |")
    study_cells = [("run s", lambda r: f"{r['wall_s']:.1f}"),
                   ("stages s", lambda r: f"{r['stages_wall_s']:.1f}"),
                   ("simulations", lambda r: str(r["simulations"])),
                   ("iterations", lambda r: str(r["iterations"])),
                   ("all converged", lambda r: ("yes" if r["all_converged"] else "no")
                    + ("" if r["complete"] else " (failed)"))]
    head, rule = _side_by_side(["study"], methods, study_cells)
    study_lines = [head, rule]
    for study in studies:
        per = [by.get((study, m)) for m in methods]
        study_lines.append(f"| {study} | " + " | ".join(
            "-" if r is None else f(r) for _, f in study_cells for r in per) + " |")
    return ("\n".join(stage_lines), "\n".join(point_lines + [""] + count_lines)
            if len(point_lines) > 2 else "", "\n".join(study_lines), verdict(runs, methods))


def limit_notes(runs):
    """A line per solve whose iterations reached its limit (`maxiter`): the solver
    stopped there, not on its own test, whatever the status says of the design."""
    lines = []
    for r in runs:
        for s in r["stages"]:
            limit = s.get("maxiter")
            if limit is None:
                continue
            solves = ([(f"{s['stage']} margin {p['margin']:g}", p) for p in s["points"]]
                      if "points" in s else [(s["stage"], s)])
            for label, solve in solves:
                if solve["iterations"] >= limit:
                    kkt = ("" if solve.get("kkt_residual") is None else
                           f" (KKT residual {solve['kkt_residual']:.2g}, threshold "
                           f"{solve['kkt_threshold']:.2g})")
                    lines.append(f"- {r['study']} {label}, {r['method']}: {solve['iterations']} "
                                 f"iterations, the limit {limit} per solve; {solve['simulations']} "
                                 f"simulations; status {solve['status']}{kkt}")
    return lines


def everywhere(runs, methods):
    """The methods that converged on every stage and point of every study run."""
    return [m for m in methods
            if all(r["all_converged"] for r in runs if r["method"] == m)
            and any(r["method"] == m for r in runs)]


def verdict(runs, methods):
    good = everywhere(runs, methods)
    default = OptimizerSpec().method
    studies = ", ".join(dict.fromkeys(r["study"] for r in runs))
    line = (f"converged on every stage and point of {studies}: "
            + (", ".join(good) if good else "no method"))
    line += f"; the default ([optimizer] method) is {default}"
    if good and default not in good:
        line += f", which did not: {good[0]} did"
    return line


# ---- the figure --------------------------------------------------------------------------------
def figure(runs, methods):
    """Two panels, simulations and wall time per stage, one bar per method side by
    side; a bar of a stage that did not converge (or a front with a point that did
    not) is hatched."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = list(dict.fromkeys((r["study"], s["stage"]) for r in runs for s in r["stages"]))
    by = {(r["study"], r["method"], s["stage"]): s for r in runs for s in r["stages"]}
    fig, axes = plt.subplots(2, 1, figsize=(max(7.0, 0.55 * len(keys) * len(methods)), 7.5),
                             constrained_layout=True)
    width = 0.8 / len(methods)
    for ax, quantity, label in ((axes[0], "simulations", "simulations"),
                                (axes[1], "wall_s", "wall s")):
        for j, method in enumerate(methods):
            xs, heights, hatches = [], [], []
            for i, (study, stage) in enumerate(keys):
                s = by.get((study, method, stage))
                if s is None:
                    continue
                xs.append(i + (j - (len(methods) - 1) / 2) * width)
                heights.append(s[quantity])
                hatches.append("" if converged_everywhere([s]) else "//")
            bars = ax.bar(xs, heights, width, label=method, color=f"C{j}")
            for bar, hatch in zip(bars, hatches):
                bar.set_hatch(hatch)
        ax.set_xticks(range(len(keys)), [f"{study}\n{stage}" for study, stage in keys],
                      fontsize=7)
        ax.set_ylabel(label)
        ax.set_yscale("log")
    axes[0].set_title("simulations per stage (hatched: not converged)")
    axes[1].set_title("wall time per stage")
    from matplotlib.patches import Patch
    axes[0].legend(handles=[Patch(color=f"C{j}", label=m) for j, m in enumerate(methods)]
                   + [Patch(facecolor="white", edgecolor="black", hatch="//",
                            label="not converged")], fontsize=8)
    return fig


# ---- main ------------------------------------------------------------------------------------
def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help=f"smoke run: the tutorial only, at most {QUICK_MAX_ITERATIONS} "
                             f"iterations per solve, {QUICK_MARGINS} margins per front")
    parser.add_argument("--methods", help=f"comma list of {', '.join(METHODS)} (default "
                                          f"{','.join(DEFAULT_METHODS)})")
    parser.add_argument("--studies", help=f"comma list of {', '.join(STUDIES)} or study files "
                                          f"(default: all; --quick: "
                                          f"{','.join(QUICK_STUDIES)})")
    parser.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                        help="a study-file override for every run, as codesign study "
                             "--override (repeatable)")
    parser.add_argument("--max-iterations", type=int,
                        help=f"a cap on every solve's iterations (--quick: "
                             f"{QUICK_MAX_ITERATIONS})")
    parser.add_argument("--workers", type=int, help="processes of the local pool (default: "
                                                    "each study file's [parallel] workers)")
    parser.add_argument("--output-dir", default="results/benchmarks/optimizer_methods")
    parser.add_argument("--record", action="store_true",
                        help="write benchmarks/results/optimizer_methods.md and .json")
    args = parser.parse_args(argv)
    methods = choose_methods(parser, args.methods)
    studies, notes = choose_studies(parser, args.studies, args.quick)
    max_iterations = args.max_iterations or (QUICK_MAX_ITERATIONS if args.quick else None)
    if max_iterations is not None and max_iterations < 1:
        parser.error(f"--max-iterations {max_iterations}: must be at least 1")
    if args.workers is not None and args.workers < 1:
        parser.error(f"--workers {args.workers}: must be at least 1")
    # every study file, with its overrides and each method, checked before anything runs
    plan = []
    for name, path in studies:
        try:
            overrides = (quick_overrides(path) if args.quick else []) + list(args.override)
            for method in methods:
                load_study(path, overrides + method_overrides(path, method))
        except OptimizerError as exc:
            print(f"optimizer_methods: {exc}", file=sys.stderr)
            return 2
        plan.append((name, path, overrides))
    meta = run_metadata(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    for note in notes:
        log(note)
    for name, path, overrides in plan:
        for method in methods:         # the methods of a study one after the other
            log(f"{name} with {method} ...")
            run = run_one(name, path, method, overrides, out / name / method, max_iterations,
                          args.workers)
            run["overrides"] = overrides
            log(f"{name} with {method}: {run['wall_s']:.1f} s, {run['simulations']} "
                f"simulations, " + ("every stage and point converged" if run["all_converged"]
                                    else "not every stage and point converged")
                + (f"; {run['error']}" if run["error"] else ""))
            runs.append(run)
    stage_table, point_table, study_table, line = tables(runs, methods)
    limits = limit_notes(runs)
    settings = {"methods": methods, "studies": [n for n, _, _ in plan],
                "quick": args.quick, "max_iterations": max_iterations,
                "overrides": list(args.override), "workers": args.workers, "notes": notes}
    sections = [f"Per stage ({', '.join(methods)} side by side; a Pareto stage's status is "
                f"its worst point's, its iterations the sum of its points'):\n\n{stage_table}"]
    if point_table:
        sections.append(f"Pareto points:\n\n{point_table}")
    sections.append(f"Per study (run: the whole run, FMU generation, report and figures "
                    f"included; stages: the sum of the stages' wall times):\n\n{study_table}")
    sections += notes
    if limits:
        sections.append("Solves that ran to their iteration limit (the solver stopped there, "
                        "not on its own test):\n\n" + "\n".join(limits))
    sections.append(line)
    text = "\n\n".join(sections) + "\n"
    print(text)
    data = {"settings": settings, "runs": runs, "converged_everywhere": everywhere(runs, methods),
            "default_method": OptimizerSpec().method, "at_iteration_limit": limits}
    md = ("Each study run once per method, as `codesign study FILE --method METHOD` runs it"
          + (f" (with at most {max_iterations} iterations per solve)" if max_iterations else "")
          + ", each into its own folder; statuses as optimizer/termination.py decides them; "
            "`python benchmarks/optimizer_methods.py --help` says what each column is.\n\n"
          + text)
    fig = figure(runs, methods)
    save_results(out, "optimizer_methods", meta, data, fig,
                 ("Optimisation methods on the shipped studies", md) if args.record else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
