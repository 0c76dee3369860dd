"""Animations of a mechanism: its visual description and its designs' trajectories.

    visual = read_visual("double_slider_lagrange_pd.fmu")       # None for a foreign FMU
    scene = scene_from_fmu("double_slider_lagrange_pd.fmu", [{"L": 1.0}, {"L": 1.5}])
    write_animation(scene, "motion.html")                       # or .gif, .mp4

An FMU of this generator with geometry carries ``resources/visual.json``
(format "codesign-visual", version 1, named by a ``<Visual>`` element of its
vendor annotation; docs/fmu.md): named points, each two output variables,
and the elements drawn between them.  A `Scene` is that description with the
trajectories of one or more designs (`DesignMotion`), the corners of a T-opt
box (its tolerance envelope) and the declared initial pose where it differs
from the assembled one.  The page itself is built by `animate_html`, the
GIF and MP4 files by `animate_frames`.
"""
from __future__ import annotations

import csv
import json
import math
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import OptimizerError

__all__ = ["AnimationError", "VisualDescription", "DesignMotion", "Scene", "read_visual",
           "parse_design", "scene_from_fmu", "scene_from_results", "motion_from_columns",
           "declared_ghost", "write_animation", "visual_json", "VISUAL_FORMAT", "VISUAL_VERSION",
           "ANNOTATION_TOOL", "ELEMENT_TYPES"]

VISUAL_FORMAT = "codesign-visual"
VISUAL_VERSION = 1
ANNOTATION_TOOL = "codesign-fmi"      # the <Tool name=...> of the vendor annotation
# element type -> (the key naming its points, the smallest and largest number of them)
ELEMENT_TYPES = {"ground": ("points", 2, None), "rod": ("points", 2, 2),
                 "block": ("center", 1, 1), "circle": ("center", 1, 1),
                 "polygon": ("points", 3, None), "spring": ("points", 2, 2),
                 "damper": ("points", 2, 2), "path": ("point", 1, 1)}
# a declared point this far from its assembled position, relative to the view's size, is drawn
# as a ghost (half a pixel of a 1000-pixel view)
GHOST_THRESHOLD = 5e-4


class AnimationError(OptimizerError, ValueError):
    """A visual description, a design or a results folder that cannot be animated.

    The message is one line naming the file, key or value and what is allowed.
    """


def _number(value, where):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise AnimationError(f"{where}: {value!r} is not a finite number")
    return float(value)


