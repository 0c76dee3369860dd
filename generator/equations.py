"""The closed-loop equations every formulation is reduced to.

A `FirstOrderSystem` is an ODE in a linearly implicit form that the C code
evaluates without ever inverting a matrix symbolically:

    A(x, t, p) z = b(x, t, p)          solved numerically each evaluation
    dx/dt      = g(x, z, t, p)

where z are the "solved unknowns": the accelerations of the Lagrangian form
(A = M, the mass matrix) or accelerations and multipliers of the multibody
form (A = the KKT matrix).  Outputs are h(x, z, t, p).
`codesign.generator.closed_loop.build_system` builds it from a model;
`codesign.generator.sensitivity.add_sensitivities` adds the sensitivity equations.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import sympy as sp

from .errors import ModelDefinitionError
from .model import Parameter

__all__ = ["MechanicalPart", "State", "OutputVariable", "FirstOrderSystem"]


@dataclass
class MechanicalPart:
    """What a formulation derives from a model description, the description left as declared.

    The mechanical states, the linear system A z = b of the solved unknowns,
    and, for the multibody form, what the closed loop, the outputs and the
    consistent initialisation need.

    Parameters
    ----------
    states : list of State
        The coordinates, then the velocities.
    unknowns : list of sympy.Symbol
        z: the accelerations (and the multipliers of the multibody form).
    unknown_names : list of str
        Their names, for messages (``ddtheta``, ``lambda_3``).
    system_matrix : sympy.Matrix
        A, of the states, parameters and time.
    system_rhs : sympy.Matrix
        b.
    system_matrix_name : str
        What A is, for messages: ``"mass matrix"``, ``"KKT matrix"``.
    elimination : dict
        {symbol: expression}: coordinates fixed by trivial constraints, and
        multipliers used in outputs and costs, as the expressions that replace
        them everywhere else.
    constraints : ConstraintInfo, optional
        Multibody only: the constraints, for the consistent initialisation.
    reduced_coordinates : list of int, optional
        Minimal form only: the indices of the independent coordinates.
    kkt_blocks : tuple of int, optional
        (n, m) when the KKT system can be solved through the Schur complement
        of a diagonal mass matrix.
    multipliers : list of tuple
        (ConstraintRow, unknown) pairs: each constraint row's multiplier.
    velocity_constraints : list of sympy.Expr
        Phi_q dq + Phi_t, one per constraint row.
    """
    states: list                       # State, coordinates then velocities
    unknowns: list                     # z
    unknown_names: list
    system_matrix: sp.Matrix           # A
    system_rhs: sp.Matrix              # b
    system_matrix_name: str            # "mass matrix", "KKT matrix"
    # coordinates fixed by trivial constraints, and multipliers used in outputs and
    # costs, as the expressions that replace them everywhere else
    elimination: dict = field(default_factory=dict)
    constraints: Optional[object] = None          # multibody: a ConstraintInfo
    reduced_coordinates: Optional[list] = None    # minimal form: the independent ones
    kkt_blocks: Optional[tuple] = None            # (n, m) when the Schur solve applies
    multipliers: list = field(default_factory=list)    # (ConstraintRow, unknown)
    velocity_constraints: list = field(default_factory=list)   # Phi_q dq + Phi_t


@dataclass
class State:
    """A state x of the FMU with its initial value and its derivative dx/dt.

    Parameters
    ----------
    name : str
        The FMU variable's name.
    symbol : sympy.Symbol
        x.
    initial : sympy.Expr
        x at the start time, an expression of parameters and the start time.
    derivative : sympy.Expr
        dx/dt, of states, solved unknowns, time and parameters.
    nominal : float
        Its typical magnitude.
    unit : str, optional
        Its unit.
    description : str
        The FMU variable's description.
    is_output : bool
        True: the FMU also reports the state as an output.
    """
    name: str
    symbol: sp.Symbol
    initial: sp.Expr          # of parameters and the start time
    derivative: sp.Expr       # of states, solved unknowns, time, parameters
    nominal: float
    unit: Optional[str] = None
    description: str = ""
    is_output: bool = True


@dataclass
class OutputVariable:
    """An output y = h(x, z, t, p) of the FMU.

    Parameters
    ----------
    name : str
        The FMU variable's name.
    expr : sympy.Expr
        h, of states, solved unknowns, time and parameters.
    nominal : float, optional
        Its typical magnitude; None: none is declared in the FMU.
    unit : str, optional
        Its unit.
    description : str
        The FMU variable's description.
    differentiate : bool
        False: the FMU has no sensitivity outputs of it.
    """
    name: str
    expr: sp.Expr             # of states, solved unknowns, time, parameters
    nominal: Optional[float] = 1.0   # None: not declared (no nominal in the FMU)
    unit: Optional[str] = None
    description: str = ""
    differentiate: bool = True


@dataclass
class FirstOrderSystem:
    """The closed-loop equations of a model: A z = b, dx/dt = g(x, z, t, p).

    Parameters
    ----------
    name, description : str
        The model's name and description.
    formulation : str
        ``"lagrange"`` or ``"multibody"``.
    time : sympy.Symbol
        t.
    parameters : list of Parameter
        Every parameter, design variables included.
    states : list of State
        Mechanical states, then controller states, then cost integrals.
    unknowns : list of sympy.Symbol
        z.
    unknown_names : list of str
        Their names, for messages (``ddtheta``, ``lambda_3``).
    system_matrix : sympy.Matrix
        A.
    system_rhs : sympy.Matrix
        b.
    system_matrix_name : str
        What A is: ``"mass matrix"``, ``"KKT matrix"``.
    outputs : list of OutputVariable
        The outputs.
    start_time, stop_time : float
        The default experiment, in s.
    tolerance : float
        Its relative tolerance.
    stop_time_parameter : str, optional
        The parameter the stop time is, if any.
    constraints : ConstraintInfo, optional
        Multibody: what the consistent initialisation needs.
    reduced_coordinates : list of int, optional
        Minimal-coordinate form: the indices (among the coordinates) of the
        independent ones; only they, their velocities and the non-mechanical
        states are FMU states.
    kkt_blocks : tuple of int, optional
        (n, m) of a multibody KKT matrix [M Phi_q^T; Phi_q 0] with a diagonal,
        nonsingular M, so that the C code can solve through the Schur
        complement of M.
    """
    name: str
    description: str
    formulation: str
    time: sp.Symbol
    parameters: list[Parameter]
    states: list[State]
    unknowns: list[sp.Symbol]          # z
    unknown_names: list[str]           # for messages ("ddtheta", "lambda_3")
    system_matrix: sp.Matrix           # A
    system_rhs: sp.Matrix              # b
    system_matrix_name: str            # "mass matrix", "KKT matrix"
    outputs: list[OutputVariable]
    start_time: float
    stop_time: float
    tolerance: float
    stop_time_parameter: Optional[str] = None    # the parameter the stop time is, if any
    constraints: Optional[object] = None   # multibody: what consistent initialisation needs
    # minimal-coordinate form: indices (among the coordinates) of the independent ones;
    # only they, their velocities and the non-mechanical states are FMU states
    reduced_coordinates: Optional[list] = None
    # multibody KKT matrix [M Phi_q^T; Phi_q 0] with a diagonal, nonsingular M:
    # (n, m), so the C code can solve through the Schur complement of M
    kkt_blocks: Optional[tuple] = None

    def kept_model_states(self):
        """The indices of the model states that are FMU states.

        Returns
        -------
        list of int
            Every index, but for the dependent coordinates and velocities of
            the minimal form.
        """
        if self.reduced_coordinates is None:
            return list(range(len(self.states)))
        n = len(self.constraints.coordinates)
        ind = list(self.reduced_coordinates)
        return ind + [n + i for i in ind] + list(range(2 * n, len(self.states)))

    @property
    def state_symbols(self):
        """The symbols of the states, in order."""
        return [s.symbol for s in self.states]

    @property
    def parameter_symbols(self):
        """The symbols of the parameters, in order."""
        return [p.symbol for p in self.parameters]

    def check_symbols(self):
        """Check that every expression uses only known symbols, and list all offenders.

        Raises
        ------
        ModelDefinitionError
            One problem per offending place (an initial value, a derivative,
            A, b or an output) and its undefined symbols.
        """
        params = set(self.parameter_symbols)
        states = set(self.state_symbols)
        z = set(self.unknowns)
        t = {self.time}
        problems = []

        def check(expr, allowed, where):
            unknown = sorted((s.name for s in sp.sympify(expr).free_symbols - allowed))
            if unknown:
                problems.append(f"{where} uses undefined symbol(s) {', '.join(unknown)}")

        for s in self.states:
            check(s.initial, params | t, f"the initial value of state {s.name!r}")
            check(s.derivative, params | states | z | t, f"the derivative of state {s.name!r}")
        for i, e in enumerate(self.system_matrix):
            check(e, params | states | t, f"the {self.system_matrix_name}")
        for e in self.system_rhs:
            check(e, params | states | t, "the equations of motion")
        for o in self.outputs:
            check(o.expr, params | states | z | t, f"output {o.name!r}")
        if problems:
            # one message per offending place, all at once
            raise ModelDefinitionError(sorted(set(problems), key=problems.index))
