"""Derivative cost: time per right-hand-side evaluation of each FMU, measured
in C and through Python, per simulation, and where the time goes.

  C driver      a small C program, written and compiled at run time in a
                temporary folder with the system compiler (never kept), that
                dlopens the FMU binary and times in a loop
                  eval     fmi2SetTime + fmi2SetContinuousStates + fmi2GetDerivatives
                  set      fmi2SetTime + fmi2SetContinuousStates only
                  cached   fmi2GetDerivatives with nothing changed (the FMI call itself)
                  outputs  eval, then fmi2GetReal of every output (what a recorder adds)
  Python        the same three calls through fmpy's wrappers and through bare
                ctypes, and a trivial ctypes call (fmi2GetVersion) as the
                per-call overhead, subtracted to give the model's share
  simulation    one fmpy CVode run (rtol 1e-8): wall time, the number of
                derivative evaluations (cProfile's call count of getDerivatives)
                and the share of the time spent in the model's C code
  profile       callgrind instruction counts of the C driver's eval loop per
                function (generated evaluate(), KKT factor/solve, dense LU, libm,
                FMI layer); cProfile's top Python functions of the fmpy run

    python benchmarks/derivative_cost.py [--quick] [--output-dir DIR] [--mechanisms a,b]
"""
from __future__ import annotations

import argparse
import cProfile
import ctypes
import json
import pstats
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import cached_fmu, write_json  # noqa: E402
from work_precision import MECHANISMS  # noqa: E402

from codesign.optimizer import FMURunner  # noqa: E402

QUICK = ["double_slider_lagrange_pd"]
FULL = [m for m in MECHANISMS if m != "chain_n16"]

DRIVER_C = r"""
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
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
    /* so guid resources nx n_iter mode [vr file] */
    if (argc < 7) { fprintf(stderr, "usage\n"); return 2; }
    const char *so = argv[1], *guid = argv[2], *res = argv[3];
    size_t nx = (size_t)atol(argv[4]);
    long n = atol(argv[5]);
    const char *mode = argv[6];
    void *h = dlopen(so, RTLD_NOW | RTLD_LOCAL);
    if (!h) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 2; }
    SYM(fmi2InstantiateTYPE *, fmi2Instantiate)
    SYM(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
    SYM(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
    SYM(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode)
    SYM(fmi2EnterContinuousTimeModeTYPE *, fmi2EnterContinuousTimeMode)
    SYM(fmi2NewDiscreteStatesTYPE *, fmi2NewDiscreteStates)
    SYM(fmi2GetContinuousStatesTYPE *, fmi2GetContinuousStates)
    SYM(fmi2SetContinuousStatesTYPE *, fmi2SetContinuousStates)
    SYM(fmi2SetTimeTYPE *, fmi2SetTime)
    SYM(fmi2GetDerivativesTYPE *, fmi2GetDerivatives)
    SYM(fmi2GetRealTYPE *, fmi2GetReal)
    SYM(fmi2FreeInstanceTYPE *, fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("driver", fmi2ModelExchange, guid, res, &cb, fmi2False, fmi2False);
    if (!c) { fprintf(stderr, "instantiate failed\n"); return 2; }
    fmi2EventInfo ev;
    if (fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning ||
        fmi2EnterInitializationMode(c) > fmi2Warning || fmi2ExitInitializationMode(c) > fmi2Warning ||
        fmi2NewDiscreteStates(c, &ev) > fmi2Warning || fmi2EnterContinuousTimeMode(c) > fmi2Warning) {
        fprintf(stderr, "initialisation failed\n"); return 2;
    }
    double *x = calloc(nx, sizeof(double)), *dx = calloc(nx, sizeof(double));
    fmi2GetContinuousStates(c, x, nx);
    size_t nvr = 0; fmi2ValueReference *vr = NULL; double *y = NULL;
    if (argc > 7) {
        FILE *f = fopen(argv[7], "r"); unsigned v;
        vr = malloc(100000 * sizeof(*vr));
        while (f && fscanf(f, "%u", &v) == 1) vr[nvr++] = v;
        if (f) fclose(f);
        y = malloc((nvr + 1) * sizeof(double));
    }
    double sink = 0, t0 = now();
    int m = !strcmp(mode, "eval") ? 0 : !strcmp(mode, "set") ? 1 : !strcmp(mode, "cached") ? 2 : 3;
    if (m == 2) { fmi2SetTime(c, 1e-3); fmi2SetContinuousStates(c, x, nx); fmi2GetDerivatives(c, dx, nx); }
    t0 = now();
    for (long k = 0; k < n; ++k) {
        if (m != 2) {
            fmi2SetTime(c, 1e-3 * (double)(k % 1000));
            fmi2SetContinuousStates(c, x, nx);
        }
        if (m != 1) {
            if (fmi2GetDerivatives(c, dx, nx) > fmi2Warning) { fprintf(stderr, "eval failed\n"); return 3; }
            sink += dx[k % nx];
        }
        if (m == 3) { fmi2GetReal(c, vr, nvr, y); sink += y[0]; }
    }
    double t = now() - t0;
    printf("{\"mode\": \"%s\", \"n\": %ld, \"seconds\": %.9g, \"ns_per_iteration\": %.6g, \"sink\": %g}\n",
           mode, n, t, 1e9 * t / n, sink * 0);
    fmi2FreeInstance(c);
    return 0;
}
"""


