"""Strict FMI 2.0 interoperability of the generated FMUs: the fmutool
(fmu-manipulation-toolbox) validator, exact directional derivatives against
finite differences, the exact state Jacobian, independent instances, FMU
state round trips and log categories."""
import ctypes
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE,
                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE)

from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator.loading import load_variants

SLIDER_CRANK = ROOT / "fmus" / "slider_crank.py"
FOUR_BAR = ROOT / "fmus" / "four_bar.py"       # with its non-smooth times' annotation
SHIPPED = ([(DOUBLE_SLIDER, v) for v in load_variants(DOUBLE_SLIDER)]
           + [(SLIDER_CRANK, v) for v in load_variants(SLIDER_CRANK)]
           + [(FOUR_BAR, v) for v in load_variants(FOUR_BAR)])
DD_CASES = [(DOUBLE_SLIDER, "lagrange-pd"), (DOUBLE_SLIDER, "multibody-pd"),
            (SLIDER_CRANK, "pd")]


# ---- fmutool -check ---------------------------------------------------------

def fmutool_check(path):
    """Run `fmutool -input PATH -check`; returns (exit status, output)."""
    pytest.importorskip("fmu_manipulation_toolbox")
    proc = subprocess.run(
        [sys.executable, "-c",
         "import sys; from fmu_manipulation_toolbox.cli.fmutool import fmutool; "
         "sys.argv[0] = 'fmutool'; fmutool()", "-input", str(path), "-check"],
        capture_output=True, text=True)
    return proc.returncode, proc.stdout + proc.stderr


@pytest.mark.parametrize("model_file, variant", SHIPPED,
                         ids=[f"{m.stem}-{v}" for m, v in SHIPPED])
def test_fmutool_check_accepts_every_shipped_variant(build_fmu, model_file, variant):
    status, out = fmutool_check(build_fmu(model_file, variant, "all").path)
    assert status == 0, out
    assert "compliant with FMI-2.0" in out and "No semantic error" in out, out
    assert "ERROR" not in out, out


def test_fmutool_check_detects_a_broken_description(build_fmu, tmp_path):
    """The check is not vacuous: an output missing from <Outputs> fails it."""
    src = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                start = text.index("<Outputs>")
                first = text.index("<Unknown", start)
                text = text[:first] + text[text.index("/>", first) + 2:]
                data = text.encode()
            zout.writestr(item, data)
    status, out = fmutool_check(broken)
    assert status != 0 and "is not listed in <Outputs>" in out, out


# ---- helpers -------------------------------------------------------------------

class Loaded:
    """An extracted FMU, its model description and value references."""

    def __init__(self, path, tmp):
        self.path = str(path)
        self.dir = fmpy.extract(self.path, unzipdir=str(tmp))
        self.md = fmpy.read_model_description(self.dir)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.var = {v.name: v for v in self.md.modelVariables}
        self.states = [d.variable.derivative for d in self.md.derivatives]
        self.state_vrs = [s.valueReference for s in self.states]
        self.der_vrs = [d.variable.valueReference for d in self.md.derivatives]
        state_names = {s.name for s in self.states}
        self.outputs = [o.variable for o in self.md.outputs if o.variable.name not in state_names]
        self.nominal = np.array([float(s.nominal) for s in self.states])

    def instance(self, kind="ModelExchange", name="instance", logging_on=False):
        return Instance(self, kind, name, logging_on)


class Instance:
    """FMU2Model / FMU2Slave with a logger that records (status, category, message)."""

    def __init__(self, loaded, kind, name, logging_on):
        self.messages = []

        def logger(env, instance_name, status, category, message):
            self.messages.append((status, category.decode(), message.decode()))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
        self.callbacks = cb
        cls = FMU2Model if kind == "ModelExchange" else FMU2Slave
        ident = (loaded.md.modelExchange if kind == "ModelExchange"
                 else loaded.md.coSimulation).modelIdentifier
        self.fmu = cls(guid=loaded.md.guid, unzipDirectory=loaded.dir,
                       modelIdentifier=ident, instanceName=name)
        self.fmu.instantiate(callbacks=cb, loggingOn=logging_on)
        self.loaded = loaded
        self.n = len(loaded.states)

    def __getattr__(self, name):
        return getattr(self.fmu, name)

    def start(self, params=None, ints=None, stop_time=None):
        self.fmu.setupExperiment(startTime=0.0, stopTime=stop_time)
        if params:
            self.fmu.setReal([self.loaded.vr[k] for k in params], list(params.values()))
        if ints:
            self.fmu.setInteger([self.loaded.vr[k] for k in ints], list(ints.values()))
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        if isinstance(self.fmu, FMU2Model):
            self.fmu.newDiscreteStates()
            self.fmu.enterContinuousTimeMode()

    def set_states(self, t, x):
        self.fmu.setTime(t)
        self.fmu.setContinuousStates((ctypes.c_double * self.n)(*x), self.n)

    def states(self):
        x = (ctypes.c_double * self.n)()
        self.fmu.getContinuousStates(x, self.n)
        return np.array(x)

    def derivatives(self):
        dx = (ctypes.c_double * self.n)()
        self.fmu.getDerivatives(dx, self.n)
        return np.array(dx)

    def outputs(self):
        return np.array(self.fmu.getReal([o.valueReference for o in self.loaded.outputs]))


