"""The model builders return what they create; joints are referenced by their handle.

- Every joint method of MultibodyModel returns a `Joint`; `joint.multiplier(row)`
  is the symbol `model.multiplier(name, row)` gives (deprecated with a name), a
  row the joint does not have is an error naming the joint and its rows, and the
  shipped loader's FMU is the same whichever form it uses.
- `coordinate`, `body`, `output`, `cost`, `add_controller` return the object
  they create; `parameter` and `design_variable` return the symbol.
"""
import re

import pytest
import sympy as sp

from conftest import ROOT
from codesign.generator import (Body, Coordinate, CostIntegral, Joint, LagrangianModel,
                       ModelDefinitionError, MultibodyModel, Output, PDController)
from codesign.generator.build import generate_fmu
from codesign.generator.loading import load_model

LOADER = ROOT / "fmus" / "loader.py"


def _crank():
    m = MultibodyModel("crank")
    crank = m.body("crank", mass=1, inertia=0.1, x0=0.5, y0=0)
    slider = m.body("slider", mass=1, inertia=0.1, x0=1.5, y0=0)
    joints = {"pin": m.revolute(m.ground, (0, 0), crank, (-0.5, 0), name="pin"),
              "slide": m.translational(m.ground, slider, name="slide"),
              "motor": m.angle_driver(crank, m.time, name="motor"),
              "push": m.coordinate_driver(slider, "x", 1.5 + 0 * m.time, name="push"),
              "fix": m.fix_coordinate(crank, "phi", name="still")}
    return m, joints


def test_every_joint_method_returns_its_handle():
    m, joints = _crank()
    assert all(isinstance(j, Joint) for j in joints.values())
    assert [(j.name, j.kind, j.rows) for j in joints.values()] == [
        ("pin", "revolute", ("x", "y")), ("slide", "translational", ("angle", "normal")),
        ("motor", "driver", ("angle",)), ("push", "driver", ("x",)), ("still", "fix", ())]
    assert m.joints == {j.name: j for j in joints.values()}
    other = MultibodyModel("other")
    body = other.body("b", mass=1, inertia=1, x0=0, y0=0)
    assert other.fix(body).name == "fix_b" and other.revolute(other.ground, (0, 0), body,
                                                                 (0, 0)).name == "revolute2"


def test_the_handle_gives_the_multiplier_the_name_gives():
    m, joints = _crank()
    for joint in joints.values():
        for row in joint.rows:
            with pytest.warns(DeprecationWarning, match=r"joint\.multiplier\(row\)"):
                by_name = m.multiplier(joint.name, row)
            assert joint.multiplier(row) == by_name == sp.Symbol(f"lambda_{joint.name}_{row}",
                                                                 real=True)
            assert m.multiplier(joint, row) == by_name          # the handle, no warning


def test_a_row_the_joint_does_not_have_names_the_allowed_rows():
    m, joints = _crank()
    with pytest.raises(ModelDefinitionError,
                       match=r"^joint 'slide' \(translational\) has no row 'x'; "
                             r"its rows: angle, normal$"):
        joints["slide"].multiplier("x")
    with pytest.raises(ModelDefinitionError, match=r"joint 'still' \(fix\) has no constraint rows"):
        joints["fix"].multiplier("phi")
    with pytest.warns(DeprecationWarning), pytest.raises(
            ModelDefinitionError, match=r"no joint 'pn' \(joints: pin, slide, motor, push, still\)"):
        m.multiplier("pn", "x")
    other, _ = _crank()
    with pytest.raises(ModelDefinitionError, match="is not a joint of model 'crank'"):
        other.multiplier(joints["pin"], "x")


def _guid(model, out):
    built = generate_fmu(model, sensitivities="all", output_dir=out, compile=False)
    xml = (out / built.model_identifier / "modelDescription.xml").read_text()
    return re.search(r'guid="([^"]+)"', xml).group(1)


def test_the_loader_fmu_is_the_same_with_the_handle_or_the_name(tmp_path):
    """The energy audit uses the driver's multiplier in an output and a cost."""
    text = LOADER.read_text()
    handle = 'driver_torque = driver.multiplier("angle")'
    assert handle in text
    by_name = tmp_path / "loader_by_name.py"
    by_name.write_text(text.replace(handle, 'driver_torque = m.multiplier("driver", "angle")'))
    shipped = _guid(load_model(LOADER, "energy-audit"), tmp_path / "handle")
    with pytest.warns(DeprecationWarning):
        model = load_model(by_name, "energy-audit")
    assert _guid(model, tmp_path / "name") == shipped


def test_builders_return_what_they_create():
    m = LagrangianModel("cart")
    k = m.parameter("k", 100.0, unit="N/m")
    assert k == sp.Symbol("k", real=True) and m.parameters["k"].symbol == k
    c = m.design_variable("c", 1.0, (0.1, 10.0))
    assert c == m.parameters["c"].symbol
    x = m.coordinate("x", initial=0.1, unit="m")
    assert isinstance(x, Coordinate) and m.coordinates == [x] and x.velocity_unit == "m/s"
    q, dq = x                                             # unpacks as its symbols
    assert (q, dq) == (x.symbol, x.velocity) == (sp.Symbol("x", real=True),
                                                 sp.Symbol("dx", real=True))
    pd = PDController("pd", kp=k, kd=c, error=q, error_rate=dq)
    assert m.add_controller(pd) is pd
    y = m.output("y", 2 * q, unit="m")
    assert isinstance(y, Output) and m.outputs[-1] is y and y.expr == 2 * q
    J = m.cost("J", q**2)
    assert isinstance(J, CostIntegral) and m.costs[-1] is J

    mb = MultibodyModel("rod")
    rod = mb.body("rod", mass=1, inertia=1, x0=0, y0=0)
    assert isinstance(rod, Body) and mb.bodies["rod"] is rod
