"""Controller blocks (thesis 2.4-2.5): PD and a generic linear state space.

A controller reads measured signals y (expressions of the plant states and
time) and produces output signals u (expressions, used by the model in its
forces).  A dynamic controller has states xc that join the FMU state:

    dxc/dt = Ac xc + Bc y,      u = Cc xc + Dc y

The matrix entries may be numbers, parameters or design variables.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import sympy as sp

from .errors import ModelDefinitionError


@dataclass
class ControllerState:
    name: str
    symbol: sp.Symbol
    initial: sp.Expr
    derivative: sp.Expr
    nominal: float = 1.0
    unit: Optional[str] = None
    description: str = ""


class PDController:
    """u = kp * e + kd * de; stateless."""

    def __init__(self, name, *, kp, kd, error, error_rate):
        self.name = name
        self.kp, self.kd = sp.sympify(kp), sp.sympify(kd)
        self.error, self.error_rate = sp.sympify(error), sp.sympify(error_rate)
        self.states: list[ControllerState] = []
        self.outputs = [self.kp * self.error + self.kd * self.error_rate]

    @property
    def output(self):
        return self.outputs[0]


STRUCTURES = ("full", "controllable", "observable", "strictly-proper")


def _differs(entry, expected):
    return sp.simplify(sp.sympify(entry) - expected) != 0


def _structure_problems(structure, A, B, C, D):
    """What breaks the declared structure, entry by entry (the companion forms
    of controllable_canonical and observable_canonical; Dc = 0)."""
    n = A.shape[0]
    problems = []
    if structure == "strictly-proper":
        problems += [f"a strictly proper controller needs Dc = 0, but Dc[{i}, {j}] = {D[i, j]}"
                     for i in range(D.shape[0]) for j in range(D.shape[1]) if D[i, j] != 0]
    if structure not in ("controllable", "observable"):
        return problems
    if B.shape[1] != 1 or C.shape[0] != 1:
        return [f"structure {structure!r} is a single-input single-output form, but the "
                f"controller has {B.shape[1]} input(s) and {C.shape[0]} output(s)"]
    unit = [1 if k == n - 1 else 0 for k in range(n)]
    if structure == "controllable":
        # Ac: ones on the superdiagonal of the first n - 1 rows, the last row free; Bc = e_n
        problems += [f"structure 'controllable' needs Ac[{i}, {j}] = {int(j == i + 1)} (the "
                     f"companion form: ones above the diagonal, the last row free), got {A[i, j]}"
                     for i in range(n - 1) for j in range(n) if _differs(A[i, j], int(j == i + 1))]
        problems += [f"structure 'controllable' needs Bc = [0, ..., 0, 1]^T, but Bc[{i}, 0] = "
                     f"{B[i, 0]}" for i in range(n) if _differs(B[i, 0], unit[i])]
    else:
        # Ao = Ac^T: ones below the diagonal of the first n - 1 columns, the last column free
        problems += [f"structure 'observable' needs Ac[{i}, {j}] = {int(i == j + 1)} (the "
                     f"companion form: ones below the diagonal, the last column free), got "
                     f"{A[i, j]}"
                     for i in range(n) for j in range(n - 1) if _differs(A[i, j], int(i == j + 1))]
        problems += [f"structure 'observable' needs Cc = [0, ..., 0, 1], but Cc[0, {j}] = "
                     f"{C[0, j]}" for j in range(n) if _differs(C[0, j], unit[j])]
    return problems


class StateSpaceController:
    """Generic linear controller of any order, SISO or MIMO.

    `structure` declares the form of the matrices, and the constructor checks
    it entry by entry: ``full`` (any entries), ``controllable`` (SISO companion
    form: Ac with ones above the diagonal and a free last row, Bc = [0 .. 0 1]^T),
    ``observable`` (its dual: Ac with ones below the diagonal and a free last
    column, Cc = [0 .. 0 1]); build those two with the class methods;
    ``strictly-proper`` (Dc = 0).
    """

    def __init__(self, name, *, inputs, A, B, C, D=None, structure="full",
                 state_names=None, initial=None, state_nominals=None, state_unit=None):
        if structure not in STRUCTURES:
            raise ModelDefinitionError(
                f"controller {name!r}: structure {structure!r} is unknown; "
                f"allowed: {', '.join(STRUCTURES)}")
        self.name = name
        self.structure = structure
        self.inputs = [sp.sympify(y) for y in (inputs if isinstance(inputs, (list, tuple)) else [inputs])]
        A, B, C = sp.Matrix(A), sp.Matrix(B), sp.Matrix(C)
        n, m = A.shape[0], len(self.inputs)
        if D is None:
            D = sp.zeros(C.shape[0], m)
        D = sp.Matrix(D)
        problems = []
        if A.shape != (n, n):
            problems.append(f"Ac must be square, got {A.shape}")
        if B.shape != (n, m):
            problems.append(f"Bc must be {n}x{m} ({n} states, {m} inputs), got {B.shape}")
        if C.shape[1] != n:
            problems.append(f"Cc must have {n} columns, got {C.shape}")
        if D.shape != (C.shape[0], m):
            problems.append(f"Dc must be {C.shape[0]}x{m}, got {D.shape}")
        if not problems:
            problems += _structure_problems(structure, A, B, C, D)
        if problems:
            raise ModelDefinitionError([f"controller {name!r}: {p}" for p in problems])
        self.A, self.B, self.C, self.D = A, B, C, D
        names = state_names or [f"{name}{i + 1}" for i in range(n)]
        if len(names) != n:
            raise ModelDefinitionError(
                f"controller {name!r}: {len(names)} state names given for {n} states")
        initial = [0] * n if initial is None else list(initial)
        nominals = [1.0] * n if state_nominals is None else [float(v) for v in state_nominals]
        if len(initial) != n or len(nominals) != n:
            raise ModelDefinitionError(
                f"controller {name!r}: initial values and nominals need {n} entries each")
        symbols = [sp.Symbol(s, real=True) for s in names]
        xc = sp.Matrix(symbols)
        y = sp.Matrix(self.inputs)
        dxc = A * xc + B * y if n else sp.zeros(0, 1)
        self.states = [ControllerState(names[i], symbols[i], sp.sympify(initial[i]), dxc[i],
                                       nominals[i], state_unit,
                                       f"state {i + 1} of controller {name}")
                       for i in range(n)]
        u = C * xc + D * y
        self.outputs = list(u)

    @property
    def output(self):
        if len(self.outputs) != 1:
            raise ModelDefinitionError(
                f"controller {self.name!r} has {len(self.outputs)} outputs; use .outputs[i]")
        return self.outputs[0]

    @classmethod
    def controllable_canonical(cls, name, *, input, denominator, numerator, feedthrough=0, **kw):
        """Transfer function (c_n s^(n-1) + ... + c_1) / (s^n + a_n s^(n-1) + ... + a_1) + d.

        ``denominator = [a_1, ..., a_n]``, ``numerator = [c_1, ..., c_n]``:
        Ac = [[0, 1, 0..], ..., [-a_1, ..., -a_n]], Bc = [0, ..., 0, 1]^T,
        Cc = [c_1, ..., c_n], Dc = [d].
        """
        n = len(denominator)
        if len(numerator) != n:
            raise ModelDefinitionError(
                f"controller {name!r}: numerator needs {n} coefficients like the denominator, "
                f"got {len(numerator)}")
        A = sp.zeros(n, n)
        for i in range(n - 1):
            A[i, i + 1] = 1
        for j in range(n):
            A[n - 1, j] = -sp.sympify(denominator[j])
        B = sp.zeros(n, 1)
        B[n - 1] = 1
        C = sp.Matrix([list(numerator)])
        return cls(name, inputs=[input], A=A, B=B, C=C, D=[[feedthrough]],
                   structure="controllable", **kw)

    @classmethod
    def observable_canonical(cls, name, *, input, denominator, numerator, feedthrough=0, **kw):
        """The same transfer function as `controllable_canonical`, in the dual
        (observable) form: Ao = Ac^T, Bo = Cc^T, Co = Bc^T."""
        ctrl = cls.controllable_canonical(name, input=input, denominator=denominator,
                                          numerator=numerator, feedthrough=feedthrough)
        return cls(name, inputs=[input], A=ctrl.A.T, B=ctrl.C.T, C=ctrl.B.T, D=ctrl.D,
                   structure="observable", **kw)
