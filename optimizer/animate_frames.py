"""Frames of a scene drawn with matplotlib, and the GIF or MP4 made of them.

    positions = draw_frame(ax, scene, 1.0)      # {(design label, point): (x, y)}
    write_video(scene, "motion.gif", fps=25)    # Pillow; .mp4 through ffmpeg

The same drawing as the page's player (animate_html.py), element by
element: rods as thick lines, blocks and polygons filled, circles, springs
as zigzags, dampers, hatched ground, traces of path points, the T-opt
envelope as the hull of each element over the box's corners, the declared
pose as a dashed ghost.
"""
from __future__ import annotations

import math
import sys
import time as _time

import numpy as np

from .animate import AnimationError

__all__ = ["draw_frame", "write_video", "zigzag", "damper_shape", "block_corners",
           "ground_lines", "convex_hull"]

PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2",
           "#17becf", "#bcbd22", "#7f7f7f"]
GROUND_COLOUR = "#333333"
PROGRESS_AFTER_S = 2.0        # a render longer than this prints progress lines


def zigzag(a, b, coils, amplitude):
    """A spring's zigzag from a to b (the player's shape).

    Parameters
    ----------
    a, b : tuple of float
        The end points.
    coils : int
        The number of coils.
    amplitude : float
        The half width, in metres.

    Returns
    -------
    list of tuple
        The polyline's points.
    """
    (ax, ay), (bx, by) = a, b
    length = math.hypot(bx - ax, by - ay) or 1e-12
    ux, uy = (bx - ax) / length, (by - ay) / length
    nx, ny = -uy, ux
    lead = 0.15
    out = [(ax, ay), (ax + ux * length * lead, ay + uy * length * lead)]
    n = 2 * coils
    for k in range(n):
        s = lead + (1 - 2 * lead) * (k + 0.5) / n
        side = (-1 if k % 2 else 1) * amplitude
        out.append((ax + ux * length * s + nx * side, ay + uy * length * s + ny * side))
    out += [(ax + ux * length * (1 - lead), ay + uy * length * (1 - lead)), (bx, by)]
    return out


def damper_shape(a, b, w):
    """A damper from a to b: rod, cylinder, piston, rod (the player's shape).

    Parameters
    ----------
    a, b : tuple of float
        The end points.
    w : float
        The cylinder's half width, in metres.

    Returns
    -------
    list of list of tuple
        Four polylines.
    """
    (ax, ay), (bx, by) = a, b
    length = math.hypot(bx - ax, by - ay) or 1e-12
    ux, uy = (bx - ax) / length, (by - ay) / length
    nx, ny = -uy, ux

    def at(s, o):
        return (ax + ux * s + nx * o, ay + uy * s + ny * o)
    c0, c1, p = 0.35 * length, 0.75 * length, 0.55 * length
    return [[a, at(c0, 0)], [at(c1, w), at(c0, w), at(c0, -w), at(c1, -w)],
            [at(p, 0.75 * w), at(p, -0.75 * w)], [at(p, 0), b]]


def block_corners(center, width, height, angle):
    """A block's four corners.

    Parameters
    ----------
    center : tuple of float
        Its centre.
    width, height : float
        Its sides, in metres.
    angle : float
        Its rotation, in rad.

    Returns
    -------
    list of tuple
    """
    ca, sa = math.cos(angle), math.sin(angle)
    cx, cy = center
    return [(cx + ca * sx * width / 2 - sa * sy * height / 2,
             cy + sa * sx * width / 2 + ca * sy * height / 2)
            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]