@pytest.fixture(scope="module")
def loaded(build_fmu, tmp_path_factory):
    cache = {}

    def get(model_file, variant, sensitivities="all"):
        key = (model_file, variant, sensitivities)
        if key not in cache:
            cache[key] = Loaded(build_fmu(model_file, variant, sensitivities).path,
                                tmp_path_factory.mktemp("x"))
        return cache[key]
    return get


def points_near_trajectory(fmu, rng, count=3):
    """(t, x) at random times of a CVode run, slightly perturbed."""
    res = fmpy.simulate_fmu(fmu.dir, model_description=fmu.md, solver="CVode",
                            output=[s.name for s in fmu.states], output_interval=0.02)
    out = []
    for k in rng.choice(np.arange(5, len(res) - 1), count, replace=False):
        x = np.array([res[s.name][k] for s in fmu.states])
        out.append((float(res["time"][k]), x + 1e-3 * fmu.nominal * rng.standard_normal(len(x))))
    return out


# ---- directional derivatives -----------------------------------------------------

@pytest.mark.parametrize("model_file, variant", DD_CASES,
                         ids=[f"{m.stem}-{v}" for m, v in DD_CASES])
def test_directional_derivative_matches_finite_differences(loaded, model_file, variant):
    """fmi2GetDirectionalDerivative (states as knowns) against Richardson-
    extrapolated central differences of fmi2GetDerivatives / fmi2GetReal,
    for derivative, output and state unknowns (with sensitivity states)."""
    fmu = loaded(model_file, variant)
    assert fmu.md.modelExchange.providesDirectionalDerivative
    assert fmu.md.coSimulation.providesDirectionalDerivative
    rng = np.random.default_rng(7)
    inst = fmu.instance()
    inst.start()
    # norms are not differentiable: their directional derivative is an error
    outs = [o for o in fmu.outputs if not o.name.startswith("constraint_")]
    out_vrs = [o.valueReference for o in outs]
    out_index = [fmu.outputs.index(o) for o in outs]

    def f(t, x):
        inst.set_states(t, x)
        return np.concatenate([inst.derivatives(), inst.outputs()[out_index]])

    for t, x in points_near_trajectory(fmu, rng):
        v = fmu.nominal * rng.standard_normal(len(x))
        inst.set_states(t, x)
        dd = np.array(inst.getDirectionalDerivative(
            fmu.der_vrs + out_vrs + fmu.state_vrs, fmu.state_vrs, list(v)))
        assert np.array_equal(dd[-len(x):], v)          # state unknowns: identity
        dd = dd[:-len(x)]
        eps = 1e-4
        d1 = (f(t, x + eps * v) - f(t, x - eps * v)) / (2 * eps)
        d2 = (f(t, x + eps / 2 * v) - f(t, x - eps / 2 * v)) / eps
        fd = (4 * d2 - d1) / 3
        n = len(x)
        for part, sl in (("derivatives", slice(0, n)), ("outputs", slice(n, None))):
            scale = np.abs(fd[sl]) + 1e-6 * np.max(np.abs(fd[sl]))
            err = np.abs(dd[sl] - fd[sl]) / scale
            worst = int(np.argmax(err))
            assert err[worst] < 1e-5, (part, worst, dd[sl][worst], fd[sl][worst])
    inst.freeInstance()


