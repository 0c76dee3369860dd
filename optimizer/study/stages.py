"""The stages of a study: one function per problem type of the thesis (and
the Pareto front beyond it).

    entry = STAGES[stage.type](ctx, stage)

Each takes the study context (engine.py: the runner, the problems, the
results of the earlier stages, logging) and the stage's declaration, and
returns the stage's results.json entry: `design` (every design variable),
`cost`, `constraints`, `simulations`, `wall_s`, the solver's report, the
design's metrics, and what is particular to the type.  The entries of
earlier stages are the only state passed on, so a study can resume from
its results.json.
"""
from __future__ import annotations

import itertools
import json
import math
import time

import numpy as np

from .. import formulations as F
from ..errors import StageError
from ..evaluation import Evaluator
from ..objectives import peak_abs_of, sens, variability_peak
from .multistart import solve_from_starts
from .problems import StudyProblems, integrand_of

__all__ = ["run_popt", "run_sopt", "run_vopt", "run_topt", "run_sampling", "run_pareto",
           "pareto_point", "solver_entry", "peak_sensitivity", "peak_variability",
           "corner_fractions", "face_centre_fractions", "sample_fractions", "at_fractions"]


def solver_entry(result, design, cost, metrics, problem, extra=None):
    """The fields every optimising stage reports in its results.json entry.

    Parameters
    ----------
    result : codesign.optimizer.solve.OptimizationResult
        The solve's result.
    design : dict
        The full design found (every [design] variable).
    cost : float
        Its cost.
    metrics : dict
        Its metrics (`StudyProblems.metrics`); all but "J" are added.
    problem : codesign.optimizer.problem.DesignProblem
        The problem solved (its screens and gradient mode are reported).
    extra : dict, optional
        Further fields.

    Returns
    -------
    dict
        "design", "cost", "constraints", "simulations", "wall_s",
        "iterations", "solver_iterations", "status" (with "termination", the
        numbers that decide it), "success" (status converged), "message" (the
        status's reason), "objective", "bad_points", "screened", "gradients"
        (and "gradient_steps" with finite differences), the metrics and `extra`.
    """
    entry = {"design": {k: float(v) for k, v in design.items()}, "cost": float(cost),
             "constraints": result.constraints, "simulations": int(result.simulations),
             "wall_s": float(result.wall_s), "iterations": result.iterations,
             "solver_iterations": result.solver_iterations,
             **status_fields(result),
             "objective": result.objective, "bad_points": len(result.bad_points),
             "screened": int(problem.screened), "gradients": problem.describe_gradients()}
    if problem.gradient_mode == "fd" or any(r.second_order for _, r in problem.responses
                                            if r.case is not None):
        entry["gradient_steps"] = problem.gradient_steps(problem.vector(result.design))
    entry.update({k: v for k, v in metrics.items() if k != "J"})
    entry.update(extra or {})
    return entry


def status_fields(result):
    """The fields that say how a solve ended, for a results.json entry or a Pareto point.

    Parameters
    ----------
    result : codesign.optimizer.solve.OptimizationResult
        The solve's result.

    Returns
    -------
    dict
        "status", "success" (status converged), "message" (the status's
        reason), "kkt_residual", "max_violation" and "termination" (the
        thresholds, the accuracy they come from, the active set, the violated
        constraints, the solver's own message).
    """
    t = result.termination
    out = {"status": result.status, "success": result.status == "converged",
           "message": result.message}
    if t is not None:
        out.update({"kkt_residual": t.kkt_residual, "max_violation": t.max_violation,
                    "termination": t.to_dict()})
    if result.restarts:
        out["restarts"] = list(result.restarts)
    return out


def verdict(status, message):
    """A line's ending that gives a result's status (its reason unless converged).

    Parameters
    ----------
    status : str
        The status.
    message : str
        Its reason.

    Returns
    -------
    str
    """
    return "; converged" if status == "converged" else f"; {status.upper()}: {message}"


def _verdict(result):
    return verdict(result.status, result.message)


def _start_of(ctx, stage, default):
    name = stage.start or default
    return name, ctx.design_of(name)


def peak_sensitivity(tr, signals):
    """The largest |d(v)/d(p)(t)| over the signals, between the output times too.

    The continuous peak of each signal (`codesign.optimizer.objectives.peak_abs_of`):
    Hermite where the trajectory holds ``der(d(v)/d(p))``, else the
    four-point cubic (`codesign.optimizer.peaks`).

    Parameters
    ----------
    tr : codesign.optimizer.evaluation.Trajectory
        A simulation with the sensitivity outputs.
    signals : list of (str, str)
        The (v, p) pairs.

    Returns
    -------
    float
    """
    return max(peak_abs_of(tr, sens(v, p)) for v, p in signals)


