"""The loader with the thesis's gains on the FMU's embedded solvers
(Co-Simulation, every sensitivity): Dormand-Prince 5(4) against Rosenbrock-W
ROS34PW2, both against a tight Model Exchange reference (scipy DOP853 at rtol
1e-11 through fmi2GetDerivatives of the same FMU).

The gains put a closed-loop pole near -1000 1/s, so the explicit method's step
is held at its stability limit (h |lambda| ~ 3.3) whatever the tolerance.  The
same gains leave a lightly damped ~24 Hz mode that rings for the whole run; the
Rosenbrock method has to resolve it to its (3rd) order.

The errors are those of benchmarks/stress.py (max over time and states of the
error scaled by the signal's size) and global: local errors of the ringing mode
add up over its ~70 periods, hence the factors over cs_rtol.
"""
import sys

import numpy as np
import pytest

from conftest import ROOT
from codesign.optimizer import FMURunner
from codesign.optimizer.scipy_driver import ScipyFMUIntegrator

sys.path.insert(0, str(ROOT / "benchmarks"))
from _common import scaled_error, signal_scales  # noqa: E402

# against scipy on the same FMU's right-hand side: checks of the solvers, not of the model
pytestmark = pytest.mark.solver_check

LOADER = ROOT / "fmus" / "loader.py"
THESIS_GAINS = dict(a1=31011.0, a2=1008.9, c1=3.594e11, c2=5.193e10)
STATS = ["cs_steps", "cs_rejected_steps", "cs_rhs_evaluations", "cs_lu_decompositions"]
POINTS = 101
DOPRI_REAL_STABILITY = 3.3      # Dormand-Prince 5(4): stable for h |lambda| <~ 3.3 on the real axis
STATE_FACTOR, SENS_FACTOR = 100, 1000


@pytest.fixture(scope="module")
def loader(build_fmu):
    return build_fmu(LOADER, "nominal", "all").path


@pytest.fixture(scope="module")
def reference(loader):
    """The tight reference on the output grid, the state layout, and the largest
    |eigenvalue| of the model states' Jacobian (fmi2GetDirectionalDerivative) at t = 0."""
    with ScipyFMUIntegrator(loader) as s:
        stop = float(s.md.defaultExperiment.stopTime)
        grid = np.linspace(0, stop, POINTS)
        ref = s.simulate(grid, THESIS_GAINS, method="DOP853", rtol=1e-11)
        names, nominals = s.state_names, s.nominals()
        nb = sum(1 for n in names if not n.startswith("d("))
        s.outputs_at(0.0, ref[0], [])
        known = [s.vr[n] for n in names[:nb]]
        unknown = [s.vr[d.variable.name] for d in s.md.derivatives[:nb]]
        J = np.column_stack([s.fmu.getDirectionalDerivative(unknown, [vr], [1.0])
                             for vr in known])
    eig = np.linalg.eigvals(J)
    return dict(stop=stop, grid=grid, ref=ref, names=names, nb=nb,
                scale_x=signal_scales(ref[:, :nb], nominals[:nb]),
                scale_s=signal_scales(ref[:, nb:], nominals[nb:]),
                stiff=float(np.max(np.abs(eig))), ringing=float(np.max(np.abs(eig.imag))))


@pytest.fixture(scope="module")
def run(loader, reference):
    """run(path, rtol, **solver parameters) -> dict of the statistics, mean step
    and errors (cached)."""
    runners, cache = {}, {}

    def get(path, rtol, **solver_parameters):
        key = (path, rtol, tuple(sorted(solver_parameters.items())))
        if key not in cache:
            if path not in runners:
                runners[path] = FMURunner(loader, path=path)
            ref = reference
            res = runners[path].simulate({**THESIS_GAINS, **solver_parameters},
                                         outputs=ref["names"] + STATS,
                                         relative_tolerance=rtol,
                                         output_interval=ref["stop"] / (POINTS - 1))
            assert np.allclose(res["time"], ref["grid"], rtol=0, atol=1e-9)
            X = np.column_stack([res[n] for n in ref["names"]])
            nb = ref["nb"]
            out = {k[3:]: int(res[k][-1]) for k in STATS}
            out.update(attempts=out["steps"] + out["rejected_steps"],
                       mean_step=ref["stop"] / out["steps"],
                       state_error=scaled_error(X[:, :nb], ref["ref"][:, :nb], ref["scale_x"]),
                       sens_error=scaled_error(X[:, nb:], ref["ref"][:, nb:], ref["scale_s"]))
            cache[key] = out
        return cache[key]
    yield get
    for r in runners.values():
        r.close()