class Driver:
    """The compiled C driver and an unzipped FMU."""

    def __init__(self, fmu_path, workdir):
        import fmpy
        from codesign.generator.build import fmi2_header_dir, platform_folder, shared_library_suffix
        self.workdir = Path(workdir)
        self.exe = self.workdir / "driver"
        if not self.exe.exists():
            src = self.workdir / "driver.c"
            src.write_text(DRIVER_C)
            cc = shutil.which("cc") or shutil.which("gcc")
            proc = subprocess.run([cc, "-O2", "-std=c99", "-D_POSIX_C_SOURCE=199309L",
                                   f"-I{fmi2_header_dir()}", str(src), "-o", str(self.exe), "-ldl"],
                                  capture_output=True, text=True)
            if proc.returncode:
                raise RuntimeError(f"compiling the C driver failed: {proc.stderr[-2000:]}")
        self.unzip = Path(fmpy.extract(str(fmu_path), unzipdir=str(self.workdir / Path(fmu_path).stem)))
        md = fmpy.read_model_description(str(self.unzip))
        self.md = md
        ident = md.modelExchange.modelIdentifier
        self.so = self.unzip / "binaries" / platform_folder() / (ident + shared_library_suffix())
        self.nx = md.numberOfContinuousStates
        outputs = [v.valueReference for v in md.modelVariables
                   if v.causality == "output" and v.name.startswith(("d(", "der(")) is False
                   and v.valueReference is not None]
        self.vr_file = self.workdir / f"{ident}.vr"
        self.vr_file.write_text(" ".join(map(str, outputs)))
        self.n_outputs = len(outputs)

    def command(self, mode, n):
        return [str(self.exe), str(self.so), self.md.guid, (self.unzip / "resources").as_uri(),
                str(self.nx), str(n), mode, str(self.vr_file)]

    def time(self, mode, n):
        proc = subprocess.run(self.command(mode, n), capture_output=True, text=True, timeout=600)
        if proc.returncode:
            raise RuntimeError(f"driver {mode} failed: {proc.stderr[-500:]}")
        return json.loads(proc.stdout)["ns_per_iteration"]

    def callgrind(self, n):
        """Instruction counts per function (self cost) of n eval iterations."""
        if not shutil.which("valgrind"):
            return None
        out = self.workdir / f"callgrind.{self.so.stem}.out"
        proc = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                               *self.command("eval", n)], capture_output=True, text=True,
                              timeout=900)
        if proc.returncode or not out.exists():
            return None
        ann = subprocess.run(["callgrind_annotate", "--inclusive=no", str(out)],
                             capture_output=True, text=True).stdout
        total, rows = None, []
        for line in ann.splitlines():
            m = re.match(r"\s*([\d,]+)\s+(?:\([\s\d.%]+\)\s+)?(?:PROGRAM TOTALS|\S+:\S+.*)", line)
            if not m:
                continue
            ir = int(m.group(1).replace(",", ""))
            if "PROGRAM TOTALS" in line:
                total = ir
                continue
            fn = line.split(":", 1)[-1].split(" [")[0].strip()
            obj = line.split("[")[-1].rstrip("]").strip() if "[" in line else ""
            rows.append((fn, Path(obj).name, ir))
        return {"total_ir": total, "iterations": n,
                "functions": [{"function": f, "object": o, "ir": ir,
                               "ir_per_eval": ir / n} for f, o, ir in rows[:15]]}


