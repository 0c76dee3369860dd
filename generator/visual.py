"""The visual description of an FMU: what to draw, and from which outputs.

A generated FMU with geometry carries ``resources/visual.json``: named points,
each two FMU outputs ``visual.<point>.x`` and ``visual.<point>.y`` computed in
C, and elements drawn through them (rods, blocks, circles, polygons, springs,
dampers, the ground, traced paths).  Any FMI tool's result file then holds
everything needed to draw a frame.  The format is described in docs/fmu.md
("Visual description").

A `Drawing` collects what a model declares (``model.draw_rod(...)`` and the
other ``draw_*`` methods of `codesign.generator.model.Model`);
`multibody_drawing` makes one from a multibody model's bodies, joints and
springs with no user code; `describe` turns a model into a
`VisualDescription`: the expressions of the points (the outputs the FMU
computes), the JSON, and the declared pose's points as numbers.

Examples
--------
>>> import sympy as sp
>>> from codesign.generator import LagrangianModel
>>> m = LagrangianModel("pendulum")
>>> L = m.parameter("L", 1.0, unit="m", positive=True)
>>> th, dth = m.coordinate("th", initial=0.5)
>>> m.draw_point("pivot", (0, 0))
'pivot'
>>> m.draw_rod("rod", "pivot", (L * sp.sin(th), -L * sp.cos(th)), width=0.02)
>>> d = describe(m)
>>> sorted(d.points), [o.name for o in d.outputs()][:2]
(['pivot', 'rod_to'], ['visual.pivot.x', 'visual.pivot.y'])
>>> [round(v, 4) for v in d.declared["rod_to"]]
[0.4794, -0.8776]
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import sympy as sp

from .errors import ModelDefinitionError
from .names import check_name, check_text

__all__ = ["FORMAT", "VERSION", "FILE", "ELEMENT_TYPES", "Drawing", "VisualDescription",
           "describe", "multibody_drawing", "point_output_names", "is_visual_output"]

FORMAT = "codesign-visual"
VERSION = 1
FILE = "visual.json"           # in the FMU's resources/
ELEMENT_TYPES = ("ground", "rod", "block", "circle", "polygon", "spring", "damper", "path")
OUTPUT_PREFIX = "visual."

# default sizes, as fractions of the declared pose's largest dimension (its "span")
ROD_WIDTH = 0.015
PIN_RADIUS = 0.012
BLOCK_SIZE = (0.12, 0.07)
GROUND_HALF_WIDTH = 0.06       # the short ground segment under a lone fixed point
RAIL_HALF_LENGTH = 0.5         # a slider's rail, either side of its declared position
EXTENT_MARGIN = 0.15


def point_output_names(point):
    """The FMU outputs of a visual point.

    Parameters
    ----------
    point : str
        The point's name.

    Returns
    -------
    tuple of str
        ``("visual.<point>.x", "visual.<point>.y")``.
    """
    return f"{OUTPUT_PREFIX}{point}.x", f"{OUTPUT_PREFIX}{point}.y"


def is_visual_output(name):
    """Whether an FMU output is one of a visual description's (``visual.<point>.x``, ...).

    No declared name has a dot, so the prefix is the drawing's alone.

    Parameters
    ----------
    name : str
        The output's name.

    Returns
    -------
    bool
        True for ``visual.<point>.x``, ``visual.<point>.y`` and ``visual.<body>.angle``.

    Examples
    --------
    >>> is_visual_output("visual.slider1.x"), is_visual_output("x1")
    (True, False)
    """
    return name.startswith(OUTPUT_PREFIX)


def _size(value, what):
    """A size in m: None (the default, set from the declared pose) or a positive number."""
    if value is None:
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ModelDefinitionError(
            f"{what} {value!r} is not allowed: it must be a positive number of metres (a size "
            f"that depends on a parameter goes through points)") from None
    if not (math.isfinite(number) and number > 0):
        raise ModelDefinitionError(
            f"{what} {value!r} is not allowed: it must be a positive number of metres")
    return number


def _label(text, what):
    check_text(text, what)
    return text


class Drawing:
    """What to draw of a model: named points and the elements through them.

    The ``draw_*`` methods of `codesign.generator.model.Model` fill
    ``model.drawing``; `multibody_drawing` makes one from a multibody model.
    A point argument is the name of a point declared before (`point`) or an
    ``(x, y)`` pair of expressions of the coordinates, parameters and time,
    in m; a pair equal to a point declared before is that point, a new one
    gets a name made from the element's (``rod_from``, ``rod_to``, ...).

    Parameters
    ----------
    owner : str
        What the drawing belongs to, for messages (``model 'cart_pole'``).
    """

    def __init__(self, owner="the model"):
        self.owner = owner
        self.points: dict[str, tuple] = {}     # name -> (x, y), sympy expressions
        self.elements: list[dict] = []         # the JSON elements, sizes None = default
        self.angles: dict[str, sp.Expr] = {}   # block angle outputs: name -> expression

    def __bool__(self):
        return bool(self.elements)

    def point(self, name, position):
        """Declare a named point.

        Parameters
        ----------
        name : str
            Its name: a letter, then letters, digits or ``_``; its outputs are
            ``visual.<name>.x`` and ``visual.<name>.y``.
        position : 2-sequence of expressions
            (x, y), in m.

        Returns
        -------
        str
            `name`.

        Raises
        ------
        ModelDefinitionError
            If the name is not allowed, is declared twice with another
            position, or `position` is not a pair of expressions.
        """
        check_name(name, "visual point", reserved=False)
        xy = self._pair(position, f"visual point {name!r}")
        if name in self.points and self.points[name] != xy:
            raise ModelDefinitionError(
                f"visual point {name!r} of {self.owner} is declared twice, at {self.points[name]} "
                f"and at {xy}; give the second another name")
        self.points[name] = xy
        return name

    @staticmethod
    def _pair(position, what):
        if isinstance(position, str) or not hasattr(position, "__len__") or len(position) != 2:
            raise ModelDefinitionError(
                f"{what}: expected a point name or an (x, y) pair of expressions, got "
                f"{position!r}")
        try:
            return tuple(sp.sympify(v) for v in position)
        except (sp.SympifyError, TypeError) as exc:
            raise ModelDefinitionError(
                f"{what}: {position!r} is not a pair of SymPy expressions ({exc})") from None

    def _resolve(self, position, default_name, what):
        """The name of the point `position` is: a declared name, the point declared
        with the same expressions, or a new point named `default_name` (made unique)."""
        if isinstance(position, str):
            if position not in self.points:
                raise ModelDefinitionError(
                    f"{what}: visual point {position!r} is not declared (declared: "
                    f"{', '.join(self.points) or 'none'}); declare it with draw_point or "
                    f"pass an (x, y) pair")
            return position
        xy = self._pair(position, what)
        for name, other in self.points.items():
            if other == xy:
                return name
        name, k = default_name, 2
        while name in self.points:
            name, k = f"{default_name}{k}", k + 1
        return self.point(name, xy)

    def _slug(self, text):
        """A point name made from an element's name or label."""
        slug = "".join(c if c.isascii() and c.isalnum() else "_" for c in text).strip("_")
        return slug if slug[:1].isalpha() else f"p_{slug}" if slug else "p"

    def _count(self, kind):
        return 1 + sum(e["type"] == kind for e in self.elements)

    def rod(self, body, from_, to, width=None):
        """A rod (a bar of constant width) between two points (`Model.draw_rod`).

        Parameters
        ----------
        body : str
            The body's name.
        from_, to : str or 2-sequence
            Its end points: names, or (x, y) pairs.
        width : float, optional
            Its width, in m; None: the default.
        """
        body = _label(body, "draw_rod: body")
        slug = self._slug(body)
        a = self._resolve(from_, f"{slug}_from", f"draw_rod {body!r}: from_")
        b = self._resolve(to, f"{slug}_to", f"draw_rod {body!r}: to")
        self.elements.append({"type": "rod", "points": [a, b],
                              "width": _size(width, f"draw_rod {body!r}: width"), "body": body})

    def block(self, body, center, width=None, height=None, angle=0):
        """A rectangle centred on a point (`Model.draw_block`).

        Parameters
        ----------
        body : str
            The body's name.
        center : str or 2-sequence
            Its centre.
        width, height : float, optional
            Its size, in m; None: the default.
        angle : float or expression
            Its rotation, in rad; an expression becomes the output
            ``visual.<body>.angle``.
        """
        body = _label(body, "draw_block: body")
        c = self._resolve(center, self._slug(body), f"draw_block {body!r}: center")
        try:
            angle = sp.sympify(angle)
        except (sp.SympifyError, TypeError):
            raise ModelDefinitionError(
                f"draw_block {body!r}: angle {angle!r} is not a number or an expression") from None
        if angle.is_number:
            value = complex(angle)
            if not (math.isfinite(value.real) and value.imag == 0):
                raise ModelDefinitionError(
                    f"draw_block {body!r}: angle {angle} is not a finite real number of radians")
            angle = float(value.real)
        else:
            name = f"{OUTPUT_PREFIX}{self._slug(body)}.angle"
            k = 2
            while name in self.angles:
                name, k = f"{OUTPUT_PREFIX}{self._slug(body)}{k}.angle", k + 1
            self.angles[name] = angle
            angle = name
        self.elements.append({"type": "block", "center": c, "angle": angle,
                              "width": _size(width, f"draw_block {body!r}: width"),
                              "height": _size(height, f"draw_block {body!r}: height"),
                              "body": body})

    def circle(self, label, center, radius=None):
        """A circle, a pin or a point mass (`Model.draw_circle`).

        Parameters
        ----------
        label : str
            What it is.
        center : str or 2-sequence
            Its centre.
        radius : float, optional
            Its radius, in m; None: the default.
        """
        label = _label(label, "draw_circle: label")
        c = self._resolve(center, self._slug(label), f"draw_circle {label!r}: center")
        self.elements.append({"type": "circle", "center": c,
                              "radius": _size(radius, f"draw_circle {label!r}: radius"),
                              "label": label})

    def polygon(self, body, points):
        """A body's outline through three or more points (`Model.draw_polygon`).

        Parameters
        ----------
        body : str
            The body's name.
        points : list of str or 2-sequence
            Its corners, in order.
        """
        body = _label(body, "draw_polygon: body")
        if isinstance(points, str) or not hasattr(points, "__len__") or len(points) < 3:
            raise ModelDefinitionError(
                f"draw_polygon {body!r}: needs a list of three or more points, got {points!r}")
        slug = self._slug(body)
        names = [self._resolve(p, f"{slug}_{k}", f"draw_polygon {body!r}: point {k}")
                 for k, p in enumerate(points)]
        self.elements.append({"type": "polygon", "points": names, "body": body})

    def _two_point(self, kind, from_, to):
        k = self._count(kind)
        a = self._resolve(from_, f"{kind}{k}_from", f"draw_{kind} {k}: from_")
        b = self._resolve(to, f"{kind}{k}_to", f"draw_{kind} {k}: to")
        self.elements.append({"type": kind, "points": [a, b]})

    def spring(self, from_, to):
        """A spring between two points (`Model.draw_spring`).

        Parameters
        ----------
        from_, to : str or 2-sequence
            Its attachment points.
        """
        self._two_point("spring", from_, to)

    def damper(self, from_, to):
        """A damper between two points (`Model.draw_damper`).

        Parameters
        ----------
        from_, to : str or 2-sequence
            Its attachment points.
        """
        self._two_point("damper", from_, to)

    def ground(self, points):
        """The ground, a hatched line through fixed points (`Model.draw_ground`).

        Parameters
        ----------
        points : list of str or 2-sequence
            Two or more points, in order.
        """
        if isinstance(points, str) or not hasattr(points, "__len__") or len(points) < 2:
            raise ModelDefinitionError(
                f"draw_ground: needs a list of two or more points, got {points!r}")
        k = self._count("ground")
        names = [self._resolve(p, f"ground{k}_{i}", f"draw_ground {k}: point {i}")
                 for i, p in enumerate(points)]
        self.elements.append({"type": "ground", "points": names})

    def path(self, point, label):
        """Trace a point's path (`Model.draw_path`).

        Parameters
        ----------
        point : str or 2-sequence
            The point.
        label : str
            What it is.
        """
        label = _label(label, "draw_path: label")
        name = self._resolve(point, self._slug(label), f"draw_path {label!r}: point")
        self.elements.append({"type": "path", "point": name, "label": label})

    def extend(self, other):
        """Append another drawing's points and elements.

        A multibody model's own declarations follow its bodies' drawing; a
        point of the same name and position is one point.

        Parameters
        ----------
        other : Drawing
            The drawing appended.

        Raises
        ------
        ModelDefinitionError
            If a point of `other` has the name of another point here.
        """
        for name, xy in other.points.items():
            if name in self.points and self.points[name] != xy:
                raise ModelDefinitionError(
                    f"visual point {name!r} of {self.owner} is both a point of the bodies and "
                    f"a declared point at another position; rename the declared one")
            self.points[name] = xy
        clash = set(self.angles) & set(other.angles)
        if clash:
            raise ModelDefinitionError(
                f"block angle output(s) {', '.join(sorted(clash))} of {self.owner} are made twice; "
                f"give the declared block another body name")
        self.angles.update(other.angles)
        self.elements.extend(other.elements)


