"""FMI 2.0 Co-Simulation in the same FMU as Model Exchange: fmi2DoStep with
the embedded Dormand-Prince 5(4) and Rosenbrock-W (ROS34PW2) solvers, states
and sensitivities against a tight Model Exchange reference, the stiff case,
solver parameters, statistics and failures."""
import ctypes
import re
import sys

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator.model_description import CS_VARIABLES
from test_fmi_interoperability import Loaded

sys.path.insert(0, str(ROOT / "benchmarks"))
from _common import scaled_error, signal_scales  # noqa: E402

DORMAND_PRINCE, ROSENBROCK = 1, 2
SOLVERS = {"DormandPrince": DORMAND_PRINCE, "Rosenbrock": ROSENBROCK}
# the enumeration's items; DOP853 and Adams are tested in test_dop853.py and test_adams.py
ENUMERATION = {**SOLVERS, "DOP853": 3, "Adams": 4}
STATS = ["cs_steps", "cs_rejected_steps", "cs_rhs_evaluations", "cs_jacobian_evaluations"]


@pytest.fixture(scope="module")
def fmus(build_fmu, tmp_path_factory):
    cache = {}

    def get(variant, sensitivities="all"):
        if (variant, sensitivities) not in cache:
            cache[variant, sensitivities] = Loaded(
                build_fmu(DOUBLE_SLIDER, variant, sensitivities).path, tmp_path_factory.mktemp("cs"))
        return cache[variant, sensitivities]
    return get


def simulate(fmu, fmi_type="CoSimulation", **kw):
    names = [s.name for s in fmu.states]
    res = fmpy.simulate_fmu(fmu.dir, model_description=fmu.md, fmi_type=fmi_type,
                            output=names + (STATS if fmi_type == "CoSimulation" else []),
                            output_interval=0.04, **kw)
    return res, np.column_stack([res[n] for n in names])


def mixed_error(fmu, x, ref):
    """Largest |x - ref| / (nominal + |ref|) per state: the error in the units
    the tolerances are given in (absolute tolerance = rtol * nominal)."""
    return np.max(np.abs(x - ref) / (fmu.nominal + np.abs(ref)), axis=0)


def test_one_fmu_declares_both_interfaces(fmus):
    fmu = fmus("lagrange-pd")
    assert validate_fmu(fmu.path) == []
    me, cs = fmu.md.modelExchange, fmu.md.coSimulation
    assert me is not None and cs is not None
    assert me.modelIdentifier == cs.modelIdentifier == "double_slider_lagrange_pd"
    assert cs.canHandleVariableCommunicationStepSize and cs.canGetAndSetFMUstate
    # the runtime variables follow the model's value references, as in the header
    header = (ROOT / "generator" / "runtime" / "fmi2_instance.h").read_text()
    declared = re.findall(r'^\s*V\((\w+), "(\w+)", (\w+)\)', header, re.MULTILINE)
    assert [(n, t) for _, n, t in declared] == [(v[0], v[1]) for v in CS_VARIABLES]
    n_reals = sum(1 for v in fmu.md.modelVariables if not v.name.startswith("cs_"))
    for k, (name, typ) in enumerate((n, t) for _, n, t in declared):
        v = fmu.var[name]
        assert (v.valueReference, v.type) == (n_reals + k, typ)
    assert fmu.var["cs_rtol"].start == fmu.md.defaultExperiment.tolerance
    assert [i.name for i in fmu.var["cs_solver"].declaredType.items] == list(ENUMERATION)


@pytest.mark.solver_check        # Co-Simulation against Model Exchange of the same FMU
@pytest.mark.parametrize("variant", ["lagrange-pd", "multibody-pd"])
@pytest.mark.parametrize("solver", list(SOLVERS))
def test_co_simulation_matches_model_exchange(fmus, variant, solver):
    """States and all sensitivities of fmi2DoStep against fmpy's CVode at 1e-12
    on the Model Exchange interface of the same FMU: within a few tolerances,
    and the error falls as cs_rtol falls."""
    fmu = fmus(variant)
    _, ref = simulate(fmu, "ModelExchange", relative_tolerance=1e-12)
    errors = []
    for rtol in (1e-4, 1e-6, 1e-8):
        res, x = simulate(fmu, start_values={"cs_solver": SOLVERS[solver], "cs_rtol": rtol})
        err = mixed_error(fmu, x, ref)
        worst = int(np.argmax(err))
        assert err[worst] < 20 * rtol, (rtol, fmu.states[worst].name, err[worst])
        assert res["cs_rejected_steps"][-1] <= res["cs_steps"][-1] // 5
        errors.append(err.max())
    assert errors[0] > 10 * errors[1] > 100 * errors[2]