def peak_variability(tr, problems, vspec, bound):
    """The largest V^u(t) (bound "upper") or -V^l(t) (bound "lower"), between the output times too.

    The largest of the branches' continuous peaks
    (`codesign.optimizer.objectives.variability_peak`), the values a continuous V-opt
    bounds.

    Parameters
    ----------
    tr : codesign.optimizer.evaluation.Trajectory
        A simulation with the integrand's outputs and sensitivities.
    problems : codesign.optimizer.study.problems.StudyProblems
        The study's problems (they convert the variations to absolute units).
    vspec : codesign.optimizer.study.spec.VariabilitySpec
        The variability.
    bound : {"upper", "lower"}
        Which one.

    Returns
    -------
    float
    """
    return variability_peak(tr, integrand_of(vspec.integrand), problems.variations(vspec), bound)


def _peak_sensitivity(ctx, design, signals):
    names = [sens(v, p) for v, p in signals]
    ctx.require(names, "sensitivity outputs: generate the FMU with the sensitivities of these "
                "parameters")
    return peak_sensitivity(ctx.trajectory(design, ctx.problems.peak_outputs(names)), signals)


def _peak_variability(ctx, design, vspec, bound):
    names = integrand_of(vspec.integrand).outputs(list(vspec.variations))
    ctx.require(names, "the variability is built from sensitivity outputs: generate the FMU "
                "with the sensitivities of the varied parameters")
    return peak_variability(ctx.trajectory(design, ctx.problems.variability_outputs(vspec)),
                            ctx.problems, vspec, bound)


# ---- P-opt ------------------------------------------------------------------------------

def _relative_change(before, after):
    """'12.34 % lower' or 'higher' (a start outside the constraints can cost less, or have a
    lower peak), or the difference where the value before is 0."""
    if before == 0:
        return f"{after - before:+.6g}"
    change = 100 * (1 - after / before)
    return f"{abs(change):.2f} % {'lower' if change >= 0 else 'higher'}"


def run_popt(ctx, stage):
    """Run a popt stage: minimise the cost from its start design.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context: runner, problems, the earlier stages' results.
    stage : codesign.optimizer.study.spec.StageSpec
        The stage's declaration.

    Returns
    -------
    dict
        The stage's results.json entry: "design", "cost", "constraints",
        "simulations", "wall_s", the solver's report (`solver_entry`), the
        design's metrics, and "start", "start_cost", the KKT residual and the active bounds.
    """
    start_name, base = _start_of(ctx, stage, "nominal")
    names = ctx.problems.stage_design(stage)
    problem = ctx.problems_for(stage).popt(stage, base).setup()
    start = {n: base[n] for n in names}
    result, starts = solve_from_starts(ctx, stage, problem, start, kind="popt", base=base)
    design = {**base, **result.design}
    m = ctx.metrics(design)
    start_cost = ctx.metrics(base)["J"]
    extra = {"start": dict(base), "start_cost": start_cost,
             "active": result.termination.active if result.termination else []}
    if start_name != "nominal":
        extra[f"cost_vs_{start_name}"] = m["J"] / start_cost
    extra.update(starts or {})
    ctx.log(f"{ctx.title(stage)}: {ctx.cost_label} {start_cost:.6g} -> {m['J']:.6g} "
            f"({_relative_change(start_cost, m['J'])}) in {result.iterations} iterations, "
            f"{result.simulations} simulations, {len(result.bad_points)} bad points, "
            f"{result.wall_s:.2f} s{_verdict(result)}")
    return solver_entry(result, design, m["J"], m, problem, extra)


# ---- S-opt and V-opt: min-max in epigraph form, cost bounded by a reference ---------------

def _min_max(ctx, stage, kind):
    ref_cost = ctx.cost_of(stage.reference)
    limit = (1 + stage.margin) * ref_cost
    _, base = _start_of(ctx, stage, stage.reference)
    names = ctx.problems.stage_design(stage)
    if kind == "sopt":
        signals = ctx.problems.signals(stage)
        before = _peak_sensitivity(ctx, base, signals)
        problem = ctx.problems_for(stage).sopt(stage, base, limit, before).setup()
        what, key = "peak sensitivity", "max_sensitivity"
    else:
        vspec = ctx.problems.variability_spec(stage)
        before = _peak_variability(ctx, base, vspec, stage.bound)
        problem = ctx.problems_for(stage).vopt(stage, base, limit, before).setup()
        what, key = "peak variability", "max_variability"
    start = {**{n: base[n] for n in names}, F.BETA: before * (1 + 1e-6)}
    result, starts = solve_from_starts(ctx, stage, problem, start, kind=kind, base=base,
                                       cost_limit=limit, beta_ref=before)
    design = {**base, **{n: result.design[n] for n in names}}
    m = ctx.metrics(design)
    if kind == "sopt":
        after = _peak_sensitivity(ctx, design, signals)
    else:
        after = _peak_variability(ctx, design, vspec, stage.bound)
    extra = {"start": dict(base), "bound": result.design[F.BETA], "cost_limit": limit,
             f"cost_vs_{stage.reference}": m["J"] / ref_cost, f"{key}_before": before,
             f"{key}_of_stage": after, **(starts or {})}
    ctx.log(f"{ctx.title(stage)}: {what} {before:.6g} -> {after:.6g} "
            f"({_relative_change(before, after)}), {ctx.cost_label} {m['J']:.6g} "
            f"({m['J'] / ref_cost:.4f} x {ctx.title(stage.reference)}), {result.iterations} "
            f"iterations, {result.simulations} simulations, {result.wall_s:.2f} s"
            f"{_verdict(result)}")
    return solver_entry(result, design, m["J"], m, problem, extra)