@dataclass
class VisualDescription:
    """A model's visual description: the points' expressions, the elements, the declared pose.

    Parameters
    ----------
    model_name : str
        The model's name.
    points : dict
        {point name: (x, y)}: expressions of the states, parameters and time,
        in m, the FMU's outputs ``visual.<point>.x/y``.
    angles : dict
        {output name: expression}: the block angles that move, in rad.
    elements : list of dict
        The elements, as the JSON has them (every size a number).
    declared : dict
        {point name: (x, y)}: each point at the start time in the declared
        initial pose, at the nominal parameters, in m.
    extent : list of float
        [xmin, ymin, xmax, ymax]: a view of the declared pose with a margin.
    """

    model_name: str
    points: dict
    angles: dict
    elements: list
    declared: dict
    extent: list = field(default_factory=list)

    def outputs(self):
        """The FMU outputs of the description, without sensitivities.

        Returns
        -------
        list of OutputVariable
            ``visual.<point>.x``, ``visual.<point>.y`` per point, then the
            block angles.
        """
        from .equations import OutputVariable   # equations imports model, which imports this
        out = []
        for name, (x, y) in self.points.items():
            for axis, expr, output in zip("xy", (x, y), point_output_names(name)):
                out.append(OutputVariable(output, expr, None, "m",
                                          f"{axis} of the visual point {name} (for drawing; see "
                                          f"resources/{FILE})", differentiate=False))
        for name, expr in self.angles.items():
            out.append(OutputVariable(name, expr, None, "rad",
                                      f"angle of the block {name[len(OUTPUT_PREFIX):-6]} (for "
                                      f"drawing)", differentiate=False))
        return out

    def as_dict(self):
        """The JSON document, as a dict.

        Returns
        -------
        dict
            ``format``, ``version``, ``model``, ``units``, ``points``,
            ``elements``, ``declared``, ``extent``.
        """
        return {
            "format": FORMAT, "version": VERSION, "model": self.model_name, "units": "m",
            "points": {name: dict(zip("xy", point_output_names(name))) for name in self.points},
            "elements": self.elements,
            "declared": {name: list(xy) for name, xy in self.declared.items()},
            "extent": self.extent,
        }

    def to_json(self):
        """The text of ``resources/visual.json`` (the same model gives the same text).

        Returns
        -------
        str
            The JSON document.
        """
        return json.dumps(self.as_dict(), indent=1) + "\n"


