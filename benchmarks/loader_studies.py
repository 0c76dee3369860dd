"""Loader benchmark: one simulation with all sensitivities, and the chapter 6 chain.

  1. one loader simulation (0 .. 3 s, 301 output points, CVode, all 6 design
     variables' sensitivities): the maximal-coordinate form (variant nominal,
     357 states) and the minimal-coordinate form (variant minimal, 35 states)
     side by side -- states, wall time (median of warm runs, one instance
     reset between runs), number of fmi2GetDerivatives calls (counted with
     fmpy's fmi_call_logger) and the largest difference of th7 and of the
     pin sensitivities between the forms
  2. the chapter 6 chain of studies/loader.toml (P-opt, P-opt int, S-opt int,
     T-opt with sampling) on each form, the maximal one as the study file
     runs it, the minimal one on fmpy's CVode: each stage's wall time,
     simulations and iterations

    python benchmarks/loader_studies.py [--quick] [--output-dir DIR] [--forms maximal]
                                        [--record]

--quick skips the maximal form (its generation alone takes about a minute)
and runs the chain with 2 iterations per solve and 4 samples.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import fmpy  # noqa: E402
import numpy as np  # noqa: E402

from codesign.generator.build import generate_fmu  # noqa: E402
from codesign.generator.loading import load_model  # noqa: E402
from codesign.optimizer.study import load_study, run_study  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
import _common  # noqa: E402

RTOL = 1e-8
PIN_SENS = ["d(th7)/d(x_A)", "d(th7)/d(y_A)"]
OUTPUTS = ["th7", "J", "d(J)/d(x_A)", "d(J)/d(c1)"] + PIN_SENS


def simulate_counted(fmu, repeats):
    """(median wall time of a warm run, derivative calls per run, states, result)."""
    md = fmpy.read_model_description(fmu)
    unzipdir = fmpy.extract(fmu)
    calls = {"n": 0}

    def logger(message):
        if message.startswith("fmi2GetDerivatives"):
            calls["n"] += 1

    inst = fmpy.instantiate_fmu(unzipdir, md, fmi_type="ModelExchange", fmi_call_logger=logger)

    def once():
        inst.reset()
        return fmpy.simulate_fmu(unzipdir, model_description=md, fmu_instance=inst,
                                 relative_tolerance=RTOL, output_interval=0.01, output=OUTPUTS,
                                 validate=False, terminate=True)

    fresh = fmpy.simulate_fmu(unzipdir, model_description=md, fmu_instance=inst,
                              relative_tolerance=RTOL, output_interval=0.01, output=OUTPUTS,
                              validate=False, terminate=True)
    times, counts = [], []
    for _ in range(repeats):
        calls["n"] = 0
        t0 = time.perf_counter()
        res = once()
        times.append(time.perf_counter() - t0)
        counts.append(calls["n"])
    inst.freeInstance()
    del fresh
    return statistics.median(times), int(statistics.median(counts)), \
        md.numberOfContinuousStates if hasattr(md, "numberOfContinuousStates") \
        else len(md.modelStructure.derivatives), res


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smoke run (see above)")
    parser.add_argument("--output-dir", default="results/benchmarks/loader_studies")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--minimal-fmu", help="use this minimal-form FMU (else generate)")
    parser.add_argument("--maximal-fmu", help="use this maximal-form FMU (else generate)")
    parser.add_argument("--forms", default="maximal,minimal",
                        help="the forms whose chain runs (default: maximal,minimal; the "
                             "minimal one on fmpy's CVode takes minutes)")
    parser.add_argument("--record", action="store_true",
                        help="also write benchmarks/results/loader_studies.md and .json")
    args = parser.parse_args(argv)
    chain_forms = [f.strip() for f in args.forms.split(",") if f.strip()]
    unknown = [f for f in chain_forms if f not in ("maximal", "minimal")]
    if unknown:
        parser.error(f"--forms: {', '.join(unknown)} unknown; allowed: maximal, minimal")
    meta = _common.run_metadata(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    repeats = 2 if args.quick else 10
    rows, results = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        fmus = {}
        for form, variant, given in (("maximal", "nominal", args.maximal_fmu),
                                     ("minimal", "minimal", args.minimal_fmu)):
            if form == "maximal" and args.quick and not given:
                continue
            gen = 0.0
            if given:
                path = given
            else:
                t0 = time.perf_counter()
                path = str(generate_fmu(load_model("loader", variant), sensitivities="all",
                                        output_dir=Path(tmp) / form).path)
                gen = time.perf_counter() - t0
            fmus[form] = path
            t, n, states, res = simulate_counted(path, repeats)
            results[form] = res
            rows.append(dict(form=form, variant=variant, states=int(states), time_s=t,
                             derivative_calls=n, generation_s=gen,
                             J=float(res["J"][-1]),
                             max_abs_pin_sensitivity=float(max(np.max(np.abs(res[s]))
                                                               for s in PIN_SENS))))
        if "maximal" in results:
            a, b = results["maximal"], results["minimal"]
            diff = {n: float(np.max(np.abs(a[n] - b[n])) / max(np.max(np.abs(a[n])), 1e-300))
                    for n in OUTPUTS}
            speedup = rows[0]["time_s"] / rows[1]["time_s"]
        else:
            diff, speedup = {}, None
        # the chain (P-opt, P-opt int, S-opt int, T-opt with sampling; no Pareto front) on
        # each form: the maximal one as studies/loader.toml runs it (embedded solvers), the
        # minimal one on its fastest path (fmpy's CVode)
        overrides = []
        if args.quick:
            overrides += ["stage.topt.sampling.samples=4", "stage.topt.refine_rounds=0"]
        chains = {}
        for form, extra in (("maximal", []), ("minimal", ['simulation.path="me"'])):
            if form not in fmus or form not in chain_forms:
                continue
            spec = load_study(ROOT / "studies" / "loader.toml", overrides + extra)
            spec = dataclasses.replace(spec, stages=spec.stages[:4])
            t0 = time.perf_counter()
            study, _, _, _ = run_study(spec, out / f"study_{form}", fmu=fmus[form],
                                       log=lambda *a: None, workers=args.workers,
                                       max_iterations=2 if args.quick else None)
            chains[form] = {"wall_s": time.perf_counter() - t0, "quick": args.quick,
                            "stages": {k: {"wall_s": e["wall_s"],
                                           "simulations": e["simulations"],
                                           "iterations": e["iterations"], "cost": e["cost"]}
                                       for k, e in study.items()}}

    lines = []

    def say(text=""):        # the printed report, also kept for the record
        lines.append(text)
        print(text)
    say(f"loader, one simulation 0 .. 3 s with all sensitivities (6 design variables), "
        f"CVode rtol {RTOL:g}, median of {repeats} warm runs")
    say(f"{'form':10s}{'states':>8s}{'time ms':>10s}{'fmi2GetDerivatives':>20s}"
        f"{'generation s':>14s}{'J(tf)':>18s}")
    for r in rows:
        say(f"{r['form']:10s}{r['states']:8d}{r['time_s'] * 1e3:10.1f}"
            f"{r['derivative_calls']:20d}{r['generation_s']:14.1f}{r['J']:18.10e}")
    if speedup:
        say(f"minimal is {speedup:.2f} x faster; largest relative difference between the "
            f"forms: " + ", ".join(f"{n} {d:.1e}" for n, d in diff.items()))
    for form, chain in chains.items():
        say(f"\nchapter 6 chain on the {form} form{' (quick)' if args.quick else ''}: "
            f"{chain['wall_s']:.1f} s (FMU given, generation not included)")
        say(f"{'stage':10s}{'wall s':>10s}{'simulations':>13s}{'iterations':>12s}"
            f"{'cost J':>14s}")
        for k, e in chain["stages"].items():
            say(f"{k:10s}{e['wall_s']:10.1f}{e['simulations']:13d}{e['iterations']:12d}"
                f"{e['cost']:14.6e}")
    data = {"simulation": rows, "form_difference": diff, "minimal_speedup": speedup,
            "chains": chains}
    (out / "results.json").write_text(json.dumps(data, indent=2))
    if args.record:
        md, js = _common.write_record(
            "loader_studies", "Loader benchmark: one simulation, and the chapter 6 chain",
            meta, "```\n" + "\n".join(lines) + "\n```\n", data)
        print(f"wrote {md} and {js}")
    png = _plot(rows, chains, out / "loader_studies.png")
    print(f"wrote {out / 'results.json'}, {png}")
    return 0


def _plot(rows, chains, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    ax = axes[0]
    ax.bar([f"{r['form']}\n{r['states']} states" for r in rows],
           [r["time_s"] * 1e3 for r in rows], color=["C0", "C1"][:len(rows)])
    ax.set(title="one simulation with all sensitivities", ylabel="ms")
    ax = axes[1]
    width = 0.8 / max(1, len(chains))
    for j, (form, chain) in enumerate(chains.items()):
        names = list(chain["stages"])
        xs = [i + j * width for i in range(len(names))]
        ax.bar(xs, [chain["stages"][n]["wall_s"] for n in names], width,
               label=f"{form} form: {chain['wall_s']:.0f} s")
        for x, n in zip(xs, names):
            ax.text(x, chain["stages"][n]["wall_s"], f"{chain['stages'][n]['simulations']}",
                    ha="center", va="bottom", fontsize=7)
        ax.set_xticks([i + width * (len(chains) - 1) / 2 for i in range(len(names))], names)
    ax.set(title="chapter 6 chain per stage (simulations on the bars)", ylabel="wall s")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


if __name__ == "__main__":
    sys.exit(main())
