"""Controller blocks (thesis 2.4-2.5): PD and a generic linear state space.

A controller reads measured signals y (expressions of the plant states and
time) and produces output signals u (expressions, used by the model in its
forces).  A dynamic controller has states xc that join the FMU state:

    dxc/dt = Ac xc + Bc y,      u = Cc xc + Dc y

The matrix entries may be numbers, parameters or design variables.  Attach a
block to a model with `Model.add_controller`; its outputs are expressions to
use in the forces.

Examples
--------
A PI controller, 1/s (kp s + ki), of the position error of a cart:

>>> import sympy as sp
>>> x, kp, ki = sp.symbols("x kp ki")
>>> pi = StateSpaceController.controllable_canonical(
...     "pi", input=1 - x, denominator=[0], numerator=[ki], feedthrough=kp)
>>> [s.name for s in pi.states], pi.output
(['pi1'], ki*pi1 + kp*(1 - x))
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import sympy as sp

from .errors import ModelDefinitionError
from .names import check_name, check_text

__all__ = ["ControllerState", "PDController", "StateSpaceController"]


@dataclass
class ControllerState:
    """A state xc of a controller block, an FMU state.

    Parameters
    ----------
    name : str
        The FMU variable's name.
    symbol : sympy.Symbol
        xc.
    initial : sympy.Expr
        Its initial value, an expression of parameters.
    derivative : sympy.Expr
        dxc/dt.
    nominal : float
        Its typical magnitude.
    unit : str, optional
        Its unit.
    description : str
        The FMU variable's description.
    """
    name: str
    symbol: sp.Symbol
    initial: sp.Expr
    derivative: sp.Expr
    nominal: float = 1.0
    unit: Optional[str] = None
    description: str = ""


class PDController:
    """A proportional-derivative controller, u = kp * e + kd * de; stateless.

    Parameters
    ----------
    name : str
        The block's name.
    kp, kd : expression
        The gains: numbers, parameters or design variables.
    error : expression
        e, such as ``reference - x``.
    error_rate : expression
        de/dt, such as ``-dx`` (pass the velocity: no derivative is taken).

    Examples
    --------
    >>> import sympy as sp
    >>> x, dx, kp, kd = sp.symbols("x dx kp kd")
    >>> PDController("pd", kp=kp, kd=kd, error=1 - x, error_rate=-dx).output
    -dx*kd + kp*(1 - x)
    """

    def __init__(self, name, *, kp, kd, error, error_rate):
        check_name(name, "controller", reserved=False)
        self.name = name
        self.kp, self.kd = sp.sympify(kp), sp.sympify(kd)
        self.error, self.error_rate = sp.sympify(error), sp.sympify(error_rate)
        self.states: list[ControllerState] = []
        self.outputs = [self.kp * self.error + self.kd * self.error_rate]

    @property
    def output(self):
        """u, the block's one output (an expression)."""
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

    Parameters
    ----------
    name : str
        The block's name; the states are ``<name>1``, ``<name>2``, ... by default.
    inputs : expression or list of expressions
        y, the measured signals.
    A, B, C : matrix-like
        Ac (n x n), Bc (n x m), Cc (k x n), entries numbers or expressions of parameters.
    D : matrix-like, optional
        Dc (k x m); default zero.
    structure : str
        One of ``STRUCTURES``: ``full``, ``controllable``, ``observable``,
        ``strictly-proper``.
    state_names : list of str, optional
        The states' names.
    initial : list, optional
        The states' initial values; default zero.
    state_nominals : list of float, optional
        Their typical magnitudes; default 1.
    state_unit : str, optional
        The states' unit.

    Raises
    ------
    ModelDefinitionError
        If the shapes do not match, the structure is unknown or the matrices
        break it (every offending entry is listed).

    Examples
    --------
    A first-order lag, dxc/dt = -xc + y, u = 2 xc:

    >>> import sympy as sp
    >>> y = sp.Symbol("y")
    >>> lag = StateSpaceController("lag", inputs=y, A=[[-1]], B=[[1]], C=[[2]])
    >>> lag.states[0].derivative, lag.output
    (-lag1 + y, 2*lag1)
    """

    def __init__(self, name, *, inputs, A, B, C, D=None, structure="full",
                 state_names=None, initial=None, state_nominals=None, state_unit=None):
        check_name(name, "controller", reserved=False)
        check_text(state_unit, f"controller {name!r}: state unit")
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
        """u, the output of a single-output block (``outputs[i]`` of a MIMO one)."""
        if len(self.outputs) != 1:
            raise ModelDefinitionError(
                f"controller {self.name!r} has {len(self.outputs)} outputs; use .outputs[i]")
        return self.outputs[0]

    @classmethod
    def controllable_canonical(cls, name, *, input, denominator, numerator, feedthrough=0, **kw):
        """A SISO transfer function in the controllable canonical (companion) form.

        The transfer function (c_n s^(n-1) + ... + c_1) / (s^n + a_n s^(n-1)
        + ... + a_1) + d is Ac = [[0, 1, 0..], ..., [-a_1, ..., -a_n]],
        Bc = [0, ..., 0, 1]^T, Cc = [c_1, ..., c_n], Dc = [d].

        Parameters
        ----------
        name : str
            The block's name.
        input : expression
            y, the measured signal.
        denominator : list
            [a_1, ..., a_n], the coefficients below s^n, lowest power first.
        numerator : list
            [c_1, ..., c_n], lowest power first.
        feedthrough : expression
            d.
        **kw
            ``state_names``, ``initial``, ``state_nominals``, ``state_unit``,
            as for the constructor.

        Returns
        -------
        StateSpaceController
            The block, of structure ``controllable``.

        Raises
        ------
        ModelDefinitionError
            If `numerator` and `denominator` differ in length.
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
        """A SISO transfer function in the observable canonical form (the dual one).

        Ao = Ac^T, Bo = Cc^T, Co = Bc^T of `controllable_canonical`.

        Parameters
        ----------
        name : str
            The block's name.
        input : expression
            y, the measured signal.
        denominator : list
            [a_1, ..., a_n], lowest power first.
        numerator : list
            [c_1, ..., c_n], lowest power first.
        feedthrough : expression
            d.
        **kw
            ``state_names``, ``initial``, ``state_nominals``, ``state_unit``,
            as for the constructor.

        Returns
        -------
        StateSpaceController
            The block, of structure ``observable``.

        Raises
        ------
        ModelDefinitionError
            If `numerator` and `denominator` differ in length.
        """
        ctrl = cls.controllable_canonical(name, input=input, denominator=denominator,
                                          numerator=numerator, feedthrough=feedthrough)
        return cls(name, inputs=[input], A=ctrl.A.T, B=ctrl.C.T, C=ctrl.B.T, D=ctrl.D,
                   structure="observable", **kw)
