"""FMI2_FUNCTION_PREFIX: two source FMUs compiled with different prefixes and
linked statically into one executable (no dlopen) work side by side and give
fmpy's numbers, and their objects share no global symbol.

The double slider (Lagrangian form) and the slider crank are unzipped, each
file of their <SourceFiles> is compiled with -DFMI2_FUNCTION_PREFIX=a_ (b_),
and a C program written here instantiates both through the prefixed
functions: Co-Simulation with fmi2DoStep (the embedded Dormand-Prince) and
Model Exchange with a fixed-step forward Euler of its own.  fmpy drives the
FMUs' shared libraries (built by generator/build.py) through the same calls.
Same sources and the same arithmetic (ISO C: no FMA contraction, and the
optimisation levels give bitwise the same results, generator/build.py): the
numbers agree bit for bit (as observed with gcc); the tolerance, 1e-12 of
each signal's size, only leaves room for another compiler's rounding: far
below the solver's own error (rtol 1e-6), so a difference beyond it means
another computation.
"""
import ctypes
import platform
import re
import shutil
import subprocess
import zipfile
from xml.etree import ElementTree

import fmpy
import numpy as np
import pytest
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE,
                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE)

from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator.build import SOURCE_LEVELS, find_c_compiler

SLIDER_CRANK = ROOT / "fmus" / "slider_crank.py"
PREFIXES = {"a_": (DOUBLE_SLIDER, "lagrange-pd"), "b_": (SLIDER_CRANK, "pd")}
STEP, N_CS, N_ME, STOP = 0.01, 30, 20, 0.5
# every defined external symbol starts with the prefix; none is exempt
EXEMPT = set()

pytestmark = pytest.mark.skipif(platform.system() != "Linux" or shutil.which("nm") is None,
                                reason="needs Linux with nm (the static-link recipe is ELF's)")


def _sources(fmu_path, folder):
    """Unzip the FMU's sources/; returns (folder, model description, .c files)."""
    with zipfile.ZipFile(fmu_path) as zf:
        for name in zf.namelist():
            if name.startswith("sources/"):
                zf.extract(name, folder)
        root = ElementTree.fromstring(zf.read("modelDescription.xml"))
    lists = [[f.get("name") for f in kind.iter("File")]
             for kind in (root.find("ModelExchange"), root.find("CoSimulation"))]
    assert lists[0] == lists[1] and lists[0], lists
    md = fmpy.read_model_description(str(fmu_path))
    return folder / "sources", md, lists[0]


def _compile(cc, src, files, prefix, out):
    """Each source to an object with the prefix, the build's flags and levels."""
    out.mkdir()
    jobs = []
    for f in files:
        cmd = [cc, "-std=c99", "-O2", *SOURCE_LEVELS.get(f, []), f"-DFMI2_FUNCTION_PREFIX={prefix}",
               f"-I{src}", "-c", str(src / f), "-o", str(out / (prefix + f[:-2] + ".o"))]
        jobs.append((cmd, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                           text=True)))
    for cmd, proc in jobs:
        _, err = proc.communicate()
        assert proc.returncode == 0, f"{' '.join(cmd)}\n{err[-3000:]}"
    return sorted(out.glob("*.o"))


def _layout(md):
    """Value references printed: the continuous states in order, then the
    outputs; and the number of states."""
    states = [d.variable.derivative for d in md.derivatives]
    outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"
               and v not in states]
    return [v.valueReference for v in states + outputs], len(states)


def _c_array(name, values):
    return f"static const fmi2ValueReference {name}[] = {{{', '.join(map(str, values))}}};"