def run_sopt(ctx, stage):
    """Run a sopt stage: minimise the peak sensitivity, the cost within a margin.

    The cost is bounded by (1 + margin) times the reference stage's.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context: runner, problems, the earlier stages' results.
    stage : codesign.optimizer.study.spec.StageSpec
        The stage's declaration.

    Returns
    -------
    dict
        The stage's results.json entry: "design", "cost", "constraints",
        "simulations", "wall_s", the solver's report (`solver_entry`), the
        design's metrics, and the bound beta, the cost limit, the peak before and after.
    """
    return _min_max(ctx, stage, "sopt")


def run_vopt(ctx, stage):
    """Run a vopt stage: minimise the peak variability, the cost within a margin.

    The cost is bounded by (1 + margin) times the reference stage's.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context: runner, problems, the earlier stages' results.
    stage : codesign.optimizer.study.spec.StageSpec
        The stage's declaration.

    Returns
    -------
    dict
        The stage's results.json entry: "design", "cost", "constraints",
        "simulations", "wall_s", the solver's report (`solver_entry`), the
        design's metrics, and the bound beta, the cost limit, the peak before and after.
    """
    return _min_max(ctx, stage, "vopt")


# ---- T-opt: the widest tolerance box, checked by sampling ----------------------------------

def corner_fractions(n):
    """The corners of the unit box, as fractions of each band.

    Parameters
    ----------
    n : int
        The number of dimensions.

    Returns
    -------
    list of tuple
        2^n tuples of 0.0 and 1.0, in ``itertools.product`` order.

    Examples
    --------
    >>> corner_fractions(2)
    [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0)]
    """
    return [tuple(float(a) for a in c) for c in itertools.product((0.0, 1.0), repeat=n)]


def face_centre_fractions(n, last_first=False):
    """The centre of every face of the unit box: one coordinate at 0 or 1, the others at 1/2.

    Parameters
    ----------
    n : int
        The number of dimensions.
    last_first : bool, optional
        Order the faces by the last coordinate first (default False).

    Returns
    -------
    list of tuple
        2n points, by coordinate (in 2-D the edge midpoints).

    Examples
    --------
    >>> face_centre_fractions(2)
    [(0.0, 0.5), (1.0, 0.5), (0.5, 0.0), (0.5, 1.0)]
    """
    out = []
    for j in (reversed(range(n)) if last_first else range(n)):
        for end in (0.0, 1.0):
            out.append(tuple(end if i == j else 0.5 for i in range(n)))
    return out


def sample_fractions(n_dim, count, method, seed):
    """Points of the unit box that check a tolerance box.

    Parameters
    ----------
    n_dim : int
        The number of dimensions.
    count : int
        The number of points.
    method : {"grid", "halton"}
        "grid": `count` evenly spaced points (one dimension), or a full grid
        of about count^(1/n) points per axis; "halton": the corners, the face
        centres, then scrambled Halton points, `count` in all.
    seed : int
        The seed of the Halton sequence.

    Returns
    -------
    list of tuple

    Examples
    --------
    >>> sample_fractions(1, 3, "grid", 0)
    [(0.0,), (0.5,), (1.0,)]
    >>> len(sample_fractions(2, 10, "halton", 6)), sample_fractions(2, 10, "halton", 6)[:4]
    (10, [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0)])
    """
    if method == "grid":
        per = max(2, int(round(count ** (1.0 / n_dim))))
        axis = np.linspace(0.0, 1.0, per if n_dim > 1 else count)
        return [tuple(float(a) for a in p) for p in itertools.product(axis, repeat=n_dim)]
    from scipy.stats import qmc
    pts = corner_fractions(n_dim)
    pts += [p for p in face_centre_fractions(n_dim) if p not in pts]
    pts = pts[:count]
    if count > len(pts):
        u = qmc.Halton(n_dim, scramble=True, seed=seed).random(count - len(pts))
        pts += [tuple(float(a) for a in row) for row in u]
    return pts


def at_fractions(nominal, tolerances, fractions):
    """The designs at fractions of a box of tolerances around a design.

    Parameters
    ----------
    nominal : dict
        The design at the box's centre.
    tolerances : dict
        {variable: (lower, upper)} offsets, lower <= 0 <= upper.
    fractions : list of tuple
        Fractions a_p in [0, 1] per toleranced variable, in the order of
        `tolerances`.

    Returns
    -------
    list of dict
        ``nominal`` with each p at nominal_p + lower_p + a_p (upper_p - lower_p).

    Examples
    --------
    >>> designs = at_fractions({"L": 1.0, "k": 100.0}, {"L": (-0.1, 0.2)},
    ...                        [(0.0,), (0.5,), (1.0,)])
    >>> [round(d["L"], 12) for d in designs], designs[0]["k"]
    ([0.9, 1.05, 1.2], 100.0)
    """
    names = list(tolerances)
    return [{**nominal, **{p: nominal[p] + tolerances[p][0] + a * (tolerances[p][1]
                                                                   - tolerances[p][0])
                           for p, a in zip(names, point)}}
            for point in fractions]


