"""declared_variables: the variables a generated FMU will declare, known from the
equations alone, are those of the modelDescription.xml the generator writes --
names in value-reference order, causality, type, and the parameters' start, min,
max and nominal -- on the Lagrangian form, the maximal multibody form (multipliers,
undifferentiated drift norms) and the minimal form (dependent coordinates as
outputs), for every, one and no selected sensitivity."""
import fmpy
import pytest

from conftest import DOUBLE_SLIDER
from codesign.generator.build import generate_fmu
from codesign.generator.closed_loop import build_system
from codesign.generator.loading import load_model
from codesign.generator.model_description import declared_variables
from codesign.generator.sensitivity import select_design_variables


def _number(text):
    """An XML attribute (or a planned value) as a number; Booleans as 1 and 0."""
    if text is None:
        return None
    return {"true": 1.0, "false": 0.0}[text] if text in ("true", "false") else float(text)


def _row(v):
    """What a study checks of one variable (values of parameters only)."""
    values = (_number(v.start), _number(v.min), _number(v.max), _number(v.nominal)) \
        if v.causality == "parameter" else ()
    return (v.name, v.causality, v.type) + values


def _planned(variant, sensitivities):
    system = build_system(load_model(DOUBLE_SLIDER, variant))
    return [_row(v) for v in declared_variables(system,
                                                select_design_variables(system, sensitivities))]


def _written(fmu):
    return [_row(v) for v in fmpy.read_model_description(str(fmu)).modelVariables]


@pytest.mark.parametrize("sensitivities", ["all", "k"])
def test_the_planned_variables_are_those_of_the_generated_fmu(build_fmu, sensitivities):
    fmu = build_fmu(DOUBLE_SLIDER, "lagrange-pd", sensitivities).path
    planned = _planned("lagrange-pd", sensitivities)
    assert planned == _written(fmu)
    names = [row[0] for row in planned]
    assert ("d(theta)/d(L)" in names) == (sensitivities == "all") and "d(theta)/d(k)" in names


@pytest.mark.parametrize("variant, sensitivities", [("multibody-pd", "L"),
                                                    ("multibody-minimal-pd", "L"),
                                                    ("multibody-minimal-pd", "none")])
def test_multibody_forms_plan_their_multipliers_and_dependent_coordinates(tmp_path, variant,
                                                                        sensitivities):
    # a source FMU (no compilation): its modelDescription.xml is the compiled one's
    built = generate_fmu(load_model(DOUBLE_SLIDER, variant), sensitivities=sensitivities,
                         output_dir=tmp_path, compile=False)
    planned = _planned(variant, sensitivities)
    assert planned == _written(built.path)
    names = {row[0] for row in planned}
    assert "lambda_rod_slider1_x" in names and "constraint_norm" in names
    assert "d(constraint_norm)/d(L)" not in names          # not differentiated
    # minimal form: x1 is a dependent coordinate, an output with its sensitivity
    assert ("der(x1)" in names) == (variant == "multibody-pd")
    assert ("d(x1)/d(L)" in names) == (sensitivities == "L")
