"""Close the loop: mechanics + controller states + cost integrals + outputs.

The formulation-specific part (Lagrangian or multibody) supplies the
mechanical states and the linear system A z = b; this module adds what every
formulation shares and returns one `FirstOrderSystem`.

Examples
--------
>>> from codesign.generator import LagrangianModel
>>> m = LagrangianModel("oscillator")
>>> x, dx = m.coordinate("x", initial=1)
>>> m.set_kinetic_energy(dx**2 / 2)
>>> m.set_potential_energy(x**2 / 2)
>>> J = m.cost("J", x**2)
>>> system = build_system(m)
>>> [s.name for s in system.states], system.unknown_names
(['x', 'dx', 'J'], ['ddx'])
"""
from __future__ import annotations

import sympy as sp

from . import lagrange, multibody, visual as visual_description
from .equations import FirstOrderSystem, OutputVariable, State
from .errors import ModelDefinitionError

__all__ = ["build_system"]

FORMULATIONS = {"lagrange": lagrange.mechanical_part, "multibody": multibody.mechanical_part}


def build_system(model, *, visual=True) -> FirstOrderSystem:
    """The closed-loop equations of a model: mechanics, controllers, costs and outputs.

    Parameters
    ----------
    model : LagrangianModel or MultibodyModel
        The model described.
    visual : bool
        Add the outputs of the model's drawing (``visual.<point>.x/y``, no
        sensitivities; `codesign.generator.visual.describe`), as
        `codesign.generator.build.generate_fmu` does by default.

    Returns
    -------
    FirstOrderSystem
        Its states (mechanical, then controller states, then cost integrals),
        the linear system for its unknowns, and its outputs, its symbols checked.

    Raises
    ------
    ModelDefinitionError
        If the formulation is unknown or the model is inconsistent (every
        problem found is listed).
    """
    try:
        mechanical_part = FORMULATIONS[model.formulation]
    except KeyError:
        raise ModelDefinitionError(
            f"model {model.name!r}: formulation {model.formulation!r} is unknown; "
            f"known: {', '.join(FORMULATIONS)}") from None
    part = mechanical_part(model)
    states = list(part.states)
    # coordinates a formulation eliminated (fixed by trivial constraints) become constants
    elim = part.elimination

    def sub(expr):
        return sp.sympify(expr).xreplace(elim) if elim else sp.sympify(expr)

    for ctrl in model.controllers:
        for s in ctrl.states:
            states.append(State(s.name, s.symbol, sub(s.initial), sub(s.derivative), s.nominal,
                                s.unit, s.description))
    for c in model.costs:
        states.append(State(c.name, sp.Symbol(c.name, real=True), 0, sub(c.integrand),
                            c.nominal, c.unit, c.description or f"cost integral {c.name}"))

    outputs = [OutputVariable(o.name, sub(o.expr), o.nominal, o.unit, o.description,
                              o.differentiate) for o in model.outputs]
    if part.constraints is not None:
        outputs += [OutputVariable(o.name, o.expr, o.nominal, o.unit, o.description,
                                   o.differentiate) for o in multibody.multibody_outputs(part)]
    constraints, reduced = part.constraints, part.reduced_coordinates
    if reduced is not None:
        # minimal form: the dependent coordinates and velocities are not states, but
        # they stay visible (with their sensitivities) as outputs of the same name
        n = len(constraints.coordinates)
        for i in range(n):
            if i not in reduced:
                for st in (states[i], states[n + i]):
                    outputs.append(OutputVariable(st.name, st.symbol, st.nominal, st.unit,
                                                  st.description + " (dependent)"))
    drawing = visual_description.describe(model) if visual else None
    if drawing is not None:
        outputs += drawing.outputs()
    system = FirstOrderSystem(
        name=model.name, description=model.description, formulation=model.formulation,
        time=model.time, parameters=list(model.parameters.values()), states=states,
        unknowns=part.unknowns, unknown_names=part.unknown_names,
        system_matrix=part.system_matrix, system_rhs=part.system_rhs,
        system_matrix_name=part.system_matrix_name, outputs=outputs, start_time=model.start_time,
        stop_time=model.stop_time_value(), tolerance=model.tolerance, constraints=constraints,
        stop_time_parameter=(model.stop_time.name if isinstance(model.stop_time, sp.Symbol)
                             else None),
        reduced_coordinates=reduced, kkt_blocks=part.kkt_blocks)
    system.check_symbols()
    return system
