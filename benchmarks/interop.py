"""Interoperability: every shipped FMU through each independent FMI importer
found on this machine, compared with fmpy.

    python benchmarks/interop.py [--quick] [--output-dir DIR] [--results-file FILE]
                                 [--fmu-cache DIR]

The importers (none is required; a missing one is reported, not an error):

  fmusim      the C fmusim of the Modelica Reference-FMUs (CVODE for ME)
  fmusim-rs   the Rust fmusim of modelica/fmusim
  fmuCheck    the FMU Compliance Checker (FMI Library; ME by forward Euler)
  OMSimulator OpenModelica's OMSimulator
  fmutool     fmu-manipulation-toolbox (checks the FMU; it does not simulate)

They are looked up on PATH and in ~/.cache/fmi-importers/bin.  Each runs each
FMU through Model Exchange and Co-Simulation to its stop time with outputs
every 0.01 s; the result is compared with fmpy's CVode (Model Exchange, rtol
1e-10) on the same grid: the largest difference of the compared signals (the
FMU's states, and its cost J where it has one), each relative to its size.
The table says per importer, FMU and interface: ok (with that difference),
failed (with the tool's message), or missing.  --quick: the double slider's
Lagrangian and multibody FMUs only.  --fmu-cache DIR takes the FMUs from
that cache folder (benchmarks/_common.py's cached_fmu; the test suite passes
its session's), else each is generated into a temporary folder.  Writes
DIR/results.json, a plot, and with --results-file a Markdown record
(command, date, machine, versions).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))



def machine_info():
    """Where and when a record was made."""
    import platform
    from datetime import datetime, timezone
    import fmpy
    return {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.platform()}",
            "python": platform.python_version(), "fmpy": fmpy.__version__}

STOP_DT = 0.01
FMUS = [("double_slider", "lagrange-pd"), ("double_slider", "multibody-pd"),
        ("double_slider", "multibody-minimal-pd"), ("slider_crank", "pd"), ("chain", "n2"),
        ("loader", "minimal")]
QUICK = FMUS[:2]
CACHE_BIN = Path.home() / ".cache" / "fmi-importers" / "bin"


def find(*names):
    for n in names:
        p = shutil.which(n) or (str(CACHE_BIN / n) if (CACHE_BIN / n).exists() else None)
        if p:
            return p
    return None


def version_of(exe, *args):
    try:
        out = subprocess.run([exe, *args], capture_output=True, text=True, timeout=30)
        text = (out.stdout + out.stderr).strip().splitlines()
        return text[0][:80] if text else "?"
    except (OSError, subprocess.TimeoutExpired):
        return "?"


# ---- the importers: how each is run, and where its result goes ---------------------------

def fmusim_cmd(exe, fmu, interface, out, stop):
    cmd = [exe, "--interface-type", interface, "--stop-time", repr(stop), "--output-interval",
           repr(STOP_DT), "--output-file", str(out), "--tolerance", "1e-8"]
    if interface == "me":
        cmd += ["--solver", "cvode"]
    return cmd + [str(fmu)]


def fmusim_rs_cmd(exe, fmu, interface, out, stop):
    return [exe, "simulate", "--interface-type", interface, "--stop-time", repr(stop),
            "--output-interval", repr(STOP_DT), "--tolerance", "1e-8", "--set-tolerance",
            "--output-file", str(out), str(fmu)]


def fmucheck_cmd(exe, fmu, interface, out, stop):
    # ME by forward Euler: a small step, outputs on the 0.01 s grid
    h = 1e-5 if interface == "me" else STOP_DT
    return [exe, "-k", interface, "-s", repr(stop), "-h", repr(h),
            "-n", str(int(round(stop / STOP_DT))), "-o", str(out), "-l", "2", str(fmu)]


def omsimulator_cmd(exe, fmu, interface, out, stop):
    return [exe, f"--mode={interface}", f"--stopTime={stop!r}", f"--intervals="
            f"{int(round(stop / STOP_DT))}", f"--resultFile={out}", "--tolerance=1e-8",
            "--stripRoot=true", f"--tempDir={Path(out).parent / 'oms'}", str(fmu)]


TOOLS = [
    ("fmusim", ("fmusim",), fmusim_cmd, ("--version",)),
    ("fmusim-rs", ("fmusim-rs",), fmusim_rs_cmd, ("--version",)),
    ("fmuCheck", ("fmuCheck", "fmuCheck.linux64"), fmucheck_cmd, ("-v",)),
    ("OMSimulator", ("OMSimulator",), omsimulator_cmd, ("--version",)),
]


def read_csv(path):
    """{column: array} of a result CSV (quoted names allowed)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header = [h.strip().strip('"') for h in rows[0]]
    data = np.array([[float(x) for x in r] for r in rows[1:] if r], dtype=float)
    return {h: data[:, k] for k, h in enumerate(header)}


