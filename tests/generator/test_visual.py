"""The visual description of the generated FMUs (resources/visual.json, docs/fmu.md).

The JSON is checked against the format by a validator written here from the
documentation (not from the generator); positions against hand-computed ones
from the FMU's own states; the declared pose against the model's declared
initial coordinates; the rest of the FMU against the same model built with
``--no-visual``.
"""
import json
import math
import zipfile
import xml.etree.ElementTree as ET

import fmpy
import numpy as np
import pytest
import sympy as sp

from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator import LagrangianModel, ModelDefinitionError, MultibodyModel
from codesign.generator.build import generate_fmu
from codesign.generator.cli import main as generate_fmu_main
from codesign.generator.loading import load_model, load_variants
from codesign.generator.visual import describe

FOUR_BAR = ROOT / "fmus" / "four_bar.py"
SLIDER_CRANK = ROOT / "fmus" / "slider_crank.py"
LOADER = ROOT / "fmus" / "loader.py"
CHAIN = ROOT / "fmus" / "chain.py"
CART_POLE = ROOT / "examples" / "cart_pole" / "cart_pole.py"

# every shipped variant, with the sensitivities other tests build it with (the
# session's FMUs are shared); the chains n8 and n16 are checked without a build
BUILT = ([(DOUBLE_SLIDER, v, "all") for v in load_variants(DOUBLE_SLIDER)]
         + [(SLIDER_CRANK, v, "all") for v in load_variants(SLIDER_CRANK)]
         + [(FOUR_BAR, v, "all") for v in load_variants(FOUR_BAR)]
         + [(LOADER, "nominal", "all"), (LOADER, "minimal", "all"),
            (LOADER, "energy-audit", "none"), (CHAIN, "n2", "all"), (CHAIN, "n4", "none"),
            (CART_POLE, "state-feedback", "all")])

TWO_POINTS = ("ground", "rod", "spring", "damper")


