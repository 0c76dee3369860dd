"""codesign check: the FMU's sensitivity outputs against finite differences of
the FMU itself; it passes on correct FMUs with its defaults (the tolerance
from the threshold, the step from the tolerance, the points next to declared
non-smooth times skipped), and names a planted error with advice."""
import subprocess
import sys

import numpy as np
import pytest

from conftest import DOUBLE_SLIDER, ROOT
from codesign.optimizer import FMURunner
from codesign.optimizer.check import (NonSmoothTime, check_sensitivities, declared_non_smooth_times,
                             evaluate_time_expression, finite_difference_step, format_advice,
                             format_report, passes, reference_tolerance)
from codesign.optimizer.errors import OptimizerError

FOUR_BAR = ROOT / "fmus" / "four_bar.py"


@pytest.fixture(scope="module")
def fmu(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd", "L,Kp").path


@pytest.fixture(scope="module")
def four_bar(build_fmu):
    return build_fmu(FOUR_BAR, "pd", "all").path


def run(*args):
    return subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", "check", *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_a_correct_fmu_passes(fmu):
    with FMURunner(fmu, path="auto") as r:
        reports = check_sensitivities(r, {"L": 1.2})
    assert {c.parameter for c in reports} == {"L", "Kp"}
    assert passes(reports, 1e-6), [(c.parameter, c.worst, c.signal) for c in reports]
    assert all("d(J)/d(" + c.parameter + ")" in c.signals for c in reports)


def test_a_planted_error_is_found_and_named(fmu):
    """One sensitivity output off by 0.5 % over the second half of the run."""
    with FMURunner(fmu, path="auto") as r:
        def wrong(params, outputs):
            res = r.simulate(params, outputs, relative_tolerance=1e-10).copy()
            if "d(theta)/d(L)" in outputs:
                late = res["time"] > 1.0
                res["d(theta)/d(L)"][late] *= 1.005
            return res
        reports = check_sensitivities(r, simulate=wrong)
    by = {c.parameter: c for c in reports}
    assert by["L"].signal == "d(theta)/d(L)" and by["L"].time > 1.0
    assert 1e-3 < by["L"].worst < 1e-2
    assert by["Kp"].worst < 1e-6 and not passes(reports, 1e-4)


def test_cli(fmu, tmp_path):
    ok = run(str(fmu), "--set", "L=0.8")
    assert ok.returncode == 0, ok.stderr
    assert "all within the threshold" in ok.stdout and "d(" in ok.stdout
    assert "what to try" not in ok.stdout
    strict = run(str(fmu), "--threshold", "1e-14")
    assert strict.returncode == 1 and "ABOVE THE THRESHOLD" in strict.stdout
    # the tolerance follows the threshold down to the solvers' floor, and says so
    assert "simulations at rtol 1e-13 (threshold x 1e-3" in strict.stdout
    assert "what to try:" in strict.stdout and "as tight as the solvers go" in strict.stdout
    bad = run(str(fmu), "--threshold", "0")
    assert bad.returncode == 2 and "--threshold must be positive" in bad.stderr
    for option, value, message in (("--step", "-1", "--step must be positive"),
                                   ("--tolerance", "2", "--tolerance = 2.0 is not allowed"),
                                   ("--parameters", "L,Kq", "parameters Kq: double_slider_"
                                    "lagrange_pd_sens_L_Kp.fmu has no sensitivity outputs with "
                                    "respect to it; it has them for L, Kp")):
        bad = run(str(fmu), option, value)
        assert bad.returncode == 2 and message in bad.stderr, bad.stderr
        assert "Traceback" not in bad.stderr


def test_the_four_bar_passes_with_the_default_options(four_bar):
    """Its reference move ends at t_move = 1 s inside the run: the default check (rtol
    from the threshold, the step from rtol) passes, and says what it skipped."""
    proc = run(str(four_bar))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert "simulations at rtol 1e-08 (threshold x 1e-3; --tolerance to change)" in out
    assert f"relative step {finite_difference_step(1e-8):.3g} (balances truncation" in out
    assert ("skipped: 3 of 501 output points, within one output interval of the non-smooth "
            "time(s) t = 1 declared by the FMU") in out
    for p in ("L_coupler", "Kp", "Kd", "k", "c"):
        assert any(line.startswith(p + " ") for line in out.splitlines()), p
    assert "all within the threshold 1e-05" in out
    given = run(str(four_bar), "--parameters", "Kd", "--tolerance", "1e-9", "--step", "1e-3")
    assert given.returncode == 0, given.stdout
    assert "rtol 1e-09 (--tolerance); relative step 0.001 (--step)" in given.stdout
    assert [line.split()[0] for line in given.stdout.splitlines()[3:4]] == ["Kd"]


def _scaled(runner, output, factor, when=lambda t: np.ones_like(t, dtype=bool)):
    """The check's own simulations (outputs at the solver steps, its default
    tolerance) with one output multiplied by `factor` where `when(t)`."""
    def simulate(params, outputs):
        res = runner.simulate({"cs_interpolate": False, **params}, outputs,
                              relative_tolerance=reference_tolerance(1e-5)).copy()
        if output in outputs:
            where = when(res["time"])
            res[output][where] *= factor
        return res
    return simulate


def test_a_sensitivity_wrong_by_a_tenth_of_a_percent_fails_with_advice(four_bar):
    with FMURunner(four_bar, path="auto") as r:
        reports = check_sensitivities(r, simulate=_scaled(r, "d(theta_rocker)/d(L_coupler)",
                                                           1 + 1e-3))
    by = {c.parameter: c for c in reports}
    assert by["L_coupler"].signal == "d(theta_rocker)/d(L_coupler)"
    assert 5e-4 < by["L_coupler"].worst < 1.1e-3
    assert all(by[p].worst < 1e-6 for p in ("Kp", "Kd", "k", "c"))
    assert not passes(reports, 1e-5)
    assert "ABOVE THE THRESHOLD" in format_report(reports, 1e-5)
    advice = format_advice(reports, 1e-5, relative_tolerance=1e-8)
    t = by["L_coupler"].time
    assert advice.splitlines()[:2] == [
        "what to try:",
        f"  L_coupler: d(theta_rocker)/d(L_coupler) at t = {t:g}, {abs(t - 1):.3g} s "
        f"{'after' if t >= 1 else 'before'} the non-smooth time t_move = 1"]
    for hint in ("a tighter --tolerance (now 1e-08; try 1e-10)", "another --step",
                 "--parameters L_coupler", "Model.non_smooth_time"):
        assert hint in advice, hint
    assert format_advice([by["Kp"]], 1e-5, relative_tolerance=1e-8) == ""


def test_the_points_next_to_a_non_smooth_time_are_skipped_and_counted(four_bar):
    """An error only within one output interval (4 ms) of t_move, as a solver's
    interpolant across the kink makes: skipped where the FMU declares the time,
    found where it is not declared."""
    with FMURunner(four_bar, path="auto") as r:
        declared = declared_non_smooth_times(r)
        assert [(n.expression, n.value) for n in declared] == [("0", 0.0), ("t_move", 1.0)]
        wrong = _scaled(r, "d(u)/d(Kp)", 1.01, when=lambda t: np.abs(t - 1.0) <= 0.004 + 1e-9)
        skipped = check_sensitivities(r, names=["Kp"], simulate=wrong)
        found = check_sensitivities(r, names=["Kp"], simulate=wrong, non_smooth_times=[])
    assert passes(skipped, 1e-5) and skipped[0].skipped == 3 and skipped[0].points == 501
    assert skipped[0].skipped_times == (1.0,)
    assert not passes(found, 1e-5) and found[0].skipped == 0
    assert abs(found[0].time - 1.0) <= 0.004 + 1e-9 and found[0].signal == "d(u)/d(Kp)"


def test_a_non_smooth_time_that_moves_with_the_parameter_widens_the_window(four_bar):
    """20 Kd - 19.5 s is 0.5 s at Kd = 1; the finite differences move it by 20 x the
    step: every point between its perturbed places, and one interval beyond, is out."""
    moving = [NonSmoothTime("20*Kd - 19.5", 0.5, "a time that depends on Kd")]
    with FMURunner(four_bar, path="auto") as r:
        reports = check_sensitivities(r, names=["Kd", "Kp"], non_smooth_times=moving)
    by = {c.parameter: c for c in reports}
    h = by["Kd"].step
    t = np.linspace(0, 2, 501)
    expected = int(np.sum(np.abs(t - 0.5) <= 20 * h + 0.004 + 1e-9))
    assert by["Kd"].skipped == expected > 3
    assert by["Kp"].skipped == 3                      # Kp does not move it: one interval
    assert by["Kd"].non_smooth_times == (("20*Kd - 19.5", pytest.approx(0.5)),)


def test_the_tolerance_follows_the_threshold_and_the_step_the_tolerance():
    assert reference_tolerance(1e-5) == pytest.approx(1e-8)
    assert reference_tolerance(1e-14) == 1e-13 and reference_tolerance(1.0) == 1e-6
    # truncation s^4 / (4 r^5) equals a quarter of the noise 2 B eps / s at the step
    for eps, outputs_at_steps, noise in ((1e-8, True, 1e-3), (1e-10, False, 1.0)):
        s = finite_difference_step(eps, outputs_at_steps)
        assert s**4 / (4 * 0.125**5) == pytest.approx(0.25 * 2 * noise * eps / s)


@pytest.mark.parametrize("expression, value", [
    ("t_move", 1.0), ("2*t_move/3 + 0.5", 2 / 3 + 0.5), ("pi*sqrt(tf)/2", np.pi),
    ("Max(t_move, tf) - Min(0, -1)", 5.0), ("atan2(1, 1)*E", np.pi / 4 * np.e),
    ("-t_move**2", -1.0),
])
def test_non_smooth_time_expressions_evaluate(expression, value):
    assert evaluate_time_expression(expression, {"t_move": 1.0, "tf": 4.0}) == \
        pytest.approx(value)


@pytest.mark.parametrize("expression, message", [
    ("__import__('os')", "is not allowed"), ("t.real", "is not allowed"),
    ("t_off", "'t_off' is not a parameter of the FMU"), ("sqrt(-t_move)", "cannot be evaluated"),
    ("1/(t_move - 1)", "cannot be evaluated"), ("t_move +", "not an expression"),
    ("sqrt(t_move, x=1)", "is not allowed"),
])
def test_other_expressions_are_refused(expression, message):
    with pytest.raises(OptimizerError, match="non-smooth time") as exc:
        evaluate_time_expression(expression, {"t_move": 1.0})
    assert message in str(exc.value)


def test_an_fmu_without_sensitivities_is_refused(build_fmu):
    with FMURunner(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "none").path) as r:
        with pytest.raises(OptimizerError, match="no sensitivity outputs"):
            check_sensitivities(r)