# ---- the multibody drawing ---------------------------------------------------------------
def _key(expr_pair):
    return tuple(sp.srepr(sp.sympify(v)) for v in expr_pair)


def multibody_drawing(model, span):
    """The drawing of a multibody model from its bodies, joints and springs.

    Each moving body is a block where it slides on the ground (a
    translational joint to the ground, or its angle and one coordinate fixed),
    else a rod between its two attachment points (joints, springs), a polygon
    through three or more, a rod symmetric about its centre of mass where it
    has one (a chain's last link), a circle where it has none; a circle marks every
    revolute joint; the ground is a line through the pins on the ground (a
    short one under a lone pin), a short line under each spring anchor and a
    rail under each slider; every spring-damper is a spring and a damper (each
    whose coefficient is not 0) between its points.  Every point is computed
    from its own body's coordinates.

    Parameters
    ----------
    model : MultibodyModel
        The model.
    span : float
        The declared pose's largest dimension, in m, for the lengths of the
        rails and the short ground lines.

    Returns
    -------
    Drawing
        Its points and elements (default sizes left None).
    """
    drawing = Drawing(f"model {model.name!r}")
    fixed = model.fixed
    moving = [b for b in model.bodies.values() if not b.is_ground]
    attachments = {b.name: [] for b in moving}   # per body: (local point, point name)

    def attach(body, local, name):
        if not body.is_ground and all(_key(local) != _key(p) for p, _ in attachments[body.name]):
            attachments[body.name].append((local, name))

    def point_of(body, local, name):
        """The drawing's point at a body-local point (the one of the same expressions)."""
        return drawing._resolve(tuple(body.point(sp.Matrix(local))), drawing._slug(name),
                                f"body {body.name!r}")

    ground_pins, sliders = [], {}
    for j in model.visual_joints:
        if j.kind == "revolute":
            attach(j.body_i, j.point_i, f"{j.body_i.name}_{j.name}")
            attach(j.body_j, j.point_j, f"{j.body_j.name}_{j.name}")
            if j.body_i.is_ground or j.body_j.is_ground:
                ground_pins.append((j.point_i if j.body_i.is_ground else j.point_j, j.name))
        elif j.body_i.is_ground or j.body_j.is_ground:      # translational, to the ground
            sliders[(j.body_j if j.body_i.is_ground else j.body_i).name] = j
        else:                                               # translational, two bodies
            attach(j.body_i, j.point_i, f"{j.body_i.name}_{j.name}")
            attach(j.body_j, j.point_j, f"{j.body_j.name}_{j.name}")
    for k, s in enumerate(model.visual_springs, start=1):
        attach(s.body_i, s.point_i, f"{s.body_i.name}_spring{k}")
        attach(s.body_j, s.point_j, f"{s.body_j.name}_spring{k}")

    for b in moving:
        is_fixed = [s in fixed for s in b.symbols]
        if b.name in sliders or (is_fixed[2] and is_fixed[0] != is_fixed[1]):
            centre = point_of(b, (0, 0), b.name)
            drawing.block(b.name, centre, angle=b.phi)
            continue
        points = attachments[b.name]
        if len(points) == 1 and _key(points[0][0]) != _key((0, 0)):
            # one attachment (a chain's last link): a rod symmetric about the centre of mass
            far = tuple(-sp.sympify(v) for v in points[0][0])
            points = points + [(far, f"{b.name}_end")]
        elif not points:
            points = [((sp.Integer(0), sp.Integer(0)), b.name)]   # a point mass
        names = [point_of(b, local, name) for local, name in points]
        if len(names) == 1:
            drawing.circle(b.name, names[0])
        elif len(names) == 2:
            drawing.rod(b.name, names[0], names[1])
        else:
            drawing.polygon(b.name, _around_centroid(model, points, names))

    for j in model.visual_joints:       # a pin at each revolute joint, on a moving body
        if j.kind == "revolute":
            body, local = (j.body_j, j.point_j) if j.body_i.is_ground else (j.body_i, j.point_i)
            drawing.circle(j.name, point_of(body, local, f"{body.name}_{j.name}"))

    if len(ground_pins) >= 2:
        values = _nominal_values(model)
        ordered = sorted(ground_pins, key=lambda pin: _number(pin[0][0], values))
        drawing.ground([point_of(model.ground, local, f"ground_{name}")
                        for local, name in ordered])
    elif ground_pins:
        _ground_segment(drawing, model.ground, *ground_pins[0], span, point_of)
    for k, s in enumerate(model.visual_springs, start=1):
        ends = [point_of(body, local, f"{body.name}_spring{k}")
                for body, local in ((s.body_i, s.point_i), (s.body_j, s.point_j))]
        for body, local in ((s.body_i, s.point_i), (s.body_j, s.point_j)):
            if body.is_ground:
                _ground_segment(drawing, body, local, f"spring{k}", span, point_of)
        if sp.sympify(s.stiffness) != 0:
            drawing.spring(*ends)
        if sp.sympify(s.damping) != 0:
            drawing.damper(*ends)
    for b in moving:                    # a rail under each slider
        is_fixed = [s in fixed for s in b.symbols]
        if b.name in sliders:
            j = sliders[b.name]
            axis = sp.Matrix(j.axis)
            axis = axis / sp.sqrt((axis.T * axis)[0])
            ground_local = sp.Matrix(j.point_i if j.body_i.is_ground else j.point_j)
            _rail(drawing, b, ground_local, axis, span)
        elif is_fixed[2] and is_fixed[0] != is_fixed[1]:
            axis = sp.Matrix([0, 1]) if is_fixed[0] else sp.Matrix([1, 0])
            base = sp.Matrix([fixed.get(b.symbols[0], 0), fixed.get(b.symbols[1], 0)])
            _rail(drawing, b, base, axis, span)
    return drawing


