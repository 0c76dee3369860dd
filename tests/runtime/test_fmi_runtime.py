"""Tests of the hand-written FMI 2.0 runtime (generator/runtime) through a
hand-written fake model (tests/runtime/fake_model.c, a damped oscillator).

The runtime and the fake model are compiled into a Model Exchange FMU in a
temporary directory; fmpy is the importer.
"""

import ctypes
import math
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import (  # noqa: E402
    FMU2Model,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2EventInfo,
)

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
RUNTIME = REPO / "generator" / "runtime"
FMPY_HEADERS = Path(fmpy.__file__).parent / "c-code"

MODEL_IDENTIFIER = "fake_oscillator"
GUID = "{8c4e810f-3df3-4a00-8276-176fa3c9f000}"

# value references (model_interface.h layout)
VR_M, VR_K, VR_C, VR_X0 = 0, 1, 2, 3
VR_X, VR_V = 4, 5
VR_DER_X, VR_DER_V = 6, 7
VR_ENERGY = 8
START = {VR_M: 1.0, VR_K: 4.0, VR_C: 0.4, VR_X0: 1.0}

CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-O2",
          "-fPIC"]

FMI2_FUNCTIONS = """
fmi2GetTypesPlatform fmi2GetVersion fmi2SetDebugLogging fmi2Instantiate
fmi2FreeInstance fmi2SetupExperiment fmi2EnterInitializationMode
fmi2ExitInitializationMode fmi2Terminate fmi2Reset fmi2GetReal fmi2GetInteger
fmi2GetBoolean fmi2GetString fmi2SetReal fmi2SetInteger fmi2SetBoolean
fmi2SetString fmi2GetFMUstate fmi2SetFMUstate fmi2FreeFMUstate
fmi2SerializedFMUstateSize fmi2SerializeFMUstate fmi2DeSerializeFMUstate
fmi2GetDirectionalDerivative fmi2EnterEventMode fmi2NewDiscreteStates
fmi2EnterContinuousTimeMode fmi2CompletedIntegratorStep fmi2SetTime
fmi2SetContinuousStates fmi2GetDerivatives fmi2GetEventIndicators
fmi2GetContinuousStates fmi2GetNominalsOfContinuousStates
fmi2SetRealInputDerivatives fmi2GetRealOutputDerivatives fmi2DoStep
fmi2CancelStep fmi2GetStatus fmi2GetRealStatus fmi2GetIntegerStatus
fmi2GetBooleanStatus fmi2GetStringStatus
""".split()


