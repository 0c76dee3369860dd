"""The study's figures, drawn from the study file's [report] panels.

- one figure per design stage (`design_figure`): each panel's signals
  against time (a T-opt figure adds the corners of its box; a `band` panel
  the variability band), or a path y(x);
- `comparison.png`: the [report] compare signals of every design stage as
  differences to the first one (the designs' curves overlap otherwise);
- `<pareto stage>.png`: the front, cost against the second objective, with
  the marked stages.

The figure functions return matplotlib figures (tests read their content);
`plot_study` saves and closes them.  Units come from the FMU, converted to
a panel's display unit (prefixes m, k, u of the FMU's unit; rad to deg).
"""
from __future__ import annotations

import math

from ..errors import StudyFileError
from ..objectives import Signal, sens, variability
from .report import corner_designs, design_stages

__all__ = ["design_figure", "comparison_figure", "pareto_figure", "plot_study", "plot_pareto",
           "display_factor", "check_units", "default_panels"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


PREFIXES = {"m": 1e3, "u": 1e6, "k": 1e-3, "M": 1e-6}


def display_factor(unit, display):
    """The factor from an FMU's unit to a panel's display unit.

    Handles the prefixes m, u, k, M of the unit (also of a quotient's
    numerator, m/s to mm/s) and rad to deg or mrad.

    Parameters
    ----------
    unit : str or None
        The FMU's unit of the variable.
    display : str or None
        The display unit (None: the FMU's).

    Returns
    -------
    float or None
        The factor, None if the units do not convert.

    Examples
    --------
    >>> display_factor("m/s", "mm/s"), display_factor("rad", "mrad"), display_factor("N", "kN")
    (1000.0, 1000.0, 0.001)
    >>> display_factor("m", "deg") is None
    True
    """
    unit = unit or ""
    if display is None or display == unit:
        return 1.0
    if unit.startswith("rad") and display.startswith("deg") and display[3:] == unit[3:]:
        return 180.0 / math.pi
    if unit.startswith("rad") and display.startswith("mrad") and display[4:] == unit[3:]:
        return 1e3
    for prefix, factor in PREFIXES.items():
        if display == prefix + unit:
            return factor
        if "/" in unit:                      # a prefix on the numerator: m/s -> mm/s
            num, _, den = unit.partition("/")
            if display == f"{prefix}{num}/{den}":
                return factor
    return None


def check_units(ctx):
    """Check that every panel's display unit converts from its signals' FMU units.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context.

    Raises
    ------
    codesign.optimizer.errors.StudyFileError
        Naming the panel, the signal and both units.
    """
    for k, panel in enumerate(ctx.spec.report.plots):
        for name in list(panel.signals) + [n for n in (panel.x, panel.y) if n]:
            unit = ctx.runner.variables[name].unit
            if display_factor(unit, panel.unit) is None:
                raise StudyFileError(f"{ctx.spec.path}: [report] plots item {k + 1}: cannot "
                                     f"show {name} (unit {unit or 'none'}) in {panel.unit}")


def _unit_of(ctx, name, display=None):
    return display or ctx.runner.variables[name].unit or ""


def _label(name, unit):
    return f"{name} [{unit}]" if unit else name


def _format_axes(ax):
    ax.grid(True, alpha=0.3)
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useMathText=True)


