"""Bad input gives a clear, specific error: at generation time a Python
exception naming the problem, at run time an FMI error with a log message."""
import math
import subprocess
import sys

import pytest
import sympy as sp

from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator import (LagrangianModel, ModelDefinitionError, PDController, SelectionError,
                       generate_fmu)
from codesign.optimizer import FMURunner, SimulationError


def _pendulum(extra_force=0, cost=None):
    m = LagrangianModel("pendulum", stop_time=1.0)
    mass = m.parameter("mass", 1.0, unit="kg", positive=True)
    length = m.design_variable("length", 1.0, (0.5, 2.0), unit="m", positive=True)
    th, dth = m.coordinate("th", initial=0.1)
    m.set_kinetic_energy(mass * length**2 * dth**2 / 2)
    m.set_potential_energy(-mass * 9.81 * length * sp.cos(th))
    m.add_generalized_force(th, extra_force)
    if cost is not None:
        m.cost("J", cost)
    return m


def test_undefined_symbol_is_named(tmp_path):
    foo = sp.Symbol("foo")
    with pytest.raises(ModelDefinitionError, match="undefined symbol.*foo"):
        generate_fmu(_pendulum(extra_force=foo), output_dir=tmp_path)


def test_undefined_symbol_in_output_is_named(tmp_path):
    m = _pendulum()
    m.output("y", sp.Symbol("bar") * 2)
    with pytest.raises(ModelDefinitionError, match="output 'y' uses undefined symbol.*bar"):
        generate_fmu(m, output_dir=tmp_path)


def test_design_variable_that_is_not_a_parameter():
    m = LagrangianModel("bad")
    th, dth = m.coordinate("th")
    with pytest.raises(ModelDefinitionError, match="design variable 'th' is not a parameter"):
        m.design_variable(th, bounds=(0, 1))


def test_design_variable_bounds_in_wrong_order_and_nominal_outside():
    m = LagrangianModel("bad")
    with pytest.raises(ModelDefinitionError, match="bounds .* increasing order"):
        m.design_variable("L", 1.0, (2.0, 0.5))
    with pytest.raises(ModelDefinitionError, match="nominal 3.0 is outside its bounds"):
        m.design_variable("L", 3.0, (0.5, 2.0))


def test_cost_that_is_not_scalar():
    with pytest.raises(ModelDefinitionError, match="cost 'J'.*scalar.*shape"):
        _pendulum(cost=sp.Matrix([1, 2]))


def test_unknown_sensitivity_name(tmp_path):
    with pytest.raises(SelectionError, match="'mass' is not a design variable.*allowed.*length"):
        generate_fmu(_pendulum(), sensitivities="mass", output_dir=tmp_path)


def test_cli_reports_unknown_sensitivity_without_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "codesign.generator.cli", str(DOUBLE_SLIDER), "--variant", "lagrange-pd",
         "--sensitivities", "L,bogus", "--output-dir", str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode != 0
    assert "bogus" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_cli_reports_unknown_variant(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "codesign.generator.cli", str(DOUBLE_SLIDER), "--variant", "nope",
         "--output-dir", str(tmp_path)], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode != 0 and "nope" in proc.stderr and "lagrange-pd" in proc.stderr


@pytest.fixture(scope="module")
def runner(build_fmu):
    with FMURunner(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "L").path) as r:
        yield r


@pytest.mark.parametrize("name,value,rule", [
    ("m1", 0.0, "must be positive"),
    ("L", -1.0, "must be positive"),
    ("mb", math.nan, "finite"),   # rejected already by fmi2SetReal
    ("tf", 0.0, "must be positive"),
])
def test_non_physical_parameter_is_an_fmi_error_naming_it(runner, name, value, rule):
    with pytest.raises(SimulationError) as info:
        runner.simulate({name: value}, outputs=["theta"])
    messages = " ".join(m for _, m in info.value.log)
    assert f"parameter {name} = " in messages and rule in messages
    # the instance is not lost: a good design simulates right after
    res = runner.simulate(outputs=["theta"])
    assert math.isfinite(res["theta"][-1])


def test_fmpy_raises_on_bad_parameter(build_fmu, capfd):
    """Through fmpy alone: the FMU refuses the value at fmi2ExitInitializationMode
    with fmi2Error, and its log (which fmpy prints) names the parameter."""
    import fmpy
    from fmpy.fmi1 import FMICallException
    path = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "L").path
    with pytest.raises(FMICallException) as info:
        fmpy.simulate_fmu(str(path), start_values={"L": 0.0})
    assert (info.value.function, info.value.status) == ("fmi2ExitInitializationMode", 3)
    printed = "".join(capfd.readouterr())
    assert "parameter L = 0 is not allowed: it must be positive" in printed
