"""Work-precision benchmark: wall time per simulation against its error, for
every solver path that drives the project's FMUs, with CasADi as a peer.

For each mechanism:

  reference   scipy DOP853 at rtol 1e-13 on the FMU's right-hand side (an
              independent path: ScipyFMUIntegrator through fmi2SetTime /
              fmi2SetContinuousStates / fmi2GetDerivatives), checked against
              the same at 1e-12 (the reference's own error is printed)
  our paths   fmpy CVode (rtol 1e-4 .. 1e-10), fmpy fixed-step Euler (a few
              steps; fmpy steps Euler from output point to output point, so
              its output interval is the step), scipy RK45, DOP853, Radau, BDF, LSODA through FMI,
              the FMU's embedded Dormand-Prince, DOP853, Adams and Rosenbrock (Co-Simulation); each on
              the FMU with all sensitivities and on the one without
  peer        CasADi on the same symbolic equations (codesign.generator.closed_loop), in
              its best form (casadi_peer.py: the multibody KKT system through
              the Schur complement in SX, compiled to C): cvodes BDF and Adams,
              idas, fixed-step rk4; with sensitivities: the integrator's forward
              sensitivities ("fsens"), and the sensitivity ODE written out with
              CasADi's AD and integrated with the states ("augmented")

Errors are the largest error over the output grid (101 points) and over the
signals, each signal divided by its scale; states and sensitivities
separately.  Two scales, both reported:
  size        the signal's largest |value| in the reference, at least 1e-3 of
              its nominal (strict: a sensitivity that stays near zero must be
              resolved relative to its own tiny size);
  nominal     the larger of that size and the nominal the FMU declares for the
              variable: the scale importers and the embedded solvers give
              their absolute tolerance (atol_i = rtol * nominal_i), as CVODES
              scales a sensitivity's tolerance by its parameter's scale.
The table's errors and the plots use "size"; the sens/state check and the
CasADi ratios are printed in both.  Times are the least of warm runs, of
every path alike (a run's own setup, such as fmpy's reset and
initialisation, included; building CasADi functions not): the floor's cost
of one evaluation is the least of its runs too, so a ratio compares
undisturbed times (on a shared machine the median of a small model's runs
moved by up to 2x from one run of the benchmark to the next).

Reported: the table per mechanism, the ratio of each of our paths to CasADi's
best mode at matched error (states: FMUs without sensitivities vs CasADi
without; states + sensitivities: max of both errors), and the check
"sensitivities are as accurate as states": sensitivity error / state error
per run, which should stay within 10, in both scales (a run whose error is
below the reference's own is counted apart: it measures the reference).

The floor: at each error target, the fewest right-hand-side evaluations any
path of the benchmark needed to reach it (scipy's RK45, DOP853, Radau, BDF,
LSODA through FMI and the FMU's Dormand-Prince, DOP853 and Adams, interpolated on
each path's work-precision front) times our C cost of one evaluation; our
fastest path's time over it is printed per target (our rows are timed in
three rounds, the last after the CasADi peer's runs on the mechanism, and
the C cost is the least of measurements beside every round: a slow spell of a
shared machine does not set either), with the evaluations of
every counted path at matched error and where DOP853 overtakes
Dormand-Prince.  (A path's time over its own evaluations is its "overhead".)
--record writes these tables, and how the run was made, to
benchmarks/results/work_precision.md and .json.

    python benchmarks/work_precision.py [--quick] [--output-dir DIR]
        [--mechanisms a,b] [--with-n16] [--no-casadi] [--record]
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (ROOT, cached_fmu, fmt, least_time, run_metadata,  # noqa: E402
                     scaled_error, signal_scales, time_at_error, write_json, write_record)

from codesign.optimizer import FMURunner, SimulationError  # noqa: E402
from codesign.optimizer.scipy_driver import ScipyFMUIntegrator  # noqa: E402

import casadi_peer  # noqa: E402

MECHANISMS = {
    "double_slider_lagrange_pd": ("fmus/double_slider.py", "lagrange-pd"),
    "double_slider_multibody_pd": ("fmus/double_slider.py", "multibody-pd"),
    "double_slider_multibody_minimal_pd": ("fmus/double_slider.py", "multibody-minimal-pd"),
    "chain_n2": ("fmus/chain.py", "n2"),
    "chain_n4": ("fmus/chain.py", "n4"),
    "chain_n8": ("fmus/chain.py", "n8"),
    "chain_n16": ("fmus/chain.py", "n16"),
    "slider_crank_pd": ("fmus/slider_crank.py", "pd"),
    "loader": ("fmus/loader.py", "nominal"),
    "loader_minimal": ("fmus/loader.py", "minimal"),
}
# the CasADi peer of a minimal-coordinate form: the maximal form (see peer_start)
PEER_VARIANT = {"double_slider_multibody_minimal_pd": "multibody-pd",
                "loader_minimal": "nominal"}
QUICK = ["double_slider_lagrange_pd"]
FULL = [m for m in MECHANISMS if m != "chain_n16"]
SCIPY_METHODS = ["RK45", "DOP853", "Radau", "BDF", "LSODA"]
TARGETS = [1e-4, 1e-6, 1e-8, 1e-10]
# CasADi's C of the sensitivity ODE grows fast with the KKT unknowns: gcc -O2
# compiles chain N = 4's (20 unknowns) in a minute and had not finished chain
# N = 8's (40) after 10 minutes and 6 GB; beyond this the peer runs CasADi's
# SX virtual machine, uncompiled (the record says which)
JIT_MAX_UNKNOWNS = 24
SLOW_RUN_S = 20.0     # a path whose single run takes longer is not tightened further
RETIMED_BELOW_S = 0.25   # our rows timed again later (Retimer) if a run is shorter


def log(msg):
    print(msg, file=sys.stderr, flush=True)


class Mechanism:
    """FMUs, reference and scales of one mechanism."""

    def __init__(self, name, cache, n_points, ref_rtol, check_rtol):
        model_file, variant = MECHANISMS[name]
        self.name, self.model_file, self.variant = name, model_file, variant
        self.fmu = {sel: cached_fmu(model_file, variant, sel, cache, log=log)
                    for sel in ("all", "none")}
        self.scipy = {sel: ScipyFMUIntegrator(f.path) for sel, f in self.fmu.items()}
        md = self.scipy["all"].md
        self.stop = float(md.defaultExperiment.stopTime)
        self.grid = np.linspace(0.0, self.stop, n_points)
        self.interval = self.stop / (n_points - 1)
        names = self.scipy["all"].state_names
        self.names = names
        self.nb = sum(1 for n in names if not n.startswith("d("))
        self.base_names = names[:self.nb]
        self.design = [n.split("/d(", 1)[1][:-1] for n in names[self.nb::self.nb]]
        assert self.scipy["none"].state_names == self.base_names, "state order differs"
        nominals = self.scipy["all"].nominals()
        log(f"{name}: reference (DOP853 rtol {ref_rtol:g}) ...")
        t0 = time.perf_counter()
        self.ref = self.scipy["all"].simulate(self.grid, method="DOP853", rtol=ref_rtol)
        self.ref_s = time.perf_counter() - t0
        self.ref_evaluations = self.scipy["all"].evaluations
        check = self.scipy["all"].simulate(self.grid, method="DOP853", rtol=check_rtol)
        self.scale_x = signal_scales(self.ref[:, :self.nb], nominals[:self.nb])
        self.scale_s = signal_scales(self.ref[:, self.nb:], nominals[self.nb:])
        # the FMU's own scale: a signal smaller than its nominal is measured against it
        self.scale_x_nominal = signal_scales(self.ref[:, :self.nb], nominals[:self.nb], 1.0)
        self.scale_s_nominal = signal_scales(self.ref[:, self.nb:], nominals[self.nb:], 1.0)
        # the reference's own error (against its check), in each scale
        self.ref_errors = {scale: self.errors(check, scale) for scale in ("size", "nominal")}
        self.ref_error = self.ref_errors["size"]
        self.ref_rtol, self.check_rtol = ref_rtol, check_rtol

    def errors(self, X, scale="size"):
        """(state error, sensitivity error or None) of a trajectory on the grid."""
        sx, ss = ((self.scale_x, self.scale_s) if scale == "size" else
                  (self.scale_x_nominal, self.scale_s_nominal))
        ex = scaled_error(X[:, :self.nb], self.ref[:, :self.nb], sx)
        es = scaled_error(X[:, self.nb:], self.ref[:, self.nb:], ss) \
            if X.shape[1] > self.nb else None
        return ex, es

    def error_fields(self, X):
        """The row fields of both scales' errors (see the module docstring)."""
        out = {}
        for scale, suffix in (("size", ""), ("nominal", "_nominal")):
            ex, es = self.errors(X, scale)
            out.update({f"state_error{suffix}": ex, f"sens_error{suffix}": es,
                        f"sens_over_state{suffix}": (es / ex) if es is not None and ex > 0
                        else None})
        return out

    def on_grid(self, res, names):
        t = res["time"]
        X = np.column_stack([res[n] for n in names])
        if len(t) == len(self.grid) and np.allclose(t, self.grid, rtol=0, atol=1e-9 * self.stop):
            return X
        return np.column_stack([np.interp(self.grid, t, X[:, i]) for i in range(X.shape[1])])

    def close(self):
        for s in self.scipy.values():
            s.close()