def python_costs(fmu_path, n):
    """ns per evaluation through fmpy's wrappers and bare ctypes; trivial-call overhead."""
    from codesign.optimizer.scipy_driver import ScipyFMUIntegrator
    with ScipyFMUIntegrator(fmu_path) as s:
        s._initialise({}, 0.0, 1.0)
        fmu, comp, nx = s.fmu, s.fmu.component, s.nx
        x, dx = s._x, s._dx
        for k in range(200):                     # warm
            fmu.fmi2SetTime(comp, 1e-3 * k)
            fmu.fmi2SetContinuousStates(comp, x, nx)
            fmu.fmi2GetDerivatives(comp, dx, nx)
        t0 = time.perf_counter()
        for k in range(n):
            fmu.fmi2SetTime(comp, 1e-3 * (k % 1000))
            fmu.fmi2SetContinuousStates(comp, x, nx)
            fmu.fmi2GetDerivatives(comp, dx, nx)
        wrapped = (time.perf_counter() - t0) / n * 1e9
        dll = fmu.dll
        st, sx, gd = dll.fmi2SetTime, dll.fmi2SetContinuousStates, dll.fmi2GetDerivatives
        st.argtypes = [ctypes.c_void_p, ctypes.c_double]
        sx.argtypes = gd.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t]
        st.restype = sx.restype = gd.restype = ctypes.c_int
        cp, xp, dxp = ctypes.c_void_p(comp), ctypes.cast(x, ctypes.c_void_p), ctypes.cast(dx, ctypes.c_void_p)
        for k in range(200):                     # warm
            st(cp, 1e-3 * k)
            sx(cp, xp, nx)
            gd(cp, dxp, nx)
        t0 = time.perf_counter()
        for k in range(n):
            st(cp, 1e-3 * (k % 1000))
            sx(cp, xp, nx)
            gd(cp, dxp, nx)
        bare = (time.perf_counter() - t0) / n * 1e9
        gv = dll.fmi2GetVersion
        gv.argtypes, gv.restype = [], ctypes.c_char_p
        t0 = time.perf_counter()
        for _ in range(n):
            gv()
        trivial = (time.perf_counter() - t0) / n * 1e9
    return dict(fmpy_wrappers_ns=wrapped, bare_ctypes_ns=bare, trivial_call_ns=trivial,
                model_share_ns=bare - 3 * trivial)


