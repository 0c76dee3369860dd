"""Stress scenarios, quick versions (the long ones: benchmarks/stress.py).

Each checks that the FMU either simulates accurately (against a tight
reference or an invariant) or stops with an error that says what is wrong:
never silent garbage, a crash or a hang.  Legal extreme parameters must
simulate (a refusal fails), against the hand-derived double slider of
tests/reference_double_slider.py as well as against scipy on the same FMU.
"""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import stress  # noqa: E402
from _common import IsolatedSimulator  # noqa: E402

import reference_double_slider as ref  # noqa: E402
from codesign.optimizer import FMURunner  # noqa: E402

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

DOUBLE_SLIDER = ROOT / "fmus" / "double_slider.py"
SLIDER_CRANK = ROOT / "fmus" / "slider_crank.py"
LOADER = ROOT / "fmus" / "loader.py"


def test_long_horizon_baumgarte_keeps_constraints_and_energy(build_fmu):
    path = build_fmu(SLIDER_CRANK, "conservative", "none").path
    on = stress.long_horizon(path, 50.0, (10.0, 10.0))
    off = stress.long_horizon(path, 50.0, (0.0, 0.0))
    assert on["ok"], on["outcome"]
    assert on["details"]["constraint_norm"] < 1e-6
    assert on["details"]["energy_drift"] < 1e-3
    # without stabilisation the position constraints drift (that is what alpha, beta fix)
    assert off["ok"], off["outcome"]
    assert off["details"]["constraint_norm"] > 10 * on["details"]["constraint_norm"]


@pytest.mark.solver_check        # against scipy on the same FMU, and the other form
def test_stiff_double_slider_gains_at_the_bounds(build_fmu):
    row = stress.stiff_slider(build_fmu(DOUBLE_SLIDER, "lagrange-pd").path,
                              build_fmu(DOUBLE_SLIDER, "multibody-pd").path)
    assert row["ok"], row["outcome"]


@pytest.mark.solver_check        # the FMU's paths against scipy on the same FMU
def test_stiff_loader_thesis_gains(build_fmu):
    # states only here (the FMU test_loader builds too); with sensitivities: benchmarks/stress.py
    row = stress.stiff_loader(build_fmu(LOADER, "nominal", "none").path, rtol=1e-10)
    assert row["ok"], row["outcome"]
    # an explicit method is held to small steps by stability (a few ms), whatever its tolerance
    assert row["details"]["rk45_mean_step_s"] < 0.01


def test_singular_start_is_refused_with_a_message(build_fmu):
    row = stress.singular_start(build_fmu(SLIDER_CRANK, "conservative").path)
    assert row["ok"], row["outcome"]


def test_passing_close_to_the_singular_configuration_stays_accurate(build_fmu):
    row = stress.singular_crossing(build_fmu(SLIDER_CRANK, "conservative").path, 0.499)
    assert row["ok"], row["outcome"]
    assert row["details"]["passed"]


# fmpy's CVode calls the FMU from ctypes callbacks; the runner keeps a failed call
# there from printing a traceback (the SimulationError carries the FMU's message)
NO_CALLBACK_TRACEBACKS = pytest.mark.filterwarnings(
    "error::pytest.PytestUnraisableExceptionWarning")


@NO_CALLBACK_TRACEBACKS
def test_running_into_the_singular_configuration_is_never_silent(build_fmu):
    """r = l: the run stops (SimulationError) or keeps energy and constraints."""
    row = stress.singular_crossing(build_fmu(SLIDER_CRANK, "conservative").path, 0.5)
    if row["details"].get("stopped"):
        assert row["details"]["message"]
    else:
        assert row["ok"], row["outcome"]


@NO_CALLBACK_TRACEBACKS
def test_running_into_the_singular_configuration_names_it(build_fmu):
    """Since the scaled Schur-complement pivot check (a pivot below 1e-7 is an FMI
    error), the stop names the singular KKT matrix instead of CVode's 'mxstep'."""
    row = stress.singular_crossing(build_fmu(SLIDER_CRANK, "conservative").path, 0.5)
    assert row["details"].get("names_singularity"), row["outcome"]


def hand_reference_errors(fmu_path, parameters, path="me", rtol=1e-10):
    """theta, dtheta and J of the FMU (on `path`) against the hand-derived double
    slider of tests/reference_double_slider.py (scipy DOP853 at 1e-12 on its own
    numpy right-hand side): max |FMU - reference| / max |reference| of each.

    A refusal of the parameters is a SimulationError here, so a legal extreme
    that the FMU does not simulate fails the test."""
    with FMURunner(fmu_path) as r:
        res = r.simulate(parameters, outputs=["theta", "dtheta", "J"], relative_tolerance=rtol,
                         output_interval=0.04, path=path)
    assert res["time"][-1] == pytest.approx(2.0)
    expected = ref.simulate(res["time"], "pd", **parameters)
    errors = {}
    for i, name in enumerate(["theta", "dtheta", "J"]):
        assert np.all(np.isfinite(res[name])), name
        errors[name] = float(np.max(np.abs(res[name] - expected[:, i]))
                             / np.max(np.abs(expected[:, i])))
    return errors