def _tolerances(result, toleranced):
    return {p: [result.design[f"lower_{p}"], result.design[f"upper_{p}"]] for p in toleranced}


def _solve_box(ctx, stage, nominal, nominal_cost, points=(), start=None, cost_limit=None,
               label=None):
    problem = ctx.problems_for(stage).topt(stage, nominal, nominal_cost, points=points,
                                           cost_limit=cost_limit).setup()
    start = start or ctx.problems.band_start(stage, nominal)
    return problem, ctx.solve(stage, problem, start, label=label)


def run_topt(ctx, stage):
    """Run a topt stage: the widest tolerance box around a design, checked by sampling.

    The box is solved, sampled, and (with ``refine_rounds``) solved again with
    the worst samples beyond the bound added as constraint points.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context: runner, problems, the earlier stages' results.
    stage : codesign.optimizer.study.spec.StageSpec
        The stage's declaration.

    Returns
    -------
    dict
        The stage's results.json entry: "design", "cost", "constraints",
        "simulations", "wall_s", the solver's report (`solver_entry`), the
        design's metrics, and "tolerances", "bands", "sampling" (the samples' check),
    "rounds", the cost at the corners, and the boxes of the `compare` stages.
    """
    around = stage.around or ctx.last_design_stage(stage)
    d = ctx.design_of(around)
    toleranced = list(stage.toleranced)
    n = len(toleranced)
    settings = ctx.problems.settings(stage)
    J_nom = ctx.cost_at(d, settings, stage)
    sampling = stage.sampling or ctx.default_sampling()
    method = sampling.method or ("grid" if n == 1 else "halton")
    bound = stage.change
    limit_ok = bound * (1 + stage.slack)
    t_wall0 = time.perf_counter()
    extra = {}
    current_sims = 0
    if stage.current:
        current = {p: [-stage.current[p], stage.current[p]] for p in toleranced}
        costs = ctx.sample_costs(at_fractions(d, current, corner_fractions(n)), settings, stage)
        current_sims = len(costs)
        changes = [abs(c - J_nom) / abs(J_nom) for c in costs if c is not None]
        extra["current"] = {"tolerances": current,
                            "largest_relative_cost_change_at_corners": float(max(changes))
                            if changes else math.nan}
    points = []
    if stage.face_centres and n > 1:
        points = face_centre_fractions(n, last_first=True)
    start, rounds = None, []
    solver_sims = iterations = solver_iterations = 0
    solver_wall = 0.0
    for rnd in range(stage.refine_rounds + 1):
        problem, result = _solve_box(ctx, stage, d, J_nom, points, start)
        solver_sims += result.simulations
        solver_wall += result.wall_s
        iterations += result.iterations
        solver_iterations += result.solver_iterations
        tolerances = _tolerances(result, toleranced)
        fractions = sample_fractions(n, sampling.samples, method, sampling.seed + rnd)
        designs = at_fractions(d, tolerances, fractions)
        ctx.log(f"  {stage.name}: checking the box with {len(designs)} samples")
        costs = ctx.sample_costs(designs, settings, stage)
        failed = [k for k, c in enumerate(costs) if c is None]
        changes = np.array([abs(c - J_nom) / abs(J_nom) if c is not None else math.inf
                            for c in costs])
        worst = [i for i in np.argsort(-changes) if changes[i] > limit_ok][:3]
        rounds.append({"tolerances": tolerances, "constraint_points": len(points),
                       "simulations": result.simulations, "samples": len(designs),
                       "failed_samples": len(failed),
                       "largest_relative_cost_change": float(np.max(changes)),
                       "added_points": [list(fractions[i]) for i in worst]})
        ctx.log(f"  {stage.name} round {rnd}: " + ", ".join(
            f"{p} [{lo:+.6g}, {hi:+.6g}]" for p, (lo, hi) in tolerances.items())
            + f"; {len(designs)} samples: largest relative cost change "
              f"{np.max(changes):.6g}" + (f", {len(failed)} failed" if failed else ""))
        if not worst or rnd == stage.refine_rounds:
            break
        points += [tuple(fractions[i]) for i in worst]
        start = dict(result.design)
    sampling_entry = {
        "samples": len(designs), "largest_relative_cost_change": float(np.max(changes)),
        "largest_at_corners": float(max((c for f, c in zip(fractions, changes)
                                         if all(a in (0.0, 1.0) for a in f)), default=math.nan)),
        "bound": bound, "slack": stage.slack, "within_bound": bool(np.max(changes) <= limit_ok),
        "failed": len(failed), "method": method, "seed": sampling.seed + len(rounds) - 1,
        "points": [{p: float(x[p]) for p in toleranced} | {"relative_cost_change": float(c)}
                   for x, c in zip(designs, changes)],
        "wall_s": time.perf_counter() - t_wall0 - solver_wall, "workers": ctx.workers}
    corners = at_fractions(d, tolerances, corner_fractions(n))
    corner_costs = [ctx.metrics(c)["J"] for c in corners]
    m = ctx.metrics(d)
    result.simulations, result.wall_s = solver_sims, solver_wall
    result.iterations, result.solver_iterations = iterations, solver_iterations
    entry = solver_entry(result, d, m["J"], m, problem, extra)
    entry.update({"around": around, "tolerances": tolerances,
                  "bands": {p: hi - lo for p, (lo, hi) in tolerances.items()},
                  "sampling": sampling_entry, "cost_nominal": J_nom,
                  "cost_at_corners": corner_costs, "rounds": rounds,
                  "constraint_points": len(problem.constraints), "solver_simulations": solver_sims})
    entry["simulations"] = solver_sims + len(designs) * len(rounds) + current_sims
    entry["wall_s"] = time.perf_counter() - t_wall0
    for other in stage.compare:
        od = ctx.design_of(other)
        oJ = ctx.cost_at(od, settings, stage)
        _, r = _solve_box(ctx, stage, od, oJ, label=f"{stage.name} ({other} design)")
        tol = _tolerances(r, toleranced)
        entry[f"{other}_tolerances"] = tol
        entry[f"{other}_bands"] = {p: hi - lo for p, (lo, hi) in tol.items()}
        entry[f"{other}_band_simulations"] = r.simulations
        ctx.log(f"  {stage.name}: the {ctx.title(other)} design tolerates " + ", ".join(
            f"{p} [{lo:+.6g}, {hi:+.6g}]" for p, (lo, hi) in tol.items()))
    verdict = "within" if sampling_entry["within_bound"] else "NOT within"
    ctx.log(f"{ctx.title(stage)}: " + ", ".join(
        f"{p} band [{lo:+.6g}, {hi:+.6g}] = {hi - lo:.6g}" for p, (lo, hi) in tolerances.items())
        + f" around {ctx.title(around)} after {len(rounds)} round(s), {iterations} iterations, "
          f"{entry['simulations']} simulations (samples incl.), {entry['wall_s']:.1f} s; "
          f"{len(designs)} samples: largest |cost - cost_nom| / cost_nom = {np.max(changes):.6g} "
          f"({verdict} the bound {bound:g}){_verdict(result)}")
    return entry