def _ground_segment(drawing, ground, local, name, span, point_of):
    """A short ground line through a lone fixed point."""
    x, y = (sp.sympify(v) for v in local)
    w = GROUND_HALF_WIDTH * span
    drawing.ground([point_of(ground, (x - w, y), f"ground_{name}_left"),
                    point_of(ground, (x, y), f"ground_{name}"),
                    point_of(ground, (x + w, y), f"ground_{name}_right")])


def _rail(drawing, body, base, axis, span):
    """A slider's rail: the ground line along its axis through `base`, centred on the
    projection of the body's declared position."""
    start = sp.Matrix(body.initial[:2])
    s0 = ((start - base).T * axis)[0]
    half = RAIL_HALF_LENGTH * span
    drawing.ground([drawing._resolve(tuple(base + (s0 + d) * axis),
                                     drawing._slug(f"rail_{body.name}_{side}"), "rail")
                    for side, d in (("a", -half), ("b", half))])


def _nominal_values(model):
    values = {p.symbol: p.value for p in model.parameters.values()}
    values[model.time] = model.start_time
    return values


def _number(expr, values):
    try:
        value = complex(sp.sympify(sp.sympify(expr).xreplace(values)).evalf())
    except (TypeError, ValueError):
        return math.nan
    return value.real if value.imag == 0 else math.nan


