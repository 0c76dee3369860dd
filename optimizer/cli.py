"""codesign: the command line of the optimiser layer.

Subcommands:
  simulate   generate a model's FMU (or take an .fmu), simulate it with fmpy,
             print a summary, write trajectories (CSV), a summary (JSON) and
             a plot (PNG)
  study      run a thesis study chain (double-slider: P-opt, V-opt, S-opt,
             T-opt with sampling; loader: P-opt, P-opt int, S-opt int, T-opt
             with sampling), write results.json, CSV and PNG
"""
from __future__ import annotations

import argparse
import json
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from .runner import PATHS

EPILOG = textwrap.dedent("""\
    examples:
      codesign simulate double_slider --variant lagrange-pd --output-dir results
      codesign simulate build/double_slider_lagrange_pd.fmu --set L=1.2 --set Kp=200
      codesign study double-slider --output-dir results/study
      codesign study loader --output-dir results/loader
    """)

STUDY_EPILOG = textwrap.dedent("""\
    The double-slider chain (thesis chapter 5, model spec set A):
      1. P-opt  minimise J = J(tf) over L, k, c, Kp, Kd from the nominal design
      2. V-opt  minimise max_t V^u(t) of (v1 - v1d)^2 w.r.t. L (Delta L = +-1 %
                of the nominal L), subject to J <= 1.05 J_popt
      3. S-opt  minimise max_t max(|d(theta)/d(L)|, |d(dtheta)/d(L)|),
                subject to J <= 1.05 J_popt
      4. T-opt  widest band [L + lower, L + upper] around the S-opt design with
                |J - J_nom| <= 0.2 % J_nom at both ends; then N samples in the
                band (local process pool, or Dask with --scheduler) confirm it
    Gradients of J, states and outputs are exact (the FMU's sensitivity
    outputs); gradients of sensitivity/variability signals are central finite
    differences of those outputs (the FMU has no second-order sensitivities).

    Writes DIR/results.json (entries popt, vopt, sopt, topt), DIR/trajectories_*.csv,
    DIR/{popt,vopt,sopt,topt,comparison}.png, and prints Tables 5.1/5.2.

    The loader chain (thesis chapter 6, model spec shared/models/loader.md),
    on the minimal-coordinate FMU by default (--variant nominal: maximal):
      1. P-opt      minimise J over the gains a1, a2, c1, c2 (pin A at nominal)
      2. P-opt int  minimise J over the gains and the pin (x_A, y_A), from P-opt
      3. S-opt int  minimise max_t max(|d(th7)/d(x_A)|, |d(th7)/d(y_A)|),
                    subject to J <= 1.05 J_popt_int
      4. T-opt      widest box of pin tolerances around the S-opt design with
                    |J - J_nom| <= 0.2 % J_nom at its ends, corners and edge
                    midpoints; N samples (corners included) confirm it, and a
                    failing sample becomes a constraint for a re-solve
    The gains are optimised in log scale; a gain trial whose frozen loop
    s^4 + a2 s^3 + a1 s^2 + k c2 s + k c1 (k = 4.6e-4) is unstable is a bad
    point and is not simulated.  Writes results.json (popt, popt_int, sopt_int,
    topt), trajectories_*.csv, one PNG per design, comparison.png and
    tables.txt, and prints Tables 6.2/6.3.

    examples:
      codesign study double-slider --output-dir results/study
      codesign study double-slider --method trust-constr --quiet --output-dir out
      codesign study double-slider --scheduler tcp://127.0.0.1:8786 --output-dir out
      codesign study loader --output-dir results/loader
    """)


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


