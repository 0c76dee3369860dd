"""The study's page, report.html: its tables, its figures, the motion of its designs, its fronts.

    path = write_report_html(ctx, files, tables)     # at the end of run_study

One self-contained file next to results.json (it opens from the file
system, no network): the stage table, every figure the study wrote
(embedded as PNG data: URIs), the player of the designs' motion (P-opt to
T-opt, the T-opt box's corners as the tolerance envelope; animate.py) when
the FMU has a visual description, else a line saying why there is none,
and each Pareto front as a plot whose points, when selected, show their
design values and their motion.  The FMU's visual description is copied
next to results.json as visual.json, so ``codesign animate DIR`` needs no
FMU.
"""
from __future__ import annotations

import base64
import html
import json

from ..animate import AnimationError, Scene, declared_ghost, motion_from_columns
from .folder import write_text
from .report import corner_designs, corner_tag, design_stages

__all__ = ["write_report_html", "study_scene", "REPORT_NAME"]

REPORT_NAME = "report.html"


def _motion(ctx, label, design, trajectory):
    visual = ctx.visual
    return motion_from_columns(visual, label, design, trajectory.time,
                               {n: trajectory[n] for n in visual.variables()},
                               f"the trajectory of {label}")


def study_scene(ctx, pareto=True):
    """The scene of a finished study: its design stages, the T-opt envelope, the Pareto points.

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The study's context, with a visual description (``ctx.visual``) and its results.
    pareto : bool, optional
        Add every Pareto point's design, hidden at first (labelled
        "<stage> <margin> %").

    Returns
    -------
    codesign.optimizer.animate.Scene
    """
    visual = ctx.visual
    motions, envelope, around = [], [], None
    for stage in design_stages(ctx):
        design = ctx.results[stage.name]["design"]
        label = ctx.title(stage)
        motions.append(_motion(ctx, label, design, ctx.trajectory(design)))
        if stage.type == "topt":
            around = label
            envelope = [_motion(ctx, f"{label} corner {corner_tag(off)}", d, ctx.trajectory(d))
                        for off, d in corner_designs(ctx, stage.name)]
    hidden = []
    if pareto:
        for stage in ctx.spec.stages:
            entry = ctx.results.get(stage.name)
            if stage.type != "pareto" or entry is None:
                continue
            for p in entry["points"]:
                if "error" in p:
                    continue
                label = _pareto_label(stage.name, p)
                try:
                    motions.append(_motion(ctx, label, p["design"], ctx.trajectory(p["design"])))
                except Exception as exc:        # a point that does not simulate: not shown
                    ctx.log(f"  report.html: {label} not animated ({exc})")
                    continue
                hidden.append(label)
    title = ctx.spec.study.title or ctx.spec.study.name
    scene = Scene(visual, motions, title=f"{title}: motion", envelope=envelope, hidden=hidden,
                  envelope_design=around)
    if around:
        scene.envelope_label = f"{around} tolerance envelope (the box's corners)"
    x0, y0, x1, y1 = scene.bounds()
    nominal = _motion(ctx, "nominal", ctx.nominal, ctx.trajectory(ctx.nominal))
    scene.ghost = declared_ghost(visual, nominal, max(x1 - x0, y1 - y0))
    return scene


def _pareto_label(stage, point):
    return f"{stage} {100 * point['margin']:g} %"


def _png(path):
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(path.name)}" src="data:image/png;base64,{data}">'
            f'<figcaption>{html.escape(path.name)}</figcaption></figure>')


def _number(v):
    return f"{v:.6g}" if isinstance(v, (int, float)) else html.escape(str(v))


def _stage_table(ctx):
    names = list(ctx.spec.design)
    head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
    rows = []
    for stage in ctx.spec.stages:
        e = ctx.results.get(stage.name)
        if e is None:
            continue
        shows_design = stage.type in ("popt", "vopt", "sopt", "topt")
        design = e.get("design") if shows_design and isinstance(e.get("design"), dict) else {}
        cells = "".join(f"<td>{_number(design[n]) if n in design else ''}</td>" for n in names)
        cost = _number(e["cost"]) if "cost" in e and shows_design else ""
        rows.append(f"<tr><td>{html.escape(ctx.title(stage))}</td><td>{stage.type}</td>{cells}"
                    f"<td>{cost}</td><td>{html.escape(str(e.get('status', '')))}</td></tr>")
    return (f'<table class="cs-table"><tr><th>stage</th><th>type</th>{head}<th>cost</th>'
            f'<th>status</th></tr>{"".join(rows)}</table>')


