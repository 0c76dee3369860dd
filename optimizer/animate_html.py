"""The animation page: a scene as inline SVG, its data and its player script in one HTML file.

    html = page_html(scene)                   # a whole page
    body, script = player_html(scene)         # the player, for another page (report.html)

Nothing is loaded from the network: the data is JSON in a ``<script
type="application/json">`` element, the player is plain JavaScript, the
drawing SVG.  The world's coordinates are the SVG's user coordinates (in
metres, y up through one ``scale(1,-1)`` group), so an element's attributes
(a point marker's ``cx``/``cy``) are the trajectory's numbers.  The player
exposes ``window.codesignPlayer``: ``seek(t)``, ``time()``, ``play()``,
``pause()``, ``setSpeed(s)``, ``show(design, visible)``, ``screenPoint(design,
point)`` (client pixels of a drawn point), ``worldPoint(design, point)``,
``times(design)`` (the kept output times), ``designs`` (labels), ``duration``,
``ready`` and ``readyAt`` (ms from the navigation's start to the first frame).  A design keeps at most `MAX_SAMPLES` output times (every
k-th row, so each kept one is exact).
"""
from __future__ import annotations

import html
import json
import math

import numpy as np

__all__ = ["page_html", "player_html", "scene_data", "kept_samples", "MAX_SAMPLES", "PALETTE", "ENVELOPE_COLOUR",
           "GHOST_COLOUR", "SVG_WIDTH"]

# the designs' colours, in order (matplotlib's tab10)
PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2",
           "#17becf", "#bcbd22", "#7f7f7f"]
ENVELOPE_COLOUR = "#555555"         # when the envelope's design is not among the shown ones
GHOST_COLOUR = "#999999"
SVG_WIDTH = 960                      # pixels; the height follows the view's aspect ratio
RESOLUTION = 1e-5                    # coordinates rounded to this fraction of the view's size
MAX_SAMPLES = 601                    # output times kept per design (every k-th: exact rows)


def _decimals(size, fraction=RESOLUTION):
    return max(0, int(math.ceil(-math.log10(max(size, 1e-300) * fraction))))


def _rounded(values, decimals):
    return np.round(np.asarray(values, float), decimals).tolist()


def kept_samples(n, most=MAX_SAMPLES):
    """The output times a page keeps of n: every k-th, and the last (a page's size bound).

    Parameters
    ----------
    n : int
        The number of output times.
    most : int, optional
        The most kept (default `MAX_SAMPLES`).

    Returns
    -------
    numpy.ndarray
        The kept indices, increasing, the first and the last among them.

    Examples
    --------
    >>> kept_samples(5, most=3).tolist()
    [0, 2, 4]
    """
    stride = max(1, math.ceil((n - 1) / max(most - 1, 1)))
    keep = np.arange(0, n, stride)
    return keep if keep[-1] == n - 1 else np.append(keep, n - 1)


def _motion_data(scene, motion, dxy, dt):
    v = scene.visual
    keep = kept_samples(len(motion.time))
    xy = {}
    for p in v.points:
        x, y = motion.xy(v, p)
        # a fixed coordinate (the ground's) is one number, not one per output time
        xy[p] = [_rounded(c[keep], dxy) if np.ptp(c) > 0 else _rounded(c[:1], dxy)
                 for c in (x, y)]
    angles = {e["angle"]: _rounded(motion.columns[e["angle"]][keep], 6) for e in v.elements
              if e["type"] == "block" and isinstance(e["angle"], str)}
    return {"t": _rounded(motion.time[keep], dt), "xy": xy, "angle": angles}


