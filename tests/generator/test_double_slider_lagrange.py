"""The Lagrangian double slider FMUs against independent references:
a hand-written numpy right-hand side, finite differences of the FMU itself,
and conservation of energy."""
import numpy as np
import pytest

import reference_double_slider as ref
from conftest import DOUBLE_SLIDER
from codesign.optimizer import FMURunner

TF = 2.0
OUTPUT_INTERVAL = TF / 50          # 51 output times
TIGHT = 1e-12


@pytest.fixture(scope="module")
def runners(build_fmu):
    out = {v: FMURunner(build_fmu(DOUBLE_SLIDER, v, "all").path)
           for v in ["lagrange-pd", "lagrange-generic"]}
    yield out
    for r in out.values():
        r.close()


@pytest.mark.parametrize("variant,controller,states", [
    ("lagrange-pd", "pd", ["theta", "dtheta", "J"]),
    ("lagrange-generic", "generic", ["theta", "dtheta", "xc1", "xc2", "J"]),
])
def test_states_match_hand_written_reference(runners, variant, controller, states):
    res = runners[variant].simulate(outputs=states, relative_tolerance=TIGHT,
                                    output_interval=OUTPUT_INTERVAL)
    assert len(res) >= 50
    expected = ref.simulate(res["time"], controller)
    for i, name in enumerate(states):
        assert np.max(np.abs(res[name] - expected[:, i])) < 1e-8, name


def _central_difference(runner, names, p, h, outputs):
    """Richardson-extrapolated central difference of the FMU outputs in p."""
    base = runner.design_variables[p]
    p0 = float(base.start)

    def diff(step):
        plus = runner.simulate({p: p0 + step}, outputs=outputs, relative_tolerance=TIGHT,
                               output_interval=OUTPUT_INTERVAL)
        minus = runner.simulate({p: p0 - step}, outputs=outputs, relative_tolerance=TIGHT,
                                output_interval=OUTPUT_INTERVAL)
        return {n: (plus[n] - minus[n]) / (2 * step) for n in names}

    d1, d2 = diff(h), diff(h / 2)
    return {n: (4 * d2[n] - d1[n]) / 3 for n in names}


@pytest.mark.parametrize("variant", ["lagrange-pd", "lagrange-generic"])
def test_sensitivities_match_finite_differences(runners, variant):
    runner = runners[variant]
    signals = ["theta", "dtheta", "v1", "J"]
    design = list(runner.design_variables)
    assert design[:3] == ["L", "k", "c"]
    sens_names = [f"d({s})/d({p})" for p in design for s in signals]
    exact = runner.simulate(outputs=signals + sens_names, relative_tolerance=TIGHT,
                            output_interval=OUTPUT_INTERVAL)
    for p in design:
        scale = float(runner.design_variables[p].nominal)
        fd = _central_difference(runner, signals, p, 1e-3 * scale, signals)
        for s in signals:
            e = exact[f"d({s})/d({p})"]
            size = max(np.max(np.abs(e)), np.max(np.abs(fd[s])))
            if size == 0:
                continue
            err = np.max(np.abs(e - fd[s])) / size
            assert err < 1e-6, f"d({s})/d({p}): relative error {err:.2e}"


def test_energy_is_conserved_without_spring_damper_and_control(runners):
    runner = runners["lagrange-pd"]
    res = runner.simulate({"k": 0.0, "c": 0.0, "Kp": 0.0, "Kd": 0.0}, outputs=["energy", "theta"],
                          relative_tolerance=TIGHT, stop_time=10.0, output_interval=0.01)
    assert res["time"][-1] == pytest.approx(10.0)
    # it moves (falls from 30 deg), so the check is not trivial
    assert np.ptp(res["theta"]) > 1.0
    energy = res["energy"]
    assert np.max(np.abs(energy - energy[0])) / abs(energy[0]) < 1e-8
    # and the energy output itself is the hand-derived T + V
    P = dict(ref.SET_A)
    assert energy[0] == pytest.approx(ref.energy([P["theta0"], 0.0], P), rel=1e-14)
