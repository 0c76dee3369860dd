"""The closed-loop equations every formulation is reduced to.

A `FirstOrderSystem` is an ODE in a linearly implicit form that the C code
evaluates without ever inverting a matrix symbolically:

    A(x, t, p) z = b(x, t, p)          solved numerically each evaluation
    dx/dt      = g(x, z, t, p)

where z are the "solved unknowns": the accelerations of the Lagrangian form
(A = M, the mass matrix) or accelerations and multipliers of the multibody
form (A = the KKT matrix).  Outputs are h(x, z, t, p).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import sympy as sp

from .errors import ModelDefinitionError
from .model import Parameter


@dataclass
class MechanicalPart:
    """What a formulation derives from a model description (the description
    itself is left as declared): the mechanical states, the linear system
    A z = b of the solved unknowns, and, for the multibody form, what the
    closed loop, the outputs and the consistent initialisation need."""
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
    name: str
    expr: sp.Expr             # of states, solved unknowns, time, parameters
    nominal: Optional[float] = 1.0   # None: not declared (no nominal in the FMU)
    unit: Optional[str] = None
    description: str = ""
    differentiate: bool = True


@dataclass
class FirstOrderSystem:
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
        """Indices of the model states that are FMU states."""
        if self.reduced_coordinates is None:
            return list(range(len(self.states)))
        n = len(self.constraints.coordinates)
        ind = list(self.reduced_coordinates)
        return ind + [n + i for i in ind] + list(range(2 * n, len(self.states)))

    @property
    def state_symbols(self):
        return [s.symbol for s in self.states]

    @property
    def parameter_symbols(self):
        return [p.symbol for p in self.parameters]

    def check_symbols(self):
        """Every expression may only use known symbols: gather all offenders."""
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