MAIN = r"""
#include <stdio.h>
#include <stdlib.h>
#include "fmi2FunctionTypes.h"

#define DECLARE(P) \
    fmi2InstantiateTYPE P##fmi2Instantiate; fmi2FreeInstanceTYPE P##fmi2FreeInstance; \
    fmi2SetupExperimentTYPE P##fmi2SetupExperiment; \
    fmi2EnterInitializationModeTYPE P##fmi2EnterInitializationMode; \
    fmi2ExitInitializationModeTYPE P##fmi2ExitInitializationMode; \
    fmi2TerminateTYPE P##fmi2Terminate; fmi2GetRealTYPE P##fmi2GetReal; \
    fmi2DoStepTYPE P##fmi2DoStep; fmi2SetTimeTYPE P##fmi2SetTime; \
    fmi2EnterContinuousTimeModeTYPE P##fmi2EnterContinuousTimeMode; \
    fmi2GetContinuousStatesTYPE P##fmi2GetContinuousStates; \
    fmi2SetContinuousStatesTYPE P##fmi2SetContinuousStates; \
    fmi2GetDerivativesTYPE P##fmi2GetDerivatives; \
    fmi2CompletedIntegratorStepTYPE P##fmi2CompletedIntegratorStep;
DECLARE(a_)
DECLARE(b_)

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env; (void)category;
    fprintf(stderr, "[%s %d] %s\n", name, (int)status, message);
}

#define CHECK(call) do { if ((call) > fmi2Warning) { \
    fprintf(stderr, "failed: %s\n", #call); exit(1); } } while (0)

@TABLES@

/* Co-Simulation: N_CS steps of STEP, the values after each; then Model
 * Exchange: N_ME forward Euler steps, the values after each. */
#define RUN(P, GUID, VR, NVR, NX) do { \
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL}; \
    fmi2Real v[NVR], x[NX], dx[NX]; \
    fmi2Boolean event, terminate; \
    int k, i; \
    fmi2Component c = P##fmi2Instantiate(#P "cs", fmi2CoSimulation, GUID, "", &cb, \
                                          fmi2False, fmi2False); \
    if (c == NULL) { fprintf(stderr, "instantiation failed\n"); exit(1); } \
    CHECK(P##fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2True, STOP)); \
    CHECK(P##fmi2EnterInitializationMode(c)); \
    CHECK(P##fmi2ExitInitializationMode(c)); \
    for (k = 0; k < N_CS; ++k) { \
        CHECK(P##fmi2DoStep(c, k * STEP, STEP, fmi2True)); \
        CHECK(P##fmi2GetReal(c, VR, NVR, v)); \
        printf(#P " cs"); \
        for (i = 0; i < NVR; ++i) printf(" %.17g", v[i]); \
        printf("\n"); \
    } \
    CHECK(P##fmi2Terminate(c)); \
    P##fmi2FreeInstance(c); \
    c = P##fmi2Instantiate(#P "me", fmi2ModelExchange, GUID, "", &cb, fmi2False, fmi2False); \
    if (c == NULL) { fprintf(stderr, "instantiation failed\n"); exit(1); } \
    CHECK(P##fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2True, STOP)); \
    CHECK(P##fmi2EnterInitializationMode(c)); \
    CHECK(P##fmi2ExitInitializationMode(c)); \
    CHECK(P##fmi2EnterContinuousTimeMode(c)); \
    CHECK(P##fmi2GetContinuousStates(c, x, NX)); \
    for (k = 0; k < N_ME; ++k) { \
        CHECK(P##fmi2GetDerivatives(c, dx, NX)); \
        for (i = 0; i < NX; ++i) x[i] = x[i] + STEP * dx[i]; \
        CHECK(P##fmi2SetTime(c, (k + 1) * STEP)); \
        CHECK(P##fmi2SetContinuousStates(c, x, NX)); \
        CHECK(P##fmi2CompletedIntegratorStep(c, fmi2True, &event, &terminate)); \
        CHECK(P##fmi2GetReal(c, VR, NVR, v)); \
        printf(#P " me"); \
        for (i = 0; i < NVR; ++i) printf(" %.17g", v[i]); \
        printf("\n"); \
    } \
    CHECK(P##fmi2Terminate(c)); \
    P##fmi2FreeInstance(c); \
} while (0)

int main(void)
{
    RUN(a_, A_GUID, a_vr, A_NVR, A_NX);
    RUN(b_, B_GUID, b_vr, B_NVR, B_NX);
    return 0;
}
"""