def test_directional_derivative_errors_name_the_variable(loaded):
    fmu = loaded(DOUBLE_SLIDER, "multibody-pd")
    inst = fmu.instance()
    inst.start()
    with pytest.raises(FMICallException):
        inst.getDirectionalDerivative([fmu.vr["constraint_norm"]], [fmu.state_vrs[0]], [1.0])
    assert any("directional derivative of constraint_norm is not finite" in m
               for s, c, m in inst.messages if s == 3), inst.messages
    inst.freeInstance()
    inst = fmu.instance()
    inst.start()
    with pytest.raises(FMICallException):
        inst.getDirectionalDerivative([fmu.der_vrs[0]], [fmu.vr["L"]], [1.0])
    assert any("known L (value reference" in m and "is not a continuous state" in m
               for s, c, m in inst.messages if s == 3), inst.messages
    inst.freeInstance()


HARNESS = r"""
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "model_interface.h"
static void log_error(void *instance, const char *fmt, ...)
{
    va_list ap; (void)instance;
    va_start(ap, fmt); vfprintf(stderr, fmt, ap); va_end(ap);
}
__attribute__((visibility("default"))) size_t n_states(void) { return model_info.n_states; }
__attribute__((visibility("default"))) size_t n_model_states(void) { return model_info.n_model_states; }
/* J from state_jacobian and, column by column, the same from the directional
 * derivative with unit seeds on the model states. */
__attribute__((visibility("default")))
int jacobians(const double *p, double t, const double *x, double *J, double *D)
{
    size_t n = model_info.n_states, nm = model_info.n_model_states, i, j;
    double *work = calloc(model_info.n_work, sizeof(double));
    int *iwork = calloc(model_info.n_iwork, sizeof(int));
    double *v = calloc(n, sizeof(double)), *dv = calloc(n, sizeof(double));
    ModelContext ctx = {p, work, iwork, NULL, log_error};
    int status = model_info.state_jacobian(&ctx, t, x, J);
    for (j = 0; j < nm && status == MODEL_OK; ++j) {
        for (i = 0; i < n; ++i) v[i] = i == j;
        status = model_info.directional_derivative(&ctx, t, x, v, dv, NULL);
        for (i = 0; i < nm; ++i) D[i * nm + j] = dv[i];
    }
    free(work); free(iwork); free(v); free(dv);
    return status;
}
"""


@pytest.mark.parametrize("model_file, variant", DD_CASES,
                         ids=[f"{m.stem}-{v}" for m, v in DD_CASES])
