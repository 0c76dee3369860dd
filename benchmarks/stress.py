"""Stress scenarios: scenario -> outcome, for the FMUs under conditions that
break naive implementations.

  long_horizon      conservative slider-crank over a long run, with and without
                    Baumgarte stabilisation (FMU parameters alpha, beta; 0 disables):
                    drift of the constraints and of the energy
  stiff_loader      the loader with the thesis's gains (lightly damped 23 Hz mode,
                    a pole near -1000 1/s): CVode (BDF) and explicit RK45 vs a
                    tight reference; and the FMU's embedded Dormand-Prince and
                    Rosenbrock (Co-Simulation, all sensitivities) at cs_rtol
                    1e-3 .. 1e-8: steps, evaluations, LU decompositions, mean
                    step (also as h |lambda_stiff|), time and errors; ok needs
                    Dormand-Prince stability-limited, Rosenbrock accurate and
                    with several times fewer steps at rtol 1e-4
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
quick versions of these checks are the suite's tests/studies/test_stress.py.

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

from codesign.optimizer import FMURunner, SimulationError  # noqa: E402
from codesign.optimizer.scipy_driver import ScipyFMUIntegrator  # noqa: E402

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
    ex, es = state_and_sensitivity_errors(X, ref, nominals, nb)
    return ex, es, wall, ref, X


def state_and_sensitivity_errors(X, ref, nominals, nb):
    """Scaled max errors of the states (first nb columns) and of the
    sensitivities (None if there are none) of X against ref."""
    ex = scaled_error(X[:, :nb], ref[:, :nb], signal_scales(ref[:, :nb], nominals[:nb]))
    es = (scaled_error(X[:, nb:], ref[:, nb:], signal_scales(ref[:, nb:], nominals[nb:]))
          if X.shape[1] > nb else None)
    return ex, es


def reference_error(fmu_path, parameters, ref, ref_rtol=1e-12, points=101):
    """The reference's own error: DOP853 at ref_rtol against 10x tighter."""
    with ScipyFMUIntegrator(fmu_path) as s:
        stop = float(s.md.defaultExperiment.stopTime)
        tight = s.simulate(np.linspace(0, stop, points), parameters, method="DOP853",
                           rtol=ref_rtol / 10)
        nb = sum(1 for n in s.state_names if not n.startswith("d("))
        return state_and_sensitivity_errors(ref, tight, s.nominals(), nb)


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
# the Co-Simulation paths of the FMU's embedded solvers, and what each run reports
EMBEDDED_PATHS = {"Dormand-Prince": "cs-dopri", "Rosenbrock": "cs-rosenbrock"}
EMBEDDED_RTOLS = (1e-3, 1e-4, 1e-6, 1e-8)
CS_STATS = ("cs_steps", "cs_rejected_steps", "cs_rhs_evaluations", "cs_jacobian_evaluations",
            "cs_lu_decompositions")
# Dormand-Prince 5(4) is stable on the negative real axis for h |lambda| up to about 3.3
DOPRI_REAL_STABILITY = 3.3
# "accurate": the max scaled error (that of compare_to_reference) within these multiples
# of cs_rtol.  Global errors, not the local ones the step control holds to rtol: the
# loader's lightly damped 23 Hz mode keeps ringing for the whole run (~70 periods), so
# local errors are not forgotten but add up
STATE_ERROR_FACTOR, SENS_ERROR_FACTOR = 100.0, 1000.0
# "large steps": Rosenbrock at least this many times fewer (accepted + rejected) steps
# than Dormand-Prince at the loose tolerance
FEWER_STEPS_FACTOR, LOOSE_RTOL = 3.0, 1e-4


def state_layout(runner):
    """State names (the order of the FMU's derivatives), their nominals, and the
    number of model states (the rest are sensitivities d(x)/d(p))."""
    ders = [d.variable for d in runner.model_description.derivatives]
    names = [v.derivative.name for v in ders]
    nominals = np.array([float(v.derivative.nominal or 1.0) for v in ders])
    return names, nominals, sum(1 for n in names if not n.startswith("d("))


