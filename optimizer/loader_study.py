"""The chained studies of the thesis: chapter 6, the construction loader.

    P-opt      controller only: minimise J(tf) over (a1, a2, c1, c2), pin A at nominal
    P-opt int  controller and structure: the gains and the pin (x_A, y_A), from P-opt
    S-opt int  min-max of the bucket angle's pin sensitivities
               max_t max(|d(th7)/d(x_A)|, |d(th7)/d(y_A)|) in epigraph form,
               subject to J <= 1.05 J_popt_int, from P-opt int
    T-opt      the widest tolerance box [x_A + lower, x_A + upper] x [y_A + ...]
               around the S-opt design with |J - J_nom| <= 0.2 % J_nom at the
               four ends and the four corners; then N samples in the box
               (corners included) confirm the bound

Robustness (shared/models/loader.md):

- the gains (magnitudes 1e2 .. 1e12) are optimised in log scale
  (`DesignProblem.add_design_var(..., log=True)`); their gradient is the
  exact d(J)/d(p) times dp/dz = p log(upper/lower);
- the frozen linear loop s^4 + a2 s^3 + a1 s^2 + k c2 s + k c1 at k = 4.6e-4
  screens every gain trial before it is simulated: an unstable one (Routh:
  a1 a2 <= k c2 or c2 (a1 a2 - k c2) <= a2^2 c1) is a bad point and is never
  simulated; the two Routh margins are also smooth constraints (in log form,
  `FrozenLoopMargin`), so the solver sees the boundary coming;
- the controller states' absolute tolerances are the FMU's nominals times the
  relative tolerance (fmpy's CVode); `controller_tolerances` reports what
  force error they correspond to.

`run_loader_study` writes DIR/results.json (shared/conventions.md), one
trajectory CSV and one PNG per design, comparison.png and tables.txt, and
returns (results, wall_s, pngs).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import formulations as F
from .evaluation import Evaluator
from .objectives import FinalValue, Response, sens
from .parallel import final_values, make_map
from .problem import ProblemError
from .runner import FMURunner
from .solve import kkt, solve

GAINS = ("a1", "a2", "c1", "c2")
PIN = ("x_A", "y_A")
K_FROZEN = 4.6e-4          # max (dL_tilt/dth7)/J_eff over the pin box, 1/(kg m)


# ---- frozen-loop stability screen ----------------------------------------------------------

def frozen_loop_margins(a1, a2, c1, c2, k=K_FROZEN):
    """The Routh margins of s^4 + a2 s^3 + a1 s^2 + k c2 s + k c1, in log form:
    (log(a1 a2 / (k c2)), log(c2 (a1 a2 - k c2) / (a2^2 c1))); both > 0 iff stable
    (for positive gains).  The second is -inf when the first is <= 0."""
    g1 = a1 * a2 - k * c2
    m1 = math.log(a1 * a2 / (k * c2))
    m2 = math.log(c2 * g1 / (a2 * a2 * c1)) if g1 > 0 else -math.inf
    return m1, m2


def frozen_loop_stable(a1, a2, c1, c2, k=K_FROZEN):
    return min(frozen_loop_margins(a1, a2, c1, c2, k)) > 0


def frozen_loop_poles(a1, a2, c1, c2, k=K_FROZEN):
    return np.roots([1.0, a2, a1, k * c2, k * c1])


class FrozenLoopScreen:
    """A `DesignProblem` screen: refuses gains whose frozen loop is unstable.
    Gains that are not design variables are taken from `fixed`."""

    def __init__(self, fixed, k=K_FROZEN):
        self.fixed, self.k = dict(fixed), k

    def __call__(self, x):
        g = {n: x.get(n, self.fixed.get(n)) for n in GAINS}
        m1, m2 = frozen_loop_margins(*(g[n] for n in GAINS), k=self.k)
        if m1 <= 0:
            return f"a1 a2 <= k c2 at k = {self.k:g}: unstable frozen loop"
        if m2 <= 0:
            return f"c2 (a1 a2 - k c2) <= a2^2 c1 at k = {self.k:g}: unstable frozen loop"
        return None


class FrozenLoopMargin(Response):
    """One Routh margin of the frozen loop (log form, > 0 when stable), of the
    design alone (no simulation); exact gradient."""
    case = None

    def __init__(self, which, fixed, k=K_FROZEN):
        if which not in (1, 2):
            raise ValueError("which must be 1 or 2")
        self.which, self.fixed, self.k = which, dict(fixed), k

    def _gains(self, x):
        return [float(x.get(n, self.fixed.get(n))) for n in GAINS]

    def value(self, traj, x):
        m = frozen_loop_margins(*self._gains(x), k=self.k)[self.which - 1]
        return np.array([max(m, -50.0)])

    def x_jacobian(self, x, names, m):
        a1, a2, c1, c2 = self._gains(x)
        k = self.k
        if self.which == 1:
            d = {"a1": 1 / a1, "a2": 1 / a2, "c2": -1 / c2}
        else:
            g = a1 * a2 - k * c2
            g = g if g > 0 else math.inf
            d = {"a1": a2 / g, "a2": a1 / g - 2 / a2, "c1": -1 / c1, "c2": 1 / c2 - k / g}
        jac = np.zeros((1, len(names)))
        for n, v in d.items():
            if n in names:
                jac[0, names.index(n)] = v
        return jac

    def describe(self):
        return ("log(a1 a2 / (k c2))" if self.which == 1
                else "log(c2 (a1 a2 - k c2) / (a2^2 c1))")


def add_stability(problem, fixed, margin=0.0, k=K_FROZEN):
    """The frozen-loop screen (bad point, no simulation) and both Routh margins as
    constraints `>= margin` on a problem whose design variables include gains."""
    problem.add_screen("frozen-loop", FrozenLoopScreen(fixed, k))
    for which in (1, 2):
        problem.add_constraint(f"frozen-loop margin {which}", FrozenLoopMargin(which, fixed, k),
                               lower=margin, ref=1.0)
    return problem


# ---- the study -----------------------------------------------------------------------------

@dataclass
class LoaderStudy:
    """Settings of the chapter 6 chain (defaults: shared/models/loader.md)."""
    variant: str = "minimal"
    cost: str = "J"
    signal: str = "th7"                        # bucket angle
    cost_margin: float = 0.05                  # J <= 1.05 J_popt_int
    tolerance_change: float = 0.002            # |J - J_nom| <= 0.2 % J_nom
    tolerance_span: float = 0.1                # each offset of the pin in [-0.1, 0.1] m
    current_tolerance: float = 1e-3            # Table 6.3's "current" +-1 mm
    samples: int = 32                          # incl. the 4 corners
    stability_margin: float = 0.05             # Routh margins >= this (log form) as
                                               # constraints; the screen refuses < 0, so a
                                               # linearised step to the bound stays stable
    method: str = "SLSQP"
    # Model Exchange (fmpy's CVode, BDF) by measurement: with the study's gains the
    # minimal loader is stiff for the explicit Dormand-Prince (stability-limited, ~650
    # steps for 3 s: 105 ms at rtol 1e-6 against CVode's 48 ms at 1e-8 for the same J
    # accuracy), and the minimal form has no state Jacobian for the Rosenbrock method.
    path: str = "me"
    relative_tolerance: float = 1e-8
    output_interval: float = 0.01              # 301 output points (the spec)
    maxiter: int = 100
    tol: float = 1e-10                         # SLSQP ftol on the scaled objective (P-opt)
    sopt_tol: float = 1e-7                     # ... of S-opt (FD gradients: noisier)
    topt_tol: float = 1e-7                     # ... of T-opt (1e-5 stops short of the bound)
    topt_relative_tolerance: float = 1e-10     # T-opt and sampling: J to ~1e-9, far below
                                               # the 0.2 % band's resolution needs
    topt_maxiter: int = 25
    refine_rounds: int = 3                     # T-opt re-solves with failing samples added
    sampling_slack: float = 1e-3               # samples within bound * (1 + slack) pass
    sopt_fd_step: float = 1e-3                 # FD step (scaled) of the S-opt gradients
    seed: int = 6
    workers: int | None = None
    scheduler: str | None = None
    extra: dict = field(default_factory=dict)


def _outputs(cfg):
    names = ["th2", "dth2", cfg.signal, f"d{cfg.signal}", "u", "f", cfg.cost, "L_tilt",
             "x7", "y7", "xc1", "xc2"]
    names += [sens(cfg.signal, p) for p in PIN] + [sens(cfg.cost, p) for p in PIN + GAINS]
    return list(dict.fromkeys(names))


def controller_tolerances(runner, relative_tolerance, gains):
    """The absolute tolerances CVode gives the controller states (rtol x nominal, as
    fmpy sets them) and the tilt force error each stands for (c_i x atol)."""
    out = {}
    for state, gain in (("xc1", "c1"), ("xc2", "c2")):
        nominal = float(runner.variables[state].nominal)
        atol = relative_tolerance * nominal
        out[state] = {"nominal": nominal, "absolute_tolerance": atol,
                      "force_error_N": {"nominal_gain": atol * float(runner.parameters[gain].start),
                                        "design": atol * gains[gain]}}
    return out


def sample_fractions(n, seed=6):
    """n points of the unit box: its 4 corners, its 4 edge midpoints, then scrambled
    Halton points inside (seeded)."""
    from scipy.stats import qmc
    pts = [(a, b) for a in (0.0, 1.0) for b in (0.0, 1.0)]
    pts += [(0.0, 0.5), (1.0, 0.5), (0.5, 0.0), (0.5, 1.0)]
    pts = pts[:n]
    if n > len(pts):
        u = qmc.Halton(2, scramble=True, seed=seed).random(n - len(pts))
        pts += [(float(a), float(b)) for a, b in u]
    return pts


def at_fractions(nominal, tolerances, fractions):
    """Designs at fractions (a_x, a_y) of the box nominal + [lower, upper]."""
    (px, (xl, xu)), (py, (yl, yu)) = tolerances.items()
    return [{**nominal, px: nominal[px] + xl + a * (xu - xl), py: nominal[py] + yl + b * (yu - yl)}
            for a, b in fractions]


def run_loader_study(output_dir, fmu=None, cfg: LoaderStudy | None = None, progress=None,
                     log=print):
    """Run the chapter 6 chain; `fmu` is an .fmu path (None: generate cfg.variant)."""
    cfg = cfg or LoaderStudy()
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_study = time.perf_counter()
    if fmu is None:
        from generator.build import generate_fmu
        from generator.loading import load_model
        t0 = time.perf_counter()
        built = generate_fmu(load_model("loader", cfg.variant), sensitivities="all",
                             output_dir=out / "fmu")
        fmu = built.path
        log(f"generated {fmu} ({built.n_states} states) in {time.perf_counter() - t0:.1f} s")
    runner = FMURunner(fmu, path=cfg.path)
    missing = [n for n in PIN + GAINS if n not in runner.design_variables]
    if missing:
        raise ProblemError(f"{Path(fmu).name} has no design variable(s) {', '.join(missing)}")
    lacking = [n for n in _outputs(cfg) if n not in runner.variables]
    if lacking:
        raise ProblemError(f"{Path(fmu).name} lacks the output(s) {', '.join(lacking)} the "
                           f"study needs (generate it with sensitivities='all')")
    settings = dict(relative_tolerance=cfg.relative_tolerance,
                    output_interval=cfg.output_interval)
    nominal = {n: float(runner.design_variables[n].start) for n in PIN + GAINS}
    inspect = Evaluator(runner, _outputs(cfg), **settings)
    signals = [(cfg.signal, p) for p in PIN]

    def metrics(design):
        tr = inspect.trajectory(design)
        peaks = {p: float(np.max(np.abs(tr[sens(v, p)]))) for v, p in signals}
        return tr, {"J": float(tr[cfg.cost][-1]), "max_sensitivity": max(peaks.values()),
                    "peak_sensitivities": peaks,
                    "max_abs_th7": float(np.max(np.abs(tr[cfg.signal]))),
                    "max_abs_u": float(np.max(np.abs(tr["u"]))),
                    "frozen_loop_margins": list(frozen_loop_margins(
                        *(design.get(n, nominal[n]) for n in GAINS))),
                    "frozen_loop_poles_max_real": float(np.max(np.real(frozen_loop_poles(
                        *(design.get(n, nominal[n]) for n in GAINS)))))}

    def stage(label):
        return None if progress is None else (lambda it: progress(label, it))

    def run(label, problem, start, tol=None, maxiter=None):
        return solve(problem, start, method=cfg.method, maxiter=maxiter or cfg.maxiter,
                     tol=cfg.tol if tol is None else tol, progress=stage(label))

    results, trajs = {}, {}
    tr0, m0 = metrics(nominal)
    J0 = m0["J"]
    ctol = controller_tolerances(runner, cfg.relative_tolerance, nominal)
    log(f"simulating with {runner.describe_last_path()} at rtol {cfg.relative_tolerance:g} "
        f"(--path, --tolerance)")
    log(f"nominal design: J {J0:.6g}, peak pin sensitivity {m0['max_sensitivity']:.6g} rad/m; "
        f"controller state tolerances rtol x nominal: xc1 {ctol['xc1']['absolute_tolerance']:.3g} "
        f"({ctol['xc1']['force_error_N']['nominal_gain']:.2g} N through c1), xc2 "
        f"{ctol['xc2']['absolute_tolerance']:.3g} "
        f"({ctol['xc2']['force_error_N']['nominal_gain']:.2g} N through c2)")

    # ---- P-opt: controller only --------------------------------------------------------
    p1 = F.tracking_problem(runner, list(GAINS), cost=cfg.cost, log=GAINS, name="popt",
                            **settings)
    add_stability(p1, nominal, cfg.stability_margin)
    popt = run("popt", p1.setup(), {n: nominal[n] for n in GAINS})
    d_popt = {**nominal, **popt.design}
    trajs["popt"], m = metrics(d_popt)
    k1 = kkt(p1, p1.vector(popt.design), p1.vector({n: nominal[n] for n in GAINS}))
    results["popt"] = _entry(popt, d_popt, m, p1, extra={
        "start": dict(nominal), "start_cost": J0, "kkt_relative_residual": k1.relative_residual,
        "active": k1.active})
    log(f"P-opt: J {J0:.6g} -> {m['J']:.6g} in {popt.iterations} iterations, "
        f"{popt.simulations} simulations, {len(popt.bad_points)} bad points, {popt.wall_s:.2f} s")

    # ---- P-opt int: controller and pin, from P-opt ---------------------------------------
    p2 = F.tracking_problem(runner, list(PIN + GAINS), cost=cfg.cost, log=GAINS,
                            name="popt_int", **settings)
    add_stability(p2, nominal, cfg.stability_margin)
    pint = run("popt_int", p2.setup(), d_popt)
    d_pint = dict(pint.design)
    trajs["popt_int"], m = metrics(d_pint)
    k2 = kkt(p2, p2.vector(d_pint), p2.vector(d_popt))
    J_pint = m["J"]
    results["popt_int"] = _entry(pint, d_pint, m, p2, extra={
        "start": d_popt, "kkt_relative_residual": k2.relative_residual, "active": k2.active,
        "cost_vs_popt": J_pint / results["popt"]["cost"]})
    log(f"P-opt int: J {results['popt']['cost']:.6g} -> {J_pint:.6g} "
        f"({100 * (1 - J_pint / results['popt']['cost']):.2f} % lower) in {pint.iterations} "
        f"iterations, {pint.simulations} simulations, {pint.wall_s:.2f} s")

    # ---- S-opt int: min-max pin sensitivity, J <= 1.05 J_popt_int ------------------------
    limit = (1 + cfg.cost_margin) * J_pint
    s_start = results["popt_int"]["max_sensitivity"]
    p3 = F.sensitivity_problem(runner, list(PIN + GAINS), signals, cost=cfg.cost,
                               cost_limit=limit, beta_ref=s_start, log=GAINS, name="sopt_int",
                               fd_step=cfg.sopt_fd_step, **settings)
    add_stability(p3, nominal, cfg.stability_margin)
    sopt = run("sopt_int", p3.setup(), {**d_pint, F.BETA: s_start * (1 + 1e-6)},
               tol=cfg.sopt_tol)
    d_sopt = {n: sopt.design[n] for n in PIN + GAINS}
    trajs["sopt_int"], m = metrics(d_sopt)
    results["sopt_int"] = _entry(sopt, d_sopt, m, p3, extra={
        "start": d_pint, "bound": sopt.design[F.BETA], "cost_limit": limit,
        "cost_vs_popt_int": m["J"] / J_pint,
        "max_sensitivity_before": s_start})
    log(f"S-opt int: peak pin sensitivity {s_start:.6g} -> {m['max_sensitivity']:.6g} rad/m "
        f"({100 * (1 - m['max_sensitivity'] / s_start):.1f} % lower), J {m['J']:.6g} "
        f"({m['J'] / J_pint:.4f} J_popt_int), {sopt.iterations} iterations, "
        f"{sopt.simulations} simulations, {sopt.wall_s:.2f} s")

    # ---- T-opt: tolerance box on the pin around the S-opt design -------------------------
    # constraints at the 4 ends, the 4 corners and the 4 edge midpoints; sampling then
    # checks the box, and a sample beyond the bound becomes one more constraint point
    # (up to cfg.refine_rounds re-solves, warm-started), each round with fresh samples
    tsettings = dict(settings, relative_tolerance=cfg.topt_relative_tolerance)
    rt = cfg.topt_relative_tolerance
    J_nom = float(Evaluator(runner, [cfg.cost], **tsettings).trajectory(d_sopt)[cfg.cost][-1])
    spans = {p: cfg.tolerance_span for p in PIN}
    points = [(0.5, 0.0), (0.5, 1.0), (0.0, 0.5), (1.0, 0.5)]
    start = {f"{e}_{p}": s * cfg.current_tolerance for p in PIN
             for e, s in (("lower", -1.0), ("upper", 1.0))}
    current = {p: [-cfg.current_tolerance, cfg.current_tolerance] for p in PIN}
    rounds, t_sims, t_wall, t_iters = [], 0, 0.0, 0
    limit_ok = cfg.tolerance_change * (1 + cfg.sampling_slack)
    with make_map(fmu, workers=cfg.workers, scheduler=cfg.scheduler) as mapper:
        current_items = [(d, [cfg.cost], rt, runner.path_choice)
                         for d in at_fractions(d_sopt, current, sample_fractions(4))]
        current_changes = np.array([abs(s[cfg.cost] - J_nom) / abs(J_nom)
                                    for s in mapper.map(final_values, current_items)])
        for rnd in range(cfg.refine_rounds + 1):
            p4 = F.tolerance_problem(runner, d_sopt, list(PIN), cost=cfg.cost,
                                     nominal_cost=J_nom, change=cfg.tolerance_change,
                                     spans=spans, corners=True, points=list(points),
                                     objective="log",
                                     **tsettings).setup()
            topt = run("topt", p4, start, tol=cfg.topt_tol,
                       maxiter=min(cfg.maxiter, cfg.topt_maxiter))
            t_sims, t_wall, t_iters = (t_sims + topt.simulations, t_wall + topt.wall_s,
                                       t_iters + topt.iterations)
            tolerances = {p: [topt.design[f"lower_{p}"], topt.design[f"upper_{p}"]] for p in PIN}
            t_s = time.perf_counter()
            fractions = sample_fractions(cfg.samples, cfg.seed + rnd)
            designs = at_fractions(d_sopt, tolerances, fractions)
            samples = mapper.map(final_values, [(d, [cfg.cost], rt, runner.path_choice)
                                                for d in designs])
            bad = [s["error"] for s in samples if "error" in s]
            if bad:
                raise RuntimeError(f"{len(bad)} samples in the tolerance box failed: {bad[0]}")
            box_changes = np.array([abs(s[cfg.cost] - J_nom) / abs(J_nom) for s in samples])
            t_wall += time.perf_counter() - t_s
            worst = [i for i in np.argsort(-box_changes) if box_changes[i] > limit_ok][:3]
            rounds.append({"tolerances": tolerances, "constraint_points": len(points),
                           "simulations": topt.simulations, "samples": len(samples),
                           "largest_relative_cost_change": float(box_changes.max()),
                           "added_points": [list(fractions[i]) for i in worst]})
            log(f"T-opt round {rnd}: x_A [{tolerances['x_A'][0]:+.5f}, "
                f"{tolerances['x_A'][1]:+.5f}] m, y_A [{tolerances['y_A'][0]:+.5f}, "
                f"{tolerances['y_A'][1]:+.5f}] m, {len(points) + 8} constraint points, "
                f"{topt.simulations} simulations; {len(samples)} samples: largest relative "
                f"cost change {box_changes.max():.6g}")
            if not worst or rnd == cfg.refine_rounds:
                break
            points += [tuple(fractions[i]) for i in worst]
            start = dict(topt.design)
        workers = mapper.workers
    sampling = {"samples": len(samples),
                "largest_relative_cost_change": float(box_changes.max()),
                "largest_at_corners": float(box_changes[:4].max()),
                "bound": cfg.tolerance_change, "slack": cfg.sampling_slack,
                "within_bound": bool(box_changes.max() <= limit_ok),
                "points": [{p: d[p] for p in PIN} | {"relative_cost_change": float(c)}
                           for d, c in zip(designs, box_changes)],
                "seed": cfg.seed + len(rounds) - 1, "workers": workers}
    topt.simulations, topt.wall_s, topt.iterations = t_sims, t_wall, t_iters
    corners = [{p: float(d[p] - d_sopt[p]) for p in PIN} for d in designs[:4]]
    ends = [inspect.trajectory(d) for d in designs[:4]]
    trajs["topt"] = trajs["sopt_int"]
    results["topt"] = _entry(topt, d_sopt, metrics(d_sopt)[1], p4, extra={
        "tolerances": tolerances,
        "bands": {p: hi - lo for p, (lo, hi) in tolerances.items()},
        "sampling": sampling,
        "current": {"tolerances": current,
                    "largest_relative_cost_change_at_corners": float(current_changes.max())},
        "cost_nominal": J_nom,
        "cost_at_corners": [float(e[cfg.cost][-1]) for e in ends],
        "rounds": rounds, "constraint_points": 8 + len(points),
        "solver_simulations": t_sims})
    results["topt"]["simulations"] += sum(r["samples"] for r in rounds) + len(current_items)
    log(f"T-opt: x_A band [{tolerances['x_A'][0]:+.5f}, {tolerances['x_A'][1]:+.5f}] m, y_A band "
        f"[{tolerances['y_A'][0]:+.5f}, {tolerances['y_A'][1]:+.5f}] m after {len(rounds)} "
        f"round(s), {t_iters} iterations, {results['topt']['simulations']} simulations "
        f"(samples incl.); {len(samples)} samples (corners incl.): largest |J - J_nom| / J_nom "
        f"= {box_changes.max():.6g} (bound {cfg.tolerance_change}); +-1 mm box: "
        f"{current_changes.max():.3g}")

    wall = time.perf_counter() - t_study
    meta = {"fmu": str(fmu), "variant": cfg.variant, "method": cfg.method,
            "relative_tolerance": cfg.relative_tolerance, "output_interval": cfg.output_interval,
            "path": runner.last_path, "path_description": runner.describe_last_path(),
            "frozen_loop_k": K_FROZEN, "log_scaled": list(GAINS),
            "nominal_design": nominal, "nominal_cost": J0,
            "nominal_max_sensitivity": m0["max_sensitivity"],
            "controller_tolerances": ctol, "wall_s": wall}
    for entry in results.values():
        entry["study"] = meta
    tables = format_tables(results)
    for key, row in table_rows(results).items():
        results[key]["table"] = row
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "tables.txt").write_text(tables + "\n")
    for label, tr in trajs.items():
        _write_csv(out / f"trajectories_{label}.csv", tr, cfg,
                   corners=list(zip(corners, ends)) if label == "topt" else ())
    from .plots import plot_loader_study
    pngs = plot_loader_study(out, trajs, list(zip(corners, ends)), results, cfg)
    runner.close()
    return results, wall, pngs


def _entry(result, design, m, problem, extra=None):
    entry = {"design": {k: float(v) for k, v in design.items()}, "cost": float(m["J"]),
             "constraints": result.constraints, "simulations": int(result.simulations),
             "wall_s": float(result.wall_s), "iterations": result.iterations,
             "success": result.success, "message": result.message,
             "objective": result.objective, "max_sensitivity": m["max_sensitivity"],
             "peak_sensitivities": m["peak_sensitivities"], "max_abs_th7": m["max_abs_th7"],
             "max_abs_u": m["max_abs_u"], "frozen_loop_margins": m["frozen_loop_margins"],
             "bad_points": len(result.bad_points), "screened": int(problem.screened)}
    entry.update(extra or {})
    return entry


def _write_csv(path, tr, cfg, corners=()):
    names = [n for n in _outputs(cfg) if n in tr]
    cols = [tr.time] + [tr[n] for n in names]
    header = ["time"] + names
    for off, e in corners:
        tag = ",".join(f"{p}{v:+.5f}" for p, v in off.items())
        for n in (cfg.signal, "u", cfg.cost):
            cols.append(e[n])
            header.append(f"{n}[{tag}]")
    np.savetxt(path, np.column_stack(cols), delimiter=",", comments="", fmt="%.12g",
               header=",".join(f'"{h}"' if "," in h else h for h in header))


LABELS = (("popt", "P-opt"), ("popt_int", "P-opt int"), ("sopt_int", "S-opt int"))


def table_rows(results):
    rows = {}
    for key, _ in LABELS:
        e = results[key]
        rows[key] = {**{n: e["design"][n] for n in PIN + GAINS}, "cost": e["cost"],
                     "max_sensitivity": e["max_sensitivity"]}
    t = results["topt"]
    rows["topt"] = {"current": {p: {"lower": lo, "upper": hi, "band": hi - lo}
                                for p, (lo, hi) in t["current"]["tolerances"].items()},
                    "T-opt": {p: {"lower": lo, "upper": hi, "band": hi - lo}
                              for p, (lo, hi) in t["tolerances"].items()}}
    return rows


def format_tables(results):
    """Thesis Tables 6.2 and 6.3 from a results.json dict."""
    lines = ["Table 6.2  optimal designs for the construction loader linkage",
             f"{'':10s}{'x_A (m)':>10s}{'y_A (m)':>10s}{'a1':>12s}{'a2':>10s}{'c1':>12s}"
             f"{'c2':>12s}{'cost J':>13s}{'max|dth7/dpin|':>16s}{'sims':>6s}{'wall s':>8s}"]
    for key, label in LABELS:
        e = results[key]
        d = e["design"]
        lines.append(f"{label:10s}{d['x_A']:10.4f}{d['y_A']:10.4f}{d['a1']:12.6g}"
                     f"{d['a2']:10.6g}{d['c1']:12.5e}{d['c2']:12.5e}{e['cost']:13.6e}"
                     f"{e['max_sensitivity']:16.6g}{e['simulations']:6d}{e['wall_s']:8.1f}")
    t = results["topt"]
    s = t["sampling"]
    lines += ["", f"Table 6.3  tolerances of the tilt cylinder's ground pin A (cost within "
              f"{100 * s['bound']:g} % of nominal at every end and corner)",
              f"{'':8s}{'':6s}{'lower tol (m)':>15s}{'upper tol (m)':>15s}{'band (m)':>12s}"]
    for label, tol in (("current", t["current"]["tolerances"]), ("T-opt", t["tolerances"])):
        for p, (lo, hi) in tol.items():
            lines.append(f"{label:8s}{p + '-tol':6s}{lo:+15.6f}{hi:+15.6f}{hi - lo:12.6f}")
    lines.append(f"sampling: {s['samples']} samples in the T-opt box (4 corners included), "
                 f"largest relative cost change {s['largest_relative_cost_change']:.6g} "
                 f"(bound {s['bound']:g}); the +-1 mm box changes the cost by at most "
                 f"{t['current']['largest_relative_cost_change_at_corners']:.3g}")
    return "\n".join(lines)
