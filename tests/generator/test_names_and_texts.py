"""Names and texts of a model (issue 29 items 1, 2, 3): checked once, where they enter.

A name that passes is safe as a SymPy symbol, an FMU variable and a C
string; a reserved name, a name with a newline, a text with a control
character is one ModelDefinitionError naming the field, the value and the
rule.  The internal symbols of the equations never meet a declared name.
"""
import subprocess
import xml.etree.ElementTree as ET
import zipfile

import pytest
import sympy as sp

from codesign.generator import LagrangianModel, ModelDefinitionError, MultibodyModel, generate_fmu
from codesign.generator.build import find_c_compiler
from codesign.generator.closed_loop import build_system
from codesign.generator.codegen_c import _c_string
from codesign.generator.controllers import PDController, StateSpaceController
from codesign.generator.loading import Variant
from codesign.generator.sensitivity import add_sensitivities


def oscillator(name="osc", **declared):
    """A unit mass on a spring; `declared` adds parameters by name."""
    m = LagrangianModel(name, "an oscillator")
    k = m.parameter("k", 4.0, unit="N/m")
    extra = [m.parameter(n, v) for n, v in declared.items()]
    x, dx = m.coordinate("x", initial=1, unit="m")
    m.set_kinetic_energy(dx**2 / 2)
    m.set_potential_energy(k * x**2 / 2)
    for e in extra:
        m.add_generalized_force(x, -e * dx)
    m.cost("J", x**2)
    return m


# ---- item 1: reserved names ------------------------------------------------
def test_a_parameter_named_t_is_refused_as_the_time_symbol():
    m = LagrangianModel("osc")
    with pytest.raises(ModelDefinitionError) as error:
        m.parameter("t", 1.0)
    assert str(error.value).startswith(
        "parameter name 't' is reserved (the time symbol); reserved names: t, time, pi, E, ")
    assert "t" not in m.parameters


@pytest.mark.parametrize("declare, message", [
    (lambda m: m.coordinate("t"), "coordinate name 't' is reserved (the time symbol)"),
    (lambda m: m.output("time", 1), "output name 'time' is reserved (the time column"),
    (lambda m: m.parameter("cs_rtol", 1e-6), "parameter name 'cs_rtol' is reserved (the "
                                             "Co-Simulation runtime's variables"),
    (lambda m: m.parameter("pi", 3.0), "parameter name 'pi' is reserved (the constant pi"),
    (lambda m: m.design_variable("lambda", 1.0, (0, 2)), "parameter name 'lambda' is reserved "
                                                          "(a Python keyword"),
    (lambda m: m.cost("E", 1), "cost name 'E' is reserved"),
    (lambda m: m.add_controller(StateSpaceController("x", inputs=[0], A=[[0]], B=[[1]], C=[[1]],
                                                     state_names=["time"])),
     "controller state name 'time' is reserved"),
])
def test_every_reserved_name_is_refused_where_it_enters(declare, message):
    with pytest.raises(ModelDefinitionError) as error:
        declare(LagrangianModel("osc"))
    assert str(error.value).startswith(message)


def test_the_generated_multibody_names_are_taken_by_the_model():
    m = MultibodyModel("mb")
    rod = m.body("rod", mass=1, inertia=0.1, x0=0.5, y0=0)
    m.revolute(m.ground, (0, 0), rod, (-0.5, 0), name="pin")
    with pytest.raises(ModelDefinitionError, match="^output name 'lambda_pin_x' is already used "
                                                   "by a multiplier output of joint 'pin'$"):
        m.output("lambda_pin_x", rod.phi)
    with pytest.raises(ModelDefinitionError, match="^output name 'constraint_norm' is already "
                                                   "used by a multibody output$"):
        m.output("constraint_norm", rod.phi)
    m.parameter("lambda_hinge_y", 1.0)
    with pytest.raises(ModelDefinitionError, match="'lambda_hinge_y' is already used by a "
                                                   "parameter"):
        m.revolute(m.ground, (1, 0), rod, (0.5, 0), name="hinge")


@pytest.mark.parametrize("name", ["ddx", "S_0_0", "S_1_0", "dz_0_0"])
def test_internal_symbols_never_meet_a_declared_name(name):
    """Before: the acceleration of x was Symbol('ddx'), a sensitivity Symbol('S_0_0'):
    a parameter of that name became the unknown, or a state, in the equations."""
    m = oscillator(**{name: 0.5})
    m.parameters["k"].is_design_variable, m.parameters["k"].bounds = True, (1.0, 10.0)
    system = build_system(m)
    sens = add_sensitivities(system, [m.parameters["k"]])
    declared = {p.symbol for p in m.parameters.values()}
    assert declared.isdisjoint(system.unknowns)
    assert declared.isdisjoint(s.symbol for s in sens.states)
    assert declared.isdisjoint(d for column in sens.unknown_sensitivities for d in column)
    assert system.unknown_names == ["ddx"]          # messages keep the readable name


def test_a_multibody_parameter_named_like_a_multiplier_is_its_own_symbol():
    m = MultibodyModel("mb")
    mu = m.parameter("mu_0", 0.3)
    rod = m.body("rod", mass=1, inertia=0.1, x0=0.5, y0=0)
    m.revolute(m.ground, (0, 0), rod, (-0.5, 0), name="pin")
    m.torque(rod, -mu * rod.velocities[2])
    system = build_system(m)
    assert mu not in system.unknowns and mu in system.system_rhs.free_symbols