def jacobian_eigenvalues(fmu_path, parameters, times, states):
    """Eigenvalues of the model states' Jacobian df/dx (fmi2GetDirectionalDerivative on
    the Model Exchange interface, model block only) at the rows (t, x); one array each."""
    with ScipyFMUIntegrator(fmu_path) as s:
        s._initialise(parameters, float(times[0]), float(times[-1]))
        names = s.state_names
        nb = sum(1 for n in names if not n.startswith("d("))
        known = [s.vr[n] for n in names[:nb]]
        unknown = [s.vr[d.variable.name] for d in s.md.derivatives[:nb]]
        out = []
        for t, x in zip(times, states):
            s.outputs_at(float(t), np.asarray(x, dtype=float), [])   # sets t and x
            J = np.column_stack([s.fmu.getDirectionalDerivative(unknown, [vr], [1.0])
                                 for vr in known])
            out.append(np.linalg.eigvals(J))
    return out


def embedded_runs(fmu_path, parameters, rtols, ref, grid):
    """The FMU's embedded Dormand-Prince and Rosenbrock (Co-Simulation, every
    sensitivity in the error norm) at each rtol: statistics, wall time and the
    scaled errors of compare_to_reference against `ref` (rows at `grid`)."""
    stop = float(grid[-1])
    runs = []
    for label, path in EMBEDDED_PATHS.items():
        with FMURunner(fmu_path, path=path) as r:
            names, nominals, nb = state_layout(r)
            scale_x = signal_scales(ref[:, :nb], nominals[:nb])
            scale_s = signal_scales(ref[:, nb:], nominals[nb:]) if len(names) > nb else None
            for rtol in rtols:
                row = dict(solver=label, rtol=rtol)
                t0 = time.perf_counter()
                try:
                    res = r.simulate(parameters, outputs=names + list(CS_STATS),
                                     relative_tolerance=rtol, stop_time=stop,
                                     output_interval=stop / (len(grid) - 1))
                except SimulationError as exc:
                    row.update(failed=str(exc)[:300], wall_s=time.perf_counter() - t0)
                    runs.append(row)
                    continue
                wall = time.perf_counter() - t0
                X = np.column_stack([res[n] for n in names])
                t = res["time"]
                if len(t) != len(grid) or not np.allclose(t, grid, rtol=0, atol=1e-9 * stop):
                    X = np.column_stack([np.interp(grid, t, X[:, i]) for i in range(X.shape[1])])
                stats = {k[3:]: int(res[k][-1]) for k in CS_STATS}
                row.update(stats, wall_s=wall, mean_step_s=stop / max(stats["steps"], 1),
                           state_error=scaled_error(X[:, :nb], ref[:, :nb], scale_x),
                           sens_error=(scaled_error(X[:, nb:], ref[:, nb:], scale_s)
                                       if scale_s is not None else None))
                runs.append(row)
    return runs


def _embedded_verdict(runs, stiff):
    """The three claims, each checked on the runs: Dormand-Prince is stability-limited,
    Rosenbrock is accurate, Rosenbrock takes far fewer steps at the loose tolerance."""
    def by(solver):
        return {r["rtol"]: r for r in runs if r["solver"] == solver}
    dp, rw = by("Dormand-Prince"), by("Rosenbrock")
    failed = [f"{r['solver']} rtol {r['rtol']:g}" for r in runs if "failed" in r]
    v = dict(failed_runs=failed)
    loose = sorted(dp, reverse=True)[:2]          # the two loosest tolerances
    if len(loose) == 2 and all("failed" not in dp[t] for t in loose):
        h = [dp[t]["mean_step_s"] for t in loose]
        v["dopri_step_growth_loosest"] = h[0] / h[1]
        v["dopri_h_lambda_loosest"] = float(h[0] * abs(stiff))
        v["dopri_stability_limited"] = bool(h[0] < 1.1 * h[1]
                                            and h[0] * abs(stiff) < 1.05 * DOPRI_REAL_STABILITY)
    else:
        v["dopri_stability_limited"] = False
    ok_rw = [rw[t] for t in sorted(rw, reverse=True) if "failed" not in rw[t]]
    within = all(r["state_error"] <= STATE_ERROR_FACTOR * r["rtol"] and
                 (r["sens_error"] is None or r["sens_error"] <= SENS_ERROR_FACTOR * r["rtol"])
                 for r in ok_rw)
    errors = [max(r["state_error"], r["sens_error"] or 0.0) for r in ok_rw]
    falls = len(errors) >= 2 and all(b < a for a, b in zip(errors, errors[1:]))
    v["rosenbrock_accurate"] = bool(len(ok_rw) == len(rw) and within and falls)
    at = LOOSE_RTOL if LOOSE_RTOL in rw and LOOSE_RTOL in dp else max(rw)
    v["loose_rtol"] = at
    if "failed" not in rw[at] and "failed" not in dp[at]:
        n_rw = rw[at]["steps"] + rw[at]["rejected_steps"]
        n_dp = dp[at]["steps"] + dp[at]["rejected_steps"]
        v["dopri_over_rosenbrock_steps"] = n_dp / n_rw
        v["rosenbrock_fewer_steps"] = bool(n_dp >= FEWER_STEPS_FACTOR * n_rw)
    else:
        v["rosenbrock_fewer_steps"] = False
    v["embedded_ok"] = bool(not failed and v["dopri_stability_limited"]
                            and v["rosenbrock_accurate"] and v["rosenbrock_fewer_steps"])
    return v


