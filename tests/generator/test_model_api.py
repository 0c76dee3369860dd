"""The modelling API's promises, checked where a documentation pass found them
broken: gravity on every body, a model file's syntax error at its own line,
output nominals in the FMU, state-space structures checked entry by entry,
units of the multipliers and drift norms, messages in plain grammar, variant
descriptions, and step-limit advice that fits the solver in use."""
import re
import textwrap
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import sympy as sp

from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator import (LagrangianModel, ModelDefinitionError, MultibodyModel,
                       StateSpaceController, Variant, quintic_blend)
from codesign.generator.closed_loop import build_system
from codesign.generator.loading import describe_variant, load_model, load_variants, shipped_models
from codesign.generator.model_description import write_model_description
from codesign.generator.sensitivity import add_sensitivities, select_design_variables
from codesign.generator.units import normalize
from codesign.optimizer import FMURunner, SimulationError

SLIDER_CRANK = ROOT / "fmus" / "slider_crank.py"


def _variables(model):
    """name -> the <Real> element's attributes (and the description) of the FMU's
    modelDescription.xml, written without compiling."""
    system = build_system(model)
    sens = add_sensitivities(system, select_design_variables(system, "all"))
    xml = write_model_description(sens, "m", "{0}", [], "0")
    out = {}
    for v in ET.fromstring(xml).iter("ScalarVariable"):
        real = v.find("Real")
        out[v.get("name")] = dict(real.attrib if real is not None else {},
                                  description=v.get("description"))
    return out


# ---- gravity ---------------------------------------------------------------

def _falling(gravity_first):
    m = MultibodyModel("fall", stop_time=1.0)
    g = m.parameter("g", 9.81)
    if gravity_first:
        m.gravity(g)
    a = m.body("a", mass=2, inertia=1, x0=0, y0=0)
    b = m.body("b", mass=3, inertia=1, x0=1, y0=0)
    m.revolute(a, (0.5, 0), b, (-0.5, 0))
    if not gravity_first:
        m.gravity(g)
    m.output("energy", m.kinetic_energy() + m.potential_energy())
    return m


def test_gravity_loads_every_body_whatever_the_order():
    first, last = build_system(_falling(True)), build_system(_falling(False))
    assert first.system_rhs == last.system_rhs
    g = sp.Symbol("g", real=True)
    # the generalized forces on y_a and y_b (rows 1 and 4): -m g, as potential_energy counts
    assert first.system_rhs[1] == -2 * g and first.system_rhs[4] == -3 * g


def test_gravity_twice_is_an_error():
    m = _falling(True)
    with pytest.raises(ModelDefinitionError, match="gravity is set twice"):
        m.gravity(1.0)


# ---- a model file's Python errors -------------------------------------------

def test_a_syntax_error_is_reported_at_the_model_files_line(tmp_path):
    path = tmp_path / "broken.py"
    path.write_text("import sympy as sp\n\nx = sp.cos((1)\n")
    with pytest.raises(ModelDefinitionError) as exc:
        load_variants(path)
    message = str(exc.value)
    assert message.startswith(f"model file {path}: SyntaxError: ")
    assert message.endswith(f"(line 3 of {path})"), message
    assert "frozen" not in message


# ---- output nominals ---------------------------------------------------------

def test_an_output_nominal_is_written_with_its_sensitivities():
    m = LagrangianModel("nom", stop_time=1.0)
    L = m.design_variable("L", 2.0, (1.0, 4.0))
    x, dx = m.coordinate("x", initial=L)
    m.set_kinetic_energy(dx**2 / 2)
    m.output("y", 1e-3 * x, nominal=1e-3)
    m.output("z", x)
    v = _variables(m)
    assert float(v["y"]["nominal"]) == 1e-3
    assert float(v["d(y)/d(L)"]["nominal"]) == pytest.approx(1e-3 / 2.0)   # nominal(y)/nominal(L)
    assert "nominal" not in v["z"] and "nominal" not in v["d(z)/d(L)"]    # not declared
    for bad in (0, -1, float("nan"), "big"):
        with pytest.raises(ModelDefinitionError, match="output 'w': nominal"):
            m.output("w", x, nominal=bad)


# ---- non-smooth times -----------------------------------------------------------

def _switched(**kw):
    m = LagrangianModel("switched", stop_time=2.0)
    t_on = m.parameter("t_on", 0.5, unit="s")
    T = m.design_variable("T", 1.0, (0.5, 1.5), unit="s")
    x, dx = m.coordinate("x")
    m.set_kinetic_energy(dx**2 / 2)
    return m, t_on, T, x


