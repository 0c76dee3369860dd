"""More starts than one for a design stage: look past the first local optimum.

    result, entry = solve_from_starts(ctx, stage, problem, start, kind="popt")

With ``starts = N`` a popt, vopt or sopt stage is solved from N starts: the
given one and N - 1 points of a scrambled Halton sequence inside the bounds
of the stage's design variables (uniform in the solver's scaled variables,
so in log scale for log-scaled ones).  The solves are independent: they run
through the study's parallel map, one per task.  Their ends are grouped into
distinct local optima (`cluster`): two ends are one optimum when every
scaled design variable is within `SAME_DESIGN` and the objectives agree to
`SAME_COST` relative.  The best optimum — the lowest objective among the
converged ends, else among the feasible ones, else the least violation — is
solved once more here, from itself, so that the stage's result is a whole
`codesign.optimizer.solve.OptimizationResult` with its status.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .. import formulations as F
from ..objectives import Epigraph
from ..termination import scaled_bounds
from .problems import StudyProblems

__all__ = ["halton_starts", "cluster", "solve_from_starts", "start_task", "SAME_DESIGN",
           "SAME_COST"]

SAME_DESIGN = 1e-2         # in the scaled variables (a hundredth of each range)
SAME_COST = 1e-3           # relative
RANK = {"converged": 0, "iteration limit": 1, "stalled": 1, "infeasible": 2, "failed": 3}


def halton_starts(problem, names, given, count, seed):
    """The starts of a stage: the given design, then scrambled Halton points in the bounds.

    Parameters
    ----------
    problem : codesign.optimizer.problem.DesignProblem
        The stage's problem (its design variables' bounds and scaling).
    names : list of str
        The variables the starts vary (the others keep the given values).
    given : dict
        The given start, {design variable: value}.
    count : int
        How many starts in all.
    seed : int
        The Halton sequence's seed.

    Returns
    -------
    list of dict
        `count` designs, the given one first.
    """
    from scipy.stats import qmc
    starts = [dict(given)]
    if count <= 1:
        return starts
    index = [problem.names.index(n) for n in names]
    lo, hi = scaled_bounds(problem)
    u = qmc.Halton(len(index), scramble=True, seed=seed).random(count - 1)
    for row in u:
        z = problem.scale(problem.vector(given))
        z[index] = lo[index] + row * (hi[index] - lo[index])
        x = np.clip(problem.unscale(z), [v.lower for v in problem.variables],
                    [v.upper for v in problem.variables])
        starts.append({n: float(x[problem.names.index(n)]) for n in names}
                      | {k: v for k, v in given.items() if k not in names})
    return starts


def cluster(ends, scale):
    """Group the ends of the solves into distinct local optima.

    Parameters
    ----------
    ends : list of dict
        Each with "z" (the scaled design), "objective", "status", "index" and,
        for an infeasible end, "max_violation".
    scale : float
        The objective's size the relative comparison uses.

    Returns
    -------
    list of dict
        One per optimum, best first (by status, then objective, or violation for
        infeasible ends): "z",
        "objective", "status" (the best among its ends), "starts" (the indices of
        the ends in it).
    """
    # the feasible ends by objective; the infeasible ones by their violation
    order = sorted((e for e in ends if e["status"] != "failed"),
                   key=lambda e: (RANK.get(e["status"], 3),
                                  e.get("max_violation", 0.0) if e["status"] == "infeasible"
                                  else e["objective"]))
    groups = []
    for e in order:
        for g in groups:
            if (np.max(np.abs(np.asarray(e["z"]) - np.asarray(g["z"]))) <= SAME_DESIGN
                    and abs(e["objective"] - g["objective"]) <= SAME_COST * scale):
                g["starts"].append(e["index"])
                break
        else:
            groups.append({"z": e["z"], "objective": e["objective"], "status": e["status"],
                           "starts": [e["index"]], "design": e["design"]})
    return groups


def _beta_start(problem, design):
    """The bound beta of a min-max problem at a design: its signals' peak there."""
    x = problem.vector({**design, F.BETA: 0.0})
    point = problem.evaluate(x)
    peak = max(float(np.max(point.values[c.name])) for c in problem.constraints
               if isinstance(c.response, Epigraph))
    return max(peak, 0.0) * (1 + 1e-6) or 1e-12


