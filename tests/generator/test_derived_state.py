"""A formulation derives, it does not write back: the model description is the
same object with the same fields after its equations are built, and building
twice gives the same system (issue: derived state explicit)."""
import copy

from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator.closed_loop import build_system
from codesign.generator.equations import MechanicalPart
from codesign.generator.loading import load_model
from codesign.generator import multibody


def _fields(model):
    return {k: v for k, v in vars(model).items()}


def test_building_the_equations_leaves_the_model_as_declared():
    for file, variant in ((DOUBLE_SLIDER, "multibody-pd"), (DOUBLE_SLIDER, "lagrange-pd"),
                          (ROOT / "fmus" / "slider_crank.py", "pd")):
        model = load_model(file, variant)
        before = _fields(model)
        bodies = {n: copy.copy(vars(b)) for n, b in getattr(model, "bodies", {}).items()}
        first, second = build_system(model), build_system(model)
        assert _fields(model).keys() == before.keys(), set(_fields(model)) ^ set(before)
        assert {n: vars(b) for n, b in getattr(model, "bodies", {}).items()} == bodies
        assert [s.name for s in first.states] == [s.name for s in second.states]
        assert first.system_matrix == second.system_matrix
        assert [o.name for o in first.outputs] == [o.name for o in second.outputs]


def test_the_multibody_formulation_returns_its_derived_data():
    model = load_model(DOUBLE_SLIDER, "multibody-pd")
    part = multibody.mechanical_part(model)
    assert isinstance(part, MechanicalPart) and part.system_matrix_name == "KKT matrix"
    assert part.constraints is not None and len(part.multipliers) == len(part.constraints.phi)
    assert part.kkt_blocks == (part.system_matrix.shape[0] - len(part.multipliers),
                               len(part.multipliers))
    names = [o.name for o in multibody.multibody_outputs(part)]
    assert names[:2] == ["constraint_norm", "constraint_velocity_norm"]
    assert all(n.startswith("lambda_") for n in names[2:])
