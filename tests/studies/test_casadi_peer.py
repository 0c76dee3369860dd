"""The CasADi peer's MX form (numeric linear solve inside the graph) gives the
same trajectories and sensitivities as its SX form (symbolic solve) on the
double slider, in both formulations.  CasADi is in the `test` extra (and the
`bench` one); where it is not installed this module is skipped.  Every run is
bounded: CVODES by max_num_steps, RK4 by its 200 steps (the module takes ~4 s)."""
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

pytest.importorskip("casadi")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import casadi_peer  # noqa: E402

from codesign.generator.closed_loop import build_system  # noqa: E402
from codesign.generator.loading import load_model  # noqa: E402

DOUBLE_SLIDER = ROOT / "fmus" / "double_slider.py"
RTOL = 1e-10
AGREE = 1e-7       # relative to each signal's scale; both forms integrate at RTOL


def initial_state(model):
    """x0 and dx0/dp from the states' start expressions (no FMU needed: the two
    forms only have to start from the same point)."""
    system = build_system(model)
    values = {p.symbol: p.value for p in system.parameters}
    values[system.time] = system.start_time or 0.0
    design = [p for p in system.parameters if p.is_design_variable]
    x0 = np.array([float(sp.sympify(s.initial).xreplace(values)) for s in system.states])
    s0 = np.array([[float(sp.diff(sp.sympify(s.initial), p.symbol).xreplace(values))
                    for p in design] for s in system.states])
    return x0, s0, float(system.stop_time)


def scaled_difference(a, b):
    scale = np.maximum(np.abs(a).max(axis=0), 1e-3)
    return float((np.abs(a - b) / scale).max())


@pytest.fixture(scope="module", params=["lagrange-pd", "multibody-pd"])
def peers(request):
    model = load_model(DOUBLE_SLIDER, request.param)
    x0, s0, stop = initial_state(model)
    sx = casadi_peer.CasadiPeer(model, x0, s0, form="sx")
    mx = casadi_peer.CasadiPeer(model, x0, s0, form="mx")
    return sx, mx, np.linspace(0.0, stop, 51)


@pytest.mark.parametrize("augmented", [False, True], ids=["fsens", "augmented"])
def test_mx_matches_sx(peers, augmented):
    sx, mx, grid = peers
    assert (sx.form, mx.form) == ("sx", "mx")
    opts = {"reltol": RTOL, "abstol": RTOL, "max_num_steps": 200000}
    X_sx, S_sx = sx.simulate(grid, "cvodes", opts, augmented=augmented)
    X_mx, S_mx = mx.simulate(grid, "cvodes", opts, augmented=augmented)
    assert X_mx.shape == X_sx.shape and S_mx.shape == S_sx.shape
    assert np.all(np.isfinite(X_mx)) and np.all(np.isfinite(S_mx))
    assert scaled_difference(X_sx, X_mx) < AGREE
    assert scaled_difference(S_sx.reshape(len(grid), -1), S_mx.reshape(len(grid), -1)) < AGREE


def test_fixed_step_rk_matches(peers):
    """The same RK4 steps on both forms: equal to round-off."""
    sx, mx, grid = peers
    opts = {"number_of_finite_elements": 200}
    X_sx, S_sx = sx.simulate(grid, "rk", opts)
    X_mx, S_mx = mx.simulate(grid, "rk", opts)
    assert scaled_difference(X_sx, X_mx) < 1e-10
    assert scaled_difference(S_sx.reshape(len(grid), -1), S_mx.reshape(len(grid), -1)) < 1e-10


def test_auto_form_follows_the_number_of_unknowns():
    for variant in ("lagrange-pd", "multibody-pd"):
        model = load_model(DOUBLE_SLIDER, variant)
        x0, s0, _ = initial_state(model)
        peer = casadi_peer.CasadiPeer(model, x0, s0, form="auto")
        assert peer.form == ("mx" if peer.nz > casadi_peer.MX_ABOVE_NZ else "sx")
    with pytest.raises(ValueError, match="form"):
        casadi_peer.CasadiPeer(model, x0, s0, form="symbolic")
