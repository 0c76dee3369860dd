"""The chained studies of the thesis: chapter 5, the double slider.

    P-opt (tracking, from the nominal design)
      -> V-opt, S-opt (min-max, J <= 1.05 J_popt, from the P-opt design)
      -> T-opt (tolerance band on L around the S-opt design), verified by sampling

`run_double_slider_study` writes DIR/results.json (shared/conventions.md),
one trajectory CSV and one PNG per design, a comparison PNG, and returns the
results.  The names it uses (J, theta, dtheta, v1, v1d, L, ...) are those of
the model spec, common to every double slider variant.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import formulations as F
from .evaluation import Evaluator
from .objectives import Signal, SquaredError, sens, variability
from .parallel import make_map, sweep
from .problem import ProblemError
from .runner import FMURunner, OPTIMISER_PATH
from .solve import kkt, solve


@dataclass
class DoubleSliderStudy:
    """Settings of the chapter 5 chain (defaults: shared/models/double_slider.md)."""
    variant: str = "lagrange-pd"
    design_vars: tuple = ("L", "k", "c", "Kp", "Kd")
    cost: str = "J"
    sensitivity_signals: tuple = (("theta", "L"), ("dtheta", "L"))
    tracking: tuple = ("v1", "v1d")          # integrand (v1 - v1d)^2 of J
    varied: str = "L"
    variation: float = 0.01                 # Delta L = +-1 % of the FMU's nominal L
    cost_margin: float = 0.05               # J <= 1.05 J_popt
    tolerance_change: float = 0.002         # |J(ends) - J_nom| <= 0.2 % J_nom
    samples: int = 32
    method: str = "SLSQP"
    path: str = OPTIMISER_PATH              # how the FMU is simulated (FMURunner paths)
    relative_tolerance: float | None = None  # None: TOLERANCES[path kind]
    workers: int | None = None
    scheduler: str | None = None
    extra: dict = field(default_factory=dict)


# The study needs J to ~1e-8 relative (the 0.2 % band is checked to 1e-5 of itself).
# Measured against scipy DOP853 at 1e-12 on the FMU's right-hand side, at the P-opt
# design (J ~ 9e-8): the embedded Dormand-Prince at 1e-7 gives J to 2e-9 (its max
# error norm holds J itself to the tolerance); fmpy's CVode needs 1e-10 for 8e-7.
TOLERANCES = {"me": 1e-10, "cs": 1e-7}


def study_tolerance(cfg):
    if cfg.relative_tolerance is not None:
        return cfg.relative_tolerance
    return TOLERANCES["me" if cfg.path == "me" else "cs"]


def _plot_outputs(cfg):
    names = {"theta", "dtheta", "x1", "u", cfg.cost, *cfg.tracking}
    for v, p in cfg.sensitivity_signals:
        names.add(sens(v, p))
    for v in cfg.tracking:
        names.add(sens(v, cfg.varied))
    return sorted(names)


def run_double_slider_study(output_dir, fmu=None, cfg: DoubleSliderStudy | None = None,
                            progress=None, log=print):
    """Run the chain; `fmu` is an .fmu path (None: generate cfg.variant)."""
    cfg = cfg or DoubleSliderStudy()
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_study = time.perf_counter()
    if fmu is None:
        from generator.build import generate_fmu
        from generator.loading import load_model
        built = generate_fmu(load_model("double_slider", cfg.variant), sensitivities="all",
                             output_dir=out / "fmu")
        fmu = built.path
        log(f"generated {fmu}")
    runner = FMURunner(fmu, path=cfg.path)
    cfg.relative_tolerance = study_tolerance(cfg)
    missing = [n for n in cfg.design_vars if n not in runner.design_variables]
    if missing:
        raise ProblemError(f"{Path(fmu).name} has no design variable(s) {', '.join(missing)}")
    settings = dict(relative_tolerance=cfg.relative_tolerance)
    dv = list(cfg.design_vars)
    nominal = {n: float(runner.design_variables[n].start) for n in dv}
    dL = cfg.variation * float(runner.design_variables[cfg.varied].nominal)
    variations = {cfg.varied: (-dL, dL)}
    integrand = SquaredError(*cfg.tracking)
    popt_p = F.tracking_problem(runner, dv, cost=cfg.cost, **settings).setup()
    lacking = [n for n in _plot_outputs(cfg) if n not in runner.variables]
    if lacking:
        raise ProblemError(f"{Path(fmu).name} lacks the output(s) {', '.join(lacking)} the "
                           f"study needs (generate it with sensitivities='all')")
    inspect = Evaluator(runner, _plot_outputs(cfg), relative_tolerance=cfg.relative_tolerance)

    def metrics(design):
        tr = inspect.trajectory(design)
        smax = max(float(np.max(np.abs(tr[sens(v, p)]))) for v, p in cfg.sensitivity_signals)
        vu, _ = variability(tr, integrand, variations)
        return tr, {"J": float(tr[cfg.cost][-1]), "max_sensitivity": smax,
                    "max_variability": float(np.max(vu))}

    def stage(label):
        if progress is None:
            return None
        return lambda it: progress(label, it)

    results, trajs, extra = {}, {}, {}

    # ---- P-opt ----------------------------------------------------------------------
    nominal_J = metrics(nominal)[1]["J"]          # also says which path simulates
    log(f"simulating with {runner.describe_last_path()} at rtol {cfg.relative_tolerance:g} "
        f"(--path, --tolerance)")
    popt = solve(popt_p, nominal, method=cfg.method, progress=stage("popt"))
    k = kkt(popt_p, popt_p.vector(popt.design), popt_p.vector(nominal))
    J_popt = popt.objective
    trajs["popt"], m_popt = metrics(popt.design)
    results["popt"] = _entry(popt, popt.design, J_popt, m_popt, extra={
        "start": nominal, "start_cost": nominal_J, "kkt_relative_residual": k.relative_residual,
        "active": k.active})
    log(f"P-opt: J {nominal_J:.6g} -> {J_popt:.6g} in {popt.iterations} iterations, "
        f"{popt.simulations} simulations, {popt.wall_s:.2f} s")
    limit = (1 + cfg.cost_margin) * J_popt

    # ---- V-opt and S-opt from the P-opt design -------------------------------------
    for label, build, start_beta in (
            ("vopt", lambda: F.variability_problem(
                runner, dv, integrand, variations, cost=cfg.cost, cost_limit=limit,
                beta_ref=m_popt["max_variability"], **settings), m_popt["max_variability"]),
            ("sopt", lambda: F.sensitivity_problem(
                runner, dv, list(cfg.sensitivity_signals), cost=cfg.cost, cost_limit=limit,
                beta_ref=m_popt["max_sensitivity"], **settings), m_popt["max_sensitivity"])):
        prob = build()
        r = solve(prob, {**popt.design, F.BETA: start_beta * (1 + 1e-6)}, method=cfg.method,
                  progress=stage(label))
        design = {n: r.design[n] for n in dv}
        trajs[label], m = metrics(design)
        results[label] = _entry(r, design, m["J"], m, extra={
            "bound": r.design[F.BETA], "cost_limit": limit})
        what = "max variability" if label == "vopt" else "max sensitivity"
        key = "max_variability" if label == "vopt" else "max_sensitivity"
        log(f"{label[0].upper()}-opt: {what} {m_popt[key]:.6g} -> {m[key]:.6g}, J {m['J']:.6g} "
            f"({m['J'] / J_popt:.4f} J_popt), {r.simulations} simulations, {r.wall_s:.2f} s")

    # ---- T-opt around the S-opt design, and the band the P-opt design tolerates ----
    sopt_design = results["sopt"]["design"]
    J_nom = results["sopt"]["cost"]
    tol_p = F.tolerance_problem(runner, sopt_design, [cfg.varied], cost=cfg.cost,
                                nominal_cost=J_nom, change=cfg.tolerance_change, **settings)
    topt = solve(tol_p, F.tolerance_start(sopt_design, [cfg.varied]), method=cfg.method,
                 progress=stage("topt"))
    lower, upper = topt.design[f"lower_{cfg.varied}"], topt.design[f"upper_{cfg.varied}"]
    band_p = F.tolerance_problem(runner, popt.design, [cfg.varied], cost=cfg.cost,
                                 nominal_cost=J_popt, change=cfg.tolerance_change, **settings)
    pband = solve(band_p, F.tolerance_start(popt.design, [cfg.varied]), method=cfg.method)
    p_lower, p_upper = (pband.design[f"lower_{cfg.varied}"], pband.design[f"upper_{cfg.varied}"])

    # ---- verification by sampling inside the band (parallel map) --------------------
    t_s = time.perf_counter()
    values = np.linspace(sopt_design[cfg.varied] + lower, sopt_design[cfg.varied] + upper,
                         cfg.samples)
    with make_map(fmu, workers=cfg.workers, scheduler=cfg.scheduler) as mapper:
        samples = sweep(mapper, sopt_design, cfg.varied, values, [cfg.cost],
                        cfg.relative_tolerance, path=runner.last_path)
    bad = [s["error"] for s in samples if "error" in s]
    if bad:
        raise RuntimeError(f"{len(bad)} samples in the tolerance band failed: {bad[0]}")
    changes = np.array([abs(s[cfg.cost] - J_nom) / abs(J_nom) for s in samples])
    sampling = {"samples": int(cfg.samples), "largest_relative_cost_change": float(changes.max()),
                "bound": cfg.tolerance_change, "wall_s": time.perf_counter() - t_s,
                "workers": mapper.workers}
    trajs["topt"] = trajs["sopt"]
    ends = [inspect.trajectory({**sopt_design, cfg.varied: sopt_design[cfg.varied] + d})
            for d in (lower, upper)]
    results["topt"] = _entry(topt, dict(sopt_design), J_nom, metrics(sopt_design)[1], extra={
        "tolerances": {cfg.varied: [lower, upper]},
        "band": upper - lower,
        "cost_at_ends": [float(e[cfg.cost][-1]) for e in ends],
        "sampling": sampling,
        "popt_tolerances": {cfg.varied: [p_lower, p_upper]},
        "popt_band": p_upper - p_lower,
        "popt_band_simulations": pband.simulations})
    log(f"T-opt: band of {cfg.varied} [{lower:+.6g}, {upper:+.6g}] = {upper - lower:.6g} "
        f"(P-opt design tolerates {p_upper - p_lower:.6g}); {cfg.samples} samples: largest "
        f"|J - J_nom| / J_nom = {changes.max():.6g} (bound {cfg.tolerance_change})")

    wall = time.perf_counter() - t_study
    meta = {"fmu": str(fmu), "variant": cfg.variant, "method": cfg.method,
            "relative_tolerance": cfg.relative_tolerance, "path": runner.last_path,
            "path_description": runner.describe_last_path(), "J_popt": J_popt,
            "variation": {cfg.varied: [-dL, dL]}, "wall_s": wall}
    for entry in results.values():
        entry["study"] = meta
    (out / "results.json").write_text(json.dumps(results, indent=2))
    for label, tr in trajs.items():
        _write_csv(out / f"trajectories_{label}.csv", tr, integrand, variations, cfg)
    from .plots import plot_study
    pngs = plot_study(out, trajs, ends, results, cfg, variations)
    runner.close()
    return results, wall, pngs


def _entry(result, design, cost, m, extra=None):
    entry = {"design": {k: float(v) for k, v in design.items()}, "cost": float(cost),
             "constraints": result.constraints, "simulations": int(result.simulations),
             "wall_s": float(result.wall_s), "iterations": result.iterations,
             "success": result.success, "message": result.message,
             "objective": result.objective, "max_sensitivity": m["max_sensitivity"],
             "max_variability": m["max_variability"], "bad_points": len(result.bad_points)}
    entry.update(extra or {})
    return entry


def _write_csv(path, tr, integrand, variations, cfg):
    names = [n for n in _plot_outputs(cfg) if n in tr]
    cols = [tr.time] + [tr[n] for n in names]
    vu, vl = variability(tr, integrand, variations)
    su, sl = variability(tr, Signal(cfg.tracking[0]), variations)
    cols += [vu, vl, su, sl]
    header = ["time"] + names + [f"V^u[{integrand.describe()}]", f"V^l[{integrand.describe()}]",
                                 f"V^u[{cfg.tracking[0]}]", f"V^l[{cfg.tracking[0]}]"]
    np.savetxt(path, np.column_stack(cols), delimiter=",", comments="", fmt="%.12g",
               header=",".join(f'"{h}"' if "," in h else h for h in header))


def format_tables(results):
    """Thesis Tables 5.1 and 5.2 from a results.json dict."""
    names = list(results["popt"]["design"])
    lines = ["Table 5.1  optimal designs (set A)",
             f"{'':6s}" + "".join(f"{n:>11s}" for n in names) +
             f"{'cost J':>14s}{'J/J_popt':>10s}{'max|S|':>11s}{'max V^u':>11s}{'sims':>6s}"]
    Jp = results["popt"]["cost"]
    for key, label in (("popt", "P-opt"), ("vopt", "V-opt"), ("sopt", "S-opt")):
        e = results[key]
        lines.append(f"{label:6s}" + "".join(f"{e['design'][n]:11.5g}" for n in names) +
                     f"{e['cost']:14.6e}{e['cost'] / Jp:10.4f}{e['max_sensitivity']:11.5g}"
                     f"{e['max_variability']:11.4e}{e['simulations']:6d}")
    t = results["topt"]
    (var, (lo, hi)), = t["tolerances"].items()
    (_, (plo, phi)), = t["popt_tolerances"].items()
    s = t["sampling"]
    lines += ["", f"Table 5.2  tolerance on {var} (cost within {100 * s['bound']:g} % of nominal)",
              f"{'':12s}{'upper tol':>14s}{'lower tol':>14s}{'band':>14s}",
              f"{'P-opt':12s}{phi:+14.6e}{plo:+14.6e}{phi - plo:14.6e}",
              f"{'T-opt':12s}{hi:+14.6e}{lo:+14.6e}{hi - lo:14.6e}",
              f"band ratio T-opt / P-opt: {(hi - lo) / (phi - plo):.3f}; sampling: "
              f"{s['samples']} samples, largest relative cost change "
              f"{s['largest_relative_cost_change']:.6g}"]
    return "\n".join(lines)