def our_paths(quick, n_states):
    """(path label, list of (knob label, knob value, kind))."""
    cvode_tols = [1e-4, 1e-6, 1e-8] if quick else [1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10]
    scipy_tols = [1e-4, 1e-6, 1e-8] if quick else [1e-4, 1e-6, 1e-8, 1e-10]
    substeps = [1, 10] if quick else ([1, 10, 100] if n_states <= 150 else [1, 10])
    paths = [("fmpy CVode", [(t, "cvode") for t in cvode_tols]),
             ("fmpy Euler", [(k, "euler") for k in substeps])]
    # scipy's DOP853 as far as the FMU's own solvers: the evaluations of the two
    # DOP853 at matched error down to 1e-10
    paths += [(f"scipy {m}", [(t, m) for t in scipy_tols
                              + ([1e-11, 1e-12] if m == "DOP853" and not quick else [])])
              for m in SCIPY_METHODS]
    # the FMU's own solvers through Co-Simulation (all in C), timed as the optimiser's
    # runner calls them, down to 1e-12 in the full run: the error targets go down
    # to 1e-10
    cs_tols = scipy_tols if quick else scipy_tols + [1e-11, 1e-12]
    paths += [("FMU Dormand-Prince (co-sim)", [(t, "cs-dopri") for t in cs_tols]),
              ("FMU DOP853 (co-sim)", [(t, "cs-dop853") for t in cs_tols]),
              ("FMU Adams (co-sim)", [(t, "cs-adams") for t in cs_tols]),
              ("FMU Rosenbrock (co-sim)", [(t, "cs-rosenbrock") for t in cs_tols])]
    return paths