def test_state_jacobian_is_the_exact_jacobian(build_fmu, loaded, tmp_path, model_file, variant):
    """The generated state_jacobian (used by the Rosenbrock solver) equals the
    directional derivative with unit seeds (itself checked against finite
    differences above), and finite differences of fmi2GetDerivatives."""
    built = build_fmu(model_file, variant, "all")
    fmu = loaded(model_file, variant)
    src = built.path.parent / built.model_identifier / "sources"
    (tmp_path / "harness.c").write_text(HARNESS)
    lib = tmp_path / "harness.so"
    cc = shutil.which("gcc") or shutil.which("cc")
    proc = subprocess.run([cc, "-std=c99", "-O1", "-fPIC", "-shared", f"-I{src}",
                           str(src / "model.c"), str(src / "model_derivatives.c"),
                           str(src / "dense_lu.c"), str(src / "assembly.c"),
                           str(src / "kkt.c"), str(src / "model_meta.c"),
                           str(tmp_path / "harness.c"), "-o", str(lib), "-lm"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    h = ctypes.CDLL(str(lib))
    h.n_states.restype = h.n_model_states.restype = ctypes.c_size_t
    n, nm = h.n_states(), h.n_model_states()
    assert n == len(fmu.states) and 0 < nm and n % nm == 0
    params = [v for v in fmu.md.modelVariables if v.causality == "parameter"
              and v.type == "Real" and not v.name.startswith("cs_")]
    assert [p.valueReference for p in params] == list(range(len(params)))
    p = (ctypes.c_double * len(params))(*[float(v.start) for v in params])
    rng = np.random.default_rng(3)
    inst = fmu.instance()
    inst.start()
    for t, x in points_near_trajectory(fmu, rng, count=2):
        J = (ctypes.c_double * (nm * nm))()
        D = (ctypes.c_double * (nm * nm))()
        assert h.jacobians(p, ctypes.c_double(t), (ctypes.c_double * n)(*x), J, D) == 0
        J, D = np.array(J).reshape(nm, nm), np.array(D).reshape(nm, nm)
        assert np.allclose(J, D, rtol=1e-11, atol=1e-11 * np.max(np.abs(J)))
        # central differences, column j: der(model states) along model state j
        for j in range(nm):
            e = np.zeros(n)
            eps = 1e-6 * fmu.nominal[j]
            e[j] = eps
            inst.set_states(t, x + e)
            plus = inst.derivatives()[:nm]
            inst.set_states(t, x - e)
            minus = inst.derivatives()[:nm]
            fd = (plus - minus) / (2 * eps)
            assert np.allclose(J[:, j], fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(J))), j
    inst.freeInstance()


# ---- instances, FMU state, logging ---------------------------------------------

def run_cs(inst, t0, t1, n, names, h=None):
    """doStep from t0 to t1 in n steps (of h, or (t1 - t0) / n); rows (t,
    values of names)."""
    rows = []
    h = (t1 - t0) / n if h is None else h
    vrs = [inst.loaded.vr[k] for k in names]
    for k in range(n):
        inst.doStep(t0 + k * h, h)
        rows.append([t0 + (k + 1) * h] + inst.getReal(vrs))
    return np.array(rows)


def test_two_instances_are_independent(loaded):
    """Interleaved stepping of two instances of one FMU (different parameters)
    gives bit-identical results to running each alone; ME and CS."""
    fmu = loaded(DOUBLE_SLIDER, "lagrange-pd")
    names = ["theta", "J", "d(J)/d(L)", "u"]
    a, b = fmu.instance("CoSimulation", "a"), fmu.instance("CoSimulation", "b")
    a.start()
    b.start({"L": 1.2, "Kp": 150.0}, {"cs_solver": 2})
    ra, rb = [], []
    for k in range(40):
        ra.append(run_cs(a, k * 0.05, None, 1, names, h=0.05))
        rb.append(run_cs(b, k * 0.05, None, 1, names, h=0.05))
    ra, rb = np.vstack(ra), np.vstack(rb)
    c = fmu.instance("CoSimulation", "c")
    c.start()
    d = fmu.instance("CoSimulation", "d")
    d.start({"L": 1.2, "Kp": 150.0}, {"cs_solver": 2})
    # (the time column is computed differently: compare the values)
    assert np.array_equal(ra[:, 1:], run_cs(c, 0.0, None, 40, names, h=0.05)[:, 1:])
    assert np.array_equal(rb[:, 1:], run_cs(d, 0.0, None, 40, names, h=0.05)[:, 1:])
    assert not np.allclose(ra[:, 1:], rb[:, 1:])
    # Model Exchange: interleaved derivative evaluations at different states
    m1, m2 = fmu.instance(name="m1"), fmu.instance(name="m2")
    m1.start()
    m2.start({"L": 1.2})
    x1, x2 = m1.states(), m2.states()
    d1 = []
    for k in range(20):
        m1.set_states(0.01 * k, x1 + 0.01 * k)
        m2.set_states(0.02 * k, x2 - 0.01 * k)
        d1.append(m1.derivatives())
        m2.derivatives()
    m3 = fmu.instance(name="m3")
    m3.start()
    for k in range(20):
        m3.set_states(0.01 * k, x1 + 0.01 * k)
        assert np.array_equal(m3.derivatives(), d1[k])
    for inst in (a, b, c, d, m1, m2, m3):
        inst.freeInstance()


@pytest.mark.parametrize("solver", [1, 2, 4])
@pytest.mark.parametrize("stop_time", [None, 2.0])
def test_fmu_state_round_trips_reproduce_the_trajectory(loaded, solver, stop_time):
    """Co-Simulation: get/set and serialize/deserialize an FMU state mid-run;
    continuing from it (in the same or a fresh instance) reproduces the rest of
    the trajectory bit for bit, including the solver's step-size history (the
    Adams method, 4: its order, step ratios and divided differences).  With
    a stop time the solver interpolates (cs_interpolate), so the state is taken
    while the integrator is ahead of the communication point."""
    fmu = loaded(DOUBLE_SLIDER, "lagrange-pd")
    names = ["theta", "dtheta", "J", "d(J)/d(Kp)", "d(theta)/d(L)"]
    a = fmu.instance("CoSimulation", "a")
    a.start({"Kp": 120.0}, {"cs_solver": solver}, stop_time)
    run_cs(a, 0.0, 0.8, 8, names)
    state = a.getFMUstate()
    rest = run_cs(a, 0.8, 2.0, 12, names)
    steps = a.getInteger([fmu.vr["cs_steps"], fmu.vr["cs_rhs_evaluations"]])
    a.setFMUstate(state)
    assert np.array_equal(run_cs(a, 0.8, 2.0, 12, names), rest)
    assert a.getInteger([fmu.vr["cs_steps"], fmu.vr["cs_rhs_evaluations"]]) == steps
    blob = a.serializeFMUstate(state)
    a.freeFMUstate(state)
    b = fmu.instance("CoSimulation", "b")
    b.start()                     # other parameters, solver, stop time: all restored
    restored = b.deSerializeFMUstate(blob)
    b.setFMUstate(restored)
    b.freeFMUstate(restored)
    assert b.getReal([fmu.vr["Kp"]]) == [120.0]
    assert b.getInteger([fmu.vr["cs_solver"]]) == [solver]
    assert np.array_equal(run_cs(b, 0.8, 2.0, 12, names), rest)
    # a Co-Simulation state does not fit a Model Exchange instance
    m = fmu.instance()
    m.start()
    with pytest.raises(FMICallException):
        m.setFMUstate(m.deSerializeFMUstate(blob))
    assert "belongs to a Co-Simulation instance" in m.messages[-1][2]
    for inst in (a, b, m):
        inst.freeInstance()


def test_model_exchange_fmu_state_round_trip(loaded):
    """Model Exchange: explicit Euler driven from Python, FMU state saved and
    restored (and serialized) mid-run: identical trajectories."""
    fmu = loaded(DOUBLE_SLIDER, "multibody-pd")

    def euler(inst, t0, n, h=1e-3):
        out = []
        x = inst.states()
        for k in range(n):
            t = t0 + k * h
            inst.set_states(t, x)
            x = x + h * inst.derivatives()
            out.append(x)
        inst.set_states(t0 + n * h, x)
        return np.array(out)

    a = fmu.instance()
    a.start()
    euler(a, 0.0, 50)
    blob = a.serializeFMUstate(a.getFMUstate())
    rest = euler(a, 0.05, 50)
    b = fmu.instance(name="b")
    b.start({"L": 2.0})
    b.setFMUstate(b.deSerializeFMUstate(blob))
    assert np.array_equal(euler(b, 0.05, 50), rest)
    a.freeInstance()
    b.freeInstance()


def get_status(inst):
    """fmi2GetStatus(fmi2DoStepStatus) straight from the library (fmpy raises
    on fmi2Discard)."""
    f = inst.fmu.dll.fmi2GetStatus
    f.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(ctypes.c_int)]
    return f(inst.fmu.component, 0, ctypes.byref(ctypes.c_int()))


