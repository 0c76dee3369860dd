"""Optimiser benchmark: per-evaluation overhead, study wall time, pool speed-up.

  1. one simulation of the double slider (lagrange-pd, all sensitivities):
     FMURunner (loaded once, reset per run) vs fmpy.simulate_fmu on the .fmu file,
     and a cached evaluation (same design again: no simulation)
  2. wall time of the whole chapter 5 study (P-opt, V-opt, S-opt, T-opt + sampling)
  3. a 32-sample sweep of L: serial vs the local process pool (2 workers), with
     the pool already started and including its start-up

    python benchmarks/optimizer_overhead.py [--quick] [--output-dir DIR] [--fmu FMU]

--fmu: use this double slider FMU (lagrange-pd, all sensitivities) instead of
generating one (the test suite passes the one its session has built).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import _common  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
import fmpy  # noqa: E402
import numpy as np  # noqa: E402

from codesign.generator.build import generate_fmu  # noqa: E402
from codesign.generator.loading import load_model  # noqa: E402
from codesign.optimizer import FMURunner  # noqa: E402
from codesign.optimizer.evaluation import Evaluator  # noqa: E402
from codesign.optimizer.parallel import ProcessMap, SerialMap, sweep  # noqa: E402
from codesign.optimizer.study import load_study, run_study  # noqa: E402

RTOL = 1e-10
OUTPUTS = ["J", "d(J)/d(L)", "d(J)/d(k)", "d(J)/d(c)", "d(J)/d(Kp)", "d(J)/d(Kd)"]


def median_time(fn, repeats):
    """Median of `repeats` warm runs (benchmarks/_common.py)."""
    return _common.median_time(fn, repeats)[0]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smoke run (fewer repeats)")
    parser.add_argument("--output-dir", default="results/benchmarks/optimizer_overhead")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--fmu", help="use this lagrange-pd FMU with all sensitivities "
                                      "(else generate)")
    args = parser.parse_args(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    repeats = 3 if args.quick else 20
    sweep_repeats = 1 if args.quick else 5
    with tempfile.TemporaryDirectory() as tmp:
        fmu = args.fmu or str(generate_fmu(load_model("double_slider", "lagrange-pd"),
                                           sensitivities="all", output_dir=tmp).path)
        # 1. per-evaluation overhead
        with FMURunner(fmu) as runner:
            t_runner = median_time(lambda: runner.simulate({"L": 1.1}, OUTPUTS,
                                                           relative_tolerance=RTOL), repeats)
            ev = Evaluator(runner, OUTPUTS, relative_tolerance=RTOL)
            ev.trajectory({"L": 1.1})
            t_cached = median_time(lambda: ev.trajectory({"L": 1.1}), repeats)
        t_file = median_time(lambda: fmpy.simulate_fmu(fmu, start_values={"L": 1.1},
                                                       output=OUTPUTS, relative_tolerance=RTOL),
                             repeats)
        # 2. the chapter 5 study
        t0 = time.perf_counter()
        overrides = [f"stage.topt.sampling.samples={8 if args.quick else 32}"]
        if args.quick:
            overrides.append("stage.pareto.margins=[0.05]")
        results, _, _, _ = run_study(
            load_study(ROOT / "studies" / "double_slider.toml", overrides), out / "study",
            fmu=fmu, workers=args.workers, log=lambda *a: None)
        t_study = time.perf_counter() - t0
        sims = {k: v["simulations"] for k, v in results.items()}
        # 3. 32-sample sweep: serial vs process pool
        values = np.linspace(0.9, 1.1, 32)
        with SerialMap(fmu) as m:
            sweep(m, {}, "L", values[:2])
            t_serial = min(_timed(lambda: sweep(m, {}, "L", values)) for _ in range(sweep_repeats))
            serial = sweep(m, {}, "L", values)
        t0 = time.perf_counter()
        with ProcessMap(fmu, workers=args.workers) as m:
            first = sweep(m, {}, "L", values)
            t_cold = time.perf_counter() - t0
            t_pool = min(_timed(lambda: sweep(m, {}, "L", values)) for _ in range(sweep_repeats))
        assert first == serial, "the pool and the serial sweep disagree"

    row = dict(runner_ms=t_runner * 1e3, simulate_fmu_ms=t_file * 1e3,
               cached_us=t_cached * 1e6, file_over_runner=t_file / t_runner,
               overhead_saved_ms=(t_file - t_runner) * 1e3,
               study_wall_s=t_study, study_simulations=sims,
               sweep_samples=len(values), sweep_serial_s=t_serial, sweep_pool_s=t_pool,
               sweep_pool_cold_s=t_cold, pool_workers=args.workers, cores=os.cpu_count(),
               speedup=t_serial / t_pool, speedup_cold=t_serial / t_cold,
               quick=args.quick, repeats=repeats)
    print(f"double slider lagrange-pd, all sensitivities, CVode rtol {RTOL:g}, "
          f"median of {repeats} warm runs")
    print(f"{'one evaluation':34s} {'ms':>10s}")
    print(f"{'  FMURunner.simulate':34s} {t_runner * 1e3:10.2f}")
    print(f"{'  fmpy.simulate_fmu(file)':34s} {t_file * 1e3:10.2f}   "
          f"({t_file / t_runner:.2f} x the runner)")
    print(f"{'  cached (same design again)':34s} {t_cached * 1e3:10.4f}")
    print(f"{'chapter 5 study, wall s':34s} {t_study:10.2f}   simulations {sims}")
    print(f"{'32-sample sweep, serial s':34s} {t_serial:10.3f}")
    print(f"{f'  pool of {args.workers}, started s':34s} {t_pool:10.3f}   "
          f"speed-up {t_serial / t_pool:.2f} on {os.cpu_count()} cores")
    print(f"{f'  pool of {args.workers}, incl. start-up s':34s} {t_cold:10.3f}   "
          f"speed-up {t_serial / t_cold:.2f}")
    (out / "results.json").write_text(json.dumps({"rows": [row]}, indent=2))
    png = _plot(row, out / "optimizer_overhead.png")
    print(f"wrote {out / 'results.json'}, {png}")
    return 0


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _plot(row, path):
    fig = figure(row)
    import matplotlib.pyplot as plt
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def figure(row):
    """Two bar panels: one simulation through the runner and through
    fmpy.simulate_fmu (ms), and the sweep serial, on the pool and with its
    start-up (s)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    a.bar(["runner", "simulate_fmu\n(file)"], [row["runner_ms"], row["simulate_fmu_ms"]],
          color=["C0", "C1"])
    a.set(title="one simulation", ylabel="ms")
    b.bar(["serial", f"pool x{row['pool_workers']}", "pool incl.\nstart-up"],
          [row["sweep_serial_s"], row["sweep_pool_s"], row["sweep_pool_cold_s"]],
          color=["C0", "C2", "C3"])
    b.set(title=f"{row['sweep_samples']}-sample sweep (speed-up {row['speedup']:.2f})",
          ylabel="s")
    return fig


if __name__ == "__main__":
    sys.exit(main())