def find_compiler():
    for name in ("gcc", "cc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    return None


def compile_shared(output, sources, extra=()):
    cc = find_compiler()
    if cc is None:
        pytest.skip("no C compiler (gcc, cc or clang) on PATH")
    cmd = [cc, *CFLAGS, *extra, "-shared", "-I", str(HERE), "-I", str(RUNTIME), "-I",
           str(FMPY_HEADERS), "-o", str(output), *map(str, sources), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stderr}"
    # -Werror makes warnings fatal; anything else on stderr is suspicious too
    assert proc.stderr.strip() == "", proc.stderr


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    """The extracted FMU: modelDescription.xml and the binary."""
    root = tmp_path_factory.mktemp("fmu")
    bindir = root / "binaries" / fmpy.platform
    bindir.mkdir(parents=True)
    shutil.copy(HERE / "modelDescription.xml", root / "modelDescription.xml")
    # hidden visibility: only the fmi2* functions (FMI2_Export) are exported,
    # so two FMUs in one process cannot clash on internal symbols
    compile_shared(bindir / (MODEL_IDENTIFIER + fmpy.sharedLibraryExtension),
                   [RUNTIME / "fmi2_common.c", RUNTIME / "fmi2_fmu_state.c",
                    RUNTIME / "fmi2_model_exchange.c", RUNTIME / "fmi2_no_co_simulation.c",
                    RUNTIME / "dense_lu.c", HERE / "fake_model.c"],
                   extra=["-fvisibility=hidden"])
    return root


@pytest.fixture(scope="module")
def fmu_file(fmu_dir, tmp_path_factory):
    path = tmp_path_factory.mktemp("zip") / (MODEL_IDENTIFIER + ".fmu")
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(fmu_dir.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(fmu_dir).as_posix())
    return str(path)


class Instance:
    """An FMU2Model with a logger that records (status, category, message)."""

    def __init__(self, fmu_dir, name="instance", guid=GUID, logging_on=False):
        self.messages = []

        def logger(env, instance_name, status, category, message):
            self.messages.append(
                (status, category.decode(), message.decode()))

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
        self.callbacks = callbacks  # keep the ctypes callbacks alive
        self.fmu = FMU2Model(guid=guid, unzipDirectory=str(fmu_dir),
                             modelIdentifier=MODEL_IDENTIFIER,
                             instanceName=name)
        self.fmu.instantiate(callbacks=callbacks, loggingOn=logging_on)

    def __getattr__(self, name):
        if name == "fmu":  # not there yet: instantiation failed
            raise AttributeError(name)
        return getattr(self.fmu, name)

    def errors(self):
        return [m for s, c, m in self.messages if s >= 3]

    def last_error(self):
        errors = self.errors()
        return errors[-1] if errors else ""

    def fails(self, function, *args, match):
        """Call an fmpy method, expect fmi2Error and a log containing match."""
        n = len(self.messages)
        with pytest.raises(FMICallException) as info:
            getattr(self.fmu, function)(*args)
        assert info.value.status == 3, info.value
        new = [m for s, c, m in self.messages[n:] if s == 3]
        assert any(match in m for m in new), (match, new)
        return new

    def to_continuous_time(self, start_time=0.0, params=None):
        self.fmu.setupExperiment(startTime=start_time)
        if params:
            self.fmu.setReal(list(params), list(params.values()))
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        info = self.fmu.newDiscreteStates()
        assert info == (False, False, False, False, False, 0.0)
        self.fmu.enterContinuousTimeMode()

    def states(self):
        x = (ctypes.c_double * 2)()
        self.fmu.getContinuousStates(x, 2)
        return np.array(x)

    def derivatives(self, t, x):
        self.fmu.setTime(t)
        self.fmu.setContinuousStates((ctypes.c_double * 2)(*x), 2)
        dx = (ctypes.c_double * 2)()
        self.fmu.getDerivatives(dx, 2)
        return np.array(dx)

    def close(self):
        self.fmu.freeInstance()


def rk4(instances, t0, t1, n):
    """Fixed-step RK4 of several instances, interleaving their calls (so
    shared state between instances would show).  Returns the trajectories."""
    h = (t1 - t0) / n
    xs = [inst.states() for inst in instances]
    out = [[np.concatenate(([t0], x))] for x in xs]
    t = t0
    for step in range(n):
        for i, inst in enumerate(instances):
            x = xs[i]
            k1 = inst.derivatives(t, x)
            k2 = inst.derivatives(t + h / 2, x + h / 2 * k1)
            k3 = inst.derivatives(t + h / 2, x + h / 2 * k2)
            k4 = inst.derivatives(t + h, x + h * k3)
            xs[i] = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t = t0 + (step + 1) * h
        for i, inst in enumerate(instances):
            inst.setTime(t)
            inst.setContinuousStates((ctypes.c_double * 2)(*xs[i]), 2)
            out[i].append(np.concatenate(([t], xs[i])))
    return [np.array(o) for o in out]


def analytic(t, m=1.0, k=4.0, c=0.4, x0=1.0):
    """Underdamped oscillator, x(0) = x0, v(0) = 0."""
    g = c / (2 * m)
    wd = math.sqrt(k / m - g * g)
    e = np.exp(-g * t)
    x = e * x0 * (np.cos(wd * t) + g / wd * np.sin(wd * t))
    v = -e * x0 * (wd + g * g / wd) * np.sin(wd * t)
    return x, v


# ---------------------------------------------------------------- the FMU


def test_exports_full_fmi2_symbol_set(fmu_dir):
    lib = ctypes.CDLL(str(fmu_dir / "binaries" / fmpy.platform /
                          (MODEL_IDENTIFIER + fmpy.sharedLibraryExtension)))
    missing = [f for f in FMI2_FUNCTIONS if not hasattr(lib, f)]
    assert missing == []
    # internals stay hidden (the solvers' too: their AVX2 clones must not
    # give them exported symbols)
    for internal in ("model_info", "log_message", "dense_lu_factor", "ode_integrate",
                     "ode_adams_integrate", "ode_adams_evaluate", "ode_dense_evaluate",
                     "dopri_trial", "adams_predict_pair"):
        assert not hasattr(lib, internal), internal
    lib.fmi2GetVersion.restype = ctypes.c_char_p
    lib.fmi2GetTypesPlatform.restype = ctypes.c_char_p
    assert lib.fmi2GetVersion() == b"2.0"
    assert lib.fmi2GetTypesPlatform() == b"default"


def test_validate_fmu(fmu_file):
    from fmpy.validation import validate_fmu

    assert validate_fmu(fmu_file) == []


def test_log_categories_match_header():
    """The XML declares exactly the categories of fmi2_instance.h, in order."""
    import re
    import xml.etree.ElementTree as ET

    header = (RUNTIME / "fmi2_instance.h").read_text()
    declared = re.findall(r'^\s*X\(\w+, "(\w+)", "([^"]*)"\)', header,
                          re.MULTILINE)
    assert [name for name, _ in declared] == [
        "logStatusError", "logStatusWarning", "logSingularLinearSystems",
        "logNonlinearSystems", "logCalls", "logAll"]
    root = ET.parse(HERE / "modelDescription.xml").getroot()
    in_xml = [(c.get("name"), c.get("description"))
              for c in root.find("LogCategories")]
    assert in_xml == declared


def test_simulate_matches_analytic_solution(fmu_file):
    result = fmpy.simulate_fmu(fmu_file, solver="CVode", stop_time=10.0,
                               relative_tolerance=1e-10, output_interval=0.01,
                               output=["x", "v", "energy"])
    t = result["time"]
    x, v = analytic(t)
    assert t[-1] == pytest.approx(10.0)
    assert np.max(np.abs(result["x"] - x)) < 1e-6
    assert np.max(np.abs(result["v"] - v)) < 1e-6
    assert np.max(np.abs(result["energy"] - (0.5 * v**2 + 2.0 * x**2))) < 1e-6
    assert result["energy"][0] == pytest.approx(2.0)


def test_simulate_with_changed_parameters(fmu_file):
    params = dict(m=2.0, k=18.0, c=1.0, x0=-0.5)
    result = fmpy.simulate_fmu(fmu_file, stop_time=5.0,
                               relative_tolerance=1e-10, output_interval=0.05,
                               start_values=params, output=["x", "v"])
    x, v = analytic(result["time"], **params)
    assert np.max(np.abs(result["x"] - x)) < 1e-6
    assert np.max(np.abs(result["v"] - v)) < 1e-6


# ------------------------------------------------------------ state machine


def test_illegal_call_sequences(fmu_dir):
    inst = Instance(fmu_dir)
    dx = (ctypes.c_double * 2)()
    inst.fails("getDerivatives", dx, 2,
               match="fmi2GetDerivatives: illegal call in state Instantiated")
    # an error puts the instance into Error: only reset, free, getters remain
    inst.fails("enterInitializationMode",
               match="fmi2EnterInitializationMode: illegal call in state Error")
    inst.reset()

    inst.fails("exitInitializationMode",
               match="fmi2ExitInitializationMode: illegal call in state "
                     "Instantiated")
    inst.reset()
    inst.fails("getReal", [VR_M],
               match="fmi2GetReal: illegal call in state Instantiated")
    inst.reset()

    inst.to_continuous_time()
    msgs = inst.fails("setReal", [VR_M], [2.0], match="parameter m")
    assert "fixed" in msgs[-1] and "ContinuousTimeMode" in msgs[-1]
    assert "fmi2Reset" in msgs[-1]
    inst.reset()

    inst.to_continuous_time()
    inst.fails("enterContinuousTimeMode",
               match="fmi2EnterContinuousTimeMode: illegal call in state "
                     "ContinuousTimeMode")
    inst.reset()

    inst.to_continuous_time()
    inst.enterEventMode()
    inst.fails("setContinuousStates", (ctypes.c_double * 2)(1, 2), 2,
               match="fmi2SetContinuousStates: illegal call in state "
                     "EventMode")
    inst.reset()

    inst.to_continuous_time()
    inst.terminate()
    inst.fails("setTime", 1.0,
               match="fmi2SetTime: illegal call in state Terminated")
    inst.reset()

    # still fully usable after all that
    inst.to_continuous_time()
    assert inst.getReal([VR_X, VR_V]) == [1.0, 0.0]
    inst.close()


def test_set_real_errors(fmu_dir):
    inst = Instance(fmu_dir)
    inst.fails("setReal", [VR_X], [1.0],
               match="x (value reference 4) is not settable: it is calculated")
    inst.reset()
    inst.fails("setReal", [VR_DER_V], [1.0], match="der(v) (value reference 7)")
    inst.reset()
    inst.fails("setReal", [VR_ENERGY], [1.0], match="energy")
    inst.reset()
    inst.fails("setReal", [99], [1.0],
               match="unknown value reference 99: the valid value references "
                     "are 0..8")
    inst.reset()
    inst.fails("setReal", [VR_K], [float("inf")],
               match="parameter k = inf is not finite")
    inst.reset()
    # a rejected call changes nothing, not even the valid part of it
    inst.fails("setReal", [VR_K, VR_X], [9.0, 1.0], match="not settable")
    inst.reset()
    inst.enterInitializationMode()
    assert inst.getReal([VR_K]) == [START[VR_K]]
    inst.fails("getReal", [9], match="unknown value reference 9")
    inst.close()


def test_other_types_and_unsupported_functions(fmu_dir):
    inst = Instance(fmu_dir)
    inst.setupExperiment()
    inst.enterInitializationMode()
    # nvr == 0 is fine for types the FMU does not have
    assert inst.getInteger([]) == []
    assert inst.getBoolean([]) == []
    inst.setInteger([], [])
    inst.fails("getInteger", [3], match="no Integer variables")
    inst.reset()
    inst.enterInitializationMode()
    inst.fails("setBoolean", [0], [True], match="no Boolean variables")
    inst.reset()
    inst.enterInitializationMode()
    inst.fails("getString", [1], match="no String variables")
    inst.reset()
    inst.enterInitializationMode()
    # directional derivatives: knowns must be states, unknowns derivatives,
    # outputs or states
    inst.fails("getDirectionalDerivative", [VR_DER_V], [VR_K], [1.0],
               match="known k (value reference 1) is not a continuous state")
    inst.reset()
    inst.enterInitializationMode()
    inst.fails("getDirectionalDerivative", [VR_M], [VR_X], [1.0],
               match="unknown m (value reference 0) is not a state derivative")
    inst.reset()
    status = inst.fmu.dll.fmi2DoStep(
        ctypes.c_void_p(inst.component), ctypes.c_double(0.0),
        ctypes.c_double(0.1), ctypes.c_int(1))
    assert status == 3
    assert "fmi2DoStep: not a co-simulation FMU" in inst.last_error()
    inst.close()


def test_size_and_finiteness_checks(fmu_dir):
    inst = Instance(fmu_dir)
    inst.to_continuous_time()
    buf = (ctypes.c_double * 3)()
    inst.fails("getDerivatives", buf, 3,
               match="nx = 3, but this FMU has 2 continuous states")
    inst.reset()
    inst.to_continuous_time()
    inst.fails("getEventIndicators", buf, 1,
               match="ni = 1, but this FMU has no event indicators")
    inst.reset()
    inst.to_continuous_time()
    inst.getEventIndicators(None, 0)
    inst.fails("setTime", float("nan"), match="time = nan is not finite")
    inst.reset()
    inst.to_continuous_time()
    inst.fails("setContinuousStates", (ctypes.c_double * 2)(0.5, math.inf), 2,
               match="v = inf is not finite")
    inst.reset()
    inst.to_continuous_time()
    nominals = (ctypes.c_double * 2)()
    inst.getNominalsOfContinuousStates(nominals, 2)
    assert list(nominals) == [1.0, 1.0]
    assert inst.completedIntegratorStep() == (False, False)
    inst.close()


def test_non_finite_derivative_is_reported(fmu_dir):
    inst = Instance(fmu_dir)
    # finite parameters whose product overflows: -k*x = -inf
    inst.setReal([VR_K, VR_X0], [1e300, 1e300])
    inst.setupExperiment(startTime=0.5)
    inst.enterInitializationMode()
    assert inst.getReal([VR_X]) == [1e300]
    inst.fails("getReal", [VR_DER_V],
               match="der(v) is not finite (-inf) at t=0.5")
    inst.close()


def test_invalid_mass(fmu_dir):
    inst = Instance(fmu_dir)
    inst.setReal([VR_M], [0.0])
    inst.setupExperiment()
    inst.enterInitializationMode()
    msgs = inst.fails("exitInitializationMode",
                      match="parameter m = 0 is not allowed: it must be "
                            "positive")
    assert any("fmi2ExitInitializationMode" in m for m in msgs)
    assert all(c == "logStatusError"
               for s, c, m in inst.messages if s == 3)
    inst.reset()

    # every bad parameter is named, and the lazy path in initialization mode
    # fails the same way
    inst.setReal([VR_M, VR_C], [-1.0, -2.0])
    inst.enterInitializationMode()
    msgs = inst.fails("getReal", [VR_X], match="parameter m = -1")
    assert any("parameter c = -2" in m for m in msgs)
    inst.reset()

    # NaN is refused when it is set (naming m), and initialization then
    # cannot proceed either
    inst.setupExperiment()
    inst.enterInitializationMode()
    inst.fails("setReal", [VR_M], [math.nan], match="parameter m = nan")
    inst.fails("exitInitializationMode", match="illegal call in state Error")
    inst.reset()

    # after a reset the good start values are back
    inst.to_continuous_time()
    assert inst.getReal([VR_M]) == [START[VR_M]]
    inst.close()


def test_initialization_mode_values_are_lazy_and_follow_parameters(fmu_dir):
    inst = Instance(fmu_dir)
    inst.setupExperiment(startTime=0.0)
    inst.enterInitializationMode()
    inst.setReal([VR_X0], [2.5])
    assert inst.getReal([VR_X, VR_V, VR_DER_X, VR_DER_V, VR_ENERGY]) == [
        2.5, 0.0, 0.0, -10.0, 12.5]
    inst.setReal([VR_X0, VR_M], [3.0, 2.0])
    assert inst.getReal([VR_DER_V, VR_X, VR_ENERGY]) == [-6.0, 3.0, 18.0]
    x = (ctypes.c_double * 2)()
    inst.getContinuousStates(x, 2)
    assert list(x) == [3.0, 0.0]
    inst.exitInitializationMode()
    assert inst.getReal([VR_M, VR_K, VR_C, VR_X0]) == [2.0, 4.0, 0.4, 3.0]
    inst.close()


def test_reset_restores_start_values_and_repeats(fmu_dir, fmu_file):
    def run(inst, **start_values):
        return fmpy.simulate_fmu(fmu_file, fmu_instance=inst.fmu,
                                 stop_time=3.0, relative_tolerance=1e-8,
                                 output_interval=0.05,
                                 start_values=start_values,
                                 output=["x", "v", "energy"])

    a = Instance(fmu_dir, "a")
    r1 = run(a, k=9.0, x0=2.0)
    a.reset()
    a.enterInitializationMode()
    assert a.getReal([VR_M, VR_K, VR_C, VR_X0]) == [START[i] for i in range(4)]
    a.reset()
    r2 = run(a)
    a.reset()
    r3 = run(a)
    b = Instance(fmu_dir, "b")
    r4 = run(b)
    for name in ("x", "v", "energy"):
        assert np.array_equal(r2[name], r3[name])
        assert np.array_equal(r2[name], r4[name])
        assert not np.array_equal(r1[name], r2[name])
    a.close()
    b.close()


def test_two_instances_are_independent(fmu_dir):
    a = Instance(fmu_dir, "a")
    b = Instance(fmu_dir, "b")
    a.to_continuous_time()
    b.to_continuous_time(params={VR_K: 9.0, VR_X0: 2.0})
    ta, tb = rk4([a, b], 0.0, 4.0, 400)
    c = Instance(fmu_dir, "c")
    c.to_continuous_time()
    (tc,) = rk4([c], 0.0, 4.0, 400)
    assert np.array_equal(ta, tc)
    x, v = analytic(tb[:, 0], k=9.0, x0=2.0)
    assert np.max(np.abs(tb[:, 1] - x)) < 1e-5
    assert np.max(np.abs(tb[:, 2] - v)) < 1e-5
    for inst in (a, b, c):
        inst.close()


def test_fmu_state_round_trips(fmu_dir):
    a = Instance(fmu_dir, "a")
    a.to_continuous_time(params={VR_C: 0.1})
    rk4([a], 0.0, 2.0, 100)
    state = a.getFMUstate()
    (t1,) = rk4([a], 2.0, 4.0, 100)
    energy1 = a.getReal([VR_ENERGY])

    a.setFMUstate(state)
    assert list(a.states()) == list(t1[0, 1:])
    (t2,) = rk4([a], 2.0, 4.0, 100)
    assert np.array_equal(t1, t2)
    assert a.getReal([VR_ENERGY]) == energy1

    # a non-NULL *FMUstate is overwritten in place, and freeing clears it
    again = a.getFMUstate()
    address = again.value
    a.fmi2GetFMUstate(a.component, ctypes.byref(again))
    assert again.value == address
    a.freeFMUstate(again)
    assert again.value is None

    blob = a.serializeFMUstate(state)
    a.freeFMUstate(state)

    # a fresh instance restored from the blob continues identically,
    # including the parameter c = 0.1 and the mode (ContinuousTimeMode)
    b = Instance(fmu_dir, "b")
    restored = b.deSerializeFMUstate(blob)
    b.setFMUstate(restored)
    b.freeFMUstate(restored)
    assert b.getReal([VR_C]) == [0.1]
    (t3,) = rk4([b], 2.0, 4.0, 100)
    assert np.array_equal(t1, t3)

    # corrupted, truncated or foreign blobs are errors, not crashes
    corrupted = bytearray(blob)
    corrupted[-20] ^= 0x40
    b.fails("deSerializeFMUstate", bytes(corrupted), match="checksum")
    b.reset()
    b.fails("deSerializeFMUstate", blob[:-8], match="corrupted")
    b.reset()
    b.fails("deSerializeFMUstate", blob[:10], match="too small")
    b.reset()
    foreign = bytearray(blob)
    i = blob.index(GUID.encode())
    foreign[i + 1] = ord("0") if foreign[i + 1] != ord("0") else ord("1")
    b.fails("deSerializeFMUstate", bytes(foreign),
            match="belongs to a different model")
    b.reset()
    b.fails("deSerializeFMUstate", b"x" * len(blob),
            match="not a serialized FMU state")
    a.close()
    b.close()


def test_wrong_guid_fails_instantiate(fmu_dir):
    messages = []

    def logger(env, name, status, category, message):
        messages.append(message.decode())

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
    fmu = FMU2Model(guid="{wrong}", unzipDirectory=str(fmu_dir),
                    modelIdentifier=MODEL_IDENTIFIER)
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate(callbacks=callbacks)
    # the logger got the reason, naming both GUIDs
    assert len(messages) == 1
    assert "{wrong}" in messages[0] and GUID in messages[0]

    # Co-Simulation is refused by this Model Exchange build
    component = fmu.fmi2Instantiate(b"cs", 1, GUID.encode(), b"",
                                    ctypes.byref(callbacks), 0, 0)
    assert component is None
    assert "fmuType 1 is not supported" in messages[-1]
    # and no callbacks at all is survivable
    assert fmu.fmi2Instantiate(b"x", 0, GUID.encode(), b"", None, 0, 0) is None
    fmu.freeLibrary()


def test_debug_logging(fmu_dir):
    inst = Instance(fmu_dir)  # loggingOn=False: only errors get through
    inst.setupExperiment()
    assert inst.messages == []
    inst.setDebugLogging(True, ["logCalls"])
    inst.enterInitializationMode()
    assert (0, "logCalls", "fmi2EnterInitializationMode") in inst.messages
    inst.setDebugLogging(False, [])
    n = len(inst.messages)
    inst.exitInitializationMode()
    assert len(inst.messages) == n
    inst.fails("setDebugLogging", True, ["logEverything"],
               match='unknown log category "logEverything"')
    inst.close()

    verbose = Instance(fmu_dir, logging_on=True)
    verbose.setupExperiment(startTime=0.25)
    assert any(c == "logCalls" and "startTime=0.25" in m
               for s, c, m in verbose.messages)
    verbose.close()


# ------------------------------------------------------------- dense LU


@pytest.fixture(scope="module")
def dense_lu(tmp_path_factory):
    path = tmp_path_factory.mktemp("lu") / ("dense_lu" +
                                            fmpy.sharedLibraryExtension)
    compile_shared(path, [RUNTIME / "dense_lu.c"])
    lib = ctypes.CDLL(str(path))
    lib.dense_lu_factor.argtypes = [ctypes.c_int,
                                    ctypes.POINTER(ctypes.c_double),
                                    ctypes.POINTER(ctypes.c_int),
                                    ctypes.c_double]
    lib.dense_lu_factor.restype = ctypes.c_int
    lib.dense_lu_solve.argtypes = [ctypes.c_int,
                                   ctypes.POINTER(ctypes.c_double),
                                   ctypes.POINTER(ctypes.c_int),
                                   ctypes.POINTER(ctypes.c_double)]
    lib.dense_lu_solve.restype = None
    return lib


def lu_solve(lib, A, b, rel_tol=1e-12):
    n = len(b)
    a = (ctypes.c_double * (n * n))(*np.asarray(A, float).ravel())
    piv = (ctypes.c_int * max(n, 1))()
    failed = lib.dense_lu_factor(n, a, piv, rel_tol)
    if failed >= 0:
        return failed, None
    z = (ctypes.c_double * max(n, 1))(*b)
    lib.dense_lu_solve(n, a, piv, z)
    return failed, np.array(z[:n])


def test_dense_lu_solves_with_pivoting(dense_lu):
    # zero in the (0, 0) position: needs a row interchange
    A = [[0.0, 2.0, 1.0], [1.0, -2.0, -3.0], [-1.0, 1.0, 2.0]]
    b = [-8.0, 0.0, 3.0]
    failed, z = lu_solve(dense_lu, A, b)
    assert failed == -1
    assert np.allclose(z, np.linalg.solve(A, b), rtol=1e-14, atol=1e-14)
    assert np.allclose(np.dot(A, z), b, atol=1e-13)
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 6))
    b = rng.normal(size=6)
    failed, z = lu_solve(dense_lu, A, b)
    assert failed == -1 and np.allclose(z, np.linalg.solve(A, b))
    assert lu_solve(dense_lu, [[1e-300]], [2e-300]) == (-1, pytest.approx([2.0]))


