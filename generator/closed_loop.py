"""Close the loop: mechanics + controller states + cost integrals + outputs.

The formulation-specific part (Lagrangian here, multibody later) supplies the
mechanical states and the linear system A z = b; this module adds what every
formulation shares and returns one `FirstOrderSystem`.
"""
from __future__ import annotations

import sympy as sp

from .equations import FirstOrderSystem, OutputVariable, State
from .errors import ModelDefinitionError
from . import lagrange

FORMULATIONS = {"lagrange": lagrange.mechanical_part}


def build_system(model) -> FirstOrderSystem:
    try:
        mechanical_part = FORMULATIONS[model.formulation]
    except KeyError:
        raise ModelDefinitionError(
            f"model {model.name!r}: formulation {model.formulation!r} is unknown; "
            f"known: {', '.join(FORMULATIONS)}") from None
    states, unknowns, unknown_names, A, b, matrix_name = mechanical_part(model)

    for ctrl in model.controllers:
        for s in ctrl.states:
            states.append(State(s.name, s.symbol, s.initial, s.derivative, s.nominal,
                                s.unit, s.description))
    for c in model.costs:
        states.append(State(c.name, sp.Symbol(c.name, real=True), 0,
                            c.integrand, c.nominal, c.unit,
                            c.description or f"cost integral {c.name}"))

    outputs = [OutputVariable(o.name, o.expr, o.nominal, o.unit, o.description)
               for o in model.outputs]
    system = FirstOrderSystem(
        name=model.name, description=model.description, formulation=model.formulation,
        time=model.time, parameters=list(model.parameters.values()), states=states,
        unknowns=unknowns, unknown_names=unknown_names, system_matrix=A, system_rhs=b,
        system_matrix_name=matrix_name, outputs=outputs, start_time=model.start_time,
        stop_time=model.stop_time_value(), tolerance=model.tolerance)
    system.check_symbols()
    return system