# ---- sampling: the cost over a box around a design ----------------------------------------

def run_sampling(ctx, stage):
    """Run a sampling stage: the cost at samples of a box around a design.

    Writes ``samples_<stage>.csv``.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context: runner, problems, the earlier stages' results.
    stage : codesign.optimizer.study.spec.StageSpec
        The stage's declaration.

    Returns
    -------
    dict
        The stage's results.json entry: the box, the samples ("points"), the
        cost's range, mean and spread, the largest relative cost change.
    """
    around = stage.around or ctx.last_design_stage(stage)
    d = ctx.design_of(around)
    if stage.box is not None:
        box = {p: list(v) for p, v in stage.box.items()}
    else:
        box = dict(ctx.results[around]["tolerances"])
        d = ctx.design_of(around)
    n = len(box)
    s = stage.sampling
    method = s.method or ("grid" if n == 1 else "halton")
    settings = ctx.problems.settings(stage)
    t0 = time.perf_counter()
    J_nom = ctx.cost_at(d, settings, stage)
    fractions = sample_fractions(n, s.samples, method, s.seed)
    designs = at_fractions(d, box, fractions)
    ctx.log(f"  {stage.name}: {len(designs)} samples around {ctx.title(around)}")
    values = ctx.sample_values(designs, settings, list(s.outputs), stage)
    rows = []
    for x, v in zip(designs, values):
        row = {p: float(x[p]) for p in box}
        if v is None:
            row["error"] = True
        else:
            row.update(v)
            row["relative_cost_change"] = abs(v["cost"] - J_nom) / abs(J_nom)
        rows.append(row)
    good = [r for r in rows if "error" not in r]
    costs = np.array([r["cost"] for r in good]) if good else np.array([math.nan])
    changes = np.array([r["relative_cost_change"] for r in good]) if good else costs
    m = ctx.metrics(d)
    entry = {"design": dict(d), "cost": m["J"], "constraints": {},
             "simulations": len(designs) + 1, "wall_s": time.perf_counter() - t0,
             "around": around, "box": box, "cost_nominal": J_nom, "method": method,
             "samples": len(designs), "failed": len(rows) - len(good),
             "largest_relative_cost_change": float(np.max(changes)),
             "cost_min": float(np.min(costs)), "cost_max": float(np.max(costs)),
             "cost_mean": float(np.mean(costs)), "cost_std": float(np.std(costs)),
             "points": rows, "workers": ctx.workers}
    ctx.write_csv(f"samples_{stage.name}.csv", rows)
    ctx.log(f"{ctx.title(stage)}: {len(designs)} samples around {ctx.title(around)}: cost in "
            f"[{entry['cost_min']:.6g}, {entry['cost_max']:.6g}], largest relative change "
            f"{entry['largest_relative_cost_change']:.6g}, {entry['failed']} failed; "
            f"{entry['wall_s']:.1f} s")
    return entry


