"""The CasADi peer's Schur-complement form (SX, the KKT system solved as the
generated C solves it) gives the trajectories and sensitivities of its plain
SX form (a symbolic solve of the whole KKT matrix), on the multibody double
slider and the slider-crank.  CasADi is optional (the `bench` extra)."""
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import casadi_peer  # noqa: E402
from test_casadi_peer import initial_state, scaled_difference  # noqa: E402

from codesign.generator.loading import load_model  # noqa: E402

RTOL = 1e-10


@pytest.mark.parametrize("model_file, variant", [("double_slider.py", "multibody-pd"),
                                                 ("slider_crank.py", "pd")])
@pytest.mark.parametrize("method", ["bdf", "adams"])
def test_schur_form_matches_the_symbolic_solve(model_file, variant, method):
    model = load_model(ROOT / "fmus" / model_file, variant)
    x0, s0, stop = initial_state(model)
    schur = casadi_peer.CasadiPeer(model, x0, s0, form="best")
    plain = casadi_peer.CasadiPeer(model, x0, s0, form="sx")
    assert schur.form == "schur"
    grid = np.linspace(0.0, stop, 41)
    opts = {"reltol": RTOL, "abstol": RTOL, "max_num_steps": 200000,
            **casadi_peer.CVODES_METHODS[method]}
    X_a, S_a = schur.simulate(grid, "cvodes", opts)
    X_b, S_b = plain.simulate(grid, "cvodes", opts)
    assert np.all(np.isfinite(X_a)) and np.all(np.isfinite(S_a))
    assert scaled_difference(X_a, X_b) < 1e-7
    assert scaled_difference(S_a.reshape(len(grid), -1), S_b.reshape(len(grid), -1)) < 1e-7


def test_schur_form_needs_a_diagonal_mass_matrix():
    model = load_model(ROOT / "fmus" / "double_slider.py", "lagrange-pd")
    x0, s0, _ = initial_state(model)
    with pytest.raises(ValueError, match="schur"):
        casadi_peer.CasadiPeer(model, x0, s0, form="schur")


@pytest.mark.skipif(not casadi_peer.jit_available(), reason="no C compiler for CasADi")
def test_compiled_right_hand_side_gives_the_same_numbers():
    """CasADi's JIT-compiled SX (the benchmark's peer) against its virtual machine."""
    model = load_model(ROOT / "fmus" / "double_slider.py", "multibody-pd")
    x0, s0, stop = initial_state(model)
    grid = np.linspace(0.0, stop, 21)
    opts = {"reltol": 1e-8, "abstol": 1e-8, **casadi_peer.CVODES_METHODS["adams"]}
    runs = [casadi_peer.CasadiPeer(model, x0, s0, form="schur", jit=jit).simulate(
        grid, "cvodes", opts) for jit in (False, True)]
    assert scaled_difference(runs[0][0], runs[1][0]) < 1e-12
    assert scaled_difference(runs[0][1].reshape(len(grid), -1),
                             runs[1][1].reshape(len(grid), -1)) < 1e-12