def test_the_gains_make_the_loader_stiff(reference):
    # a pole near -a2 ~ -1000 1/s, far beyond the ~24 Hz ringing mode and the mechanics
    assert 900 < reference["stiff"] < 1100, reference["stiff"]
    assert 2 * np.pi * 15 < reference["ringing"] < 2 * np.pi * 35, reference["ringing"]


def test_dormand_prince_is_stability_limited(run, reference):
    """Loosening cs_rtol 100x does not lengthen its steps: they sit at the
    stability limit h |lambda| ~ 3.3 of the stiff pole."""
    tight, loose = run("cs-dopri", 1e-4), run("cs-dopri", 1e-2)
    assert loose["mean_step"] < 1.1 * tight["mean_step"], (loose, tight)
    h_lambda = loose["mean_step"] * reference["stiff"]
    assert 2.0 < h_lambda < 1.05 * DOPRI_REAL_STABILITY, h_lambda
    assert tight["state_error"] < STATE_FACTOR * 1e-4, tight
    assert tight["lu_decompositions"] == 0


def test_rosenbrock_steps_past_the_explicit_stability_limit(run, reference):
    """The implicit method is not held by the stiff pole: with only the model
    states in the error norm and a loose tolerance its mean step is many times
    the explicit limit (the ringing mode is then damped away: inaccurate, but
    stable), where Dormand-Prince's stays at the limit."""
    states_only = dict(cs_sensitivity_error_control=False)
    rw = run("cs-rosenbrock", 1e-2, **states_only)
    dp = run("cs-dopri", 1e-2, **states_only)
    assert rw["mean_step"] * reference["stiff"] > 3 * DOPRI_REAL_STABILITY, rw
    assert dp["mean_step"] * reference["stiff"] < 1.05 * DOPRI_REAL_STABILITY, dp
    assert rw["lu_decompositions"] >= rw["attempts"]
    assert rw["state_error"] < 1.0 and np.isfinite(rw["sens_error"]), rw


def test_rosenbrock_agrees_with_the_reference(run):
    """States and all sensitivities within a fixed multiple of cs_rtol, and the
    error falls with the tolerance."""
    errors = {}
    for rtol in (1e-4, 1e-5):
        r = run("cs-rosenbrock", rtol)
        assert r["state_error"] < STATE_FACTOR * rtol, (rtol, r)
        assert r["sens_error"] < SENS_FACTOR * rtol, (rtol, r)
        errors[rtol] = max(r["state_error"], r["sens_error"])
    assert errors[1e-5] < errors[1e-4] / 5, errors


@pytest.mark.xfail(strict=True, reason=(
    "with the thesis's gains the loader's stiff pole is only ~7x faster than its lightly "
    "damped ~24 Hz mode: the 3rd-order Rosenbrock step is limited by accuracy on that mode "
    "(~5000 steps at cs_rtol 1e-4), while Dormand-Prince's stability limit costs it little "
    "(~920 steps, ~13 per period); docs/design-notes.md, the embedded solvers"))
def test_rosenbrock_takes_several_times_fewer_steps_at_a_loose_tolerance(run):
    """The issue's claim: where the explicit method is stability-limited the
    Rosenbrock method takes large steps -- several times fewer at cs_rtol 1e-4,
    with the accuracy of test_rosenbrock_agrees_with_the_reference."""
    dp, rw = run("cs-dopri", 1e-4), run("cs-rosenbrock", 1e-4)
    assert rw["state_error"] < STATE_FACTOR * 1e-4
    assert 3 * rw["attempts"] <= dp["attempts"], (rw, dp)
