"""The embedded Adams method (cs_solver = 4, Shampine & Gordon's variable-order
PECE): its global error against the exact solution of a pendulum, through its
own interpolant and at steps that end on the communication points; fewer
right-hand sides than DOP853 for the same error on the double slider; its
sensitivities against finite differences of its own runs; a forged history in
an FMU state refused (test_fmi_interoperability.py's round trips show a
restored one continuing bit for bit); and a step failure that says what the
method cannot tell."""
import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from conftest import DOUBLE_SLIDER
from test_dop853 import STOP, exact, pendulum, sensitivity_errors
from test_fmi_interoperability import Loaded
from test_hardening_runtime import _check_all_refused, _refusals, isolated
from codesign.generator.build import generate_fmu
from codesign.optimizer.runner import FMURunner

ADAMS, DOP853 = 4, 3


@pytest.fixture(scope="module")
def pendulum_fmu(tmp_path_factory):
    built = generate_fmu(pendulum(), "all", output_dir=tmp_path_factory.mktemp("pendulum"))
    return Loaded(built.path, tmp_path_factory.mktemp("pendulum_x"))


@pytest.fixture(scope="module")
def slider_path(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path


@pytest.fixture(scope="module")
def slider(slider_path, tmp_path_factory):
    return Loaded(slider_path, tmp_path_factory.mktemp("slider"))


def pendulum_run(fmu, rtol, interpolate, grid, **reals):
    """theta, dtheta at `grid` and (steps, right-hand sides) of an Adams run
    (more cs_* Real parameters in `reals`)."""
    inst = fmu.instance("CoSimulation")
    inst.fmu.setupExperiment(startTime=0.0, stopTime=STOP)
    inst.fmu.setInteger([fmu.vr["cs_solver"]], [ADAMS])
    inst.fmu.setReal([fmu.vr[k] for k in ("cs_rtol", *reals)], [rtol, *reals.values()])
    inst.fmu.setBoolean([fmu.vr["cs_interpolate"]], [interpolate])
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    t, out = 0.0, []
    for t_next in grid:
        inst.doStep(t, t_next - t)
        out.append(inst.getReal([fmu.vr["th"], fmu.vr["dth"]]))
        t = t_next
    stats = inst.getInteger([fmu.vr["cs_steps"], fmu.vr["cs_rhs_evaluations"]])
    inst.freeInstance()
    return np.array(out), stats


@pytest.mark.parametrize("interpolate", [True, False])
def test_global_error_follows_the_tolerance(pendulum_fmu, interpolate):
    """The pendulum over 2 s, 40 communication points, rtol 1e-6 .. 1e-10: the
    error against the exact solution (relative to 1 + |x|) stays within 10
    tolerances and falls with it, from the interpolant (steps past the points)
    as from steps that end on them.  (Ending on every point, the steps at
    rtol 1e-6 are the grid's, not the tolerance's: that error is 60x below
    it, so only the interpolating runs must fall by 30x per two decades.)"""
    grid = np.linspace(0.05, STOP, 40)
    ref = exact(grid)
    errors = []
    for rtol in (1e-6, 1e-8, 1e-10):
        x, (steps, evals) = pendulum_run(pendulum_fmu, rtol, interpolate, grid)
        err = np.max(np.abs(x - ref) / (1 + np.abs(ref)))
        assert err < 10 * rtol, (rtol, err)
        # PECE: two right-hand sides per accepted step, plus the first f and
        # the rejected steps' predictions
        assert evals >= 2 * steps, (steps, evals)
        errors.append(err)
    assert errors[0] > errors[1] > errors[2], errors
    if interpolate:
        assert errors[0] > 30 * errors[1] > 900 * errors[2], errors


def test_fewer_right_hand_sides_than_dop853_for_the_same_error(slider_path):
    """The double slider with all sensitivities, 101 output points, through the
    optimiser's runner: at rtol 1e-6 and 1e-8 the Adams run's error (states
    and sensitivities, against scipy's DOP853 at 1e-13 on the same FMU) is at
    most twice DOP853's, with at most 3/4 of its right-hand sides."""
    from codesign.optimizer.scipy_driver import ScipyFMUIntegrator
    scipy = ScipyFMUIntegrator(slider_path)
    names = scipy.state_names
    grid = np.linspace(0.0, 2.0, 101)
    ref = scipy.simulate(grid, method="DOP853", rtol=1e-13)
    scipy.close()
    scale = np.maximum(np.abs(ref).max(axis=0), 1e-3)
    out = {}
    for path in ("cs-adams", "cs-dop853"):
        with FMURunner(slider_path, path=path) as runner:
            for rtol in (1e-6, 1e-8):
                res = runner.simulate(outputs=names + ["cs_rhs_evaluations"],
                                      relative_tolerance=rtol, output_interval=0.02)
                x = np.column_stack([res[n] for n in names])
                out[path, rtol] = (np.max(np.abs(x - ref) / scale),
                                   int(res["cs_rhs_evaluations"][-1]))
            assert runner.last_path == path
    for rtol in (1e-6, 1e-8):
        (e_a, n_a), (e_d, n_d) = out["cs-adams", rtol], out["cs-dop853", rtol]
        assert e_a < 2 * e_d and n_a < 0.75 * n_d, out


def test_sensitivities_match_finite_differences(slider):
    """Every sensitivity state of an Adams run at rtol 1e-10 on the double
    slider against finite differences of its states (sensitivity_errors of
    test_dop853.py).  Its history in the FMU state: test_fmi_interoperability's
    round trips, which run it too."""
    errors = sensitivity_errors(slider, ADAMS)
    assert max(errors.values()) < 1e-8, errors


def _prepare_adams_ahead(inst):
    """A Co-Simulation instance on the Adams method, ahead of its time."""
    inst.fmu.setupExperiment(startTime=0.0, stopTime=2.0)
    inst.fmu.setInteger([inst.vr["cs_solver"]], [ADAMS])
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    inst.fmu.doStep(0.0, 0.05)
    inst.fmu.doStep(0.05, 0.05)


def _adams(field, value):
    def mutate(blob):
        assert blob.cs.solver == ADAMS and blob.cs.adams.started == 1 and blob.cs.ahead == 1
        setattr(blob.cs.adams, field, value)
    return mutate


def _adams_array(field, index, value):
    def mutate(blob):
        getattr(blob.cs.adams, field)[index] = value
    return mutate


def _phi(column, value):
    """Divided difference `column` (1-based) of the first state: in the
    integrator state after x and f, which follows the value-referenced reals."""
    def mutate(blob):
        n = blob.n_states
        blob.r[blob.n_value_reals + 2 * n + (column - 1) * n] = value
    return mutate


def _pending_order_jump(blob):
    """A pending difference with the next order two away from the last one's
    (a step changes it by one at most: the difference's column would be
    wrong)."""
    adams = blob.cs.adams
    adams.pending = 1
    adams.k = adams.k_old + 2 if adams.k_old <= 10 else adams.k_old - 2


ADAMS_MUTATIONS = [
    ("started 2", _adams("started", 2)), ("k 0", _adams("k", 0)), ("k 13", _adams("k", 13)),
    ("k_old -1", _adams("k_old", -1)), ("ns -1", _adams("ns", -1)),
    ("phase1 3", _adams("phase1", 3)), ("h NaN", _adams("h", math.nan)),
    ("h 0", _adams("h", 0.0)), ("h_old -1", _adams("h_old", -1.0)),
    ("h_old 0 with an order", _adams("h_old", 0.0)),
    ("psi NaN", _adams_array("psi", 1, math.nan)), ("psi 0", _adams_array("psi", 1, 0.0)),
    ("g inf", _adams_array("g", 2, math.inf)), ("v NaN", _adams_array("v", 1, math.nan)),
    ("phi_1 NaN", _phi(1, math.nan)), ("phi_2 inf", _phi(2, math.inf)),
    ("no history though ahead", _adams("started", 0)),
    ("pending 2", _adams("pending", 2)),
    ("pending with the order two away", _pending_order_jump),
]


def _with_layout(fmu_path, mutations):
    """The mutations with the blob's layout attached (n states, value-referenced reals)."""
    import fmpy
    md = fmpy.read_model_description(str(fmu_path))
    n = md.numberOfContinuousStates
    n_value_reals = sum(1 for v in md.modelVariables
                        if v.type == "Real" and not v.name.startswith("cs_"))

    def attach(mutate):
        def run(blob):
            blob.n_states, blob.n_value_reals = n, n_value_reals
            mutate(blob)
        return run
    return [(label, attach(m)) for label, m in mutations]


def test_forged_adams_history_is_refused(slider_path):
    """Every field of the Adams method's history and its divided differences,
    forged into a serialized state (re-signed): refused with a message, in a
    child process (a crash would not take the test run with it)."""
    outcome, results = isolated(_refusals, slider_path, "cs", _prepare_adams_ahead,
                                _with_layout(slider_path, ADAMS_MUTATIONS))
    assert outcome == "ok", results
    _check_all_refused(results)


def test_a_step_failure_says_the_method_does_not_detect_stiffness(slider):
    """cs_max_steps = 3: fmi2DoStep fails with cs_failure = step_limit (never
    'stiff': the Adams method cannot tell) and a message that says so."""
    fmu = slider
    inst = fmu.instance("CoSimulation")
    inst.start(None, {"cs_solver": ADAMS, "cs_max_steps": 3}, 2.0)
    with pytest.raises(FMICallException):
        inst.doStep(0.0, 1.0)
    assert inst.getInteger([fmu.vr["cs_failure"]]) == [1]
    assert inst.getBoolean([fmu.vr["cs_stiff"]]) == [False]
    message = " ".join(m[2] for m in inst.messages)
    assert "3 steps (the limit per communication step, cs_max_steps)" in message, message
    assert "the Adams method does not detect stiffness" in message, message
    inst.freeInstance()


def test_the_step_limits_are_kept(pendulum_fmu):
    """cs_max_step = 0.01 over 2 s: at least 200 accepted steps, and the run
    as accurate as asked; cs_initial_step = 2e-3 at rtol 1e-4 is the first
    step as given: one step to t = 2e-3 (2 right-hand sides and the one at
    the start), where the method's own start (order 1 from ~8e-4) takes two."""
    fmu = pendulum_fmu
    grid = np.linspace(0.05, STOP, 40)
    x, (steps, _) = pendulum_run(fmu, 1e-8, True, grid, cs_max_step=0.01)
    assert steps >= 200
    ref = exact(grid)
    assert np.max(np.abs(x - ref) / (1 + np.abs(ref))) < 10 * 1e-8

    def first_steps(initial):
        inst = fmu.instance("CoSimulation")
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.setInteger([fmu.vr["cs_solver"]], [ADAMS])
        inst.fmu.setReal([fmu.vr["cs_rtol"], fmu.vr["cs_initial_step"]], [1e-4, initial])
        inst.fmu.enterInitializationMode()
        inst.fmu.exitInitializationMode()
        inst.doStep(0.0, 2e-3)
        stats = inst.getInteger([fmu.vr["cs_steps"], fmu.vr["cs_rhs_evaluations"]])
        inst.freeInstance()
        return stats

    assert first_steps(2e-3) == [1, 3]
    assert first_steps(0.0) == [2, 5]