def test_sensitivity_error_control_switch(fmus):
    """Without the sensitivities in the error norm fewer steps are needed, and
    the model states still meet the tolerance."""
    fmu = fmus("lagrange-pd")
    _, ref = simulate(fmu, "ModelExchange", relative_tolerance=1e-12)
    on, x_on = simulate(fmu, start_values={"cs_rtol": 1e-6, "cs_solver": ROSENBROCK})
    off, x_off = simulate(fmu, start_values={"cs_rtol": 1e-6, "cs_solver": ROSENBROCK,
                                             "cs_sensitivity_error_control": False})
    assert off["cs_steps"][-1] < on["cs_steps"][-1]
    err = mixed_error(fmu, x_off, ref)
    assert err[:2].max() < 20e-6                  # theta, dtheta
    # the cost J is a quadrature: the local errors of its (fewer, larger)
    # steps add up
    assert err[2] < 200e-6


@pytest.mark.parametrize("model, variant", [("chain", "n2"), ("double_slider", "lagrange-pd")])
def test_sensitivity_coupling_makes_the_sensitivities_more_accurate(build_fmu, tmp_path, model,
                                                                    variant):
    """cs_sensitivity_coupling (Rosenbrock): W with the blocks d(der(s_j))/dx, applied
    through the model's exact directional derivative.  With the steps set by the model
    states alone (cs_sensitivity_error_control off) both runs take the same steps, so
    the states are bit for bit the same and the right-hand sides as many; the coupled
    run's sensitivities are closer to a tight Model Exchange reference (measured 6.3x
    on the double slider, 2.1x on the chain)."""
    fmu = Loaded(build_fmu(ROOT / "fmus" / f"{model}.py", variant, "all").path, tmp_path)
    nb = sum(1 for s in fmu.states if not s.name.startswith("d("))
    _, ref = simulate(fmu, "ModelExchange", relative_tolerance=1e-12)
    scales = signal_scales(ref, fmu.nominal)   # the work-precision benchmark's errors
    runs = {}
    for coupled in (False, True):
        res, x = simulate(fmu, start_values={"cs_solver": ROSENBROCK, "cs_rtol": 1e-6,
                                             "cs_sensitivity_error_control": False,
                                             "cs_sensitivity_coupling": coupled})
        runs[coupled] = dict(x=x, error=scaled_error(x[:, nb:], ref[:, nb:], scales[nb:]),
                             **{k: int(res[k][-1]) for k in STATS})
    plain, coupled = runs[False], runs[True]
    assert np.array_equal(plain["x"][:, :nb], coupled["x"][:, :nb])
    assert plain["cs_steps"] == coupled["cs_steps"]
    assert coupled["cs_rhs_evaluations"] == plain["cs_rhs_evaluations"]
    assert coupled["error"] < 0.8 * plain["error"], (plain["error"], coupled["error"])


@pytest.mark.parametrize("model, variant, time_dependent",
                         [("double_slider", "lagrange-pd", True), ("chain", "n2", False)])
def test_time_dependence_is_detected(model, variant, time_dependent):
    """The double slider tracks a reference theta_d(t); the chain is autonomous.
    Only a time-dependent model pays the Rosenbrock method's df/dt evaluation."""
    from codesign.generator.closed_loop import build_system
    from codesign.generator.codegen_c import _depends_on_time
    from codesign.generator.loading import load_model
    from codesign.generator.sensitivity import add_sensitivities, select_design_variables
    system = build_system(load_model(ROOT / "fmus" / f"{model}.py", variant))
    sens = add_sensitivities(system, select_design_variables(system, "all"))
    assert _depends_on_time(sens) is time_dependent


def test_rosenbrock_is_tolerance_proportional_on_a_time_dependent_model(fmus):
    """The double slider's reference theta_d(t) makes df/dt large.  Without the
    df/dt term in the stage equations (a W-method may drop it without losing
    order) the cost J came out 32 / 65 / 230x cs_rtol off at 1e-4 / 1e-6 / 1e-8
    (its local error ~3x its estimate); with it every state stays within a few
    cs_rtol (measured 3.0 / 2.3 / 2.0x, J worst)."""
    fmu = fmus("lagrange-pd", "none")
    _, ref = simulate(fmu, "ModelExchange", relative_tolerance=1e-12)
    scales = signal_scales(ref, fmu.nominal)
    for rtol in (1e-4, 1e-6, 1e-8):
        _, x = simulate(fmu, start_values={"cs_solver": ROSENBROCK, "cs_rtol": rtol})
        err = scaled_error(x, ref, scales)
        assert err < 10 * rtol, (rtol, err / rtol)


STIFF = {"a1": 1e6, "a2": 1e4, "c2": 1e7}   # closed-loop eigenvalue ~ -1e4