def test_dense_lu_detects_singular_matrices(dense_lu):
    # rank 2: the third pivot vanishes (or is round-off sized)
    assert lu_solve(dense_lu, [[1, 2, 3], [2, 4, 6.000000000000001],
                               [1, 1, 1]], [1, 2, 3])[0] == 2
    assert lu_solve(dense_lu, [[1, 2, 3], [4, 5, 6], [7, 8, 9]],
                    [1, 2, 3])[0] == 2
    assert lu_solve(dense_lu, np.zeros((3, 3)), [1, 2, 3])[0] == 0
    assert lu_solve(dense_lu, [[1, 0], [0, 0]], [1, 1])[0] == 1
    # relative threshold: tiny against the largest entry
    assert lu_solve(dense_lu, [[1.0, 0.0], [0.0, 1e-13]], [1, 1])[0] == 1
    assert lu_solve(dense_lu, [[1.0, 0.0], [0.0, 1e-13]], [1, 1],
                    rel_tol=1e-14)[0] == -1
    # non-finite entries
    assert lu_solve(dense_lu, [[1.0, math.nan], [0.0, 1.0]], [1, 1])[0] == 1
    assert lu_solve(dense_lu, [[math.inf, 0.0], [0.0, 1.0]], [1, 1])[0] == 0
    # empty system: nothing to do
    assert lu_solve(dense_lu, np.zeros((0, 0)), [])[0] == -1


