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
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from .equations import FirstOrderSystem, OutputVariable, State
from .errors import SelectionError
from .model import Parameter


def sensitivity_name(variable: str, parameter: str) -> str:
    """The FMU name of d(variable)/d(parameter) (conventions.md)."""
    return f"d({variable})/d({parameter})"


def divide_units(unit, parameter_unit):
    if unit is None and parameter_unit is None:
        return None
    return f"({unit or '1'})/({parameter_unit or '1'})"


@dataclass
class SensitivitySystem:
    base: FirstOrderSystem
    design_variables: list[Parameter]
    states: list[State]                 # base states, then d(x)/d(p_j) for each j
    unknown_sensitivities: list[list[sp.Symbol]]   # dz[j][k]
    unknown_sensitivity_rhs: list[sp.Matrix]       # A dz_j = rhs_j
    outputs: list[OutputVariable]       # base outputs, then their sensitivities

    @property
    def state_symbols(self):
        return [s.symbol for s in self.states]

    @property
    def kept(self):
        """Indices into `states` of the FMU's states (all, unless minimal form)."""
        base_kept = self.base.kept_model_states()
        nb = len(self.base.states)
        return [b * nb + i for b in range(len(self.design_variables) + 1) for i in base_kept]

    @property
    def fmu_states(self):
        return [self.states[i] for i in self.kept]

    @property
    def is_reduced(self):
        return self.base.reduced_coordinates is not None


def select_design_variables(system: FirstOrderSystem, selection) -> list[Parameter]:
    """`selection`: 'all', 'none', or a list/comma string of design variable names."""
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


def add_sensitivities(system: FirstOrderSystem, design_variables) -> SensitivitySystem:
    x = sp.Matrix(system.state_symbols)
    z = sp.Matrix(system.unknowns)
    g = sp.Matrix([s.derivative for s in system.states])
    differentiable = [o for o in system.outputs if o.differentiate]
    h = sp.Matrix([o.expr for o in differentiable])
    residual = system.system_matrix * z - system.system_rhs
    nz = len(system.unknowns)

    states = list(system.states)
    outputs = list(system.outputs)
    dz_symbols, dz_rhs = [], []
    if design_variables:
        R_x = residual.jacobian(x)
        G_x, G_z = g.jacobian(x), g.jacobian(z)
        H_x = h.jacobian(x) if len(h) else None
        H_z = h.jacobian(z) if len(h) else None

    sens_outputs = []
    for j, p in enumerate(design_variables):
        S = sp.Matrix([sp.Symbol(f"S_{i}_{j}", real=True) for i in range(len(system.states))])
        dz = [sp.Symbol(f"dz_{k}_{j}", real=True) for k in range(nz)]
        dz_symbols.append(dz)
        dz_rhs.append(-(residual.diff(p.symbol) + R_x * S))
        dS = G_x * S + G_z * sp.Matrix(dz) + g.diff(p.symbol)
        for i, s in enumerate(system.states):
            states.append(State(
                sensitivity_name(s.name, p.name), S[i], sp.diff(s.initial, p.symbol), dS[i],
                s.nominal / p.scale, divide_units(s.unit, p.unit),
                f"sensitivity of {s.name} to design variable {p.name}"))
        if len(h):
            dh = H_x * S + H_z * sp.Matrix(dz) + h.diff(p.symbol)
            for i, o in enumerate(differentiable):
                sens_outputs.append(OutputVariable(
                    sensitivity_name(o.name, p.name), dh[i],
                    None if o.nominal is None else o.nominal / p.scale,
                    divide_units(o.unit, p.unit),
                    f"sensitivity of {o.name} to design variable {p.name}"))
    return SensitivitySystem(system, list(design_variables), states, dz_symbols, dz_rhs,
                             outputs + sens_outputs)
