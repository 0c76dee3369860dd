"""Lagrange's equations (thesis eq. 2.19) to M(q, p) ddq = f(q, dq, t, p).

With p = dT/d(dq):  d/dt p = M ddq + (dp/dq) dq + dp/dt, so

    M = d2T / d(dq)2,     f = Q_nc + dL/dq - (dp/dq) dq - dp/dt.

M is kept as a matrix; the C code solves with it numerically.
`codesign.generator.closed_loop.build_system` calls `mechanical_part` for a
`LagrangianModel`.
"""
from __future__ import annotations

import sympy as sp

from .equations import MechanicalPart, State
from .errors import ModelDefinitionError
from .model import LagrangianModel

__all__ = ["mechanical_part"]


def mechanical_part(model: LagrangianModel):
    """The states, the solved unknowns (the accelerations), M and f of a Lagrangian model.

    Parameters
    ----------
    model : LagrangianModel
        The model, its coordinates, energies and generalized forces declared.

    Returns
    -------
    MechanicalPart
        The coordinates and velocities as states, the accelerations ``dd<q>``
        as unknowns, M as the system matrix and f as its right-hand side.

    Raises
    ------
    ModelDefinitionError
        If the model has no coordinates, an energy or force uses an undefined
        symbol, or T is not quadratic in the velocities.
    """
    if not model.coordinates:
        raise ModelDefinitionError(f"model {model.name!r} has no coordinates")
    q = [c.symbol for c in model.coordinates]
    dq = [c.velocity for c in model.coordinates]
    _check_energy_symbols(model)

    T, V, t = model.kinetic_energy, model.potential_energy, model.time
    lagrangian = T - V
    momenta = [sp.diff(T, v) for v in dq]
    n = len(q)
    M = sp.Matrix(n, n, lambda i, j: sp.diff(momenta[i], dq[j]))
    f = sp.Matrix([
        model.generalized_forces.get(q[i], 0)
        + sp.diff(lagrangian, q[i])
        - sum(sp.diff(momenta[i], q[j]) * dq[j] for j in range(n))
        - sp.diff(momenta[i], t)
        for i in range(n)])
    if any(sp.diff(M[i, j], v) != 0 for i in range(n) for j in range(n) for v in dq):
        raise ModelDefinitionError(
            "the kinetic energy is not quadratic in the velocities; Lagrange's equations "
            "need T = 1/2 dq^T M(q) dq (+ linear terms)")

    # internal symbols: a leading '_', which no declared name has (names.py)
    accelerations = [sp.Symbol(f"_dd{c.name}", real=True) for c in model.coordinates]
    states = [State(c.name, c.symbol, c.initial, c.velocity, c.nominal, c.unit,
                    c.description or f"generalized coordinate {c.name}")
              for c in model.coordinates]
    states += [State(c.velocity_name, c.velocity, c.initial_velocity, a, c.velocity_nominal,
                     c.velocity_unit, f"velocity of {c.name}")
               for c, a in zip(model.coordinates, accelerations)]
    return MechanicalPart(states, accelerations, [f"dd{c.name}" for c in model.coordinates], M, f,
                          "mass matrix")


def _check_energy_symbols(model):
    allowed = {p.symbol for p in model.parameters.values()} | {model.time}
    allowed |= {c.symbol for c in model.coordinates} | {c.velocity for c in model.coordinates}
    for ctrl in model.controllers:
        allowed |= {s.symbol for s in ctrl.states}
    problems = []
    for what, expr in [("kinetic energy", model.kinetic_energy),
                       ("potential energy", model.potential_energy)] + [
            (f"generalized force on {q}", Q) for q, Q in model.generalized_forces.items()]:
        bad = sorted(s.name for s in sp.sympify(expr).free_symbols - allowed)
        if bad:
            problems.append(f"the {what} uses undefined symbol(s) {', '.join(bad)}")
    if problems:
        raise ModelDefinitionError(problems)