@dataclass(frozen=True)
class VisualDescription:
    """A mechanism's drawing: named points (output variables) and the elements between them.

    Parameters
    ----------
    model : str
        The model's name.
    units : str
        The unit of every coordinate and size ("m").
    points : dict
        {point: (x variable, y variable)}; a coordinate may also be a number (a fixed point).
    elements : list of dict
        The elements as the format writes them (``type`` and its keys).
    declared : dict
        {point: (x, y)} in the declared initial pose at the nominal parameters (may be empty).
    extent : tuple or None
        (xmin, ymin, xmax, ymax), a suggested view.
    source : str
        Where it was read (for messages).
    """

    model: str
    units: str
    points: dict
    elements: list
    declared: dict = field(default_factory=dict)
    extent: tuple | None = None
    source: str = "visual.json"

    @classmethod
    def parse(cls, data, source="visual.json"):
        """Check a decoded visual.json and build the description.

        Parameters
        ----------
        data : dict
            The decoded JSON.
        source : str, optional
            Its file, named in the messages.

        Returns
        -------
        VisualDescription

        Raises
        ------
        AnimationError
            Naming the key and what is allowed, for anything the format does not allow.

        Examples
        --------
        >>> v = VisualDescription.parse({"format": "codesign-visual", "version": 1,
        ...     "model": "m", "units": "m", "points": {"A": {"x": "visual.A.x", "y": 0.0}},
        ...     "elements": [{"type": "circle", "center": "A", "radius": 0.01}]})
        >>> v.variables()
        ['visual.A.x']
        """
        if not isinstance(data, dict):
            raise AnimationError(f"{source}: holds {type(data).__name__}, not a JSON object")
        if data.get("format") != VISUAL_FORMAT:
            raise AnimationError(f"{source}: format is {data.get('format')!r}, expected "
                                 f"{VISUAL_FORMAT!r}")
        if data.get("version") != VISUAL_VERSION:
            raise AnimationError(f"{source}: version {data.get('version')!r} is not supported "
                                 f"(this player reads version {VISUAL_VERSION})")
        raw_points = data.get("points")
        if not isinstance(raw_points, dict) or not raw_points:
            raise AnimationError(f"{source}: 'points' must be a non-empty object "
                                 f"{{name: {{\"x\": output, \"y\": output}}}}")
        points = {}
        for name, xy in raw_points.items():
            if not isinstance(xy, dict) or set(xy) != {"x", "y"}:
                raise AnimationError(f"{source}: points.{name} must be {{\"x\": ..., \"y\": ...}}, "
                                     f"got {xy!r}")
            coords = []
            for axis in ("x", "y"):
                v = xy[axis]
                if isinstance(v, str) and v:
                    coords.append(v)
                else:
                    coords.append(_number(v, f"{source}: points.{name}.{axis} (an output name "
                                             f"or a number)"))
            points[name] = tuple(coords)
        elements = data.get("elements")
        if not isinstance(elements, list):
            raise AnimationError(f"{source}: 'elements' must be a list, got {elements!r}")
        checked = [cls._check_element(e, k, points, source) for k, e in enumerate(elements)]
        declared = {}
        for name, xy in (data.get("declared") or {}).items():
            if name not in points:
                raise AnimationError(f"{source}: declared.{name}: no such point (points: "
                                     f"{', '.join(points)})")
            if not isinstance(xy, (list, tuple)) or len(xy) != 2:
                raise AnimationError(f"{source}: declared.{name} must be [x, y], got {xy!r}")
            declared[name] = tuple(_number(v, f"{source}: declared.{name}") for v in xy)
        extent = data.get("extent")
        if extent is not None:
            if not isinstance(extent, (list, tuple)) or len(extent) != 4:
                raise AnimationError(f"{source}: extent must be [xmin, ymin, xmax, ymax], "
                                     f"got {extent!r}")
            extent = tuple(_number(v, f"{source}: extent") for v in extent)
            if not (extent[2] > extent[0] and extent[3] > extent[1]):
                raise AnimationError(f"{source}: extent {list(extent)} is empty (xmax > xmin "
                                     f"and ymax > ymin needed)")
        return cls(model=str(data.get("model", "")), units=str(data.get("units", "m")),
                   points=points, elements=checked, declared=declared, extent=extent,
                   source=source)

    @staticmethod
    def _check_element(element, k, points, source):
        where = f"{source}: elements[{k}]"
        if not isinstance(element, dict):
            raise AnimationError(f"{where} must be an object, got {element!r}")
        kind = element.get("type")
        if kind not in ELEMENT_TYPES:
            raise AnimationError(f"{where}: type {kind!r} is not one of "
                                 f"{', '.join(ELEMENT_TYPES)}")
        key, least, most = ELEMENT_TYPES[kind]
        named = element.get(key)
        names = [named] if key in ("center", "point") else named
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise AnimationError(f"{where} ({kind}): '{key}' must name "
                                 f"{'a point' if key != 'points' else 'points'}, got {named!r}")
        if len(names) < least or (most is not None and len(names) > most):
            count = str(least) if least == most else f"at least {least}"
            raise AnimationError(f"{where} ({kind}): '{key}' names {len(names)} point(s), "
                                 f"{count} allowed")
        for n in names:
            if n not in points:
                raise AnimationError(f"{where} ({kind}): point {n!r} is not in 'points' "
                                     f"({', '.join(points)})")
        out = dict(element)
        for size in ("width", "height", "radius"):
            if size in element:
                out[size] = _number(element[size], f"{where} ({kind}): {size}")
                if out[size] <= 0:
                    raise AnimationError(f"{where} ({kind}): {size} {out[size]:g} must be "
                                         f"positive (metres)")
        if kind == "block":
            for size in ("width", "height"):
                if size not in out:
                    raise AnimationError(f"{where} (block): needs '{size}' (metres)")
            angle = element.get("angle", 0.0)
            out["angle"] = angle if isinstance(angle, str) and angle else _number(
                angle, f"{where} (block): angle (an output name or a number in rad)")
        if kind == "circle" and "radius" not in out:
            raise AnimationError(f"{where} (circle): needs 'radius' (metres)")
        return out

    def element_points(self, element):
        """The points an element is drawn through, in order.

        Parameters
        ----------
        element : dict
            One of `elements`.

        Returns
        -------
        list of str
        """
        key = ELEMENT_TYPES[element["type"]][0]
        return [element[key]] if key in ("center", "point") else list(element[key])

    def variables(self):
        """The output variables a frame needs: the points' coordinates, the blocks' angles.

        Returns
        -------
        list of str
            In order of first use, without repeats.
        """
        names = [c for xy in self.points.values() for c in xy if isinstance(c, str)]
        names += [e["angle"] for e in self.elements
                  if e["type"] == "block" and isinstance(e["angle"], str)]
        return list(dict.fromkeys(names))