@pytest.fixture(scope="module")
def linked(build_fmu, tmp_path_factory):
    """The executable's output per prefix and interface, the FMUs, and the
    objects per prefix."""
    cc = find_c_compiler()
    root = tmp_path_factory.mktemp("prefix")
    fmus, objects, tables = {}, {}, []
    for prefix, (model_file, variant) in PREFIXES.items():
        path = build_fmu(model_file, variant, "all").path
        src, md, files = _sources(path, root / prefix)
        vrs, nx = _layout(md)
        fmus[prefix] = (path, md, vrs, nx)
        objects[prefix] = _compile(cc, src, files, prefix, root / (prefix + "objects"))
        P = prefix[0].upper()
        tables += [f'#define {P}_GUID "{md.guid}"', f"#define {P}_NVR {len(vrs)}",
                   f"#define {P}_NX {nx}", _c_array(f"{prefix}vr", vrs)]
    tables += [f"#define STEP {STEP!r}", f"#define STOP {STOP!r}", f"#define N_CS {N_CS}",
               f"#define N_ME {N_ME}"]
    main = root / "main.c"
    main.write_text(MAIN.replace("@TABLES@", "\n".join(tables)))
    exe = root / "two_fmus"
    # the FMI headers of either FMU (the same copy of fmpy's)
    cmd = [cc, "-std=c99", "-O2", f"-I{root / 'a_' / 'sources'}", str(main),
           *map(str, objects["a_"] + objects["b_"]), "-lm", "-o", str(exe)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, f"linking both FMUs into one program failed:\n{proc.stderr[-3000:]}"
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    printed = {}
    for line in run.stdout.splitlines():
        prefix, kind, *values = line.split()
        printed.setdefault((prefix, kind), []).append([float(v) for v in values])
    return {k: np.array(v) for k, v in printed.items()}, fmus, objects


def _callbacks(messages):
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(
        lambda env, name, status, category, message: messages.append(message.decode()))
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
    return callbacks


def _fmpy_run(path, md, vrs, nx, unzipped):
    """The C program's calls, through fmpy on the FMU's own shared library."""
    messages = []
    callbacks = _callbacks(messages)
    ident = md.coSimulation.modelIdentifier
    cs = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=ident,
                   instanceName="cs")
    cs.instantiate(callbacks=callbacks)
    cs.setupExperiment(tolerance=None, startTime=0.0, stopTime=STOP)
    cs.enterInitializationMode()
    cs.exitInitializationMode()
    cs_values = []
    for k in range(N_CS):
        cs.doStep(currentCommunicationPoint=k * STEP, communicationStepSize=STEP)
        cs_values.append(cs.getReal(vrs))
    cs.terminate()
    cs.freeInstance()
    me = FMU2Model(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=ident,
                   instanceName="me")
    me.instantiate(callbacks=callbacks)
    me.setupExperiment(tolerance=None, startTime=0.0, stopTime=STOP)
    me.enterInitializationMode()
    me.exitInitializationMode()
    me.enterContinuousTimeMode()
    x = np.zeros(nx)
    dx = np.zeros(nx)

    def pointer(a):
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
    me.getContinuousStates(pointer(x), nx)
    me_values = []
    for k in range(N_ME):
        me.getDerivatives(pointer(dx), nx)
        x = x + STEP * dx
        me.setTime((k + 1) * STEP)
        me.setContinuousStates(pointer(x), nx)
        me.completedIntegratorStep()
        me_values.append(me.getReal(vrs))
    me.terminate()
    me.freeInstance()
    return {"cs": np.array(cs_values), "me": np.array(me_values)}


@pytest.mark.parametrize("prefix", sorted(PREFIXES))
def test_two_prefixed_fmus_in_one_program_give_fmpys_numbers(linked, prefix, tmp_path):
    printed, fmus, _ = linked
    path, md, vrs, nx = fmus[prefix]
    unzipped = fmpy.extract(str(path), str(tmp_path / "fmu"))
    reference = _fmpy_run(path, md, vrs, nx, unzipped)
    for kind, want in reference.items():
        got = printed[prefix, kind]
        assert got.shape == want.shape == (N_CS if kind == "cs" else N_ME, len(vrs))
        # the values move: a program that printed its start values would fail
        assert np.ptp(want[:, :nx], axis=0).max() > 1e-3
        scale = np.maximum(np.abs(want).max(axis=0), 1e-300)
        worst = (np.abs(got - want) / scale).max()
        assert worst <= 1e-12, f"{prefix} {kind}: the linked program differs from fmpy by {worst:.3g}"


def _defined_globals(obj):
    """The external symbols an object defines (nm: not U, not local)."""
    out = subprocess.run(["nm", "-g", "--defined-only", "-P", str(obj)], capture_output=True,
                         text=True, check=True).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


@pytest.mark.parametrize("prefix", sorted(PREFIXES))
def test_every_global_symbol_has_the_prefix(linked, prefix):
    _, _, objects = linked
    unprefixed = {}
    n = 0
    for obj in objects[prefix]:
        for symbol in _defined_globals(obj):
            n += 1
            if not symbol.startswith(prefix) and symbol not in EXEMPT:
                unprefixed.setdefault(obj.name, []).append(symbol)
    assert not unprefixed, (
        f"global symbols without the prefix {prefix} (make them static, or name them in "
        f"generator/runtime/fmi2_prefix.h): {unprefixed}")
    # the FMI functions are among them, prefixed: the 44 of FMI 2.0 (ME and CS)
    fmi = {s for obj in objects[prefix] for s in _defined_globals(obj)
           if re.fullmatch(rf"{prefix}fmi2[A-Z]\w+", s)}
    assert len(fmi) == 44, sorted(fmi)
    assert n > len(fmi)
