"""The FMI layer against misuse: forged FMU states, computing past the stop
time, the wrong setter for a variable.

A forged state (every field of a serialized state mutated, with its checksum
recomputed) must be refused by fmi2DeSerializeFMUstate with fmi2Error and a
message; never a crash (each case runs in a child process) and never a bad
field accepted.  `Blob` mirrors the serialized layout (fmi2_fmu_state.c,
version 6) so that a test can change one field and re-sign it.
"""
import ctypes
import math
import multiprocessing as mp
import random
import struct
import traceback

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave

from conftest import DOUBLE_SLIDER

BLOB_VERSION = 8
c_int, c_double = ctypes.c_int, ctypes.c_double


ADAMS_SLOTS = 14      # ODE_ADAMS_MAX_ORDER + 2 coefficients per array (solvers.h)


class AdamsData(ctypes.Structure):
    """OdeAdams of solvers.h, field for field."""
    _fields_ = [("started", c_int), ("k", c_int), ("k_old", c_int), ("ns", c_int),
                ("phase1", c_int), ("pending", c_int), ("h", c_double), ("h_old", c_double)] + [
        (name, c_double * ADAMS_SLOTS)
        for name in ("psi", "alpha", "beta", "sig", "v", "w", "g")]


class CsData(ctypes.Structure):
    """Fmi2CoSimulationData of fmi2_instance.h, field for field."""
    _fields_ = [("rtol", c_double), ("rtol_set", c_int), ("atol_scale", c_double),
                ("max_step", c_double), ("initial_step", c_double), ("solver", c_int),
                ("max_steps", c_int), ("sensitivity_error_control", c_int),
                ("interpolate", c_int), ("sensitivity_coupling", c_int),
                ("max_total_steps", c_int), ("max_wall_time", c_double),
                ("wall_used", c_double), ("steps", c_int), ("rejected_steps", c_int),
                ("rhs_evaluations", c_int), ("jacobian_evaluations", c_int),
                ("lu_decompositions", c_int), ("h_next", c_double), ("err_prev", c_double),
                ("ahead", c_int), ("f_ahead_valid", c_int), ("t_ahead", c_double),
                ("dense_t_old", c_double), ("dense_h", c_double),
                ("stiff_steps", c_int), ("nonstiff_steps", c_int),
                ("stability_limited_steps", c_int), ("failure", c_int),
                ("adams", AdamsData)]


STATES = {"Instantiated": 1, "InitializationMode": 2, "EventMode": 4,
          "ContinuousTimeMode": 8, "StepComplete": 16, "StepInProgress": 32,
          "StepFailed": 64, "StepCanceled": 128, "Terminated": 256, "Error": 512,
          "Fatal": 1024}


def fnv1a(data):
    h = 14695981039346656037
    for b in data:
        h = ((h ^ b) * 1099511628211) & 0xFFFFFFFFFFFFFFFF
    return h


class Blob:
    """A serialized FMU state: header fields by name, the Co-Simulation data
    (CsData) and the reals, re-signed by `bytes()`."""

    def __init__(self, raw):
        raw = bytes(raw)
        assert raw[:8] == b"SYMFMI2S"
        self.version, self.guid_length = struct.unpack_from("<II", raw, 8)
        assert self.version == BLOB_VERSION
        g = 16 + self.guid_length
        self.prefix = bytearray(raw[:g])
        (self.n_reals,) = struct.unpack_from("<Q", raw, g)
        self.state, self.flags = struct.unpack_from("<ii", raw, g + 8)
        self.tolerance, self.start_time, self.stop_time, self.time = struct.unpack_from(
            "<4d", raw, g + 16)
        cs_at = g + 48
        self.cs = CsData.from_buffer_copy(raw, cs_at)
        r_at = cs_at + ctypes.sizeof(CsData)
        assert len(raw) == r_at + 8 * self.n_reals + 8, "the blob layout changed"
        self.r = np.frombuffer(raw, dtype=np.float64, count=self.n_reals, offset=r_at).copy()
        (self.hash,) = struct.unpack_from("<Q", raw, len(raw) - 8)
        assert self.hash == fnv1a(raw[:-8])

    def bytes(self):
        body = (bytes(self.prefix) + struct.pack("<Q", self.n_reals)
                + struct.pack("<ii", self.state, self.flags)
                + struct.pack("<4d", self.tolerance, self.start_time, self.stop_time, self.time)
                + bytes(self.cs) + self.r.tobytes())
        return body + struct.pack("<Q", fnv1a(body))