def visual_json(visual):
    """A visual description as the format writes it (the inverse of `VisualDescription.parse`).

    Parameters
    ----------
    visual : VisualDescription
        The description.

    Returns
    -------
    dict
        The JSON object.
    """
    data = {"format": VISUAL_FORMAT, "version": VISUAL_VERSION, "model": visual.model,
            "units": visual.units,
            "points": {p: {"x": x, "y": y} for p, (x, y) in visual.points.items()},
            "elements": [dict(e) for e in visual.elements],
            "declared": {p: list(xy) for p, xy in visual.declared.items()}}
    if visual.extent is not None:
        data["extent"] = list(visual.extent)
    return data


def _visual_file_name(xml_text, where):
    """The resources/ file a modelDescription.xml names as its visual description, or None."""
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as exc:
        raise AnimationError(f"{where}: modelDescription.xml is not valid XML ({exc})") from None
    for node in root.findall(f"VendorAnnotations/Tool[@name='{ANNOTATION_TOOL}']"):
        visual = node.find("Visual")
        if visual is None:
            visual = node.find("*/Visual")
        if visual is not None:
            if visual.get("format", VISUAL_FORMAT) != VISUAL_FORMAT:
                raise AnimationError(f"{where}: its <Visual> annotation has format "
                                     f"{visual.get('format')!r}, expected {VISUAL_FORMAT!r}")
            name = visual.get("file")
            if not name:
                raise AnimationError(f"{where}: its <Visual> annotation names no file")
            return name
    return None


def read_visual(fmu):
    """The visual description an FMU carries, or None if it has none.

    Parameters
    ----------
    fmu : str or pathlib.Path
        An .fmu file, or the folder it was extracted to.

    Returns
    -------
    VisualDescription or None
        None when modelDescription.xml has no ``<Visual>`` annotation (an FMU of another
        tool, or generated with ``--no-visual``).

    Raises
    ------
    AnimationError
        If the annotation names a file the FMU does not have, or the file is not a valid
        description.
    """
    fmu = Path(fmu)
    where = fmu.name
    try:
        if fmu.is_dir():
            xml = (fmu / "modelDescription.xml").read_text(encoding="utf-8")
            read = lambda name: (fmu / "resources" / name).read_bytes()  # noqa: E731
        else:
            with zipfile.ZipFile(fmu) as z:
                xml = z.read("modelDescription.xml").decode("utf-8")
                files = {n: z.read(n) for n in z.namelist() if n.startswith("resources/")}
            read = lambda name: files[f"resources/{name}"]  # noqa: E731
    except (OSError, KeyError, zipfile.BadZipFile) as exc:
        raise AnimationError(f"{where}: cannot read its modelDescription.xml "
                             f"({exc.strerror if isinstance(exc, OSError) else exc})") from None
    name = _visual_file_name(xml, where)
    if name is None:
        return None
    try:
        data = json.loads(read(name).decode("utf-8"))
    except (OSError, KeyError):
        raise AnimationError(f"{where}: its <Visual> annotation names resources/{name}, "
                             f"which the FMU does not have") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise AnimationError(f"{where}: resources/{name} is not valid JSON ({exc})") from None
    return VisualDescription.parse(data, f"{where}: resources/{name}")