class CCost:
    """Seconds per fmi2SetTime + SetContinuousStates + GetDerivatives of one
    FMU, timed in C (benchmarks/derivative_cost.py's driver, compiled once):
    the least of a few runs of ~10 ms each, since a floor is what an
    evaluation costs undisturbed.  run_ours measures it beside every one of
    its embedded-solver rows and keeps the least.  measure() is None if the
    driver cannot be built (a missing compiler etc.)."""

    def __init__(self, fmu_path):
        import tempfile
        self._tmp = tempfile.TemporaryDirectory()
        self.driver, self.n = None, 2000
        try:
            from derivative_cost import Driver
            self.driver = Driver(fmu_path, self._tmp.name)
            probe_ns = self.driver.time("eval", 2000)
            self.n = max(2000, int(1e7 / max(probe_ns, 1.0)))
        except Exception as exc:   # report, do not stop the benchmark
            log(f"  C cost per evaluation not measured ({exc})")

    def measure(self, repeats=3):
        if self.driver is None:
            return None
        return min(self.driver.time("eval", self.n) for _ in range(repeats)) * 1e-9

    def close(self):
        self._tmp.cleanup()


class Retimer:
    """Our short rows of one FMU timed again in later rounds, keeping the least
    of each: a row's runs spread over minutes, not the seconds a slow spell of
    the shared machine can cover (in one run a small model's rows came out 1.4x
    high, in another 1.6x at two tolerances), with the C cost measured beside
    every round.  `finish` closes the FMU's runners and sets each row's
    overhead, its time over its own evaluations x the least C cost."""

    def __init__(self, retimed, costs, c_cost, runners):
        self.retimed, self.costs, self.c_cost, self.runners = retimed, costs, c_cost, runners

    def round(self):
        for row, fn in self.retimed:
            if row["time_s"] < RETIMED_BELOW_S:
                t, n, _ = least_time(fn, budget_s=0.5)
                row.update(time_s=min(row["time_s"], t), runs=row["runs"] + n)
            if self.c_cost:
                self.costs.append(self.c_cost.measure())

    def finish(self):
        for r in self.runners:
            r.close()
        if self.c_cost:
            self.c_cost.close()
        cost = min((c for c in self.costs if c), default=None)
        if cost:
            # the overhead of the path (the floor of the benchmark is floors() below)
            for row, _ in self.retimed:
                row.update(c_cost_s=cost,
                           overhead=row["time_s"] / (row["rhs_evaluations"] * cost))


def run_ours(mech, selection, quick):
    """Every path of ours on one FMU; returns (rows, the Retimer of its
    embedded-solver rows, which the caller runs again later and finishes)."""
    fmu = mech.fmu[selection]
    names = mech.names if selection == "all" else mech.base_names
    scipy = mech.scipy[selection]
    rows = []
    cs_runners = {}
    c_cost = None
    retimed, costs = [], []          # our rows with their runs; C costs measured
    with FMURunner(fmu.path) as runner:
        for label, knobs in our_paths(quick, fmu.n_states):
            for knob, kind in knobs:
                if kind.startswith("cs-"):
                    if kind not in cs_runners:
                        try:
                            cs_runners[kind] = FMURunner(fmu.path, path=kind)
                        except ValueError as exc:      # no embedded solvers in this FMU
                            log(f"  {label}: {exc}")
                            break
                    if c_cost is None:
                        c_cost = CCost(fmu.path)

                    # the states only, as a user's run records them; the count of
                    # evaluations is read once afterwards (as an output it cost a
                    # small model's run a tenth more)
                    def fn(tol=knob, r=cs_runners[kind]):
                        return r.simulate(outputs=names, relative_tolerance=tol,
                                          output_interval=mech.interval)
                    knob_label = f"rtol {knob:g}"
                elif kind == "cvode":
                    def fn(tol=knob):
                        return runner.simulate(outputs=names, relative_tolerance=tol,
                                               output_interval=mech.interval)
                    knob_label = f"rtol {knob:g}"
                elif kind == "euler":
                    h = mech.interval / knob

                    # fmpy's Model Exchange loop steps Euler from one output point to
                    # the next (step_size is only checked), so the step is the interval
                    def fn(h=h):
                        return runner.simulate(outputs=names, solver="Euler", step_size=h,
                                               output_interval=h)
                    knob_label = f"h {h:.3g}"
                else:
                    def fn(tol=knob, method=kind):
                        return scipy.simulate(mech.grid, method=method, rtol=tol)
                    knob_label = f"rtol {knob:g}"
                row = dict(path=label, fmu=selection, knob=knob_label, n_states=fmu.n_states)
                if kind != "euler":
                    row["rtol"] = knob
                try:
                    t, n, res = least_time(fn)
                except SimulationError as exc:
                    row.update(failed=str(exc).splitlines()[0][:200])
                    rows.append(row)
                    log(f"  {label} {knob_label} ({selection}): failed: {row['failed']}")
                    if kind == "euler":
                        continue      # unstable at this step; a smaller one may work
                    break
                X = mech.on_grid(res, names) if res.dtype.names else res
                row.update(time_s=t, runs=n, **mech.error_fields(X))
                if kind.startswith("cs-"):
                    row["rhs_evaluations"] = \
                        cs_runners[kind].solver_statistics()["cs_rhs_evaluations"]
                    retimed.append((row, fn))
                    if c_cost:
                        costs.append(c_cost.measure())
                elif kind not in ("cvode", "euler"):
                    row["rhs_evaluations"] = scipy.evaluations
                rows.append(row)
                if t > SLOW_RUN_S:
                    log(f"  {label}: {t:.1f} s per run, not tightened further")
                    break
    retimer = Retimer(retimed, costs, c_cost, list(cs_runners.values()))
    retimer.round()            # the second round now, the third after the peer's runs
    return rows, retimer


