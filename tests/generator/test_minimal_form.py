"""The minimal-coordinate multibody form (coordinate partitioning): the same
motion and sensitivities as the maximal form, and no drift by construction."""
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from conftest import DOUBLE_SLIDER, ROOT
from codesign.optimizer import FMURunner

SLIDER_CRANK = ROOT / "fmus" / "slider_crank.py"


def test_minimal_form_integrates_only_the_independent_coordinates(build_fmu):
    minimal = build_fmu(DOUBLE_SLIDER, "multibody-minimal-pd", "all")
    maximal = build_fmu(DOUBLE_SLIDER, "multibody-pd", "all")
    assert validate_fmu(str(minimal.path)) == []
    assert minimal.n_states == 18 and maximal.n_states == 66   # theta, dtheta, J (x 6)


def test_minimal_and_maximal_forms_agree(build_fmu):
    signals = ["theta", "dtheta", "x1", "y2", "v1", "J"]
    res = {}
    for variant in ["multibody-minimal-pd", "multibody-pd"]:
        with FMURunner(build_fmu(DOUBLE_SLIDER, variant, "all").path) as r:
            names = signals + [f"d({s})/d({p})" for p in r.design_variables for s in signals]
            res[variant] = r.simulate(outputs=names, relative_tolerance=1e-12,
                                      output_interval=0.02)
    a, b = res["multibody-minimal-pd"], res["multibody-pd"]
    for name in a.dtype.names[1:]:
        scale = max(np.max(np.abs(b[name])), 1e-300)
        assert np.max(np.abs(a[name] - b[name])) / scale < 1e-8, name


def test_no_drift_over_1000_s(build_fmu):
    built = build_fmu(SLIDER_CRANK, "conservative-minimal", "none")
    outputs = ["constraint_norm", "constraint_velocity_norm", "energy", "phi_crank"]
    with FMURunner(built.path) as r:
        res = r.simulate(outputs=outputs, relative_tolerance=1e-8, stop_time=1000.0,
                         output_interval=1.0)
        coarse = r.simulate(outputs=["energy"], relative_tolerance=1e-6, stop_time=100.0,
                            output_interval=1.0)
    assert res["time"][-1] == pytest.approx(1000.0)
    # at the Newton tolerance (1e-12) all along, whatever the integration error
    assert np.max(res["constraint_norm"]) < 1e-12
    assert np.max(res["constraint_velocity_norm"]) < 1e-10
    # no friction, no control: the energy changes only by the integration error,
    # which falls with the tolerance (by ~80 from 1e-6 to 1e-8 over 100 s) and
    # accumulates no faster than linearly in time (~9 from 100 s to 1000 s)
    assert np.ptp(res["phi_crank"]) > 1.0                      # it swings
    e0 = res["energy"][0]
    assert coarse["energy"][0] == pytest.approx(e0, rel=1e-12)

    def drift(e):
        return float(np.max(np.abs(e - e0)) / abs(e0))
    assert drift(res["energy"][:101]) < drift(coarse["energy"]) / 20
    assert drift(res["energy"]) < 20 * drift(res["energy"][:101])
    assert drift(res["energy"]) < 1e-2
