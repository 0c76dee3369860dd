"""Forward sensitivities by direct differentiation (thesis ch. 3).

For a design variable p_j with state sensitivities S_j = dx/dp_j, the
residual r(x, z, t, p) = A(x, t, p) z - b(x, t, p) vanishes along the motion,
so its total derivative does too.  With z held at its solved value:

    A dz_j = -(dr/dp_j + dr/dx S_j)          (same A: reuse its factorization)
    dS_j/dt = dg/dx S_j + dg/dz dz_j + dg/dp_j
    S_j(t0) = dx0/dp_j

For the Lagrangian form this is exactly M ddq_p = f_p + f_q q_p + f_dq dq_p
- M_p ddq (the M_p ddq term comes from differentiating A z).  Output
sensitivities follow from the chain rule on h(x, z, t, p).  Only the
selected design variables are differentiated, so a smaller selection
generates none of the others' work.

The equations' first derivatives are taken once, as sparse blocks
(`JacobianBlocks`: r_x, r_z = A, r_p, g_x, g_z, g_p, h_x, ...); the C code
applies them to each S_j.  The per-design-variable expressions above are
also formed (sums over the blocks' nonzeros), for the FMU's dependency
lists only.

Examples
--------
>>> from codesign.generator import LagrangianModel
>>> from codesign.generator.closed_loop import build_system
>>> m = LagrangianModel("oscillator")
>>> k = m.design_variable("k", 4.0, (1.0, 10.0), unit="N/m")
>>> x, dx = m.coordinate("x", initial=1, unit="m")
>>> m.set_kinetic_energy(dx**2 / 2)
>>> m.set_potential_energy(k * x**2 / 2)
>>> system = build_system(m)
>>> sens = add_sensitivities(system, select_design_variables(system, "all"))
>>> [s.name for s in sens.states]
['x', 'dx', 'd(x)/d(k)', 'd(dx)/d(k)']
>>> sens.states[3].unit
'(m/s)/(N/m)'
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy as sp
from sympy.core.function import ArgumentIndexError

from .equations import FirstOrderSystem, OutputVariable, State
from .errors import SelectionError
from .model import Parameter

__all__ = ["sensitivity_name", "SensitivitySystem", "select_design_variables", "JacobianBlocks",
           "sparse_jacobian", "add_sensitivities"]


def sensitivity_name(variable: str, parameter: str) -> str:
    """The FMU name of the sensitivity d(variable)/d(parameter).

    Parameters
    ----------
    variable : str
        A state's or an output's name.
    parameter : str
        A design variable's name.

    Returns
    -------
    str
        ``d(variable)/d(parameter)``.

    Examples
    --------
    >>> sensitivity_name("J", "L")
    'd(J)/d(L)'
    """
    return f"d({variable})/d({parameter})"


def _divide_units(unit, parameter_unit):
    """The composite unit of a sensitivity, ``(unit)/(parameter_unit)``, or None."""
    if unit is None and parameter_unit is None:
        return None
    return f"({unit or '1'})/({parameter_unit or '1'})"


@dataclass
class SensitivitySystem:
    """A closed-loop system extended with its forward sensitivity equations.

    Parameters
    ----------
    base : FirstOrderSystem
        The equations of the model.
    design_variables : list of Parameter
        The selected design variables p_j, in the model's order.
    states : list of State
        The base states, then d(x)/d(p_j) of every base state for each j.
    unknown_sensitivities : list of list of sympy.Symbol
        dz[j][k], the sensitivities of the solved unknowns.
    unknown_sensitivity_rhs : list of sympy.Matrix
        rhs_j of A dz_j = rhs_j.
    outputs : list of OutputVariable
        The base outputs, then their sensitivities.
    blocks : JacobianBlocks
        The first derivatives the C code applies to every S_j.
    """
    base: FirstOrderSystem
    design_variables: list[Parameter]
    states: list[State]                 # base states, then d(x)/d(p_j) for each j
    unknown_sensitivities: list[list[sp.Symbol]]   # dz[j][k]
    unknown_sensitivity_rhs: list[sp.Matrix]       # A dz_j = rhs_j
    outputs: list[OutputVariable]       # base outputs, then their sensitivities
    blocks: "JacobianBlocks" = None     # what the C code applies to every S_j

    @property
    def state_symbols(self):
        """The symbols of every state, sensitivities included."""
        return [s.symbol for s in self.states]

    @property
    def kept(self):
        """Indices into `states` of the FMU's states (all, unless minimal form)."""
        base_kept = self.base.kept_model_states()
        nb = len(self.base.states)
        return [b * nb + i for b in range(len(self.design_variables) + 1) for i in base_kept]

    @property
    def fmu_states(self):
        """The states of the FMU: `states` at the indices `kept`."""
        return [self.states[i] for i in self.kept]

    @property
    def is_reduced(self):
        """True for the minimal-coordinate form (some model states are not FMU states)."""
        return self.base.reduced_coordinates is not None