@pytest.mark.solver_check        # Co-Simulation against Model Exchange of the same FMU
def test_rosenbrock_handles_the_stiff_case(fmus):
    """Stiff controller gains on lagrange-generic (with every sensitivity):
    the explicit method is stability-limited (its step count does not fall at
    looser tolerances), the Rosenbrock-W method takes far fewer steps and
    right-hand sides at loose tolerance, with the requested accuracy."""
    fmu = fmus("lagrange-generic")
    _, ref = simulate(fmu, "ModelExchange", relative_tolerance=1e-11, start_values=STIFF)
    nm = 4  # theta, dtheta, xc1, xc2; then the cost J
    runs = {}
    for name, solver in SOLVERS.items():
        for rtol in (1e-2, 1e-3, 1e-4):
            res, x = simulate(fmu, start_values={**STIFF, "cs_solver": solver, "cs_rtol": rtol})
            err = mixed_error(fmu, x, ref)
            runs[name, rtol] = {k: int(res[k][-1]) for k in STATS}
            if rtol <= 1e-3:
                assert err[:nm].max() < 3 * rtol, (name, rtol, err[:nm])
                # quadratures (J and its sensitivities) add up their local errors:
                # Rosenbrock's J is 4.2 rtol at 1e-3 over its 46 steps (0.2 over the
                # 77 steps it took before its df/dt term and sensitivity coupling)
                assert err[nm:].max() < 30 * rtol, (name, rtol, err[nm:].max())
    dp, rw = runs["DormandPrince", 1e-3], runs["Rosenbrock", 1e-3]
    # (with the max error norm, which holds every sensitivity to the tolerance,
    # Rosenbrock needs ~9x fewer steps here; with an RMS norm it was ~20x)
    assert dp["cs_steps"] > 5 * rw["cs_steps"], runs
    assert dp["cs_rhs_evaluations"] > 10 * rw["cs_rhs_evaluations"], runs
    assert runs["DormandPrince", 1e-2]["cs_steps"] > 0.9 * runs["DormandPrince", 1e-4]["cs_steps"]
    # accuracy-limited: 100x the tolerance, 100^(1/3) = 4.6x the steps for a 3rd-order
    # error control, asymptotically (measured 24 -> 96 steps)
    assert runs["Rosenbrock", 1e-2]["cs_steps"] * 0.8 * 100 ** (1 / 3) \
        < runs["Rosenbrock", 1e-4]["cs_steps"]
    # one Jacobian per accepted step point, one LU per attempt
    assert rw["cs_jacobian_evaluations"] == rw["cs_steps"]
    assert dp["cs_jacobian_evaluations"] == 0


