"""Run breakdown: where the work of one Co-Simulation run on an embedded
solver goes, counted in machine instructions (valgrind's callgrind), which,
unlike wall times on a shared machine, come out the same from run to run.

A small C driver (written and compiled at run time in a temporary folder,
never kept) makes the runs work_precision.py times: fmi2Reset,
fmi2SetupExperiment with the tolerance, the solver (cs_solver), initialisation,
then per communication point one fmi2DoStep and one fmi2GetReal of the
states, and fmi2Terminate.  Of its instructions (the calls of the runs only,
not loading or instantiating the FMU):

  evaluations     the model's right-hand side as the solver calls it (the
                  FMU's cs_rhs: the generated equations, their linear solves
                  and libm), each of the run's evaluations
  step checks     the model's check at every accepted point (the maximal
                  multibody forms' test that the mechanism did not pass a
                  singular configuration; the FMU's cs_accept)
  method          the solver's own work between evaluations: stages and
                  differences, error norms, step and order control, the
                  non-finite guards (ode_integrate / ode_adams_integrate
                  without the evaluations and the step checks)
  interpolation   the dense output at the communication points
                  (ode_dense_evaluate, ode_adams_evaluate; DOP853's extra
                  stages for it are evaluations and method)
  FMI layer       the rest: fmi2DoStep's own checks and bookkeeping,
                  fmi2GetReal, reset, setup, initialisation, terminate

(The driver also prints the least wall time of its runs, which
fixed_costs.py reads; under callgrind it is meaningless and not used.)

and `run / evaluations`, the run's instructions over its evaluations': what
work_precision.py's time over the floor is for the path that sets the
floor, without the noise; instructions are not cycles (a division or a
cache miss costs more than an addition), so the two differ somewhat.
`a point / an evaluation`: the interpolation and the FMI layer per
communication point over one evaluation's instructions, what recording one
more output point costs (on a small model about as much as an evaluation,
which a floor of evaluations alone does not count).

    python benchmarks/run_breakdown.py [--quick] [--mechanisms a,b]
        [--rtol 1e-8] [--points 101] [--paths cs-adams,cs-dop853]
        [--output-dir DIR] [--fmu-cache DIR] [--record]

--record writes the table, and how the run was made, to
benchmarks/results/run_breakdown.md (and .json).  Needs valgrind; without
it the script says so and exits with status 2.
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import cached_fmu, run_metadata, save_results  # noqa: E402
from work_precision import FULL, MECHANISMS, QUICK  # noqa: E402

from codesign.optimizer.runner import EMBEDDED_SOLVERS  # noqa: E402

PATHS = ["cs-adams", "cs-dop853", "cs-dopri"]
LABELS = {"cs-adams": "Adams", "cs-dop853": "DOP853", "cs-dopri": "Dormand-Prince"}
CATEGORIES = ["evaluations", "step checks", "method", "interpolation", "FMI layer"]
# the runs' FMI calls (their inclusive counts add up to the runs' work)
RUN_CALLS = ["fmi2Reset", "fmi2SetupExperiment", "fmi2SetInteger",
             "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2DoStep",
             "fmi2GetReal", "fmi2GetInteger", "fmi2Terminate"]
INTEGRATORS = ["ode_integrate", "ode_adams_integrate"]
INTERPOLANTS = ["ode_dense_evaluate", "ode_adams_evaluate"]
EVALUATION = "cs_rhs"
STEP_CHECK = "cs_accept"

DRIVER_C = r"""
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "fmi2FunctionTypes.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env; (void)name; (void)category;
    if (status >= fmi2Error) fprintf(stderr, "FMU: %s\n", message);
}
static double now(void) {
    struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}
#define SYM(T, name) T name = (T)dlsym(h, #name); if (!name) { fprintf(stderr, "no %s\n", #name); return 2; }