def simulate_command(args):
    from generator.build import generate_fmu
    from generator.loading import load_model
    from .runner import FMURunner, check_relative_tolerance

    check_relative_tolerance(args.tolerance, "--tolerance")
    out = Path(args.output_dir)
    t0 = time.perf_counter()
    if str(args.model).endswith(".fmu"):
        fmu_path = Path(args.model)
        if not fmu_path.is_file():
            raise FileNotFoundError(f"FMU {fmu_path} does not exist")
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
        names = [v.name for v in runner.model_description.modelVariables
                 if v.causality == "output"]
        t1 = time.perf_counter()
        res = runner.simulate(_parse_assignments(args.set), outputs=names,
                              relative_tolerance=args.tolerance)
        sim_s = time.perf_counter() - t1
        design = {n: float(v.start) for n, v in runner.design_variables.items()}
        used = runner.describe_last_path()
    _make_output_dir(out)
    _write_csv(out / "trajectories.csv", res)
    final = {n: float(res[n][-1]) for n in res.dtype.names if n != "time"}
    summary = {"fmu": str(fmu_path), "generation_s": gen_s, "simulation_s": sim_s,
               "design": design, "set": _parse_assignments(args.set),
               "path": used, "final_values": final}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"simulated 0 .. {res['time'][-1]:g} s ({used}) in {sim_s * 1e3:.1f} ms, "
          f"{len(res)} output points")
    shown = [n for n in ("theta", "dtheta", "v1", "u", "J") if n in final]
    for n in shown:
        print(f"  {n:8s} at end: {final[n]: .6g}")
    sens = [n for n in final if n.startswith("d(J)/d(")]
    for n in sens:
        print(f"  {n:12s} at end: {final[n]: .6g}")
    if not args.no_plot:
        png = _plot(res, out / "trajectories.png")
        print(f"wrote {out / 'trajectories.csv'}, {out / 'summary.json'}, {png}")
    return 0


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


