"""What a study writes besides results.json: trajectory CSVs, the tables
(printed and in tables.txt, and as `table` rows in results.json), the
Pareto CSV.
"""
from __future__ import annotations

import csv

import numpy as np

from ..objectives import variability
from .folder import writing
from .problems import integrand_of
from .stages import at_fractions, corner_fractions

__all__ = ["write_trajectories", "format_tables", "table_rows", "write_pareto_csv",
           "design_stages", "corner_designs", "corner_tag"]


def design_stages(ctx):
    """The finished stages whose entry is one design to show: popt, vopt, sopt, topt.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context, with the finished stages' results.

    Returns
    -------
    list of codesign.optimizer.study.spec.StageSpec
    """
    return [s for s in ctx.spec.stages if s.type in ("popt", "vopt", "sopt", "topt")
            and s.name in ctx.results]


def corner_designs(ctx, name):
    """The corners of a topt stage's box.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context, with the finished stages' results.
    name : str
        The topt stage's name.

    Returns
    -------
    list of tuple
        (offsets, design) per corner: {variable: offset from the centre} and
        the full design.
    """
    entry = ctx.results[name]
    tol = entry["tolerances"]
    d = entry["design"]
    out = []
    for design in at_fractions(d, tol, corner_fractions(len(tol))):
        out.append(({p: float(design[p] - d[p]) for p in tol}, design))
    return out


def corner_tag(offsets):
    """A corner's offsets as a compact tag for column names.

    Parameters
    ----------
    offsets : dict
        {variable: offset}.

    Returns
    -------
    str

    Examples
    --------
    >>> corner_tag({"L": -0.01, "k": 2.5})
    'L-0.01,k+2.5'
    """
    return ",".join(f"{p}{v:+.6g}" for p, v in offsets.items())


def _csv_header(names):
    return ",".join(f'"{h}"' if "," in h else h for h in names)