# ---- Pareto front: cost margin against a second objective ---------------------------------

def _split(items, n):
    n = max(1, min(n, len(items)))
    k, r = divmod(len(items), n)
    out, i = [], 0
    for j in range(n):
        size = k + (1 if j < r else 0)
        out.append(items[i:i + size])
        i += size
    return out


def pareto_point(runner, item):
    """Task: one point of a Pareto front, solved in a worker.

    Parameters
    ----------
    runner : codesign.optimizer.runner.FMURunner
        The worker's runner (the item names the FMU it uses).
    item : dict
        "spec", "stage", "fmu", "path", "margin", "reference_cost", "base",
        "start", "maxiter", "outputs", and for a sensitivity or variability
        front "beta_ref" and "beta_start", for a tolerance front
        "around_design".

    Returns
    -------
    dict
        "margin", "cost_limit", "design", "cost", "value" (the second
        objective), "success", "message", "iterations", "simulations",
        "wall_s"; a point that fails has "error" instead of the results.
    """
    from ..parallel import worker_runner
    from ..solve import solve
    spec, stage = item["spec"], item["stage"]
    runner = worker_runner(item["fmu"], item["path"], spec.simulation.max_wall_time)
    problems = StudyProblems(spec, runner)
    margin, ref_cost = item["margin"], item["reference_cost"]
    limit = (1 + margin) * ref_cost
    base = item["base"]
    names = problems.stage_design(stage)
    start = item["start"]
    options = dict(method=spec.stage_option(stage, "method"), tol=spec.stage_option(stage, "tol"),
                   maxiter=item["maxiter"])
    t0 = time.perf_counter()
    try:
        if stage.front == "tolerance":
            nominal = item["around_design"]
            problem = problems.topt(stage, nominal, ref_cost, cost_limit=limit).setup()
            x0 = start or problems.band_start(stage, nominal)
            result = solve(problem, x0, **options)
            tol = _tolerances(result, stage.toleranced)
            value = float(sum(hi - lo for lo, hi in tol.values()))
            design = dict(nominal)
            out = {"tolerances": tol, "next_start": dict(result.design)}
        else:
            if stage.front == "sensitivity":
                problem = problems.sopt(stage, base, limit, item["beta_ref"]).setup()
            else:
                problem = problems.vopt(stage, base, limit, item["beta_ref"]).setup()
            x0 = {**{n: start[n] for n in names}, F.BETA: item["beta_start"]}
            result = solve(problem, x0, **options)
            design = {**base, **{n: result.design[n] for n in names}}
            out = {}
        ev = Evaluator(runner, item["outputs"], fixed=dict(spec.fixed),
                       **problems.settings(None))
        tr = ev.trajectory(design)
        cost = problems.cost_value(tr)
        if stage.front == "sensitivity":
            value = peak_sensitivity(tr, problems.signals(stage))
        elif stage.front == "variability":
            value = peak_variability(tr, problems, problems.variability_spec(stage), stage.bound)
        out.update({"margin": margin, "cost_limit": limit, "design": design, "cost": cost,
                    "value": value, **status_fields(result),
                    "iterations": int(result.iterations),
                    "simulations": int(result.simulations) + 1,
                    "wall_s": time.perf_counter() - t0})
        return out
    except Exception as exc:      # a failed point is reported, the front goes on
        return {"margin": margin, "cost_limit": limit, "error": f"{type(exc).__name__}: {exc}",
                "wall_s": time.perf_counter() - t0, "simulations": 0, "iterations": 0,
                "status": "failed", "success": False}


FRONT_LABELS = {"sensitivity": "peak sensitivity", "variability": "peak variability",
                "tolerance": "tolerance band"}