def parse_design(text, what="--design"):
    """A design written ``NAME=VALUE,NAME=VALUE``.

    Parameters
    ----------
    text : str
        The assignments.
    what : str, optional
        The option, named in messages.

    Returns
    -------
    dict
        {name: value}.

    Raises
    ------
    AnimationError
        For an empty set, an item without ``=`` or a value that is not a number.

    Examples
    --------
    >>> parse_design("L=1.2, Kp=300")
    {'L': 1.2, 'Kp': 300.0}
    """
    items = [s.strip() for s in text.split(",") if s.strip()]
    if not items:
        raise AnimationError(f"{what} {text!r}: an empty parameter set; give "
                             f"NAME=VALUE[,NAME=VALUE...]")
    design = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise AnimationError(f"{what} {text!r}: {item!r} is not NAME=VALUE")
        try:
            design[name.strip()] = float(value)
        except ValueError:
            raise AnimationError(f"{what} {text!r}: {value.strip()!r} (for {name.strip()}) "
                                 f"is not a number") from None
    return design


@dataclass
class DesignMotion:
    """One design's motion: its label, parameter values and the columns a frame needs.

    Parameters
    ----------
    label : str
        The legend's label (a stage's title, or the design's assignments).
    design : dict
        {parameter: value}.
    time : numpy.ndarray
        The output times.
    columns : dict
        {output variable: numpy.ndarray} for every name of `VisualDescription.variables`.
    """

    label: str
    design: dict
    time: np.ndarray
    columns: dict

    def xy(self, visual, point):
        """A point's coordinates at every output time.

        Parameters
        ----------
        visual : VisualDescription
            The drawing.
        point : str
            The point's name.

        Returns
        -------
        tuple of numpy.ndarray
            (x, y).
        """
        out = []
        for c in visual.points[point]:
            out.append(self.columns[c] if isinstance(c, str) else np.full(len(self.time), c))
        return tuple(out)

    def at(self, visual, point, t):
        """A point's position at time t, linearly interpolated between output times.

        Parameters
        ----------
        visual : VisualDescription
            The drawing.
        point : str
            The point's name.
        t : float
            The time, clipped to the output times.

        Returns
        -------
        tuple of float
        """
        x, y = self.xy(visual, point)
        return float(np.interp(t, self.time, x)), float(np.interp(t, self.time, y))


def motion_from_columns(visual, label, design, time, columns, source):
    """A `DesignMotion` from recorded columns, checking the visual variables are there.

    Parameters
    ----------
    visual : VisualDescription
        The drawing.
    label : str
        The design's label.
    design : dict
        Its parameter values.
    time : array_like
        The output times.
    columns : mapping
        {variable: values}; extra columns are ignored.
    source : str
        Where the columns come from (for the message).

    Returns
    -------
    DesignMotion

    Raises
    ------
    AnimationError
        Naming the first missing variable.
    """
    missing = [n for n in visual.variables() if n not in columns]
    if missing:
        raise AnimationError(f"{source} has no column {missing[0]!r} (and {len(missing) - 1} "
                             f"more) of the visual description {visual.source}: recorded "
                             f"without the visual outputs, or from another FMU")
    return DesignMotion(label, dict(design), np.asarray(time, float),
                        {n: np.asarray(columns[n], float) for n in visual.variables()})


def declared_ghost(visual, assembled, view_size):
    """The declared initial pose, if it differs visibly from the assembled one.

    Parameters
    ----------
    visual : VisualDescription
        The drawing, with its ``declared`` pose (nominal parameters).
    assembled : DesignMotion or None
        The motion of the nominal design (its first time is the assembled pose).
    view_size : float
        The view's larger side, in metres.

    Returns
    -------
    dict or None
        {point: (x, y)} of the declared pose, or None when it has none, there is no
        nominal motion to compare with, or every point is within `GHOST_THRESHOLD` x
        `view_size` of where assembly put it.
    """
    if not visual.declared or assembled is None:
        return None
    worst = 0.0
    for name, (x, y) in visual.declared.items():
        ax, ay = assembled.at(visual, name, float(assembled.time[0]))
        worst = max(worst, math.hypot(ax - x, ay - y))
    return dict(visual.declared) if worst > GHOST_THRESHOLD * view_size else None


