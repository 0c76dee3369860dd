"""Planar multibody layer (thesis 2.2-2.3, 2.7, 3.3): bodies, joints, forces.

The user describes bodies (mass, inertia about the centre of mass, initial
pose), joints (ground/fix, revolute, translational, drivers, coordinate
constraints) and forces; the constraint rows Phi(q, t, p) come from the joint
library and Phi_q, gamma follow by symbolic differentiation.  Maximal
coordinates (x, y, phi) per body; coordinates fixed by trivial constraints
(the ground, phi = 0 of a slider, ...) are substituted away before the KKT
system is formed, so only what moves is integrated.

Dynamics in the index-1 form with Baumgarte stabilisation:

    [M  Phi_q^T] [ ddq ]   [ Q                                   ]
    [Phi_q  0  ] [ -lam] = [ gamma - 2 alpha dPhi - beta^2 Phi    ]

with gamma = -(Phi_q dq)_q dq - 2 Phi_qt dq - Phi_tt, dPhi = Phi_q dq + Phi_t.

Examples
--------
A pendulum: a rod pinned to the ground at one end, under gravity.

>>> from codesign.generator import MultibodyModel
>>> m = MultibodyModel("pendulum", stop_time=2.0)
>>> L = m.design_variable("L", 1.0, (0.5, 2.0), unit="m", positive=True)
>>> rod = m.body("rod", mass=1, inertia=L**2 / 12, x0=L / 2, y0=0)
>>> pin = m.revolute(m.ground, (0, 0), rod, (-L / 2, 0), name="pin")
>>> m.gravity(9.81)
>>> tip = m.output("tip_y", m.position(rod, (L / 2, 0))[1], unit="m")
>>> m.state_symbols()
[x_rod, y_rod, phi_rod]
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Optional

import sympy as sp

from .equations import MechanicalPart, State
from .errors import ModelDefinitionError
from .model import Model, Output, _as_expr
from .names import check_name

__all__ = ["Body", "ConstraintRow", "Joint", "ConstraintInfo", "JointGeometry", "SpringGeometry",
           "MultibodyModel",
           "mechanical_part", "multibody_outputs"]

AXES = ("x", "y", "phi")
# the outputs of every multibody model besides the multipliers (multibody_outputs)
MULTIBODY_OUTPUTS = ("constraint_norm", "constraint_velocity_norm")
# a given dependent initial velocity disagrees with the velocity constraints when
# they differ by more than this times max(1, the largest velocity given or solved);
# the FMU uses the same rule (runtime/assembly.c)
VELOCITY_MISMATCH = 1e-8


def _rotation(phi):
    """The 2 x 2 rotation matrix by the angle `phi`."""
    return sp.Matrix([[sp.cos(phi), -sp.sin(phi)], [sp.sin(phi), sp.cos(phi)]])


def _vec2(value, what):
    try:
        v = sp.Matrix(value)
    except (TypeError, ValueError, sp.SympifyError):
        raise ModelDefinitionError(f"{what}: expected a 2-vector (x, y), got {value!r}") from None
    if v.shape not in ((2, 1), (1, 2)):
        raise ModelDefinitionError(
            f"{what}: expected a 2-vector (x, y), got shape {v.shape[0]}x{v.shape[1]}"
            f" ({value!r})")
    return sp.Matrix([v[0], v[1]])


@dataclass
class Body:
    """A rigid body of a multibody model, as `MultibodyModel.body` returns it.

    Parameters
    ----------
    name : str
        The body's name.
    mass, inertia : sympy.Expr
        Its mass and its inertia about the centre of mass.
    initial : tuple
        The initial pose (x0, y0, phi0), expressions of parameters.
    coordinate_names : tuple of str
        The names of x, y, phi in the FMU.
    symbols, velocities : tuple
        The SymPy symbols of (x, y, phi) and of their velocities; constants
        for the ground.
    is_ground : bool
        True for the model's ground.
    initial_velocity : tuple
        (vx, vy, omega): expressions of parameters, or None (determined by
        the velocity constraints for a dependent coordinate, zero for an
        independent one).
    nominals, velocity_nominals : tuple of float
        Typical magnitudes of the coordinates and of their velocities.
    """

    name: str
    mass: sp.Expr
    inertia: sp.Expr
    initial: tuple               # (x0, y0, phi0) expressions of parameters
    coordinate_names: tuple      # names of x, y, phi in the FMU
    symbols: tuple = ()          # sympy symbols (x, y, phi); constants for the ground
    velocities: tuple = ()
    is_ground: bool = False
    # (vx, vy, omega): expressions of parameters, or None (determined by the
    # velocity constraints for a dependent coordinate, zero for an independent one)
    initial_velocity: tuple = (None, None, None)
    nominals: tuple = (1.0, 1.0, 1.0)            # of x, y, phi (importers' absolute tolerances)
    velocity_nominals: tuple = (1.0, 1.0, 1.0)

    @property
    def r(self):
        """The position (x, y) of the centre of mass, a 2 x 1 matrix of symbols."""
        return sp.Matrix(self.symbols[:2])

    @property
    def phi(self):
        """The body's angle, a symbol (rad)."""
        return self.symbols[2]

    def point(self, s_local):
        """The global position of a body-local point s', r + A(phi) s'.

        Parameters
        ----------
        s_local : sympy.Matrix
            The point in the body's frame, a 2 x 1 matrix, in m.

        Returns
        -------
        sympy.Matrix
            Its global position (2 x 1), an expression of the body's coordinates.
        """
        return self.r + _rotation(self.phi) * s_local


@dataclass
class ConstraintRow:
    """One row Phi_k(q, t, p) = 0 of a joint's constraint equations.

    Parameters
    ----------
    expr : sympy.Expr
        Phi_k, of the coordinates, time and parameters.
    joint : str
        The name of the joint it belongs to, for messages.
    kind : str
        The joint's kind: ``revolute``, ``translational``, ``driver``.
    component : str
        The row's name in the joint: ``x``, ``y``, ``angle``, ``normal``, ...
    """

    expr: sp.Expr
    joint: str       # the joint it belongs to, for messages
    kind: str        # revolute, translational, driver
    component: str   # x, y, angle, normal, ...

    @property
    def label(self):
        """The row as messages name it: ``joint 'pin' (revolute) row x``."""
        return f"joint {self.joint!r} ({self.kind}) row {self.component}"