def test_logger_honours_categories(loaded):
    fmu = loaded(DOUBLE_SLIDER, "lagrange-pd")
    inst = fmu.instance("CoSimulation", logging_on=False)
    inst.start()
    run_cs(inst, 0.0, 0.1, 2, ["theta"])
    assert inst.getRealStatus(2) == pytest.approx(0.1)   # fmi2LastSuccessfulTime
    assert inst.messages == []                # logging off: nothing but errors
    with pytest.raises(FMICallException):
        inst.setReal([fmu.vr["theta"]], [1.0])
    assert [(s, c) for s, c, m in inst.messages] == [(3, "logStatusError")]
    assert "theta" in inst.messages[0][2] and "not settable" in inst.messages[0][2]
    inst.freeInstance()

    inst = fmu.instance("CoSimulation", logging_on=False)
    inst.setDebugLogging(True, ["logCalls"])
    inst.start()
    run_cs(inst, 0.0, 0.1, 2, ["theta"])
    calls = [m for s, c, m in inst.messages if c == "logCalls"]
    assert {c for s, c, m in inst.messages} == {"logCalls"}
    assert any(m.startswith("fmi2DoStep(currentCommunicationPoint=0") for m in calls), calls
    assert any(m.startswith("fmi2GetReal(") for m in calls)
    # warnings are a category of their own (fmi2GetStatus: discard + warning)
    n = len(inst.messages)
    assert get_status(inst) == 2
    assert inst.messages[n:] == []            # logStatusWarning is off
    inst.setDebugLogging(False, ["logCalls"])
    n = len(inst.messages)
    inst.getReal([fmu.vr["theta"]])
    assert inst.messages[n:] == []
    inst.setDebugLogging(True, ["logStatusWarning"])
    n = len(inst.messages)
    assert get_status(inst) == 2
    assert [(s, c) for s, c, m in inst.messages[n:]] == [(1, "logStatusWarning")]
    inst.freeInstance()