def test_directional_derivative_of_fake_model(fmu_dir):
    """The seeds of all knowns form one direction; state unknowns are the
    identity, derivative and output unknowns come from the model."""
    inst = Instance(fmu_dir)
    inst.to_continuous_time(params={VR_K: 9.0, VR_C: 0.5, VR_M: 2.0})
    inst.setContinuousStates((ctypes.c_double * 2)(0.3, -0.7), 2)
    d = inst.getDirectionalDerivative([VR_DER_X, VR_DER_V, VR_ENERGY, VR_V],
                                      [VR_X, VR_V, VR_X], [1.0, 2.0, 0.5])
    vx, vv = 1.5, 2.0
    assert d == pytest.approx([vv, (-9.0 * vx - 0.5 * vv) / 2.0,
                               2.0 * -0.7 * vv + 9.0 * 0.3 * vx, vv],
                              rel=1e-15)
    assert inst.getDirectionalDerivative([], [VR_X], [1.0]) == []
    inst.fails("getDirectionalDerivative", [VR_DER_X], [VR_X], [math.nan],
               match="the seed of x is not finite")
    inst.close()


@pytest.fixture(scope="module")
def cs_fmu_dir(tmp_path_factory):
    """The fake model built with the Co-Simulation layer and both solvers
    (strict warnings as errors), driven through FMU2Slave."""
    root = tmp_path_factory.mktemp("fmu_cs")
    bindir = root / "binaries" / fmpy.platform
    bindir.mkdir(parents=True)
    shutil.copy(HERE / "modelDescription.xml", root / "modelDescription.xml")
    compile_shared(bindir / (MODEL_IDENTIFIER + fmpy.sharedLibraryExtension),
                   [RUNTIME / "fmi2_common.c", RUNTIME / "fmi2_fmu_state.c",
                    RUNTIME / "fmi2_model_exchange.c", RUNTIME / "fmi2_co_simulation.c",
                    RUNTIME / "solvers.c", RUNTIME / "dense_lu.c", HERE / "fake_model.c"],
                   extra=["-fvisibility=hidden"])
    return root