def run_pareto(ctx, stage):
    """Run a pareto stage: one problem per cost margin, in warm-started chains.

    The margins are split into ``chains`` runs, each warm-started from its
    previous margin and solved in parallel through the study's map; writes
    ``<stage>.csv`` and ``<stage>.png``.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context: runner, problems, the earlier stages' results.
    stage : codesign.optimizer.study.spec.StageSpec
        The stage's declaration.

    Returns
    -------
    dict
        The stage's results.json entry: "points" (one per margin), "marks"
        (the marked stages' cost and value), the front's kind and labels.

    Raises
    ------
    codesign.optimizer.errors.StageError
        If no point of the front could be solved.
    """
    t0 = time.perf_counter()
    ref_cost = ctx.cost_of(stage.reference)
    start_name, base = _start_of(ctx, stage, stage.reference)
    margins = sorted(stage.margins)
    chains = _split(margins, stage.chains)
    item = {"spec": ctx.spec, "stage": stage, "fmu": str(ctx.problems_for(stage).runner.path),
            "path": ctx.runner.path_choice,
            "reference_cost": ref_cost, "base": base, "maxiter": ctx.maxiter(stage)}
    if stage.front == "sensitivity":
        signals = ctx.problems.signals(stage)
        item["outputs"] = (ctx.problems.peak_outputs([sens(v, p) for v, p in signals])
                           + ctx.problems.cost_outputs())
        item["beta_ref"] = _peak_sensitivity(ctx, base, signals)
    elif stage.front == "variability":
        vspec = ctx.problems.variability_spec(stage)
        item["outputs"] = ctx.problems.variability_outputs(vspec) + ctx.problems.cost_outputs()
        item["beta_ref"] = _peak_variability(ctx, base, vspec, stage.bound)
    else:
        around = stage.around or ctx.last_design_stage(stage)
        item["around_design"] = ctx.design_of(around)
        item["outputs"] = ctx.problems.cost_outputs()
    label = FRONT_LABELS[stage.front]
    if stage.front == "sensitivity":
        detail = "peak " + ", ".join(f"|{sens(v, p)}|" for v, p in ctx.problems.signals(stage))
    elif stage.front == "variability":
        detail = f"peak {ctx.problems.variability_spec(stage).integrand.describe()} variability"
    else:
        detail = "sum of the tolerance bands of " + ", ".join(stage.toleranced)
    # a wave solves one point per chain: no more workers than chains are busy
    pool = ctx.mapper.workers
    used = min(pool, len(chains))
    ctx.log(f"  {stage.name}: {len(margins)} margins in {len(chains)} warm-started chain(s) on "
            f"{used} worker(s)" + (f" (of {pool}: one point per chain at a time)"
                                   if pool > used else ""))
    points = {}
    previous = {c: None for c in range(len(chains))}
    for wave in range(max(len(c) for c in chains)):
        items = []
        for c, chain in enumerate(chains):
            if wave >= len(chain):
                continue
            prev = previous[c]
            it = dict(item, margin=chain[wave])
            if stage.front == "tolerance":
                it["start"] = prev["next_start"] if prev and "error" not in prev else None
            else:
                start = prev["design"] if prev and "error" not in prev else base
                beta = prev["value"] if prev and "error" not in prev else item["beta_ref"]
                it["start"], it["beta_start"] = start, beta * (1 + 1e-6)
            items.append((c, it))
        results = ctx.mapper.map(pareto_point, [it for _, it in items])
        for (c, it), res in zip(items, results):
            previous[c] = res
            points[res["margin"]] = res
            if "error" in res:
                ctx.log(f"  {stage.name} margin {100 * res['margin']:g} %: failed: "
                        f"{res['error']}")
            else:
                ctx.log(f"  {stage.name} margin {100 * res['margin']:g} %: {ctx.cost_label} "
                        f"{res['cost']:.6g} ({res['cost'] / ref_cost:.4f} x "
                        f"{ctx.title(stage.reference)}), {label} {res['value']:.6g}, "
                        f"{res['iterations']} iterations, {res['simulations']} simulations"
                        f"{verdict(res['status'], res['message'])}")
    front = [dict(points[margin]) for margin in margins]
    _undominate(ctx, stage, item, front, label)
    for p in front:
        p.pop("next_start", None)
    marks = {}
    mark_names = stage.mark if stage.mark is not None else [stage.reference] + [
        s for s, e in ctx.results.items() if ctx.spec.stage(s).type in ("sopt", "vopt")]
    for name in mark_names:
        d = ctx.design_of(name)
        if stage.front == "sensitivity":
            value = _peak_sensitivity(ctx, d, ctx.problems.signals(stage))
        elif stage.front == "variability":
            value = _peak_variability(ctx, d, ctx.problems.variability_spec(stage), stage.bound)
        elif "bands" in ctx.results.get(name, {}):
            value = float(sum(ctx.results[name]["bands"].values()))
        else:
            continue
        marks[name] = {"cost": ctx.cost_of(name), "value": value,
                       "relative_cost": ctx.cost_of(name) / ref_cost}
    good = [p for p in front if "error" not in p]
    failed = len(front) - len(good)
    entry = {"design": dict(base), "cost": ref_cost, "constraints": {},
             "simulations": int(sum(p["simulations"] for p in front)),
             "wall_s": time.perf_counter() - t0, "front": stage.front, "objective": label,
             "objective_detail": detail,
             "reference": stage.reference, "reference_cost": ref_cost, "start": start_name,
             "chains": len(chains), "points": front, "marks": marks, "failed": failed,
             **front_status(front)}
    ctx.write_pareto(stage, entry)
    if not good:
        raise StageError(stage.name, "no point of the front could be solved: "
                         + front[0]["error"])
    ctx.log(f"{ctx.title(stage)}: {len(good)} points, {label} from {good[0]['value']:.6g} "
            f"(margin {100 * good[0]['margin']:g} %) to {good[-1]['value']:.6g} (margin "
            f"{100 * good[-1]['margin']:g} %), {entry['simulations']} simulations, "
            f"{entry['wall_s']:.1f} s" + (f"; {failed} failed" if failed else "")
            + verdict(entry["status"], entry["message"]))
    return entry


def _objectives(p, kind):
    """A front point's two objectives, both to be minimised."""
    if kind == "tolerance":            # the cost budget, and the band (the wider the better)
        return p["cost_limit"], -p["value"]
    return p["cost"], p["value"]


