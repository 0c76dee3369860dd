"""codesign check on the shipped models' FMUs, its former settings against its
defaults, and the four-bar study's wall time.

1. For every shipped model variant with design variables (and the tutorial's
   cart-pole), `codesign.optimizer.check.check_sensitivities` at the threshold 1e-5
   - former: rtol 1e-10, relative step 1e-4, the outputs interpolated by the
     embedded solver (cs_interpolate = true), no point skipped (the size floor
     of a sensitivity without a nominal is today's in both);
   - default: rtol and step from the threshold (optimizer/check.py), every
     output point ending a solver step, the points next to the FMU's declared
     non-smooth times skipped.
   Per FMU: states, design variables, each setting's worst relative
   difference (and where), whether it passes, the points skipped, and the
   check's wall time.
2. The four-bar study (studies/four_bar.toml), FMU generation included: each
   stage's wall time, simulations and cost, and the whole.

    python benchmarks/sensitivity_check.py [--quick] [--output-dir DIR] [--fmu-cache DIR]
                                           [--record]

--quick: the four-bar and the Lagrangian double slider only, and the study with
one Pareto margin and 4 samples.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import cached_fmu, run_metadata, save_results  # noqa: E402

THRESHOLD = 1e-5
FORMER = dict(relative_tolerance=1e-10, step=1e-4)
# (model file, variant): every shipped variant with design variables
FULL = ([("fmus/double_slider.py", v) for v in ("lagrange-pd", "lagrange-generic", "multibody-pd",
                                                "multibody-generic", "multibody-minimal-pd")]
        + [("fmus/four_bar.py", v) for v in ("pd", "pd-minimal")]
        + [("fmus/slider_crank.py", v) for v in ("pd", "conservative", "conservative-minimal")]
        + [("fmus/chain.py", "n2"), ("fmus/loader.py", "nominal"), ("fmus/loader.py", "minimal"),
           ("examples/cart_pole/cart_pole.py", "state-feedback")])
QUICK = [("fmus/double_slider.py", "lagrange-pd"), ("fmus/four_bar.py", "pd")]


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def check(fmu, settings):
    """(worst difference, its signal and time, passes, points skipped, seconds)."""
    from codesign.optimizer import FMURunner
    from codesign.optimizer.check import check_sensitivities, passes
    with FMURunner(fmu, path="auto") as runner:
        t0 = time.perf_counter()
        if settings == "former":
            def simulate(params, outputs):    # interpolated outputs, as before
                return runner.simulate(params, outputs,
                                       relative_tolerance=FORMER["relative_tolerance"])
            reports = check_sensitivities(runner, step=FORMER["step"], simulate=simulate,
                                          non_smooth_times=[])
        else:
            reports = check_sensitivities(runner, threshold=THRESHOLD)
        seconds = time.perf_counter() - t0
    worst = max(reports, key=lambda r: r.worst)
    return dict(worst=worst.worst, where=f"{worst.signal} at t = {worst.time:g}",
                passes=passes(reports, THRESHOLD), skipped=max(r.skipped for r in reports),
                points=reports[0].points, seconds=seconds, parameters=len(reports))


def study_rows(quick, fmu=None):
    """The four-bar study's stages: name, wall s, simulations, cost; and the whole."""
    import tempfile
    from codesign.optimizer.study import load_study, run_study
    overrides = ["stage.pareto.margins=[0.1]", "stage.topt.sampling.samples=4"] if quick else []
    with tempfile.TemporaryDirectory(prefix="four_bar_study_") as tmp:
        t0 = time.perf_counter()
        results, _, _, _ = run_study(load_study(ROOT / "studies" / "four_bar.toml", overrides),
                                     Path(tmp), fmu=fmu, log=lambda m: None, workers=2)
        wall = time.perf_counter() - t0
    # a pareto stage's cost is its reference's; its points have their own
    rows = [dict(stage=name, wall_s=entry["wall_s"], simulations=entry["simulations"],
                 cost=None if "points" in entry else entry.get("cost"))
            for name, entry in results.items()]
    return rows, wall