def ground_lines(points, size):
    """The ground's line through its points and its hatching.

    Parameters
    ----------
    points : list of tuple
        The fixed points.
    size : float
        The view's size (the hatching's spacing is 3 % of it).

    Returns
    -------
    list of list of tuple
        Polylines.
    """
    hatch = 0.03 * size
    lines = [list(points)]
    for (ax, ay), (bx, by) in zip(points, points[1:]):
        n = max(1, int(math.hypot(bx - ax, by - ay) // hatch))
        for j in range(n + 1):
            x, y = ax + (bx - ax) * j / n, ay + (by - ay) * j / n
            lines.append([(x, y), (x - 0.5 * hatch, y - 0.7 * hatch)])
    return lines


def convex_hull(points):
    """The convex hull of points (monotone chain), counter-clockwise.

    Parameters
    ----------
    points : list of tuple
        The points.

    Returns
    -------
    list of tuple

    Examples
    --------
    >>> convex_hull([(0, 0), (1, 0), (1, 1), (0, 1), (0.5, 0.5)])
    [(0, 0), (1, 0), (1, 1), (0, 1)]
    """
    p = sorted(set(map(tuple, points)))
    if len(p) < 3:
        return p

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    lower, upper = [], []
    for q in p:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    for q in reversed(p):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    return lower[:-1] + upper[:-1]


def _angle(element, motion, t):
    a = element["angle"]
    return float(a) if not isinstance(a, str) else float(np.interp(t, motion.time,
                                                                   motion.columns[a]))


def _cover(element, pts, angle):
    if element["type"] == "block":
        return block_corners(pts[0], element["width"], element["height"], angle)
    if element["type"] == "circle":
        r = element["radius"]
        return [(pts[0][0] + r * math.cos(k * math.pi / 6), pts[0][1] + r * math.sin(k * math.pi / 6))
                for k in range(12)]
    return pts


def _line_width_points(ax, width):
    """A width in data units as a matplotlib line width in points."""
    fig = ax.figure
    x0, x1 = ax.get_xlim()
    px_per_unit = ax.get_window_extent().width / (x1 - x0)
    return max(0.5, width * px_per_unit * 72.0 / fig.dpi)


def _draw_elements(ax, visual, pos, angle_of, colour, size, *, ghost=False, trace=None):
    from matplotlib.patches import Circle, Polygon
    thin = 1.2 if not ghost else 0.8
    style = dict(color=colour, linestyle="--" if ghost else "-", alpha=0.5 if ghost else 1.0)
    for e in visual.elements:
        names = visual.element_points(e)
        pts = [pos(n) for n in names]
        if any(p is None for p in pts):
            continue
        kind = e["type"]
        if kind == "rod":
            xs, ys = zip(*pts)
            ax.plot(xs, ys, lw=_line_width_points(ax, e.get("width", 0.01 * size)),
                    solid_capstyle="round", **{**style, "alpha": 0.4 if ghost else 0.85})
        elif kind == "circle":
            ax.add_patch(Circle(pts[0], e["radius"], fill=not ghost, facecolor="white",
                                edgecolor=colour, lw=thin, linestyle=style["linestyle"]))
        elif kind in ("block", "polygon"):
            corners = (block_corners(pts[0], e["width"], e["height"], angle_of(e))
                       if kind == "block" else pts)
            ax.add_patch(Polygon(corners, closed=True, facecolor=colour,
                                 alpha=0.05 if ghost else 0.25, edgecolor="none"))
            ax.add_patch(Polygon(corners, closed=True, fill=False, edgecolor=colour, lw=thin,
                                 linestyle=style["linestyle"]))
        elif kind in ("spring", "damper", "ground"):
            line_style = {**style, "color": GROUND_COLOUR} if kind == "ground" else style
            lines = ([zigzag(pts[0], pts[1], 6, 0.015 * size)] if kind == "spring" else
                     damper_shape(pts[0], pts[1], 0.012 * size) if kind == "damper" else
                     ground_lines(pts, size))
            for line in lines:
                xs, ys = zip(*line)
                ax.plot(xs, ys, lw=thin, **line_style)
        elif kind == "path" and trace is not None:
            xs, ys = trace(e["point"])
            ax.plot(xs, ys, lw=0.6, color=colour, alpha=0.6)


def draw_frame(ax, scene, t):
    """Draw the scene at time t into a matplotlib axes (cleared first).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes; its limits become the scene's view, with equal scales.
    scene : codesign.optimizer.animate.Scene
        The scene.
    t : float
        The time, clipped to each design's output times.

    Returns
    -------
    dict
        {(design label, point): (x, y)} where each shown design's point marker is drawn.
    """
    from matplotlib.patches import Polygon
    visual = scene.visual
    ax.clear()
    x0, y0, x1, y1 = scene.bounds()
    size = max(x1 - x0, y1 - y0)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(f"x [{visual.units}]")
    ax.set_ylabel(f"y [{visual.units}]")
    ax.set_title(f"{scene.title}   t = {t:.3f} s", fontsize=10)
    if scene.ghost:
        first = scene.designs[0]
        _draw_elements(ax, visual, lambda p: scene.ghost.get(p), lambda e: _angle(e, first, 0.0),
                       "#999999", size, ghost=True)
    if scene.envelope:
        labels = [d.label for d in scene.designs]
        colour = (PALETTE[labels.index(scene.envelope_design) % len(PALETTE)]
                  if scene.envelope_design in labels else "#555555")
        for e in visual.elements:
            if e["type"] in ("path", "ground"):
                continue
            pts = []
            for m in scene.envelope:
                at = [m.at(visual, n, t) for n in visual.element_points(e)]
                pts += _cover(e, at, _angle(e, m, t) if e["type"] == "block" else 0.0)
            h = convex_hull(pts)
            if len(h) >= 3:
                ax.add_patch(Polygon(h, closed=True, facecolor=colour, alpha=0.18,
                                     edgecolor="none"))
    shown = {}
    for k, m in enumerate(scene.designs):
        if m.label in scene.hidden:
            continue
        colour = PALETTE[k % len(PALETTE)]
        pos = {p: m.at(visual, p, t) for p in visual.points}
        i = int(np.searchsorted(m.time, t, side="right"))

        def trace(p, m=m, i=i, pos=pos):
            x, y = m.xy(visual, p)
            return list(x[:i]) + [pos[p][0]], list(y[:i]) + [pos[p][1]]
        _draw_elements(ax, visual, pos.get, lambda e, m=m: _angle(e, m, t), colour, size,
                       trace=trace)
        xs, ys = zip(*pos.values())
        ax.plot(xs, ys, "o", ms=3, color=colour, label=m.label, gid=f"points:{m.label}")
        for p, xy in pos.items():
            shown[(m.label, p)] = xy
    if shown:
        ax.legend(fontsize=7, loc="upper right")
    return shown


def write_video(scene, path, *, fps=25, progress=None):
    """Render a scene as a GIF (Pillow) or an MP4 (ffmpeg) through matplotlib's writers.

    Parameters
    ----------
    scene : codesign.optimizer.animate.Scene
        The scene.
    path : pathlib.Path
        The file, ``.gif`` or ``.mp4``.
    fps : int, optional
        Frames per second of real time (default 25).
    progress : callable, optional
        ``progress(line)`` gets a line every 10 % of a render longer than 2 s
        (default: printed to stderr).

    Returns
    -------
    pathlib.Path
        `path`.

    Raises
    ------
    AnimationError
        If fps is not positive, or the writer the suffix needs is not installed.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation
    if not (isinstance(fps, (int, float)) and fps > 0):
        raise AnimationError(f"--fps {fps!r}: must be a positive number")
    gif = path.suffix.lower() == ".gif"
    writer_name = "pillow" if gif else "ffmpeg"
    if not animation.writers.is_available(writer_name):
        raise AnimationError(f"--output {path}: matplotlib's {writer_name} writer is not "
                             f"available ({'install Pillow' if gif else 'install ffmpeg'}; "
                             f"or write {'an .mp4' if gif else 'a .gif'} or .html)")
    if progress is None:
        def progress(line):
            print(line, file=sys.stderr, flush=True)
    duration = scene.duration()
    n = max(2, int(math.ceil(duration * fps)) + 1)
    times = np.linspace(0.0, duration, n)
    fig, ax = plt.subplots(figsize=(8, 6), dpi=100)
    t0 = _time.perf_counter()
    state = {"decile": 0}

    def update(k):
        draw_frame(ax, scene, float(times[k]))
        return []

    def report(done, total):
        elapsed = _time.perf_counter() - t0
        decile = (10 * (done + 1)) // total
        if elapsed >= PROGRESS_AFTER_S and decile > state["decile"]:
            state["decile"] = decile
            progress(f"rendering {path.name}: frame {done + 1}/{total}, {elapsed:.0f} s")
    anim = animation.FuncAnimation(fig, update, frames=n, blit=False)
    writer = (animation.PillowWriter(fps=fps) if gif
              else animation.FFMpegWriter(fps=fps, bitrate=1800))
    try:
        anim.save(str(path), writer=writer, progress_callback=report)
    finally:
        plt.close(fig)
    return path