def _around_centroid(model, points, names):
    """The names of a body's outline points in counterclockwise order about their
    centroid, in the body's frame at the nominal parameters (a simple polygon)."""
    values = _nominal_values(model)
    xy = [(_number(p[0], values), _number(p[1], values)) for p, _ in points]
    cx = sum(x for x, _ in xy) / len(xy)
    cy = sum(y for _, y in xy) / len(xy)
    order = sorted(range(len(xy)), key=lambda k: math.atan2(xy[k][1] - cy, xy[k][0] - cx))
    return [names[k] for k in order]


# ---- the description -----------------------------------------------------------------------
def _declared_pose(model):
    """{symbol: value} of the declared initial pose: the coordinates' declared initial
    values (multibody: the fixed values, then the bodies' initial poses), the
    parameters' start values and the start time."""
    values = _nominal_values(model)
    pose = {}
    if model.formulation == "multibody":
        for b in model.bodies.values():
            if b.is_ground:
                continue
            for sym, init in zip(b.symbols, b.initial):
                pose[sym] = model.fixed.get(sym, init)
    else:
        pose = {c.symbol: c.initial for c in model.coordinates}
    return {sym: sp.sympify(v).xreplace(values) for sym, v in pose.items()} | values


def _span(points, values):
    xs = [v[0] for v in (tuple(_number(e, values) for e in xy) for xy in points)]
    ys = [v[1] for v in (tuple(_number(e, values) for e in xy) for xy in points)]
    finite = [(x, y) for x, y in zip(xs, ys) if math.isfinite(x) and math.isfinite(y)]
    if not finite:
        return 1.0
    width = max(x for x, _ in finite) - min(x for x, _ in finite)
    height = max(y for _, y in finite) - min(y for _, y in finite)
    return max(width, height) or 1.0