def _plot(res, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = res["time"]
    names = set(res.dtype.names)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    ax = axes[0, 0]
    for n, style in (("theta", "-"), ("thetad", "--")):
        if n in names:
            ax.plot(t, res[n], style, label=n)
    ax.set(title="rod angle", xlabel="t [s]", ylabel="rad")
    ax.legend()
    ax = axes[0, 1]
    for n, style in (("v1", "-"), ("v1d", "--")):
        if n in names:
            ax.plot(t, res[n], style, label=n)
    ax.set(title="slider 1 velocity vs desired", xlabel="t [s]", ylabel="m/s")
    ax.legend()
    ax = axes[1, 0]
    for n in sorted(n for n in names if n.startswith("d(theta)/d(")):
        scale = np.max(np.abs(res[n])) or 1.0
        ax.plot(t, res[n] / scale, label=f"{n} / {scale:.2g}")
    ax.set(title="sensitivities of theta (normalised)", xlabel="t [s]")
    if ax.lines:
        ax.legend(fontsize=8)
    ax = axes[1, 1]
    if "u" in names:
        ax.plot(t, res["u"], label="u")
    ax.set(title="control torque", xlabel="t [s]", ylabel="N m")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


STUDIES = ("double-slider", "loader")
DEFAULT_VARIANTS = {"double-slider": "lagrange-pd", "loader": "minimal"}


def study_command(args):
    from .studies import DoubleSliderStudy, format_tables, run_double_slider_study
    if args.name not in STUDIES:
        raise ValueError(f"unknown study {args.name!r}; available: {', '.join(STUDIES)}")
    if args.samples < 2:
        raise ValueError(f"--samples must be at least 2 (both band ends), got {args.samples}")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    if args.max_iterations is not None and (args.max_iterations < 1 or args.name != "loader"):
        raise ValueError("--max-iterations must be at least 1 and applies to the loader study")
    if args.fmu and not Path(args.fmu).is_file():
        raise FileNotFoundError(f"--fmu {args.fmu} does not exist")
    variant = args.variant or DEFAULT_VARIANTS[args.name]
    quiet = args.quiet

    def log(msg):
        if not quiet:
            print(msg, flush=True)

    def progress(stage, it):
        log(f"  {stage:8s} iter {it.iteration:3d}  objective {it.objective: .6e}  "
            f"violation {it.violation:.1e}  sims {it.simulations:4d}  {it.elapsed_s:6.2f} s"
            + (f"  {it.note}" if it.note else ""))

    if args.name == "loader":
        from .loader_study import LoaderStudy, format_tables, run_loader_study
        cfg = LoaderStudy(variant=variant, method=args.method, samples=args.samples,
                          workers=args.workers, scheduler=args.scheduler)
        if args.tolerance is not None:
            cfg.relative_tolerance = args.tolerance
        if args.path is not None:
            cfg.path = args.path
        if args.max_iterations is not None:
            cfg.maxiter = args.max_iterations
        run = run_loader_study
    else:
        cfg = DoubleSliderStudy(variant=variant, method=args.method, samples=args.samples,
                                workers=args.workers, scheduler=args.scheduler,
                                relative_tolerance=args.tolerance)
        if args.path is not None:
            cfg.path = args.path
        run = run_double_slider_study
    results, wall, pngs = run(args.output_dir, fmu=args.fmu, cfg=cfg,
                              progress=None if quiet else progress, log=log)
    log("")
    log(format_tables(results))
    log(f"\nstudy wall time {wall:.1f} s; wrote {Path(args.output_dir) / 'results.json'}, "
        f"trajectories_*.csv and {len(pngs)} PNG files")
    return 0


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="codesign", description="Control-structure co-design on FMUs with "
        "exact sensitivities.", epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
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
                          "Model Exchange if they fail), cs-dopri, cs-rosenbrock, or me "
                          "(fmpy's CVode)")
    sim.add_argument("--output-dir", default="results", metavar="DIR")
    sim.add_argument("--no-plot", action="store_true", help="skip the PNG")
    st = sub.add_parser("study", help="run a thesis study chain (double-slider, loader)",
                        description="Run a chained design study and write results.json, "
                        "trajectory CSVs and PNG plots.", epilog=STUDY_EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    st.add_argument("name", metavar="STUDY", help="study to run: " + ", ".join(STUDIES))
    st.add_argument("--output-dir", default="results/study", metavar="DIR")
    st.add_argument("--variant", default=None,
                    help="model variant to generate (default: lagrange-pd for the double "
                         "slider, minimal for the loader)")
    st.add_argument("--fmu", help="use this .fmu instead of generating one")
    st.add_argument("--method", default="SLSQP", choices=["SLSQP", "trust-constr"],
                    help="scipy solver (default SLSQP)")
    st.add_argument("--samples", type=int, default=32,
                    help="samples in the T-opt band, both ends included (default 32)")
    st.add_argument("--workers", type=int, default=None,
                    help="processes of the local pool for sampling (default: all cores)")
    st.add_argument("--scheduler", metavar="ADDRESS",
                    help="Dask scheduler address (tcp://host:port) for sampling")
    st.add_argument("--tolerance", type=float, default=None,
                    help="relative tolerance of the solver (default: double slider 1e-7 "
                         "on the embedded solvers, 1e-10 with --path me; loader 1e-8)")
    st.add_argument("--path", choices=PATHS, default=None,
                    help="how the FMU is simulated: auto (the FMU's embedded Dormand-Prince, "
                         "on a step failure its Rosenbrock method, then Model Exchange), "
                         "cs-dopri, cs-rosenbrock, or me (fmpy's CVode); default: auto for "
                         "the double slider, me for the loader (the faster, measured)")
    st.add_argument("--max-iterations", type=int, default=None, metavar="N",
                    help="loader: iterations per solve (default 100; fewer for a quick run)")
    st.add_argument("--quiet", action="store_true", help="print nothing but errors")
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 1

    from generator.errors import GeneratorError
    from .problem import ProblemError
    from .runner import FMUFileError, SimulationError
    out = Path(args.output_dir)
    existed = {p for p in [out, *out.parents] if p.exists()}
    try:
        if args.command == "study":
            return study_command(args)
        return simulate_command(args)
    except (GeneratorError, SimulationError, ProblemError, FMUFileError, ValueError, KeyError,
            FileNotFoundError, OSError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"codesign: error: {msg}", file=sys.stderr)
        _remove_empty_folders(out / "fmu", existed)   # a failed run leaves no empty folder
        _remove_empty_folders(out, existed)
        return 2


if __name__ == "__main__":
    sys.exit(main())