@dataclass(frozen=True, eq=False)
class Joint:
    """A joint of a multibody model, as the joint methods return it.

    A joint is referenced through this handle, never by its name: its
    multipliers come from `multiplier`.

    Parameters
    ----------
    name : str
        The joint's name, unique in the model (given, or made up by the model:
        ``revolute1``, ``fix_<body>``, ...).  It names the FMU outputs
        ``lambda_<name>_<row>``.
    kind : str
        ``"fix"``, ``"revolute"``, ``"translational"`` or ``"driver"``.
    rows : tuple of str
        The names of its constraint rows, in order: ``("x", "y")`` for a
        revolute joint, ``("angle", "normal")`` for a translational one,
        ``("angle",)`` for an angle driver, the coordinate's name for a
        coordinate driver, none for `fix` and `fix_coordinate` (their
        coordinates are substituted away).
    model : MultibodyModel
        The model the joint belongs to.

    Examples
    --------
    >>> from codesign.generator import MultibodyModel
    >>> m = MultibodyModel("pendulum")
    >>> rod = m.body("rod", mass=1, inertia=0.1, x0=0.5, y0=0)
    >>> pin = m.revolute(m.ground, (0, 0), rod, (-0.5, 0), name="pin")
    >>> pin.rows
    ('x', 'y')
    >>> pin.multiplier("y")
    lambda_pin_y
    """

    name: str
    kind: str
    rows: tuple
    model: "MultibodyModel" = field(repr=False)

    def multiplier(self, row):
        """The Lagrange multiplier of one constraint row of the joint.

        It is the reaction force (a torque for an angle row) of the row on the
        joint's first body, or the driving force or torque of a driver.

        Parameters
        ----------
        row : str
            One of `rows`.

        Returns
        -------
        sympy.Symbol
            ``lambda_<joint>_<row>``, usable in outputs and cost integrands;
            the equations replace it with the multiplier.

        Raises
        ------
        ModelDefinitionError
            If the joint has no row `row` (the message names the joint and
            its rows).
        """
        if row not in self.rows:
            if not self.rows:
                raise ModelDefinitionError(
                    f"joint {self.name!r} ({self.kind}) has no constraint rows, so no "
                    f"multiplier: its coordinates are substituted away")
            raise ModelDefinitionError(
                f"joint {self.name!r} ({self.kind}) has no row {row!r}; its rows: "
                f"{', '.join(self.rows)}")
        constraint = next(r for r in self.model.rows if r.joint == self.name
                          and r.component == row)
        symbol = sp.Symbol(f"lambda_{self.name}_{row}", real=True)
        self.model.multiplier_symbols[symbol] = constraint
        return symbol


@dataclass
class JointGeometry:
    """Where a joint attaches, for the drawing of the model (generator/visual.py).

    Parameters
    ----------
    name, kind : str
        The joint's name and kind (``revolute``, ``translational``).
    body_i, body_j : Body
        Its two bodies.
    point_i, point_j : tuple
        The attachment points in each body's frame, in m.
    axis : tuple, optional
        A translational joint's sliding direction in body i's frame.
    """

    name: str
    kind: str
    body_i: "Body"
    point_i: tuple
    body_j: "Body"
    point_j: tuple
    axis: Optional[tuple] = None


@dataclass
class SpringGeometry:
    """A spring-damper's attachment points and coefficients, for the drawing.

    Parameters
    ----------
    body_i, body_j : Body
        Its two bodies.
    point_i, point_j : tuple
        The attachment points in each body's frame, in m.
    stiffness, damping : sympy.Expr
        k and c (a spring, a damper is drawn for each that is not 0).
    """

    body_i: "Body"
    point_i: tuple
    body_j: "Body"
    point_j: tuple
    stiffness: sp.Expr
    damping: sp.Expr


@dataclass
class ConstraintInfo:
    """The constraints as consistent initialisation needs them (generator/codegen_c.py).

    Parameters
    ----------
    phi : sympy.Matrix
        The rows of Phi(q, t, p) that remain after the elimination of fixed
        coordinates.
    coordinates : list of sympy.Symbol
        q, the first n states.
    velocities : list of sympy.Symbol
        dq, the next n states.
    row_labels : list of str
        The rows' labels, for messages.
    independent : list of int, optional
        The indices into `coordinates` of the independent ones; None: chosen
        at initialisation by full pivoting.
    tolerance : float
        The residual at which the assembly's Newton iteration stops, in the
        constraints' units (m, rad).
    max_iterations : int
        Its iteration limit.
    given_velocities : list of bool
        Per coordinate: is its initial velocity given
        (``body(initial_velocity=...)``)?  Such coordinates are kept
        independent where the constraints allow it, and a dependent one is
        checked against the velocity constraints at initialisation.
    coordinate_labels : list of str
        Per coordinate, for messages: ``body 'rod' coordinate phi (phib)``.
    jacobian_sample : list of list of float, optional
        Phi_q (m x n) at the initial guess and the nominal parameters, where
        `independent` is fixed: the generated code's sparse LU of the
        dependent columns chooses its pivots from it.  None where it cannot
        be evaluated (the dense pivoted LU is used then).
    """

    phi: sp.Matrix                 # rows of Phi(q, t, p) that remain after elimination
    coordinates: list              # q symbols (first n states)
    velocities: list               # dq symbols (next n states)
    row_labels: list
    independent: Optional[list]    # indices into coordinates, or None (full pivoting)
    tolerance: float = 1e-12
    max_iterations: int = 50
    # per coordinate: is its initial velocity given (body(initial_velocity=...))?
    # Such coordinates are kept independent where the constraints allow it, and a
    # dependent one is checked against the velocity constraints at initialisation
    given_velocities: list = field(default_factory=list)
    coordinate_labels: list = field(default_factory=list)   # "body 'rod' coordinate phi (phib)"
    jacobian_sample: Optional[list] = None   # Phi_q at the guess, for the LU's pivots