int main(int argc, char **argv) {
    /* so guid resources solver_vr solver_value evaluations_vr rtol stop points runs vr... */
    if (argc < 12) { fprintf(stderr, "usage\n"); return 2; }
    void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!h) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 2; }
    SYM(fmi2InstantiateTYPE *, fmi2Instantiate)
    SYM(fmi2ResetTYPE *, fmi2Reset)
    SYM(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
    SYM(fmi2SetIntegerTYPE *, fmi2SetInteger)
    SYM(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
    SYM(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode)
    SYM(fmi2DoStepTYPE *, fmi2DoStep)
    SYM(fmi2GetRealTYPE *, fmi2GetReal)
    SYM(fmi2GetIntegerTYPE *, fmi2GetInteger)
    SYM(fmi2TerminateTYPE *, fmi2Terminate)
    SYM(fmi2FreeInstanceTYPE *, fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("breakdown", fmi2CoSimulation, argv[2], argv[3], &cb,
                                      fmi2False, fmi2False);
    if (!c) { fprintf(stderr, "instantiate failed\n"); return 2; }
    fmi2ValueReference solver_vr = (fmi2ValueReference)atol(argv[4]);
    fmi2Integer solver = atoi(argv[5]);
    fmi2ValueReference evaluations_vr = (fmi2ValueReference)atol(argv[6]);
    double rtol = atof(argv[7]), stop = atof(argv[8]);
    int points = atoi(argv[9]), runs = atoi(argv[10]);
    size_t nvr = (size_t)(argc - 11);
    fmi2ValueReference *vr = malloc(nvr * sizeof *vr);
    double *y = malloc(nvr * sizeof *y);
    for (size_t i = 0; i < nvr; i++) vr[i] = (fmi2ValueReference)atol(argv[11 + i]);
    fmi2Integer evaluations = 0;
    double least = -1.0;   /* the least wall time of a run (fixed_costs.py) */
    for (int r = 0; r < runs; r++) {
        double start = now(), seconds;
        if ((r > 0 && fmi2Reset(c) > fmi2Warning) ||
            fmi2SetupExperiment(c, fmi2True, rtol, 0.0, fmi2True, stop) > fmi2Warning ||
            fmi2SetInteger(c, &solver_vr, 1, &solver) > fmi2Warning ||
            fmi2EnterInitializationMode(c) > fmi2Warning ||
            fmi2ExitInitializationMode(c) > fmi2Warning ||
            fmi2GetReal(c, vr, nvr, y) > fmi2Warning) {
            fprintf(stderr, "setting up run %d failed\n", r); return 3;
        }
        for (int i = 0; i < points; i++) {
            double t = stop * i / points, next = stop * (i + 1) / points;
            if (fmi2DoStep(c, t, next - t, fmi2True) > fmi2Warning ||
                fmi2GetReal(c, vr, nvr, y) > fmi2Warning) {
                fprintf(stderr, "the step from t=%g failed\n", t); return 3;
            }
        }
        if (fmi2GetInteger(c, &evaluations_vr, 1, &evaluations) > fmi2Warning ||
            fmi2Terminate(c) > fmi2Warning) {
            fprintf(stderr, "terminating run %d failed\n", r); return 3;
        }
        seconds = now() - start;
        if (least < 0.0 || seconds < least) least = seconds;
    }
    printf("{\"evaluations\": %d, \"least_run_s\": %.9g}\n", (int)evaluations, least);
    fmi2FreeInstance(c);
    return 0;
}
"""


def compile_driver(workdir):
    from codesign.generator.build import find_c_compiler, fmi2_header_dir
    src, exe = Path(workdir) / "breakdown.c", Path(workdir) / "breakdown"
    src.write_text(DRIVER_C)
    proc = subprocess.run([find_c_compiler(), "-O2", "-std=c99", "-D_POSIX_C_SOURCE=199309L",
                           f"-I{fmi2_header_dir()}",
                           str(src), "-o", str(exe), "-ldl"], capture_output=True, text=True)
    if proc.returncode:
        raise RuntimeError(f"compiling the C driver failed: {proc.stderr[-2000:]}")
    return exe


def inclusive_counts(callgrind_out):
    """{function name: inclusive instructions} of a callgrind profile, summed
    over the objects and files a name appears in (clones such as
    name.avx2 count as their function's)."""
    ann = subprocess.run(["callgrind_annotate", "--inclusive=yes", "--threshold=100",
                          str(callgrind_out)], capture_output=True, text=True, check=True).stdout
    counts = {}
    for line in ann.splitlines():
        m = re.match(r"\s*([\d,]+)\s+(?:\([\s\d.%]+\)\s+)?(\S+?):(\S+)", line)
        if not m or m.group(2) == "PROGRAM":
            continue
        name = m.group(3).split(".")[0]
        ir = int(m.group(1).replace(",", ""))
        # a name listed twice (per file, and per object) is the same function
        counts[name] = max(counts.get(name, 0), ir)
    return counts


class DriverFMU:
    """An FMU unzipped for the C driver (into `folder`, afresh): its binary and
    the value references the driver's command line names."""

    def __init__(self, fmu_path, folder):
        import fmpy
        from codesign.generator.build import platform_folder, shared_library_suffix
        folder = Path(folder)
        if folder.exists():
            shutil.rmtree(folder)
        fmpy.extract(str(fmu_path), unzipdir=str(folder))
        md = fmpy.read_model_description(str(folder))
        self.by_name = {v.name: v for v in md.modelVariables}
        # the states' value references, as their derivatives name them
        self.states = [d.variable.derivative.valueReference for d in md.derivatives]
        self.so = folder / "binaries" / platform_folder() / (md.coSimulation.modelIdentifier
                                                            + shared_library_suffix())
        self.guid, self.resources = md.guid, (folder / "resources").as_uri()
        self.stop = float(md.defaultExperiment.stopTime)

    def command(self, exe, path, rtol, points, runs):
        """The driver's command line: `runs` runs on the embedded solver `path`
        with `points` communication steps."""
        return [str(exe), str(self.so), self.guid, self.resources,
                str(self.by_name["cs_solver"].valueReference), str(EMBEDDED_SOLVERS[path]),
                str(self.by_name["cs_rhs_evaluations"].valueReference), repr(rtol),
                repr(self.stop), str(points), str(runs), *map(str, self.states)]


def breakdown(exe, fmu_path, path, rtol, points, runs, workdir):
    """One (FMU, path): the instructions per run in each category, the run's
    evaluations, and the run over its evaluations."""
    command = DriverFMU(fmu_path, Path(workdir) / f"{Path(fmu_path).stem}_{path}").command(
        exe, path, rtol, points, runs)
    out = Path(workdir) / f"callgrind.{Path(fmu_path).stem}.{path}.out"
    proc = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                           *command], capture_output=True, text=True, timeout=3600)
    if proc.returncode:
        raise RuntimeError(f"{Path(fmu_path).name} {path}: {proc.stderr[-1000:]}")
    evaluations = int(re.search(r'"evaluations": (\d+)', proc.stdout).group(1))
    counts = inclusive_counts(out)
    run = sum(counts.get(name, 0) for name in RUN_CALLS)
    evaluation = counts.get(EVALUATION, 0)
    check = counts.get(STEP_CHECK, 0)
    integrate = sum(counts.get(name, 0) for name in INTEGRATORS)
    interpolation = sum(counts.get(name, 0) for name in INTERPOLANTS)
    if not (0 < evaluation and evaluation + check <= integrate <= run):
        raise RuntimeError(f"{Path(fmu_path).name} {path}: the profile does not nest "
                           f"(run {run}, integration {integrate}, evaluations {evaluation}, "
                           f"step checks {check}); were the FMU's symbols stripped?")
    parts = {"evaluations": evaluation, "step checks": check,
             "method": integrate - evaluation - check, "interpolation": interpolation,
             "FMI layer": run - integrate - interpolation}
    return {"path": path, "solver": LABELS[path], "evaluations_per_run": evaluations,
            "instructions_per_run": run / runs,
            "instructions_per_evaluation": evaluation / runs / evaluations,
            "parts_per_run": {k: v / runs for k, v in parts.items()},
            "shares": {k: v / run for k, v in parts.items()},
            "run_over_evaluations": run / evaluation,
            # what recording one more output point costs, in evaluations (the
            # run's setup and terminate included, spread over its points)
            "point_over_evaluation": (parts["interpolation"] + parts["FMI layer"])
            / points / (evaluation / evaluations)}


def table(rows):
    head = (f"| mechanism | states | solver | evaluations | instructions / evaluation | "
            + " | ".join(f"{c} %" for c in CATEGORIES)
            + " | run / evaluations | a point / an evaluation |")
    lines = [head, "|---|---|---|---|---|" + "---|" * len(CATEGORIES) + "---|---|"]
    for r in rows:
        lines.append(f"| {r['mechanism']} | {r['n_states']} | {r['solver']} | "
                     f"{r['evaluations_per_run']} | {r['instructions_per_evaluation']:.0f} | "
                     + " | ".join(f"{100 * r['shares'][c]:.1f}" for c in CATEGORIES)
                     + f" | {r['run_over_evaluations']:.2f} | {r['point_over_evaluation']:.2f} |")
    return "\n".join(lines)


def stacked_bars(labels, layers, ylabel, title, rotation=60, fontsize=7, inches_per_bar=0.5):
    """A figure of stacked bars, one per label: `layers` [(name, heights)] from
    the bottom up, with a line at 1.5 (the issue's 1.5x of the floor)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(max(6.0, inches_per_bar * len(labels) + 2), 4.5))
    bottom = [0.0] * len(labels)
    for name, heights in layers:
        ax.bar(range(len(labels)), heights, bottom=bottom, label=name)
        bottom = [b + h for b, h in zip(bottom, heights)]
    ax.axhline(1.5, color="k", lw=0.8, ls="--", label="1.5x the evaluations")
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=rotation, ha="right", fontsize=fontsize)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def figure(rows):
    """Stacked bars: each run's instructions over its evaluations', by category."""
    return stacked_bars(
        [f"{r['mechanism']}\n{r['solver']}" for r in rows],
        [(c, [r["parts_per_run"][c] / r["parts_per_run"]["evaluations"] for r in rows])
         for c in CATEGORIES],
        "instructions / the evaluations' instructions",
        "Where a Co-Simulation run's instructions go")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: the Lagrangian double slider, Adams only")
    parser.add_argument("--mechanisms", help=f"comma list of {', '.join(MECHANISMS)}")
    parser.add_argument("--paths", help=f"comma list of {', '.join(PATHS)} (default: all)")
    parser.add_argument("--rtol", type=float, default=1e-8,
                        help="the runs' tolerance (default 1e-8)")
    parser.add_argument("--points", type=int, default=101,
                        help="output points of a run, the start included (default 101)")
    parser.add_argument("--runs", type=int, default=2,
                        help="runs per profile, the first after instantiation (default 2)")
    parser.add_argument("--output-dir", default="results/benchmarks/run_breakdown")
    parser.add_argument("--fmu-cache", help="folder of cached FMUs (default OUTPUT/fmus)")
    parser.add_argument("--record", action="store_true",
                        help="write benchmarks/results/run_breakdown.md and .json")
    args = parser.parse_args(argv)
    for tool in ("valgrind", "callgrind_annotate"):
        if shutil.which(tool) is None:
            print(f"run_breakdown.py needs {tool} (valgrind), which is not installed",
                  file=sys.stderr)
            return 2
    names = ([n.strip() for n in args.mechanisms.split(",")] if args.mechanisms
             else (QUICK if args.quick else FULL))
    paths = ([p.strip() for p in args.paths.split(",")] if args.paths
             else (["cs-adams"] if args.quick else PATHS))
    for p in paths:
        if p not in LABELS:
            parser.error(f"--paths: {p!r} is not one of {', '.join(PATHS)}")
    for n in names:
        if n not in MECHANISMS:
            parser.error(f"--mechanisms: {n!r} is not one of {', '.join(MECHANISMS)}")
    if not 0 < args.rtol < 1:
        parser.error(f"--rtol {args.rtol:g}: must be in (0, 1)")
    if args.points < 2 or args.runs < 1:
        parser.error("--points must be at least 2 and --runs at least 1")
    meta = run_metadata(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.fmu_cache) if args.fmu_cache else out / "fmus"
    rows = []
    with tempfile.TemporaryDirectory(prefix="run_breakdown_") as tmp:
        exe = compile_driver(tmp)
        for name in names:
            model_file, variant = MECHANISMS[name]
            fmu = cached_fmu(model_file, variant, "all", cache,
                             log=lambda m: print(m, file=sys.stderr, flush=True))
            for path in paths:
                print(f"{name} {LABELS[path]} ...", file=sys.stderr, flush=True)
                row = breakdown(exe, fmu.path, path, args.rtol, args.points - 1, args.runs, tmp)
                rows.append(dict(mechanism=name, n_states=fmu.n_states, fmu=str(fmu.path), **row))
    text = table(rows)
    print(f"Instructions of a Co-Simulation run (states and all sensitivities, rtol "
          f"{args.rtol:g}, {args.points} points), by where they go:\n")
    print(text)
    settings = dict(rtol=args.rtol, points=args.points, runs=args.runs)
    md = (f"Instructions counted by callgrind (the same from run to run), per run of "
          f"the states and all sensitivities at rtol {args.rtol:g} with {args.points} "
          f"output points; the categories as in `benchmarks/run_breakdown.py --help`.  "
          f"`run / evaluations` is the run's instructions over its evaluations'; "
          f"`a point / an evaluation` the interpolation and FMI layer per communication "
          f"point over one evaluation's instructions.\n\n"
          f"{text}\n")
    save_results(out, "run_breakdown", meta, {"settings": settings, "rows": rows},
                 figure(rows), ("Run breakdown", md) if args.record else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