# CVode at rtol 1e-10 against the hand reference: at most 4.1e-8 (J at L = 0.25)
HAND_BOUND = 1e-6
HEAVY_SLIDER = {"m2": 1e6}
LEGAL_EXTREMES = [p for p in stress.EXTREME if p != HEAVY_SLIDER]


def extreme_ids(p):
    return ",".join(f"{k}={v:g}" for k, v in p.items())


def assert_simulates_accurately(fmu_path, parameters):
    """A legal extreme must simulate: against DOP853 on the same FMU (states and
    sensitivities, benchmarks/stress.py) and against the hand-derived reference."""
    row = stress.extreme(fmu_path, parameters)
    assert row["ok"], row["outcome"]
    # stress.extreme counts a refusal with a message as ok; here it is not
    assert "state_error" in row["details"], row["outcome"]
    errors = hand_reference_errors(fmu_path, parameters)
    assert max(errors.values()) < HAND_BOUND, errors


@pytest.mark.parametrize("parameters", LEGAL_EXTREMES, ids=extreme_ids)
def test_extreme_legal_parameters_lagrange(build_fmu, parameters):
    assert_simulates_accurately(build_fmu(DOUBLE_SLIDER, "lagrange-pd").path, parameters)


@pytest.mark.parametrize("parameters", [{"m1": 1e-6}, {"mb": 1e6}, {"L": 0.25}, {"L": 2.5}],
                         ids=extreme_ids)
def test_extreme_legal_parameters_multibody(build_fmu, parameters):
    assert_simulates_accurately(build_fmu(DOUBLE_SLIDER, "multibody-pd").path, parameters)


@NO_CALLBACK_TRACEBACKS
def test_heaviest_slider_cvode_gives_up_and_the_embedded_solver_is_accurate(build_fmu):
    """m2 = 1e6: the heavy slider swings the rod through 90 deg at speed.  fmpy's
    CVode stops with 'mxstep steps taken' (at t ~ 0.62 s: an importer-side limit,
    reported by benchmarks/stress.py); the FMU's own Dormand-Prince simulates it:
    against scipy DOP853 at 1e-12 on the same FMU (measured: states 9.1e-10,
    sensitivities 1.1e-5, that reference's own error 2.1e-6) and against the
    hand-derived reference (measured: 1.5e-9, dtheta)."""
    path = build_fmu(DOUBLE_SLIDER, "lagrange-pd").path
    row = stress.extreme(path, HEAVY_SLIDER)
    details = row["details"]
    assert details.get("cvode_only_failure"), row["outcome"]
    assert "mxstep steps taken before reaching tout" in details["message"], details["message"]
    assert details["embedded_state_error"] < 1e-7, row["outcome"]
    assert details["embedded_sens_error"] < 1e-4, row["outcome"]
    errors = hand_reference_errors(path, HEAVY_SLIDER, path="cs-dopri")
    assert max(errors.values()) < 1e-7, errors


BOX = {"L": (0.25, 2.5), "k": (0.0, 500.0), "c": (0.0, 500.0), "Kp": (0.0, 500.0),
       "Kd": (0.0, 500.0)}
designs = st.fixed_dictionaries({n: st.floats(lo, hi, allow_nan=False) for n, (lo, hi) in BOX.items()})


@pytest.fixture(scope="module", params=["lagrange-pd", "multibody-pd"])
def isolated(request, build_fmu):
    path = build_fmu(DOUBLE_SLIDER, request.param).path
    assert stress.design_box(path) == BOX
    with IsolatedSimulator(path, ["J", "d(J)/d(L)", "d(J)/d(Kp)"], timeout_s=30) as sim:
        yield sim


@settings(max_examples=15, deadline=40000, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(design=designs)
def test_random_designs_simulate_or_fail_cleanly(isolated, design):
    outcome, detail = isolated.run(design)
    assert outcome in ("ok", "simulation_error"), f"{outcome}: {detail}"
    if outcome == "ok":
        assert detail["finite"], detail
        assert math.isclose(detail["time_end"], 2.0)
    else:
        assert detail and "failed" in detail


def test_isolated_simulator_reports_a_hang_as_timeout(build_fmu):
    path = build_fmu(DOUBLE_SLIDER, "lagrange-pd").path
    with IsolatedSimulator(path, ["J"], timeout_s=0.5) as sim:
        # fmpy's Euler steps from output point to output point: 2e6 Python steps
        outcome, _ = sim.run({}, solver="Euler", step_size=1e-6, output_interval=1e-6)
        assert outcome == "timeout"
        outcome, detail = sim.run({})           # a fresh worker takes over
        assert outcome == "ok" and np.isfinite(detail["final"]["J"])
