"""Why a run failed is typed, not read from messages: the embedded solvers
report it through cs_failure (and their stiffness detection through cs_stiff),
the runner raises one SimulationError subclass per kind, and `auto` decides its
fallback from the kind alone.

The stiff design: the Lagrangian double slider with Kp = 1e9, Kd = 1e7.  Its
explicit steps sit at the stability boundary (h |lambda| ~ 3.3 for
Dormand-Prince): 5 million of them, where the Rosenbrock method needs about
400 at rtol 1e-6.
"""
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from conftest import DOUBLE_SLIDER, ROOT
from codesign.optimizer import (FMURunner, InitializationError, InvalidSettingError,
                       SimulationBudgetError, StepLimitError, StiffnessError)
from codesign.optimizer.scipy_driver import ScipyFMUIntegrator

STIFF = {"Kp": 1e9, "Kd": 1e7}
FAILURES = {"none": 0, "step_limit": 1, "stiff": 2, "step_size": 3, "budget": 4, "model": 5,
            "solver": 6}


@pytest.fixture(scope="module")
def fmu(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path


def _do_step_failure(fmu, parameters, stop=1.0):
    """One fmi2DoStep over [0, stop] through fmpy alone (not the runner): its
    status, then cs_failure and cs_stiff as the FMU reports them."""
    import fmpy
    md = fmpy.read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = fmpy.extract(fmu)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier)
    slave.instantiate()
    try:
        slave.setupExperiment(tolerance=1e-6, startTime=0.0, stopTime=stop)
        for name, value in parameters.items():
            (slave.setInteger if name.startswith("cs_") else slave.setReal)([vr[name]], [value])
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        try:
            slave.doStep(0.0, stop)
            status = 0
        except FMICallException as exc:
            status = exc.status
        failure = slave.getInteger([vr["cs_failure"]])[0]
        stiff = slave.getBoolean([vr["cs_stiff"]])[0]
    finally:
        slave.freeInstance()
    return status, failure, stiff


def test_the_fmu_says_why_a_step_failed(fmu):
    assert _do_step_failure(fmu, dict(STIFF, cs_max_steps=20000)) == (3, FAILURES["stiff"], True)
    assert _do_step_failure(fmu, {"cs_max_steps": 5}) == (3, FAILURES["step_limit"], False)
    assert _do_step_failure(fmu, {"cs_max_total_steps": 5}) == (3, FAILURES["budget"], False)
    assert _do_step_failure(fmu, {}) == (0, FAILURES["none"], False)


def test_each_kind_of_failure_has_its_exception(fmu):
    with FMURunner(fmu, path="cs-dopri") as r:
        with pytest.raises(StiffnessError, match="the problem is stiff"):
            r.simulate(dict(STIFF, cs_max_steps=20000), outputs=["J"], output_interval=1.0)
        with pytest.raises(StepLimitError) as info:
            r.simulate({"cs_max_steps": 5}, outputs=["J"], output_interval=1.0)
        assert not isinstance(info.value, StiffnessError)
        with pytest.raises(SimulationBudgetError):
            r.simulate({"cs_max_total_steps": 5}, outputs=["J"])
        with pytest.raises(InitializationError, match="parameter L = -1 is not allowed"):
            r.simulate({"L": -1.0}, outputs=["J"])
        with pytest.raises(InvalidSettingError, match="cs_max_steps = 0 is not allowed"):
            r.simulate({"cs_max_steps": 0}, outputs=["J"])


def test_auto_takes_rosenbrock_on_a_stiff_design_and_is_right(fmu):
    """auto: Dormand-Prince stops at its step cap with stiffness detected, the
    Rosenbrock method finishes; its states agree with scipy's Radau on the
    FMU's Model Exchange right-hand side (an independent integrator)."""
    names = ["theta", "dtheta"]
    with FMURunner(fmu, path="auto") as r:
        res = r.simulate(STIFF, outputs=names, relative_tolerance=1e-6)
        assert r.last_path == "cs-rosenbrock"
    with ScipyFMUIntegrator(fmu) as s:
        states = [u.variable.derivative.name for u in s.md.derivatives]
        X = s.simulate(res["time"], STIFF, method="Radau", rtol=1e-9)
    for n in names:
        ref = X[:, states.index(n)]
        assert np.max(np.abs(res[n] - ref)) < 1e-4 * np.max(np.abs(ref)), n


def test_auto_does_not_take_rosenbrock_when_the_explicit_method_is_not_stiff(fmu):
    """A step limit without stiffness: an implicit method would not step
    further, so auto goes to Model Exchange directly."""
    with FMURunner(fmu, path="auto") as r:
        r.simulate({"cs_max_steps": 5}, outputs=["J"], output_interval=1.0)
        assert r.last_path == "me"


class _Scrambled(list):
    """A log in which every FMU message reads the same."""

    def append(self, item):
        super().append((item[0], "a message"))


class _ScramblingRunner(FMURunner):
    def _make_logger(self):
        self._log = _Scrambled()             # the logger the instances get writes here
        return super()._make_logger()


def test_no_decision_depends_on_the_messages(fmu):
    """With every FMU message replaced by the same text, the runner raises the
    same exceptions and auto takes the same paths."""
    with _ScramblingRunner(fmu, path="auto") as r:
        r.simulate(STIFF, outputs=["J"], relative_tolerance=1e-6)
        assert r.last_path == "cs-rosenbrock"
        r.simulate({"cs_max_steps": 5}, outputs=["J"], output_interval=1.0)
        assert r.last_path == "me"
        with pytest.raises(SimulationBudgetError):
            r.simulate({"cs_max_total_steps": 5}, outputs=["J"], path="cs-dopri")
        with pytest.raises(InitializationError):
            r.simulate({"L": -1.0}, outputs=["J"], path="cs-dopri")
        assert r._log and all(m == "a message" for _, m in r._log)


def test_the_minimal_form_has_no_rosenbrock_to_fall_back_to(build_fmu):
    loader = ROOT / "fmus" / "loader.py"
    with FMURunner(build_fmu(loader, "minimal", "none").path) as r:
        assert r.has_embedded_solvers and not r.has_rosenbrock
        with pytest.raises(InvalidSettingError, match="Rosenbrock"):
            r.simulate(path="cs-rosenbrock", stop_time=0.1)
