"""Tolerance sweeps: the error must fall as the tolerance (or step) does, for
every solver path of the work-precision benchmark, for states and for
sensitivities, on the double slider (Lagrangian and multibody forms; Euler on
the Lagrangian form).  Errors are scaled by each signal's size, against scipy DOP853 at
rtol 1e-12 on the same FMU."""
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from _common import scaled_error, signal_scales  # noqa: E402

from codesign.optimizer import FMURunner  # noqa: E402
from codesign.optimizer.scipy_driver import ScipyFMUIntegrator  # noqa: E402

# against scipy on the same FMU's right-hand side: checks of the solvers, not of the model
pytestmark = pytest.mark.solver_check

DOUBLE_SLIDER = ROOT / "fmus" / "double_slider.py"
GRID = np.linspace(0.0, 2.0, 101)
TOLERANCES = [1e-4, 1e-6, 1e-8]


@pytest.fixture(scope="module", params=["lagrange-pd", "multibody-pd"])
def setup(request, build_fmu):
    path = build_fmu(DOUBLE_SLIDER, request.param, "all").path
    with ScipyFMUIntegrator(path) as s, FMURunner(path) as runner:
        ref = s.simulate(GRID, method="DOP853", rtol=1e-12)
        names = s.state_names
        nb = sum(1 for n in names if not n.startswith("d("))
        nominals = s.nominals()
        scales = signal_scales(ref, nominals)

        def errors(X):
            return (scaled_error(X[:, :nb], ref[:, :nb], scales[:nb]),
                    scaled_error(X[:, nb:], ref[:, nb:], scales[nb:]))
        yield request.param, s, runner, names, errors


def fmpy_run(runner, names, **kw):
    res = runner.simulate(outputs=names, **kw)
    t, X = res["time"], np.column_stack([res[n] for n in names])
    return np.column_stack([np.interp(GRID, t, X[:, i]) for i in range(X.shape[1])])


def assert_converges(errs, factor, what):
    states, sens = zip(*errs)
    for label, e in (("states", states), ("sensitivities", sens)):
        for a, b in zip(e, e[1:]):
            assert b < a / factor, f"{what}: {label} error stopped falling: {e}"


METHODS = ["CVode", "RK45", "DOP853", "Radau", "BDF", "LSODA"]


@pytest.mark.parametrize("method", METHODS)
def test_error_falls_with_the_tolerance(setup, method):
    variant, s, runner, names, errors = setup
    errs = []
    for tol in TOLERANCES:
        if method == "CVode":
            X = fmpy_run(runner, names, relative_tolerance=tol, output_interval=0.02)
        else:
            X = s.simulate(GRID, method=method, rtol=tol)
        errs.append(errors(X))
    # 100x tighter tolerance: at least 5x smaller error, states and sensitivities
    assert_converges(errs, 5.0, f"{variant} {method} at rtol {TOLERANCES}")
    assert max(errs[-1]) < 1e-5, f"{variant} {method}: error at rtol 1e-8 is {errs[-1]}"


def test_euler_error_falls_with_the_step(setup):
    variant, s, runner, names, errors = setup
    if variant != "lagrange-pd":
        pytest.skip("Lagrangian form only (time)")
    errs = [errors(fmpy_run(runner, names, solver="Euler", step_size=h, output_interval=h))
            for h in (0.02, 0.002, 0.0005)]
    # first order: 10x smaller step -> ~10x smaller error; 4x -> ~4x
    assert_converges(errs, 3.0, "fmpy Euler at h 0.02, 0.002, 0.0005")