class MultibodyModel(Model):
    """A planar mechanism of rigid bodies, joints and forces.

    Declare the bodies with `body` (the model has a `ground`), connect them
    with joints (`fix`, `fix_coordinate`, `revolute`, `translational`,
    `angle_driver`, `coordinate_driver`), and add the forces (`gravity`,
    `point_force`, `torque`, `spring_damper`, `actuator`, `add_force`).
    The equations follow from the joint library (see the module's docstring).

    Parameters
    ----------
    name : str
        The model's name (see `codesign.generator.model.Model`).
    description : str
        The FMU's description.
    baumgarte : tuple of float
        (alpha, beta), in 1/s: the Baumgarte damping and stiffness of the
        constraint drift of the maximal form; they become the parameters
        ``alpha`` and ``beta``.
    form : {"maximal", "minimal"}
        ``maximal`` integrates every moving coordinate (index-1 KKT form with
        Baumgarte stabilisation); ``minimal`` integrates only the independent
        coordinates and solves the constraints for the others at every
        evaluation (generalized coordinate partitioning, thesis 2.7.1.2): no
        drift by construction.
    **kwargs
        ``start_time``, ``stop_time``, ``tolerance``, as for `Model`.

    Raises
    ------
    ModelDefinitionError
        If `form` is unknown or `name` is not a valid name.

    Examples
    --------
    A slider on a horizontal rail, pulled by a spring to the origin:

    >>> m = MultibodyModel("slider", form="minimal")
    >>> block = m.body("block", mass=2, inertia=0.1, x0=0.1, y0=0)
    >>> rail = m.translational(m.ground, block, name="rail")
    >>> m.spring_damper(m.ground, (0, 0), block, (0, 0), k=50, c=1, length0=0)
    >>> rail.rows, m.all_coordinates()
    (('angle', 'normal'), [x_block, y_block, phi_block])
    """

    formulation = "multibody"

    FORMS = ("maximal", "minimal")

    def __init__(self, name, description="", *, baumgarte=(10.0, 10.0), form="maximal", **kwargs):
        super().__init__(name, description, **kwargs)
        if form not in self.FORMS:
            raise ModelDefinitionError(
                f"model {name!r}: form {form!r} is unknown; allowed: {', '.join(self.FORMS)}")
        self.form = form
        self.bodies: dict[str, Body] = {}
        self.rows: list[ConstraintRow] = []
        self.fixed: dict = {}                 # coordinate symbol -> constant expression
        self.forces = []                      # ("work", F, r): virtual work F . dr; ("gravity", ...)
        self.independent_names: Optional[list] = None
        self.gravity_field = None             # (g, direction) once gravity() is called
        self.multiplier_symbols = {}          # symbol -> constraint row (multiplier())
        self.joints: dict[str, Joint] = {}    # name -> the joint's handle
        # springs whose free length is the distance at the declared initial pose:
        # (label, length, free length)
        self.default_free_lengths: list = []
        # where the joints and springs attach, for the drawing (generator/visual.py)
        self.visual_joints: list[JointGeometry] = []
        self.visual_springs: list[SpringGeometry] = []
        alpha, beta = baumgarte
        self.alpha = self.parameter("alpha", alpha, unit="1/s", nonnegative=True,
                                    description="Baumgarte damping of the constraint drift")
        self.beta = self.parameter("beta", beta, unit="1/s", nonnegative=True,
                                   description="Baumgarte stiffness of the constraint drift")
        # the outputs every multibody FMU has (multibody_outputs)
        for output in MULTIBODY_OUTPUTS:
            self._claim(output, "multibody output")
        self.ground = self._add_body("ground", 0, 0, (0, 0, 0), ("x_ground", "y_ground", "phi_ground"),
                                     is_ground=True)

    # ---- bodies ---------------------------------------------------------
    def body(self, name, *, mass, inertia, x0, y0, phi0=0, coordinates=None,
             nominals=(1.0, 1.0, 1.0), velocity_nominals=(1.0, 1.0, 1.0),
             initial_velocity=(None, None, None)):
        """A rigid body with maximal coordinates (x, y, phi) of its centre of mass.

        Parameters
        ----------
        name : str
            The body's name.
        mass, inertia : expression
            Its mass and its inertia about the centre of mass.
        x0, y0, phi0 : expression
            The initial pose of its centre of mass, expressions of parameters.
        coordinates : tuple of str, optional
            The names of x, y, phi in the FMU (default ``x_NAME``, ``y_NAME``,
            ``phi_NAME``); their velocities are named with a leading ``d``.
        nominals, velocity_nominals : tuple of float
            Typical magnitudes of the coordinates and of their velocities.
        initial_velocity : tuple
            (vx, vy, omega): each a number, an expression of parameters, or
            None: determined by the velocity constraints for a dependent
            coordinate, zero for an independent one.

        Returns
        -------
        Body
            The body declared: `symbols`, `velocities`, `phi`, `r` and
            `point(s)` give its coordinates for expressions.
        """
        names = tuple(coordinates or (f"x_{name}", f"y_{name}", f"phi_{name}"))
        if len(names) != 3:
            raise ModelDefinitionError(f"body {name!r}: coordinates needs 3 names (x, y, phi)")
        if not isinstance(initial_velocity, (tuple, list)) or len(initial_velocity) != 3:
            raise ModelDefinitionError(
                f"body {name!r}: initial_velocity needs 3 entries (vx, vy, omega), each a "
                f"number, an expression of parameters or None, got {initial_velocity!r}")
        body = self._add_body(name, mass, inertia, (x0, y0, phi0), names)
        body.nominals = tuple(float(v) for v in nominals)
        body.velocity_nominals = tuple(float(v) for v in velocity_nominals)
        body.initial_velocity = tuple(
            None if v is None else _as_expr(v, f"initial velocity {axis} of body {name!r}")
            for v, axis in zip(initial_velocity, ("vx", "vy", "omega")))
        return body

    def _add_body(self, name, mass, inertia, initial, names, is_ground=False):
        check_name(name, "body", reserved=False)
        if name in self.bodies:
            raise ModelDefinitionError(f"body {name!r} is defined twice")
        if is_ground:
            symbols = (sp.Integer(0), sp.Integer(0), sp.Integer(0))
            velocities = symbols
        else:
            for n in names:
                self._claim(n, "body coordinate")
                self._claim(f"d{n}", "body velocity")
            symbols = tuple(sp.Symbol(n, real=True) for n in names)
            velocities = tuple(sp.Symbol(f"d{n}", real=True) for n in names)
        body = Body(name, _as_expr(mass, f"mass of {name}"), _as_expr(inertia, f"inertia of {name}"),
                    tuple(_as_expr(v, f"initial pose of {name}") for v in initial), names,
                    symbols, velocities, is_ground)
        self.bodies[name] = body
        return body

    def _body(self, body, where):
        if isinstance(body, Body):
            body = body.name
        if body not in self.bodies:
            raise ModelDefinitionError(
                f"{where}: body {body!r} is not defined (bodies: {', '.join(self.bodies)})")
        return self.bodies[body]

    def _joint(self, name, kind):
        if not name:
            name = f"{kind}{len(self.joints) + 1}"
        check_name(name, "joint", reserved=False)
        if name in self.joints:
            raise ModelDefinitionError(f"joint name {name!r} is used twice")
        return name

    def _add_joint(self, name, kind, exprs=(), labels=()):
        """Store the rows of a joint named by `_joint`; returns its handle.

        Each row's multiplier is an FMU output ``lambda_<joint>_<row>``
        (`multibody_outputs`): its name is claimed here."""
        for lab in labels:
            self._claim(f"lambda_{name}_{lab}", f"multiplier output of joint {name!r}")
        for e, lab in zip(exprs, labels):
            self.rows.append(ConstraintRow(e, name, kind, lab))
        joint = Joint(name, kind, tuple(labels), self)
        self.joints[name] = joint
        return joint

    # ---- joints -----------------------------------------------------------
    # Every joint method returns the joint's handle (a `Joint`); its multipliers
    # come from `joint.multiplier(row)`.
    def fix(self, body, name=None):
        """Weld a body to the ground at its initial pose.

        Parameters
        ----------
        body : Body
            The body (or its name).
        name : str, optional
            The joint's name; default ``fix_<body>``.

        Returns
        -------
        Joint
            The joint, with no constraint rows: the body's three coordinates
            become constants.
        """
        b = self._body(body, "fix")
        name = self._joint(name or f"fix_{b.name}", "fix")
        for sym, value in zip(b.symbols, b.initial):
            self.fixed[sym] = value
        return self._add_joint(name, "fix")

    def fix_coordinate(self, body, coordinate, value=None, name=None):
        """A simple coordinate constraint: x, y or phi of a body = value.

        Parameters
        ----------
        body : Body
            The body (or its name).
        coordinate : {"x", "y", "phi"}
            The coordinate fixed.
        value : expression, optional
            Its value, an expression of parameters; default its initial value.
        name : str, optional
            The joint's name; default ``fix_<body>_<coordinate>``.

        Returns
        -------
        Joint
            The joint, with no constraint rows: the coordinate becomes a
            constant.
        """
        b = self._body(body, "fix_coordinate")
        index = {"x": 0, "y": 1, "phi": 2}.get(coordinate)
        if index is None:
            raise ModelDefinitionError(
                f"fix_coordinate on {b.name!r}: coordinate {coordinate!r} must be 'x', 'y' or 'phi'")
        name = self._joint(name or f"fix_{b.name}_{coordinate}", "fix")
        if not b.is_ground:
            self.fixed[b.symbols[index]] = _as_expr(b.initial[index] if value is None else value,
                                                    "fixed coordinate value")
        return self._add_joint(name, "fix")

    def revolute(self, body_i, point_i, body_j, point_j, name=None):
        """Pin joint: body-local point s'_i of body i coincides with s'_j of body j.

        Parameters
        ----------
        body_i, body_j : Body
            The two bodies (or their names); the multipliers act on body i.
        point_i, point_j : 2-vector
            The pin in each body's local frame.
        name : str, optional
            The joint's name; default ``revolute<k>``.

        Returns
        -------
        Joint
            The joint, with rows ``x`` and ``y``.
        """
        name = self._joint(name, "revolute")
        bi = self._body(body_i, f"revolute {name!r}")
        bj = self._body(body_j, f"revolute {name!r}")
        si = _vec2(point_i, f"revolute {name!r}: point on {bi.name}")
        sj = _vec2(point_j, f"revolute {name!r}: point on {bj.name}")
        d = bi.point(si) - bj.point(sj)
        self.visual_joints.append(JointGeometry(name, "revolute", bi, tuple(si), bj, tuple(sj)))
        return self._add_joint(name, "revolute", d, ("x", "y"))

    def translational(self, body_i, body_j, *, axis=(1, 0), point_i=(0, 0), point_j=(0, 0),
                      name=None):
        """Prismatic joint: body j slides along the body-local axis of body i.

        The relative angle of the two bodies stays at its initial value.

        Parameters
        ----------
        body_i, body_j : Body
            The two bodies (or their names); the multipliers act on body i.
        axis : 2-vector, optional
            The sliding direction in body i's local frame.
        point_i, point_j : 2-vector, optional
            A point of the sliding line on each body, in its local frame.
        name : str, optional
            The joint's name; default ``translational<k>``.

        Returns
        -------
        Joint
            The joint, with rows ``angle`` and ``normal``.
        """
        name = self._joint(name, "translational")
        bi = self._body(body_i, f"translational {name!r}")
        bj = self._body(body_j, f"translational {name!r}")
        a = _vec2(axis, f"translational {name!r}: axis")
        si = _vec2(point_i, f"translational {name!r}: point on {bi.name}")
        sj = _vec2(point_j, f"translational {name!r}: point on {bj.name}")
        normal_local = sp.Matrix([-a[1], a[0]])
        n = _rotation(bi.phi) * normal_local
        d = bj.point(sj) - bi.point(si)
        rel0 = bi.initial[2] - bj.initial[2]
        self.visual_joints.append(JointGeometry(name, "translational", bi, tuple(si), bj,
                                                tuple(sj), tuple(a)))
        return self._add_joint(name, "translational",
                               sp.Matrix([bi.phi - bj.phi - rel0, (n.T * d)[0]]),
                               ("angle", "normal"))

    def angle_driver(self, body, motion, relative_to=None, name=None):
        """Rheonomic driver: phi_body - phi_other = motion(t).

        Parameters
        ----------
        body : Body
            The driven body (or its name).
        motion : expression
            The prescribed angle, an expression of time and parameters.
        relative_to : Body, optional
            The other body; default the ground.
        name : str, optional
            The joint's name; default ``driver<k>``.

        Returns
        -------
        Joint
            The joint, with the row ``angle`` (its multiplier is the driving
            torque).
        """
        name = self._joint(name, "driver")
        b = self._body(body, f"driver {name!r}")
        other = self._body(relative_to, f"driver {name!r}") if relative_to is not None else self.ground
        expr = b.phi - other.phi - _as_expr(motion, f"driver {name!r} motion")
        return self._add_joint(name, "driver", sp.Matrix([expr]), ("angle",))

    def coordinate_driver(self, body, coordinate, motion, name=None):
        """Rheonomic driver: x, y or phi of a body = motion(t).

        Parameters
        ----------
        body : Body
            The driven body (or its name).
        coordinate : {"x", "y", "phi"}
            The coordinate driven.
        motion : expression
            Its prescribed value, an expression of time and parameters.
        name : str, optional
            The joint's name; default ``driver<k>``.

        Returns
        -------
        Joint
            The joint, with one row named after the coordinate.
        """
        name = self._joint(name, "driver")
        b = self._body(body, f"driver {name!r}")
        index = {"x": 0, "y": 1, "phi": 2}.get(coordinate)
        if index is None:
            raise ModelDefinitionError(f"driver {name!r}: coordinate must be 'x', 'y' or 'phi'")
        return self._add_joint(name, "driver",
                               sp.Matrix([b.symbols[index] - _as_expr(motion, "motion")]),
                               (coordinate,))

    def multiplier(self, joint, component):
        """The Lagrange multiplier of a joint row, by the joint's handle or name.

        Kept for compatibility: ``joint.multiplier(row)`` on the handle a joint
        method returns is the way; a joint referenced by its name (a string)
        is deprecated.

        Parameters
        ----------
        joint : Joint or str
            The joint, or (deprecated) its name.
        component : str
            One of the joint's rows.

        Returns
        -------
        sympy.Symbol
            The same symbol as ``joint.multiplier(component)``.
        """
        if isinstance(joint, str):
            warnings.warn(
                "MultibodyModel.multiplier(name, row) references a joint by its name; use the "
                "handle the joint method returns: joint.multiplier(row)",
                DeprecationWarning, stacklevel=2)
            if joint not in self.joints:
                raise ModelDefinitionError(
                    f"multiplier: there is no joint {joint!r} (joints: "
                    f"{', '.join(self.joints) or 'none'})")
            joint = self.joints[joint]
        elif not isinstance(joint, Joint) or self.joints.get(joint.name) is not joint:
            raise ModelDefinitionError(
                f"multiplier: {joint!r} is not a joint of model {self.name!r}")
        return joint.multiplier(component)

    def set_independent_coordinates(self, *names):
        """Choose the independent coordinates, held at their given initial values during assembly.

        Without this call they are chosen by full pivoting of Phi_q at the
        initial pose.  The minimal form integrates exactly these.

        Parameters
        ----------
        *names : str
            The coordinates' FMU names, as many as the degrees of freedom.
        """
        self.independent_names = list(names)

    # ---- forces -----------------------------------------------------------
    def gravity(self, g, direction=(0, -1)):
        """Add gravity, mass * g * direction at the centre of mass of every body.

        Bodies defined after this call are included (the forces are formed
        with the equations).

        Parameters
        ----------
        g : expression
            The acceleration of gravity, in m/s2 (a number or a parameter).
        direction : 2-vector
            Its direction in the global frame; default (0, -1), down.

        Raises
        ------
        ModelDefinitionError
            If gravity is set twice.
        """
        if self.gravity_field is not None:
            raise ModelDefinitionError(f"model {self.name!r}: gravity is set twice")
        d = _vec2(direction, "gravity direction")
        self.gravity_field = (_as_expr(g, "gravity"), d)
        self.forces.append(("gravity", None, None))   # its place among the forces

    def point_force(self, body, point, force, frame="global"):
        """Add a force acting at a body-local point.

        Parameters
        ----------
        body : Body
            The body (or its name).
        point : 2-vector
            The point of application in the body's frame, in m.
        force : 2-vector
            The force (Fx, Fy), in N: expressions of states, parameters, time
            and controller outputs.
        frame : {"global", "body"}
            The axes `force` is given in: the global ones, or the body's (a
            follower force).
        """
        b = self._body(body, "point_force")
        s = _vec2(point, f"point_force on {b.name}: point")
        F = _vec2(force, f"point_force on {b.name}: force")
        if frame == "body":
            F = _rotation(b.phi) * F
        elif frame != "global":
            raise ModelDefinitionError(f"point_force: frame must be 'global' or 'body', got {frame!r}")
        r = b.point(s)
        self.forces.append(("work", F, r))

    def torque(self, body, tau):
        """Add a torque acting on a body.

        Parameters
        ----------
        body : Body
            The body (or its name).
        tau : expression
            The torque, in N.m, counterclockwise positive.
        """
        b = self._body(body, "torque")
        self.forces.append(("work", sp.Matrix([_as_expr(tau, "torque")]), sp.Matrix([b.phi])))

    def add_force(self, force, position):
        """Add a scalar force along a scalar position expression, by its virtual work.

        Parameters
        ----------
        force : expression
            The force, in N (N.m along an angle).
        position : expression
            The position it acts along, an expression of the coordinates.
        """
        self.forces.append(("work", sp.Matrix([_as_expr(force, "force")]),
                            sp.Matrix([_as_expr(position, "position")])))

    def spring_damper(self, body_i, point_i, body_j, point_j, *, k=0, c=0, length0=None):
        """Add a linear spring and damper between two body-local points.

        The force along the line between the points is
        -k (length - length0) - c d(length)/dt.

        Parameters
        ----------
        body_i, body_j : Body
            The two bodies (or their names).
        point_i, point_j : 2-vector
            The attachment points in each body's frame, in m.
        k : expression
            The stiffness, in N/m.
        c : expression
            The damping, in N.s/m.
        length0 : expression, optional
            The unstretched length, in m; default the length at the initial
            pose, which must then be the assembled one: the equations check
            that the declared poses satisfy the joints at the nominal design
            and at each design variable's bounds (`mechanical_part`).
        """
        bi = self._body(body_i, "spring_damper")
        bj = self._body(body_j, "spring_damper")
        si, sj = _vec2(point_i, "spring point"), _vec2(point_j, "spring point")
        d = bi.point(si) - bj.point(sj)
        self.visual_springs.append(SpringGeometry(bi, tuple(si), bj, tuple(sj), sp.sympify(k),
                                                  sp.sympify(c)))
        length = sp.sqrt((d.T * d)[0])
        if length0 is None:
            length0 = length.xreplace(self._initial_substitution())
            self.default_free_lengths.append(
                (f"spring_damper {len(self.default_free_lengths) + 1} (between {bi.name!r} "
                 f"and {bj.name!r})", length, length0))
        f = -k * (length - length0) - c * self.velocity_of(length)
        self.forces.append(("work", sp.Matrix([f]), sp.Matrix([length])))

    def actuator(self, body_i, body_j, force, axis=(1, 0)):
        """Add an actuator force along body i's local axis, between the two centres of mass.

        +f acts on body j's centre, -f on body i's: a hydraulic cylinder along
        a translational joint.

        Parameters
        ----------
        body_i, body_j : Body
            The two bodies (or their names).
        force : expression
            f, in N: typically a controller's output.
        axis : 2-vector
            The direction in body i's frame.
        """
        bi = self._body(body_i, "actuator")
        bj = self._body(body_j, "actuator")
        e = _rotation(bi.phi) * _vec2(axis, "actuator axis")
        self.point_force(bj, (0, 0), force * e)
        self.point_force(bi, (0, 0), -force * e)

    # ---- kinematics helpers ----------------------------------------------
    def _moving(self):
        return [b for b in self.bodies.values() if not b.is_ground]

    def all_coordinates(self):
        """The coordinates (x, y, phi) of every moving body, fixed ones included.

        Returns
        -------
        list of sympy.Symbol
            Three per body, in the order of declaration.
        """
        return [s for b in self._moving() for s in b.symbols]

    def velocity_of(self, expr):
        """The total time derivative of an expression of the coordinates along the motion.

        Parameters
        ----------
        expr : expression
            An expression of the coordinates, parameters and time.

        Returns
        -------
        sympy.Expr
            d(expr)/dt, of the coordinates, their velocities and time.
        """
        expr = sp.sympify(expr)
        out = sp.diff(expr, self.time)
        for b in self._moving():
            for q, dq in zip(b.symbols, b.velocities):
                out += sp.diff(expr, q) * dq
        return out

    def _initial_substitution(self):
        sub = {}
        for b in self._moving():
            sub.update(dict(zip(b.symbols, b.initial)))
        return sub

    def kinetic_energy(self):
        """The kinetic energy of the moving bodies, in J.

        Returns
        -------
        sympy.Expr
            Sum of (m (vx^2 + vy^2) + J omega^2) / 2.
        """
        return sum((b.mass * (b.velocities[0]**2 + b.velocities[1]**2) + b.inertia * b.velocities[2]**2) / 2
                   for b in self._moving())

    def potential_energy(self):
        """The potential energy of gravity, in J (springs are not included).

        Returns
        -------
        sympy.Expr
            -sum of m g (direction . r); zero without gravity.
        """
        if self.gravity_field is None:
            return sp.Integer(0)
        g, d = self.gravity_field
        return -sum(b.mass * g * (d.T * b.r)[0] for b in self._moving())

    def position(self, body, point=(0, 0)):
        """The global position of a body-local point, for outputs and forces.

        Parameters
        ----------
        body : Body
            The body (or its name).
        point : 2-vector
            The point in the body's frame, in m; default its centre of mass.

        Returns
        -------
        sympy.Matrix
            (x, y), 2 x 1, in m.
        """
        return self._body(body, "position").point(_vec2(point, "point"))

    def state_symbols(self):
        """The coordinates of every moving body (see `all_coordinates`).

        Returns
        -------
        list of sympy.Symbol
            x, y, phi of each body, in the order of declaration.
        """
        return self.all_coordinates()