@dataclass
class Scene:
    """What an animation shows: a drawing and the motions of its designs.

    Parameters
    ----------
    visual : VisualDescription
        The drawing.
    designs : list of DesignMotion
        The designs, overlaid in distinct colours (the first is the reference).
    title : str
        The page's title.
    envelope : list of DesignMotion, optional
        The extreme sampled designs of a T-opt box; their per-frame hull is the
        tolerance envelope.
    envelope_label : str, optional
        The envelope's legend label.
    envelope_design : str or None, optional
        The label of the design the box is around (the envelope takes its colour).
    ghost : dict or None, optional
        {point: (x, y)}: the declared initial pose, drawn where it differs from the
        assembled one (`declared_ghost`).
    hidden : list of str, optional
        Labels of designs not shown at first (the Pareto points of a study page).
    notes : list of str, optional
        Lines shown under the player.
    """

    visual: VisualDescription
    designs: list
    title: str = "motion"
    envelope: list = field(default_factory=list)
    envelope_label: str = "tolerance envelope"
    envelope_design: str | None = None
    ghost: dict | None = None
    hidden: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def duration(self):
        """The longest design's end time.

        Returns
        -------
        float
        """
        return max(float(d.time[-1]) for d in self.designs + self.envelope)

    def bounds(self):
        """The box holding every drawn point and every element's size.

        The description's suggested extent is for the nominal design; the designs shown
        may be smaller or larger, so the view follows their points.

        Returns
        -------
        tuple of float
            (xmin, ymin, xmax, ymax), with a margin of 5 % on each side.
        """
        xs, ys = [], []
        for d in self.designs + self.envelope:
            for p in self.visual.points:
                x, y = d.xy(self.visual, p)
                xs += [float(np.min(x)), float(np.max(x))]
                ys += [float(np.min(y)), float(np.max(y))]
        for x, y in (self.ghost or {}).values():
            xs.append(x)
            ys.append(y)
        pad = max((max(e.get(k, 0.0) for k in ("width", "height", "radius"))
                   for e in self.visual.elements if e["type"] != "rod"), default=0.0)
        x0, x1, y0, y1 = min(xs) - pad, max(xs) + pad, min(ys) - pad, max(ys) + pad
        size = max(x1 - x0, y1 - y0, 1e-9)
        margin = 0.05 * size
        return x0 - margin, y0 - margin, x1 + margin, y1 + margin


def _design_label(design, fixed):
    shown = {k: v for k, v in design.items() if k not in fixed or fixed[k] != v}
    return ", ".join(f"{k}={v:g}" for k, v in shown.items()) or "nominal"


