"""codesign: the command line of the optimiser layer.

Subcommands:
  simulate   generate a model's FMU (or take an .fmu), simulate it with fmpy,
             print a summary, write trajectories (CSV), a summary (JSON) and
             a plot (PNG)
"""
from __future__ import annotations

import argparse
import json
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

EPILOG = textwrap.dedent("""\
    examples:
      codesign simulate double_slider --variant lagrange-pd --output-dir results
      codesign simulate build/double_slider_lagrange_pd.fmu --set L=1.2 --set Kp=200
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
    from .runner import FMURunner

    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if str(args.model).endswith(".fmu"):
        fmu_path = Path(args.model)
        gen_s = 0.0
    else:
        model = load_model(args.model, args.variant)
        built = generate_fmu(model, sensitivities=args.sensitivities,
                             output_dir=out / "fmu")
        fmu_path = built.path
        gen_s = time.perf_counter() - t0
        print(f"generated {fmu_path} ({built.n_states} states, {built.n_outputs} outputs) "
              f"in {gen_s:.2f} s")
    with FMURunner(fmu_path) as runner:
        names = [v.name for v in runner.model_description.modelVariables
                 if v.causality == "output"]
        t1 = time.perf_counter()
        res = runner.simulate(_parse_assignments(args.set), outputs=names,
                              relative_tolerance=args.tolerance)
        sim_s = time.perf_counter() - t1
        design = {n: float(v.start) for n, v in runner.design_variables.items()}
    _write_csv(out / "trajectories.csv", res)
    final = {n: float(res[n][-1]) for n in res.dtype.names if n != "time"}
    summary = {"fmu": str(fmu_path), "generation_s": gen_s, "simulation_s": sim_s,
               "design": design, "set": _parse_assignments(args.set),
               "final_values": final}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"simulated 0 .. {res['time'][-1]:g} s with fmpy CVode in {sim_s * 1e3:.1f} ms, "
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
                     help="relative tolerance of CVode (default: the FMU's)")
    sim.add_argument("--output-dir", default="results", metavar="DIR")
    sim.add_argument("--no-plot", action="store_true", help="skip the PNG")
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 1

    from generator.errors import GeneratorError
    from .runner import SimulationError
    try:
        return simulate_command(args)
    except (GeneratorError, SimulationError, ValueError, KeyError, FileNotFoundError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"codesign: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
