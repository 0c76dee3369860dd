"""Fixed costs: what a Co-Simulation run costs besides its evaluations, in
wall time.  work_precision.py's floor counts evaluations only (the fewest any
method needed, times the C cost of one); this is what a run adds to them, so
that its "time over the floor" can be read: a part no integration method can
remove (the output grid and the call from Python) and the part that is the
method's.

Per mechanism (the FMU with all sensitivities), embedded solver and
tolerance, four times taken side by side in rounds, and the table measured
in passes minutes apart, the least of each time kept:

  evaluations   the run's right-hand-side evaluations x the C cost of one
                (work_precision.py's: fmi2SetTime, fmi2SetContinuousStates,
                fmi2GetDerivatives, timed in a loop in C)
  C, 1 point    the run in C (run_breakdown.py's driver): fmi2Reset, setup,
                the solver, initialisation, one fmi2DoStep to the stop time,
                fmi2Terminate
  C, N points   the same on the grid of N output points: N - 1 fmi2DoStep and
                N fmi2GetReal of the states and sensitivities.  The solvers
                step past communication points and interpolate there, so the
                steps and evaluations are those of the 1-point run (checked:
                `same steps`)
  runner        the same run from Python, FMURunner.simulate of the states and
                sensitivities, as work_precision.py times our paths

and over the evaluations' time E (the N-point run's evaluations x the C cost):

  rest          (C, 1 point - its evaluations x the C cost) / E: the method's
                own work between evaluations, the step checks, setup and
                initialisation, less what an evaluation inside a run costs
                below one in the C cost's loop (which goes through
                fmi2SetTime and fmi2SetContinuousStates): negative where that
                difference is the larger
  grid          (C, N points - C, 1 point - the evaluations the points add) / E:
                interpolation, fmi2DoStep and fmi2GetReal at the further
                points.  Dormand-Prince and Adams add no evaluations for
                them; DOP853 three per step that holds a point (its dense
                output's stages), counted with the evaluations, as
                work_precision.py counts them
  call          (runner - C, N points) / E: the runner's Python around cs_run;
                on the large models the two processes' runs differ by a few
                percent either way, so it can come out below 0 there
  run           runner / E = 1 + rest + grid + call

`grid + call` is what recording the grid from Python costs however the
integration is done, in units of the evaluations' time.

    python benchmarks/fixed_costs.py [--quick] [--mechanisms a,b]
        [--paths cs-adams,cs-dopri] [--rtols 1e-4,1e-8] [--points 101]
        [--rounds 2] [--passes 2] [--output-dir DIR] [--fmu-cache DIR] [--record]

--record writes the table, and how the run was made, to
benchmarks/results/fixed_costs.md (and .json).
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import cached_fmu, least_time, run_metadata, save_results  # noqa: E402
from run_breakdown import LABELS, DriverFMU, compile_driver, stacked_bars  # noqa: E402
from work_precision import CCost, FULL, MECHANISMS, QUICK  # noqa: E402

from codesign.optimizer import FMURunner  # noqa: E402

PATHS = ["cs-adams", "cs-dop853", "cs-dopri"]
RTOLS = [1e-4, 1e-6, 1e-8, 1e-10]
PARTS = ["rest", "grid", "call"]
C_RUN_S = 0.1     # about this long a call of the C driver (its runs' least is kept)


def log(msg):
    print(msg, file=sys.stderr, flush=True)


class CRun:
    """Runs of one FMU, path and tolerance in the C driver, 1 point and N."""

    def __init__(self, exe, fmu_path, path, rtol, points, workdir):
        self.fmu = DriverFMU(fmu_path, Path(workdir) / f"{Path(fmu_path).stem}_{path}")
        self.exe, self.path, self.rtol = exe, path, rtol
        self.runs = {}
        for steps in (1, points - 1):
            self.runs[steps] = 3
            seconds = self.least(steps)[1]
            self.runs[steps] = max(3, min(2000, int(C_RUN_S / max(seconds, 1e-7))))

    def least(self, steps):
        """(evaluations, least seconds of a run) with `steps` communication steps."""
        command = self.fmu.command(self.exe, self.path, self.rtol, steps, self.runs[steps])
        proc = subprocess.run(command, capture_output=True, text=True, timeout=600)
        if proc.returncode:
            raise RuntimeError(f"the C driver failed: {proc.stderr[-1000:]}")
        out = json.loads(proc.stdout)
        return out["evaluations"], out["least_run_s"]


def measure(exe, fmu, path, rtol, points, rounds, c_cost, workdir):
    """The least of each of the four times over `rounds` rounds side by side,
    and the runs' evaluations."""
    import fmpy
    c_run = CRun(exe, fmu.path, path, rtol, points, workdir)
    # the states and sensitivities, the values the C driver reads
    names = [d.variable.derivative.name
             for d in fmpy.read_model_description(str(fmu.path)).derivatives]
    with FMURunner(fmu.path, path=path) as runner:
        interval = runner.stop_time / (points - 1)

        def python_run():
            return runner.simulate(outputs=names, relative_tolerance=rtol,
                                   output_interval=interval)
        python_run()
        ev_runner = runner.solver_statistics()["cs_rhs_evaluations"]
        best = dict(one=math.inf, grid=math.inf, runner=math.inf, cost=math.inf)
        for _ in range(rounds):
            ev_one, t_one = c_run.least(1)
            ev_grid, t_grid = c_run.least(points - 1)
            t_runner = least_time(python_run, budget_s=0.3)[0]
            times = dict(one=t_one, grid=t_grid, runner=t_runner, cost=c_cost.measure())
            best = {k: min(best[k], times[k]) for k in best}
    if ev_runner != ev_grid:
        raise RuntimeError(f"{fmu.path.name} {path} rtol {rtol:g}: the runner's run took "
                           f"{ev_runner} evaluations, the C driver's {ev_grid}")
    return dict(path=path, solver=LABELS[path], rtol=rtol, evaluations=ev_grid,
                evaluations_one_point=ev_one, times=best)