def table(rows):
    head = ("| FMU | states | design variables | former: worst | where | passes | default: "
            "worst | where | passes | skipped | former s | default s |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    return head + "".join(
        f"| {r['fmu']} | {r['states']} | {r['former']['parameters']} | "
        f"{r['former']['worst']:.2e} | {r['former']['where']} | "
        f"{'yes' if r['former']['passes'] else 'NO'} | {r['default']['worst']:.2e} | "
        f"{r['default']['where']} | {'yes' if r['default']['passes'] else 'NO'} | "
        f"{r['default']['skipped']} of {r['default']['points']} | "
        f"{r['former']['seconds']:.2f} | {r['default']['seconds']:.2f} |\n" for r in rows)


def study_table(rows, wall, generated):
    whole = "the study, FMU generation included" if generated else "the study"
    return ("| stage | wall s | simulations | cost |\n|---|---|---|---|\n"
            + "".join(f"| {r['stage']} | {r['wall_s']:.2f} | {r['simulations']} | "
                      + (f"{r['cost']:.4e}" if isinstance(r["cost"], float) else "")
                      + " |\n" for r in rows)
            + f"| {whole} | {wall:.1f} | | |\n")


def figure(rows):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(rows) + 2), 4.2))
    x = np.arange(len(rows))
    for k, (key, label) in enumerate((("former", "former: rtol 1e-10, step 1e-4, interpolated"),
                                      ("default", "default: from the threshold"))):
        ax.bar(x + (k - 0.5) * 0.38, [max(r[key]["worst"], 1e-16) for r in rows], 0.38,
               label=label)
    ax.axhline(THRESHOLD, color="k", lw=1, ls="--", label="threshold 1e-5")
    ax.set_yscale("log")
    ax.set_xticks(x, [r["fmu"] for r in rows], rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("worst relative difference")
    ax.set_title("codesign check: FMU sensitivities against finite differences")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: two FMUs, a shorter study")
    parser.add_argument("--output-dir", default="results/benchmarks/sensitivity_check")
    parser.add_argument("--fmu-cache", help="folder of cached FMUs (default OUTPUT/fmus)")
    parser.add_argument("--record", action="store_true",
                        help="write benchmarks/results/sensitivity_check.md and .json")
    args = parser.parse_args(argv)
    meta = run_metadata(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.fmu_cache) if args.fmu_cache else out / "fmus"
    rows = []
    for model_file, variant in (QUICK if args.quick else FULL):
        fmu = cached_fmu(model_file, variant, "all", cache, log=log)
        log(f"checking {fmu.path.name} ...")
        rows.append(dict(fmu=fmu.path.stem, states=fmu.n_states,
                         former=check(fmu.path, "former"), default=check(fmu.path, "default")))
    log("the four-bar study ...")
    # --quick reuses the cached FMU; the full run generates it, as `codesign study` does
    study, wall = study_rows(args.quick, cached_fmu("fmus/four_bar.py", "pd", "all", cache).path
                             if args.quick else None)
    text = table(rows)
    stext = study_table(study, wall, generated=not args.quick)
    print(f"codesign check at the threshold {THRESHOLD:g}, former settings against the "
          f"defaults:\n\n{text}\nThe four-bar study (studies/four_bar.toml"
          f"{', --quick' if args.quick else ''}):\n\n{stext}")
    md = (f"`codesign check` at the threshold {THRESHOLD:g} on every shipped model's FMU (all "
          f"sensitivities): the former settings (rtol 1e-10, relative step 1e-4, outputs "
          f"interpolated by the embedded solver, no point skipped; the size floor of a "
          f"sensitivity without a nominal is today's in both) against the defaults "
          f"(`optimizer/check.py`: rtol and step from the threshold, every output point "
          f"ending a solver step, the points next to declared non-smooth times skipped); "
          f"`worst` is the largest relative difference over every sensitivity output and "
          f"design variable.\n\n{text}\nThe four-bar study (`studies/four_bar.toml`"
          f"{', --quick' if args.quick else ''}), 2 workers:\n\n{stext}")
    save_results(out, "sensitivity_check", meta,
                 {"threshold": THRESHOLD, "former": FORMER, "rows": rows,
                  "study": {"stages": study, "wall_s": wall}}, figure(rows),
                 ("codesign check on the shipped models", md) if args.record else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