def _multibody_span(model, values):
    points = []
    for j in model.visual_joints:
        for body, local in ((j.body_i, j.point_i), (j.body_j, j.point_j)):
            points.append(tuple(body.point(sp.Matrix(local))))
    for s in model.visual_springs:
        for body, local in ((s.body_i, s.point_i), (s.body_j, s.point_j)):
            points.append(tuple(body.point(sp.Matrix(local))))
    points += [tuple(b.r) for b in model.bodies.values() if not b.is_ground]
    return _span([tuple(sp.sympify(e).xreplace(values) for e in p) for p in points], {})


def describe(model):
    """The visual description of a model, or None when it has nothing to draw.

    A multibody model is drawn from its bodies, joints and springs
    (`multibody_drawing`), plus what it declares with the ``draw_*`` methods;
    a Lagrangian model draws only what it declares.

    Parameters
    ----------
    model : LagrangianModel or MultibodyModel
        The model.

    Returns
    -------
    VisualDescription or None
        None for a model without drawing (a Lagrangian model that declares
        none).

    Raises
    ------
    ModelDefinitionError
        If a point of the declared pose is not a finite number at the
        nominal parameters (the message names the point).
    """
    pose = _declared_pose(model)
    own = getattr(model, "drawing", None) or Drawing(f"model {model.name!r}")
    if model.formulation == "multibody":
        span = _multibody_span(model, pose)
        drawing = multibody_drawing(model, span)
        drawing.extend(own)
        fixed = dict(model.fixed)
    else:
        drawing, fixed = own, {}
        span = _span(list(drawing.points.values()), pose)
    if not drawing:
        return None

    def eliminate(expr):
        # coordinates fixed by trivial constraints are constants in the FMU
        return sp.sympify(expr).xreplace(fixed) if fixed else sp.sympify(expr)

    points = {name: (eliminate(x), eliminate(y)) for name, (x, y) in drawing.points.items()}
    angles = {}
    elements = []
    for element in drawing.elements:
        element = dict(element)
        if element["type"] == "rod" and element["width"] is None:
            element["width"] = ROD_WIDTH * span
        if element["type"] == "circle" and element["radius"] is None:
            element["radius"] = PIN_RADIUS * span
        if element["type"] == "block":
            if element["width"] is None:
                element["width"] = BLOCK_SIZE[0] * span
            if element["height"] is None:
                element["height"] = BLOCK_SIZE[1] * span
            if isinstance(element["angle"], str):
                angle = eliminate(drawing.angles[element["angle"]])
                if angle.free_symbols:
                    angles[element["angle"]] = angle
                else:    # fixed by the joints: a number
                    element["angle"] = _finite(angle, {}, f"the angle of block {element['body']!r}")
        elements.append(element)

    declared = {}
    for name, (x, y) in points.items():
        declared[name] = [_finite(e, pose, f"visual point {name!r} ({axis}) at the declared "
                                            f"initial pose and the nominal parameters")
                          for e, axis in zip((x, y), "xy")]
    extent = _extent(declared.values(), span, elements)
    return VisualDescription(model.name, points, angles, elements, declared, extent)


def _finite(expr, values, what):
    value = _number(sp.sympify(expr).xreplace(values), {})
    if not math.isfinite(value):
        left = sorted(str(s) for s in sp.sympify(expr).xreplace(values).free_symbols)
        why = f"it still depends on {', '.join(left)}" if left else "it is not a finite number"
        raise ModelDefinitionError(
            f"{what}: {why}; a visual point may use the coordinates, the parameters and time")
    return value


def _extent(points, span, elements):
    points = list(points)
    margin = EXTENT_MARGIN * span + max(
        [e.get("width", 0) or 0 for e in elements] + [e.get("height", 0) or 0 for e in elements]
        + [e.get("radius", 0) or 0 for e in elements] + [0.0])
    xs = [p[0] for p in points]
    ys = [p[1] for p in points]
    return [min(xs) - margin, min(ys) - margin, max(xs) + margin, max(ys) + margin]