# ---- running an FMU in a child process --------------------------------------
def _child(conn, fn, args):
    try:
        conn.send(("ok", fn(*args)))
    except Exception:
        conn.send(("exception", traceback.format_exc()))


def isolated(fn, *args, timeout=120):
    """fn(*args) in a forked child: ('ok', result), ('exception', traceback),
    ('crashed', exit code) or ('timeout', None)."""
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, fn, args), daemon=True)
    proc.start()
    child.close()
    try:
        if parent.poll(timeout):
            try:
                return parent.recv()
            except EOFError:
                pass
        else:
            return "timeout", None
    finally:
        proc.join(5)
        if proc.is_alive():
            proc.kill()
            proc.join()
    return "crashed", proc.exitcode


class Instance:
    """An FMU instance with its log, through fmpy's low-level classes."""

    def __init__(self, fmu_path, kind="cs"):
        self.md = fmpy.read_model_description(str(fmu_path))
        self.dir = fmpy.extract(str(fmu_path))
        self.log = []
        cls, iface = (FMU2Slave, self.md.coSimulation) if kind == "cs" else (
            FMU2Model, self.md.modelExchange)
        self.fmu = cls(guid=self.md.guid, unzipDirectory=self.dir,
                       modelIdentifier=iface.modelIdentifier, instanceName="hardening")
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(
            lambda env, name, status, category, message:
                self.log.append(message.decode("utf-8", "replace")))
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
        self._callbacks = callbacks
        self.fmu.instantiate(callbacks=callbacks)

    def start(self, stop_time=2.0, **values):
        self.fmu.setupExperiment(startTime=0.0, stopTime=stop_time)
        for name, value in values.items():
            self.fmu.setReal([self.vr[name]], [value])
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def blob(self):
        state = self.fmu.getFMUstate()
        raw = self.fmu.serializeFMUstate(state)
        self.fmu.freeFMUstate(state)
        return raw

    def restore(self, raw):
        """fmi2DeSerializeFMUstate + fmi2SetFMUstate; the log of a refusal."""
        self.log.clear()
        state = self.fmu.deSerializeFMUstate(raw)
        self.fmu.setFMUstate(state)
        self.fmu.freeFMUstate(state)

    def real(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def _vector(self, values=None):
        n = self.md.numberOfContinuousStates
        v = np.zeros(n) if values is None else np.array(values, dtype=float)
        return v, v.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), n

    def derivatives(self):
        dx, pointer, n = self._vector()
        self.fmu.getDerivatives(pointer, n)
        return dx

    def states(self):
        x, pointer, n = self._vector()
        self.fmu.getContinuousStates(pointer, n)
        return x

    def set_states(self, x):
        x, pointer, n = self._vector(x)
        self.fmu.setContinuousStates(pointer, n)


def _refusals(fmu_path, kind, prepare, mutations):
    """For each (label, mutate) in mutations: a fresh blob from `prepare`,
    mutated and re-signed, restored: the label, whether it was refused, and the
    log.  Runs in the child."""
    out = []
    inst = Instance(fmu_path, kind)
    prepare(inst)
    raw = inst.blob()
    if prepare is _prepare_cs_ahead:
        assert Blob(raw).cs.ahead == 1, "the embedded solver should be ahead here"
    for label, mutate in mutations:
        blob = Blob(raw)
        mutate(blob)
        try:
            inst.restore(blob.bytes())
            out.append((label, False, list(inst.log)))
        except FMICallException:
            out.append((label, True, list(inst.log)))
            inst.fmu.reset()
            prepare(inst)
    return out


