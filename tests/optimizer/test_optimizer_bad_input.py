"""Bad input to the optimiser: clear, typed errors naming the problem; a
simulation failure in the middle of an optimisation is a bad point, not a crash."""
import subprocess
import sys

import pytest

from conftest import DOUBLE_SLIDER, ROOT
from codesign.optimizer import FMURunner, SimulationError
from codesign.optimizer.formulations import tracking_problem
from codesign.optimizer.problem import DesignProblem, ProblemError
from codesign.optimizer.solve import solve

DESIGN = ["L", "k", "c", "Kp", "Kd"]
NOMINAL = {"L": 1.0, "k": 100.0, "c": 10.0, "Kp": 100.0, "Kd": 10.0}


@pytest.fixture(scope="module")
def fmu(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd").path


def test_unknown_design_variable(fmu):
    with pytest.raises(ProblemError, match=r"unknown design variable 'Lx'.*L, k, c, Kp, Kd"):
        DesignProblem(fmu).add_design_var("Lx")


def test_bounds_in_the_wrong_order(fmu):
    with pytest.raises(ProblemError, match=r"bounds of 'k' are in the wrong order: lower 300 > upper 200"):
        DesignProblem(fmu).add_design_var("k", 300, 200)


def test_bounds_outside_the_fmu_range(fmu):
    with pytest.raises(ProblemError, match=r"bounds \[0.1, 2\] of 'L' leave the FMU's range \[0.25, 2.5\]"):
        DesignProblem(fmu).add_design_var("L", 0.1, 2.0)


def test_start_outside_the_bounds(fmu):
    p = tracking_problem(fmu, DESIGN).setup()
    with pytest.raises(ProblemError, match=r"start value Kp = 600 is outside its bounds \[0, 500\]"):
        solve(p, {**NOMINAL, "Kp": 600.0})


def test_start_with_an_unknown_or_missing_variable(fmu):
    p = tracking_problem(fmu, ["L", "k"]).setup()
    with pytest.raises(ProblemError, match="unknown design variable.*Kq"):
        solve(p, {"L": 1.0, "k": 100.0, "Kq": 1.0})
    with pytest.raises(ProblemError, match="no start value for k"):
        solve(p, {"L": 1.0})


def test_fmu_without_sensitivities(build_fmu):
    """Exact gradients need the sensitivity outputs; by default (auto) the problem
    takes finite differences instead, and says so."""
    path = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "none").path
    p = tracking_problem(path, DESIGN, gradients="exact")
    with pytest.raises(ProblemError, match=r"lacks the output\(s\) d\(J\)/d\(L\), .*"
                                           r"for exact gradients.*gradients='fd'"):
        p.setup()
    auto = tracking_problem(path, DESIGN).setup()
    assert auto.gradient_mode == "fd" and auto.describe_gradients().startswith("finite")
    with pytest.raises(ProblemError, match="gradients must be one of auto, exact, fd"):
        tracking_problem(path, DESIGN, gradients="adjoint")


def test_fmu_with_some_sensitivities_only(build_fmu):
    path = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "L").path
    assert tracking_problem(path, ["L"]).setup().gradient_mode == "exact"
    with pytest.raises(ProblemError, match=r"d\(J\)/d\(Kp\)"):
        tracking_problem(path, ["L", "Kp"], gradients="exact").setup()
    assert tracking_problem(path, ["L", "Kp"]).setup().gradient_mode == "fd"


def test_unknown_method(fmu):
    p = tracking_problem(fmu, DESIGN).setup()
    with pytest.raises(ProblemError, match="unknown method 'BFGS'"):
        solve(p, NOMINAL, method="BFGS")


def test_failed_simulation_mid_run_is_a_bad_point(fmu):
    """Bounds that let L reach non-physical values (L <= 0): the FMU refuses
    to initialise there (an FMI error); the run steps back and goes on."""
    with FMURunner(fmu) as r:
        with pytest.raises(SimulationError, match="parameter L"):
            r.simulate({"L": -1.0}, ["J"])
        for method in ("SLSQP", "trust-constr"):
            p = tracking_problem(r, DESIGN, bounds={"L": (-1.0, 2.5)},
                                 enforce_fmu_bounds=False).setup()
            res = solve(p, NOMINAL, method=method)
            J0 = p.evaluate(p.vector(NOMINAL)).values["J"][0]
            assert res.design["L"] > 0 and res.objective < J0
            assert res.feasible
            if method == "SLSQP":                      # this run does step on L < 0
                assert res.bad_points and "parameter L" in res.bad_points[0].message
                assert all(b.design["L"] <= 0 for b in res.bad_points)


def test_failed_start_is_reported(fmu):
    p = tracking_problem(fmu, DESIGN, bounds={"L": (-1.0, 2.5)}, enforce_fmu_bounds=False).setup()
    with pytest.raises(SimulationError, match="start design does not simulate"):
        solve(p, {**NOMINAL, "L": -0.5})


def run(*args):
    return subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", *args], capture_output=True,
                          text=True, cwd=ROOT)


@pytest.mark.parametrize("args, message", [
    (["study", "triple-slider"], "unknown study 'triple-slider'"),
    (["study", "double-slider", "--samples", "1"], "--samples must be at least 2"),
    (["study", "double-slider", "--fmu", "missing.fmu"], "--fmu missing.fmu does not exist"),
])
def test_study_cli_user_errors(args, message, tmp_path):
    proc = run(*args, "--output-dir", str(tmp_path))
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [f"codesign: error: {message}" +
                                                proc.stderr.strip().split(message, 1)[1]]
    assert "Traceback" not in proc.stderr


def test_study_cli_with_an_fmu_lacking_sensitivities(build_fmu, tmp_path):
    path = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "none").path
    proc = run("study", "double-slider", "--fmu", str(path), "--output-dir", str(tmp_path),
               "--quiet")
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    # the study reports sensitivities and its S-opt reads them: refused before any stage,
    # every table and stage that needs them on its own line, like a compiler
    first, *lines = proc.stderr.strip().splitlines()
    assert first.startswith("codesign: error: ") and "double_slider.toml" in first
    assert f"{len(lines)} problems" in first and len(lines) >= 2
    assert all(line.startswith("  ") and "double_slider.toml: " in line for line in lines)
    assert any("[metrics] sensitivities" in line and "d(theta)/d(L)" in line for line in lines)
    assert any("[[stage]] 'sopt'" in line and "d(theta)/d(L)" in line for line in lines)
    assert not (tmp_path / "results.json").exists()