def mechanical_part(model: MultibodyModel):
    """The moving coordinates, the KKT matrix and its right-hand side of a multibody model.

    Fixed coordinates are substituted away; the rank of Phi_q and the given
    initial velocities are checked at the nominal parameters.

    Parameters
    ----------
    model : MultibodyModel
        The model, its bodies, joints and forces declared.

    Returns
    -------
    MechanicalPart
        The coordinates and velocities as states, the accelerations and the
        multipliers as unknowns, the KKT matrix and its right-hand side, and
        the constraints for the initialisation.

    Raises
    ------
    ModelDefinitionError
        If nothing moves, a joint is redundant or unsatisfiable, the initial
        pose is singular, or the independent coordinates or initial
        velocities do not fit the constraints.
    """
    t = model.time
    fixed = dict(model.fixed)
    # fixed values may only depend on parameters (and time for none of them)
    problems = []
    params = {p.symbol for p in model.parameters.values()}
    for sym, val in fixed.items():
        bad = sp.sympify(val).free_symbols - params
        if bad:
            problems.append(f"fixed value of {sym} uses {', '.join(sorted(map(str, bad)))}; "
                            f"only parameters are allowed")
    if problems:
        raise ModelDefinitionError(problems)

    coords, vels, masses, inits, names, vnames, meta = [], [], [], [], [], [], []
    given, labels = [], []    # the initial velocities given (expression or None), for messages
    for b in model._moving():
        m_of = [b.mass, b.mass, b.inertia]
        for k in range(3):
            v0 = b.initial_velocity[k]
            if b.symbols[k] in fixed:
                if v0 is not None and sp.simplify(v0) != 0:
                    problems.append(
                        f"body {b.name!r}: the initial velocity of {AXES[k]} "
                        f"({b.coordinate_names[k]}) is given as {v0}, but the coordinate is "
                        f"fixed (its velocity is 0); leave it None")
                continue
            coords.append(b.symbols[k])
            vels.append(b.velocities[k])
            masses.append(m_of[k])
            inits.append(b.initial[k])
            names.append(b.coordinate_names[k])
            vnames.append(f"d{b.coordinate_names[k]}")
            meta.append(("rad" if k == 2 else "m", b.nominals[k], b.velocity_nominals[k],
                         b.name))
            given.append(v0)
            labels.append(f"body {b.name!r} coordinate {AXES[k]} ({b.coordinate_names[k]})")
    if problems:
        raise ModelDefinitionError(problems)
    if not coords:
        raise ModelDefinitionError(f"model {model.name!r}: nothing moves (every coordinate is fixed)")
    elim = dict(fixed)
    elim.update({dv: 0 for b in model._moving() for q, dv in zip(b.symbols, b.velocities) if q in fixed})

    rows = []
    for row in model.rows:
        e = sp.sympify(row.expr).xreplace(elim)
        if e.free_symbols & set(coords) or e.has(t):
            rows.append((e, row))
        elif sp.simplify(e.xreplace({p.symbol: p.value for p in model.parameters.values()})) != 0:
            raise ModelDefinitionError(
                f"{row.label} cannot be satisfied: after fixing coordinates it reads {e} = 0")
        else:
            raise ModelDefinitionError(
                f"{row.label} is redundant: it only constrains coordinates that are already "
                f"fixed; remove it")

    q = sp.Matrix(coords)
    dq = sp.Matrix(vels)
    n, m = len(coords), len(rows)
    Phi = sp.Matrix([e for e, _ in rows]) if m else sp.zeros(0, 1)
    Phi_q = Phi.jacobian(q) if m else sp.zeros(0, n)
    if m:
        _check_rank_at_nominal(model, Phi_q, q, [row for _, row in rows], inits)
    if m > n:
        raise ModelDefinitionError(
            f"model {model.name!r}: {m} constraint rows for {n} coordinates; the joint set is redundant")
    Phi_t = Phi.diff(t) if m else sp.zeros(0, 1)
    dPhi = Phi_q * dq + Phi_t if m else sp.zeros(0, 1)
    # gamma = -(d dPhi/dq) dq - d dPhi/dt, i.e. everything in ddPhi except Phi_q ddq
    gamma = -(dPhi.jacobian(q) * dq + dPhi.diff(t)) if m else sp.zeros(0, 1)
    gamma_stab = gamma - 2 * model.alpha * dPhi - model.beta**2 * Phi if m else gamma

    # generalized forces: virtual work F . d r / dq
    Q = sp.zeros(n, 1)
    forces = []
    for kind, F, r in model.forces:
        if kind == "gravity":
            g, d = model.gravity_field
            forces += [(b.mass * g * d, b.r) for b in model._moving()]
        else:
            forces.append((F, r))
    for F, r in forces:
        r = r.xreplace(elim)
        F = F.xreplace(elim)
        Q += r.jacobian(q).T * F
    M = sp.diag(*masses)
    A = sp.zeros(n + m, n + m)
    A[:n, :n] = M
    if m:
        A[:n, n:] = Phi_q.T
        A[n:, :n] = Phi_q
    b = sp.Matrix.vstack(Q, gamma_stab) if m else Q

    # internal symbols: a leading '_', which no declared name has (names.py)
    accelerations = [sp.Symbol(f"_dd{nm}", real=True) for nm in names]
    multipliers = [sp.Symbol(f"_mu_{k}", real=True) for k in range(m)]
    states = [State(nm, s, init, v, mt[1], mt[0], f"coordinate {nm} of body {mt[3]}")
              for nm, s, init, v, mt in zip(names, coords, inits, vels, meta)]
    # a velocity not given starts at 0: kept for an independent coordinate, replaced
    # by the velocity constraints' value for a dependent one (runtime/assembly.c)
    states += [State(vn, v, 0 if v0 is None else v0, a, mt[2], f"{mt[0]}/s",
                     f"velocity of {nm}")
               for vn, nm, v, a, mt, v0 in zip(vnames, names, vels, accelerations, meta, given)]
    unknown_names = [f"dd{nm}" for nm in names] + [
        f"the multiplier of {row.label}" for _, row in rows]

    independent = None
    if model.independent_names is not None:
        unknown_ind = [nm for nm in model.independent_names if nm not in names]
        if unknown_ind:
            raise ModelDefinitionError(
                f"independent coordinate(s) {', '.join(unknown_ind)} are not moving coordinates "
                f"of the model (moving: {', '.join(names)})")
        independent = [names.index(nm) for nm in model.independent_names]
        if len(independent) != n - m:
            raise ModelDefinitionError(
                f"{len(independent)} independent coordinates declared, but the model has "
                f"{n} coordinates and {m} constraint rows, so {n - m} degree"
                f"{'' if n - m == 1 else 's'} of freedom")
    is_given = [v0 is not None for v0 in given]
    # Phi_q at the initial guess: the minimal form's choice of independent
    # coordinates, and the pivots of the generated LU of the dependent columns
    sample = (_jacobian_at_guess(model, Phi_q, q, inits)
              if model.form == "minimal" or independent is not None else None)
    if model.form == "minimal" and independent is None:
        independent = _choose_independent(model, sample, is_given)
    if m and any(is_given):
        _check_initial_velocities(model, Phi, q, inits, given, labels, independent)
    if m and model.default_free_lengths:
        _check_default_free_lengths(model, Phi, q, inits, elim, is_given, independent)
    constraints = ConstraintInfo(Phi, coords, vels, [row.label for _, row in rows],
                                 independent, given_velocities=is_given,
                                 coordinate_labels=labels,
                                 jacobian_sample=None if sample is None else sample.tolist())
    # the Schur complement of M needs every diagonal entry nonzero (a body with
    # zero inertia on a moving angle keeps the general dense KKT solve)
    kkt_blocks = (n, m) if m and all(sp.sympify(mk) != 0 for mk in masses) else None
    row_multipliers = [(row, z) for (_, row), z in zip(rows, multipliers)]
    # multipliers used in outputs and costs: lambda = -mu (the KKT unknown is -lambda)
    for symbol, row in model.multiplier_symbols.items():
        mu = next(z for r, z in row_multipliers if r is row)
        elim[symbol] = -mu
    return MechanicalPart(
        states, accelerations + multipliers, unknown_names, A, b, "KKT matrix",
        elimination=elim, constraints=constraints,
        reduced_coordinates=independent if model.form == "minimal" else None,
        kkt_blocks=kkt_blocks, multipliers=row_multipliers, velocity_constraints=dPhi)