def test_non_smooth_times_are_declared_once_and_written_to_the_fmu():
    m, t_on, T, x = _switched()
    first = m.non_smooth_time(t_on, description="the force switches on")
    assert m.non_smooth_time(t_on) is first                      # declared twice: kept once
    ref = quintic_blend(m.time, t_on, t_on + T, 0, 1, model=m)   # declares t_on and t_on + T
    m.add_generalized_force(x, -(x - ref))
    m.non_smooth_time(sp.sqrt(T) * sp.pi / 2)
    assert [n.expr for n in m.non_smooth_times] == [t_on, T + t_on, sp.sqrt(T) * sp.pi / 2]
    system = build_system(m)
    sens = add_sensitivities(system, select_design_variables(system, "all"))
    root = ET.fromstring(write_model_description(sens, "m", "{0}", [], "0",
                                                 non_smooth_times=m.non_smooth_times))
    tool = root.find("VendorAnnotations/Tool[@name='codesign-fmi']")
    assert len(tool) == 1                     # FMI 2.0: one element per <Tool>
    times = [dict(e.attrib) for e in tool.findall("Experiment/NonSmoothTimes/Time")]
    assert [(e["expression"], float(e["value"])) for e in times] == [
        ("t_on", 0.5), ("T + t_on", 1.5), ("pi*sqrt(T)/2", pytest.approx(np.pi / 2))]
    assert times[0]["description"] == "the force switches on"
    assert "jerk" in times[1]["description"]
    # FMI 2.0's order: VendorAnnotations between DefaultExperiment and ModelVariables
    tags = [child.tag for child in root]
    assert tags.index("DefaultExperiment") + 1 == tags.index("VendorAnnotations") \
        == tags.index("ModelVariables") - 1
    # none declared: no annotation at all
    root = ET.fromstring(write_model_description(sens, "m", "{0}", [], "0"))
    assert root.find("VendorAnnotations") is None


@pytest.mark.parametrize("time, message", [
    (lambda m, x: m.time, "non-smooth time t: it may depend on parameters only, but uses t"),
    (lambda m, x: x + 1, "non-smooth time x + 1: it may depend on parameters only, but uses x"),
    (lambda m, x: sp.Symbol("t_off", real=True), "uses t_off (time, states and undeclared"),
    (lambda m, x: sp.floor(m.parameters["t_on"].symbol), "function(s) floor not allowed; "
                                                          "allowed: sqrt, exp, log"),
    (lambda m, x: sp.log(m.parameters["t_on"].symbol - 1),
     "non-smooth time log(t_on - 1): it is"),
    (lambda m, x: "t_on +", "non-smooth time is not a SymPy expression"),
])
def test_a_non_smooth_time_must_be_a_number_of_parameters(time, message):
    m, t_on, T, x = _switched()
    with pytest.raises(ModelDefinitionError) as exc:
        m.non_smooth_time(time(m, x))
    assert message in str(exc.value), str(exc.value)
    assert m.non_smooth_times == []


# ---- state-space structures ----------------------------------------------------

A = [[0, 1], [-2, -3]]


@pytest.mark.parametrize("matrices, structure, message", [
    (dict(A=[[1, 1], [-2, -3]], B=[[0], [1]], C=[[4, 5]]), "controllable",
     "structure 'controllable' needs Ac[0, 0] = 0 (the companion form: ones above the "
     "diagonal, the last row free), got 1"),
    (dict(A=A, B=[[1], [1]], C=[[4, 5]]), "controllable",
     "structure 'controllable' needs Bc = [0, ..., 0, 1]^T, but Bc[0, 0] = 1"),
    (dict(A=[[0, -2], [0, -3]], B=[[4], [5]], C=[[0, 1]]), "observable",
     "structure 'observable' needs Ac[1, 0] = 1 (the companion form: ones below the "
     "diagonal, the last column free), got 0"),
    (dict(A=[[0, -2], [1, -3]], B=[[4], [5]], C=[[1, 1]]), "observable",
     "structure 'observable' needs Cc = [0, ..., 0, 1], but Cc[0, 0] = 1"),
    (dict(A=A, B=[[0], [1]], C=[[4, 5]], D=[[7]]), "strictly-proper",
     "a strictly proper controller needs Dc = 0, but Dc[0, 0] = 7"),
    (dict(A=[[-1]], B=[[1, 0]], C=[[1]]), "controllable",
     "structure 'controllable' is a single-input single-output form, but the controller has "
     "2 input(s) and 1 output(s)"),
])
def test_a_structure_is_checked_entry_by_entry(matrices, structure, message):
    th = sp.Symbol("th")
    inputs = [th] * len(matrices["B"][0])
    with pytest.raises(ModelDefinitionError) as exc:
        StateSpaceController("k", inputs=inputs, structure=structure, **matrices)
    assert f"controller 'k': {message}" in str(exc.value), str(exc.value)


