"""The integer cs_* parameters where the FMU receives them (fmi2SetInteger, and
fmi2SetReal, which must not take them): every value outside a variable's range,
the ends of fmi2Integer included, is fmi2Error with one logged message naming the
variable, the value and the allowed range, and changes nothing; the ends of the
ranges are accepted and run.  Plain fmpy calls, no runner in between."""
import pytest
from fmpy.fmi1 import FMICallException

from conftest import DOUBLE_SLIDER
from test_fmi_interoperability import Loaded

INT_MIN, INT_MAX = -2**31, 2**31 - 1
SOLVER_RULE = "it must be 1 (DormandPrince), 2 (Rosenbrock), 3 (DOP853) or 4 (Adams)"
# every settable Integer or Enumeration runtime variable: values refused, the rule
# its message gives, the values at the ends of its range (accepted)
SETTINGS = {
    "cs_solver": ([0, 5, -1, INT_MIN, INT_MAX], SOLVER_RULE, [1, 4]),
    "cs_max_steps": ([0, -1, INT_MIN], "it must be >= 1", [1, INT_MAX]),
    "cs_max_total_steps": ([-1, INT_MIN], "it must be >= 0 (0: no limit)", [0, INT_MAX]),
}
DEFAULTS = {"cs_solver": 1, "cs_max_steps": 100000, "cs_max_total_steps": 0}


@pytest.fixture(scope="module")
def fmu(build_fmu, tmp_path_factory):
    return Loaded(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "none").path,
                  tmp_path_factory.mktemp("integers"))


def test_the_settable_integers_are_these(fmu):
    settable = {v.name for v in fmu.md.modelVariables if v.name.startswith("cs_")
                and v.causality == "parameter" and v.type in ("Integer", "Enumeration")}
    assert settable == set(SETTINGS)


@pytest.mark.parametrize("kind", ["CoSimulation", "ModelExchange"])
@pytest.mark.parametrize("name", sorted(SETTINGS))
def test_out_of_range_values_are_errors_naming_variable_value_and_range(fmu, name, kind):
    refused, rule, _ = SETTINGS[name]
    vr = fmu.vr[name]
    for value in refused:
        inst = fmu.instance(kind)
        with pytest.raises(FMICallException):
            inst.setInteger([vr], [value])
        errors = [m for s, _, m in inst.messages if s == 3]
        assert errors == [f"fmi2SetInteger: parameter {name} = {value} is not allowed: {rule}"]
        inst.freeInstance()
    # a rejected value changes nothing: the instance is in Error, read it there
    inst = fmu.instance(kind)
    with pytest.raises(FMICallException):
        inst.setInteger([fmu.vr["cs_max_steps"], vr], [7, refused[0]])
    assert inst.getInteger([vr, fmu.vr["cs_max_steps"]]) == [DEFAULTS[name], 100000]
    inst.freeInstance()


@pytest.mark.parametrize("name", sorted(SETTINGS))
def test_integers_cannot_be_set_as_reals(fmu, name):
    inst = fmu.instance("CoSimulation")
    with pytest.raises(FMICallException):
        inst.setReal([fmu.vr[name]], [2.0])
    kind = "an Integer" if fmu.var[name].type == "Integer" else "a Enumeration"
    assert any(f"{name} (value reference {fmu.vr[name]}) is {kind} variable" in m
               for _, _, m in inst.messages), inst.messages
    inst.freeInstance()


def test_the_ends_of_the_ranges_are_accepted_and_run(fmu):
    """INT_MAX steps per fmi2DoStep and as the run's budget: no overflow in the
    budget's comparison, the run completes as with no limit."""
    results = []
    for ints in ({}, {"cs_max_steps": INT_MAX, "cs_max_total_steps": INT_MAX},
                 {"cs_max_steps": 1000, "cs_max_total_steps": 0, "cs_solver": 4}):
        inst = fmu.instance("CoSimulation")
        inst.start(None, ints, stop_time=2.0)
        inst.fmu.doStep(0.0, 2.0)
        assert inst.getInteger([fmu.vr[n] for n in ints]) == list(ints.values())
        results.append(inst.getReal([fmu.vr["J"]])[0])
        inst.freeInstance()
    assert results[1] == results[0]               # the same Dormand-Prince run
    assert results[2] == pytest.approx(results[0], rel=1e-4)    # Adams, same tolerance