def _pareto_svg(ctx, stage, entry, index):
    """A front as inline SVG: one selectable circle per point (data-label names its design)."""
    pts = [p for p in entry["points"] if "error" not in p]
    if not pts:
        return "<p>no point of this front simulated</p>"
    ref = entry["reference_cost"]
    xs = [100 * (p["cost"] / ref - 1) for p in pts]
    ys = [p["value"] for p in pts]
    x0, x1 = min(xs), max(xs)
    y0, y1 = min(ys), max(ys)
    dx, dy = (x1 - x0) or 1.0, (y1 - y0) or 1.0
    w, h, m = 520, 320, 50

    def sx(x):
        return m + (x - x0) / dx * (w - 2 * m)

    def sy(y):
        return h - m - (y - y0) / dy * (h - 2 * m)
    order = sorted(range(len(pts)), key=lambda k: xs[k])
    line = " ".join(f"{sx(xs[k]):.1f},{sy(ys[k]):.1f}" for k in order)
    circles = []
    for p, x, y in zip(pts, xs, ys):
        label = _pareto_label(stage.name, p)
        design = json.dumps({n: float(f"{v:.8g}") for n, v in p["design"].items()})
        circles.append(
            f'<circle class="cs-pareto-point" cx="{sx(x):.1f}" cy="{sy(y):.1f}" r="6" '
            f'data-label="{html.escape(label)}" data-design="{html.escape(design)}" '
            f'data-cost="{p["cost"]:.6g}" data-value="{p["value"]:.6g}" '
            f'data-status="{html.escape(p.get("status", ""))}"><title>{html.escape(label)}'
            f'</title></circle>')
    axis = (f'<text x="{w / 2}" y="{h - 10}" text-anchor="middle">cost above '
            f'{html.escape(ctx.title(entry["reference"]))} [%] ({x0:.3g} .. {x1:.3g})</text>'
            f'<text x="14" y="{h / 2}" transform="rotate(-90 14 {h / 2})" text-anchor="middle">'
            f'{html.escape(entry["objective"])} ({y0:.3g} .. {y1:.3g})</text>')
    return (f'<svg class="cs-pareto" data-front="{index}" width="{w}" height="{h}" '
            f'xmlns="http://www.w3.org/2000/svg"><rect x="{m}" y="{m}" width="{w - 2 * m}" '
            f'height="{h - 2 * m}" fill="none" stroke="#ccc"/><polyline points="{line}" '
            f'fill="none" stroke="#1f77b4" stroke-opacity="0.5"/>{"".join(circles)}{axis}</svg>'
            f'<div class="cs-pareto-details" data-front="{index}">select a point: its design '
            f'values and its motion (in the player above)</div>')


PARETO_JS = r"""
(function () {
  "use strict";
  const player = window.codesignPlayer;
  document.querySelectorAll(".cs-pareto").forEach(function (svg) {
    const details = document.querySelector('.cs-pareto-details[data-front="' +
                                           svg.dataset.front + '"]');
    const points = svg.querySelectorAll(".cs-pareto-point");
    points.forEach(function (c) {
      c.addEventListener("click", function () {
        points.forEach(o => { o.classList.remove("cs-selected");
                              if (player && player.designs.includes(o.dataset.label))
                                player.show(o.dataset.label, false); });
        c.classList.add("cs-selected");
        const design = JSON.parse(c.dataset.design);
        let rows = "<tr><th>" + c.dataset.label + "</th><th></th></tr>";
        for (const k in design) rows += "<tr><td>" + k + "</td><td>" + design[k] + "</td></tr>";
        rows += "<tr><td>cost</td><td>" + c.dataset.cost + "</td></tr>" +
                "<tr><td>objective</td><td>" + c.dataset.value + "</td></tr>" +
                "<tr><td>status</td><td>" + c.dataset.status + "</td></tr>";
        let shown = "";
        if (player && player.designs.includes(c.dataset.label)) {
          player.show(c.dataset.label, true);
          shown = "<p>its motion is shown in the player above</p>";
        } else shown = "<p>no motion for this point (no visual description)</p>";
        details.innerHTML = "<table class=\"cs-table\">" + rows + "</table>" + shown;
      });
    });
  });
})();
"""