def read_visual(fmu_path):
    """(the JSON, the model description's root, the annotation element or None)."""
    with zipfile.ZipFile(fmu_path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
        node = root.find("VendorAnnotations/Tool[@name='codesign-fmi']//Visual")
        names = z.namelist()
        doc = None
        if node is not None:
            assert f"resources/{node.get('file')}" in names, names
            doc = json.loads(z.read(f"resources/{node.get('file')}"))
        else:
            assert not any(n.startswith("resources/") for n in names), names
    return doc, root, node


def check_format(doc, outputs):
    """The format of docs/fmu.md: every key, every reference, every output."""
    assert doc["format"] == "codesign-visual" and doc["version"] == 1 and doc["units"] == "m"
    assert isinstance(doc["model"], str) and doc["model"]
    points = doc["points"]
    assert points, "no points"
    for name, xy in points.items():
        assert xy == {"x": f"visual.{name}.x", "y": f"visual.{name}.y"}, (name, xy)
        for output in xy.values():
            var = outputs.get(output)
            assert var is not None, f"{output} is not an output of the FMU"
            assert (var.type, var.causality, var.variability) == ("Real", "output", "continuous")
    for e in doc["elements"]:
        kind = e["type"]
        if kind in TWO_POINTS:
            assert len(e["points"]) >= 2 if kind == "ground" else len(e["points"]) == 2, e
        if kind == "polygon":
            assert len(e["points"]) >= 3, e
        for p in e.get("points", []) + [e[k] for k in ("center", "point") if k in e]:
            assert p in points, (e, p)
        expected = {"ground": {"points"}, "rod": {"points", "width", "body"},
                    "block": {"center", "angle", "width", "height", "body"},
                    "circle": {"center", "radius", "label"}, "polygon": {"points", "body"},
                    "spring": {"points"}, "damper": {"points"},
                    "path": {"point", "label"}}[kind]
        assert set(e) == expected | {"type"}, e
        for size in ("width", "height", "radius"):
            if size in e:
                assert isinstance(e[size], float) and math.isfinite(e[size]) and e[size] > 0, e
        if kind == "block" and isinstance(e["angle"], str):
            assert e["angle"] in outputs, e
        elif kind == "block":
            assert isinstance(e["angle"], float) and math.isfinite(e["angle"]), e
    assert set(doc["declared"]) == set(points)
    for xy in doc["declared"].values():
        assert len(xy) == 2 and all(isinstance(v, float) and math.isfinite(v) for v in xy)
    xmin, ymin, xmax, ymax = doc["extent"]
    assert xmin < xmax and ymin < ymax
    for x, y in doc["declared"].values():
        assert xmin <= x <= xmax and ymin <= y <= ymax


@pytest.mark.parametrize("model_file, variant, sensitivities", BUILT,
                         ids=[f"{m.stem}-{v}" for m, v, _ in BUILT])
def test_every_shipped_variant_carries_a_valid_description(build_fmu, model_file, variant,
                                                          sensitivities):
    path = build_fmu(model_file, variant, sensitivities).path
    doc, root, node = read_visual(path)
    assert node is not None, "no <Visual> annotation"
    assert (node.get("file"), node.get("format"), node.get("version")) == (
        "visual.json", "codesign-visual", "1")
    md = fmpy.read_model_description(str(path))
    outputs = {v.name: v for v in md.modelVariables if v.causality == "output"}
    check_format(doc, outputs)
    assert doc["model"] == md.modelName
    # no sensitivities of the drawing
    assert not [n for n in outputs if n.startswith("d(visual.")]


@pytest.mark.parametrize("n", [8, 16])
def test_the_long_chains_are_described_too(n):
    d = describe(load_model(CHAIN, f"n{n}"))
    rods = [e for e in d.elements if e["type"] == "rod"]
    assert len(rods) == n and sum(e["type"] == "circle" for e in d.elements) == n
    # released along +x: the last link's far end at the sum of the lengths (1 m each)
    assert d.declared[rods[-1]["points"][1]] == pytest.approx([float(n), 0.0], abs=1e-12)


# ---- positions, from the FMU's states ---------------------------------------------------

def simulate(path, outputs, start_values=None):
    return fmpy.simulate_fmu(str(path), output=outputs, start_values=start_values or {},
                             output_interval=0.02)


@pytest.mark.parametrize("L", [1.0, 1.6])
def test_double_slider_lagrange_points_and_rod_length(build_fmu, L):
    """Slider 1 at (L sin theta, 0), slider 2 at (0, L cos theta): the rod drawn between
    them is L long at every design."""
    path = build_fmu(DOUBLE_SLIDER, "lagrange-pd").path
    names = ["theta"] + [f"visual.slider{i}.{a}" for i in (1, 2) for a in "xy"]
    res = simulate(path, names, {"L": L})
    theta = res["theta"]
    assert np.ptp(theta) > 0.5      # it moves
    np.testing.assert_allclose(res["visual.slider1.x"], L * np.sin(theta), rtol=0, atol=1e-13)
    np.testing.assert_allclose(res["visual.slider1.y"], 0.0, atol=0)
    np.testing.assert_allclose(res["visual.slider2.x"], 0.0, atol=0)
    np.testing.assert_allclose(res["visual.slider2.y"], L * np.cos(theta), rtol=0, atol=1e-13)
    doc, _, _ = read_visual(path)
    rod = next(e for e in doc["elements"] if e["type"] == "rod")
    a, b = rod["points"]
    length = np.hypot(res[f"visual.{a}.x"] - res[f"visual.{b}.x"],
                      res[f"visual.{a}.y"] - res[f"visual.{b}.y"])
    np.testing.assert_allclose(length, L, rtol=1e-14)


@pytest.mark.parametrize("L_coupler", [0.3, 0.42])
def test_four_bar_points_follow_each_bar_and_the_design(build_fmu, L_coupler):
    """Every point from its own bar's state: centre +- length/2 along its angle; the
    coupler drawn L_coupler long at both ends of its range; the ground pins fixed."""
    path = build_fmu(FOUR_BAR, "pd").path
    lengths = {"crank": 0.1, "coupler": L_coupler, "rocker": 0.3}
    doc, _, _ = read_visual(path)
    rods = {e["body"]: e["points"] for e in doc["elements"] if e["type"] == "rod"}
    assert set(rods) == set(lengths)
    names = [f"{c}_{bar}" for bar in lengths for c in ("x", "y", "theta")]
    names += [f"visual.{p}.{a}" for pts in rods.values() for p in pts for a in "xy"]
    res = simulate(path, names, {"L_coupler": L_coupler})
    assert np.ptp(res["theta_crank"]) > 6.0      # a revolution
    for bar, (first, second) in rods.items():
        x, y, th = (res[f"{c}_{bar}"] for c in ("x", "y", "theta"))
        half = lengths[bar] / 2
        # which end is which is the drawing's choice: match by distance at t = 0
        ends = [(x - half * np.cos(th), y - half * np.sin(th)),
                (x + half * np.cos(th), y + half * np.sin(th))]
        p0 = np.array([res[f"visual.{first}.x"][0], res[f"visual.{first}.y"][0]])
        if np.hypot(*(p0 - np.array([e[0] for e in ends[1]]))) < 1e-9:
            ends.reverse()
        for point, (ex, ey) in zip((first, second), ends):
            np.testing.assert_allclose(res[f"visual.{point}.x"], ex, rtol=0, atol=1e-14)
            np.testing.assert_allclose(res[f"visual.{point}.y"], ey, rtol=0, atol=1e-14)
    a, b = rods["coupler"]
    np.testing.assert_allclose(np.hypot(res[f"visual.{a}.x"] - res[f"visual.{b}.x"],
                                        res[f"visual.{a}.y"] - res[f"visual.{b}.y"]),
                               L_coupler, rtol=1e-13)
    ground = [e for e in doc["elements"] if e["type"] == "ground"][0]["points"]
    res = simulate(path, [f"visual.{p}.{a}" for p in ground for a in "xy"])
    assert [(res[f"visual.{p}.x"][-1], res[f"visual.{p}.y"][-1]) for p in ground] == [
        (0.0, 0.0), (0.35, 0.0)]           # O2 and O4 = (L_ground, 0)


def test_slider_crank_block_follows_the_slider(build_fmu):
    """The slider is a block at its centre with its angle an output; the rod ends at
    the pin B on the slider."""
    path = build_fmu(SLIDER_CRANK, "pd").path
    doc, _, _ = read_visual(path)
    block = next(e for e in doc["elements"] if e["type"] == "block")
    assert block["body"] == "slider" and block["angle"] == "visual.slider.angle"
    c = block["center"]
    res = simulate(path, ["x_slider", "y_slider", "phi_slider", block["angle"],
                          f"visual.{c}.x", f"visual.{c}.y"])
    assert np.ptp(res["x_slider"]) > 0.01
    np.testing.assert_array_equal(res[f"visual.{c}.x"], res["x_slider"])
    np.testing.assert_array_equal(res[f"visual.{c}.y"], res["y_slider"])
    np.testing.assert_array_equal(res[block["angle"]], res["phi_slider"])


# ---- the declared pose ------------------------------------------------------------------

def test_declared_pose_of_the_double_slider(build_fmu):
    """At theta0 = pi/6, L = 1: slider 1 at (sin 30deg, 0), slider 2 at (0, cos 30deg),
    the spring's ends at the wall x = 1.5 L."""
    doc, _, _ = read_visual(build_fmu(DOUBLE_SLIDER, "lagrange-pd").path)
    declared = doc["declared"]
    assert declared["slider1"] == pytest.approx([0.5, 0.0], abs=1e-15)
    assert declared["slider2"] == pytest.approx([0.0, math.sqrt(3) / 2], abs=1e-15)
    spring = next(e for e in doc["elements"] if e["type"] == "spring")["points"]
    assert declared[spring[0]][0] == pytest.approx(0.5)
    assert declared[spring[1]][0] == pytest.approx(1.5)


def test_declared_pose_of_the_four_bar_is_its_loop_closure():
    """The bars' declared poses put A and B where the model's closed form does."""
    from codesign.fmus.four_bar import loop_closure
    d = describe(load_model(FOUR_BAR, "pd"))
    _, _, (ax, ay), (bx, by) = loop_closure(0.0, 0.35, 0.1, 0.35, 0.3)
    A, B = (float(ax), float(ay)), (float(bx), float(by))
    for point, where in (("crank_A", A), ("coupler_A", A), ("coupler_B", B),
                         ("rocker_B", B), ("rocker_O4", (0.35, 0.0)), ("crank_O2", (0, 0))):
        assert d.declared[point] == pytest.approx(where, abs=1e-14), point


def test_declared_pose_differs_from_the_assembled_one(tmp_path):
    """A pendulum declared 0.1 m off its pin: the FMU starts assembled, the JSON keeps
    the declared pose, so a player can draw the difference."""
    m = MultibodyModel("offset_pendulum", stop_time=0.1)
    L = m.design_variable("L", 1.0, (0.5, 2.0), unit="m", positive=True)
    rod = m.body("rod", mass=1, inertia=L**2 / 12, x0=L / 2 + 0.1, y0=0)
    m.revolute(m.ground, (0, 0), rod, (-L / 2, 0), name="pin")
    m.gravity(9.81)
    path = generate_fmu(m, sensitivities="none", output_dir=tmp_path).path
    doc, _, _ = read_visual(path)
    rod_points = next(e for e in doc["elements"] if e["type"] == "rod")["points"]
    np.testing.assert_allclose([doc["declared"][p] for p in rod_points], [[0.1, 0.0], [1.1, 0.0]],
                               rtol=0, atol=1e-15)
    res = simulate(path, [f"visual.{p}.{a}" for p in rod_points for a in "xy"])
    assembled = [[res[f"visual.{p}.x"][0], res[f"visual.{p}.y"][0]] for p in rod_points]
    np.testing.assert_allclose(assembled, [[0.0, 0.0], [1.0, 0.0]], rtol=0, atol=1e-10)


# ---- without a visual description -------------------------------------------------------

def test_no_visual_leaves_it_all_out(tmp_path, capsys):
    """generate-fmu --no-visual: no resources/visual.json, no annotation, no visual.*
    output."""
    assert generate_fmu_main([str(DOUBLE_SLIDER), "--variant", "lagrange-pd", "--no-visual",
                              "--sensitivities", "none", "--output-dir", str(tmp_path)]) == 0
    plain = tmp_path / "double_slider_lagrange_pd_nosens.fmu"
    assert capsys.readouterr().out.strip() == str(plain)
    doc, root, node = read_visual(plain)
    assert doc is None and node is None
    md = fmpy.read_model_description(str(plain))
    assert not [v.name for v in md.modelVariables if "visual" in v.name]
    assert [v.name for v in md.modelVariables if v.causality == "output"][-1] == "energy"


@pytest.mark.parametrize("model_file, variant", [(DOUBLE_SLIDER, "lagrange-pd"),
                                                 (CHAIN, "n2")])
def test_the_drawing_changes_no_other_variable(build_fmu, tmp_path, model_file, variant):
    """Every other output and state is the same to the bit with and without the drawing,
    in both interfaces (the chain's outputs share subexpressions with its points)."""
    plain = generate_fmu(load_model(model_file, variant), output_dir=tmp_path, visual=False)
    drawn = build_fmu(model_file, variant)
    assert plain.visual is False and drawn.visual is True
    md_plain = fmpy.read_model_description(str(plain.path))
    md = fmpy.read_model_description(str(drawn.path))
    plain_names = [v.name for v in md_plain.modelVariables]
    assert [v.name for v in md.modelVariables if not v.name.startswith("visual.")] == plain_names
    compared = [v.name for v in md_plain.modelVariables if v.causality == "output"]
    for interface in ("CoSimulation", "ModelExchange"):
        a = fmpy.simulate_fmu(str(drawn.path), output=compared, fmi_type=interface)
        b = fmpy.simulate_fmu(str(plain.path), output=compared, fmi_type=interface)
        for name in compared:
            np.testing.assert_array_equal(a[name], b[name], err_msg=f"{interface} {name}")


def test_a_lagrangian_model_without_drawing_has_no_description(tmp_path):
    m = LagrangianModel("oscillator")
    x, dx = m.coordinate("x", initial=1)
    m.set_kinetic_energy(dx**2 / 2)
    m.set_potential_energy(x**2 / 2)
    assert describe(m) is None
    result = generate_fmu(m, sensitivities="none", output_dir=tmp_path, compile=False)
    assert result.visual is False
    doc, _, node = read_visual(result.path)
    assert doc is None and node is None


# ---- the drawing API's bad input --------------------------------------------------------

def _model():
    m = LagrangianModel("pendulum")
    L = m.parameter("L", 1.0, unit="m", positive=True)
    th, _ = m.coordinate("th", initial=0.5)
    return m, L, th


@pytest.mark.parametrize("call, message", [
    (lambda m, L, th: m.draw_rod("rod", (0, 0), (L, 0), width=-1),
     "draw_rod 'rod': width -1 is not allowed: it must be a positive number of metres"),
    (lambda m, L, th: m.draw_rod("rod", (0, 0), (L, 0), width=L),
     "draw_rod 'rod': width L is not allowed: it must be a positive number of metres (a size "
     "that depends on a parameter goes through points)"),
    (lambda m, L, th: m.draw_circle("pin", "A"),
     "draw_circle 'pin': center: visual point 'A' is not declared (declared: none); declare "
     "it with draw_point or pass an (x, y) pair"),
    (lambda m, L, th: m.draw_point("A.b", (0, 0)),
     "visual point name 'A.b' is not allowed: use a letter followed by letters, digits or '_'"),
    (lambda m, L, th: (m.draw_point("A", (0, 0)), m.draw_point("A", (L, 0))),
     "visual point 'A' of model 'pendulum' is declared twice, at (0, 0) and at (L, 0); give "
     "the second another name"),
    (lambda m, L, th: m.draw_polygon("plate", [(0, 0), (L, 0)]),
     "draw_polygon 'plate': needs a list of three or more points, got [(0, 0), (L, 0)]"),
    (lambda m, L, th: m.draw_ground((0, 0)),
     "draw_ground: needs a list of two or more points, got [(0, 0)]"),
    (lambda m, L, th: m.draw_block("cart", (th, 0, 1)),
     "draw_block 'cart': center: expected a point name or an (x, y) pair of expressions, got "
     "(th, 0, 1)"),
])
def test_bad_drawing_declarations_are_one_clear_error(call, message):
    m, L, th = _model()
    with pytest.raises(ModelDefinitionError) as info:
        call(m, L, th)
    assert str(info.value) == message


def test_a_point_of_an_undeclared_symbol_is_named():
    m, L, th = _model()
    m.draw_rod("rod", (0, 0), (sp.Symbol("q") * L, 0))
    with pytest.raises(ModelDefinitionError, match=r"visual point 'rod_to' \(x\) at the declared "
                       r"initial pose and the nominal parameters: it still depends on q"):
        describe(m)


# ---- directional derivatives ------------------------------------------------------------

@pytest.mark.parametrize("model_file, variant", [(DOUBLE_SLIDER, "lagrange-pd"),
                                                 (FOUR_BAR, "pd")])
def test_directional_derivatives_of_the_points_are_their_finite_differences(
        build_fmu, model_file, variant):
    """fmi2GetDirectionalDerivative of every visual output along a random state seed
    against a central difference of the output itself (Model Exchange)."""
    import ctypes
    from fmpy.fmi2 import FMU2Model
    path = build_fmu(model_file, variant).path
    md = fmpy.read_model_description(str(path))
    fmu = FMU2Model(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                    modelIdentifier=md.modelExchange.modelIdentifier, instanceName="visual")
    fmu.instantiate()
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.newDiscreteStates()
        fmu.enterContinuousTimeMode()
        nx = len(md.derivatives)
        states = [d.variable.derivative.valueReference for d in md.derivatives]
        drawn = [v.valueReference for v in md.modelVariables if v.name.startswith("visual.")]
        x0 = (ctypes.c_double * nx)()
        fmu.fmi2GetContinuousStates(fmu.component, x0, nx)
        x0 = np.array(x0) + 0.05     # away from the initial pose's zeros
        seed = np.random.default_rng(3).standard_normal(nx)

        def outputs_at(x):
            fmu.setTime(0.3)
            fmu.setContinuousStates((ctypes.c_double * nx)(*x), nx)
            return np.array(fmu.getReal(drawn))

        h = 1e-6
        fd = (outputs_at(x0 + h * seed) - outputs_at(x0 - h * seed)) / (2 * h)
        outputs_at(x0)
        dd = np.array(fmu.getDirectionalDerivative(drawn, states, list(seed)))
        np.testing.assert_allclose(dd, fd, rtol=1e-7, atol=1e-8)
        assert np.max(np.abs(dd)) > 0.1
    finally:
        fmu.terminate()
        fmu.freeInstance()