def select_design_variables(system: FirstOrderSystem, selection) -> list[Parameter]:
    """The design variables a selection names, in the model's order.

    Parameters
    ----------
    system : FirstOrderSystem
        The model's equations.
    selection : str or list of str or None
        ``"all"`` (or None), ``"none"`` (or ``""``), or the names of design
        variables, a list or a comma-separated string.

    Returns
    -------
    list of Parameter
        The design variables selected, in the model's order (so that FMUs are
        deterministic whatever the order typed).

    Raises
    ------
    SelectionError
        If a name is not a design variable of the model, or is repeated.
    """
    design = [p for p in system.parameters if p.is_design_variable]
    if selection is None or selection == "all":
        return design
    if selection == "none" or selection == "":
        return []
    names = [s.strip() for s in selection.split(",")] if isinstance(selection, str) else list(selection)
    by_name = {p.name: p for p in design}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise SelectionError(
            f"--sensitivities: {', '.join(repr(n) for n in unknown)} "
            f"{'is not a design variable' if len(unknown) == 1 else 'are not design variables'} "
            f"of model {system.name!r}; allowed: all, none, or a comma-separated list of "
            f"{', '.join(by_name) or '(no design variables)'}")
    if len(set(names)) != len(names):
        raise SelectionError(f"--sensitivities: a design variable is repeated in {names}")
    # keep the model's order so FMUs are deterministic whatever the user typed
    return [p for p in design if p.name in names]


@dataclass
class JacobianBlocks:
    """The first derivatives of the model's equations, structural nonzeros only.

    Rows: the residual r = A z - b (nz rows), the state derivatives g (nb), the
    differentiated outputs h (nd), in that order (`row_offsets`).  `x`, `z`,
    `p`: {(row, column): expression} of dE/dx (model states), dE/dz (for the
    residual rows that is A) and dE/dp_j (selected design variables).  The
    sensitivity right-hand side is these blocks applied to each column S_j, so
    the C code evaluates every entry once and applies it in a loop over j
    instead of expanding r_x S_j + r_p per design variable.

    Parameters
    ----------
    rows : list of sympy.Expr
        The rows differentiated: r, then g, then h.
    nz, nb, nd : int
        The numbers of residual rows, of state derivatives and of
        differentiated outputs.
    x, z, p : dict
        {(row, column): expression}: dE/dx, dE/dz and dE/dp_j.
    """
    rows: list
    nz: int
    nb: int
    nd: int
    x: dict
    z: dict
    p: dict

    @property
    def row_offsets(self):
        """{part: its first row}, for the parts ``r``, ``g`` and ``h``."""
        return {"r": 0, "g": self.nz, "h": self.nz + self.nb}

    def entries(self, block, part):
        """The nonzero entries of one block of one part of the Jacobian, in row-major order.

        Parameters
        ----------
        block : {"x", "z", "p"}
            The derivative: by the states, the unknowns or the design variables.
        part : {"r", "g", "h"}
            The rows: the residual, the state derivatives or the outputs.

        Returns
        -------
        list of tuple
            (row within the part, column, expression).
        """
        lo = self.row_offsets[part]
        hi = lo + {"r": self.nz, "g": self.nb, "h": self.nd}[part]
        table = getattr(self, block)
        return [(r - lo, c, e) for (r, c), e in sorted(table.items()) if lo <= r < hi]


class Differentiator:
    """d expr / d symbol, the very expression sp.diff gives (the same rules,
    applied the same way), with each subexpression's derivative remembered:
    a model's equations share most of their subexpressions (the same sines,
    cosines and products in many rows), which sp.diff differentiates again in
    every row.  Add, Mul, Pow and the functions that use Function's chain rule
    are differentiated here; anything else (Piecewise, Abs, ...) by sp.diff."""

    def __init__(self):
        self._memo = {}

    def __call__(self, expr, s):
        key = (expr, s)
        out = self._memo.get(key)
        if out is None:
            out = self._memo[key] = self._derivative(expr, s)
        return out

    def _derivative(self, e, s):
        if e == s:
            return sp.S.One
        if not e.args:
            return sp.S.Zero            # another symbol, a number
        kind = type(e)
        if kind is sp.Add:              # Add._eval_derivative
            return sp.Add(*[self(a, s) for a in e.args])
        if kind is sp.Mul:              # Mul._eval_derivative_n_times, n = 1 (Leibniz)
            args = e.args
            ds = [self(a, s) for a in args]
            return sp.Add(*[sp.Mul(*[ds[i] if j == i else a for j, a in enumerate(args)])
                            for i in range(len(args)) if ds[i] != 0])
        if kind is sp.Pow:              # Pow._eval_derivative
            db, de = self(e.base, s), self(e.exp, s)
            if db == 0 and de == 0:
                return sp.S.Zero
            return e * (de * sp.log(e.base) + db * e.exp / e.base)
        if isinstance(e, sp.Function) and kind._eval_derivative is sp.Function._eval_derivative:
            terms = []
            for i, a in enumerate(e.args, 1):
                da = self(a, s)
                if da.is_zero:
                    continue
                try:
                    df = e.fdiff(i)
                except ArgumentIndexError:
                    df = sp.Function.fdiff(e, i)
                terms.append(df * da)
            return sp.Add(*terms)
        return sp.diff(e, s)


