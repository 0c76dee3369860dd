"""Fuzz campaign: the FMUs and the tools against random, extreme and broken
input, as an attacker or a careless user would use them.

  parameters  random (in the design box), extreme (0, +-1e-300 .. +-1e300) and
              non-finite parameter sets, and tolerances that are not relative
              tolerances, on every simulation path (me, cs-dopri, cs-rosenbrock,
              cs-dop853, cs-adams, auto); each run in a worker process with a
              time limit, under the runner's budget (max_wall_time)
  calls       random FMI call sequences through fmpy's low-level API: legal and
              illegal orders, unknown value references, the wrong setter, NaN and
              infinite arguments, steps past the stop time, FMU states
  states      serialized FMU states (Co-Simulation: of Dormand-Prince,
              DOP853 or Adams) truncated, bit-flipped (with the checksum as
              it was, or recomputed so that only the FMU's own checks stand),
              fields overwritten with NaN, or taken from another FMU
  files       corrupted .fmu files through `codesign simulate`: empty,
              truncated, bytes flipped, entries missing, modelDescription.xml
              truncated or its attributes changed, the binary truncated (the
              binary's content itself is trusted code: not mutated)

Every run is classified:
  ok               finished, all results finite
  clear error      refused with a message saying why (an FMI error status and a
                   log message, a SimulationError or ValueError with its text, one
                   "codesign: error:" line and exit code 2)
  unclear error    refused without saying why (an FMI error without a log message,
                   a CLI error that is not one line)
  silent nonfinite finished as if fine, but some result is NaN or infinite
  crash            the process died (a signal), or an unexpected exception or a
                   traceback escaped
  hang             no answer within the time limit
The last four are failures; tests/studies/test_fuzz.py runs a small setting in the
suite and fails on any of them.

    python benchmarks/fuzz.py [--quick] [--output-dir DIR] [--seed N] [--budget S]
                              [--results-file benchmarks/results/fuzz.md]

writes DIR/results.json (every run) and, with --results-file, a Markdown
record of the campaign (command, date, machine, versions, counts).
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import io
import json
import math
import multiprocessing as mp
import os
import platform
import random
import re
import struct
import sys
import time
import traceback
import zipfile
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import IsolatedSimulator, cached_fmu, write_json  # noqa: E402

OUTCOMES = ("ok", "clear error", "unclear error", "silent nonfinite", "crash", "hang")
FAILURES = ("unclear error", "silent nonfinite", "crash", "hang")
PATHS = ("me", "cs-dopri", "cs-rosenbrock", "cs-dop853", "cs-adams", "auto")
# the FMUs of the campaign: (model file, variant, sensitivities)
MODELS = {
    "double_slider_lagrange_pd": ("fmus/double_slider.py", "lagrange-pd", "all"),
    "double_slider_multibody_pd": ("fmus/double_slider.py", "multibody-pd", "all"),
    "double_slider_multibody_minimal_pd": ("fmus/double_slider.py", "multibody-minimal-pd", "all"),
    "slider_crank_pd": ("fmus/slider_crank.py", "pd", "all"),
    "loader_minimal": ("fmus/loader.py", "minimal", "all"),
}
EXTREMES = (0.0, -0.0, 1e-300, -1e-300, 1e-12, -1e-12, 1e12, -1e12, 1e300, -1e300)
NONFINITE = (math.nan, math.inf, -math.inf)


def record(campaign, fmu, case, outcome, detail=""):
    assert outcome in OUTCOMES, outcome
    return {"campaign": campaign, "fmu": fmu, "case": case, "outcome": outcome,
            "detail": str(detail)[:300]}


def _md(path):
    import fmpy
    return fmpy.read_model_description(str(path))


def _parameters(md):
    return [v for v in md.modelVariables
            if v.causality == "parameter" and not v.name.startswith("cs_")]


# ---- parameters ----------------------------------------------------------------------
def parameter_cases(md, rng, n):
    """n (label, parameters, run options) for one FMU."""
    params = _parameters(md)
    design = [v for v in params if v.min is not None and v.max is not None]
    cases = []
    for k in range(n):
        kind = ("box", "extreme", "nonfinite", "mixed", "tolerance")[k % 5]
        values, options = {}, {"path": PATHS[k % len(PATHS)]}
        if kind == "box":
            values = {v.name: rng.uniform(float(v.min), float(v.max)) for v in design}
        elif kind == "extreme":
            v = rng.choice(params)
            values = {v.name: rng.choice(EXTREMES)}
        elif kind == "nonfinite":
            v = rng.choice(params)
            values = {v.name: rng.choice(NONFINITE)}
        elif kind == "mixed":
            for v in rng.sample(params, min(len(params), rng.randint(2, 4))):
                values[v.name] = rng.choice(EXTREMES + (float(v.start or 1.0) * 10 ** rng.uniform(-3, 3),))
        else:
            options["relative_tolerance"] = rng.choice(
                (1e-14, 1e-3, 0.5, 0.99, 1.0, 1e3, 0.0, -1e-6, math.nan, math.inf))
        cases.append((f"{kind} {options['path']}", values, options))
    return cases


def parameter_campaign(fmus, rng, n_per_fmu, budget_s=2.0, timeout_s=30.0, log=None):
    out = []
    for name, path in fmus.items():
        md = _md(path)
        outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        with IsolatedSimulator(path, outputs, timeout_s=timeout_s) as sim:
            for label, values, options in parameter_cases(md, rng, n_per_fmu):
                outcome, detail = sim.run(values, max_wall_time=budget_s, **options)
                out.append(record("parameters", name, label, _classify_run(outcome, detail),
                                  _short(values, options, detail)))
        if log:
            log(f"  parameters: {name} done")
    return out


def _classify_run(outcome, detail):
    if outcome == "ok":
        return "ok" if detail["finite"] else "silent nonfinite"
    if outcome == "simulation_error":
        return "clear error" if detail and "failed" in detail else "unclear error"
    if outcome == "exception":     # input validation of the runner is a clear refusal
        first = detail.splitlines()[0] if detail else ""
        return "clear error" if re.match(r"(ValueError|KeyError): \S", first) else "crash"
    return {"crashed": "crash", "timeout": "hang"}[outcome]


def _short(values, options, detail):
    shown = ", ".join(f"{k}={v:g}" for k, v in list(values.items())[:4])
    extra = ", ".join(f"{k}={v}" for k, v in options.items() if k != "path")
    what = detail if isinstance(detail, str) else ""
    return f"{shown}{'; ' + extra if extra else ''}{': ' + what.splitlines()[0] if what else ''}"


# ---- forked children -----------------------------------------------------------------
def _child_loop(conn, fn, cases):
    """Run fn(case) for each case, sending each result; the parent sees where a
    crash happened by what did not arrive."""
    for case in cases:
        try:
            result = fn(case)
        except Exception:
            result = ("crash", "unexpected exception: " + traceback.format_exc(limit=3))
        conn.send(result)
    conn.close()


def run_in_children(fn, cases, timeout_s=30.0):
    """fn(case) -> (outcome, detail) for every case, in forked children: a child
    that dies takes only the case it was running (a crash), one that does not
    answer in timeout_s is killed (a hang); the rest run in a new child."""
    ctx = mp.get_context("fork")
    results, start = [], 0
    while start < len(cases):
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_child_loop, args=(child, fn, cases[start:]), daemon=True)
        proc.start()
        child.close()
        while start < len(cases):
            if not parent.poll(timeout_s):
                proc.kill()
                results.append(("hang", f"no answer within {timeout_s} s"))
                start += 1
                break
            try:
                results.append(parent.recv())
                start += 1
            except EOFError:
                proc.join(5)
                results.append(("crash", f"the process died (exit code {proc.exitcode})"))
                start += 1
                break
        proc.join(5)
        if proc.is_alive():
            proc.kill()
            proc.join()
        parent.close()
    return results


# ---- FMI call sequences ------------------------------------------------------------
class _Fmu:
    """An fmpy low-level instance with its log."""

    def __init__(self, path, kind):
        import fmpy
        from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE,
                               fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)
        self.md = _md(path)
        self.dir = _extracted(path)
        self.log = []
        cls, iface = (FMU2Slave, self.md.coSimulation) if kind == "cs" else (
            FMU2Model, self.md.modelExchange)
        self.fmu = cls(guid=self.md.guid, unzipDirectory=self.dir,
                       modelIdentifier=iface.modelIdentifier, instanceName="fuzz")
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(
            lambda env, name, status, category, message:
                self.log.append(message.decode("utf-8", "replace")))
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
        self._cb = cb
        self.fmu.instantiate(callbacks=cb)
        self.kind = kind
        self.nx = self.md.numberOfContinuousStates
        self.vrs = {v.name: v.valueReference for v in self.md.modelVariables}
        self.params = [v.valueReference for v in _parameters(self.md)]
        self.states = [d.variable.valueReference for d in self.md.derivatives]
        self.derivatives = [v.valueReference for v in self.md.modelVariables
                            if v.name.startswith("der(")]
        self.n_vr = max(self.vrs.values()) + 1

    def vector(self, values):
        a = np.ascontiguousarray(values, dtype=float)
        return a, a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


_EXTRACTED = {}


def _extracted(path):
    import fmpy
    if str(path) not in _EXTRACTED:
        _EXTRACTED[str(path)] = fmpy.extract(str(path))
    return _EXTRACTED[str(path)]


def _value(rng, bad):
    if bad:
        return rng.choice((1e300, -1e300, -1.0, 0.0) + NONFINITE)
    return rng.choice((0.5, 1.0, 2.0, 0.1))


def _vr(f, rng, bad, reals_only=False):
    if not bad:
        return rng.choice(f.params if reals_only else list(f.vrs.values()))
    return rng.choice((rng.randrange(f.n_vr + 50), f.n_vr, 2 ** 32 - 1,
                       rng.choice(list(f.vrs.values()))))


def _call_menu(f, rng, clock, p_bad=0.3):
    """One random call: (name, function).  Each call gets good arguments (valid
    value references, finite values, the FMU's own time) or, with probability
    p_bad, bad ones."""
    fmu = f.fmu
    t = clock[0]
    bad = rng.random() < p_bad

    def setup():
        if bad:
            fmu.setupExperiment(tolerance=rng.choice((0.0, -1.0, math.nan, 2.0)),
                                startTime=rng.choice((0.0, math.nan, 1.0)),
                                stopTime=rng.choice((-1.0, math.inf, 1.0)))
        else:
            fmu.setupExperiment(tolerance=rng.choice((None, 1e-6)), startTime=0.0,
                                stopTime=rng.choice((None, 2.0)))

    def do_step():
        if bad:
            h, start = rng.choice((-0.1, 5.0, math.nan, 0.01)), rng.choice((t + 0.5, math.nan, t))
        else:
            h, start = rng.choice((0.01, 0.1, 0.0, 0.05)), t
        fmu.doStep(start, h)
        clock[0] = start + h

    def set_time():
        v = rng.choice((3.0, -1.0, math.nan, 1e300)) if bad else t + rng.choice((0.0, 0.01, 0.1))
        fmu.setTime(v)
        clock[0] = v

    def set_states():
        a, p = f.vector(np.zeros(f.nx))
        fmu.getContinuousStates(p, f.nx)
        x = a * (1 + 1e-3 * np.array([rng.gauss(0, 1) for _ in range(f.nx)]))
        if bad:
            x[rng.randrange(f.nx)] = _value(rng, True)
        a, p = f.vector(x)
        fmu.setContinuousStates(p, f.nx)

    def get(kind):
        def call():
            a, p = f.vector(np.zeros(f.nx))
            getattr(fmu, kind)(p, f.nx)
            return a
        return call

    def get_real():
        return fmu.getReal([_vr(f, rng, bad) for _ in range(rng.randint(1, 4))])

    def set_real():
        fmu.setReal([_vr(f, rng, bad, reals_only=True) for _ in range(2)],
                    [_value(rng, bad), _value(rng, bad)])

    def set_integer():
        vr = f.vrs["cs_max_steps"] if not bad and "cs_max_steps" in f.vrs else _vr(f, rng, True)
        fmu.setInteger([vr], [rng.choice((0, 3, -1, 2 ** 31 - 1)) if bad else 1000])

    def get_integer():
        fmu.getInteger([f.vrs.get("cs_steps", 0) if not bad else _vr(f, rng, True)])

    def set_boolean():
        vr = f.vrs.get("cs_interpolate", 0) if not bad else _vr(f, rng, True)
        fmu.setBoolean([vr], [rng.choice((True, False))])

    def state_roundtrip():
        s = fmu.getFMUstate()
        raw = fmu.serializeFMUstate(s)
        s2 = fmu.deSerializeFMUstate(raw)
        fmu.setFMUstate(s2)
        fmu.freeFMUstate(s2)
        fmu.freeFMUstate(s)

    def directional():
        known = _vr(f, rng, True) if bad else f.states[rng.randrange(f.nx)]
        unknown = _vr(f, rng, True) if bad else f.derivatives[rng.randrange(f.nx)]
        return fmu.getDirectionalDerivative([unknown], [known], [_value(rng, bad)])

    common = [("fmi2SetupExperiment", setup),
              ("fmi2EnterInitializationMode", fmu.enterInitializationMode),
              ("fmi2ExitInitializationMode", fmu.exitInitializationMode),
              ("fmi2GetReal", get_real), ("fmi2GetReal", get_real), ("fmi2SetReal", set_real),
              ("fmi2SetInteger", set_integer), ("fmi2GetInteger", get_integer),
              ("fmi2SetBoolean", set_boolean), ("fmi2Terminate", fmu.terminate),
              ("fmi2Reset", fmu.reset), ("FMU state", state_roundtrip),
              ("fmi2GetDirectionalDerivative", directional)]
    if p_bad == 0.0:     # a legal run: only the calls allowed while it is running
        reads = [("fmi2GetReal", get_real), ("FMU state", state_roundtrip)]
        if f.kind == "cs":
            return rng.choice(reads + [("fmi2GetInteger", get_integer)] +
                              [("fmi2DoStep", do_step)] * 4)
        return rng.choice(reads + [("fmi2SetTime", set_time), ("fmi2SetContinuousStates", set_states),
                                   ("fmi2GetContinuousStates", get("getContinuousStates")),
                                   ("fmi2CompletedIntegratorStep", fmu.completedIntegratorStep)] +
                          [("fmi2GetDerivatives", get("getDerivatives"))] * 3)
    if f.kind == "cs":
        menu = common + [("fmi2DoStep", do_step)] * 6
    else:
        menu = common + [("fmi2EnterEventMode", fmu.enterEventMode),
                         ("fmi2NewDiscreteStates", fmu.newDiscreteStates),
                         ("fmi2EnterContinuousTimeMode", fmu.enterContinuousTimeMode),
                         ("fmi2CompletedIntegratorStep", fmu.completedIntegratorStep),
                         ("fmi2SetTime", set_time), ("fmi2SetTime", set_time),
                         ("fmi2SetContinuousStates", set_states),
                         ("fmi2GetContinuousStates", get("getContinuousStates")),
                         ("fmi2GetNominalsOfContinuousStates",
                          get("getNominalsOfContinuousStates"))] + \
            [("fmi2GetDerivatives", get("getDerivatives"))] * 3
    return rng.choice(menu)


def _legal_start(f, solver=None):
    f.fmu.setupExperiment(startTime=0.0, stopTime=2.0)
    if solver is not None:         # an embedded solver (cs_solver) of a Co-Simulation instance
        f.fmu.setInteger([next(v.valueReference for v in f.md.modelVariables
                               if v.name == "cs_solver")], [solver])
    f.fmu.enterInitializationMode()
    f.fmu.exitInitializationMode()
    if f.kind == "me":
        f.fmu.enterContinuousTimeMode()


def call_sequence(case):
    """A random call sequence on a fresh instance: (outcome, detail)."""
    from fmpy.fmi1 import FMICallException
    path, kind, seed, length = case
    rng = random.Random(seed)
    f = _Fmu(path, kind)
    clock = [0.0]
    # a third legal runs, the others with bad arguments or in illegal states
    p_bad = rng.choice((0.0, 0.1, 0.3))
    if p_bad == 0.0 or rng.random() < 0.6:     # most start from a running instance
        _legal_start(f)
    errors, unexplained, nonfinite = 0, [], []
    in_error = False      # after an error the FMU's values are for debugging only (FMI 2.0)
    try:
        for _ in range(length):
            name, call = _call_menu(f, rng, clock, p_bad)
            f.log.clear()
            try:
                values = call()
            except FMICallException:
                errors += 1
                in_error = True
                if not any(m.strip() for m in f.log):
                    unexplained.append(name)
                continue
            except (TypeError, ValueError, OverflowError, ctypes.ArgumentError):
                continue          # fmpy refused the arguments before calling the FMU
            if name == "fmi2Reset":
                in_error = False
            if values is not None and not in_error and \
                    not np.all(np.isfinite(np.asarray(values, dtype=float))):
                nonfinite.append(name)
    finally:
        f.fmu.freeInstance()
    if unexplained:
        return "unclear error", f"an error without a log message from {unexplained[0]}"
    if nonfinite:
        return "silent nonfinite", f"{nonfinite[0]} returned OK with non-finite values"
    return ("clear error" if errors else "ok"), f"{errors} errors in {length} calls"


def calls_campaign(fmus, rng, n_per_fmu, length=25, timeout_s=30.0, log=None):
    cases = [(path, kind, rng.randrange(2 ** 31), length)
             for name, path in fmus.items() for kind in ("me", "cs")
             for _ in range(n_per_fmu // 2)]
    labels = [name for name in fmus for _ in ("me", "cs") for _ in range(n_per_fmu // 2)]
    kinds = [kind for _ in fmus for kind in ("me", "cs") for _ in range(n_per_fmu // 2)]
    out = []
    for name, kind, case, (outcome, detail) in zip(labels, kinds, cases,
                                                   run_in_children(call_sequence, cases, timeout_s)):
        out.append(record("calls", name, f"{kind} seed {case[2]}", outcome, detail))
    if log:
        log(f"  calls: {len(out)} sequences done")
    return out


# ---- serialized FMU states ------------------------------------------------------------
def fnv1a(data):
    h = 14695981039346656037
    for b in data:
        h = ((h ^ b) * 1099511628211) & 0xFFFFFFFFFFFFFFFF
    return h


def _resign(blob):
    blob = bytearray(blob)
    blob[-8:] = struct.pack("<Q", fnv1a(bytes(blob[:-8])))
    return bytes(blob)


def state_case(case):
    """A mutated serialized state restored: refused with a message, or accepted
    with finite results (or an error) on the next step."""
    from fmpy.fmi1 import FMICallException
    path, kind, seed, mutation, foreign = case
    rng = random.Random(seed)
    f = _Fmu(path, kind)
    try:
        # Co-Simulation: the state of one of the explicit methods (their
        # histories differ: Dormand-Prince, DOP853, Adams)
        _legal_start(f, rng.choice((1, 3, 4)) if kind == "cs" else None)
        steps = rng.randint(0, 4) if kind == "cs" else 0
        for k in range(steps):
            f.fmu.doStep(0.05 * k, 0.05)
        clock = 0.05 * steps
        s = f.fmu.getFMUstate()
        raw = bytearray(f.fmu.serializeFMUstate(s))
        f.fmu.freeFMUstate(s)
        guid_end = 16 + struct.unpack_from("<I", raw, 12)[0]
        if mutation == "truncate":
            raw = raw[:rng.randrange(len(raw))]
        elif mutation in ("flip", "flip+resign"):
            for _ in range(rng.choice((1, 1, 2, 8))):
                k = rng.randrange(guid_end if mutation == "flip+resign" else 0, len(raw) - 8)
                raw[k] ^= 1 << rng.randrange(8)
            if mutation == "flip+resign":
                raw = bytearray(_resign(raw))
        elif mutation == "nan+resign":
            k = rng.randrange(guid_end, len(raw) - 16)
            raw[k:k + 8] = struct.pack("<d", rng.choice(NONFINITE))
            raw = bytearray(_resign(raw))
        elif mutation == "foreign":
            raw = bytearray(foreign)
        f.log.clear()
        try:
            state = f.fmu.deSerializeFMUstate(bytes(raw))
            f.fmu.setFMUstate(state)
            f.fmu.freeFMUstate(state)
        except FMICallException:
            return ("clear error" if f.log else "unclear error"), (f.log or ["no message"])[0]
        # accepted: the next computation is finite or an error with a message
        f.log.clear()
        try:
            if kind == "cs":
                f.fmu.doStep(clock, 0.05)
                values = f.fmu.getReal(list(range(len(_parameters(f.md)),
                                                  len(_parameters(f.md)) + f.nx)))
            else:
                a, p = f.vector(np.zeros(f.nx))
                f.fmu.getDerivatives(p, f.nx)
                values = a
        except FMICallException:
            return ("clear error" if f.log else "unclear error"), (f.log or ["no message"])[0]
        if not np.all(np.isfinite(values)):
            return "silent nonfinite", "a restored forged state gave non-finite values"
        return "ok", "accepted, next step finite"
    finally:
        f.fmu.freeInstance()


def states_campaign(fmus, rng, n_per_fmu, timeout_s=30.0, log=None):
    names = list(fmus)
    foreign = {}
    for i, name in enumerate(names):      # a state of the next FMU in the list
        other = fmus[names[(i + 1) % len(names)]]
        for kind in ("me", "cs"):
            f = _Fmu(other, kind)
            _legal_start(f)
            s = f.fmu.getFMUstate()
            foreign[(name, kind)] = f.fmu.serializeFMUstate(s)
            f.fmu.freeFMUstate(s)
            f.fmu.freeInstance()
    mutations = ("truncate", "flip", "flip+resign", "flip+resign", "nan+resign", "foreign")
    cases, labels = [], []
    for name, path in fmus.items():
        for k in range(n_per_fmu):
            kind, mutation = ("me", "cs")[k % 2], mutations[(k // 2) % len(mutations)]
            cases.append((path, kind, rng.randrange(2 ** 31), mutation, foreign[(name, kind)]))
            labels.append((name, f"{kind} {mutation}"))
    out = [record("states", name, label, outcome, detail) for (name, label), (outcome, detail)
           in zip(labels, run_in_children(state_case, cases, timeout_s))]
    if log:
        log(f"  states: {len(out)} blobs done")
    return out


# ---- corrupted FMU files through the command line -------------------------------------
def corrupt(good, target, how, rng):
    """Write a corrupted copy of the FMU `good` to `target`."""
    data = Path(good).read_bytes()
    if how == "empty":
        target.write_bytes(b"")
    elif how == "truncated":
        target.write_bytes(data[:rng.randrange(1, len(data))])
    elif how == "bytes flipped":
        data = bytearray(data)
        for _ in range(rng.randint(1, 20)):
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        target.write_bytes(bytes(data))
    else:
        with zipfile.ZipFile(good) as zf:
            entries = {n: zf.read(n) for n in zf.namelist()}
        xml = entries["modelDescription.xml"]
        binaries = [n for n in entries if n.startswith("binaries/")]
        if how == "no binary":
            entries = {n: d for n, d in entries.items() if n not in binaries}
        elif how == "no modelDescription":
            del entries["modelDescription.xml"]
        elif how == "modelDescription truncated":
            entries["modelDescription.xml"] = xml[:rng.randrange(len(xml))]
        elif how == "attribute changed":
            entries["modelDescription.xml"] = _mutate_xml(xml, rng)
        elif how == "binary truncated":
            for n in binaries:
                d = entries[n]
                entries[n] = d[:rng.randrange(len(d))] + bytes(rng.randrange(256) for _ in range(64))
        with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as zf:
            for n, d in entries.items():
                zf.writestr(n, d)


def _mutate_xml(xml, rng):
    text = xml.decode()
    attrs = list(re.finditer(r'(valueReference|numberOfContinuousStates|derivative|start|'
                             r'guid|causality|variability|min|max|nominal|fmiVersion)="([^"]*)"',
                             text))
    for m in rng.sample(attrs, min(len(attrs), rng.randint(1, 3))):
        name, value = m.group(1), m.group(2)
        if re.fullmatch(r"-?\d+", value):
            new = str(rng.choice((int(value) + 1, int(value) - 1, 0, -1, 10 ** 6)))
        elif name == "guid":
            new = "{" + "0" * 8 + value[9:]
        elif re.fullmatch(r"[-+0-9.eE]+", value):
            new = rng.choice(("nan", "-1", "1e308", "0", "x"))
        else:
            new = rng.choice(("", "output", "parameter", "bogus"))
        text = text[:m.start(2)] + new + text[m.end(2):]
        attrs = list(re.finditer(r'(valueReference|numberOfContinuousStates)="([^"]*)"', text))
    return text.encode()


def cli_case(case):
    """`codesign simulate FILE` on a corrupted FMU, in this (forked) process with
    stderr captured: (outcome, detail)."""
    fmu, out_dir, path = case
    from codesign.optimizer.cli import main
    err = io.StringIO()
    fd_copy = os.dup(2)
    with open(os.devnull, "w") as null, contextlib.redirect_stderr(err), \
            contextlib.redirect_stdout(io.StringIO()):
        os.dup2(null.fileno(), 2)             # C-level messages (CVode) go nowhere
        try:
            code = main(["simulate", str(fmu), "--output-dir", str(out_dir), "--no-plot",
                         "--path", path])
        except SystemExit as exc:
            code = exc.code
        except BaseException:
            return "crash", "uncaught exception: " + traceback.format_exc(limit=2)
        finally:
            os.dup2(fd_copy, 2)
            os.close(fd_copy)
    text = err.getvalue()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if "Traceback" in text:
        return "crash", "a traceback: " + text[-300:]
    if code == 0:
        summary = json.loads((Path(out_dir) / "summary.json").read_text())
        finite = all(isinstance(v, float) and math.isfinite(v)
                     for v in summary["final_values"].values())
        return ("ok" if finite else "silent nonfinite"), "simulated"
    errors = [ln for ln in lines if ln.startswith("codesign: error: ")]
    if code == 2 and len(errors) == 1 and len(lines) == 1:
        return "clear error", errors[0][:200]
    return "unclear error", f"exit code {code}, stderr: {text[:200]!r}"


CORRUPTIONS = ("empty", "truncated", "bytes flipped", "no binary", "no modelDescription",
               "modelDescription truncated", "attribute changed", "attribute changed",
               "binary truncated")


def files_campaign(fmus, rng, n_per_fmu, work_dir, timeout_s=60.0, log=None):
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    cases, labels = [], []
    for name, good in fmus.items():
        for k in range(n_per_fmu):
            how = CORRUPTIONS[k % len(CORRUPTIONS)]
            target = work_dir / f"{name}_{k}.fmu"
            corrupt(good, target, how, rng)
            cases.append((target, work_dir / f"{name}_{k}_out", rng.choice(("auto", "me"))))
            labels.append((name, how))
    out = [record("files", name, how, outcome, detail) for (name, how), (outcome, detail)
           in zip(labels, run_in_children(cli_case, cases, timeout_s))]
    if log:
        log(f"  files: {len(out)} corrupted FMUs done")
    return out


# ---- the campaign ---------------------------------------------------------------------
SETTINGS = {
    # runs per FMU of each campaign
    "suite": {"parameters": 12, "calls": 8, "states": 12, "files": 4, "length": 20},
    "quick": {"parameters": 20, "calls": 10, "states": 12, "files": 9, "length": 25},
    "full": {"parameters": 200, "calls": 100, "states": 120, "files": 27, "length": 40},
}


def campaign(fmus, setting, seed, work_dir, log=None, budget_s=2.0, timeout_s=30.0):
    """All four campaigns; a list of records."""
    rng = random.Random(seed)
    s = SETTINGS[setting] if isinstance(setting, str) else setting
    rows = []
    rows += parameter_campaign(fmus, rng, s["parameters"], budget_s, timeout_s, log)
    rows += calls_campaign(fmus, rng, s["calls"], s["length"], timeout_s, log)
    rows += states_campaign(fmus, rng, s["states"], timeout_s, log)
    rows += files_campaign(fmus, rng, s["files"], work_dir, 2 * timeout_s, log)
    return rows


def counts(rows):
    """{campaign: Counter(outcome)} and the total."""
    table = {}
    for r in rows:
        table.setdefault(r["campaign"], Counter())[r["outcome"]] += 1
    table["total"] = sum(table.values(), Counter())
    return table


def format_table(table):
    lines = [f"{'campaign':12s} " + " ".join(f"{o:>16s}" for o in OUTCOMES) + f" {'runs':>6s}",
             "-" * (13 + 17 * len(OUTCOMES) + 7)]
    for name, c in table.items():
        lines.append(f"{name:12s} " + " ".join(f"{c.get(o, 0):16d}" for o in OUTCOMES)
                     + f" {sum(c.values()):6d}")
    return "\n".join(lines)


def failures(rows):
    return [r for r in rows if r["outcome"] in FAILURES]


def _versions():
    import fmpy
    import numpy
    import scipy
    import sympy
    return {"python": platform.python_version(), "fmpy": fmpy.__version__,
            "numpy": numpy.__version__, "scipy": scipy.__version__, "sympy": sympy.__version__}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a smaller campaign (~3 min)")
    parser.add_argument("--output-dir", default="results/benchmarks/fuzz", metavar="DIR")
    parser.add_argument("--fmu-cache", help="folder of cached FMUs (default DIR/fmus)")
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--budget", type=float, default=2.0,
                        help="the runner's max_wall_time per simulation, s (default 2)")
    parser.add_argument("--results-file", metavar="FILE.md",
                        help="also write the campaign's record (Markdown) here")
    args = parser.parse_args(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.fmu_cache) if args.fmu_cache else out / "fmus"

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    fmus = {name: cached_fmu(model, variant, sens, cache, log=log).path
            for name, (model, variant, sens) in MODELS.items()}
    setting = "quick" if args.quick else "full"
    t0 = time.perf_counter()
    rows = campaign(fmus, setting, args.seed, out / "corrupted", log, budget_s=args.budget)
    wall = time.perf_counter() - t0
    table = counts(rows)
    print(format_table(table))
    bad = failures(rows)
    for r in bad[:20]:
        print(f"  {r['outcome']}: {r['campaign']} {r['fmu']} {r['case']}: {r['detail']}")
    print(f"\n{len(rows)} runs in {wall:.0f} s: {len(bad)} failures "
          f"({', '.join(FAILURES)})")
    meta = {"command": " ".join(["python", "benchmarks/fuzz.py",
                                 *(sys.argv[1:] if argv is None else argv)]),
            "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.platform()}",
            "versions": _versions(), "setting": setting, "seed": args.seed,
            "budget_s": args.budget, "wall_s": wall}
    write_json(out / "results.json", {**meta, "counts": {k: dict(v) for k, v in table.items()},
                                      "failures": bad, "runs": rows})
    print(f"wrote {out / 'results.json'}")
    if args.results_file:
        Path(args.results_file).parent.mkdir(parents=True, exist_ok=True)
        Path(args.results_file).write_text(record_markdown(meta, table, bad, rows))
        print(f"wrote {args.results_file}")
    return 1 if bad else 0


def record_markdown(meta, table, bad, rows):
    """The campaign's record: how it was run, and its counts per campaign."""
    versions = ", ".join(f"{k} {v}" for k, v in meta["versions"].items())
    lines = ["# Fuzz campaign", "",
             f"- command: `{meta['command']}`", f"- date: {meta['date']}",
             f"- machine: {meta['machine']}", f"- versions: {versions}",
             f"- setting: {meta['setting']}, seed {meta['seed']}, runner budget "
             f"{meta['budget_s']:g} s per simulation, wall time {meta['wall_s']:.0f} s",
             f"- FMUs: {', '.join(sorted({r['fmu'] for r in rows}))}", "",
             "| campaign | " + " | ".join(OUTCOMES) + " | runs |",
             "|---|" + "---:|" * (len(OUTCOMES) + 1)]
    for name, c in table.items():
        lines.append(f"| {name} | " + " | ".join(str(c.get(o, 0)) for o in OUTCOMES)
                     + f" | {sum(c.values())} |")
    lines += ["", f"Failures ({', '.join(FAILURES)}): {len(bad)}."]
    for r in bad[:20]:
        lines.append(f"- {r['outcome']}: {r['campaign']} {r['fmu']} {r['case']}: {r['detail']}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