def scene_from_fmu(fmu, designs=(), *, common=None, labels=None, stop_time=None,
                   output_interval=None, relative_tolerance=None, path="auto"):
    """Simulate an FMU at one or more designs and build the scene of their motion.

    Parameters
    ----------
    fmu : str or pathlib.Path
        An .fmu with a visual description.
    designs : sequence of dict, optional
        One parameter set per design (default: one design at the FMU's start values).
    common : dict, optional
        Values applied to every design (``--set``), overridden by a design's own.
    labels : sequence of str, optional
        The designs' legend labels (default: their assignments).
    stop_time : float, optional
        The end time (default: the FMU's).
    output_interval : float, optional
        The interval of the frames' data (default: the end time / 400).
    relative_tolerance : float, optional
        The simulations' tolerance (default: the FMU's).
    path : str, optional
        How to simulate (`codesign.optimizer.runner.FMURunner`).

    Returns
    -------
    Scene

    Raises
    ------
    AnimationError
        If the FMU has no visual description, or a design names a variable that is
        not one of the FMU's parameters.
    codesign.optimizer.runner.SimulationError
        If a design does not simulate.
    """
    from .runner import FMURunner
    fmu = Path(fmu)
    visual = read_visual(fmu)
    if visual is None:
        raise AnimationError(f"{fmu.name} has no visual description (no <Visual> annotation "
                             f"in its modelDescription.xml: an FMU of another tool, or generated "
                             f"with --no-visual): nothing to animate; codesign simulate still "
                             f"plots its signals against time")
    common = dict(common or {})
    designs = [dict(d) for d in designs] or [{}]
    with FMURunner(fmu, path=path) as runner:
        parameters = {v.name for v in runner.model_description.modelVariables
                      if v.causality == "parameter"}
        for d in [common] + designs:
            unknown = [n for n in d if n not in parameters]
            if unknown:
                raise AnimationError(f"--design/--set: {unknown[0]!r} is not a parameter of "
                                     f"{fmu.name} (its parameters: "
                                     f"{', '.join(sorted(parameters))})")
        missing = runner.missing(visual.variables())
        if missing:
            raise AnimationError(f"{visual.source} names output(s) {', '.join(missing)} "
                                 f"that {fmu.name} does not have")
        start = {n: float(v.start) for n, v in runner.variables.items()
                 if v.causality == "parameter" and v.type == "Real" and v.start is not None}
        stop = stop_time
        interval = output_interval
        motions = []
        nominal_motion = None
        for k, d in enumerate(designs):
            values = {**common, **d}
            end = stop if stop is not None else runner.stop_time_for(values)
            res = runner.simulate(values, visual.variables(), stop_time=end,
                                  output_interval=interval or end / 400,
                                  relative_tolerance=relative_tolerance)
            label = labels[k] if labels else _design_label(values, start)
            full = {**start, **values}
            motion = motion_from_columns(visual, label, full, res["time"],
                                         {n: res[n] for n in res.dtype.names}, fmu.name)
            motions.append(motion)
            if all(full.get(n) == v for n, v in start.items()):
                nominal_motion = motion
        if visual.declared and nominal_motion is None:
            # the declared pose is at the nominal parameters: compare with their assembly
            res = runner.simulate({}, visual.variables(), stop_time=runner.stop_time_for({}),
                                  relative_tolerance=relative_tolerance)
            nominal_motion = motion_from_columns(visual, "nominal", start, res["time"],
                                                 {n: res[n] for n in res.dtype.names}, fmu.name)
    scene = Scene(visual, motions, title=f"{fmu.stem}: motion")
    x0, y0, x1, y1 = scene.bounds()
    scene.ghost = declared_ghost(visual, nominal_motion, max(x1 - x0, y1 - y0))
    return scene