def _is_angle_row(row):
    """An angle row (a translational joint's relative angle, an angle driver, a
    driver of phi) is in rad; every other row of the joint library is in m."""
    return row.component in ("angle", "phi")


def _norm_output(name, rows, exprs, symbol, per_second):
    """A drift norm over the constraint rows, with a unit if they share one."""
    angles = [r for r in rows if _is_angle_row(r)]
    rate = "/s" if per_second else ""
    if not angles:
        unit, mix = f"m{rate}", "position rows, in m" + rate
    elif len(angles) == len(rows):
        unit, mix = f"rad{rate}", "angle rows, in rad" + rate
    else:
        unit = None
        def count(k, what):
            return f"{k} {what} row{'' if k == 1 else 's'}"
        mix = (f"no unit: it mixes {count(len(rows) - len(angles), 'position')} (m{rate}) and "
               f"{count(len(angles), 'angle')} (rad{rate}: "
               f"{', '.join(f'{r.joint}/{r.component}' for r in angles)})")
    value = sp.sqrt(sum(e**2 for e in exprs)) if len(exprs) else sp.Integer(0)
    return Output(name, value, unit, f"{symbol} over the constraint rows; {mix}",
                  differentiate=False)


def multibody_outputs(part):
    """The outputs every multibody model gets: the drift norms and the multipliers.

    Parameters
    ----------
    part : MechanicalPart
        What `mechanical_part` returned.

    Returns
    -------
    list of Output
        ``constraint_norm``, ``constraint_velocity_norm`` (no sensitivities),
        then ``lambda_<joint>_<row>`` for each constraint row.
    """
    rows = [row for row, _ in part.multipliers]
    position, velocity = MULTIBODY_OUTPUTS
    out = [_norm_output(position, rows, part.constraints.phi, "||Phi(q, t)||_2", False),
           _norm_output(velocity, rows, part.velocity_constraints, "||Phi_q dq + Phi_t||_2",
                        True)]
    for row, mu in part.multipliers:
        # the multiplier is the generalized force conjugate to its row
        angle = _is_angle_row(row)
        what = ("driving " if row.kind == "driver" else "reaction ") + (
            "torque" if angle else "force")
        out.append(Output(f"lambda_{row.joint}_{row.component}", -mu, "N.m" if angle else "N",
                          description=f"Lagrange multiplier of {row.label}: the {what} on "
                                      f"its first body"))
    return out