# ---- item 2: names with newlines, names in C -------------------------------
@pytest.mark.parametrize("declare, what", [
    (lambda m: m.parameter("k\n", 1.0), "parameter"),
    (lambda m: m.output("y\n#error", 1), "output"),
    (lambda m: m.body("arm\n", mass=1, inertia=1, x0=0, y0=0), "body"),
    (lambda m: m.revolute(m.ground, (0, 0), m.ground, (0, 0), name="pin\n#error injected"),
     "joint"),
    (lambda m: m.add_controller(PDController("pd\n", kp=1, kd=1, error=0, error_rate=0)),
     "controller"),
    (lambda m: m.parameter("é", 1.0), "parameter"),
])
def test_a_name_with_a_newline_or_another_character_is_refused(declare, what):
    """Before: `^...$` matched 'k\\n', and joint and body names were not checked."""
    with pytest.raises(ModelDefinitionError, match=f"^{what} name .* is not allowed: use a letter "
                                                   f"followed by letters, digits or '_'$"):
        declare(MultibodyModel("mb"))


def test_a_model_renamed_after_it_was_made_is_checked_before_it_is_built(tmp_path):
    m = oscillator()
    m.name = "../escape"
    with pytest.raises(ModelDefinitionError, match="^model name '../escape' is not allowed"):
        generate_fmu(m, output_dir=tmp_path, compile=False)
    assert list(tmp_path.iterdir()) == []


def test_any_text_is_one_c_string_literal_of_its_bytes(tmp_path):
    """The C compiler reads back exactly the bytes of each text (-std=c99 would read
    '??/' as a backslash)."""
    texts = ["pin\n#error injected", 'quote " and \\ backslash', "??/ trigraph??=",
             "tab\tnul-free \x01\x7f", "unit \u00b0 \u00b5m", "\\012 octal-looking"]
    program = tmp_path / "echo.c"
    program.write_text("#include <stdio.h>\nint main(void) {\n" + "".join(
        f"    fputs({_c_string(t)}, stdout); fputc(0, stdout);\n" for t in texts)
        + "    return 0;\n}\n", encoding="ascii")
    binary = tmp_path / "echo"
    subprocess.run([find_c_compiler(), "-std=c99", "-Wall", "-Werror", "-o", str(binary),
                    str(program)], check=True, capture_output=True)
    out = subprocess.run([str(binary)], check=True, capture_output=True).stdout
    assert out.split(b"\0")[:-1] == [t.encode("utf-8") for t in texts]


# ---- item 3: texts that reach XML -------------------------------------------
@pytest.mark.parametrize("declare, field", [
    (lambda: LagrangianModel("m", "\x00nul"), "model 'm': description"),
    (lambda: LagrangianModel("m").parameter("k", 1.0, description="\x00nul"),
     "parameter 'k': description"),
    (lambda: LagrangianModel("m").parameter("k", 1.0, unit="m\x1b"), "parameter 'k': unit"),
    (lambda: LagrangianModel("m").parameter("k", 1.0, display_unit="d\x7f"),
     "parameter 'k': display unit"),
    (lambda: LagrangianModel("m").output("y", 1, description="a\x0cb"),
     "output 'y': description"),
    (lambda: LagrangianModel("m").cost("J", 1, description="\x00"), "cost 'J': description"),
    (lambda: LagrangianModel("m").coordinate("q", velocity_unit="\x02"),
     "coordinate 'q': velocity unit"),
    (lambda: LagrangianModel("m").non_smooth_time(1.0, description="\x00"),
     "non-smooth time 1.00000000000000: description"),
    (lambda: Variant(lambda: None, "\x00"), "Variant: the description"),
])
def test_a_control_character_in_a_text_is_refused_naming_the_field(declare, field):
    with pytest.raises(ModelDefinitionError) as error:
        declare()
    message = str(error.value)
    assert message.startswith(field + " ") and "contains the control character '\\x" in message
    assert message.endswith("which modelDescription.xml cannot carry; remove it")


def test_a_text_changed_after_it_was_declared_is_caught_before_the_fmu_is_written(tmp_path):
    """Before: an FMU, exit 0, whose modelDescription.xml no tool can read."""
    m = oscillator()
    m.parameters["k"].description = "\x00nul"
    with pytest.raises(ModelDefinitionError, match=r"model 'osc': modelDescription.xml would "
                                                   r"contain the control character '\\x00'"):
        generate_fmu(m, output_dir=tmp_path, compile=False)
    assert not list(tmp_path.glob("*.fmu"))


def test_texts_with_markup_newlines_and_unicode_reach_the_xml_unchanged(tmp_path):
    texts = {"model": 'a <model> & "its" \'quotes\'',
             "k": "line one\nline two\ttabbed, 5 \u00b0C, \u00b5m"}
    m = oscillator()
    m.description = texts["model"]
    m.parameters["k"].description = texts["k"]
    fmu = generate_fmu(m, output_dir=tmp_path, compile=False).path
    with zipfile.ZipFile(fmu) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))     # bytes: the declared UTF-8
    assert root.get("description") == texts["model"]
    k = next(v for v in root.iter("ScalarVariable") if v.get("name") == "k")
    assert k.get("description") == texts["k"]