def _prepare_cs_ahead(inst):
    """A Co-Simulation instance whose embedded solver is ahead of its time."""
    inst.start()
    inst.fmu.doStep(0.0, 0.05)
    inst.fmu.doStep(0.05, 0.05)


def _prepare_me(inst):
    inst.start()
    inst.fmu.enterContinuousTimeMode()
    inst.derivatives()


def _set(field, value):
    def mutate(blob):
        if hasattr(blob.cs, field):
            setattr(blob.cs, field, value)
        else:
            setattr(blob, field, value)
    return mutate


def _real(index, value):
    def mutate(blob):
        blob.r[index(blob) if callable(index) else index] = value
    return mutate


NAN = math.nan
CS_FIELD_MUTATIONS = [
    ("cs_rtol NaN", _set("rtol", NAN)), ("cs_rtol 0", _set("rtol", 0.0)),
    ("cs_rtol 2", _set("rtol", 2.0)), ("rtol_set 7", _set("rtol_set", 7)),
    ("cs_atol_scale -1", _set("atol_scale", -1.0)), ("cs_atol_scale inf", _set("atol_scale", math.inf)),
    ("cs_max_step NaN", _set("max_step", NAN)), ("cs_max_step -1", _set("max_step", -1.0)),
    ("cs_initial_step -inf", _set("initial_step", -math.inf)),
    ("cs_solver 0", _set("solver", 0)), ("cs_solver 5", _set("solver", 5)),
    ("cs_max_steps 0", _set("max_steps", 0)),
    ("cs_sensitivity_error_control 2", _set("sensitivity_error_control", 2)),
    ("cs_interpolate -1", _set("interpolate", -1)),
    ("cs_sensitivity_coupling 5", _set("sensitivity_coupling", 5)),
    ("cs_max_total_steps -1", _set("max_total_steps", -1)),
    ("cs_max_wall_time NaN", _set("max_wall_time", NAN)),
    ("wall_used -1", _set("wall_used", -1.0)),
    ("steps -1", _set("steps", -1)), ("rhs_evaluations -5", _set("rhs_evaluations", -5)),
    ("h_next NaN", _set("h_next", NAN)), ("h_next -1", _set("h_next", -1.0)),
    ("err_prev inf", _set("err_prev", math.inf)),
    ("ahead 2", _set("ahead", 2)), ("f_ahead_valid 3", _set("f_ahead_valid", 3)),
    ("ahead with dense_h 0", _set("dense_h", 0.0)),
    ("dense_h NaN", _set("dense_h", NAN)), ("t_ahead NaN", _set("t_ahead", NAN)),
    ("t_ahead behind the time", _set("t_ahead", 0.01)),
    ("stiff_steps -1", _set("stiff_steps", -1)), ("stiff_steps 16", _set("stiff_steps", 16)),
    ("nonstiff_steps 7", _set("nonstiff_steps", 7)),
    ("stability_limited_steps -1", _set("stability_limited_steps", -1)),
    ("stability_limited_steps > steps", lambda b: setattr(b.cs, "stability_limited_steps", b.cs.steps + 1)),
    ("cs_failure -1", _set("failure", -1)), ("cs_failure 7", _set("failure", 7)),
    ("dense output past the stop time",
     lambda b: [setattr(b.cs, "t_ahead", 3.0), setattr(b.cs, "dense_t_old", 3.0 - b.cs.dense_h)]),
]
HEADER_MUTATIONS = [
    ("state 0", _set("state", 0)), ("state EventMode in Co-Simulation", _set("state", 4)),
    ("state StepInProgress", _set("state", 32)), ("state Fatal", _set("state", 1024)),
    ("unknown flag", lambda b: setattr(b, "flags", b.flags | 64)),
    ("tolerance NaN", _set("tolerance", NAN)),
    ("tolerance defined and 0", lambda b: [setattr(b, "flags", b.flags | 1),
                                           setattr(b, "tolerance", 0.0)]),
    ("time NaN", _set("time", NAN)), ("time inf", _set("time", math.inf)),
    ("time past the stop time", _set("time", 5.0)),
    ("start time NaN", _set("start_time", NAN)),
    ("stop before start", _set("stop_time", -1.0)),
    ("outputs valid, derivatives not", lambda b: setattr(b, "flags", (b.flags | 16) & ~8)),
]