def start_task(runner, item):
    """Task: one start of a design stage, solved in a worker.

    Parameters
    ----------
    runner : codesign.optimizer.runner.FMURunner
        The worker's runner (the item names the FMU it uses).
    item : dict
        "spec", "stage", "fmu", "path", "kind" (popt, sopt, vopt), "base", "start",
        "cost_limit", "beta_ref", "maxiter", "index".

    Returns
    -------
    dict
        "index", "start", "design", "objective", "z", "status", "message",
        "iterations", "simulations", "wall_s"; a start that fails has status
        "failed" and its "error".
    """
    from ..parallel import worker_runner
    from ..solve import solve
    spec, stage = item["spec"], item["stage"]
    runner = worker_runner(item["fmu"], item["path"], spec.simulation.max_wall_time)
    problems = StudyProblems(spec, runner)
    t0 = time.perf_counter()
    try:
        problem = _problem(problems, item["kind"], stage, item["base"], item["cost_limit"],
                           item["beta_ref"]).setup()
        start = dict(item["start"])
        if item["kind"] != "popt":
            start[F.BETA] = _beta_start(problem, start)
        result = solve(problem, start, method=spec.stage_option(stage, "method"),
                       tol=spec.stage_option(stage, "tol"), maxiter=item["maxiter"])
        return {"index": item["index"], "start": item["start"], "design": result.design,
                "objective": result.objective, "max_violation": result.termination.max_violation,
                "z": problem.scale(
                    problem.vector(result.design)).tolist(), "status": result.status,
                "message": result.message, "iterations": result.iterations,
                "simulations": result.simulations, "wall_s": time.perf_counter() - t0}
    except Exception as exc:        # a start that fails is reported, the others go on
        return {"index": item["index"], "start": item["start"], "status": "failed",
                "error": f"{type(exc).__name__}: {exc}", "iterations": 0, "simulations": 0,
                "wall_s": time.perf_counter() - t0}


def _problem(problems, kind, stage, base, cost_limit, beta_ref):
    if kind == "popt":
        return problems.popt(stage, base)
    if kind == "sopt":
        return problems.sopt(stage, base, cost_limit, beta_ref)
    return problems.vopt(stage, base, cost_limit, beta_ref)


def solve_from_starts(ctx, stage, problem, start, *, kind, base, cost_limit=None,
                      beta_ref=None):
    """Solve a design stage's problem from its start, and from more with ``starts`` > 1.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context.
    stage : codesign.optimizer.study.spec.StageSpec
        The stage.
    problem : codesign.optimizer.problem.DesignProblem
        Its problem, set up.
    start : dict
        The given start (every design variable of the problem, beta included).
    kind : {"popt", "sopt", "vopt"}
        The problem's type (a worker builds it again).
    base : dict
        The full design the stage starts from.
    cost_limit, beta_ref : float, optional
        The min-max problems' cost limit and scale of beta.

    Returns
    -------
    tuple
        (result, entry): the stage's `codesign.optimizer.solve.OptimizationResult`, and
        None for one start, else the "multistart" fields of its results.json
        entry: "starts" (one summary per start), "local_optima", "best_start",
        "start_simulations".
    """
    n = stage.starts
    if n <= 1:
        return ctx.solve(stage, problem, start), None
    t0 = time.perf_counter()
    names = ctx.problems.stage_design(stage)
    given = {k: v for k, v in start.items() if k != F.BETA}
    starts = halton_starts(problem, names, given, n, stage.starts_seed)
    fmu = str(ctx.problems_for(stage).runner.path)
    items = [{"spec": ctx.spec, "stage": stage, "fmu": fmu, "path": ctx.runner.path_choice,
              "kind": kind, "base": base, "start": s, "cost_limit": cost_limit,
              "beta_ref": beta_ref, "maxiter": ctx.maxiter(stage), "index": k}
             for k, s in enumerate(starts)]
    mapper = ctx.mapper
    ctx.log(f"  {stage.name}: {n} starts (the given one and {n - 1} Halton points) on "
            f"{mapper.workers} worker(s)")
    ends = mapper.map(start_task, items)
    for e in ends:
        label = ", ".join(f"{k} = {v:.6g}" for k, v in e.get("design", {}).items()
                          if k in names)
        ctx.log(f"  {stage.name} start {e['index'] + 1}/{n}: " + (
            f"failed: {e['error']}" if e["status"] == "failed" else
            f"{e['status']}, objective {e['objective']:.6g} at {label}, "
            f"{e['iterations']} iterations, {e['simulations']} simulations"))
    good = [e for e in ends if e["status"] != "failed"]
    scale = max((abs(e["objective"]) for e in good), default=1.0) or 1.0
    optima = cluster(ends, scale)
    if not optima:
        raise RuntimeError("no start could be solved: " + ends[0].get("error", ""))
    best = optima[0]
    polish = {**best["design"]}
    result = ctx.solve(stage, problem, polish, label=f"{stage.name} (best of {n} starts)")
    # the stage's counts are those of every start and of the polish
    result.simulations += sum(e["simulations"] for e in ends)
    result.iterations += sum(e["iterations"] for e in ends)
    result.wall_s = time.perf_counter() - t0
    entry = {"starts": [{k: e[k] for k in ("index", "start", "status", "iterations",
                                           "simulations") if k in e}
                        | ({"objective": e["objective"], "design": e["design"]}
                           if e["status"] != "failed" else {"error": e["error"]})
                        for e in ends],
             "local_optima": [{"design": g["design"], "objective": g["objective"],
                               "status": g["status"], "starts": g["starts"]}
                              for g in optima],
             "best_start": best["starts"][0],
             "start_simulations": int(sum(e["simulations"] for e in ends)),
             "starts_wall_s": time.perf_counter() - t0}
    ctx.log(f"  {stage.name}: {len(optima)} distinct local optim{'um' if len(optima) == 1 else 'a'}"
            f" from {n} starts; the best (objective {best['objective']:.6g}, found by "
            f"{len(best['starts'])} start(s)) solved again here")
    return result, entry