def test_the_canonical_forms_pass_their_own_check():
    e = sp.Symbol("e")
    a1, a2, c1, c2 = sp.symbols("a1 a2 c1 c2")
    for make in (StateSpaceController.controllable_canonical,
                 StateSpaceController.observable_canonical):
        k = make("k", input=e, denominator=[a1, a2], numerator=[c1, c2], feedthrough=3)
        # and the same matrices given by hand, declared with that structure
        StateSpaceController("h", inputs=[e], A=k.A, B=k.B, C=k.C, D=k.D, structure=k.structure)


# ---- multibody outputs: units ------------------------------------------------------

def test_multipliers_have_the_unit_of_their_row():
    v = _variables(load_model(SLIDER_CRANK, "conservative"))
    for joint in ("O", "A", "B"):
        for row in ("x", "y"):
            assert v[f"lambda_{joint}_{row}"]["unit"] == "N"
            assert v[f"d(lambda_{joint}_{row})/d(r)"]["unit"] == normalize("(N)/(m)")
    assert v["lambda_slide_normal"]["unit"] == "N"
    assert v["lambda_slide_angle"]["unit"] == "N.m"
    assert v["lambda_slide_angle"]["description"] == (
        "Lagrange multiplier of joint 'slide' (translational) row angle: the reaction torque "
        "on its first body")
    # 7 position rows and the slide's angle row: the norms have no unit and say why
    assert "unit" not in v["constraint_norm"]
    assert v["constraint_norm"]["description"] == (
        "||Phi(q, t)||_2 over the constraint rows; no unit: it mixes 7 position rows (m) and "
        "1 angle row (rad: slide/angle)")
    assert "rad/s: slide/angle" in v["constraint_velocity_norm"]["description"]
    # the double slider's rows are all positions: the norms are in m and m/s
    v = _variables(load_model(DOUBLE_SLIDER, "multibody-pd"))
    assert v["constraint_norm"]["unit"] == "m"
    assert v["constraint_velocity_norm"]["unit"] == "m/s"


def test_a_driver_multiplier_is_a_driving_torque():
    m = MultibodyModel("driven", stop_time=1.0)
    crank = m.body("crank", mass=1, inertia=1, x0=0.5, y0=0)
    m.revolute(m.ground, (0, 0), crank, (-0.5, 0), name="O")
    m.angle_driver(crank, m.time, name="motor")
    v = _variables(m)
    assert v["lambda_motor_angle"]["unit"] == "N.m"
    assert v["lambda_motor_angle"]["description"].endswith("the driving torque on its first body")


# ---- messages -------------------------------------------------------------------

def test_messages_use_the_right_article_and_number():
    m = LagrangianModel("grammar")
    with pytest.raises(ModelDefinitionError, match=r"\(it is an undeclared symbol\)"):
        m.design_variable(sp.Symbol("x"), 1.0, (0.0, 2.0))
    m.output("y", 1)
    with pytest.raises(ModelDefinitionError, match="already used by an output"):
        m.parameter("y", 1.0)
    mb = MultibodyModel("dof")
    a = mb.body("a", mass=1, inertia=1, x0=0.5, y0=0)
    mb.revolute(mb.ground, (0, 0), a, (-0.5, 0))
    mb.set_independent_coordinates("x_a", "phi_a")
    with pytest.raises(ModelDefinitionError, match="2 constraint rows, so 1 degree of freedom$"):
        build_system(mb)


# ---- variants ---------------------------------------------------------------------