def compared_signals(md):
    states = [d.variable.derivative.name for d in md.derivatives]
    names = [s for s in states if not s.startswith("d(")][:6]
    if "J" in {v.name for v in md.modelVariables} and "J" not in names:
        names.append("J")
    return names


def difference(result, ref, names):
    t = result.get("time", result.get("Time"))
    # OMSimulator may prefix a column with the model's path (model.root.x)
    result = {**{k.rsplit(".", 1)[-1]: v for k, v in result.items() if "." in k
                 and not k.rsplit(".", 1)[-1][:1].isdigit()}, **result}
    # compare on the reference's grid only (an importer may add its own points,
    # where interpolating the reference would add an error of its own)
    k = np.rint(t / STOP_DT)
    on_grid = np.abs(t / STOP_DT - k) < 1e-6
    idx = k[on_grid].astype(int)
    keep = idx < len(ref["time"])
    worst, where = 0.0, None
    for n in names:
        if n not in result:
            continue
        size = max(float(np.max(np.abs(ref[n]))), 1e-12)
        d = float(np.max(np.abs(result[n][on_grid][keep] - ref[n][idx[keep]]))) / size
        if d > worst:
            worst, where = d, n
    return worst, where


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="two FMUs only (see above)")
    parser.add_argument("--output-dir", default="results/benchmarks/interop",
                        help="where results.json and the plot go (default: %(default)s)")
    parser.add_argument("--results-file", help="also write a Markdown record here")
    parser.add_argument("--timeout", type=float, default=300,
                        help="seconds allowed per importer run (default: %(default)s)")
    parser.add_argument("--fmu-cache", help="folder of cached FMUs (default: generate each "
                                            "into a temporary folder)")
    args = parser.parse_args(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    import fmpy
    from codesign.generator.build import generate_fmu
    from codesign.generator.loading import load_model

    tools = [(name, find(*exes), cmd, vargs) for name, exes, cmd, vargs in TOOLS]
    fmutool = find("fmutool")
    versions = {name: (version_of(exe, *vargs) if exe else "missing")
                for name, exe, _, vargs in tools}
    versions["fmutool"] = version_of(fmutool, "-h") if fmutool else "missing"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for model, variant in (QUICK if args.quick else FMUS):
            if args.fmu_cache:
                from _common import cached_fmu
                fmu = cached_fmu(ROOT / "fmus" / f"{model}.py", variant, "all",
                                 args.fmu_cache).path
            else:
                fmu = generate_fmu(load_model(model, variant), sensitivities="all",
                                   output_dir=Path(tmp) / "fmus").path
            md = fmpy.read_model_description(str(fmu))
            stop = float(md.defaultExperiment.stopTime)
            names = compared_signals(md)
            ref = fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange", stop_time=stop,
                                    relative_tolerance=1e-10, output_interval=STOP_DT,
                                    output=names)
            ref = {n: np.asarray(ref[n]) for n in ref.dtype.names}
            label = f"{model} {variant}"
            if fmutool:
                proc = subprocess.run([fmutool, "-input", str(fmu), "-check"],
                                      capture_output=True, text=True, timeout=args.timeout)
                text = proc.stdout + proc.stderr
                bad = proc.returncode != 0 or "ERROR" in text
                rows.append(dict(tool="fmutool", fmu=label, interface="check",
                                 status="failed" if bad else "ok", difference=None,
                                 signal=None, seconds=None,
                                 message=text.strip().splitlines()[-1][:200] if bad else ""))
            for name, exe, cmd, _ in tools:
                for interface in ("me", "cs"):
                    if exe is None:
                        rows.append(dict(tool=name, fmu=label, interface=interface,
                                         status="missing", difference=None, signal=None,
                                         seconds=None, message=""))
                        continue
                    result_file = Path(tmp) / f"{name}_{model}_{variant}_{interface}.csv"
                    t0 = time.perf_counter()
                    try:
                        proc = subprocess.run(cmd(exe, fmu, interface, result_file, stop),
                                              capture_output=True, text=True,
                                              timeout=args.timeout, cwd=tmp)
                        seconds = time.perf_counter() - t0
                        ok = proc.returncode == 0 and result_file.is_file()
                        message = "" if ok else (proc.stderr or proc.stdout).strip()[-200:]
                    except subprocess.TimeoutExpired:
                        ok, seconds, message = False, args.timeout, "timed out"
                    diff = where = None
                    if ok:
                        try:
                            diff, where = difference(read_csv(result_file), ref, names)
                        except (ValueError, IndexError, KeyError) as exc:
                            ok, message = False, f"unreadable result: {exc}"
                    rows.append(dict(tool=name, fmu=label, interface=interface,
                                     status="ok" if ok else "failed", difference=diff,
                                     signal=where, seconds=seconds, message=message))
    print(f"{'importer':12s}{'FMU':34s}{'iface':>6s}{'status':>9s}{'difference':>12s}  signal")
    for r in rows:
        d = f"{r['difference']:.2e}" if r["difference"] is not None else ""
        print(f"{r['tool']:12s}{r['fmu']:34s}{r['interface']:>6s}{r['status']:>9s}{d:>12s}  "
              f"{r['signal'] or r['message'][:60]}")
    record = {"machine": machine_info(), "versions": versions, "rows": rows,
              "quick": args.quick, "command": " ".join(["python", "benchmarks/interop.py",
                                                        *(argv or sys.argv[1:])])}
    (out / "results.json").write_text(json.dumps(record, indent=2))
    png = _plot(rows, out / "interop.png")
    if args.results_file:
        _write_record(Path(args.results_file), record)
    print(f"wrote {out / 'results.json'}, {png}" + (f", {args.results_file}"
                                                     if args.results_file else ""))
    return 0