def _panel(ax, ctx, panel, tr, corners=()):
    if panel.x and panel.y:
        fx = display_factor(ctx.runner.variables[panel.x].unit, panel.unit)
        fy = display_factor(ctx.runner.variables[panel.y].unit, panel.unit)
        ax.plot(fx * tr[panel.x], fy * tr[panel.y],
                label="nominal" if corners and panel.corners else None)
        for offsets, e in corners if panel.corners else ():
            ax.plot(fx * e[panel.x], fy * e[panel.y], ":", lw=1, label=_tag(offsets))
        ax.set(xlabel=_label(panel.x, _unit_of(ctx, panel.x, panel.unit)),
               ylabel=_label(panel.y, _unit_of(ctx, panel.y, panel.unit)),
               title=panel.title or f"{panel.y} against {panel.x}")
        ax.set_aspect("equal", adjustable="box")      # the path's shape, axes on the data
    else:
        units = set()
        vspec = ctx.spec.metrics.variability
        for name in panel.signals:
            f = display_factor(ctx.runner.variables[name].unit, panel.unit)
            units.add(_unit_of(ctx, name, panel.unit))
            shown = corners and panel.corners
            line, = ax.plot(tr.time, f * tr[name], label=f"{name}, nominal" if shown else name)
            if panel.band and vspec is not None:
                vu, vl = variability(tr, Signal(name), ctx.problems.variations(vspec))
                ax.fill_between(tr.time, f * (tr[name] + vl), f * (tr[name] + vu),
                                color=line.get_color(), alpha=0.3,
                                label=f"{name} + [V^l, V^u]")
            for offsets, e in corners if panel.corners else ():
                ax.plot(e.time, f * e[name], ":", lw=1, label=f"{name}, {_tag(offsets)}")
        ax.set(xlabel="t [s]", ylabel=" / ".join(sorted(u for u in units if u)) or "",
               title=panel.title or ", ".join(panel.signals))
        ax.set_xlim(tr.time[0], tr.time[-1])
    _format_axes(ax)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)


def _tag(offsets):
    return ", ".join(f"{p} {v:+.3g}" for p, v in offsets.items())


def default_panels(ctx):
    """The panels of a study without [report] plots: the cost, the metrics' sensitivities.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context.

    Returns
    -------
    list of codesign.optimizer.study.spec.PlotPanel
    """
    from .spec import PlotPanel
    panels = [PlotPanel(title="cost", signals=(ctx.problems.cost_outputs()[0],))]
    sens_names = tuple(sens(v, p) for v, p in ctx.spec.metrics.sensitivities)
    if sens_names:
        panels.append(PlotPanel(title="sensitivities", signals=sens_names))
    return panels


def _grid(ctx, n, what):
    """A figure of n panels, two per row (the spare one hidden), titled for the study."""
    rows = math.ceil(n / 2)
    fig, axes = _plt().subplots(rows, 2 if n > 1 else 1, figsize=(11, 3.4 * rows + 0.6),
                                constrained_layout=True, squeeze=False)
    fig.suptitle(f"{ctx.spec.study.title or ctx.spec.study.name}: {what}")
    flat = list(axes.flat)
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def design_figure(ctx, stage, tr, corners=()):
    """One design's figure: the [report] panels, two per row.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context.
    stage : codesign.optimizer.study.spec.StageSpec or str
        The stage whose design it shows (for the title).
    tr : codesign.optimizer.evaluation.Trajectory
        The design's trajectory.
    corners : sequence of tuple, optional
        (offsets, trajectory) of the corners of a T-opt box, drawn dotted on
        the panels with ``corners = true``.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (the caller saves and closes it).
    """
    panels = list(ctx.spec.report.plots) or default_panels(ctx)
    name = stage if isinstance(stage, str) else stage.name
    status = ctx.results.get(name, {}).get("status")
    # a design whose solve did not converge says so in its figure's title
    tag = "" if status in (None, "converged") else f" ({status.upper()})"
    fig, axes = _grid(ctx, len(panels), f"{ctx.title(stage)} design{tag}")
    for ax, panel in zip(axes, panels):
        _panel(ax, ctx, panel, tr, corners)
    return fig


