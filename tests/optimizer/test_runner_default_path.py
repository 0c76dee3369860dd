"""FMURunner's default path works on any FMU: Model Exchange where the FMU has it
(the results are those of path="me", bit for bit), and on a Co-Simulation-only
FMU (a hand-written bouncing ball, tests/third_party/) its own Co-Simulation,
checked against the ball's closed form."""
import math

import numpy as np
import pytest

from conftest import DOUBLE_SLIDER
from codesign.optimizer import FMURunner
from third_party.build import build_bouncing_ball_fmu

G, H0, T = 9.81, 1.0, 1.0


def height_at_T(e):
    """h(T) on the first rebound (e in [0.62, 0.9]): free fall, impact, rise."""
    t1 = math.sqrt(2 * H0 / G)
    tau = T - t1
    return e * G * t1 * tau - G * tau ** 2 / 2


@pytest.fixture(scope="module")
def ball(tmp_path_factory):
    return build_bouncing_ball_fmu(tmp_path_factory.mktemp("ball"))


def test_the_default_runs_a_co_simulation_only_fmu(ball):
    with FMURunner(ball) as r:
        assert not r.has_model_exchange and r.path_choice == "auto"
        res = r.simulate({"e": 0.75}, outputs=["h"])
        assert r.last_path == "cs"
        assert res["h"][-1] == pytest.approx(height_at_T(0.75), abs=1e-12)
    with FMURunner(ball, path="cs") as r:
        assert np.array_equal(r.simulate({"e": 0.75}, outputs=["h"])["h"], res["h"])


def test_an_explicit_me_path_on_it_still_says_why_not(ball):
    with pytest.raises(ValueError, match="path 'me': bouncing_ball.fmu has no Model Exchange"):
        FMURunner(ball, path="me")


def test_the_default_on_an_fmu_with_model_exchange_is_me(build_fmu):
    fmu = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "none").path
    names = ["theta", "J"]
    with FMURunner(fmu) as default, FMURunner(fmu, path="me") as me:
        a = default.simulate({"L": 1.2}, outputs=names)
        b = me.simulate({"L": 1.2}, outputs=names)
        assert default.last_path == "me" == default.path_choice
    for n in names:
        assert np.array_equal(a[n], b[n])