def scene_data(scene):
    """The JSON the player reads: the drawing, the view and every design's motion.

    Parameters
    ----------
    scene : codesign.optimizer.animate.Scene
        The scene.

    Returns
    -------
    dict
        ``title``, ``units``, ``view`` [xmin, ymin, xmax, ymax], ``points``, ``elements``,
        ``designs`` (label, colour, hidden, design, t, xy, angle), ``envelope`` (label,
        colour, corners) or None, ``ghost`` {point: [x, y]} or None, ``duration``.
    """
    view = scene.bounds()
    size = max(view[2] - view[0], view[3] - view[1])
    dxy = _decimals(size)
    duration = scene.duration()
    dt = _decimals(duration, 1e-7)
    designs = []
    for k, m in enumerate(scene.designs):
        d = _motion_data(scene, m, dxy, dt)
        d.update(label=m.label, colour=PALETTE[k % len(PALETTE)],
                 hidden=m.label in scene.hidden,
                 design={n: float(f"{v:.8g}") for n, v in m.design.items()})
        designs.append(d)
    envelope = None
    if scene.envelope:
        colours = {d["label"]: d["colour"] for d in designs}
        envelope = {"label": scene.envelope_label,
                    "colour": colours.get(scene.envelope_design, ENVELOPE_COLOUR),
                    "corners": [_motion_data(scene, m, dxy, dt) for m in scene.envelope]}
    ghost = None
    if scene.ghost:
        ghost = {p: [round(x, dxy), round(y, dxy)] for p, (x, y) in scene.ghost.items()}
    return {"title": scene.title, "units": scene.visual.units, "view": [round(v, dxy) for v in view],
            "points": list(scene.visual.points), "elements": scene.visual.elements,
            "designs": designs, "envelope": envelope, "ghost": ghost,
            "duration": round(duration, dt), "notes": list(scene.notes)}


def _svg_height(view):
    w, h = view[2] - view[0], view[3] - view[1]
    return int(min(max(SVG_WIDTH * h / w, 240), 720))


def player_html(scene, element_id="codesign-player"):
    """The player of a scene: its HTML (SVG, controls, legend, data) and its script.

    Parameters
    ----------
    scene : codesign.optimizer.animate.Scene
        The scene.
    element_id : str, optional
        The id of the player's outer element.

    Returns
    -------
    tuple of str
        (html, script): put the html where the player goes and the script after it
        (a ``<script>`` element's content).
    """
    data = scene_data(scene)
    x0, y0, x1, y1 = data["view"]
    height = _svg_height(data["view"])
    payload = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    speeds = "".join(f'<option value="{s}"{" selected" if s == 1 else ""}>{s:g}x</option>'
                     for s in (0.1, 0.25, 0.5, 1, 2, 4))
    notes = "".join(f"<p class=\"cs-note\">{html.escape(n)}</p>" for n in data["notes"])
    body = f"""<div class="cs-player" id="{html.escape(element_id)}">
<svg class="cs-svg" xmlns="http://www.w3.org/2000/svg" width="{SVG_WIDTH}" height="{height}"
 viewBox="{x0!r} {-y1!r} {x1 - x0!r} {y1 - y0!r}" preserveAspectRatio="xMidYMid meet">
<rect x="{x0!r}" y="{-y1!r}" width="{x1 - x0!r}" height="{y1 - y0!r}" fill="#fcfcfc"/>
<g class="cs-world" transform="scale(1,-1)"></g></svg>
<div class="cs-controls"><button type="button" class="cs-play">Play</button>
<input type="range" class="cs-time" min="0" max="{data['duration']!r}" step="any" value="0">
<span class="cs-clock">t = 0.000 s</span>
<label>speed <select class="cs-speed">{speeds}</select></label></div>
<ul class="cs-legend"></ul>{notes}
<script type="application/json" class="cs-data">{payload}</script>
</div>"""
    script = PLAYER_JS.replace("__ROOT_ID__", json.dumps(element_id))
    return body, script


PLAYER_CSS = """
.cs-player { font-family: sans-serif; font-size: 14px; max-width: 980px; }
.cs-svg { border: 1px solid #ccc; display: block; }
.cs-controls { margin: 6px 0; display: flex; gap: 10px; align-items: center; }
.cs-time { width: 480px; }
.cs-clock { font-family: monospace; min-width: 110px; }
.cs-legend { list-style: none; padding: 0; margin: 4px 0; display: flex; flex-wrap: wrap;
             gap: 4px 16px; }
.cs-swatch { display: inline-block; width: 14px; height: 14px; margin: 0 4px -2px 2px;
             border-radius: 2px; }
.cs-note { color: #555; margin: 2px 0; }
"""


