"""Stress scenarios: scenario -> outcome, for the FMUs under conditions that
break naive implementations.

  long_horizon      conservative slider-crank over a long run, with and without
                    Baumgarte stabilisation (FMU parameters alpha, beta; 0 disables):
                    drift of the constraints and of the energy
  stiff_loader      the loader with the thesis's gains (lightly damped 23 Hz mode,
                    a pole near -1000 1/s): CVode (BDF) and explicit RK45 vs a
                    tight reference
  stiff_slider      the double slider with Kp = Kd = 500 (the bounds), Lagrangian
                    form vs reference and vs the multibody form
  singular          the slider-crank with r = l: singular at the start (the
                    assembly must refuse it), passing through the singular
                    configuration during the run, and passing close to it (r = 0.499 l)
  extreme           masses 1e-6 and 1e6, L at its bounds 0.25 and 2.5 (double slider)
  random            random parameter sets inside the design box (double slider
                    both forms, loader): finite values or SimulationError, never a
                    crash or a hang (each run in a worker process with a timeout)

Every outcome is checked, not just printed: "ok" means the FMU either simulated
accurately (against a reference or an invariant) or stopped with an error that
says what is wrong; silent garbage, crashes and hangs are failures.  The
quick versions of these checks are the suite's tests/test_stress.py.

    python benchmarks/stress.py [--quick] [--output-dir DIR]
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import IsolatedSimulator, cached_fmu, scaled_error, signal_scales, write_json  # noqa: E402

from optimizer import FMURunner, SimulationError  # noqa: E402
from optimizer.scipy_driver import ScipyFMUIntegrator  # noqa: E402

DOUBLE_SLIDER = "fmus/double_slider.py"
SLIDER_CRANK = "fmus/slider_crank.py"
LOADER = "fmus/loader.py"
THESIS_GAINS = {"a1": 31011.0, "a2": 1008.9, "c1": 3.594e11, "c2": 5.193e10}


def result(scenario, ok, outcome, **details):
    return dict(scenario=scenario, ok=bool(ok), outcome=outcome, details=details)


def _states(runner):
    return [d.variable.derivative.name for d in runner.model_description.derivatives]


def compare_to_reference(fmu_path, parameters, *, rtol=1e-8, ref_rtol=1e-12, points=101,
                         solver_kwargs=None):
    """CVode (fmpy) against scipy DOP853 at ref_rtol on the same FMU; scaled
    max errors of states and sensitivities (None if the FMU has none)."""
    with ScipyFMUIntegrator(fmu_path) as s:
        stop = float(s.md.defaultExperiment.stopTime)
        grid = np.linspace(0, stop, points)
        ref = s.simulate(grid, parameters, method="DOP853", rtol=ref_rtol)
        names = s.state_names
        nominals = s.nominals()
    nb = sum(1 for n in names if not n.startswith("d("))
    with FMURunner(fmu_path) as r:
        t0 = time.perf_counter()
        res = r.simulate(parameters, outputs=names, relative_tolerance=rtol,
                         output_interval=stop / (points - 1), **(solver_kwargs or {}))
        wall = time.perf_counter() - t0
    X = np.column_stack([res[n] for n in names])
    ex = scaled_error(X[:, :nb], ref[:, :nb], signal_scales(ref[:, :nb], nominals[:nb]))
    es = (scaled_error(X[:, nb:], ref[:, nb:], signal_scales(ref[:, nb:], nominals[nb:]))
          if len(names) > nb else None)
    return ex, es, wall, ref, X


# ---- long horizons ----------------------------------------------------------------
def long_horizon(fmu_path, horizon, baumgarte, rtol=1e-8):
    """Drift of constraints and energy of the conservative slider-crank."""
    alpha, beta = baumgarte
    with FMURunner(fmu_path) as r:
        p = {n: float(r.parameters[n].start) for n in ("m_crank", "m_rod", "m_slider", "g", "r")}
        t0 = time.perf_counter()
        res = r.simulate({"alpha": alpha, "beta": beta}, relative_tolerance=rtol,
                         stop_time=horizon, output_interval=min(0.05, horizon / 200),
                         outputs=["energy", "constraint_norm", "constraint_velocity_norm"])
        wall = time.perf_counter() - t0
    e = res["energy"]
    energy_scale = (p["m_crank"] + p["m_rod"] + p["m_slider"]) * p["g"] * p["r"]
    drift = float(np.max(np.abs(e - e[0])) / energy_scale)
    phi = float(np.max(res["constraint_norm"]))
    dphi = float(np.max(res["constraint_velocity_norm"]))
    stabilised = alpha > 0 or beta > 0
    ok = (phi < 1e-6 and drift < 1e-2) if stabilised else bool(np.isfinite(e).all())
    outcome = (f"||Phi|| max {phi:.1e} m, ||dPhi|| max {dphi:.1e} m/s, energy drift "
               f"{drift:.1e} (of (sum m) g r), {wall:.1f} s")
    return result(f"long horizon {horizon:g} s, Baumgarte alpha={alpha:g}, beta={beta:g}, "
                  f"rtol {rtol:g}", ok, outcome, constraint_norm=phi,
                  constraint_velocity_norm=dphi, energy_drift=drift, wall_s=wall)


# ---- stiff controllers ------------------------------------------------------------------
def stiff_loader(fmu_path, rtol=1e-10, explicit=True):
    """Loader with the thesis's gains: CVode vs DOP853 reference; RK45's steps."""
    ex, es, wall, ref, _ = compare_to_reference(fmu_path, THESIS_GAINS, rtol=rtol, ref_rtol=1e-11)
    details = dict(state_error=ex, sens_error=es, cvode_s=wall)
    text = f"CVode rtol {rtol:g}: {wall:.2f} s, state err {ex:.1e}" + (
        f", sens err {es:.1e}" if es is not None else "")
    if explicit:
        with ScipyFMUIntegrator(fmu_path) as s:
            stop = float(s.md.defaultExperiment.stopTime)
            t0 = time.perf_counter()
            s.simulate(np.linspace(0, stop, 101), THESIS_GAINS, method="RK45", rtol=1e-4)
            details.update(rk45_s=time.perf_counter() - t0, rk45_evaluations=s.evaluations,
                           rk45_mean_step_s=stop / (s.evaluations / 6))
        text += (f"; RK45 rtol 1e-4: {details['rk45_evaluations']} evaluations "
                 f"(mean step {details['rk45_mean_step_s'] * 1e3:.1f} ms: stability-limited)")
    ok = ex < 1e-5 and (es is None or es < 1e-4)
    return result("stiff: loader, thesis gains a1=31011 a2=1008.9 c1=3.594e11 c2=5.193e10",
                  ok, text, **details)


def stiff_slider(fmu_lagrange, fmu_multibody, rtol=1e-10):
    """Kp = Kd = 500.  rtol 1e-10: with these gains J (~1e-4) and its
    sensitivities are far below their nominals (0.01 / scale), so CVode's
    absolute tolerance rtol * nominal allows ~1e-5 of their own size at 1e-8."""
    gains = {"Kp": 500.0, "Kd": 500.0}
    ex, es, wall, ref, X = compare_to_reference(fmu_lagrange, gains, rtol=rtol)
    with FMURunner(fmu_multibody) as r:
        res = r.simulate(gains, outputs=["J", "d(J)/d(L)"], relative_tolerance=1e-10)
    with FMURunner(fmu_lagrange) as r:
        lag = r.simulate(gains, outputs=["J", "d(J)/d(L)"], relative_tolerance=1e-10)
    dj = abs(res["J"][-1] - lag["J"][-1]) / abs(lag["J"][-1])
    djl = abs(res["d(J)/d(L)"][-1] - lag["d(J)/d(L)"][-1]) / abs(lag["d(J)/d(L)"][-1])
    ok = ex < 1e-5 and es < 1e-4 and dj < 1e-5 and djl < 1e-4
    return result("stiff: double slider Kp = Kd = 500 (lagrange-pd; multibody-pd agrees)", ok,
                  f"CVode rtol {rtol:g}: state err {ex:.1e}, sens err {es:.1e}; "
                  f"J {lag['J'][-1]:.4g}, multibody vs Lagrange: J {dj:.1e}, dJ/dL {djl:.1e}",
                  state_error=ex, sens_error=es, J=float(lag["J"][-1]),
                  multibody_J_rel=dj, multibody_dJdL_rel=djl)


# ---- singular configurations ------------------------------------------------------------
def singular_start(fmu_path):
    """r = l and the crank at -90 deg: the slider sits on the crank pivot, Phi_q
    is rank deficient at t = 0; the FMU must refuse to initialise, saying so."""
    with FMURunner(fmu_path) as r:
        try:
            r.simulate({"r": 0.5, "l": 0.5, "theta0": -math.pi / 2}, stop_time=0.5)
        except SimulationError as exc:
            msg = str(exc)
            ok = "rank deficient" in msg or "singular" in msg
            return result("singular at t = 0: slider-crank r = l = 0.5, theta0 = -90 deg", ok,
                          "refused: " + msg.split("): ", 1)[-1][:150], message=msg)
    return result("singular at t = 0: slider-crank r = l = 0.5, theta0 = -90 deg", False,
                  "simulated a singular start without complaint")


def singular_crossing(fmu_path, r_value=0.5, stop=3.0):
    """r = l: the crank falls from 60 deg through -90 deg, where the slider
    reaches the pivot and Phi_q loses rank.  Accept: an error that names the
    singularity, or a run that keeps the invariants (energy, constraints)."""
    name = f"singular during the run: slider-crank r = {r_value:g}, l = 0.5 (crank passes -90 deg)"
    with FMURunner(fmu_path) as runner:
        try:
            res = runner.simulate({"r": r_value, "l": 0.5}, stop_time=stop, relative_tolerance=1e-8,
                                  outputs=["phi_crank", "energy", "constraint_norm"])
        except SimulationError as exc:
            msg = str(exc)
            says_singular = "singular" in msg or "rank deficient" in msg
            return result(name, says_singular,
                          ("stopped, message names the singularity: " if says_singular else
                           "stopped, but the message does not say the configuration is singular: ")
                          + msg.split(" failed (", 1)[-1][:160], message=msg,
                          stopped=True, names_singularity=says_singular)
    e = res["energy"]
    drift = float(np.max(np.abs(e - e[0])) / (6 * 9.81 * r_value))
    phi = float(np.max(res["constraint_norm"]))
    passed = bool(np.min(res["phi_crank"]) < -math.pi / 2)
    ok = drift < 1e-4 and phi < 1e-6 and np.all(np.isfinite(e))
    return result(name, ok, f"ran through (crank min {np.min(res['phi_crank']):.2f} rad, passed "
                  f"-pi/2: {passed}); energy drift {drift:.1e}, ||Phi|| max {phi:.1e}",
                  stopped=False, energy_drift=drift, constraint_norm=phi, passed=passed)


# ---- extreme parameter values ---------------------------------------------------------------
EXTREME = [{"m1": 1e-6}, {"m1": 1e6}, {"m2": 1e-6, "mb": 1e-6}, {"m2": 1e6}, {"mb": 1e6},
           {"L": 0.25}, {"L": 2.5}, {"L": 2.5, "Kp": 500.0, "Kd": 0.0, "c": 0.0, "k": 0.0}]


def extreme(fmu_path, parameters, label="double slider", rtol=1e-10):
    name = f"extreme: {label} " + ", ".join(f"{k}={v:g}" for k, v in parameters.items())
    try:
        ex, es, wall, ref, X = compare_to_reference(fmu_path, parameters, rtol=rtol)
    except SimulationError as exc:
        msg = str(exc)
        # refused by the FMU (it says why), or did only fmpy's CVode give up?
        try:
            with ScipyFMUIntegrator(fmu_path) as s:
                stop = float(s.md.defaultExperiment.stopTime)
                s.simulate(np.linspace(0, stop, 11), parameters, method="DOP853", rtol=1e-10)
                evaluations = s.evaluations
        except SimulationError:
            return result(name, bool(msg), "refused: " + msg.split(" failed (", 1)[-1][:160],
                          message=msg)
        return result(name, False, f"fmpy CVode gave up ({msg.split(': ', 1)[-1][:90]}) where "
                      f"scipy DOP853 simulates it ({evaluations} evaluations)", message=msg,
                      cvode_only_failure=True)
    ok = np.isfinite(X).all() and ex < 1e-5 and (es is None or es < 1e-4)
    return result(name, ok, f"state err {ex:.1e}, sens err {es:.1e} vs DOP853 1e-12",
                  state_error=ex, sens_error=es)


# ---- random parameter sets ----------------------------------------------------------------
def design_box(fmu_path):
    with FMURunner(fmu_path) as r:
        return {n: (float(v.min), float(v.max)) for n, v in r.design_variables.items()}


def random_sets(fmu_path, n, seed, label, outputs, timeout_s=60.0, log_scale=()):
    """n random designs inside the box; counts of outcomes."""
    box = design_box(fmu_path)
    rng = np.random.default_rng(seed)
    counts, bad, t0 = {}, [], time.perf_counter()
    with IsolatedSimulator(fmu_path, outputs, timeout_s=timeout_s) as sim:
        for _ in range(n):
            p = {}
            for name, (lo, hi) in box.items():
                if name in log_scale and lo > 0:
                    p[name] = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
                else:
                    p[name] = float(rng.uniform(lo, hi))
            outcome, detail = sim.run(p)
            if outcome == "ok" and not detail["finite"]:
                outcome = "non-finite"
            counts[outcome] = counts.get(outcome, 0) + 1
            if outcome not in ("ok", "simulation_error") or (outcome == "simulation_error"
                                                            and not detail):
                bad.append((p, outcome, str(detail)[:300]))
    ok = not bad
    text = ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + \
        f" ({time.perf_counter() - t0:.1f} s)"
    return result(f"random: {n} designs in the box, {label}", ok, text, counts=counts, bad=bad)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smoke run: short horizons, few samples")
    parser.add_argument("--output-dir", default="results/benchmarks/stress")
    parser.add_argument("--fmu-cache", help="folder of cached FMUs (default OUTPUT/fmus)")
    parser.add_argument("--horizon", type=float, help="long-horizon end time (default 1000 s)")
    args = parser.parse_args(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.fmu_cache) if args.fmu_cache else out / "fmus"

    def fmu(model, variant, sens="all"):
        return cached_fmu(model, variant, sens, cache,
                          log=lambda m: print(m, file=sys.stderr, flush=True)).path

    quick = args.quick
    horizon = args.horizon or (20.0 if quick else 1000.0)
    rows = []

    def run(fn, *a, **kw):
        t0 = time.perf_counter()
        try:
            row = fn(*a, **kw)
        except Exception as exc:   # a scenario that blows up is an outcome too
            row = result(fn.__name__, False, f"raised {type(exc).__name__}: {str(exc)[:200]}")
        row["wall_s"] = time.perf_counter() - t0
        print(f"  {'ok ' if row['ok'] else 'BAD'} {row['scenario']}: {row['outcome']}",
              file=sys.stderr, flush=True)
        rows.append(row)

    crank_none = fmu(SLIDER_CRANK, "conservative", "none")
    crank_all = fmu(SLIDER_CRANK, "conservative", "all")
    tols = [1e-8] if quick else [1e-8, 1e-10]
    for rtol in tols:
        for ab in ((10.0, 10.0), (0.0, 0.0)):
            run(long_horizon, crank_none, horizon, ab, rtol)
    lag, mb = fmu(DOUBLE_SLIDER, "lagrange-pd"), fmu(DOUBLE_SLIDER, "multibody-pd")
    run(stiff_slider, lag, mb)
    if not quick:
        run(stiff_loader, fmu(LOADER, "nominal"), 1e-8, False)
        run(stiff_loader, fmu(LOADER, "nominal"))
    run(singular_start, crank_all)
    run(singular_crossing, crank_all, 0.5)
    run(singular_crossing, crank_all, 0.499)
    for p in (EXTREME[:3] if quick else EXTREME):
        run(extreme, lag, p, "lagrange-pd")
    if not quick:
        for p in EXTREME:
            run(extreme, mb, p, "multibody-pd")
    n = 10 if quick else 100
    run(random_sets, lag, n, 1, "lagrange-pd", ["J", "d(J)/d(L)"])
    if not quick:
        run(random_sets, mb, n, 2, "multibody-pd", ["J", "d(J)/d(L)"])
        run(random_sets, fmu(LOADER, "nominal"), 40, 3, "loader (gains log-uniform)",
            ["J", "d(J)/d(c1)"], log_scale=("a1", "a2", "c1", "c2"))

    width = max(len(r["scenario"]) for r in rows)
    print(f"{'scenario':{width}s}  ok   outcome")
    print("-" * (width + 60))
    for r in rows:
        print(f"{r['scenario']:{width}s}  {'yes' if r['ok'] else 'NO ':3s}  {r['outcome']}")
    n_ok = sum(r["ok"] for r in rows)
    print(f"\n{n_ok}/{len(rows)} scenarios ok")
    write_json(out / "results.json", {"quick": quick, "horizon_s": horizon, "scenarios": rows})
    _plot(rows, out / "stress.png")
    print(f"wrote {out / 'results.json'} and {out / 'stress.png'}")
    return 0


def _plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 0.35 * len(rows) + 1.5), constrained_layout=True)
    y = np.arange(len(rows))
    ax.barh(y, [r["wall_s"] for r in rows], color=["tab:green" if r["ok"] else "tab:red" for r in rows])
    ax.set_yticks(y, [r["scenario"][:70] for r in rows], fontsize=7)
    ax.invert_yaxis()
    ax.set(xscale="log", xlabel="wall time of the scenario (s); green ok, red not ok",
           title="stress scenarios")
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