def _plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    done = [r for r in rows if r["status"] == "ok" and r["difference"] is not None]
    fig, ax = plt.subplots(figsize=(10, 4.5), constrained_layout=True)
    labels = [f"{r['tool']} {r['interface']}\n{r['fmu']}" for r in done]
    ax.bar(range(len(done)), [max(r["difference"], 1e-16) for r in done])
    ax.set_yscale("log")
    ax.set_xticks(range(len(done)), labels, rotation=90, fontsize=6)
    ax.set(ylabel="largest relative difference to fmpy", title="FMUs through other importers")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _write_record(path, record):
    m = record["machine"]
    lines = ["# Interoperability", "", f"- command: `{record['command']}`",
             f"- date: {m['date']}", f"- machine: {m['machine']}",
             f"- python {m['python']}, fmpy {m['fmpy']}",
             "- importers: " + "; ".join(f"{k}: {v}" for k, v in record["versions"].items()),
             "", "| importer | FMU | interface | status | difference to fmpy | signal or message |",
             "|---|---|---|---|---:|---|"]
    for r in record["rows"]:
        d = f"{r['difference']:.2e}" if r["difference"] is not None else ""
        lines.append(f"| {r['tool']} | {r['fmu']} | {r['interface']} | {r['status']} | {d} | "
                     f"{(r['signal'] or r['message'] or '').replace('|', '/')[:120]} |")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