def initialised(fmu, tolerance):
    """A Co-Simulation instance of `fmu` set up with `tolerance`, initialised."""
    inst = fmu.instance("CoSimulation")
    inst.fmu.setupExperiment(tolerance=tolerance, startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    return inst


def test_tolerance_sources_and_bad_parameters(fmus):
    fmu = fmus("lagrange-pd", "none")
    vr = fmu.vr
    inst = initialised(fmu, 1e-5)
    assert inst.getReal([vr["cs_rtol"]]) == [1e-5]      # from fmi2SetupExperiment
    inst.freeInstance()
    inst = fmu.instance("CoSimulation")
    inst.fmu.setupExperiment(tolerance=1e-5, startTime=0.0)
    inst.setReal([vr["cs_rtol"]], [1e-7])
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    assert inst.getReal([vr["cs_rtol"]]) == [1e-7]      # explicit cs_rtol wins
    assert inst.getBoolean([vr["cs_sensitivity_error_control"]]) == [True]
    with pytest.raises(FMICallException):               # fixed: not after initialization
        inst.setReal([vr["cs_max_step"]], [0.1])
    assert "parameter cs_max_step cannot be set in state StepComplete" in inst.messages[-1][2]
    inst.freeInstance()

    bad = [("setReal", "cs_rtol", -1.0, "parameter cs_rtol = -1 is not allowed"),
           ("setReal", "cs_atol_scale", float("nan"), "parameter cs_atol_scale = nan"),
           ("setReal", "cs_max_step", -0.5, "parameter cs_max_step = -0.5 is not allowed"),
           ("setInteger", "cs_solver", 5, "parameter cs_solver = 5 is not allowed"),
           ("setInteger", "cs_max_steps", 0, "parameter cs_max_steps = 0 is not allowed"),
           ("setInteger", "cs_steps", 5, "cs_steps is not settable"),
           ("setReal", "cs_solver", 1.0, "cs_solver (value reference")]
    for method, name, value, message in bad:
        inst = fmu.instance("CoSimulation")
        with pytest.raises(FMICallException):
            getattr(inst, method)([vr[name]], [value])
        errors = [m for s, c, m in inst.messages if s == 3]
        assert any(message in m for m in errors), (message, errors)
        inst.freeInstance()
    # a rejected call changes nothing
    inst = fmu.instance("CoSimulation")
    with pytest.raises(FMICallException):
        inst.setInteger([vr["cs_max_steps"], vr["cs_solver"]], [10, 7])
    assert inst.getInteger([vr["cs_max_steps"]]) == [100000]
    inst.freeInstance()


def test_step_failures_are_errors_not_hangs(fmus):
    """Too many internal steps: fmi2Error with a message naming cs_max_steps;
    the instance keeps the last accepted point; the ME path is unaffected."""
    fmu = fmus("lagrange-generic", "none")
    inst = fmu.instance("CoSimulation")
    inst.start({**STIFF}, {"cs_max_steps": 50})
    with pytest.raises(FMICallException):
        inst.doStep(0.0, 2.0)
    message = [m for s, c, m in inst.messages if s == 3]
    assert any("50 steps (the limit per communication step, cs_max_steps) did not get "
               "from t=0 to t=2" in m for m in message), message
    t = inst.getRealStatus(2)
    assert 0.0 < t < 2.0
    inst.freeInstance()
    # a wrong communication point is an error, not a silent jump
    inst = fmu.instance("CoSimulation")
    inst.start()
    inst.doStep(0.0, 0.1)
    with pytest.raises(FMICallException):
        inst.doStep(0.5, 0.1)
    assert "currentCommunicationPoint = 0.5 is not the FMU's time 0.1" in inst.messages[-1][2]
    inst.freeInstance()


def test_interpolation_steps_past_communication_points(fmus):
    """cs_interpolate (the default): on a dense output grid (500 points) the
    internal steps are not cut at every communication point, so far fewer
    steps are taken, and the interpolated states are as accurate as the ones
    of steps that end on the grid."""
    fmu = fmus("lagrange-pd")
    names = [s.name for s in fmu.states]

    def run(fmi_type, **kw):
        res = fmpy.simulate_fmu(fmu.dir, model_description=fmu.md, fmi_type=fmi_type,
                                output=names + (STATS if fmi_type == "CoSimulation" else []),
                                output_interval=0.004, **kw)
        return res, np.column_stack([res[n] for n in names])

    _, ref = run("ModelExchange", relative_tolerance=1e-12)
    steps = {}
    for interpolate in (True, False):
        res, x = run("CoSimulation", start_values={"cs_rtol": 1e-8, "cs_interpolate": interpolate})
        steps[interpolate] = int(res["cs_steps"][-1])
        err = mixed_error(fmu, x, ref)
        assert err.max() < 20 * 1e-8, (interpolate, fmu.states[int(np.argmax(err))].name, err.max())
    assert steps[False] >= 500                       # one step at least per grid interval
    assert steps[True] * 2 < steps[False], steps


def test_get_real_of_model_and_runtime_variables_in_one_call(fmus):
    """fmi2GetReal with states, outputs and a runtime variable mixed, in any
    order, gives each the value it has alone; an unknown value reference
    among them fails the call."""
    fmu = fmus("lagrange-pd", "none")
    vr = fmu.vr
    inst = initialised(fmu, 1e-6)
    inst.doStep(0.0, 0.3)
    state, output = vr[fmu.states[0].name], vr["energy"]   # energy: not a state
    alone = [inst.getReal([v])[0] for v in (state, output, vr["cs_rtol"])]
    assert alone[2] == 1e-6 and alone[1] != 0.0
    for order in ([0, 1, 2], [2, 1, 0], [1, 2, 0]):
        vrs = [(state, output, vr["cs_rtol"])[k] for k in order]
        assert inst.getReal(vrs) == [alone[k] for k in order]
    with pytest.raises(FMICallException):
        inst.getReal([state, 10 ** 6])
    assert any("1000000" in m for s, c, m in inst.messages if s >= 3)
    inst.freeInstance()

    # Model Exchange: new states make the outputs and derivatives stale, and
    # a call with a runtime variable among them still brings them up to date
    inst = fmu.instance("ModelExchange")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    inst.fmu.enterContinuousTimeMode()
    n = len(fmu.states)
    x = np.array(inst.getReal([vr[s.name] for s in fmu.states]))
    derivative = vr["der(" + fmu.states[0].name + ")"]
    before = inst.getReal([output, derivative])
    def set_states(values):
        inst.fmu.setContinuousStates(values.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), n)

    for lead in ([], [vr["cs_rtol"]]):
        for k, v in enumerate((output, derivative)):
            set_states(x + 0.1)
            after = inst.getReal(lead + [v])[-1]
            set_states(x)
            assert inst.getReal([output, derivative]) == before
            assert after != before[k], (lead, v, before, after)
    inst.freeInstance()