def embedded_table(runs, stiff):
    """The runs as a text table (mean step also as h |lambda_stiff|)."""
    lines = [f"{'solver':15s} {'rtol':>6s} {'steps':>7s} {'rej':>5s} {'RHS':>7s} {'LU':>7s} "
             f"{'mean h':>9s} {'h|lam|':>6s} {'wall':>7s} {'state err':>9s} {'sens err':>9s}"]
    for r in runs:
        if "failed" in r:
            lines.append(f"{r['solver']:15s} {r['rtol']:6.0e}  failed: {r['failed'][:80]}")
            continue
        lines.append(f"{r['solver']:15s} {r['rtol']:6.0e} {r['steps']:7d} {r['rejected_steps']:5d} "
                     f"{r['rhs_evaluations']:7d} {r['lu_decompositions']:7d} "
                     f"{r['mean_step_s'] * 1e3:6.3f} ms {r['mean_step_s'] * abs(stiff):6.2f} "
                     f"{r['wall_s']:6.2f}s {r['state_error']:9.1e} "
                     f"{r['sens_error'] if r['sens_error'] is not None else float('nan'):9.1e}")
    return "\n".join(lines)


def stiff_loader(fmu_path, rtol=1e-10, explicit=True, embedded=()):
    """Loader with the thesis's gains: CVode vs DOP853 reference; RK45's steps.

    embedded: cs_rtol values at which the FMU's own Dormand-Prince and Rosenbrock
    (Co-Simulation) run too, against the same reference; then "ok" also needs
    Dormand-Prince stability-limited (its mean step flat over the two loosest
    tolerances, h |lambda_stiff| at the real-axis stability limit), Rosenbrock
    accurate (errors within STATE/SENS_ERROR_FACTOR x rtol, falling with rtol) and
    Rosenbrock at least FEWER_STEPS_FACTOR times fewer steps at LOOSE_RTOL."""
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
    details["cvode_ok"] = bool(ok)
    name = "stiff: loader, thesis gains a1=31011 a2=1008.9 c1=3.594e11 c2=5.193e10"
    if embedded:
        with FMURunner(fmu_path) as r:
            stop = float(r.default_experiment.stopTime)
        grid = np.linspace(0, stop, len(ref))
        rows = [0, len(ref) // 2, len(ref) - 1]
        eig = np.concatenate(jacobian_eigenvalues(fmu_path, THESIS_GAINS, grid[rows], ref[rows]))
        stiff = eig[np.argmax(np.abs(eig))]
        osc = eig[np.argmax(np.abs(eig.imag))]
        runs = embedded_runs(fmu_path, THESIS_GAINS, embedded, ref, grid)
        verdict = _embedded_verdict(runs, stiff)
        table = embedded_table(runs, stiff)
        print(table, file=sys.stderr, flush=True)
        details.update(embedded_runs=runs, embedded_table=table, **verdict,
                       stiff_eigenvalue=float(stiff.real),
                       oscillatory_eigenvalue=[float(osc.real), float(abs(osc.imag))],
                       oscillatory_hz=float(abs(osc.imag) / (2 * math.pi)))
        ok = ok and verdict["embedded_ok"]
        name += "; embedded Dormand-Prince vs Rosenbrock"
        text += _embedded_summary(runs, verdict, stiff, osc)
    return result(name, ok, text, **details)


def _embedded_summary(runs, v, stiff, osc):
    def series(solver, fmt):
        return "/".join(fmt(r) if "failed" not in r else "failed"
                        for r in runs if r["solver"] == solver)
    rtols = "/".join(f"{t:g}" for t in sorted({r["rtol"] for r in runs}, reverse=True))
    steps = lambda r: f"{r['steps'] + r['rejected_steps']}"           # noqa: E731
    mean_h = lambda r: f"{r['mean_step_s'] * 1e3:.2g}"                 # noqa: E731
    err = lambda r: f"{r['state_error']:.0e}|{r['sens_error'] or 0:.0e}"  # noqa: E731
    text = (f"; embedded, all sensitivities, rtol {rtols} (lambda_stiff {stiff.real:.0f} 1/s, "
            f"ringing mode {osc.real:.1f}+-{abs(osc.imag):.0f}i = "
            f"{abs(osc.imag) / (2 * math.pi):.0f} Hz): ")
    for solver in EMBEDDED_PATHS:
        text += (f"{solver} steps {series(solver, steps)}, mean step "
                 f"{series(solver, mean_h)} ms, state|sens err {series(solver, err)}; ")
    text += ("Dormand-Prince stability-limited "
             + (f"(mean step x {v['dopri_step_growth_loosest']:.2f} for 10x looser rtol, "
                f"h|lambda| {v['dopri_h_lambda_loosest']:.2f}); "
                if v["dopri_stability_limited"] else "NO; ")
             + ("Rosenbrock accurate; " if v["rosenbrock_accurate"] else
                f"Rosenbrock NOT accurate (errors > {STATE_ERROR_FACTOR:g}|"
                f"{SENS_ERROR_FACTOR:g} x rtol or not falling); "))
    if "dopri_over_rosenbrock_steps" in v:
        ratio, at = v["dopri_over_rosenbrock_steps"], v["loose_rtol"]
        h = {r["solver"]: r["mean_step_s"] for r in runs if r["rtol"] == at}
        text += (f"at rtol {at:g} Rosenbrock takes "
                 + (f"{ratio:.1f}x fewer" if ratio >= 1 else f"{1 / ratio:.1f}x MORE")
                 + " steps than Dormand-Prince"
                 + ("" if v["rosenbrock_fewer_steps"] else
                    f", NOT the {FEWER_STEPS_FACTOR:g}x fewer of large steps")
                 + f" (h |Im lambda_ring| Rosenbrock {h['Rosenbrock'] * abs(osc.imag):.2f}, "
                 f"Dormand-Prince {h['Dormand-Prince'] * abs(osc.imag):.2f})")
    return text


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
        # the importer's limit, not the FMU's: its own Dormand-Prince against the
        # reference, whose own error says how far that comparison can be trusted
        try:
            dx, ds, _, ref, _ = compare_to_reference(fmu_path, parameters, rtol=rtol,
                                                     solver_kwargs={"path": "cs-dopri"})
            rx, rs = reference_error(fmu_path, parameters, ref)
            embedded = (f"; the FMU's Dormand-Prince: state err {dx:.1e}, sens err {ds:.1e} "
                        f"(the reference's own: {rx:.1e}, {rs:.1e})")
        except (SimulationError, ValueError) as exc:
            dx = ds = rx = rs = None
            embedded = f"; the FMU's Dormand-Prince failed too ({str(exc)[:80]})"
        return result(name, False, f"fmpy CVode gave up ({msg.split(': ', 1)[-1][:90]}) where "
                      f"scipy DOP853 simulates it ({evaluations} evaluations){embedded}",
                      message=msg, cvode_only_failure=True,
                      embedded_state_error=dx, embedded_sens_error=ds,
                      reference_state_error=rx, reference_sens_error=rs)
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
        # its accuracy bounds (1e-5 states, 1e-4 sensitivities) are for CVode at 1e-10:
        # at 1e-8 CVode's global error on this lightly damped mode is ~1e-5
        run(stiff_loader, fmu(LOADER, "nominal"), 1e-10, False)
        run(stiff_loader, fmu(LOADER, "nominal"), embedded=EMBEDDED_RTOLS)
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
    fig = figure(rows)
    import matplotlib.pyplot as plt
    fig.savefig(path, dpi=100)
    plt.close(fig)


def figure(rows):
    """The wall time of every scenario as a bar, green if it was ok, red if not."""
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
    return fig


if __name__ == "__main__":
    sys.exit(main())