def peer_start(mech, cache):
    """(model variant CasADi integrates, its initial states x0 and sensitivities s0,
    the columns of the peer's states that are this mechanism's states).  A
    minimal-coordinate form has no CasADi twin (the peer integrates the maximal
    equations, which need every coordinate's consistent initial value), so its
    peer is the maximal form of the same mechanism, started from the maximal
    FMU's consistent initial state and compared on the states both share."""
    maximal = PEER_VARIANT.get(mech.name)
    if maximal is None:
        x0 = mech.ref[0]
        return (mech.variant, x0[:mech.nb], x0[mech.nb:].reshape(len(mech.design), mech.nb).T,
                list(range(mech.nb)))
    built = cached_fmu(mech.model_file, maximal, "all", cache, log=log)
    with ScipyFMUIntegrator(built.path) as s:
        x0 = s.simulate([0.0, 1e-9 * mech.stop], method="DOP853", rtol=1e-12)[0]
        names = s.state_names
    nb = sum(1 for n in names if not n.startswith("d("))
    missing = [n for n in mech.base_names if n not in names[:nb]]
    if missing:
        raise ValueError(f"{maximal} has no state(s) {', '.join(missing)}")
    return (maximal, x0[:nb], x0[nb:].reshape(len(mech.design), nb).T,
            [names.index(n) for n in mech.base_names])


def run_casadi(mech, quick, cache):
    """CasADi's modes on the same equations; returns (rows, info)."""
    from codesign.generator.loading import load_model
    info = {}
    rows = []
    t0 = time.perf_counter()
    try:
        variant, x0, s0, columns = peer_start(mech, cache)
        # best: the Schur complement in SX for multibody models, else a symbolic
        # solve (SX) for few unknowns and a numeric one in MX beyond; compiled to C
        # (not in --quick: a compilation takes 10-60 s) up to JIT_MAX_UNKNOWNS
        model = load_model(ROOT / mech.model_file, variant)
        peer = casadi_peer.CasadiPeer(model, x0, s0, form="best")
        if not quick and peer.nz <= JIT_MAX_UNKNOWNS and casadi_peer.jit_available():
            peer = casadi_peer.CasadiPeer(model, x0, s0, form="best", jit=True)
        if peer.design_names != mech.design:
            raise ValueError(f"design variables differ: {peer.design_names} vs {mech.design}")
    except Exception as exc:   # a translation gap is a note, not a crash
        info["failed"] = f"{type(exc).__name__}: {exc}"
        return rows, info
    info["variant"] = variant
    info["build_s"] = time.perf_counter() - t0
    info.update(form=peer.form, linsol=peer.linsol, nz=peer.nz, jit=peer.jit)
    log(f"  CasADi peer: {peer.form} form, {peer.nz} unknowns"
        + (f", linear solver {peer.linsol}" if peer.linsol else "")
        + (", compiled to C" if peer.jit else ""))
    n_int = len(mech.grid) - 1
    modes = casadi_peer.modes(quick, n_int)
    for label, plugin, knobs in modes:
        for sens_kind in ("none", "fsens", "augmented"):
            if plugin == "rk" and sens_kind == "augmented":
                continue
            if plugin == "idas" and sens_kind == "fsens":
                continue    # idas' own forward sensitivities: as slow as cvodes' (see fsens)
            for knob, opts in knobs:
                kw = dict(sensitivities=sens_kind != "none", augmented=sens_kind == "augmented")
                row = dict(path=label + ("" if sens_kind == "none" else f" {sens_kind}"),
                           fmu="casadi" if sens_kind == "none" else "casadi+sens",
                           knob=f"rtol {knob:g}" if plugin != "rk" else f"{knob} steps")
                try:
                    tb = time.perf_counter()
                    mech_fn = (lambda opts=opts, kw=kw: peer.simulate(mech.grid, plugin, opts, **kw))
                    mech_fn()             # builds (and caches) the functions
                    row["build_s"] = time.perf_counter() - tb
                    t, n, (X, S) = least_time(mech_fn)
                except Exception as exc:
                    row["failed"] = f"{type(exc).__name__}: {str(exc).splitlines()[0][:160]}"
                    rows.append(row)
                    log(f"  {row['path']} {row['knob']}: failed: {row['failed']}")
                    break
                X = X[:, columns]
                if S is not None:
                    S = S[:, columns, :]
                    Sf = S.transpose(0, 2, 1).reshape(len(mech.grid), -1)   # FMU order: p-major
                    X = np.hstack([X, Sf])
                row.update(time_s=t, runs=n, **mech.error_fields(X))
                rows.append(row)
                if t > SLOW_RUN_S:
                    break
    return rows, info


def ratios(rows, scale="size"):
    """Ratio of each of our paths to CasADi's best mode at matched error (errors
    in `scale`, see the module docstring)."""
    out = []
    suffix = "" if scale == "size" else "_nominal"
    for kind, ours_sel, peer_sel in (("states", "none", "casadi"),
                                     ("states+sens", "all", "casadi+sens")):
        def err(r):
            ex = r["state_error" + suffix]
            return ex if kind == "states" else max(ex, r["sens_error" + suffix])
        ok = [r for r in rows if "time_s" in r and math.isfinite(r.get("state_error", math.inf))]
        peers = {}
        for r in ok:
            if r["fmu"] == peer_sel:
                peers.setdefault(r["path"], []).append((err(r), r["time_s"]))
        paths = {}
        for r in ok:
            if r["fmu"] == ours_sel:
                paths.setdefault(r["path"], []).append((err(r), r["time_s"]))
        for target in TARGETS:
            best = None
            for label, pts in peers.items():
                tt = time_at_error(pts, target)
                if tt is not None and (best is None or tt < best[1]):
                    best = (label, tt)
            for label, pts in paths.items():
                tt = time_at_error(pts, target)
                out.append(dict(kind=kind, scale=scale, target_error=target, path=label,
                                time_s=tt, casadi_best=best[0] if best else None,
                                casadi_time_s=best[1] if best else None,
                                ratio=(tt / best[1]) if (tt is not None and best) else None))
    return out