def simulation_profile(fmu_path, rtol=1e-8):
    with FMURunner(fmu_path) as r:
        r.simulate(relative_tolerance=rtol)              # warm
        t0 = time.perf_counter()
        r.simulate(relative_tolerance=rtol)
        wall = time.perf_counter() - t0
        prof = cProfile.Profile()
        prof.enable()
        r.simulate(relative_tolerance=rtol)
        prof.disable()
    stats = pstats.Stats(prof)
    n_eval = 0
    top = []
    for (file, line, fn), (cc, nc, tt, ct, _) in stats.stats.items():
        if fn == "getDerivatives" and file.endswith("fmi2.py"):
            n_eval += nc
        top.append((tt, nc, f"{Path(file).name}:{fn}"))
    top.sort(reverse=True)
    return dict(wall_s=wall, derivative_evaluations=n_eval,
                python_top=[{"function": f, "calls": nc, "self_s": tt} for tt, nc, f in top[:8]],
                profiled_total_s=stats.total_tt)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smoke run: the Lagrangian double slider")
    parser.add_argument("--output-dir", default="results/benchmarks/derivative_cost")
    parser.add_argument("--fmu-cache", help="folder of cached FMUs (default OUTPUT/fmus)")
    parser.add_argument("--mechanisms", help=f"comma list of {', '.join(MECHANISMS)}")
    parser.add_argument("--no-callgrind", action="store_true")
    args = parser.parse_args(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.fmu_cache) if args.fmu_cache else out / "fmus"
    names = ([n.strip() for n in args.mechanisms.split(",")] if args.mechanisms
             else (QUICK if args.quick else FULL))
    rows = []
    with tempfile.TemporaryDirectory(prefix="derivative_cost_") as tmp:
        for name in names:
            model_file, variant = MECHANISMS[name]
            for sel in ("none", "all"):
                fmu = cached_fmu(model_file, variant, sel, cache,
                                 log=lambda m: print(m, file=sys.stderr, flush=True))
                print(f"{name} ({sel}) ...", file=sys.stderr, flush=True)
                drv = Driver(fmu.path, tmp)
                probe = drv.time("eval", 200)
                n = int(min(200000, max(2000, 0.5e9 / max(probe, 1.0)))) // (10 if args.quick else 1)
                row = dict(mechanism=name, sensitivities=sel, n_states=fmu.n_states,
                           n_outputs=drv.n_outputs, iterations=n)
                for mode in ("eval", "set", "cached", "outputs"):
                    row[f"c_{mode}_ns"] = drv.time(mode, n)
                row["c_outputs_extra_ns"] = row["c_outputs_ns"] - row["c_eval_ns"]
                row.update(python_costs(fmu.path, max(500, n // 20)))
                row.update(simulation_profile(fmu.path))
                row["model_share_of_simulation"] = (row["derivative_evaluations"] * row["c_eval_ns"]
                                                    * 1e-9 / row["wall_s"])
                if not args.no_callgrind and (sel == "all" or args.quick):
                    row["callgrind"] = drv.callgrind(max(20, min(2000, int(2e7 / max(probe, 1)))))
                rows.append(row)
    header = (f"{'mechanism':28s} {'sens':4s} {'states':>6s} {'C eval us':>9s} {'set us':>7s} "
              f"{'FMI call':>8s} {'+outputs':>8s} {'py fmpy':>8s} {'py ctypes':>9s} "
              f"{'ctypes/call':>11s} {'sim ms':>8s} {'evals':>6s} {'model %':>7s}")
    print("time per derivative evaluation (us, C driver unless marked py), per CVode rtol 1e-8 simulation")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r['mechanism']:28s} {r['sensitivities']:4s} {r['n_states']:6d} "
              f"{r['c_eval_ns'] / 1e3:9.2f} {r['c_set_ns'] / 1e3:7.3f} {r['c_cached_ns'] / 1e3:8.3f} "
              f"{r['c_outputs_extra_ns'] / 1e3:8.2f} {r['fmpy_wrappers_ns'] / 1e3:8.2f} "
              f"{r['bare_ctypes_ns'] / 1e3:9.2f} {r['trivial_call_ns'] / 1e3:11.3f} "
              f"{r['wall_s'] * 1e3:8.2f} {r['derivative_evaluations']:6d} "
              f"{100 * r['model_share_of_simulation']:6.1f}%")
    for r in rows:
        cg = r.get("callgrind")
        if cg and cg.get("total_ir"):
            print(f"\ncallgrind, {r['mechanism']} ({r['sensitivities']}): "
                  f"{cg['total_ir'] / cg['iterations']:.0f} instructions per evaluation (whole run / n)")
            for f in cg["functions"][:8]:
                print(f"  {f['ir'] / cg['total_ir'] * 100:5.1f}%  {f['ir_per_eval']:10.0f} Ir/eval  "
                      f"{f['function'][:60]} [{f['object']}]")
        print(f"python side of the fmpy run, {r['mechanism']} ({r['sensitivities']}), self time:")
        for f in r["python_top"][:5]:
            print(f"  {f['self_s'] * 1e3:8.2f} ms  {f['calls']:7d} calls  {f['function']}")
    write_json(out / "results.json", {"quick": args.quick, "rows": rows})
    _plot(rows, out / "derivative_cost.png")
    print(f"wrote {out / 'results.json'} and {out / 'derivative_cost.png'}")
    return 0


def _plot(rows, path):
    fig = figure(rows)
    import matplotlib.pyplot as plt
    fig.savefig(path, dpi=100)
    plt.close(fig)


def figure(rows):
    """The time per derivative evaluation against the number of states: the C
    evaluation and the call through fmpy, without and with sensitivities."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    for sel, marker in (("none", "o"), ("all", "s")):
        rs = sorted((r for r in rows if r["sensitivities"] == sel), key=lambda r: r["n_states"])
        if not rs:
            continue
        x = [r["n_states"] for r in rs]
        ax.loglog(x, [r["c_eval_ns"] / 1e3 for r in rs], marker + "-", label=f"C eval, sens {sel}")
        ax.loglog(x, [r["fmpy_wrappers_ns"] / 1e3 for r in rs], marker + "--",
                  label=f"through fmpy, sens {sel}")
    ax.set(xlabel="states", ylabel="us per derivative evaluation", title="derivative cost")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return fig


if __name__ == "__main__":
    sys.exit(main())
