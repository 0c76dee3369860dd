"""Model description API: what a user writes to describe a mechanism.

A model is a set of named parameters (some of them design variables), a
mechanical part (here: Lagrangian, with generalized coordinates and energies;
the multibody layer adds bodies and joints), controller blocks, outputs and
cost integrals.  Everything is a SymPy expression; nothing is evaluated or
simplified here.  `codesign.generator.closed_loop` turns a model into equations.

Examples
--------
A pendulum of length ``L`` whose length is a design variable:

>>> import sympy as sp
>>> from codesign.generator import LagrangianModel
>>> m = LagrangianModel("pendulum", "a point mass on a rod", stop_time=2.0)
>>> g = m.parameter("g", 9.81, unit="m/s2")
>>> L = m.design_variable("L", 1.0, (0.5, 2.0), unit="m", positive=True)
>>> th, dth = m.coordinate("th", initial=0.3, unit="rad")
>>> m.set_kinetic_energy(L**2 * dth**2 / 2)
>>> m.set_potential_energy(-g * L * sp.cos(th))
>>> m.output("x", L * sp.sin(th), unit="m").name
'x'
>>> [p.name for p in m.design_variables]
['L']
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import sympy as sp

from .errors import ModelDefinitionError
from .names import check_name, check_text
from .visual import Drawing

__all__ = ["Parameter", "Output", "CostIntegral", "Coordinate", "NonSmoothTime", "Model",
           "LagrangianModel", "quintic_blend", "NON_SMOOTH_TIME_FUNCTIONS"]

def _check_texts(what, **texts):
    """Check the texts of one declaration (description, unit, ...): see `check_text`."""
    for field, text in texts.items():
        check_text(text, f"{what}: {field.replace('_', ' ')}")


def _a(noun):
    """The noun with its indefinite article: 'a parameter', 'an output'."""
    return f"{'an' if noun[:1].lower() in 'aeiou' else 'a'} {noun}"


def _positive(value, what):
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ModelDefinitionError(f"{what} {value!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise ModelDefinitionError(f"{what} {value} is not allowed: it must be a positive number")
    return value


def _as_expr(value, what):
    try:
        return sp.sympify(value)
    except (sp.SympifyError, TypeError) as exc:
        raise ModelDefinitionError(f"{what} is not a SymPy expression: {value!r} ({exc})") from None


@dataclass
class Parameter:
    """A named model constant; an FMU parameter of the same name.

    `Model.parameter` and `Model.design_variable` create it; it is kept in
    ``model.parameters[name]``.

    Parameters
    ----------
    name : str
        The FMU parameter's name.
    symbol : sympy.Symbol
        The symbol the model's expressions use.
    value : float
        The start value, in `unit`.
    unit : str, optional
        Its unit (``kg``, ``m/s2``, ...).
    description : str
        The FMU variable's description.
    positive, nonnegative : bool
        The value is physically meaningful only if > 0 (>= 0), such as a mass
        or a length; the FMU refuses another value at initialisation.
    display_unit : str, optional
        A unit for people, such as ``deg``.
    is_design_variable : bool
        True for a design variable: the FMU has sensitivities with respect to it.
    bounds : tuple of float, optional
        A design variable's (lower, upper) bounds, in `unit`.
    nominal : float, optional
        A design variable's nominal value (its start value), in `unit`.
    """

    name: str
    symbol: sp.Symbol
    value: float
    unit: Optional[str] = None
    description: str = ""
    positive: bool = False       # physically meaningful only if > 0 (masses, lengths)
    nonnegative: bool = False    # physically meaningful only if >= 0
    display_unit: Optional[str] = None
    # design variables only
    is_design_variable: bool = False
    bounds: Optional[tuple] = None
    nominal: Optional[float] = None

    @property
    def scale(self):
        """Typical magnitude, used to scale sensitivities and their nominals."""
        if self.nominal:
            return abs(self.nominal)
        if self.value:
            return abs(self.value)
        if self.bounds:
            return max(abs(self.bounds[0]), abs(self.bounds[1])) or 1.0
        return 1.0


@dataclass
class Output:
    """An output of the model: an expression the FMU computes at every evaluation.

    Parameters
    ----------
    name : str
        The FMU variable's name.
    expr : sympy.Expr
        An expression of states, parameters, time and multipliers.
    unit : str, optional
        Its unit.
    description : str
        The FMU variable's description.
    nominal : float, optional
        Its typical magnitude, written to the FMU where given.
    differentiate : bool
        False: no sensitivity outputs d(name)/d(p) (a norm, not differentiable at 0).
    """

    name: str
    expr: sp.Expr
    unit: Optional[str] = None
    description: str = ""
    nominal: Optional[float] = None   # written to the FMU where declared
    differentiate: bool = True   # False: no d(y)/d(p) (e.g. norms, not differentiable at 0)


@dataclass
class CostIntegral:
    """J = integral of `integrand` dt from the start time; J is a state.

    Parameters
    ----------
    name : str
        The name of J in the FMU.
    integrand : sympy.Expr
        A scalar expression of states, parameters, time and multipliers.
    unit : str, optional
        The unit of J.
    description : str
        The FMU variable's description.
    nominal : float
        The typical magnitude of J.
    """

    name: str
    integrand: sp.Expr
    unit: Optional[str] = None
    description: str = ""
    nominal: float = 1.0


# The functions a non-smooth time's expression may use: what a tool evaluates from the
# FMU's annotation without SymPy (optimizer/check.py), written as SymPy prints them.
NON_SMOOTH_TIME_FUNCTIONS = ("sqrt", "exp", "log", "sin", "cos", "tan", "asin", "acos", "atan",
                             "atan2", "Abs", "Min", "Max")


@dataclass
class NonSmoothTime:
    """A time at which an input or a reference of the model is not smooth.

    `Model.non_smooth_time` declares it (`quintic_blend` does for its ends when
    given the model); the FMU lists it in a vendor annotation, and
    ``codesign check`` skips the output points next to it (a finite difference
    of the FMU, and an integrator's dense output, are not accurate across it).

    Parameters
    ----------
    expr : sympy.Expr
        The time, in s: a number or an expression of parameters.
    description : str
        What is not smooth there.
    """

    expr: sp.Expr
    description: str = ""


@dataclass
class Coordinate:
    """A generalized coordinate q with its velocity dq/dt, both states.

    `LagrangianModel.coordinate` returns it; it unpacks as its two symbols,
    ``q, dq = m.coordinate("q")``.

    Parameters
    ----------
    name : str
        The coordinate's name in the FMU.
    symbol : sympy.Symbol
        q.
    velocity_name : str
        The velocity's name in the FMU.
    velocity : sympy.Symbol
        dq/dt.
    initial, initial_velocity : sympy.Expr
        The initial values, expressions of parameters.
    unit, velocity_unit : str, optional
        Their units.
    description : str
        The FMU variable's description.
    nominal, velocity_nominal : float
        Their typical magnitudes.
    """

    name: str
    symbol: sp.Symbol
    velocity_name: str
    velocity: sp.Symbol
    initial: sp.Expr
    initial_velocity: sp.Expr
    unit: Optional[str] = None
    velocity_unit: Optional[str] = None
    description: str = ""
    nominal: float = 1.0
    velocity_nominal: float = 1.0

    def __iter__(self):
        """The symbols q and dq, so that ``q, dq = m.coordinate(...)`` unpacks.

        Yields
        ------
        sympy.Symbol
            q, then dq.
        """
        yield self.symbol
        yield self.velocity


class Model:
    """What every formulation shares: parameters, time, controllers, outputs, costs.

    A base class: use `LagrangianModel` or `codesign.generator.MultibodyModel`, which
    add the mechanical part.

    Parameters
    ----------
    name : str
        The model's name: the FMU's model name and identifier (a letter, then
        letters, digits or ``_``).
    description : str
        The FMU's description.
    start_time : float
        The default experiment's start time, in s.
    stop_time : float or sympy.Symbol
        Its stop time, in s: a number, or the symbol of a parameter (such as
        ``tf``) so that the run's length can be designed.  May be set later
        as ``model.stop_time = tf``.
    tolerance : float
        The default experiment's relative tolerance.

    Raises
    ------
    ModelDefinitionError
        If `name` is not a valid name.
    """

    formulation = "abstract"

    def __init__(self, name: str, description: str = "", *, start_time: float = 0.0,
                 stop_time: float = 1.0, tolerance: float = 1e-8):
        check_name(name, "model", reserved=False)
        _check_texts(f"model {name!r}", description=description)
        self.name = name
        self.description = description
        self.time = sp.Symbol("t", real=True)
        self.start_time = float(start_time)
        self.stop_time = stop_time  # a number or a Parameter (e.g. tf)
        self.tolerance = float(tolerance)
        # state nominals of the FMU: "declared" (the rule), or "probe" (one simulation at
        # the nominal design measures them; generator/build.py)
        self.nominals = "declared"
        self.parameters: dict[str, Parameter] = {}
        self.outputs: list[Output] = []
        self.costs: list[CostIntegral] = []
        self.controllers: list = []
        self.non_smooth_times: list[NonSmoothTime] = []
        self._names: dict[str, str] = {}   # every name in the FMU -> what it is
        # what to draw (the draw_* methods; generator/visual.py)
        self.drawing = Drawing(f"model {name!r}")

    # ---- names ---------------------------------------------------------
    def _claim(self, name, what):
        """Take `name` for `what`: a valid name, not reserved, not used by anything else."""
        check_name(name, what)
        if name in self._names:
            raise ModelDefinitionError(
                f"{what} name {name!r} is already used by {_a(self._names[name])}")
        self._names[name] = what

    # ---- parameters ----------------------------------------------------
    def parameter(self, name: str, value: float, *, unit=None, description="",
                  positive=False, nonnegative=False, display_unit=None) -> sp.Symbol:
        """Declare a fixed parameter and return its symbol.

        Parameters
        ----------
        name : str
            The FMU parameter's name.
        value : float
            Its start value.
        unit : str, optional
            Its unit.
        description : str
            The FMU variable's description.
        positive, nonnegative : bool
            The value is physically meaningful only if > 0 (>= 0); the FMU
            refuses another at initialisation.
        display_unit : str, optional
            A unit for people, such as ``deg``.

        Returns
        -------
        sympy.Symbol
            The symbol to write expressions with; the `Parameter` record is
            ``model.parameters[name]``.
        """
        _check_texts(f"parameter {name!r}", unit=unit, description=description,
                     display_unit=display_unit)
        self._claim(name, "parameter")
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ModelDefinitionError(
                f"parameter {name!r}: value {value!r} is not a number") from None
        if not math.isfinite(value):
            raise ModelDefinitionError(f"parameter {name!r}: value {value} is not finite")
        if positive and value <= 0:
            raise ModelDefinitionError(
                f"parameter {name!r}: value {value} is not allowed, it must be positive")
        if nonnegative and value < 0:
            raise ModelDefinitionError(
                f"parameter {name!r}: value {value} is not allowed, it must be >= 0")
        symbol = sp.Symbol(name, real=True)
        self.parameters[name] = Parameter(name, symbol, value, unit, description,
                                          positive, nonnegative, display_unit)
        return symbol

    def design_variable(self, name, nominal=None, bounds=None, *, unit=None,
                        description="", positive=False, nonnegative=False,
                        display_unit=None) -> sp.Symbol:
        """Declare a design variable (a parameter with bounds and a nominal).

        Parameters
        ----------
        name : str or sympy.Symbol
            A new name, or the symbol/name of a parameter declared before,
            which is then promoted to a design variable.
        nominal : float, optional
            Its start value (required for a new name; for a promoted one it
            replaces the value).
        bounds : tuple of float
            (lower, upper), lower < upper, with the nominal inside.
        unit, description, positive, nonnegative, display_unit
            As for `parameter` (a new name only).

        Returns
        -------
        sympy.Symbol
            The parameter's symbol; the record is ``model.parameters[name]``.
        """
        existing = None
        if isinstance(name, sp.Symbol):
            existing = self.parameters.get(name.name)
            if existing is None or existing.symbol != name:
                kind = self._names.get(name.name, "undeclared symbol")
                raise ModelDefinitionError(
                    f"design variable {name.name!r} is not a parameter (it is {_a(kind)}); "
                    f"declare it with Model.parameter first or pass a new name")
        elif name in self.parameters:
            existing = self.parameters[name]
            given = [k for k, v in (("nominal", nominal), ("unit", unit),
                                    ("description", description), ("positive", positive),
                                    ("nonnegative", nonnegative), ("display_unit", display_unit))
                     if v not in (None, "", False)]
            if given:     # a second declaration of the name, not a promotion: say so
                raise ModelDefinitionError(
                    f"design variable {name!r}: a parameter {name!r} is declared already "
                    f"(value {existing.value:g}), and {', '.join(given)} would declare it "
                    f"again; to make that parameter a design variable pass only its bounds "
                    f"(design_variable({name!r}, bounds=...), or its symbol with a nominal), "
                    f"else choose another name")
        if bounds is None or len(bounds) != 2:
            raise ModelDefinitionError(
                f"design variable {getattr(name, 'name', name)!r}: bounds must be (lower, upper), got {bounds!r}")
        lower, upper = (float(b) for b in bounds)
        label = existing.name if existing else name
        if not lower < upper:
            raise ModelDefinitionError(
                f"design variable {label!r}: bounds ({lower}, {upper}) are not in increasing order")
        if existing is None:
            if nominal is None:
                raise ModelDefinitionError(f"design variable {label!r} needs a nominal value")
            symbol = self.parameter(name, nominal, unit=unit, description=description,
                                    positive=positive, nonnegative=nonnegative,
                                    display_unit=display_unit)
            existing = self.parameters[name]
        else:
            symbol = existing.symbol
            if nominal is not None:
                existing.value = float(nominal)
        nominal = existing.value
        if not lower <= nominal <= upper:
            raise ModelDefinitionError(
                f"design variable {label!r}: nominal {nominal} is outside its bounds [{lower}, {upper}]")
        existing.is_design_variable = True
        existing.bounds = (lower, upper)
        existing.nominal = nominal
        self._names[existing.name] = "design variable"
        return symbol

    @property
    def design_variables(self) -> list[Parameter]:
        """The design variables, `Parameter` records in the order declared."""
        return [p for p in self.parameters.values() if p.is_design_variable]

    # ---- outputs and costs ---------------------------------------------
    def output(self, name, expr, *, unit=None, description="", nominal=None, differentiate=True):
        """Declare an output: an expression of states, parameters and time.

        Parameters
        ----------
        name : str
            The FMU variable's name.
        expr : expression
            What it computes.
        unit : str, optional
            Its unit.
        description : str
            The FMU variable's description.
        nominal : float, optional
            Its typical magnitude, the FMU variable's nominal (and its
            sensitivities' nominal(output) / nominal(p)); None: not declared.
        differentiate : bool
            False: no sensitivity outputs.

        Returns
        -------
        Output
            The output declared.
        """
        if nominal is not None:
            nominal = _positive(nominal, f"output {name!r}: nominal")
        _check_texts(f"output {name!r}", unit=unit, description=description)
        self._claim(name, "output")
        output = Output(name, _as_expr(expr, f"output {name!r}"), unit, description, nominal,
                        differentiate)
        self.outputs.append(output)
        return output

    def cost(self, name, integrand, *, unit=None, description="", nominal=1.0):
        """Declare a cost integral J = int integrand dt; J becomes a state.

        Parameters
        ----------
        name : str
            The name of J in the FMU.
        integrand : expression
            A scalar expression (a 1x1 matrix is accepted).
        unit : str, optional
            The unit of J.
        description : str
            The FMU variable's description.
        nominal : float
            The typical magnitude of J.

        Returns
        -------
        CostIntegral
            The cost integral declared.
        """
        _check_texts(f"cost {name!r}", unit=unit, description=description)
        self._claim(name, "cost")
        if isinstance(integrand, (sp.MatrixBase, list, tuple)):
            shape = getattr(integrand, "shape", (len(integrand),))
            if shape not in ((1, 1), (1,)):
                raise ModelDefinitionError(
                    f"cost {name!r}: the integrand must be a scalar expression, got shape {shape}")
            integrand = sp.Matrix(integrand)[0]
        cost = CostIntegral(name, _as_expr(integrand, f"cost {name!r}"), unit, description,
                            float(nominal))
        self.costs.append(cost)
        return cost

    def add_controller(self, controller):
        """Attach a controller block; its states join the FMU state.

        Parameters
        ----------
        controller : PDController or StateSpaceController
            The block.

        Returns
        -------
        PDController or StateSpaceController
            `controller` itself, so that ``ctrl = m.add_controller(...)`` reads its outputs.
        """
        for state in controller.states:
            self._claim(state.name, "controller state")
            _check_texts(f"controller state {state.name!r}", unit=state.unit,
                         description=state.description)
        self.controllers.append(controller)
        return controller

    def non_smooth_time(self, time, *, description=""):
        """Declare a time at which an input or a reference is not smooth.

        A reference that starts or stops moving (`quintic_blend`: its jerk
        jumps there), a step input, a switched gain: the trajectories stay
        continuous but their derivatives in time, and their derivatives with
        respect to a parameter that moves the time, do not.  The FMU lists the
        declared times (modelDescription.xml, vendor annotation of the tool
        ``codesign-fmi``), and ``codesign check`` skips the output points next
        to them.  A time declared twice is kept once.

        Parameters
        ----------
        time : expression
            The time, in s: a number or an expression of parameters (such as
            ``tf`` or ``tf / 2``), using only + - * / ** and the functions of
            `NON_SMOOTH_TIME_FUNCTIONS`.
        description : str
            What is not smooth there (written to the FMU).

        Returns
        -------
        NonSmoothTime
            The time declared (or the one declared before with the same
            expression).

        Raises
        ------
        ModelDefinitionError
            If `time` depends on something other than parameters (time, a
            state), uses another function, or is not a finite real number at
            the parameters' values.

        Examples
        --------
        >>> m = LagrangianModel("switch", stop_time=2.0)
        >>> t_on = m.parameter("t_on", 0.5, unit="s")
        >>> m.non_smooth_time(t_on, description="the force switches on").expr
        t_on
        """
        expr = _as_expr(time, "non-smooth time")
        _check_texts(f"non-smooth time {expr}", description=description)
        params = {p.symbol for p in self.parameters.values()}
        others = sorted(str(s) for s in expr.free_symbols if s not in params)
        if others:
            raise ModelDefinitionError(
                f"non-smooth time {expr}: it may depend on parameters only, but uses "
                f"{', '.join(others)} (time, states and undeclared symbols are not allowed)")
        functions = sorted({type(f).__name__ for f in expr.atoms(sp.Function)}
                           - set(NON_SMOOTH_TIME_FUNCTIONS))
        if functions:
            raise ModelDefinitionError(
                f"non-smooth time {expr}: function(s) {', '.join(functions)} not allowed; "
                f"allowed: {', '.join(NON_SMOOTH_TIME_FUNCTIONS)}")
        value = expr.xreplace({p.symbol: p.value for p in self.parameters.values()})
        try:
            value = complex(value)
        except (TypeError, ValueError):
            value = complex("nan")
        if not (math.isfinite(value.real) and value.imag == 0):
            raise ModelDefinitionError(
                f"non-smooth time {expr}: it is {value} at the parameters' values, not a "
                f"finite real number of seconds")
        for declared in self.non_smooth_times:
            if declared.expr == expr:
                return declared
        declared = NonSmoothTime(expr, description)
        self.non_smooth_times.append(declared)
        return declared

    # ---- drawing ---------------------------------------------------------
    # What the FMU's visual description (resources/visual.json) draws, from
    # outputs visual.<point>.x/y computed in C.  A point is the name of one
    # declared with draw_point, or an (x, y) pair of expressions of the
    # coordinates, parameters and time, in m; a size is a number of metres
    # (None: a default from the declared pose's size).  A multibody model is
    # drawn from its bodies without these; what they declare is added.
    def draw_point(self, name, position):
        """Declare a named point of the drawing.

        Parameters
        ----------
        name : str
            Its name (a letter, then letters, digits or ``_``); the FMU
            outputs ``visual.<name>.x`` and ``visual.<name>.y``.
        position : 2-sequence of expressions
            (x, y), in m: expressions of the coordinates, parameters and time.

        Returns
        -------
        str
            `name`, to pass to the other ``draw_*`` methods.

        Examples
        --------
        >>> m = LagrangianModel("cart")
        >>> x, dx = m.coordinate("x", unit="m")
        >>> m.draw_point("cart", (x, 0))
        'cart'
        >>> m.draw_block("cart", "cart", width=0.3, height=0.15)
        """
        return self.drawing.point(name, position)

    def draw_rod(self, body, from_, to, width=None):
        """Draw a rod (a bar) between two points: a body of the mechanism.

        A rod whose end points depend on a parameter follows the design: a
        rod from ``(0, 0)`` to ``(L sin(theta), L cos(theta))`` has length L.

        Parameters
        ----------
        body : str
            The body's name, written in the JSON.
        from_, to : str or 2-sequence
            Its end points.
        width : float, optional
            Its width, in m.
        """
        self.drawing.rod(body, from_, to, width)

    def draw_block(self, body, center, width=None, height=None, angle=0):
        """Draw a block (a rectangle): a slider, a cart.

        Parameters
        ----------
        body : str
            The body's name.
        center : str or 2-sequence
            Its centre.
        width, height : float, optional
            Its size, in m, along its own axes.
        angle : float or expression
            Its rotation, in rad: a number, or an expression (then one more
            output, ``visual.<body>.angle``).
        """
        self.drawing.block(body, center, width, height, angle)

    def draw_circle(self, label, center, radius=None):
        """Draw a circle: a pin, a point mass.

        Parameters
        ----------
        label : str
            What it is, written in the JSON.
        center : str or 2-sequence
            Its centre.
        radius : float, optional
            Its radius, in m.
        """
        self.drawing.circle(label, center, radius)

    def draw_polygon(self, body, points):
        """Draw a body's outline, a polygon through three or more points.

        Parameters
        ----------
        body : str
            The body's name.
        points : list of str or 2-sequence
            Its corners, in order.
        """
        self.drawing.polygon(body, points)

    def draw_spring(self, from_, to):
        """Draw a spring between two points.

        Parameters
        ----------
        from_, to : str or 2-sequence
            Its attachment points.
        """
        self.drawing.spring(from_, to)

    def draw_damper(self, from_, to):
        """Draw a damper between two points.

        Parameters
        ----------
        from_, to : str or 2-sequence
            Its attachment points.
        """
        self.drawing.damper(from_, to)

    def draw_ground(self, *points):
        """Draw the ground: a hatched line through two or more fixed points.

        Parameters
        ----------
        *points : str or 2-sequence
            The points, in order (expressions of parameters: they do not move).
        """
        self.drawing.ground(list(points))

    def draw_path(self, point, label):
        """Ask a player to trace a point's path (an end effector's).

        Parameters
        ----------
        point : str or 2-sequence
            The point.
        label : str
            What it is, written in the JSON.
        """
        self.drawing.path(point, label)

    # ---- helpers for the formulations ----------------------------------
    def state_symbols(self) -> list:
        """The mechanical part's state symbols, positions first, then velocities.

        Returns
        -------
        list of sympy.Symbol
            The states, in the order of the FMU's state vector.
        """
        raise NotImplementedError

    def stop_time_value(self) -> float:
        """The stop time as a number, in s, the start value of its parameter if it has one.

        Returns
        -------
        float
            The default experiment's stop time.
        """
        if isinstance(self.stop_time, sp.Symbol):
            return self.parameters[self.stop_time.name].value
        return float(self.stop_time)


class LagrangianModel(Model):
    """A mechanism in generalized coordinates: T(q, dq), V(q), Q_nc(q, dq, t).

    Equations follow from Lagrange's equations (thesis eq. 2.19):
    d/dt(dL/d dq) - dL/dq = Q_nc, assembled to M(q) ddq = f(q, dq, t).
    Declare the coordinates with `coordinate`, then the energies and the
    non-conservative forces.

    Parameters
    ----------
    name : str
        The model's name (see `Model`).
    description : str
        The FMU's description.
    **kwargs
        ``start_time``, ``stop_time``, ``tolerance``, as for `Model`.

    Examples
    --------
    A mass on a spring, pushed by a constant force ``F``:

    >>> from codesign.generator import LagrangianModel
    >>> m = LagrangianModel("oscillator")
    >>> k = m.parameter("k", 4.0, unit="N/m", positive=True)
    >>> F = m.parameter("F", 1.0, unit="N")
    >>> x, dx = m.coordinate("x", unit="m")
    >>> m.set_kinetic_energy(dx**2 / 2)
    >>> m.set_potential_energy(k * x**2 / 2)
    >>> m.add_generalized_force(x, F)
    >>> m.state_symbols()
    [x, dx]
    """

    formulation = "lagrange"

    def __init__(self, name, description="", **kwargs):
        super().__init__(name, description, **kwargs)
        self.coordinates: list[Coordinate] = []
        self.kinetic_energy = sp.Integer(0)
        self.potential_energy = sp.Integer(0)
        self.generalized_forces: dict = {}

    def coordinate(self, name, *, velocity=None, initial=0, initial_velocity=0, unit=None,
                   velocity_unit=None, description="", nominal=1.0, velocity_nominal=1.0):
        """Declare a generalized coordinate and its velocity, both states.

        Parameters
        ----------
        name : str
            The coordinate's name in the FMU.
        velocity : str, optional
            The velocity's name; default ``d<name>``.
        initial, initial_velocity : expression
            The initial values, expressions of parameters.
        unit : str, optional
            The coordinate's unit.
        velocity_unit : str, optional
            The velocity's unit; default ``<unit>/s``.
        description : str
            The FMU variable's description.
        nominal, velocity_nominal : float
            Their typical magnitudes.

        Returns
        -------
        Coordinate
            The coordinate declared; it unpacks as its symbols,
            ``q, dq = m.coordinate("q")``.
        """
        velocity = velocity or f"d{name}"
        _check_texts(f"coordinate {name!r}", unit=unit, velocity_unit=velocity_unit,
                     description=description)
        self._claim(name, "coordinate")
        self._claim(velocity, "velocity")
        q = sp.Symbol(name, real=True)
        dq = sp.Symbol(velocity, real=True)
        if velocity_unit is None and unit is not None:
            velocity_unit = f"{unit}/s"
        coordinate = Coordinate(
            name, q, velocity, dq, _as_expr(initial, f"initial value of {name!r}"),
            _as_expr(initial_velocity, f"initial velocity of {name!r}"), unit, velocity_unit,
            description, float(nominal), float(velocity_nominal))
        self.coordinates.append(coordinate)
        return coordinate

    def set_kinetic_energy(self, T):
        """Set the kinetic energy T(q, dq), in J.

        Parameters
        ----------
        T : expression
            An expression of the coordinates, their velocities and parameters.

        Raises
        ------
        ModelDefinitionError
            If `T` is not a SymPy expression.
        """
        self.kinetic_energy = _as_expr(T, "kinetic energy")

    def set_potential_energy(self, V):
        """Set the potential energy V(q), in J (gravity, springs).

        Parameters
        ----------
        V : expression
            An expression of the coordinates and parameters.

        Raises
        ------
        ModelDefinitionError
            If `V` is not a SymPy expression.
        """
        self.potential_energy = _as_expr(V, "potential energy")

    def add_generalized_force(self, coordinate, Q):
        """Add a non-conservative generalized force acting on `coordinate`.

        Forces on the same coordinate add up.

        Parameters
        ----------
        coordinate : sympy.Symbol
            A coordinate's symbol q.
        Q : expression
            The generalized force, in N for a length, N.m for an angle; an
            expression of states, parameters, time and controller outputs.

        Raises
        ------
        ModelDefinitionError
            If `coordinate` is not a coordinate of the model.
        """
        names = {c.symbol: c for c in self.coordinates}
        if coordinate not in names:
            raise ModelDefinitionError(
                f"generalized force on {coordinate!r}: not a coordinate of the model "
                f"(coordinates: {', '.join(c.name for c in self.coordinates)})")
        self.generalized_forces[coordinate] = (
            self.generalized_forces.get(coordinate, 0) + _as_expr(Q, f"force on {coordinate}"))

    def add_force(self, force, point):
        """Add a force acting along a scalar position, by its virtual work.

        `force` acts along the position expression `point` (such as
        ``x1 = L sin theta``); F * d(point)/dq is added to each coordinate's
        generalized force.

        Parameters
        ----------
        force : expression
            The force F, in N.
        point : expression
            The position it acts along, an expression of the coordinates, in m.
        """
        force = _as_expr(force, "force")
        point = _as_expr(point, "point of application")
        for c in self.coordinates:
            self.add_generalized_force(c.symbol, force * sp.diff(point, c.symbol))

    def velocity_of(self, expr):
        """Total time derivative of a position expression along the motion.

        Parameters
        ----------
        expr : expression
            An expression of the coordinates, parameters and time.

        Returns
        -------
        sympy.Expr
            d(expr)/dt = sum of d(expr)/dq * dq, plus its explicit time derivative.
        """
        expr = _as_expr(expr, "position")
        return sum((sp.diff(expr, c.symbol) * c.velocity for c in self.coordinates),
                   sp.diff(expr, self.time))

    def state_symbols(self):
        """The coordinates, then their velocities.

        Returns
        -------
        list of sympy.Symbol
            q1, ..., qn, dq1, ..., dqn.
        """
        return [c.symbol for c in self.coordinates] + [c.velocity for c in self.coordinates]


def quintic_blend(t, t0, t1, y0, y1, *, model=None):
    """Rest-to-rest quintic from y0 at t0 to y1 at t1, held constant outside [t0, t1].

    Its velocity and acceleration are zero at both ends: a smooth reference
    trajectory for a controller.  Its jerk jumps at t0 and t1; given the
    model, it declares both as the model's non-smooth times
    (`Model.non_smooth_time`).

    Parameters
    ----------
    t : sympy.Symbol
        Time (``model.time``), in s.
    t0, t1 : expression
        The start and the end of the move, in s, t0 < t1.
    y0, y1 : expression
        The values before and after the move.
    model : Model, optional
        The model the profile is for: t0 and t1 become its non-smooth times.

    Returns
    -------
    sympy.Piecewise
        y(t).

    Examples
    --------
    >>> import sympy as sp
    >>> t = sp.Symbol("t")
    >>> y = quintic_blend(t, 0, 2, 0, 1)
    >>> [y.subs(t, v) for v in (-1, 1, 3)]
    [0, 1/2, 1]
    >>> m = LagrangianModel("move", stop_time=3.0)
    >>> tf = m.parameter("tf", 2.0, unit="s")
    >>> y = quintic_blend(m.time, 0, tf, 0, 1, model=m)
    >>> [n.expr for n in m.non_smooth_times]
    [0, tf]
    """
    if model is not None:
        model.non_smooth_time(t0, description="a quintic_blend move starts (its jerk jumps)")
        model.non_smooth_time(t1, description="a quintic_blend move ends (its jerk jumps)")
    s = (t - t0) / (t1 - t0)
    poly = y0 + (y1 - y0) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    return sp.Piecewise((y0, t <= t0), (poly, t < t1), (y1, True))