def _check_rank_at_nominal(model, Phi_q, q, rows, inits):
    """Rank of Phi_q at the initial guess with the parameters' start values:
    a redundant joint set is a generation error naming the joint."""
    import numpy as np
    values = {p.symbol: p.value for p in model.parameters.values()}
    values[model.time] = model.start_time
    guess = {qi: float(sp.sympify(init).xreplace(values)) for qi, init in zip(q, inits)}
    values.update(guess)
    try:
        J = np.array(Phi_q.xreplace(values).evalf(), dtype=float)
    except (TypeError, ValueError):
        return   # not numeric at the guess; the FMU checks at initialisation
    if not np.all(np.isfinite(J)):
        return
    found = _dependent_row(J)
    if found is None:
        return
    i, kept = found
    others = sorted({rows[k].joint for k in kept if np.abs(J[k]).max() > 0})
    involved = ", ".join(repr(o) for o in others) or "the other joints"
    # redundant joints lose rank at every configuration, a singular pose only at
    # some: try the rank at configurations near the guess (not assembled)
    rng = np.random.default_rng(0)
    for _ in range(3):
        moved = {**values, **{qi: v + 0.1 * rng.standard_normal() for qi, v in guess.items()}}
        try:
            K = np.array(Phi_q.xreplace(moved).evalf(), dtype=float)
        except (TypeError, ValueError):
            break
        if np.all(np.isfinite(K)) and _dependent_row(K) is None:
            raise ModelDefinitionError(
                f"the initial pose is singular: {rows[i].label} is a combination of the rows of "
                f"{involved} there (Phi_q is rank deficient at the initial pose, not in "
                f"general); start the mechanism away from this configuration")
    raise ModelDefinitionError(
        f"the joint set is redundant: {rows[i].label} is a combination of the rows of "
        f"{involved} at the initial pose (Phi_q is rank deficient)")