def _read_csv_columns(path):
    """{column: values} of a CSV file written by the study (a header line, numbers)."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        raise AnimationError(f"{path}: no data rows")
    header = rows[0]
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]], float)
    except ValueError as exc:
        raise AnimationError(f"{path}: not a table of numbers ({exc})") from None
    return {h: data[:, k] for k, h in enumerate(header)}


DESIGN_STAGE_TYPES = ("popt", "vopt", "sopt", "topt")


def _results_visual(folder, results):
    """The visual description of a study folder: its visual.json, else its FMU's."""
    own = folder / "visual.json"
    if own.is_file():
        try:
            data = json.loads(own.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise AnimationError(f"{own}: not a readable JSON file ({exc})") from None
        return VisualDescription.parse(data, str(own))
    meta = next(iter(results.values()))["study"]
    candidates = [Path(meta.get("fmu", ""))] + sorted((folder / "fmu").glob("*.fmu"))
    for fmu in candidates:
        if fmu.is_file():
            visual = read_visual(fmu)
            if visual is None:
                raise AnimationError(f"{folder}: its FMU {fmu.name} has no visual description "
                                     f"(an FMU of another tool, or generated with --no-visual):"
                                     f" nothing to animate; the study's figures show its signals")
            return visual
    raise AnimationError(f"{folder}: no visual.json and its FMU {meta.get('fmu')} is gone")


def scene_from_results(folder, stages=None):
    """The scene of a study's results folder: its design stages' motions, P-opt to T-opt.

    Reads results.json, the visual description (the folder's visual.json, else its FMU's)
    and ``trajectories_<stage>.csv``; a T-opt stage's corner columns give the tolerance
    envelope.

    Parameters
    ----------
    folder : str or pathlib.Path
        The study's output folder.
    stages : sequence of str, optional
        The stages to show (default: every design stage, in the study's order).

    Returns
    -------
    Scene

    Raises
    ------
    AnimationError
        If the folder has no results.json, it is not a study's, a stage is unknown or
        not a design stage, or its CSV is missing or lacks the visual columns (one line
        naming it).
    """
    folder = Path(folder)
    path = folder / "results.json"
    if not path.is_file():
        raise AnimationError(f"{folder}: no results.json (not a study's output folder)")
    try:
        results = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise AnimationError(f"{path}: not a readable JSON file ({exc})") from None
    if (not isinstance(results, dict) or not results
            or not all(isinstance(e, dict) and isinstance(e.get("study"), dict)
                       for e in results.values())):
        raise AnimationError(f"{path}: not a study's results (every entry needs its `study` "
                             f"table; written by another version of codesign?)")
    shown = [n for n, e in results.items() if _entry_kind(e) in
             DESIGN_STAGE_TYPES and isinstance(e.get("design"), dict)]
    if stages:
        for name in stages:
            if name not in results:
                raise AnimationError(f"--design {name!r}: no such stage in {path} (its design "
                                     f"stages: {', '.join(shown) or 'none'})")
            if name not in shown:
                raise AnimationError(f"--design {name!r}: stage of {path} with no single "
                                     f"design to show (design stages: {', '.join(shown)})")
        shown = list(stages)
    if not shown:
        raise AnimationError(f"{path}: no design stage (popt, vopt, sopt, topt) to animate")
    visual = _results_visual(folder, results)
    motions, envelope, topt_label = [], [], None
    for name in shown:
        entry = results[name]
        csv_path = folder / f"trajectories_{name}.csv"
        if not csv_path.is_file():
            raise AnimationError(f"{folder}: no trajectories_{name}.csv for stage {name!r} "
                                 f"(the study ended before writing it?)")
        cols = _read_csv_columns(csv_path)
        label = name
        motions.append(motion_from_columns(visual, label, entry["design"], cols["time"], cols,
                                           csv_path.name))
        corners = _corner_columns(cols, visual)
        if corners:
            topt_label = label
            for tag, corner in corners.items():
                envelope.append(motion_from_columns(visual, f"{label} corner {tag}", {},
                                                    cols["time"], corner, csv_path.name))
    meta = next(iter(results.values()))["study"]
    scene = Scene(visual, motions, title=f"{meta.get('title') or meta.get('name')}: motion",
                  envelope=envelope)
    if topt_label:
        scene.envelope_label = f"{topt_label} tolerance envelope (box corners)"
        scene.envelope_design = topt_label
    return scene


def _entry_kind(entry):
    """A results entry's stage type, from its fields (an entry does not name its type)."""
    if "tolerances" in entry:
        return "topt"
    if "points" in entry:
        return "pareto" if "front" in entry else "sampling"
    return "popt"


def _corner_columns(cols, visual):
    """{corner tag: {variable: values}} of a topt CSV's corner columns ("name[tag]")."""
    corners = {}
    for header, values in cols.items():
        if header.endswith("]") and "[" in header:
            name, _, tag = header[:-1].partition("[")
            corners.setdefault(tag, {})[name] = values
    needed = visual.variables()
    return {tag: c for tag, c in corners.items() if all(n in c for n in needed)}


def write_animation(scene, output, *, fps=25, progress=None):
    """Write a scene as a self-contained HTML page, a GIF or an MP4, by the file's suffix.

    Parameters
    ----------
    scene : Scene
        The scene.
    output : str or pathlib.Path
        The file: ``.html``, ``.gif`` (Pillow) or ``.mp4`` (ffmpeg).
    fps : int, optional
        Frames per second of a GIF or MP4 (default 25).
    progress : callable, optional
        ``progress(line)`` for a GIF or MP4's progress lines.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    AnimationError
        For another suffix, or a video writer that is not installed.
    """
    output = Path(output)
    suffix = output.suffix.lower()
    if suffix not in (".html", ".htm", ".gif", ".mp4"):
        raise AnimationError(f"--output {output}: the suffix {output.suffix or '(none)'!r} is "
                             f"not .html, .gif or .mp4")
    if output.parent and not output.parent.exists():
        output.parent.mkdir(parents=True, exist_ok=True)
    if suffix in (".html", ".htm"):
        from .animate_html import page_html
        output.write_text(page_html(scene), encoding="utf-8")
        return output
    from .animate_frames import write_video
    return write_video(scene, output, fps=fps, progress=progress)