def print_mechanism(m, rows, ratio_rows, casadi_info):
    print(f"\n=== {m['name']}: {m['n_states']} states with sensitivities ({m['n_base']} without), "
          f"design {', '.join(m['design'])}, t = 0..{m['stop']:g} s, {m['points']} output points")
    print(f"reference DOP853 rtol {m['ref_rtol']:g}: {m['ref_s']:.2f} s, {m['ref_evaluations']} "
          f"evaluations; its error vs rtol {m['check_rtol']:g}: states {fmt(m['ref_error'][0])}, "
          f"sensitivities {fmt(m['ref_error'][1])}")
    if casadi_info.get("failed"):
        print(f"CasADi peer: not run ({casadi_info['failed']})")
    elif m["name"] in PEER_VARIANT:
        print(f"CasADi peer: the {casadi_info.get('variant')} form of the same mechanism, "
              f"compared on this form's states {', '.join(m['base_names'])}")
    header = (f"{'path':28s} {'fmu':11s} {'knob':14s} {'ms/run':>10s} {'runs':>4s} "
              f"{'state err':>9s} {'sens err':>9s} {'sens/state':>10s} {'(nominal)':>10s} "
              f"{'overhead':>8s}")
    print(header)
    print("-" * len(header))
    for r in rows:
        if "failed" in r:
            print(f"{r['path']:28s} {r['fmu']:11s} {r['knob']:14s} failed: {r['failed'][:70]}")
            continue
        ratios_ = [r.get("sens_over_state"), r.get("sens_over_state_nominal")]
        cells = [f"{fmt(v, '.2f'):>8s}{'  ' if v is None or v <= 10 else ' !'}" for v in ratios_]
        print(f"{r['path']:28s} {r['fmu']:11s} {r['knob']:14s} {r['time_s'] * 1e3:10.2f} "
              f"{r['runs']:4d} {fmt(r['state_error']):>9s} {fmt(r['sens_error']):>9s} "
              f"{cells[0]} {cells[1]} {fmt(r.get('overhead'), '.2f'):>8s}")
    costs = [r for r in rows if r.get("overhead")]
    if costs:
        print("overhead: time per simulation / (its own RHS evaluations x the C cost of one "
              f"evaluation, {costs[0]['c_cost_s'] * 1e6:.2f} us measured in C)")
    for scale in ("size", "nominal"):
        if not any(r["scale"] == scale for r in ratio_rows):
            continue
        print(f"\ntime of our path / CasADi's best mode at matched error, scale {scale} "
              f"(targets {', '.join(f'{t:g}' for t in TARGETS)})")
        for kind in ("states", "states+sens"):
            sub = [r for r in ratio_rows if r["kind"] == kind and r["scale"] == scale]
            labels = sorted({r["path"] for r in sub}, key=[r["path"] for r in sub].index)
            best = {r["target_error"]: r["casadi_best"] for r in sub}
            print(f"  {kind:12s} casadi best: " + ", ".join(
                f"{t:g}: {best.get(t) or '-'}" for t in TARGETS))
            for label in labels:
                vals = {r["target_error"]: r["ratio"] for r in sub if r["path"] == label}
                print(f"    {label:22s} " + "  ".join(f"{fmt(vals.get(t), '.3g'):>8s}"
                                                    for t in TARGETS))


# the paths whose work the benchmark counts in right-hand-side evaluations (scipy's
# implicit methods' finite-difference Jacobians included: ScipyFMUIntegrator counts
# every call).  Not the Rosenbrock method, whose count leaves out its Jacobians, LU
# factorizations and directional derivatives, nor fmpy's CVode (not counted).
FLOOR_PATHS = tuple(f"scipy {m}" for m in SCIPY_METHODS) + ("FMU Dormand-Prince (co-sim)",
                                                            "FMU DOP853 (co-sim)",
                                                            "FMU Adams (co-sim)")
OURS = ("FMU Dormand-Prince (co-sim)", "FMU DOP853 (co-sim)", "FMU Adams (co-sim)",
        "FMU Rosenbrock (co-sim)")


def _front(rows, selection, path, value):
    """(error, value) of one path's runs on one FMU; the error of a run with
    sensitivities is the larger of its state and sensitivity errors."""
    pts = []
    for r in rows:
        if r["path"] != path or r["fmu"] != selection or "time_s" not in r:
            continue
        err = r["state_error"] if selection == "none" else max(r["state_error"], r["sens_error"])
        if math.isfinite(err) and r.get(value) is not None:
            pts.append((err, r[value]))
    return pts


def evaluations_at_error(rows, selection="all"):
    """{path: [RHS evaluations at each of TARGETS (None: not reached)]}, for the
    paths that count them."""
    paths = [p for p in FLOOR_PATHS if any(r["path"] == p for r in rows)]
    return {p: [time_at_error(_front(rows, selection, p, "rhs_evaluations"), t) for t in TARGETS]
            for p in paths}