def _dependent_row(J):
    """Greedy row selection: (the first row that adds no rank to the ones before
    it, the rows kept before it), or None if J has full row rank."""
    import numpy as np
    kept = []
    scale = max(np.max(np.abs(J)), 1.0)
    for i in range(J.shape[0]):
        if np.linalg.matrix_rank(J[kept + [i]], tol=1e-10 * scale) < len(kept) + 1:
            return i, kept
        kept.append(i)
    return None


def _pivot_dependent(J, late):
    """The dependent columns of J (m x n) in pivot order, by Gaussian elimination
    with full pivoting in which the columns flagged in `late` (coordinates whose
    initial velocity is given) are pivots only when no other column can be: the
    same choice as choose_dependent in runtime/assembly.c.  None if J is rank
    deficient."""
    import numpy as np
    A = np.array(J, dtype=float)
    m, n = A.shape
    floor = 1e-10 * np.max(np.abs(A)) if A.size else 0.0
    rows, cols = list(range(m)), list(range(n))
    dependent = []
    for k in range(m):
        for early_only in (True, False):
            best, at = -1.0, None
            for i in range(k, m):
                for j in range(k, n):
                    if early_only and late[cols[j]]:
                        continue
                    v = abs(A[rows[i], cols[j]])
                    if v > best:
                        best, at = v, (i, j)
            if best > floor:
                break
        if not best > floor:
            return None
        i, j = at
        rows[k], rows[i] = rows[i], rows[k]
        cols[k], cols[j] = cols[j], cols[k]
        piv = A[rows[k], cols[k]]
        for r in rows[k + 1:]:
            A[r] -= A[r, cols[k]] / piv * A[rows[k]]
        dependent.append(cols[k])
    return dependent


def _nominal_values(model):
    values = {p.symbol: p.value for p in model.parameters.values()}
    values[model.time] = model.start_time
    return values


