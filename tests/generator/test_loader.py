"""The construction loader of docs/models/loader.md (thesis chapter 6)."""
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from conftest import ROOT
from codesign.optimizer import FMURunner
from codesign.optimizer.scipy_driver import ScipyFMUIntegrator

LOADER = ROOT / "fmus" / "loader.py"
THESIS_GAINS = dict(a1=31011.0, a2=1008.9, c1=3.594e11, c2=5.193e10)


@pytest.fixture(scope="module")
def loader(build_fmu):
    built = build_fmu(LOADER, "nominal", "all")
    with FMURunner(built.path) as r:
        yield built, r


def test_loader_validates_and_stays_assembled_and_level(loader):
    built, r = loader
    assert validate_fmu(str(built.path)) == []
    res = r.simulate(outputs=["th7", "th2", "constraint_norm", "constraint_velocity_norm",
                              "L_tilt", "L_lift"], relative_tolerance=1e-10, output_interval=0.01)
    assert len(res) == 301
    assert res["th2"][-1] == pytest.approx(np.pi / 4, abs=1e-9)       # the boom rose 45 deg
    assert np.max(res["constraint_norm"]) < 1e-8
    assert np.max(np.abs(res["th7"])) < 5e-3                           # within a few mrad
    assert res["L_tilt"][0] == pytest.approx(1.500, abs=1e-3)          # spec: 1.500 m
    assert res["L_lift"][0] == pytest.approx(1.384, abs=1e-3)          # spec: 1.384 m
    # if the bucket is held level the tilt cylinder shortens and the lift one lengthens
    assert res["L_tilt"][-1] < res["L_tilt"][0] and res["L_lift"][-1] > res["L_lift"][0]


def test_energy_balances_the_work_of_driver_and_actuator(build_fmu):
    built = build_fmu(LOADER, "energy-audit", "none")
    with FMURunner(built.path) as r:
        res = r.simulate(outputs=["energy", "W_driver", "W_tilt"], relative_tolerance=1e-10,
                         output_interval=0.01)
    change = res["energy"] - res["energy"][0]
    imbalance = change - res["W_driver"] - res["W_tilt"]
    assert np.max(np.abs(change)) > 1e4                     # the boom lifts: tens of kJ
    assert np.max(np.abs(imbalance)) < 1e-7 * np.max(np.abs(change))


def test_sensitivities_match_finite_differences_with_reassembly(loader):
    _, r = loader
    # the bucket angle and J (the spec), and the tilt bodies that the pin moves at t = 0
    signals = ["th7", "J", "x3", "y4"]
    names = [f"d({s})/d({p})" for p in r.design_variables for s in signals]
    tol = 1e-12   # FD of runs at 1e-11 is noise-limited at the 1e-5 level (measured)
    exact = r.simulate(outputs=signals + names, relative_tolerance=tol, output_interval=0.03)
    assert list(r.design_variables) == ["x_A", "y_A", "a1", "a2", "c1", "c2"]
    for p, var in r.design_variables.items():
        p0, h = float(var.start), 1e-3 * float(var.nominal)
        runs = {k: r.simulate({p: p0 + k * h}, outputs=signals, relative_tolerance=tol,
                              output_interval=0.03) for k in (-2, -1, 1, 2)}
        for s in signals:
            if s in ("x3", "y4") and p not in ("x_A", "y_A"):
                continue   # the tilt bodies' positions react to the gains only at 1e-8 m
            # fourth-order central difference
            fd = (runs[-2][s] - 8 * runs[-1][s] + 8 * runs[1][s] - runs[2][s]) / (12 * h)
            e = exact[f"d({s})/d({p})"]
            scale = max(np.max(np.abs(e)), np.max(np.abs(fd)))
            natural = np.max(np.abs(exact[s])) / float(var.nominal)
            if scale < 1e-7 * natural:
                continue          # a zero sensitivity (e.g. of the boom-side bodies)
            err = np.max(np.abs(e - fd)) / scale
            assert err < 1e-5, f"d({s})/d({p}): {err:.2e}"


@pytest.mark.solver_check        # CVode against scipy on the same FMU
def test_thesis_gains_simulate_with_cvode_and_match_a_tight_reference(build_fmu):
    """Lightly damped, a pole near -1000 1/s: CVode still gives the bucket angle of
    a tight independent reference (scipy DOP853 at rtol 1e-12 on the same FMU)."""
    built = build_fmu(LOADER, "nominal", "none")
    t = np.linspace(0, 3, 301)
    with ScipyFMUIntegrator(built.path) as s:
        X = s.simulate(t, parameters=THESIS_GAINS, method="DOP853", rtol=1e-12)
        th7_ref = X[:, s.state_names.index("th7")]
    with FMURunner(built.path) as r:
        res = r.simulate(THESIS_GAINS, outputs=["th7"], relative_tolerance=1e-9,
                         output_interval=0.01)
    assert np.max(np.abs(res["th7"] - th7_ref)) < 1e-6
