"""The minimal-coordinate form: its derivatives are a function of (t, x, p)
and of its FMU state, not of the evaluations made before, and a restored FMU
state repeats a step bit for bit (the Newton start of the dependent
coordinates, the anchor, is part of the state and only moves at accepted
points)."""
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException  # noqa: F401  (raised by failed calls)

from conftest import DOUBLE_SLIDER, ROOT
from test_hardening_runtime import Blob, Instance

LOADER = ROOT / "fmus" / "loader.py"


@pytest.fixture(scope="module")
def loader(build_fmu):
    return build_fmu(LOADER, "minimal", "all").path


@pytest.fixture(scope="module")
def slider(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "multibody-minimal-pd", "all").path


def bits(values):
    return np.asarray(values, dtype=np.float64).view(np.uint64)


def _derivatives_at(inst, t, x):
    inst.fmu.setTime(t)
    inst.set_states(x)
    return inst.derivatives()


@pytest.mark.parametrize("model", ["loader", "slider"])
def test_derivatives_do_not_depend_on_the_evaluations_before(model, request):
    inst = Instance(request.getfixturevalue(model), "me")
    inst.start()
    inst.fmu.enterContinuousTimeMode()
    x0 = inst.states()
    rng = np.random.default_rng(3)
    points = [(0.01 * k, x0 * (1 + 1e-3 * rng.standard_normal(x0.size))) for k in range(1, 8)]
    first = [_derivatives_at(inst, t, x) for t, x in points]
    # the same points again, in another order, with other evaluations in between
    for k in (3, 0, 6, 2):
        _derivatives_at(inst, 0.5 * points[k][0], points[(k + 1) % 7][1])
        again = _derivatives_at(inst, *points[k])
        assert np.array_equal(bits(again), bits(first[k])), (
            f"point {k}: max difference {np.max(np.abs(again - first[k])):.3g}")


@pytest.mark.parametrize("model", ["loader", "slider"])
def test_a_restored_state_repeats_a_step_bit_for_bit(model, request):
    inst = Instance(request.getfixturevalue(model), "cs")
    inst.start()
    outputs = [v.name for v in inst.md.modelVariables if v.causality == "output"]
    for k in range(4):
        inst.fmu.doStep(0.05 * k, 0.05)
    state = inst.fmu.getFMUstate()
    raw = inst.fmu.serializeFMUstate(state)
    inst.fmu.doStep(0.2, 0.1)
    first = inst.real(outputs)
    inst.fmu.setFMUstate(state)
    inst.fmu.doStep(0.2, 0.1)
    assert np.array_equal(bits(inst.real(outputs)), bits(first))
    inst.fmu.doStep(0.3, 0.1)              # move the anchor on, then restore the blob
    inst.restore(Blob(raw).bytes())
    inst.fmu.doStep(0.2, 0.1)
    assert np.array_equal(bits(inst.real(outputs)), bits(first))
    inst.fmu.freeFMUstate(state)


def test_model_exchange_reports_completed_steps_to_the_minimal_form(slider):
    import fmpy
    md = fmpy.read_model_description(str(slider))
    assert md.modelExchange.needsCompletedIntegratorStep