def comparison_figure(ctx, trajs):
    """The [report] compare signals of every design, as differences to the first one.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context.
    trajs : dict
        {label: codesign.optimizer.evaluation.Trajectory}, the first the reference.

    Returns
    -------
    matplotlib.figure.Figure
    """
    names = list(ctx.spec.report.compare) or [ctx.problems.cost_outputs()[0]]
    labels = list(trajs)
    ref_label = labels[0]
    ref = trajs[ref_label]
    fig, axes = _grid(ctx, len(names), f"the designs against the {ref_label} design")
    for ax, name in zip(axes, names):
        unit = ctx.runner.variables[name].unit or ""
        ax.axhline(0.0, color="0.5", lw=0.8, label=f"{ref_label}")
        for label in labels[1:]:
            tr = trajs[label]
            ax.plot(tr.time, tr[name] - ref[name], label=f"{label} - {ref_label}")
        ax.set(title=f"{name}: difference to {ref_label}", xlabel="t [s]",
               ylabel=_label(f"delta {name}", unit))
        ax.set_xlim(ref.time[0], ref.time[-1])
        _format_axes(ax)
        ax.legend(fontsize=7)
    return fig


def pareto_figure(entry, ctx):
    """A Pareto front: the second objective against the cost above the reference.

    The marked stages are drawn as symbols.

    Parameters
    ----------
    entry : dict
        The pareto stage's results entry.
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 5), constrained_layout=True)
    pts = [p for p in entry["points"] if "error" not in p]
    ref = entry["reference_cost"]

    def xy(points):
        return [100 * (p["cost"] / ref - 1) for p in points], [p["value"] for p in points]
    # the front is drawn through its non-dominated points; a converged point is
    # filled, any other status drawn hollow and named, a dominated one crossed
    front = [p for p in pts if p.get("status") != "dominated"]
    x, y = xy(front)
    ax.plot(x, y, "-", color="C0", alpha=0.6)
    done = [p for p in front if p.get("status", "converged") == "converged"]
    if done:
        ax.plot(*xy(done), "o", color="C0", label="front, converged (one point per margin)")
    for status in sorted({p["status"] for p in front} - {"converged"}):
        these = [p for p in front if p["status"] == status]
        ax.plot(*xy(these), "o", mfc="none", color="C3", ms=8, label=f"front, {status}")
    dominated = [p for p in pts if p.get("status") == "dominated"]
    if dominated:
        ax.plot(*xy(dominated), "x", color="0.5", ms=8, label="dominated (left out)")
    for p in pts:
        ax.annotate(f"{100 * p['margin']:g} %", (100 * (p["cost"] / ref - 1), p["value"]),
                    textcoords="offset points", xytext=(4, 4), fontsize=7)
    for k, (name, m) in enumerate(entry["marks"].items()):
        ax.plot(100 * (m["relative_cost"] - 1), m["value"], "s*^dv"[k % 5], ms=10,
                label=ctx.title(name))
    title = ctx.spec.study.title or ctx.spec.study.name
    ax.set(xlabel=f"cost above {ctx.title(entry['reference'])} [%]",
           ylabel=entry.get("objective_detail", entry["objective"]),
           title=f"{title}: Pareto front")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def plot_pareto(path, entry, ctx):
    """Draw `pareto_figure` into a PNG file and close it.

    Parameters
    ----------
    path : str or pathlib.Path
        The file to write.
    entry : dict
        The pareto stage's results entry.
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context.

    Returns
    -------
    str or pathlib.Path
        `path`.
    """
    fig = pareto_figure(entry, ctx)
    fig.savefig(path, dpi=100)
    _plt().close(fig)
    return path


def plot_study(ctx):
    """Write every design's figure and the comparison figure as PNG files.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context.

    Returns
    -------
    list of pathlib.Path
        The files written: ``<stage>.png`` per design stage, and
        ``comparison.png`` when there are several designs.
    """
    plt = _plt()
    check_units(ctx)
    files, trajs = [], {}
    for stage in design_stages(ctx):
        design = ctx.results[stage.name]["design"]
        tr = ctx.plot_trajectory(design)
        corners = ()
        if stage.type == "topt":
            corners = [(off, ctx.plot_trajectory(d)) for off, d in corner_designs(ctx, stage.name)]
        else:
            trajs[ctx.title(stage)] = tr
        fig = design_figure(ctx, stage, tr, corners)
        path = ctx.out / f"{stage.name}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        files.append(path)
    if len(trajs) > 1:
        fig = comparison_figure(ctx, trajs)
        path = ctx.out / "comparison.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        files.append(path)
    return files