def test_variant_descriptions(tmp_path):
    path = tmp_path / "variants.py"
    path.write_text(textwrap.dedent('''\
        from codesign.generator import LagrangianModel, Variant

        def b():
            """A model whose docstring runs
            over two lines.

            And has a second paragraph."""
            return LagrangianModel("b")

        VARIANTS = {"zeta": Variant(lambda: LagrangianModel("z"), "made by a lambda"),
                    "b": b, "alpha": lambda: LagrangianModel("a")}
        '''))
    variants = load_variants(path)
    assert list(variants) == ["zeta", "b", "alpha"]          # the file's order
    assert [describe_variant(v) for v in variants.values()] == [
        "made by a lambda",
        "A model whose docstring runs over two lines. And has a second paragraph.", ""]
    assert load_model(path, "zeta").name == "z"
    path.write_text("VARIANTS = {'x': 1}\n")
    with pytest.raises(ModelDefinitionError, match=r"VARIANTS\['x'\] is not a function"):
        load_variants(path)
    with pytest.raises(ModelDefinitionError, match="is not a function returning a model"):
        Variant(3, "three")


@pytest.mark.parametrize("name", shipped_models() + ["examples/cart_pole/cart_pole.py"])
def test_shipped_variants_describe_their_design_variables(name):
    """Every variant has a description that names each of its design variables."""
    model_file = ROOT / name if name.endswith(".py") else name
    for variant, entry in load_variants(model_file).items():
        text = describe_variant(entry)
        assert len(text) > 40, (variant, text)
        words = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", text))
        model = load_model(model_file, variant)
        missing = [p.name for p in model.design_variables if p.name not in words]
        if name == "chain":      # "the link lengths l1 to lN"
            missing = [p for p in missing if not p.startswith("l")]
        assert not missing, f"{name} {variant}: {text!r} does not name {missing}"


# ---- step limits: advice for the solver in use ----------------------------------------

NOT_STIFF = ("; the tolerance may be too tight (cs_rtol), the motion too fast for this design, "
             "or the limit too low for this communication step (the steps were not "
             "stability-limited: the problem is not stiff)")


@pytest.mark.parametrize("variant, path, advice", [
    ("pd", "cs-dopri", NOT_STIFF),
    ("pd", "cs-rosenbrock", "; the tolerance may be too tight (cs_rtol), the motion too fast "
                            "or unstable for this design, or the limit too low for this "
                            "communication step"),
    ("conservative-minimal", "cs-dopri", NOT_STIFF),
])
def test_the_step_limit_advice_fits_the_solver(build_fmu, variant, path, advice):
    """A limit of 3 steps: too few to detect stiffness, so the explicit method's
    advice is not to switch methods (the stiff advice: test_stiffness.py)."""
    sensitivities = "all" if variant == "pd" else "none"
    with FMURunner(build_fmu(SLIDER_CRANK, variant, sensitivities).path) as r:
        with pytest.raises(SimulationError) as exc:
            r.simulate({"cs_max_steps": 3}, path=path, output_interval=2.0)
        assert "3 steps (the limit per communication step, cs_max_steps)" in str(exc.value)
        assert advice in str(exc.value), str(exc.value)
        with pytest.raises(SimulationError) as exc:
            r.simulate({"cs_max_total_steps": 3}, path=path, output_interval=2.0)
    budget = ("the design may be unphysical (a fast or unstable motion) or the tolerance too "
              "tight (cs_rtol)" + ("" if path == "cs-rosenbrock" else
                                   "; the explicit method's steps were not stability-limited "
                                   "(the problem is not stiff)"))
    assert "step budget is exhausted" in str(exc.value) and budget in str(exc.value), \
        str(exc.value)


def test_a_parameter_declared_again_as_a_design_variable_is_refused():
    """parameter("k", 4.0) then design_variable("k", 0.5, ...): a second declaration
    of k (the fuzz campaign's case: it built and silently ran k = 0.5 for both), not
    a promotion.  Its symbol, or its name with bounds alone, still promotes it."""
    m = LagrangianModel("twice")
    k = m.parameter("k", 4.0)
    with pytest.raises(ModelDefinitionError, match=r"design variable 'k': a parameter 'k' is "
                                                   r"declared already \(value 4\), and nominal, "
                                                   r"description would declare it again"):
        m.design_variable("k", 0.5, (0.2, 10.0), description="damping")
    assert not m.parameters["k"].is_design_variable and m.parameters["k"].value == 4.0
    assert m.design_variable("k", bounds=(1.0, 10.0)) == k
    assert m.parameters["k"].is_design_variable and m.parameters["k"].value == 4.0
    other = LagrangianModel("by_symbol")
    c = other.parameter("c", 0.1)
    assert other.design_variable(c, 0.5, (0.0, 1.0)) == c and other.parameters["c"].value == 0.5