def derived(row):
    """The row's parts over its evaluations' time, from its least times."""
    best, ev_grid, ev_one = row["times"], row["evaluations"], row["evaluations_one_point"]
    c = best["cost"]
    evaluations_s = ev_grid * c
    parts = {"rest": (best["one"] - ev_one * c) / evaluations_s,
             "grid": (best["grid"] - best["one"] - (ev_grid - ev_one) * c) / evaluations_s,
             "call": (best["runner"] - best["grid"]) / evaluations_s}
    return dict(evaluations_for_points=ev_grid - ev_one, c_cost_s=c,
                evaluations_s=evaluations_s, c_one_point_s=best["one"],
                c_grid_s=best["grid"], runner_s=best["runner"], parts=parts,
                run=best["runner"] / evaluations_s,
                grid_and_call=parts["grid"] + parts["call"])


def table(rows, points):
    head = (f"| mechanism | states | solver | rtol | evaluations | of them for the points | "
            f"evaluations, us | C, 1 point, us | C, {points} points, us | runner, us | "
            f"rest | grid | call | run | grid + call |")
    lines = [head, "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['mechanism']} | {r['n_states']} | {r['solver']} | {r['rtol']:g} | "
            f"{r['evaluations']} | {r['evaluations_for_points']} | "
            f"{r['evaluations_s'] * 1e6:.1f} | "
            f"{r['c_one_point_s'] * 1e6:.1f} | {r['c_grid_s'] * 1e6:.1f} | "
            f"{r['runner_s'] * 1e6:.1f} | "
            + " | ".join(f"{r['parts'][p]:.2f}" for p in PARTS)
            + f" | {r['run']:.2f} | {r['grid_and_call']:.2f} |")
    return "\n".join(lines)