def _param_index(md, name):
    return next(v.valueReference for v in md.modelVariables if v.name == name)


@pytest.fixture(scope="module")
def slider(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path


@pytest.fixture(scope="module")
def minimal(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "multibody-minimal-pd", "all").path


def _check_all_refused(results):
    accepted = [label for label, refused, _ in results if not refused]
    assert not accepted, f"forged FMU states accepted: {accepted}"
    for label, _, log in results:
        assert any(m.startswith("fmi2DeSerializeFMUstate: ") and
                   ("not valid" in m or "invalid" in m) for m in log), (label, log)


def test_forged_embedded_solver_fields_are_refused(slider):
    outcome, results = isolated(_refusals, slider, "cs", _prepare_cs_ahead, CS_FIELD_MUTATIONS)
    assert outcome == "ok", results
    _check_all_refused(results)


def test_forged_header_and_reals_are_refused(slider):
    md = fmpy.read_model_description(str(slider))
    n_states = md.numberOfContinuousStates
    n_params = sum(1 for v in md.modelVariables if v.causality == "parameter"
                   and not v.name.startswith("cs_"))
    mb = _param_index(md, "mb")
    reals = [("parameter NaN", _real(0, NAN)),
             ("mass negative after initialization", _real(mb, -1.0)),
             ("state NaN", _real(n_params, NAN)),
             ("state inf", _real(n_params + n_states - 1, math.inf)),
             ("derivative NaN while valid",
              lambda b: [setattr(b, "flags", b.flags | 8), b.r.__setitem__(n_params + n_states, NAN)]),
             ("integrator state NaN while ahead", _real(lambda b: -1, NAN)),
             ("integrator state inf while ahead", _real(lambda b: -3 * n_states, math.inf))]
    outcome, results = isolated(_refusals, slider, "cs", _prepare_cs_ahead,
                                HEADER_MUTATIONS + reals)
    assert outcome == "ok", results
    _check_all_refused(results)


def test_forged_model_exchange_state_is_refused(slider):
    mutations = [("ahead in Model Exchange", lambda b: [setattr(b.cs, "ahead", 1),
                                                        setattr(b.cs, "dense_h", 0.1)]),
                 ("state StepComplete in Model Exchange", _set("state", 16)),
                 ("Co-Simulation flag", lambda b: setattr(b, "flags", b.flags | 32)),
                 ("time far past the stop time", _set("time", 3.0)),
                 ("cs_rtol NaN", _set("rtol", NAN))]
    outcome, results = isolated(_refusals, slider, "me", _prepare_me, mutations)
    assert outcome == "ok", results
    accepted = [label for label, refused, _ in results if not refused]
    assert not accepted, accepted


def _rosenbrock_on_the_minimal_form(fmu_path):
    """cs_solver = 2 forged into a state of the minimal form (no Jacobian):
    refused, and a DoStep afterwards is an error, never a crash."""
    inst = Instance(fmu_path, "cs")
    inst.start()
    inst.fmu.doStep(0.0, 0.1)
    blob = Blob(inst.blob())
    blob.cs.solver = 2
    try:
        inst.restore(blob.bytes())
        refused = False
    except FMICallException:
        refused = True
    return refused, list(inst.log)


def test_forged_rosenbrock_on_the_minimal_form_is_refused(minimal):
    outcome, result = isolated(_rosenbrock_on_the_minimal_form, minimal)
    assert outcome == "ok", (outcome, result)    # before: SIGSEGV in cs_jacobian
    refused, log = result
    assert refused and any("cs_solver = 2" in m and "Jacobian" in m for m in log), log


def _flips(fmu_path, seed, n):
    """Random bit flips in a valid blob, checksum re-signed: refused, or accepted
    with every field still valid and the next step either OK with finite values
    or an error."""
    rng = random.Random(seed)
    inst = Instance(fmu_path, "cs")
    _prepare_cs_ahead(inst)
    raw = bytearray(inst.blob())
    g = 16 + struct.unpack_from("<I", raw, 12)[0]
    counts = {"refused": 0, "accepted": 0, "error after": 0}
    outputs = [v.name for v in inst.md.modelVariables if v.causality == "output"]
    bad = []
    for _ in range(n):
        forged = bytearray(raw)
        for _ in range(rng.choice((1, 1, 2, 4))):
            k = rng.randrange(g, len(raw) - 8)    # past magic, version and GUID
            forged[k] ^= 1 << rng.randrange(8)
        body = bytes(forged[:-8])
        forged[-8:] = struct.pack("<Q", fnv1a(body))
        try:
            inst.restore(bytes(forged))
        except FMICallException:
            counts["refused"] += 1
            inst.fmu.reset()
            _prepare_cs_ahead(inst)
            continue
        counts["accepted"] += 1
        problems = blob_problems(Blob(bytes(forged)), inst.md)
        if problems:
            bad.append(problems)
        try:
            t = Blob(bytes(forged)).time
            inst.fmu.doStep(t, min(0.05, max(0.0, 2.0 - t)))
            values = inst.real(outputs)
            if not all(math.isfinite(v) for v in values):
                bad.append("non-finite output after an accepted forged state")
        except FMICallException:
            counts["error after"] += 1
        inst.fmu.reset()
        _prepare_cs_ahead(inst)
    return counts, bad


def blob_problems(blob, md):
    """The rules a restored state must satisfy (what the FMU can produce itself),
    checked independently of the FMU: a list of violations."""
    cs, out = blob.cs, []
    finite = math.isfinite
    if blob.flags & ~63:
        out.append("unknown flags")
    possible = (1, 2, 16, 256, 512) if blob.flags & 32 else (1, 2, 4, 8, 256, 512)
    if blob.state not in possible:
        out.append(f"state {blob.state}")
    if not (finite(blob.tolerance) and finite(blob.time) and finite(blob.start_time)
            and finite(blob.stop_time)):
        out.append("non-finite header")
    if not (finite(cs.rtol) and 0 < cs.rtol < 1) or not (finite(cs.atol_scale) and cs.atol_scale > 0):
        out.append("tolerances")
    if cs.solver not in (1, 2) or cs.max_steps < 1 or cs.max_total_steps < 0:
        out.append("solver settings")
    for flag in ("rtol_set", "sensitivity_error_control", "interpolate", "sensitivity_coupling",
                 "ahead", "f_ahead_valid"):
        if getattr(cs, flag) not in (0, 1):
            out.append(flag)
    for field in ("max_step", "initial_step", "max_wall_time", "wall_used", "h_next", "err_prev"):
        v = getattr(cs, field)
        if not (finite(v) and v >= 0):
            out.append(field)
    if cs.ahead and not (cs.dense_h > 0 and finite(cs.dense_h)):
        out.append("ahead without dense output")
    n_params = sum(1 for v in md.modelVariables if v.causality == "parameter"
                   and not v.name.startswith("cs_"))
    n_states = md.numberOfContinuousStates
    if not np.all(np.isfinite(blob.r[:n_params + n_states])):
        out.append("non-finite parameter or state")
    return out


@pytest.mark.parametrize("seed", [1, 2])
def test_random_bit_flips_with_a_valid_checksum(slider, seed):
    outcome, result = isolated(_flips, slider, seed, 150)
    assert outcome == "ok", (outcome, result)
    counts, bad = result
    print(counts)
    assert not bad, bad[:5]
    assert counts["refused"] > 0 and counts["accepted"] > 0


def test_a_valid_state_still_restores_bit_for_bit(slider):
    inst = Instance(slider, "cs")
    _prepare_cs_ahead(inst)
    raw = inst.blob()
    inst.fmu.doStep(0.1, 0.05)
    first = inst.real(["theta", "J", "d(J)/d(L)"])
    inst.restore(Blob(raw).bytes())         # re-signed, unchanged
    inst.fmu.doStep(0.1, 0.05)
    assert inst.real(["theta", "J", "d(J)/d(L)"]) == first


# ---- the stop time ------------------------------------------------------------------
def test_a_step_past_the_stop_time_is_an_error(slider):
    inst = Instance(slider, "cs")
    inst.start(stop_time=1.0)
    inst.fmu.doStep(0.0, 0.5)
    inst.fmu.doStep(0.5, 0.5 + 1e-12)       # rounding at the end is not "past"
    with pytest.raises(FMICallException):
        inst.fmu.doStep(1.0, 0.5)
    assert any("past the stop time" in m for m in inst.log), inst.log


def test_set_time_past_the_stop_time_is_an_error_in_model_exchange(slider):
    inst = Instance(slider, "me")
    inst.start(stop_time=2.0)
    inst.fmu.enterContinuousTimeMode()
    inst.fmu.setTime(2.0)
    inst.fmu.setTime(2.0 + 1e-10)
    with pytest.raises(FMICallException):
        inst.fmu.setTime(3.0)
    assert any("past the stop time" in m for m in inst.log), inst.log


def test_a_completed_step_past_the_stop_time_is_an_error(slider):
    inst = Instance(slider, "me")
    inst.start(stop_time=2.0)
    inst.fmu.enterContinuousTimeMode()
    inst.fmu.setTime(2.05)                  # an integrator's trial point: allowed
    inst.derivatives()
    with pytest.raises(FMICallException):
        inst.fmu.completedIntegratorStep()


@pytest.mark.parametrize("interval", [2.0 / 500, 2.0, 2.0 / 7])
def test_fmpy_model_exchange_still_reaches_the_stop_time(slider, interval):
    # fmpy's CVode steps past the stop time and interpolates back
    res = fmpy.simulate_fmu(str(slider), fmi_type="ModelExchange", output_interval=interval,
                            relative_tolerance=1e-6, output=["J"])
    assert res["time"][-1] == pytest.approx(2.0) and np.isfinite(res["J"][-1])


# ---- the wrong setter -------------------------------------------------------------------
def test_set_integer_on_a_real_says_it_is_a_real(slider):
    inst = Instance(slider, "cs")
    with pytest.raises(FMICallException):
        inst.fmu.setInteger([inst.vr["L"]], [1])
    assert any("L (value reference" in m and "is a Real variable" in m for m in inst.log), inst.log


def _state_passed_by_value(fmu_path):
    """fmi2FreeFMUstate and fmi2GetFMUstate given the FMU state itself where
    the standard asks for the address of the variable holding it (fmusim
    0.0.39 calls fmi2FreeFMUstate so): their statuses and the log."""
    inst = Instance(fmu_path, "cs")
    inst.start()
    inst.fmu.doStep(0.0, 0.1)
    raw = {}
    for name in ("fmi2GetFMUstate", "fmi2FreeFMUstate"):     # unchecked, as a C importer
        raw[name] = getattr(inst.fmu.dll, name)
        raw[name].argtypes, raw[name].restype = [ctypes.c_void_p, ctypes.c_void_p], ctypes.c_int
    inst.fmu.setDebugLogging(True, [])     # warnings are logged only when asked for
    state = inst.fmu.getFMUstate()
    inst.log.clear()
    got = raw["fmi2GetFMUstate"](inst.fmu.component, state)
    get_log = list(inst.log)
    inst.log.clear()
    freed = raw["fmi2FreeFMUstate"](inst.fmu.component, state)
    free_log = list(inst.log)
    inst.fmu.reset()                    # the instance goes on
    inst.start()
    inst.fmu.doStep(0.0, 0.1)
    return got, get_log, freed, free_log


def test_a_state_passed_by_value_is_recognised_not_followed(slider):
    outcome, result = isolated(_state_passed_by_value, slider)
    assert outcome == "ok", result
    got, get_log, freed, free_log = result
    assert got == 3 and any("FMUstate is an FMU state, not the address" in m for m in get_log)
    assert freed == 1 and any("freed it" in m for m in free_log), free_log   # fmi2Warning
