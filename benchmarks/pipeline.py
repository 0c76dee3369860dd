"""Pipeline benchmark: generation, compile, FMU size and simulation time per
--sensitivities choice, for the double slider variants; and one row per
mechanism (states, generated C size, time per derivative evaluation,
simulation time per run through fmpy).

Simulation time is measured two ways, side by side in one run:
  runner    FMU unzipped and instantiated once, reset between runs (FMURunner)
  file      fmpy.simulate_fmu on the .fmu file (unzip + parse + instantiate each run)

    python benchmarks/pipeline.py [--quick] [--output-dir DIR]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import _common  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
import fmpy  # noqa: E402

from generator.build import generate_fmu  # noqa: E402
from generator.loading import load_model  # noqa: E402
from optimizer import FMURunner  # noqa: E402

MODEL = ROOT / "fmus" / "double_slider.py"
# (model file, variant), all sensitivities; the slow ones only without --quick
MECHANISMS = [("double_slider", "lagrange-pd"), ("double_slider", "multibody-pd"),
              ("double_slider", "multibody-minimal-pd"), ("slider_crank", "pd"),
              ("chain", "n2")]
MECHANISMS_FULL = [("chain", "n4"), ("loader", "minimal"), ("loader", "nominal")]


def derivative_cost(path, calls=2000):
    """Seconds per fmi2GetDerivatives after new states (through ctypes), and the
    ctypes overhead of a call whose result is cached (subtracted: the model's cost)."""
    import numpy as np
    from optimizer.scipy_driver import ScipyFMUIntegrator
    with ScipyFMUIntegrator(path) as s:
        x0 = s._initialise({}, 0.0, 1.0)
        rng = np.random.default_rng(0)
        xs = x0 + 1e-6 * rng.standard_normal((64, len(x0))) * s.nominals()
        t0 = time.perf_counter()
        for k in range(calls):
            s.rhs(1e-3 * (k % 64), xs[k % 64])
        per_call = (time.perf_counter() - t0) / calls
        comp, dx, n = s.fmu.component, s._dx, s.nx
        get = s.fmu.fmi2GetDerivatives
        t0 = time.perf_counter()
        for _ in range(calls):
            get(comp, dx, n)            # cached: only the call overhead
        cached = (time.perf_counter() - t0) / calls
        set_t, set_x = s.fmu.fmi2SetTime, s.fmu.fmi2SetContinuousStates
        t0 = time.perf_counter()
        for k in range(calls):
            set_t(comp, 1e-3 * (k % 64))
            s._xv[:] = xs[k % 64]
            set_x(comp, s._x, n)
        setting = (time.perf_counter() - t0) / calls
    return per_call, max(per_call - cached - setting, 0.0)


def mechanism_rows(tmp, quick, tolerance, repeats):
    rows = []
    for model_name, variant in MECHANISMS + ([] if quick else MECHANISMS_FULL):
        model = load_model(ROOT / "fmus" / f"{model_name}.py", variant)
        built = generate_fmu(model, sensitivities="all", output_dir=tmp)
        per_call, model_cost = derivative_cost(str(built.path))
        with FMURunner(built.path) as runner:
            t_sim = median_time(lambda: runner.simulate(relative_tolerance=tolerance), repeats)
        rows.append(dict(mechanism=f"{model_name}/{variant}", states=built.n_states,
                         model_c_kib=built.c_source_bytes / 1024,
                         derivative_us=per_call * 1e6, derivative_model_us=model_cost * 1e6,
                         sim_ms=t_sim * 1e3))
        print(f"  {model_name}/{variant}: done", file=sys.stderr)
    return rows


def median_time(fn, repeats):
    """Median of `repeats` warm runs (benchmarks/_common.py)."""
    return _common.median_time(fn, repeats)[0]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smoke run (fewer repeats)")
    parser.add_argument("--output-dir", default="results/benchmarks/pipeline")
    parser.add_argument("--tolerance", type=float, default=1e-8)
    args = parser.parse_args(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    repeats = 3 if args.quick else 15
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for variant in ["lagrange-pd", "lagrange-generic"]:
            for selection in ["none", "L", "all"]:
                t0 = time.perf_counter()
                model = load_model(MODEL, variant)
                built = generate_fmu(model, sensitivities=selection, output_dir=tmp)
                total = time.perf_counter() - t0
                gen = total - built.timings["compile_s"]
                path = str(built.path)
                with FMURunner(path) as runner:
                    t_runner = median_time(
                        lambda: runner.simulate(relative_tolerance=args.tolerance), repeats)
                t_file = median_time(
                    lambda: fmpy.simulate_fmu(path, relative_tolerance=args.tolerance), repeats)
                rows.append(dict(variant=variant, sensitivities=selection,
                                 states=built.n_states, generation_s=gen,
                                 compile_s=built.timings["compile_s"],
                                 fmu_kib=built.size_bytes / 1024,
                                 model_c_kib=built.c_source_bytes / 1024,
                                 sim_runner_ms=t_runner * 1e3, sim_file_ms=t_file * 1e3,
                                 file_over_runner=t_file / t_runner))
                print(f"  {variant} / {selection}: done", file=sys.stderr)
        mech = mechanism_rows(tmp, args.quick, args.tolerance, repeats)

    header = (f"{'variant':18s} {'sens':5s} {'states':>6s} {'gen s':>7s} {'cc s':>6s} "
              f"{'FMU KiB':>8s} {'C KiB':>6s} {'runner ms':>10s} {'file ms':>8s} {'file/runner':>11s}")
    print(f"simulation: fmpy CVode, rtol {args.tolerance:g}, median of {repeats} warm runs")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r['variant']:18s} {r['sensitivities']:5s} {r['states']:6d} {r['generation_s']:7.2f} "
              f"{r['compile_s']:6.2f} {r['fmu_kib']:8.1f} {r['model_c_kib']:6.1f} "
              f"{r['sim_runner_ms']:10.2f} {r['sim_file_ms']:8.2f} {r['file_over_runner']:11.2f}")
    print()
    print("per mechanism, all sensitivities; derivative = fmi2SetTime + SetContinuousStates + "
          "GetDerivatives through ctypes, 'model' = that minus the measured call overhead")
    header2 = (f"{'mechanism':36s} {'states':>6s} {'C KiB':>7s} {'deriv us':>9s} "
               f"{'model us':>9s} {'sim ms':>8s}")
    print(header2)
    print("-" * len(header2))
    for r in mech:
        print(f"{r['mechanism']:36s} {r['states']:6d} {r['model_c_kib']:7.1f} {r['derivative_us']:9.2f} "
              f"{r['derivative_model_us']:9.2f} {r['sim_ms']:8.2f}")
    (out / "results.json").write_text(json.dumps(
        {"tolerance": args.tolerance, "repeats": repeats, "rows": rows, "mechanisms": mech},
        indent=2))
    _plot(rows, out / "pipeline.png")
    print(f"wrote {out / 'results.json'} and {out / 'pipeline.png'}")
    return 0


def _plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for variant in sorted({r["variant"] for r in rows}):
        rs = [r for r in rows if r["variant"] == variant]
        x = [r["states"] for r in rs]
        ax.plot(x, [r["sim_runner_ms"] for r in rs], "o-", label=f"{variant}, runner")
        ax.plot(x, [r["sim_file_ms"] for r in rs], "s--", label=f"{variant}, simulate_fmu")
    ax.set(xlabel="states", ylabel="ms per simulation", title="simulation time vs state count")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