def page_html(scene):
    """A self-contained page that plays a scene.

    Parameters
    ----------
    scene : codesign.optimizer.animate.Scene
        The scene.

    Returns
    -------
    str
        The HTML document.
    """
    body, script = player_html(scene)
    title = html.escape(scene.title)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body {{ margin: 16px; }} {PLAYER_CSS}</style></head>
<body><h2 style="font-family:sans-serif">{title}</h2>
{body}
<script>{script}</script>
</body></html>
"""


# The player.  One frame: each design's index into its own time grid (binary search), every
# point linearly interpolated there, every element's SVG attributes set from those points.
PLAYER_JS = r"""
(function () {
  "use strict";
  const root = document.getElementById(__ROOT_ID__);
  const data = JSON.parse(root.querySelector(".cs-data").textContent);
  const NS = "http://www.w3.org/2000/svg";
  const svg = root.querySelector(".cs-svg");
  const world = root.querySelector(".cs-world");
  const view = data.view;
  const size = Math.max(view[2] - view[0], view[3] - view[1]);
  const thin = 0.002 * size;                   // outline width, metres
  const markerR = 0.004 * size;
  const elements = data.elements;

  function make(tag, attrs, parent) {
    const el = document.createElementNS(NS, tag);
    for (const k in attrs) el.setAttribute(k, attrs[k]);
    if (parent) parent.appendChild(el);
    return el;
  }
  function fmt(v) { return String(Math.round(v * 1e7) / 1e7); }
  function ptsAttr(pts) { return pts.map(p => fmt(p[0]) + "," + fmt(p[1])).join(" "); }

  // -- geometry of one element from its points: lists of polylines / polygons / circles
  function zigzag(a, b, coils, amp) {
    const dx = b[0] - a[0], dy = b[1] - a[1], len = Math.hypot(dx, dy) || 1e-12;
    const ux = dx / len, uy = dy / len, nx = -uy, ny = ux, out = [a];
    const lead = 0.15;
    out.push([a[0] + ux * len * lead, a[1] + uy * len * lead]);
    const n = 2 * coils;
    for (let k = 0; k < n; k++) {
      const s = lead + (1 - 2 * lead) * (k + 0.5) / n, side = (k % 2 ? -1 : 1) * amp;
      out.push([a[0] + ux * len * s + nx * side, a[1] + uy * len * s + ny * side]);
    }
    out.push([a[0] + ux * len * (1 - lead), a[1] + uy * len * (1 - lead)]);
    out.push(b);
    return out;
  }
  function damperShape(a, b, w) {
    const dx = b[0] - a[0], dy = b[1] - a[1], len = Math.hypot(dx, dy) || 1e-12;
    const ux = dx / len, uy = dy / len, nx = -uy, ny = ux;
    const at = (s, o) => [a[0] + ux * s + nx * o, a[1] + uy * s + ny * o];
    const c0 = 0.35 * len, c1 = 0.75 * len, p = 0.55 * len;
    return [[a, at(c0, 0)],
            [at(c1, w), at(c0, w), at(c0, -w), at(c1, -w)],
            [at(p, 0.75 * w), at(p, -0.75 * w)], [at(p, 0), b]];
  }
  function blockCorners(c, w, h, ang) {
    const ca = Math.cos(ang), sa = Math.sin(ang), out = [];
    for (const [sx, sy] of [[-1, -1], [1, -1], [1, 1], [-1, 1]]) {
      const x = sx * w / 2, y = sy * h / 2;
      out.push([c[0] + ca * x - sa * y, c[1] + sa * x + ca * y]);
    }
    return out;
  }
  function groundLines(pts) {
    const lines = [pts], hatch = 0.03 * size;
    for (let k = 0; k + 1 < pts.length; k++) {
      const a = pts[k], b = pts[k + 1], len = Math.hypot(b[0] - a[0], b[1] - a[1]);
      const n = Math.max(1, Math.floor(len / hatch));
      for (let j = 0; j <= n; j++) {
        const s = j / n, x = a[0] + (b[0] - a[0]) * s, y = a[1] + (b[1] - a[1]) * s;
        lines.push([[x, y], [x - 0.5 * hatch, y - 0.7 * hatch]]);
      }
    }
    return lines;
  }
  function elementPoints(e) {
    if (e.type === "block" || e.type === "circle") return [e.center];
    if (e.type === "path") return [e.point];
    return e.points;
  }
  // the outline points an element covers (for the envelope's hull)
  function coverPoints(e, P, angle) {
    if (e.type === "block") return blockCorners(P[0], e.width, e.height, angle);
    if (e.type === "circle") {
      const out = [];
      for (let k = 0; k < 12; k++) {
        const a = k * Math.PI / 6;
        out.push([P[0][0] + e.radius * Math.cos(a), P[0][1] + e.radius * Math.sin(a)]);
      }
      return out;
    }
    return P;
  }

  // -- one drawing of every element, for a design (or the ghost); update(P, angles) redraws
  function drawing(parent, colour, opts) {
    const g = make("g", {"class": opts.cls, stroke: colour, fill: "none",
                         "stroke-linejoin": "round", "stroke-linecap": "round"}, parent);
    if (opts.dash) g.setAttribute("stroke-dasharray", fmt(0.01 * size) + " " + fmt(0.008 * size));
    const parts = elements.map(function (e) {
      const eg = make("g", {"class": "cs-el cs-" + e.type}, g);
      if (e.type === "rod") {
        const w = e.width || 0.01 * size;
        return {e: e, eg: eg, line: make("polyline", {"stroke-width": fmt(w),
                "stroke-opacity": opts.dash ? 0.5 : 0.85}, eg)};
      }
      if (e.type === "circle") {
        return {e: e, eg: eg, circle: make("circle", {r: fmt(e.radius), "stroke-width": fmt(thin),
                fill: opts.dash ? "none" : "white"}, eg)};
      }
      if (e.type === "block" || e.type === "polygon") {
        return {e: e, eg: eg, poly: make("polygon", {"stroke-width": fmt(thin), fill: colour,
                "fill-opacity": opts.dash ? 0.05 : 0.25}, eg)};
      }
      if (e.type === "path") {
        return {e: e, eg: eg, line: make("polyline", {"stroke-width": fmt(thin / 2),
                "stroke-opacity": 0.6}, eg)};
      }
      if (e.type === "ground") eg.setAttribute("stroke", "#333333");
      return {e: e, eg: eg, lines: []};        // ground, spring, damper: several polylines
    });
    function lines(part, list) {
      while (part.lines.length < list.length)
        part.lines.push(make("polyline", {"stroke-width": fmt(thin)}, part.eg));
      list.forEach((pts, k) => part.lines[k].setAttribute("points", ptsAttr(pts)));
    }
    return {
      g: g,
      update: function (pos, angleOf, trace) {
        for (const part of parts) {
          const e = part.e, P = elementPoints(e).map(pos);
          if (P.some(p => p === null)) { part.eg.setAttribute("visibility", "hidden"); continue; }
          if (e.type === "rod") part.line.setAttribute("points", ptsAttr(P));
          else if (e.type === "circle") {
            part.circle.setAttribute("cx", fmt(P[0][0]));
            part.circle.setAttribute("cy", fmt(P[0][1]));
          } else if (e.type === "block")
            part.poly.setAttribute("points", ptsAttr(blockCorners(P[0], e.width, e.height,
                                                                   angleOf(e))));
          else if (e.type === "polygon") part.poly.setAttribute("points", ptsAttr(P));
          else if (e.type === "spring") lines(part, [zigzag(P[0], P[1], 6, 0.015 * size)]);
          else if (e.type === "damper") lines(part, damperShape(P[0], P[1], 0.012 * size));
          else if (e.type === "ground") lines(part, groundLines(P));
          else if (e.type === "path") {
            if (trace) part.line.setAttribute("points", ptsAttr(trace(e.point)));
            else part.eg.setAttribute("visibility", "hidden");
          }
        }
      }
    };
  }

  // -- time: a grid's index and fraction at t
  function locate(t, time) {
    const n = time.length;
    if (t <= time[0]) return [0, 0];
    if (t >= time[n - 1]) return [n - 1, 0];
    let lo = 0, hi = n - 1;
    while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (time[mid] <= t) lo = mid; else hi = mid; }
    return [lo, (t - time[lo]) / (time[hi] - time[lo])];
  }
  function sample(arr, i, f) {
    if (arr.length === 1) return arr[0];               // a fixed coordinate
    return f > 0 ? arr[i] + f * (arr[i + 1] - arr[i]) : arr[i];
  }
  function positions(m, t) {
    const [i, f] = locate(t, m.t), out = {};
    for (const p in m.xy) out[p] = [sample(m.xy[p][0], i, f), sample(m.xy[p][1], i, f)];
    const ang = {};
    for (const a in m.angle) ang[a] = sample(m.angle[a], i, f);
    return {pos: out, ang: ang, i: i, f: f};
  }
  function angleFn(ang, fallback) {
    return e => typeof e.angle === "number" ? e.angle
                : (e.angle in ang ? ang[e.angle] : (fallback ? fallback(e) : 0));
  }

  // -- the envelope: per element, the convex hull of its outline over the box's corners
  function hull(pts) {
    const p = pts.slice().sort((a, b) => a[0] - b[0] || a[1] - b[1]);
    if (p.length < 3) return p;
    const cross = (o, a, b) => (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    const lower = [], upper = [];
    for (const q of p) {
      while (lower.length >= 2 && cross(lower[lower.length - 2], lower[lower.length - 1], q) <= 0)
        lower.pop();
      lower.push(q);
    }
    for (let k = p.length - 1; k >= 0; k--) {
      const q = p[k];
      while (upper.length >= 2 && cross(upper[upper.length - 2], upper[upper.length - 1], q) <= 0)
        upper.pop();
      upper.push(q);
    }
    return lower.slice(0, -1).concat(upper.slice(0, -1));
  }
  let envelope = null;
  if (data.envelope) {
    const g = make("g", {"class": "cs-envelope", fill: data.envelope.colour,
                         stroke: data.envelope.colour, "fill-opacity": 0.18,
                         "stroke-opacity": 0.18, "stroke-linejoin": "round"}, world);
    const polys = elements.map(e => e.type === "path" || e.type === "ground" ? null
      : make("polygon", {"stroke-width": fmt(e.type === "rod" ? (e.width || 0.01 * size)
                                                             : thin)}, g));
    envelope = {g: g, update: function (t) {
      const frames = data.envelope.corners.map(c => positions(c, t));
      elements.forEach(function (e, k) {
        if (!polys[k]) return;
        let pts = [];
        for (const fr of frames) {
          const P = elementPoints(e).map(p => fr.pos[p]);
          pts = pts.concat(coverPoints(e, P, angleFn(fr.ang)(e)));
        }
        polys[k].setAttribute("points", ptsAttr(hull(pts)));
      });
    }};
  }

  // -- the ghost of the declared initial pose (static)
  if (data.ghost) {
    const first = data.designs[0], p0 = positions(first, first.t[0]);
    const ghost = drawing(world, data.ghostColour || "#999999", {cls: "cs-ghost", dash: true});
    ghost.update(p => data.ghost[p] || null, angleFn({}, e => angleFn(p0.ang)(e)), null);
  }

  // -- the designs
  const designs = data.designs.map(function (m, k) {
    const d = drawing(world, m.colour, {cls: "cs-design", dash: false});
    d.g.setAttribute("data-design", k);
    const markers = {};
    for (const p of data.points)
      markers[p] = make("circle", {"class": "cs-point", "data-point": p, r: fmt(markerR),
                                   fill: m.colour, stroke: "none"}, d.g);
    return {m: m, d: d, markers: markers, visible: !m.hidden, current: null};
  });
  const legend = root.querySelector(".cs-legend");
  function legendItem(label, colour, checked, onChange, extra) {
    const li = document.createElement("li");
    const lab = document.createElement("label");
    const box = document.createElement("input");
    box.type = "checkbox"; box.checked = checked;
    box.addEventListener("change", () => onChange(box.checked));
    const sw = document.createElement("span");
    sw.className = "cs-swatch"; sw.style.background = colour;
    if (extra) sw.style.opacity = extra;
    lab.appendChild(box); lab.appendChild(sw); lab.appendChild(document.createTextNode(label));
    li.appendChild(lab); legend.appendChild(li);
    return box;
  }
  designs.forEach(function (D, k) {
    D.box = legendItem(D.m.label, D.m.colour, D.visible, v => show(k, v));
  });
  if (envelope) legendItem(data.envelope.label, data.envelope.colour, true,
                           v => envelope.g.setAttribute("visibility", v ? "visible" : "hidden"),
                           0.4);
  if (data.ghost) legendItem("declared initial pose (before assembly)", "#999999", true,
    v => world.querySelector(".cs-ghost").setAttribute("visibility", v ? "visible" : "hidden"));

  // -- state and controls
  let t = 0, playing = false, speed = 1, last = null;
  const slider = root.querySelector(".cs-time"), clock = root.querySelector(".cs-clock");
  const button = root.querySelector(".cs-play"), speedBox = root.querySelector(".cs-speed");
  function render() {
    for (const D of designs) {
      D.d.g.setAttribute("visibility", D.visible ? "visible" : "hidden");
      const fr = positions(D.m, t);
      D.current = fr;
      const trace = function (p) {
        const x = D.m.xy[p][0], y = D.m.xy[p][1], out = [];
        for (let k = 0; k <= fr.i; k++)
          out.push([x.length === 1 ? x[0] : x[k], y.length === 1 ? y[0] : y[k]]);
        out.push(fr.pos[p]);
        return out;
      };
      D.d.update(p => fr.pos[p], angleFn(fr.ang), trace);
      for (const p in D.markers) {
        D.markers[p].setAttribute("cx", fmt(fr.pos[p][0]));
        D.markers[p].setAttribute("cy", fmt(fr.pos[p][1]));
      }
    }
    if (envelope) envelope.update(t);
    slider.value = t;
    clock.textContent = "t = " + t.toFixed(3) + " s";
  }
  function seek(time) {
    t = Math.min(Math.max(Number(time), 0), data.duration);
    render();
    return t;
  }
  function frame(now) {
    if (!playing) return;
    if (last !== null) t += (now - last) / 1000 * speed;
    last = now;
    if (t >= data.duration) { t = data.duration; pause(); }
    render();
    if (playing) requestAnimationFrame(frame);
  }
  function play() {
    if (t >= data.duration) t = 0;
    playing = true; last = null; button.textContent = "Pause";
    requestAnimationFrame(frame);
  }
  function pause() { playing = false; button.textContent = "Play"; }
  function which(design) {
    if (typeof design === "number") return design;
    const k = designs.findIndex(D => D.m.label === design);
    if (k < 0) throw new Error("no design " + design);
    return k;
  }
  function show(design, visible) {
    const D = designs[which(design)];
    D.visible = !!visible; D.box.checked = D.visible;
    render();
  }
  function screenPoint(design, point) {
    const D = designs[which(design)];
    if (!(point in D.current.pos)) throw new Error("no point " + point);
    const p = D.current.pos[point];
    const q = svg.createSVGPoint();
    q.x = p[0]; q.y = p[1];
    const s = q.matrixTransform(world.getScreenCTM());
    return [s.x, s.y];
  }
  button.addEventListener("click", () => (playing ? pause() : play()));
  slider.addEventListener("input", () => { pause(); seek(slider.value); });
  speedBox.addEventListener("change", () => { speed = Number(speedBox.value); });
  seek(0);
  window.codesignPlayer = {
    seek: seek, time: () => t, play: play, pause: pause, show: show,
    setSpeed: function (s) { speed = Number(s); speedBox.value = String(s); },
    screenPoint: screenPoint, worldPoint: (d, p) => designs[which(d)].current.pos[p].slice(),
    designs: designs.map(D => D.m.label), duration: data.duration,
    times: d => designs[which(d)].m.t.slice(),
    visible: d => designs[which(d)].visible, ready: true,
    readyAt: performance.now()          // ms since the navigation started (benchmarks/animate.py)
  };
})();
"""