def write_trajectories(ctx):
    """Write ``trajectories_<stage>.csv`` for each design stage.

    Each holds every recorded output, the variability band of the metrics'
    integrand, and for a topt stage the shown signals at the corners of its box.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context, with the finished stages' results.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    files = []
    vspec = ctx.spec.metrics.variability
    shown = list(dict.fromkeys([ctx.problems.cost_outputs()[0]] + [
        n for panel in ctx.spec.report.plots for n in panel.signals]
        + (ctx.visual.variables() if getattr(ctx, "visual", None) else [])))
    for stage in design_stages(ctx):
        tr = ctx.trajectory(ctx.results[stage.name]["design"])
        names = [n for n in ctx.inspect_outputs if n in tr]
        cols, header = [tr.time] + [tr[n] for n in names], ["time"] + names
        if vspec is not None:
            integrand = integrand_of(vspec.integrand)
            vu, vl = variability(tr, integrand, ctx.problems.variations(vspec))
            cols += [vu, vl]
            header += [f"V^u[{integrand.describe()}]", f"V^l[{integrand.describe()}]"]
        if stage.type == "topt":
            for offsets, design in corner_designs(ctx, stage.name):
                e = ctx.trajectory(design)
                for n in shown:
                    cols.append(e[n])
                    header.append(f"{n}[{corner_tag(offsets)}]")
        path = ctx.out / f"trajectories_{stage.name}.csv"
        with writing(path) as f:
            np.savetxt(f, np.column_stack(cols), delimiter=",", comments="", fmt="%.12g",
                       header=_csv_header(header))
        files.append(path)
    return files


def table_rows(ctx):
    """A ``table`` row per results entry: the design and its figures, or a topt stage's bands.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context, with the finished stages' results.

    Returns
    -------
    dict
        {stage name: row}.
    """
    rows = {}
    names = list(ctx.spec.design)
    for stage in ctx.spec.stages:
        e = ctx.results.get(stage.name)
        if e is None:
            continue
        if stage.type in ("popt", "vopt", "sopt"):
            row = {n: e["design"][n] for n in names}
            row["cost"] = e["cost"]
            for k in ("max_sensitivity", "max_variability"):
                if k in e:
                    row[k] = e[k]
            rows[stage.name] = row
        elif stage.type == "topt":
            def bands(tol):
                return {p: {"lower": lo, "upper": hi, "band": hi - lo}
                        for p, (lo, hi) in tol.items()}
            row = {}
            if "current" in e:
                row["current"] = bands(e["current"]["tolerances"])
            for other in stage.compare:
                row[ctx.title(other)] = bands(e[f"{other}_tolerances"])
            row[ctx.title(stage)] = bands(e["tolerances"])
            rows[stage.name] = row
    return rows


def format_tables(ctx):
    """The designs table, one tolerances table per topt stage and one per Pareto front, as text.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context, with the finished stages' results.

    Returns
    -------
    str
    """
    spec = ctx.spec
    names = list(spec.design)
    stages = [s for s in spec.stages if s.type in ("popt", "vopt", "sopt")
              and s.name in ctx.results]
    lines = []
    if stages:
        first = ctx.results[stages[0].name]["cost"]
        has_s = any("max_sensitivity" in ctx.results[s.name] for s in stages)
        has_v = any("max_variability" in ctx.results[s.name] for s in stages)
        width = max(10, max(len(ctx.title(s)) for s in stages) + 1)
        head = f"{'':{width}s}" + "".join(f"{n:>12s}" for n in names) + f"{'cost':>14s}" \
            f"{'/ ' + ctx.title(stages[0]):>12s}"
        head += f"{'max|S|':>12s}" if has_s else ""
        head += f"{'max V^u':>12s}" if has_v else ""
        head += f"{'sims':>7s}{'wall s':>8s}  status"
        lines += [spec.report.designs_title, head]
        for s in stages:
            e = ctx.results[s.name]
            row = f"{ctx.title(s):{width}s}" + "".join(f"{e['design'][n]:12.6g}" for n in names)
            row += f"{e['cost']:14.6e}" + (f"{e['cost'] / first:12.4f}" if first else f"{'':12s}")
            row += f"{e.get('max_sensitivity', float('nan')):12.5g}" if has_s else ""
            row += f"{e.get('max_variability', float('nan')):12.4e}" if has_v else ""
            row += f"{e['simulations']:7d}{e['wall_s']:8.1f}  {e.get('status', '')}"
            lines.append(row)
    for s in spec.stages:
        if s.type != "topt" or s.name not in ctx.results:
            continue
        e = ctx.results[s.name]
        smp = e["sampling"]
        lines += ["", f"{spec.report.tolerances_title} (around {ctx.title(e['around'])}; cost "
                      f"within {100 * smp['bound']:g} % of nominal in the box)",
                  f"{'':14s}{'variable':>10s}{'lower':>14s}{'upper':>14s}{'band':>14s}"]
        groups = []
        if "current" in e:
            groups.append(("current", e["current"]["tolerances"]))
        groups += [(ctx.title(o), e[f"{o}_tolerances"]) for o in s.compare]
        groups.append((ctx.title(s), e["tolerances"]))
        for label, tol in groups:
            for p, (lo, hi) in tol.items():
                lines.append(f"{label:14s}{p:>10s}{lo:+14.6e}{hi:+14.6e}{hi - lo:14.6e}")
        for o in s.compare:
            ratio = sum(e["bands"].values()) / sum(e[f"{o}_bands"].values())
            lines.append(f"band ratio {ctx.title(s)} / {ctx.title(o)}: {ratio:.3f}")
        lines.append(f"sampling: {smp['samples']} samples ({smp['method']}), largest relative "
                     f"cost change {smp['largest_relative_cost_change']:.6g} (bound "
                     f"{smp['bound']:g}{', slack ' + format(smp['slack'], 'g') if smp['slack'] else ''}"
                     f"): {'within' if smp['within_bound'] else 'NOT within'} the bound"
                     + (f"; the current box changes the cost by at most "
                        f"{e['current']['largest_relative_cost_change_at_corners']:.3g}"
                        if "current" in e else ""))
        lines.append(f"the box's solve: {e.get('status', '')}"
                     + ("" if e.get("status") == "converged" else f" ({e.get('message', '')})"))
    for s in spec.stages:
        if s.type == "pareto" and s.name in ctx.results:
            e = ctx.results[s.name]
            lines += ["", f"Pareto front ({s.name}): cost against {e['objective']}",
                      f"{'margin':>8s}{'cost':>14s}{'/ ' + ctx.title(e['reference']):>12s}"
                      f"{e['objective']:>18s}{'iterations':>11s}{'sims':>7s}  status"]
            for p in e["points"]:
                if "error" in p:
                    lines.append(f"{100 * p['margin']:7.2f}%  failed: {p['error']}")
                    continue
                lines.append(f"{100 * p['margin']:7.2f}%{p['cost']:14.6e}"
                             f"{p['cost'] / e['reference_cost']:12.4f}{p['value']:18.6g}"
                             f"{p['iterations']:11d}{p['simulations']:7d}  {p['status']}")
    return "\n".join(lines)


def write_pareto_csv(path, entry, spec):
    """Write a Pareto front as CSV, one row per margin.

    Each row has the margin, the cost limit, the cost, the second objective, the
    point's status with the numbers that decide it, and the design.  Dominated
    points are kept, with their status.

    Parameters
    ----------
    path : str or pathlib.Path
        The file to write.
    entry : dict
        The pareto stage's results entry.
    spec : codesign.optimizer.study.spec.StudySpec
        The study (its design variables are the columns).
    """
    names = list(spec.design)
    header = ["margin", "cost_limit", "cost", "relative_cost", entry["objective"], "status",
              "kkt_residual", "max_violation", "iterations", "simulations"] + names
    with writing(path, newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for p in entry["points"]:
            if "error" in p:
                w.writerow([p["margin"], p["cost_limit"], "", "", "", p["status"], "", "", 0, 0]
                           + [""] * len(names))
                continue
            w.writerow([p["margin"], p["cost_limit"], p["cost"],
                        p["cost"] / entry["reference_cost"], p["value"], p["status"],
                        p.get("kkt_residual", ""), p.get("max_violation", ""),
                        p["iterations"], p["simulations"]]
                       + [p["design"].get(n, "") for n in names])