PAGE_CSS = """
body { font-family: sans-serif; margin: 16px; max-width: 1100px; }
.cs-table { border-collapse: collapse; margin: 8px 0; font-size: 13px; }
.cs-table td, .cs-table th { border: 1px solid #ccc; padding: 2px 8px; text-align: right; }
figure { display: inline-block; margin: 8px; } figure img { max-width: 100%; }
pre { background: #f6f6f6; padding: 8px; overflow-x: auto; font-size: 12px; }
.cs-pareto-point { fill: #1f77b4; cursor: pointer; }
.cs-pareto-point.cs-selected { fill: #d62728; }
.cs-no-animation { color: #a33; }
"""


def _visual_state(ctx):
    """(the visual description or None, why there is none)."""
    visual = getattr(ctx, "visual", None)
    if visual is not None:
        return visual, None
    return None, getattr(ctx, "visual_problem", None) or (
        f"{ctx.fmu.name} has no visual description (an FMU of another tool, or generated with "
        f"--no-visual)")


def write_report_html(ctx, files, tables):
    """Write OUTPUT_DIR/report.html (and visual.json when the FMU has a visual description).

    Parameters
    ----------
    ctx : codesign.optimizer.study.engine.StudyContext
        The finished study's context.
    files : list of pathlib.Path
        The files the study wrote (its PNG figures are embedded).
    tables : str
        The study's tables, as text.

    Returns
    -------
    list of pathlib.Path
        The files written: report.html, and visual.json where there is one.
    """
    from ..animate_html import PLAYER_CSS, player_html
    from .. import animate
    spec = ctx.spec
    title = spec.study.title or spec.study.name
    written = []
    visual, why = _visual_state(ctx)
    player, script = "", ""
    if visual is not None:
        try:
            scene = study_scene(ctx)
            player, script = player_html(scene)
        except AnimationError as exc:
            visual, why = None, str(exc)
    if visual is not None:
        path = ctx.out / "visual.json"
        write_text(path, json.dumps(animate.visual_json(visual), indent=1) + "\n")
        written.append(path)
        motion = f"<h2>Motion</h2>{player}"
    else:
        motion = (f'<h2>Motion</h2><p class="cs-no-animation">No animation: '
                  f'{html.escape(why)}.</p>')
    fronts = []
    for k, stage in enumerate(spec.stages):
        entry = ctx.results.get(stage.name)
        if stage.type == "pareto" and entry is not None:
            fronts.append(f"<h3>Pareto front {html.escape(stage.name)}: cost against "
                          f"{html.escape(entry['objective'])}</h3>{_pareto_svg(ctx, stage, entry, k)}")
    figures = "".join(_png(f) for f in files if f.suffix == ".png" and f.is_file())
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>{PAGE_CSS}{PLAYER_CSS}</style></head><body>
<h1>{html.escape(title)}</h1>
<p>study {html.escape(spec.study.name)} ({html.escape(str(spec.path))}), FMU
{html.escape(ctx.fmu.name)}</p>
<h2>Stages</h2>{_stage_table(ctx)}
<pre>{html.escape(tables)}</pre>
{motion}
{"<h2>Pareto fronts</h2>" + "".join(fronts) if fronts else ""}
<h2>Figures</h2>{figures}
{f"<script>{script}</script>" if script else ""}
<script>{PARETO_JS}</script>
</body></html>
"""
    path = ctx.out / REPORT_NAME
    write_text(path, page)
    written.insert(0, path)
    return written