def figure(rows):
    """Stacked bars: each run's wall time over its evaluations', by part: the
    run in C with one point (its evaluations and the rest), then the grid and
    the call on top."""
    return stacked_bars(
        [f"{r['mechanism']} {r['solver']} {r['rtol']:g}" for r in rows],
        [("evaluations and rest (C, 1 point)", [1.0 + r["parts"]["rest"] for r in rows])]
        + [(p, [r["parts"][p] for r in rows]) for p in ("grid", "call")],
        "wall time / the evaluations' time",
        "What a Co-Simulation run costs besides its evaluations", rotation=75, fontsize=6,
        inches_per_bar=0.28)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: the Lagrangian double slider, Adams, rtol 1e-4")
    parser.add_argument("--mechanisms", help=f"comma list of {', '.join(MECHANISMS)}")
    parser.add_argument("--paths", help=f"comma list of {', '.join(PATHS)} (default: all)")
    parser.add_argument("--rtols", help="comma list of tolerances (default "
                                        + ",".join(f"{r:g}" for r in RTOLS) + ")")
    parser.add_argument("--points", type=int, default=101,
                        help="output points of a run, the start included (default 101, "
                             "as work_precision.py)")
    parser.add_argument("--rounds", type=int, default=2,
                        help="rounds of the four timings side by side, per pass (default 2)")
    parser.add_argument("--passes", type=int,
                        help="passes over all rows, the least of each time kept "
                             "(default 2; --quick 1)")
    parser.add_argument("--output-dir", default="results/benchmarks/fixed_costs")
    parser.add_argument("--fmu-cache", help="folder of cached FMUs (default OUTPUT/fmus)")
    parser.add_argument("--record", action="store_true",
                        help="write benchmarks/results/fixed_costs.md and .json")
    args = parser.parse_args(argv)
    names = ([n.strip() for n in args.mechanisms.split(",")] if args.mechanisms
             else (QUICK if args.quick else FULL))
    paths = ([p.strip() for p in args.paths.split(",")] if args.paths
             else (["cs-adams"] if args.quick else PATHS))
    for n in names:
        if n not in MECHANISMS:
            parser.error(f"--mechanisms: {n!r} is not one of {', '.join(MECHANISMS)}")
    for p in paths:
        if p not in LABELS:
            parser.error(f"--paths: {p!r} is not one of {', '.join(PATHS)}")
    try:
        rtols = ([float(r) for r in args.rtols.split(",")] if args.rtols
                 else ([1e-4] if args.quick else RTOLS))
    except ValueError:
        parser.error(f"--rtols {args.rtols!r}: a comma list of numbers, e.g. 1e-4,1e-8")
    for r in rtols:
        if not 0 < r < 1:
            parser.error(f"--rtols: {r:g} must be in (0, 1)")
    if args.passes is None:
        args.passes = 1 if args.quick else 2
    if args.points < 2 or args.rounds < 1 or args.passes < 1:
        parser.error("--points must be at least 2, --rounds and --passes at least 1")
    meta = run_metadata(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.fmu_cache) if args.fmu_cache else out / "fmus"
    rows = {}
    with tempfile.TemporaryDirectory(prefix="fixed_costs_") as tmp:
        exe = compile_driver(tmp)
        # passes over all rows, minutes apart: a slow spell of a shared machine
        # covers seconds, so it sets none of a row's least times
        for k in range(args.passes):
            for name in names:
                model_file, variant = MECHANISMS[name]
                fmu = cached_fmu(model_file, variant, "all", cache, log=log)
                c_cost = CCost(fmu.path)
                if c_cost.measure() is None:
                    raise RuntimeError(f"{name}: the C cost of an evaluation cannot be "
                                       f"measured")
                try:
                    for path in paths:
                        for rtol in rtols:
                            log(f"pass {k + 1}/{args.passes}: {name} {LABELS[path]} "
                                f"rtol {rtol:g} ...")
                            row = measure(exe, fmu, path, rtol, args.points, args.rounds,
                                          c_cost, tmp)
                            key = (name, path, rtol)
                            if key in rows:
                                kept = rows[key]["times"]
                                row["times"] = {t: min(kept[t], row["times"][t]) for t in kept}
                            rows[key] = dict(mechanism=name, n_states=fmu.n_states, **row)
                finally:
                    c_cost.close()
    rows = [dict(r, **derived(r)) for r in rows.values()]
    text = table(rows, args.points)
    print(f"Wall time of a Co-Simulation run (states and all sensitivities, {args.points} "
          f"points) and its parts, over its evaluations' time:\n")
    print(text)
    settings = dict(points=args.points, rounds=args.rounds, passes=args.passes, rtols=rtols,
                    paths=paths)
    md = (f"Wall times, the least of {args.rounds} rounds taken side by side in each of "
          f"{args.passes} passes over the table, of one "
          f"run of the states and all sensitivities with {args.points} output points; "
          f"`rest`, `grid`, `call`, `run` and `grid + call` are over the "
          f"evaluations' time, as `benchmarks/fixed_costs.py --help` defines them.\n\n"
          f"{text}\n")
    save_results(out, "fixed_costs", meta, {"settings": settings, "rows": rows}, figure(rows),
                 ("Fixed costs of a run", md) if args.record else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