def _jacobian_at_guess(model, Phi_q, q, inits):
    """Phi_q (numpy, m x n) at the initial guess and the nominal parameters; None
    if it is not a finite number there (a guess the model leaves symbolic)."""
    import numpy as np
    values = _nominal_values(model)
    try:
        values.update({qi: float(sp.sympify(init).xreplace(values))
                       for qi, init in zip(q, inits)})
        J = np.array(Phi_q.xreplace(values).evalf(), dtype=float)
    except (TypeError, ValueError):
        return None
    return J if np.all(np.isfinite(J)) else None


def _choose_independent(model, J, late):
    """Independent coordinates for the minimal form, by Gaussian elimination with
    full pivoting of J = Phi_q at the initial guess (nominal parameters;
    _jacobian_at_guess): the columns that receive no pivot, preferring those
    whose initial velocity is given.  They become the FMU's states, so they are
    fixed here."""
    if J is None:
        raise ModelDefinitionError(
            f"model {model.name!r}: the minimal form cannot choose its independent "
            f"coordinates: Phi_q is not a finite number at the initial guess with the "
            f"nominal parameters (declare them with set_independent_coordinates)")
    dependent = _pivot_dependent(J, late)
    if dependent is None:     # _check_rank_at_nominal names the joint first, where it can
        raise ModelDefinitionError(
            f"model {model.name!r}: the minimal form cannot choose its independent "
            f"coordinates: Phi_q is rank deficient at the initial pose")
    return [j for j in range(J.shape[1]) if j not in dependent]


def _constraint_functions(Phi, q, params, t):
    """Phi, Phi_q and Phi_t as one numpy function of (q, parameter values)."""
    return sp.lambdify([list(q), params], [Phi, Phi.jacobian(q), Phi.diff(t)],
                       modules="numpy")


def _assemble(f, guess, args, independent, late):
    """The initial assembly in Python, the same steps as runtime/assembly.c: Newton on
    Phi = 0 over the dependent coordinates from `guess`, the independent ones held
    (declared, or chosen by `_pivot_dependent` with the `late` coordinates last).
    Returns (q, dependent, Phi, Phi_q, Phi_t) at the assembled pose, or None where
    the guess is singular or Newton does not converge (the FMU reports those)."""
    import numpy as np
    n = len(guess)
    _, J, _ = (np.array(a, dtype=float) for a in f(guess, args))
    if independent is None:
        dependent = _pivot_dependent(J, late)
    else:
        dependent = [j for j in range(n) if j not in independent]
    if dependent is None:
        return None
    x = np.array(guess, dtype=float)
    for _ in range(50):
        phi, J, phi_t = (np.array(a, dtype=float) for a in f(x, args))
        phi, phi_t = phi.ravel(), phi_t.ravel()
        if not np.all(np.isfinite(phi)):
            return None
        if np.max(np.abs(phi)) <= 1e-12:
            return x, dependent, phi, J, phi_t
        try:
            x[dependent] += np.linalg.solve(J[:, dependent], -phi)
        except np.linalg.LinAlgError:
            return None
    return None


# a default free length is refused when the declared and assembled distances
# differ by more than this times max(1 m, the distance)
FREE_LENGTH_MISMATCH = 1e-9


def _design_points(model):
    """(where, parameter values): the nominal design, then each design variable at
    its lower and upper bound (the others nominal)."""
    yield "at the nominal parameters", _nominal_values(model)
    for p in model.design_variables:
        for bound, value in zip(("lower", "upper"), p.bounds):
            values = _nominal_values(model)
            values[p.symbol] = value
            yield f"at {p.name} = {value:g} (its {bound} bound)", values


def _check_default_free_lengths(model, Phi, q, inits, elim, late, independent):
    """A spring's default free length is its length at the declared initial pose; the
    FMU starts from the assembled pose, so the two must agree, or the spring starts
    preloaded.  Checked at the nominal design and at each design variable's bounds;
    where the assembly does not converge in Python the FMU reports it at
    initialisation."""
    import numpy as np
    params = list(_nominal_values(model))
    f = _constraint_functions(Phi, q, params, model.time)
    lengths = [(label, sp.lambdify([list(q), params], length.xreplace(elim), modules="numpy"),
                sp.lambdify([params], length0, modules="numpy"))
               for label, length, length0 in model.default_free_lengths]
    problems = []
    for where, values in _design_points(model):
        args = [values[p] for p in params]
        try:
            guess = np.array([float(sp.sympify(e).xreplace(values)) for e in inits])
        except (TypeError, ValueError):
            return    # not numbers: check_symbols names what is undefined
        assembled = _assemble(f, guess, args, independent, late)
        if assembled is None:
            continue
        for label, length, length0 in lengths:
            declared, actual = float(length0(args)), float(length(assembled[0], args))
            if abs(declared - actual) > FREE_LENGTH_MISMATCH * max(1.0, abs(actual)):
                problems.append(
                    f"{label}: its free length defaults to its length at the initial pose, "
                    f"but the declared pose is not the assembled one {where}: the length is "
                    f"{declared:.10g} m at the declared pose and {actual:.10g} m at the "
                    f"assembled one; declare initial poses that satisfy the joints, or give "
                    f"length0")
        if problems:
            break     # the first design point that shows it is enough
    if problems:
        raise ModelDefinitionError(problems)


def _check_initial_velocities(model, Phi, q, inits, given, labels, independent):
    """A dependent coordinate's initial velocity that is given must agree with the
    velocity constraints.  Decided here at the nominal parameters when the initial
    assembly converges in Python (the same steps as runtime/assembly.c); otherwise,
    and for other parameter values, the FMU decides at initialisation."""
    import numpy as np
    t = model.time
    values = _nominal_values(model)
    params = list(values)
    try:
        guess = np.array([float(sp.sympify(e).xreplace(values)) for e in inits])
        v = np.array([0.0 if e is None else float(sp.sympify(e).xreplace(values))
                      for e in given])
    except (TypeError, ValueError):
        return    # not numbers: check_symbols names what is undefined
    f = _constraint_functions(Phi, q, params, t)
    args = [values[p] for p in params]
    n = len(q)
    assembled = _assemble(f, guess, args, independent, [g is not None for g in given])
    if assembled is None:
        return    # singular at the guess, or no assembly: the FMU reports it
    x, dependent, phi, J, phi_t = assembled
    try:
        delta = np.linalg.solve(J[:, dependent], -(J @ v + phi_t))
    except np.linalg.LinAlgError:
        return
    solved = v.copy()
    solved[dependent] += delta
    tol = VELOCITY_MISMATCH * max(1.0, np.max(np.abs(solved)), np.max(np.abs(v)))
    ind = [labels[j].rsplit("(", 1)[1].rstrip(")") for j in range(n) if j not in dependent]
    problems = [
        f"{labels[j]}: the initial velocity is given as {v[j]:.10g}, but the velocity "
        f"constraints give {solved[j]:.10g} at the nominal parameters; it is a dependent "
        f"coordinate (its velocity follows from those of "
        f"{', '.join(ind) or 'the drivers'}): leave it None or give a value the joints allow"
        for k, j in enumerate(dependent) if given[j] is not None and abs(delta[k]) > tol]
    if problems:
        raise ModelDefinitionError(problems)
