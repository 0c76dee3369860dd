"""Infeasible and feasible design problems on a hand-written FMU whose answers are
known in closed form: a bouncing ball (tests/third_party/bouncing_ball.c, exact
free fall between impacts, Co-Simulation only, no sensitivity outputs).

Dropped from h0 = 1 m, the ball hits the floor at t1 = sqrt(2 h0 / g) with speed
v1 = g t1 and leaves it with e v1.  For e in [0.62, 0.9] it is still on its first
rebound at T = 1 s, so h(T) = e v1 (T - t1) - g (T - t1)^2 / 2: increasing in e,
at most 0.7109 m.  Asking h(T) >= 0.8 is infeasible; the least violation is at
e = 0.9.  Asking h(T) >= 0.5 while minimising the energy (which rises with e)
puts the optimum where h(T) = 0.5.
"""
import json
import math
import subprocess
import sys
import textwrap

import pytest

from conftest import ROOT
from codesign.optimizer import DesignProblem, FinalValue, FMURunner, solve
from third_party.build import build_bouncing_ball_fmu

G, H0, T = 9.81, 1.0, 1.0
T1 = math.sqrt(2 * H0 / G)
V1 = G * T1


def height(e):
    tau = T - T1
    return e * V1 * tau - G * tau ** 2 / 2


@pytest.fixture(scope="module")
def ball(tmp_path_factory):
    return build_bouncing_ball_fmu(tmp_path_factory.mktemp("ball"))


def problem(runner, limit):
    return (DesignProblem(runner, name="popt", relative_tolerance=1e-6)
            .add_design_var("e", 0.65, 0.9)
            .add_objective("energy", FinalValue("energy"))
            .add_constraint("h(T)", FinalValue("h"), lower=limit, ref=limit))


def test_the_ball_fmu_follows_the_closed_form(ball):
    with FMURunner(ball, path="auto") as r:
        for e in (0.65, 0.75, 0.9):
            assert r.simulate({"e": e}, outputs=["h"])["h"][-1] == pytest.approx(height(e),
                                                                                 abs=1e-12)
        assert r.last_path == "cs"


def test_an_infeasible_problem_is_reported_infeasible_at_its_least_violation(ball):
    with FMURunner(ball, path="auto") as r:
        p = problem(r, 0.8).setup()
        res = solve(p, {"e": 0.7})
    assert res.status == "infeasible" and not res.success and not res.feasible, res.message
    assert res.design["e"] == pytest.approx(0.9, abs=1e-6)          # the least violation
    t = res.termination
    assert t.max_violation == pytest.approx((0.8 - height(0.9)) / 0.8, rel=1e-6)
    assert t.max_violation > t.feasibility_threshold
    [v] = t.violated
    assert v["name"] == "h(T)" and v["bound"] == "lower" and v["limit"] == 0.8
    assert v["value"] == pytest.approx(height(0.9), rel=1e-9)
    assert "h(T) = 0.71" in res.message and "0.8" in res.message
    assert any("least violation" in r for r in res.restarts)


def test_a_feasible_problem_on_the_same_fmu_converges_to_the_closed_form(ball):
    e_star = (0.5 + G * (T - T1) ** 2 / 2) / (V1 * (T - T1))      # h(T; e*) = 0.5
    with FMURunner(ball, path="auto") as r:
        p = problem(r, 0.5).setup()
        res = solve(p, {"e": 0.85})
    assert res.status == "converged", res.message
    assert res.design["e"] == pytest.approx(e_star, rel=1e-6)
    assert res.termination.active == ["h(T) >= 0.5"]


def test_the_study_reports_an_infeasible_stage_and_exits_non_zero(ball, tmp_path):
    study = tmp_path / "ball.toml"
    study.write_text(textwrap.dedent(f"""\
        [model]
        fmu = "{ball}"
        [simulation]
        relative_tolerance = 1e-6
        [design]
        e = {{ lower = 0.65, upper = 0.9, start = 0.7 }}
        [cost]
        output = "energy"
        [[constraint]]
        name = "h(T) >= 0.8 m"
        kind = "final"
        output = "h"
        lower = 0.8
        [[stage]]
        name = "popt"
        type = "popt"
        """))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", "study", str(study),
                           "--output-dir", str(out)], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "1 result(s) did not converge: popt: infeasible" in proc.stderr
    assert proc.stderr.count("\n") == 1                     # one line, no traceback
    assert "INFEASIBLE" in proc.stdout and "infeasible" in (out / "tables.txt").read_text()
    popt = json.loads((out / "results.json").read_text())["popt"]
    assert popt["status"] == "infeasible" and popt["success"] is False
    assert popt["design"]["e"] == pytest.approx(0.9, abs=1e-6)
    [v] = popt["termination"]["violated"]
    assert v["value"] == pytest.approx(height(0.9), rel=1e-9) and v["limit"] == 0.8