def floors(rows):
    """The floor at each error target: the fewest RHS evaluations any path of the
    benchmark needed to reach it (interpolated on its work-precision front) times
    our C cost of one evaluation; our fastest path's time over it."""
    out = []
    for selection in ("all", "none"):
        costs = [r["c_cost_s"] for r in rows if r["fmu"] == selection and r.get("c_cost_s")]
        if not costs:
            continue
        evals = evaluations_at_error(rows, selection)
        for k, target in enumerate(TARGETS):
            reached = [(n[k], p) for p, n in evals.items() if n[k] is not None]
            if not reached:
                continue
            n, by = min(reached)
            floor_s = n * costs[0]
            times = {p: time_at_error(_front(rows, selection, p, "time_s"), target) for p in OURS}
            times = {p: t for p, t in times.items() if t is not None}
            best = min(times.items(), key=lambda kv: kv[1]) if times else (None, None)
            out.append(dict(fmu=selection, target_error=target, floor_evaluations=n,
                            floor_path=by, c_cost_s=costs[0], floor_s=floor_s,
                            best_path=best[0], best_time_s=best[1],
                            over_floor=best[1] / floor_s if best[1] else None,
                            over_floor_by_path={p: t / floor_s for p, t in times.items()}))
    return out


def _loglog_at(points, target):
    """The value at `target` error, interpolated log-log between the two runs
    whose errors bracket it; None outside them."""
    pts = sorted(p for p in points if p[0] > 0 and p[1] > 0)
    for (e0, v0), (e1, v1) in zip(pts, pts[1:]):
        if e0 <= target <= e1 and e1 > e0:
            w = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(v0) + w * (math.log(v1) - math.log(v0)))
    return None


def crossover(rows, selection="all"):
    """The loosest error from which DOP853 is faster than Dormand-Prince 5(4) at
    every tighter error the two reach (log-spaced levels from 1e-3 to 1e-11),
    and the rtol at which DOP853 reaches it; None if it never is."""
    a = _front(rows, selection, "FMU DOP853 (co-sim)", "time_s")
    b = _front(rows, selection, "FMU Dormand-Prince (co-sim)", "time_s")
    levels = [10.0 ** (-3 - 0.25 * k) for k in range(33)]
    faster = []
    for e in levels:
        ta, tb = time_at_error(a, e), time_at_error(b, e)
        if ta is not None and tb is not None:
            faster.append((e, ta < tb, tb / ta))
    if not faster or not faster[-1][1]:
        return None
    k = len(faster) - 1
    while k > 0 and faster[k - 1][1]:
        k -= 1
    e = faster[k][0]
    rtol = _loglog_at(_front(rows, selection, "FMU DOP853 (co-sim)", "rtol"), e)
    return dict(error=e, rtol=rtol, speedup_at_tightest=faster[-1][2],
                tightest_error=faster[-1][0])


def print_floors(m):
    print(f"\ntime over the floor (the fewest RHS evaluations any path needed for the error, "
          f"x the C cost of one evaluation; paths counted: {', '.join(FLOOR_PATHS)})")
    header = (f"  {'fmu':4s} {'error':>7s} {'floor evals':>11s} {'by':28s} {'floor ms':>9s} "
              f"{'ours ms':>9s} {'over floor':>10s}  fastest of ours")
    print(header)
    for f in m["floors"]:
        print(f"  {f['fmu']:4s} {f['target_error']:7.0e} {f['floor_evaluations']:11.0f} "
              f"{f['floor_path']:28s} {f['floor_s'] * 1e3:9.3f} "
              f"{fmt(f['best_time_s'] * 1e3 if f['best_time_s'] else None, '.3f'):>9s} "
              f"{fmt(f['over_floor'], '.2f'):>10s}  {f['best_path'] or '-'}")
    print("RHS evaluations at matched error (states and sensitivities), targets "
          + ", ".join(f"{t:g}" for t in TARGETS))
    for p, ns in m["evaluations_at_error"].items():
        print(f"  {p:28s} " + "  ".join(f"{fmt(n, '.0f'):>8s}" for n in ns))
    c = m.get("crossover")
    print("DOP853 faster than Dormand-Prince 5(4) " + (
        f"from error {c['error']:.1e} on (DOP853 at rtol {fmt(c['rtol'], '.1e')}), "
        f"{c['speedup_at_tightest']:.2f}x at {c['tightest_error']:.0e}" if c else
        "at no error level both reach"))


# per-run rows stay in DIR/results.json; the record keeps what its tables are made of
RECORD_KEYS = ("name", "n_states", "n_base", "design", "stop", "points", "generation_s",
               "ref_rtol", "ref_error", "floors", "evaluations_at_error", "crossover",
               "ratios", "sens_accuracy", "sens_accuracy_embedded")


def record_data(report):
    """The record's JSON: each mechanism's summaries, without its per-run rows."""
    data = {k: v for k, v in report.items() if k not in ("meta", "mechanisms")}
    data["mechanisms"] = {name: {k: m[k] for k in RECORD_KEYS if k in m}
                          for name, m in report["mechanisms"].items()}
    return data


