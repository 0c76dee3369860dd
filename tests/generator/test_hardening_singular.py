"""A singular pose of a parallelogram four-bar (crank and rocker of one length,
coupler and ground of another): the crank falls from theta0 = 1.2 through
theta = 0, where all links are collinear and Phi_q loses rank.  Every path
must stop there with an error that says the configuration is singular (a
large integrator step used to pass it unseen), and a model that starts in
that pose is reported as such, not as a redundant joint set."""
import re

import pytest
import sympy as sp

from codesign.generator import ModelDefinitionError, MultibodyModel, generate_fmu
from codesign.optimizer import FMURunner, ModelEvaluationError

CRANK, COUPLER = 0.3, 1.0


def four_bar(theta0):
    m = MultibodyModel("parallelogram", "parallelogram four-bar", stop_time=2.0,
                       tolerance=1e-8)
    g = m.parameter("g", 9.81, unit="m/s2")
    th0 = m.parameter("theta0", theta0, unit="rad")
    mass = m.parameter("mass", 1.0, unit="kg", positive=True)
    a, b = CRANK, COUPLER
    ax, ay = a * sp.cos(th0), a * sp.sin(th0)
    crank = m.body("crank", mass=mass, inertia=mass * a**2 / 12, x0=ax / 2, y0=ay / 2, phi0=th0)
    coupler = m.body("coupler", mass=mass, inertia=mass * b**2 / 12, x0=ax + b / 2, y0=ay)
    rocker = m.body("rocker", mass=mass, inertia=mass * a**2 / 12, x0=b + ax / 2, y0=ay / 2,
                    phi0=th0)
    m.revolute(m.ground, (0, 0), crank, (-a / 2, 0), name="O")
    m.revolute(crank, (a / 2, 0), coupler, (-b / 2, 0), name="A")
    m.revolute(coupler, (b / 2, 0), rocker, (a / 2, 0), name="B")
    m.revolute(m.ground, (b, 0), rocker, (-a / 2, 0), name="D")
    m.gravity(g)
    return m


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return generate_fmu(four_bar(1.2), sensitivities="none",
                        output_dir=tmp_path_factory.mktemp("fourbar")).path


@pytest.mark.parametrize("path", ["me", "cs-dopri", "cs-dop853", "cs-adams", "cs-rosenbrock"])
def test_every_path_stops_at_the_singular_pose(fmu, path):
    with FMURunner(fmu, path=path) as r:
        # the crank reaches theta = 0 at t ~ 0.35 s and theta = -pi at t ~ 0.64 s
        with pytest.raises(ModelEvaluationError) as info:
            r.simulate(relative_tolerance=1e-8, outputs=["phi_crank"])
    message = str(info.value)
    assert "singular" in message, message
    times = [float(v) for v in re.findall(r"t = ([0-9.eE+-]+)", message)]
    assert times and all(0.3 < t < 0.4 for t in times), message


def test_passing_near_the_pose_without_reaching_it_is_fine(fmu):
    # let it fall only a little: far from theta = 0 the check stays quiet
    with FMURunner(fmu, path="cs-dopri") as r:
        res = r.simulate(stop_time=0.25, relative_tolerance=1e-8, outputs=["phi_crank"])
    assert res["phi_crank"][-1] > 0.05


def test_an_initially_singular_pose_is_named(tmp_path):
    with pytest.raises(ModelDefinitionError) as info:
        generate_fmu(four_bar(0.0), sensitivities="none", output_dir=tmp_path)
    message = str(info.value)
    assert message.startswith("the initial pose is singular: "), message
    assert all(f"'{j}'" in message for j in "OAB") and "joint 'D'" in message, message
    assert "redundant" not in message