def sparse_jacobian(rows, symbols, diff=None) -> dict:
    """The structural nonzeros of the Jacobian of `rows` by `symbols`.

    Each row is differentiated only by the symbols it has, in index order, so
    that the same equations always give the same entries in the same order.

    Parameters
    ----------
    rows : list of sympy.Expr
        The expressions differentiated.
    symbols : list of sympy.Symbol
        The variables.
    diff : Differentiator, optional
        A differentiator to share between calls, so that subexpressions common
        to them are differentiated once (one is made otherwise).

    Returns
    -------
    dict
        {(row, column): d rows[row] / d symbols[column]}, nonzero entries only.

    Examples
    --------
    >>> import sympy as sp
    >>> x, y = sp.symbols("x y")
    >>> sparse_jacobian([x * y, y**2], [x, y])
    {(0, 0): y, (0, 1): x, (1, 1): 2*y}
    """
    diff = diff or Differentiator()
    out = {}
    for r, e in enumerate(rows):
        e = sp.sympify(e)
        present = e.free_symbols
        for c, s in enumerate(symbols):
            if s in present:
                d = diff(e, s)
                if d != 0:
                    out[(r, c)] = d
    return out


def _jacobian_blocks(system: FirstOrderSystem, design_variables) -> JacobianBlocks:
    """The `JacobianBlocks` of a system by its states, unknowns and `design_variables`."""
    z = list(system.unknowns)
    residual = list(system.system_matrix * sp.Matrix(z) - system.system_rhs)
    g = [s.derivative for s in system.states]
    h = [o.expr for o in system.outputs if o.differentiate]
    rows = [sp.sympify(e) for e in residual + g + h]
    diff = Differentiator()
    return JacobianBlocks(rows, len(z), len(system.states), len(h),
                          sparse_jacobian(rows, system.state_symbols, diff),
                          sparse_jacobian(rows, z, diff),
                          sparse_jacobian(rows, [d.symbol for d in design_variables], diff))


def _sparse_product(entries, vector):
    """{row: sum of expr * vector[column]} of [(row, column, expr)]."""
    out = {}
    for r, c, e in entries:
        out.setdefault(r, []).append(e * vector[c])
    return {r: sp.Add(*terms) for r, terms in out.items()}


def add_sensitivities(system: FirstOrderSystem, design_variables) -> SensitivitySystem:
    """Add the forward sensitivity equations of the selected design variables.

    Parameters
    ----------
    system : FirstOrderSystem
        The model's equations (`codesign.generator.closed_loop.build_system`).
    design_variables : list of Parameter
        The design variables to differentiate by (`select_design_variables`).

    Returns
    -------
    SensitivitySystem
        The system with the states d(x)/d(p_j) (initial values dx0/dp_j,
        nominals nominal(x) / scale(p_j)) and the outputs d(y)/d(p_j) of
        every differentiable output.
    """
    differentiable = [o for o in system.outputs if o.differentiate]
    nz, nb = len(system.unknowns), len(system.states)
    blocks = _jacobian_blocks(system, design_variables)

    states = list(system.states)
    outputs = list(system.outputs)
    dz_symbols, dz_rhs = [], []
    sens_outputs = []
    zero = sp.Integer(0)

    def column(part, S, dz, j):
        """part's rows of E_x S + E_z dz + E_p e_j (the symbolic form, for the
        FMU's dependency lists)."""
        terms = [_sparse_product(blocks.entries("x", part), S),
                 _sparse_product(blocks.entries("z", part), dz) if dz is not None else {},
                 {r: e for r, c, e in blocks.entries("p", part) if c == j}]
        size = {"r": nz, "g": nb, "h": len(differentiable)}[part]
        return [sp.Add(*[t.get(r, zero) for t in terms]) for r in range(size)]

    for j, p in enumerate(design_variables):
        # internal symbols: a leading '_', which no declared name has (names.py)
        S = [sp.Symbol(f"_S_{i}_{j}", real=True) for i in range(nb)]
        dz = [sp.Symbol(f"_dz_{k}_{j}", real=True) for k in range(nz)]
        dz_symbols.append(dz)
        dz_rhs.append(-sp.Matrix(column("r", S, None, j)))
        dS = column("g", S, dz, j)
        for i, s in enumerate(system.states):
            states.append(State(
                sensitivity_name(s.name, p.name), S[i], sp.diff(s.initial, p.symbol), dS[i],
                s.nominal / p.scale, _divide_units(s.unit, p.unit),
                f"sensitivity of {s.name} to design variable {p.name}"))
        if differentiable:
            dh = column("h", S, dz, j)
            for i, o in enumerate(differentiable):
                sens_outputs.append(OutputVariable(
                    sensitivity_name(o.name, p.name), dh[i],
                    None if o.nominal is None else o.nominal / p.scale,
                    _divide_units(o.unit, p.unit),
                    f"sensitivity of {o.name} to design variable {p.name}"))
    return SensitivitySystem(system, list(design_variables), states, dz_symbols, dz_rhs,
                             outputs + sens_outputs, blocks)