def record_markdown(report):
    """The results file's tables: per mechanism the time over the floor, the RHS
    evaluations at matched error, the crossover of DOP853 and Dormand-Prince,
    and our fastest path over CasADi's best mode (states and sensitivities)."""
    targets = report["targets"]
    cols = " | ".join(f"{t:g}" for t in targets)
    out = ["Errors: the largest over the 101-point grid and over the signals, each "
           "divided by its size in the reference (scipy DOP853 at rtol 1e-13 on the same "
           "FMU); with sensitivities, the larger of the state and the sensitivity error.  "
           "Floor: the fewest RHS evaluations any path needed for the error (scipy RK45, "
           "DOP853, Radau, BDF, LSODA through FMI and the FMU's Dormand-Prince, DOP853 and "
           "Adams; "
           "their counts include every evaluation) times our C cost of one evaluation.  "
           "Times: the least of warm runs, for every path and for the C cost alike (ours "
           "in three rounds, the last after the CasADi peer's runs; the C cost beside every "
           "round).\n"]
    out.append(f"## Time of our fastest path over the floor, states and sensitivities "
               f"(error {cols})\n")
    out.append(f"| mechanism | states | {cols} | floor set by |")
    out.append("|---|---|" + "---|" * len(targets) + "---|")
    for name, m in report["mechanisms"].items():
        f = {x["target_error"]: x for x in m["floors"] if x["fmu"] == "all"}
        cells = [f"{f[t]['over_floor']:.2f} ({f[t]['best_path'].split()[1]})"
                 if t in f and f[t]["over_floor"] else "-" for t in targets]
        by = sorted({f[t]["floor_path"] for t in f})
        out.append(f"| {name} | {m['n_states']} | " + " | ".join(cells) + f" | {', '.join(by)} |")
    out.append(f"\n## RHS evaluations at matched error, states and sensitivities (error {cols})\n")
    out.append(f"| mechanism | path | {cols} |")
    out.append("|---|---|" + "---|" * len(targets))
    for name, m in report["mechanisms"].items():
        for p, ns in m["evaluations_at_error"].items():
            out.append(f"| {name} | {p} | " + " | ".join(fmt(n, ".0f") for n in ns) + " |")
    out.append("\n## DOP853 against Dormand-Prince 5(4), at matched error\n")
    out.append("| mechanism | DOP853 faster from error | DOP853's rtol there | "
               "speed-up at the tightest error both reach |")
    out.append("|---|---|---|---|")
    for name, m in report["mechanisms"].items():
        c = m.get("crossover")
        out.append(f"| {name} | " + (f"{c['error']:.1e} | {fmt(c['rtol'], '.1e')} | "
                                     f"{c['speedup_at_tightest']:.2f}x at {c['tightest_error']:.0e}"
                                     if c else "never | - | -") + " |")
    if not report.get("casadi"):
        out.append(f"\n## CasADi's best mode over our fastest path, states and sensitivities "
                   f"(time at matched error; > 1: ours faster) (error {cols})\n")
        out.append(f"| mechanism | CasADi form | {cols} |")
        out.append("|---|---|" + "---|" * len(targets))
        for name, m in report["mechanisms"].items():
            sub = [r for r in m["ratios"] if r["kind"] == "states+sens" and r["scale"] == "size"
                   and r["path"] in OURS and r["ratio"] is not None]
            cells = []
            for t in targets:
                best = min((r for r in sub if r["target_error"] == t), key=lambda r: r["ratio"],
                           default=None)
                cells.append(f"{1 / best['ratio']:.1f}x ({best['path'].split()[1]} vs "
                             f"{best['casadi_best'].replace('casadi ', '')})" if best else "-")
            info = m.get("casadi") or {}
            form = info.get("failed") and "not run" or (
                f"{info.get('form')}{', compiled' if info.get('jit') else ''}")
            out.append(f"| {name} | {form} | " + " | ".join(cells) + " |")
    else:
        out.append(f"\nCasADi: {report['casadi']}")
    out.append(f"\nWall time of the run: {report.get('wall_s', 0):.0f} s.")
    return "\n".join(out) + "\n"


def sens_accuracy_summary(rows, ref_error, scale="size", paths=None):
    """Runs of ours (FMU with all sensitivities; `paths`: a filter on the
    path label) whose sensitivity error is within 10x the state error.  A run
    whose state or sensitivity error is below the reference's own (ref_error:
    the reference against its check at 10x its tolerance) measures the
    reference, not the run: it is counted apart, as `unresolved`."""
    suffix = "" if scale == "size" else "_nominal"
    key = "sens_over_state" + suffix
    vals, unresolved = [], 0
    for r in rows:
        if (r.get(key) is None or r["fmu"] != "all" or not math.isfinite(r[key])
                or (paths is not None and not paths(r["path"]))):
            continue
        if r["state_error" + suffix] < ref_error[0] or r["sens_error" + suffix] < ref_error[1]:
            unresolved += 1
            continue
        vals.append(r[key])
    if not vals:
        return None
    return dict(runs=len(vals), within_10x=sum(v <= 10 for v in vals), max=max(vals),
                median=float(np.median(vals)), unresolved=unresolved)


def embedded(path_label):
    return path_label.startswith("FMU ")


SENS_SUMMARIES = (("size", "every path", None, "sens_accuracy"),
                  ("nominal", "every path", None, "sens_accuracy_nominal"),
                  ("size", "embedded solvers", embedded, "sens_accuracy_embedded"),
                  ("nominal", "embedded solvers", embedded, "sens_accuracy_embedded_nominal"))


def plot(m, rows, path):
    """Draw `figure` into `path` (a PNG) and close it."""
    fig = figure(m, rows)
    import matplotlib.pyplot as plt
    fig.savefig(path, dpi=100)
    plt.close(fig)