# runtime variables follow the model's 9 reals (fmi2_instance.h)
def _cs_value_reference(name, first=9):
    """Value reference of a runtime variable: after the fake model's 9 reals, in
    the order of FMI2_CS_VARIABLES in fmi2_instance.h."""
    header = (Path(__file__).resolve().parents[2] / "generator" / "runtime" /
              "fmi2_instance.h").read_text()
    names = re.findall(r'^\s*V\(\w+, "(\w+)", \w+\)', header, re.MULTILINE)
    return first + names.index(name)


VR_CS_RTOL, VR_CS_SOLVER, VR_CS_STEPS, VR_CS_RHS = (
    _cs_value_reference(n) for n in ("cs_rtol", "cs_solver", "cs_steps", "cs_rhs_evaluations"))


@pytest.mark.parametrize("solver", [1, 2])
def test_co_simulation_of_the_fake_model(cs_fmu_dir, solver):
    from fmpy.fmi2 import FMU2Slave
    messages = []
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(
        lambda env, name, status, category, message: messages.append(message.decode()))
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
    fmu = FMU2Slave(guid=GUID, unzipDirectory=str(cs_fmu_dir),
                    modelIdentifier=MODEL_IDENTIFIER, instanceName="cs")
    fmu.instantiate(callbacks=callbacks)
    fmu.setupExperiment(tolerance=1e-9, startTime=0.0)
    fmu.setInteger([VR_CS_SOLVER], [solver])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    assert fmu.getReal([VR_CS_RTOL]) == [1e-9]
    t = np.linspace(0.0, 4.0, 41)
    xs = [fmu.getReal([VR_X, VR_V])]
    for k in range(40):
        fmu.doStep(t[k], t[k + 1] - t[k])
        xs.append(fmu.getReal([VR_X, VR_V]))
    x, v = analytic(t)
    assert np.max(np.abs(np.array(xs) - np.column_stack([x, v]))) < 2e-7
    steps, rhs = fmu.getInteger([VR_CS_STEPS, VR_CS_RHS])
    assert 40 <= steps and rhs >= 4 * steps
    assert messages == []
    fmu.freeInstance()
