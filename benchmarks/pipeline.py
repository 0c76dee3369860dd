"""Pipeline benchmark: generation, compile, FMU size and simulation time per
--sensitivities choice, for the double slider variants; one row per
mechanism (states, generated C size, time per derivative evaluation,
simulation time per run through fmpy); and generation with all
sensitivities per mechanism, phase by phase, with the cost of one
right-hand-side evaluation in C.

Simulation time is measured two ways, side by side in one run:
  runner    FMU unzipped and instantiated once, reset between runs (FMURunner)
  file      fmpy.simulate_fmu on the .fmu file (unzip + parse + instantiate each run)

Generation runs in a fresh process per FMU (what `generate-fmu` costs: the
interpreter, imports, SymPy, the C compiler); the right-hand-side cost is
the C driver of derivative_cost.py (fmi2SetTime + fmi2SetContinuousStates +
fmi2GetDerivatives in a loop).  --baseline REF generates every FMU a second
time with the generator of git revision REF (and REF's model files) and
measures both FMUs' evaluations interleaved, so that the ratios come from
one run.

    python benchmarks/pipeline.py [--quick] [--output-dir DIR] [--baseline REF]
                                  [--generation-only] [--record]
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import _common  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
import fmpy  # noqa: E402

from codesign.generator.build import generate_fmu  # noqa: E402
from codesign.generator.loading import load_model  # noqa: E402
from codesign.optimizer import FMURunner  # noqa: E402

MODEL = ROOT / "fmus" / "double_slider.py"
# (model file, variant), all sensitivities; the slow ones only without --quick
MECHANISMS = [("double_slider", "lagrange-pd"), ("double_slider", "multibody-pd"),
              ("double_slider", "multibody-minimal-pd"), ("slider_crank", "pd"),
              ("chain", "n2")]
MECHANISMS_FULL = [("chain", "n4"), ("loader", "minimal"), ("loader", "nominal")]
# generation with all sensitivities; the targets (seconds, issue 17) are printed with them
GENERATION = [("double_slider", "lagrange-pd"), ("chain", "n2")]
GENERATION_FULL = [("double_slider", "multibody-pd"), ("slider_crank", "pd"), ("chain", "n4"),
                   ("chain", "n8"), ("chain", "n16"), ("loader", "minimal"), ("loader", "nominal")]
GENERATION_TARGETS_S = {"chain/n8": 8.0, "chain/n16": 30.0, "loader/nominal": 10.0}

# run in a fresh interpreter: the generator of `root` on one model variant
_GENERATE = r"""
import json, sys, time
t0 = time.perf_counter()
root, model, variant, out = sys.argv[1:5]
import os, tempfile
with open(os.path.join(root, "generator", "build.py")) as f:
    namespaced = "from codesign.generator" in f.read()
if namespaced:               # the tree's generator imported as codesign.generator, not the installed one
    ns = tempfile.mkdtemp()
    os.mkdir(os.path.join(ns, "codesign"))
    os.symlink(os.path.join(root, "generator"), os.path.join(ns, "codesign", "generator"))
    sys.path.insert(0, ns)
    sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in type(f).__module__]
    from codesign.generator.build import generate_fmu
    from codesign.generator.loading import load_model
else:                        # an older tree, whose packages were top-level
    sys.path.insert(0, root)
    from generator.build import generate_fmu
    from generator.loading import load_model
assert os.path.realpath(sys.modules[generate_fmu.__module__].__file__).startswith(
    os.path.realpath(root)), "imported a generator other than the one under " + root
t1 = time.perf_counter()
r = generate_fmu(load_model(root + "/fmus/" + model + ".py", variant), "all", output_dir=out)
print(json.dumps(dict(path=str(r.path), import_s=t1 - t0, n_states=r.n_states,
                      c_bytes=r.c_source_bytes, **r.timings)))