def figure(m, rows):
    """The work-precision figure of one mechanism (its results entry `m` and
    rows): ms per simulation against the error, one line per path, in three
    panels (states without and with sensitivities, sensitivities)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(16, 5), constrained_layout=True, sharey=True)
    panels = [("states, FMU without sensitivities / CasADi without", ("none", "casadi"),
               "state_error"),
              ("states, FMU with sensitivities / CasADi with", ("all", "casadi+sens"),
               "state_error"),
              ("sensitivities", ("all", "casadi+sens"), "sens_error")]
    for ax, (title, sels, key) in zip(axes, panels):
        labels = []
        for r in rows:
            if r["fmu"] in sels and r["path"] not in labels:
                labels.append(r["path"])
        for label in labels:
            pts = [(r[key], r["time_s"]) for r in rows
                   if r["path"] == label and r["fmu"] in sels and "time_s" in r
                   and r.get(key) is not None and math.isfinite(r[key]) and r[key] > 0]
            if not pts:
                continue
            e, t = zip(*pts)
            style = "s--" if label.startswith("casadi") else "o-"
            ax.loglog(e, np.array(t) * 1e3, style, label=label, ms=4)
        ax.set(xlabel="max error / signal scale", title=title)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("ms per simulation")
    axes[2].legend(fontsize=7, loc="best")
    fig.suptitle(f"work-precision: {m['name']} ({m['n_states']} states with sensitivities)")
    return fig


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: the Lagrangian double slider, few tolerances")
    parser.add_argument("--output-dir", default="results/benchmarks/work_precision")
    parser.add_argument("--mechanisms", help=f"comma list of {', '.join(MECHANISMS)}")
    parser.add_argument("--with-n16", action="store_true",
                        help="add chain_n16 (its generation takes several minutes)")
    parser.add_argument("--no-casadi", action="store_true", help="skip the CasADi peer")
    parser.add_argument("--fmu-cache", help="folder of cached FMUs (default OUTPUT/fmus)")
    parser.add_argument("--points", type=int, default=101, help="output grid points")
    parser.add_argument("--record", action="store_true",
                        help="also write benchmarks/results/work_precision.md and .json")
    args = parser.parse_args(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.fmu_cache) if args.fmu_cache else out / "fmus"
    if args.mechanisms:
        names = [n.strip() for n in args.mechanisms.split(",")]
        unknown = [n for n in names if n not in MECHANISMS]
        if unknown:
            print(f"unknown mechanism(s) {', '.join(unknown)}; known: {', '.join(MECHANISMS)}",
                  file=sys.stderr)
            return 2
    else:
        names = QUICK if args.quick else FULL + (["chain_n16"] if args.with_n16 else [])
    use_casadi = not args.no_casadi and casadi_peer.available()
    casadi_note = None
    if not use_casadi:
        casadi_note = ("CasADi peer skipped: " + ("--no-casadi" if args.no_casadi else
                       "casadi is not installed (pip install '.[bench]')"))
        print(casadi_note)
    ref_rtol, check_rtol = (1e-12, 1e-11) if args.quick else (1e-13, 1e-12)
    t_start = time.perf_counter()
    report = {"meta": run_metadata(argv), "quick": args.quick, "points": args.points,
              "targets": TARGETS, "casadi": None if use_casadi else casadi_note,
              "mechanisms": {}}
    for name in names:
        mech = Mechanism(name, cache, args.points, ref_rtol, check_rtol)
        m = dict(name=name, n_states=mech.fmu["all"].n_states, n_base=mech.nb,
                 base_names=mech.base_names,
                 design=mech.design, stop=mech.stop, points=args.points,
                 generated={sel: f.generated for sel, f in mech.fmu.items()},
                 generation_s={sel: f.seconds for sel, f in mech.fmu.items()},
                 ref_rtol=ref_rtol, check_rtol=check_rtol, ref_s=mech.ref_s,
                 ref_evaluations=mech.ref_evaluations, ref_error=list(mech.ref_error),
                 ref_error_nominal=list(mech.ref_errors["nominal"]))
        rows, retimers = [], []
        for sel in ("all", "none"):
            log(f"{name}: our paths on the FMU with sensitivities {sel} ...")
            ours, retimer = run_ours(mech, sel, args.quick)
            rows += ours
            retimers.append(retimer)
        casadi_info = {}
        if use_casadi:
            log(f"{name}: CasADi peer ...")
            crow, casadi_info = run_casadi(mech, args.quick, cache)
            rows += crow
        log(f"{name}: our short rows timed a third time ...")
        for retimer in retimers:        # after the peer's runs, not seconds later
            retimer.round()
            retimer.finish()
        ratio_rows = (ratios(rows) + ratios(rows, "nominal")) if use_casadi else []
        m.update(rows=rows, ratios=ratio_rows, casadi=casadi_info, floors=floors(rows),
                 evaluations_at_error=evaluations_at_error(rows), crossover=crossover(rows))
        for scale, which, paths, key in SENS_SUMMARIES:
            m[key] = sens_accuracy_summary(rows, mech.ref_errors[scale], scale, paths)
        print_mechanism(m, rows, ratio_rows, casadi_info)
        print_floors(m)
        for scale, which, paths, key in SENS_SUMMARIES:
            s = m[key]
            if s:
                print(f"sensitivities as accurate as states (sens err / state err <= 10), "
                      f"{which}, scale {scale}: {s['within_10x']}/{s['runs']} runs, "
                      f"median ratio {s['median']:.2f}, max {s['max']:.2f}"
                      + (f" ({s['unresolved']} more below the reference's own error)"
                         if s["unresolved"] else ""))
        plot(m, rows, out / f"work_precision_{name}.png")
        report["mechanisms"][name] = m
        mech.close()
        write_json(out / "results.json", report)
    report["wall_s"] = time.perf_counter() - t_start
    write_json(out / "results.json", report)
    if args.record:
        md, js = write_record("work_precision", "Work-precision benchmark", report["meta"],
                              record_markdown(report), record_data(report))
        print(f"wrote {md} and {js}")
    print(f"\nwrote {out / 'results.json'} and {len(names)} plot(s) in {out} "
          f"({report['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