def _tolerance_of(p):
    t = p.get("termination") or {}
    return float(t.get("feasibility_threshold") or 1e-6)


def dominated_points(front, kind):
    """The points of a front that another point beats in both objectives.

    q dominates p when each of q's objectives is lower than p's by more than
    the larger of the two points' feasibility thresholds (relative): a
    difference the simulations cannot resolve is no domination.

    Parameters
    ----------
    front : list of dict
        The points (failed ones, with "error", are skipped).
    kind : {"sensitivity", "variability", "tolerance"}
        The front's second objective (the band of a tolerance front is maximised).

    Returns
    -------
    dict
        {index of a dominated point: index of the point that dominates it most}.
    """
    out = {}
    good = [k for k, p in enumerate(front) if "error" not in p]
    for i in good:
        ai, bi = _objectives(front[i], kind)
        best = None
        for j in good:
            if j == i:
                continue
            aj, bj = _objectives(front[j], kind)
            tol = max(_tolerance_of(front[i]), _tolerance_of(front[j]))
            if aj < ai - tol * abs(ai) and bj < bi - tol * abs(bi):
                if best is None or bj < _objectives(front[best], kind)[1]:
                    best = j
        if best is not None:
            out[i] = best
    return out


UNDOMINATE_ROUNDS = 3        # re-solve rounds for dominated front points


def _undominate(ctx, stage, item, front, label):
    """Re-solve every dominated point warm-started from each neighbour (and from the
    point that dominates it), for a few rounds while that helps; mark the rest.

    A point still dominated after that keeps its numbers, gets the status
    "dominated" and the margin of the point that dominates it."""
    dominated = dominated_points(front, stage.front)
    first = dict(dominated)
    tried = set()
    for _ in range(UNDOMINATE_ROUNDS):
        tasks = []
        for i, j in dominated.items():
            ctx.log(f"  {stage.name} margin {100 * front[i]['margin']:g} %: dominated by "
                    f"margin {100 * front[j]['margin']:g} % (worse in both objectives); "
                    f"re-solving it from its neighbours")
            for nb in (i - 1, i + 1, j):
                if not (0 <= nb < len(front)) or "error" in front[nb]:
                    continue
                key = (i, nb, json.dumps(front[nb].get("design"), sort_keys=True))
                if key in tried:
                    continue
                tried.add(key)
                it = dict(item, margin=front[i]["margin"])
                if stage.front == "tolerance":
                    it["start"] = front[nb].get("next_start")
                else:
                    it["start"] = front[nb]["design"]
                    it["beta_start"] = front[nb]["value"] * (1 + 1e-6)
                tasks.append((i, nb, it))
        if not tasks:
            break
        results = ctx.mapper.map(pareto_point, [it for _, _, it in tasks])
        for (i, nb, _), res in zip(tasks, results):
            old = front[i]
            old_sims = old["simulations"]
            if "error" in res or res["status"] in ("failed", "infeasible"):
                old["simulations"] = old_sims + res.get("simulations", 0)
                continue
            res["resolved_from"] = front[nb]["margin"]
            res["simulations"] += old_sims
            better = _objectives(res, stage.front)[1] < _objectives(old, stage.front)[1]
            if better or (old.get("status") != "converged" and res["status"] == "converged"):
                front[i] = res
            else:
                old["simulations"] = res["simulations"]
        dominated = dominated_points(front, stage.front)
        if not dominated:
            break
    for i, j in dominated.items():
        p = front[i]
        p["status"], p["success"] = "dominated", False
        p["dominated_by"] = front[j]["margin"]
        p["message"] = (f"dominated by the point of margin {100 * front[j]['margin']:g} % even "
                        f"after re-solving from its neighbours; left out of the drawn front")
    for i in first:
        p = front[i]
        ctx.log(f"  {stage.name} margin {100 * p['margin']:g} %: {ctx.cost_label} "
                f"{p['cost']:.6g}, {label} {p['value']:.6g}"
                + verdict(p["status"], p["message"]))


# the order in which a front's worst point names the front's status
SEVERITY = ("failed", "infeasible", "stalled", "iteration limit", "dominated", "converged")


def front_status(points):
    """A front's status: "converged" when every point is, else its worst point's.

    Parameters
    ----------
    points : list of dict
        The front's points, each with a "status".

    Returns
    -------
    dict
        "status", "success", "message" (how many points have each status) and
        "point_statuses" ({status: count}).
    """
    counts = {}
    for p in points:
        counts[p["status"]] = counts.get(p["status"], 0) + 1
    worst = min(counts, key=lambda st: SEVERITY.index(st) if st in SEVERITY else 0)
    words = ", ".join(f"{n} {st}" for st, n in sorted(
        counts.items(), key=lambda kv: SEVERITY.index(kv[0]) if kv[0] in SEVERITY else 0))
    return {"status": worst, "success": worst == "converged",
            "message": f"{len(points)} points: {words}", "point_statuses": counts}


STAGES = {"popt": run_popt, "sopt": run_sopt, "vopt": run_vopt, "topt": run_topt,
          "sampling": run_sampling, "pareto": run_pareto}