"""


def derivative_cost(path, calls=2000):
    """Seconds per fmi2GetDerivatives after new states (through ctypes), and the
    ctypes overhead of a call whose result is cached (subtracted: the model's cost)."""
    import numpy as np
    from codesign.optimizer.scipy_driver import ScipyFMUIntegrator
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
    for model_name, variant in MECHANISMS[:2] if quick else MECHANISMS + MECHANISMS_FULL:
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


def generate_in_subprocess(root, model_name, variant, out):
    """Generate one FMU (all sensitivities) with the generator under `root` in a
    fresh process; its phase times, and `wall_s`, the whole process."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _GENERATE, str(root), model_name, variant,
                           str(out)], capture_output=True, text=True, cwd=root, timeout=3600)
    wall = time.perf_counter() - t0
    if proc.returncode:
        raise RuntimeError(f"generating {model_name}/{variant} with {root} failed:\n"
                           f"{proc.stderr[-3000:]}")
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    row["wall_s"] = wall
    return row


def baseline_tree(ref, directory):
    """The generator and model files of git revision `ref`, under `directory`."""
    Path(directory).mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "archive", ref, "generator", "fmus"], cwd=ROOT,
                             capture_output=True)
    if archive.returncode:
        raise SystemExit(f"--baseline {ref}: git archive failed: {archive.stderr.decode()[-500:]}")
    subprocess.run(["tar", "-x", "-C", str(directory)], input=archive.stdout, check=True)
    return Path(directory)


def rhs_costs(paths, workdir, repeats):
    """ns per evaluation in C of each FMU, the best of `repeats` rounds, the FMUs
    measured in turn within each round (a shared machine's drift hits all alike)."""
    from derivative_cost import Driver
    drivers = []
    for k, path in enumerate(paths):
        folder = Path(workdir) / f"rhs{k}"
        folder.mkdir(parents=True, exist_ok=True)
        drivers.append(Driver(path, folder))
    probe = drivers[0].time("eval", 200)
    n = int(min(200000, max(2000, 0.2e9 / max(probe, 1.0))))
    best = [math.inf] * len(drivers)
    for _ in range(repeats):
        for k, d in enumerate(drivers):
            best[k] = min(best[k], d.time("eval", n))
    return best


def generation_rows(tmp, quick, baseline, repeats):
    rows = []
    base_root = baseline_tree(baseline, Path(tmp) / "baseline") if baseline else None
    for model_name, variant in GENERATION + ([] if quick else GENERATION_FULL):
        name = f"{model_name}/{variant}"
        new = generate_in_subprocess(ROOT, model_name, variant, Path(tmp) / "new")
        row = dict(mechanism=name, states=new["n_states"], target_s=GENERATION_TARGETS_S.get(name),
                   new=new)
        paths = [new["path"]]
        if base_root is not None:
            old = generate_in_subprocess(base_root, model_name, variant, Path(tmp) / "old")
            row["old"] = old
            paths.append(old["path"])
        costs = rhs_costs(paths, Path(tmp) / "drivers", repeats)
        row["rhs_us"] = costs[0] / 1e3
        if base_root is not None:
            row["rhs_old_us"] = costs[1] / 1e3
            row["rhs_ratio"] = costs[0] / costs[1]
        rows.append(row)
        print(f"  generation {name}: done", file=sys.stderr, flush=True)
    return rows


def generation_table(rows, baseline):
    """The generation table as text lines (printed, and in the record)."""
    phases = ("import_s", "equations_s", "codegen_s", "compile_s")
    header = (f"{'mechanism':28s} {'states':>6s} {'wall s':>7s} {'target':>6s} {'import':>6s} "
              f"{'eqs':>6s} {'C gen':>6s} {'cc':>6s} {'C KiB':>6s} {'RHS us':>8s}")
    if baseline:
        header += f" {'old wall s':>10s} {'old/new':>7s} {'old RHS us':>10s} {'RHS new/old':>11s}"
    out = [header, "-" * len(header)]
    for r in rows:
        g = r["new"]
        target = f"{r['target_s']:6.0f}" if r["target_s"] else f"{'':6s}"
        line = (f"{r['mechanism']:28s} {r['states']:6d} {g['wall_s']:7.2f} {target} "
                + " ".join(f"{g.get(k, 0.0):6.2f}" for k in phases)
                + f" {g['c_bytes'] / 1024:6.0f} {r['rhs_us']:8.2f}")
        if baseline:
            o = r["old"]
            line += (f" {o['wall_s']:10.2f} {o['wall_s'] / g['wall_s']:7.2f} "
                     f"{r['rhs_old_us']:10.2f} {r['rhs_ratio']:11.3f}")
        out.append(line)
    return out


def median_time(fn, repeats):
    """Median of `repeats` warm runs (benchmarks/_common.py)."""
    return _common.median_time(fn, repeats)[0]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smoke run (fewer repeats, two mechanisms, one variant)")
    parser.add_argument("--output-dir", default="results/benchmarks/pipeline")
    parser.add_argument("--tolerance", type=float, default=1e-8)
    parser.add_argument("--baseline", metavar="REF",
                        help="also generate with the generator of git revision REF, side by side")
    parser.add_argument("--generation-only", action="store_true",
                        help="only the generation table (no simulations)")
    parser.add_argument("--record", action="store_true",
                        help="also write benchmarks/results/pipeline.md and .json")
    args = parser.parse_args(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = _common.run_metadata(argv)
    repeats = 3 if args.quick else 15
    rows, mech = [], []
    with tempfile.TemporaryDirectory() as tmp:
        generation = generation_rows(tmp, args.quick, args.baseline, 3 if args.quick else 7)
        variants = ["lagrange-pd"] if args.quick else ["lagrange-pd", "lagrange-generic"]
        for variant in [] if args.generation_only else variants:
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
        if not args.generation_only:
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
    print()
    title = ("generation with all sensitivities, a fresh process per FMU (wall = the whole "
             "`generate-fmu`; import, equations + sensitivities, C generation, compiler), "
             "and one right-hand-side evaluation in C")
    if args.baseline:
        title += f"; old = git revision {args.baseline}, generated and timed in the same run"
    table = generation_table(generation, args.baseline)
    print(title)
    print("\n".join(table))
    data = {"meta": meta, "tolerance": args.tolerance, "repeats": repeats, "rows": rows,
            "mechanisms": mech, "generation": generation, "baseline": args.baseline}
    _common.write_json(out / "results.json", data)
    if args.record:
        md, js = _common.write_record(
            "pipeline", "Pipeline benchmark: generation time and right-hand-side cost", meta,
            f"{title}.\n\n```\n" + "\n".join(table) + "\n```\n",
            {k: v for k, v in data.items() if k != "meta"})
        print(f"wrote {md} and {js}")
    _plot(rows, generation, out / "pipeline.png")
    print(f"wrote {out / 'results.json'} and {out / 'pipeline.png'}")
    return 0


def _plot(rows, generation, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for variant in sorted({r["variant"] for r in rows}):
        rs = [r for r in rows if r["variant"] == variant]
        x = [r["states"] for r in rs]
        ax.plot(x, [r["sim_runner_ms"] for r in rs], "o-", label=f"{variant}, runner")
        ax.plot(x, [r["sim_file_ms"] for r in rs], "s--", label=f"{variant}, simulate_fmu")
    ax.set(xlabel="states", ylabel="ms per simulation", title="simulation time vs state count")
    if rows:
        ax.legend(fontsize=8)
    gs = sorted(generation, key=lambda r: r["states"])
    x = [r["states"] for r in gs]
    ax2.loglog(x, [r["new"]["wall_s"] for r in gs], "o-", label="generate-fmu, this tree")
    if gs and "old" in gs[0]:
        ax2.loglog(x, [r["old"]["wall_s"] for r in gs], "s--", label="generate-fmu, baseline")
    for r in gs:
        ax2.annotate(r["mechanism"], (r["states"], r["new"]["wall_s"]), fontsize=7)
    ax2.set(xlabel="states (all sensitivities)", ylabel="s", title="generation wall time")
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
