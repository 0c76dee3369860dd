"""Stress scenarios, quick versions (the long ones: benchmarks/stress.py).

Each checks that the FMU either simulates accurately (against a tight
reference or an invariant) or stops with an error that says what is wrong:
never silent garbage, a crash or a hang.
"""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import stress  # noqa: E402
from _common import IsolatedSimulator  # noqa: E402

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


def test_stiff_double_slider_gains_at_the_bounds(build_fmu):
    row = stress.stiff_slider(build_fmu(DOUBLE_SLIDER, "lagrange-pd").path,
                              build_fmu(DOUBLE_SLIDER, "multibody-pd").path)
    assert row["ok"], row["outcome"]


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


CVODE_GIVES_UP = pytest.mark.xfail(
    reason="m2 = 1e6: the heavy slider swings the rod through 90 deg at speed; fmpy's CVode "
           "stops with 'mxstep steps taken' at t ~ 0.62 s while scipy DOP853 simulates it "
           "and so does the FMU's own Dormand-Prince (state err 8.9e-10, sens err 9.6e-6 at "
           "rtol 1e-10; an importer-side limit, reported by benchmarks/stress.py)", strict=False)
EXTREME = [pytest.param(p, marks=CVODE_GIVES_UP) if p == {"m2": 1e6} else p for p in stress.EXTREME]


@pytest.mark.parametrize("parameters", EXTREME, ids=lambda p: ",".join(f"{k}={v:g}" for k, v in p.items()))
def test_extreme_legal_parameters_lagrange(build_fmu, parameters):
    row = stress.extreme(build_fmu(DOUBLE_SLIDER, "lagrange-pd").path, parameters)
    assert row["ok"], row["outcome"]


@pytest.mark.parametrize("parameters", [{"m1": 1e-6}, {"mb": 1e6}, {"L": 0.25}, {"L": 2.5}],
                         ids=lambda p: ",".join(f"{k}={v:g}" for k, v in p.items()))
def test_extreme_legal_parameters_multibody(build_fmu, parameters):
    row = stress.extreme(build_fmu(DOUBLE_SLIDER, "multibody-pd").path, parameters)
    assert row["ok"], row["outcome"]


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
