"""Integer and Enumeration parameters (the cs_* settings of the embedded solvers)
through FMURunner.simulate, on every path: a value that fmi2SetInteger's 32-bit
int would truncate (2.9) or wrap (4294967301 -> 5, 4294967298 -> 2), NaN and
infinity are refused before the run with one InvalidSettingError naming the
parameter, the value and what is allowed -- never run as another setting."""
import numpy as np
import pytest

from conftest import DOUBLE_SLIDER
from codesign.optimizer import FMURunner
from codesign.optimizer.runner import (INT32_RANGE, InvalidSettingError, PATHS,
                                       SimulationBudgetError, check_integer_value,
                                       integer_range)

STEPS = f"an integer in 1..{INT32_RANGE[1]}"                # min="1" in modelDescription.xml
BUDGET = f"an integer in 0..{INT32_RANGE[1]}"               # min="0"
SOLVERS = "one of 1 (DormandPrince), 2 (Rosenbrock), 3 (DOP853), 4 (Adams)"
# (parameter, value, what the message says is allowed); the wrapped values are
# those a C int makes of them, each a valid setting that would run silently
BAD = [("cs_max_total_steps", 4294967301, BUDGET),         # wraps to 5
       ("cs_max_total_steps", float("nan"), BUDGET),
       ("cs_max_total_steps", 2.5, BUDGET),
       ("cs_max_total_steps", -1, BUDGET),
       ("cs_max_steps", float("inf"), STEPS),
       ("cs_max_steps", -2**31 - 1, STEPS),
       ("cs_max_steps", 0, STEPS),
       ("cs_max_steps", "100", STEPS),
       ("cs_solver", 2.9, SOLVERS),                          # truncates to 2
       ("cs_solver", 4294967298, SOLVERS),                   # wraps to 2
       ("cs_solver", 0, SOLVERS)]


@pytest.fixture(scope="module")
def fmu(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd", "none").path


@pytest.mark.parametrize("path", PATHS)
def test_values_a_c_int_would_change_are_refused_on_every_path(fmu, path):
    with FMURunner(fmu, path=path) as r:
        for name, value, allowed in BAD:
            with pytest.raises(InvalidSettingError) as info:
                r.simulate({name: value}, outputs=["J"], output_interval=0.5)
            message = str(info.value)
            assert "\n" not in message
            assert f"parameter {name} = {value!r} is not allowed" in message, message
            assert f"it must be {allowed}" in message, message
        # the runner still works, and integral floats and numpy integers are taken
        good = r.simulate({"cs_max_steps": 100000.0, "cs_max_total_steps": np.int64(0)},
                          outputs=["J"], output_interval=0.5)
        assert good["J"][-1] > 0


def test_the_wrapped_value_is_what_would_have_run(fmu):
    """The independent reference for the first bad value: 4294967301 as a C int is
    5, a budget of 5 steps, on which the run fails with the budget error (what
    the runner did with 4294967301 before the check)."""
    import ctypes
    assert ctypes.c_int(4294967301).value == 5
    with FMURunner(fmu, path="cs-dopri") as r:
        with pytest.raises(SimulationBudgetError):
            r.simulate({"cs_max_total_steps": 5}, outputs=["J"], output_interval=0.5)
        with pytest.raises(InvalidSettingError, match="4294967301 is not allowed"):
            r.simulate({"cs_max_total_steps": 4294967301}, outputs=["J"], output_interval=0.5)


def test_the_allowed_values_come_from_the_model_description(fmu):
    with FMURunner(fmu) as r:
        solver = integer_range(r.variables["cs_solver"])
        steps = integer_range(r.variables["cs_max_steps"])
        budget = integer_range(r.variables["cs_max_total_steps"])
    assert solver[2] == {1: "DormandPrince", 2: "Rosenbrock", 3: "DOP853", 4: "Adams"}
    assert steps == (1, 2**31 - 1, None)                # min declared, max: fmi2Integer's
    assert budget == (0, 2**31 - 1, None)


def test_declared_min_and_max_bound_the_range():
    class Variable:                 # an Integer parameter as fmpy reads it
        type, declaredType, min, max = "Integer", None, "1", "10"
    allowed = integer_range(Variable())
    assert allowed == (1, 10, None)
    assert check_integer_value("n", 10.0, allowed) == 10
    with pytest.raises(ValueError, match=r"^parameter n = 11 is not allowed: it must be an "
                                         r"integer in 1\.\.10$"):
        check_integer_value("n", 11, allowed)
    with pytest.raises(ValueError, match="parameter n = True is not allowed: it is not a number"):
        check_integer_value("n", True, allowed)
