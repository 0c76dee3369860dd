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
  models      faulty and hostile model files (a 1-dof oscillator, a 1-dof
              pendulum) through `generate-fmu`: reserved names (t, x, J, the
              generator's own symbols), names with newlines, control characters,
              quotes, backslashes, */ or non-ASCII, empty and duplicate names,
              descriptions with control characters, syntax errors, a model
              function that raises or returns the wrong type, no VARIANTS, an
              unknown variant, a sibling-module import (valid: must build)
  studies     malformed study files through `codesign study FILE --check`
              (unknown keys, wrong types, NaN, inf, negative and huge numbers,
              invalid UTF-8, unknown outputs in each section, a screen
              "os:system") and short real runs (names with ../, equal bounds,
              output_interval 1e-12, samples 1e12, stop_time 1e300)
  results     a finished study's results.json damaged (truncated, empty,
              binary, JSON of the wrong shape, a stage without a key, numbers
              edited under the old hash), then `codesign study --resume`
  folders     two studies into one folder at once; kill -9 of a study in its
              pool stage, then --resume; a read-only output folder; an output
              path that is a file or under one

Every command of the last four campaigns runs in a process of its own (a session,
a time limit, a 4 GiB address space), and the oracle reads only what it can
check: the exit code, the lines on stderr, the files written, and the FMU built,
opened and simulated with plain fmpy (its final states compared with those of
the same model with plain names), or results.json compared with the undamaged
run's.

Every run is classified:
  ok               finished, all results finite (and, where the campaign knows
                   them, right: a study run completes with its results.json)
  clear error      refused with a message saying why (an FMI error status and a
                   log message, a SimulationError or ValueError with its text, one
                   "codesign: error:" or "generate-fmu: error:" line naming the
                   thing at fault, and exit code 2)
  unclear error    refused without saying why (an FMI error without a log message,
                   a CLI error that is not one line or does not name the file, key
                   or name at fault), or a valid input refused
  silent nonfinite finished as if fine, but some result is NaN or infinite
  silent wrong     finished as if fine, but wrong: an FMU no tool can open, or
                   whose states differ from the same model's with plain names; a
                   damaged results.json kept; a study "written" to a file
  lost             results lost: a study's results replaced by another's, a stage
                   finished before a kill -9 not kept, no results.json
  escaped          files written outside the output folder
  crash            the process died (a signal), or an unexpected exception, a
                   traceback or a MemoryError escaped
  hang             no answer within the time limit, or worker processes left
                   alive after their study was killed
All but the first two are failures; tests/studies/test_fuzz.py runs a small
setting in the suite and fails on any of them.

    python benchmarks/fuzz.py [--quick] [--output-dir DIR] [--seed N] [--budget S]
                              [--results-file benchmarks/results/fuzz.md]

writes DIR/results.json (every run) and, with --results-file, a Markdown
record of the campaign (command, date, machine, versions, counts).
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import io
import json
import math
import multiprocessing as mp
import os
import platform
import random
import re
import resource
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import traceback
import zipfile
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import ROOT, IsolatedSimulator, cached_fmu, write_json  # noqa: E402

OUTCOMES = ("ok", "clear error", "unclear error", "silent nonfinite", "silent wrong", "lost",
            "escaped", "crash", "hang")
FAILURES = OUTCOMES[2:]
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


# ---- commands in their own processes ------------------------------------------------
MEMORY_LIMIT = 4 << 30     # address space of a command: a TiB allocation is a MemoryError


def tool(*args):
    """The argv of a command line of the project, run by this Python."""
    modules = {"generate-fmu": "codesign.generator", "codesign": "codesign.optimizer.cli"}
    return [sys.executable, "-m", modules[args[0]], *args[1:]]


@dataclasses.dataclass
class Ran:
    """How a command ended: exit code (None: killed at its time limit), output, wall time."""
    code: object
    stdout: str
    stderr: str
    wall_s: float


def _limits(memory_bytes):
    def apply():
        if memory_bytes:
            resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
    return apply


def _environment():
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONDONTWRITEBYTECODE="1",
               OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MPLBACKEND="Agg")
    env.pop("CODESIGN_TRACEBACK", None)        # the user's view: no traceback on purpose
    return env


def start_command(argv, cwd, memory_bytes=MEMORY_LIMIT):
    """Start argv in a session of its own (so that it and its workers can be found
    and killed together), under a limit of its address space; its output goes to
    anonymous files (a pipe nobody reads would block a long run)."""
    out, err = tempfile.TemporaryFile(), tempfile.TemporaryFile()
    proc = subprocess.Popen(argv, cwd=cwd, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                            start_new_session=True, preexec_fn=_limits(memory_bytes),
                            env=_environment())
    proc.output_files = (out, err)
    return proc


def finish_command(proc, timeout_s, t0):
    """Wait for a started command; at its time limit kill its whole session."""
    try:
        code = proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        kill_session(proc.pid)
        proc.wait()
        code = None
    kill_session(proc.pid)             # anything it left behind in its session
    texts = []
    for f in proc.output_files:
        f.seek(0)
        texts.append(f.read().decode("utf-8", "replace"))
        f.close()
    return Ran(code, texts[0], texts[1], time.perf_counter() - t0)


def run_command(argv, cwd, timeout_s, memory_bytes=MEMORY_LIMIT):
    """Run argv to its end or its time limit: a `Ran`."""
    t0 = time.perf_counter()
    return finish_command(start_command(argv, cwd, memory_bytes), timeout_s, t0)


def run_in_this_process(main, argv, cwd):
    """main(argv) of a command line in this (forked) process, as its own process
    would run it: its stdout and stderr captured, an exception that escapes it
    printed as Python prints one (a traceback, exit code 1).  C-level output goes
    nowhere.  Much faster than a new interpreter, for cases that simulate nothing."""
    out, err = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    here = os.getcwd()
    fd_copy = os.dup(2)
    with open(os.devnull, "w") as null, contextlib.redirect_stderr(err), \
            contextlib.redirect_stdout(out):
        os.dup2(null.fileno(), 2)
        os.chdir(cwd)
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:
            err.write(traceback.format_exc())
            code = 1
        finally:
            os.chdir(here)
            os.dup2(fd_copy, 2)
            os.close(fd_copy)
    return Ran(code, out.getvalue(), err.getvalue(), time.perf_counter() - t0)


def _proc_stat(pid):
    """(parent pid, session id) of a live process, else None."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    if fields[0] == "Z":               # a zombie has ended
        return None
    return int(fields[1]), int(fields[3])


def session_processes(session):
    """The live processes of a session (its leader's pid), from /proc."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            stat = _proc_stat(int(entry.name))
            if stat and stat[1] == session:
                pids.append(int(entry.name))
    return pids


def children_of(pid):
    return [p for p in session_processes(pid) if (_proc_stat(p) or (None,))[0] == pid]


def kill_session(session):
    """Kill the processes this campaign started (one session), by their pids."""
    for pid in session_processes(session):
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


def _cmdline(pid):
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(
            "utf-8", "replace").strip()
    except OSError:
        return ""


def _wants(text, names):
    """The names (each a string, or a tuple of alternatives) that `text` does not contain."""
    missing = []
    for name in names:
        alternatives = (name,) if isinstance(name, str) else name
        if not any(a in text for a in alternatives):
            missing.append(" or ".join(repr(a) for a in alternatives))
    return missing


def classify_refusal(ran, prefix, names):
    """(outcome, detail) of a command that did not succeed, or None if it exited 0 or 1.

    A clear error is exit 2 with exactly one line ``PREFIX ...`` on stderr (and
    only its indented continuation lines, a list of problems) that contains every
    one of `names`.  A traceback or a MemoryError anywhere, or death by a signal,
    is a crash; no end within the time limit a hang."""
    text = ran.stdout + ran.stderr
    if ran.code is None:
        return "hang", f"no end within its time limit ({ran.wall_s:.0f} s)"
    if "Traceback (most recent call last)" in text or "MemoryError" in text:
        return "crash", "a traceback: " + " | ".join(text.strip().splitlines()[-2:])
    if ran.code < 0:
        return "crash", f"killed by signal {-ran.code}"
    if ran.code in (0, 1):
        return None
    lines = [ln for ln in ran.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith(prefix)]
    stray = [ln for ln in lines if not ln.startswith((prefix, " "))]
    if ran.code != 2 or len(errors) != 1 or stray:
        return "unclear error", (f"exit code {ran.code}, {len(errors)} error line(s), "
                                 f"{len(lines)} stderr line(s): {ran.stderr.strip()[:200]!r}")
    message = "\n".join(ln for ln in lines if ln.startswith((prefix, " ")))
    missing = _wants(message, names)
    if missing:
        return "unclear error", f"does not name {', '.join(missing)}: {message[:200]!r}"
    return "clear error", message[:300]


def new_files(folder, before, allowed=()):
    """Files under `folder` not in `before` and not under one of the `allowed` folders."""
    allowed = [Path(a).resolve() for a in allowed]
    out = []
    for path in Path(folder).rglob("*"):
        if path.is_dir() or path in before:
            continue
        real = path.resolve()
        if not any(real == a or a in real.parents for a in allowed):
            out.append(path)
    return out


def snapshot(folder):
    return set(Path(folder).rglob("*"))


# ---- model files through generate-fmu -----------------------------------------------
MODEL_SLOTS = {"model": "fuzz_model", "model_description": "a damped oscillator",
               "k": "k", "k_description": "stiffness", "c": "c", "q": "q", "dq": "dq",
               "y": "y", "y_description": "twice the coordinate", "cost": "J",
               "variant": "base"}


def model_file_text(slots=None, head="", body="", tail=None):
    """A 1-dof model file (a damped oscillator with a cost and an output), each name
    and text from `slots` (else MODEL_SLOTS): repr() writes any string as a Python
    literal, so a hostile name reaches the generator exactly as given."""
    s = {**MODEL_SLOTS, **(slots or {})}
    variants = f"VARIANTS = {{{s['variant']!r}: build}}\n" if tail is None else tail
    return (f'"""A damped oscillator of the fuzz campaign."""\n'
            f"from codesign.generator import LagrangianModel\n{head}\n\n"
            f"def build():\n"
            f"    m = LagrangianModel({s['model']!r}, {s['model_description']!r}, stop_time=2.0)\n"
            f"    k = m.parameter({s['k']!r}, 4.0, description={s['k_description']!r})\n"
            f"    c = m.design_variable({s['c']!r}, 0.5, (0.2, 10.0), description='damping')\n"
            f"    q, dq = m.coordinate({s['q']!r}, velocity={s['dq']!r}, initial=1.0)\n"
            f"    m.set_kinetic_energy(dq**2 / 2)\n"
            f"    m.set_potential_energy(k * q**2 / 2)\n"
            f"    m.add_generalized_force(q, -c * dq)\n"
            f"    m.output({s['y']!r}, 2 * q, description={s['y_description']!r})\n"
            f"    m.cost({s['cost']!r}, q**2)\n"
            f"{body}"
            f"    return m\n\n\n{variants}")


def multibody_file_text(body="rod", joint="pin"):
    """A 1-dof multibody model file (a pendulum: one body on a revolute joint), its
    body and joint names given."""
    return (f'"""A pendulum of the fuzz campaign."""\n'
            f"from codesign.generator import MultibodyModel\n\n\n"
            f"def build():\n"
            f"    m = MultibodyModel('fuzz_pendulum', 'a pendulum', stop_time=1.0)\n"
            f"    L = m.design_variable('L', 1.0, (0.5, 2.0), positive=True)\n"
            f"    rod = m.body({body!r}, mass=1.0, inertia=L**2 / 12, x0=L / 2, y0=0, phi0=0)\n"
            f"    m.revolute(m.ground, (0, 0), rod, (-L / 2, 0), name={joint!r})\n"
            f"    m.gravity(9.81)\n"
            f"    m.cost('J', rod.phi**2)\n"
            f"    return m\n\n\nVARIANTS = {{'base': build}}\n")


@dataclasses.dataclass
class ModelCase:
    """A model file for generate-fmu: its text, extra arguments, what a refusal
    must name, and whether the model is valid (then it must build)."""
    label: str
    text: str
    names: tuple = ()
    args: tuple = ()
    valid: bool = False
    files: dict = dataclasses.field(default_factory=dict)   # sibling files


def _name_case(slot, name, label=None, valid=False):
    return ModelCase(label or f"{slot} name {name!r}", model_file_text({slot: name}),
                     names=((repr(name), repr(name)[1:-1]),), valid=valid)


def _text_case(slot, text, valid=False):
    return ModelCase(f"{slot} {text!r}", model_file_text({slot: text}),
                     names=("description" if "description" in slot else slot,), valid=valid)


def model_cases():
    """Every model case, the most telling first (a setting takes the first n)."""
    raising = "    raise ValueError('boom in the model')\n"
    return [
        _name_case("k", "t", "parameter named t (the time symbol)"),
        _text_case("k_description", "\x00nul"),
        ModelCase("sibling-module import",
                  model_file_text(head="from fuzz_helper import STIFFNESS\n").replace(
                      "m.parameter('k', 4.0", "m.parameter('k', STIFFNESS"),
                  valid=True, files={"fuzz_helper.py": "STIFFNESS = 4.0\n"}),
        ModelCase("joint name 'pin\\n#error injected'",
                  multibody_file_text(joint="pin\n#error injected"),
                  names=((repr("pin\n#error injected"),),)),
        _name_case("k", "k\n"),
        ModelCase("body name 'rod\\n'", multibody_file_text(body="rod\n"),
                  names=((repr("rod\n"),),)),
        _name_case("q", "pin\n#error injected"),
        ModelCase("syntax error", model_file_text().replace("def build():", "def build(:"),
                  names=("model.py",)),
        _name_case("k", "x"), _name_case("k", "J"), _name_case("k", "ddq"),
        _name_case("k", "t0"), _name_case("k", "p"), _name_case("k", "z"),
        _name_case("k", "dz"), _name_case("k", "dq"),
        _name_case("k", "k\r"), _name_case("k", "k\x00"), _name_case("k", "k\x1b[31m"),
        _name_case("k", 'k"'), _name_case("k", "k\\"), _name_case("k", "k*/"),
        _name_case("k", "k\u00e4"), _name_case("k", "\u03ba"), _name_case("k", ""),
        _name_case("k", " k"), _name_case("y", "y\n"), _name_case("cost", "J2\n"),
        _name_case("dq", "dq */ x"),
        _name_case("model", "fuzz\nmodel"), _name_case("model", "../escaped"),
        _name_case("model", ""),
        _text_case("model_description", "\x07bell"), _text_case("y_description", "\x1b[0m"),
        _text_case("k_description", "ends */ int x;"),
        _text_case("k_description", 'quotes " and \\ and <&>', valid=True),
        _text_case("model_description", "D\u00e4mpfung \u03ba", valid=True),
        ModelCase("duplicate parameter names", model_file_text({"c": "k"}), names=("'k'",)),
        ModelCase("the model function raises", model_file_text(body=raising),
                  names=("boom", ("'base'", "model.py"))),
        ModelCase("returns the wrong type",
                  model_file_text(body="    return 42\n"), names=(("'base'", "model.py"),)),
        ModelCase("no VARIANTS", model_file_text(tail=""), names=("VARIANTS",)),
        ModelCase("VARIANTS a list", model_file_text(tail="VARIANTS = [build]\n"),
                  names=("VARIANTS",)),
        ModelCase("unknown variant", model_file_text(), names=("'nope'",),
                  args=("--variant", "nope")),
    ]


def _state_names(md):
    return [d.variable.derivative.name for d in md.derivatives]


def final_states(fmu):
    """The final values of an FMU's states (in their order) from plain fmpy, Model Exchange."""
    import fmpy
    md = fmpy.read_model_description(str(fmu))
    names = _state_names(md)
    res = fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange", stop_time=2.0,
                            output_interval=0.01, output=names)
    return np.array([res[n][-1] for n in names])


def model_case(case):
    """generate-fmu on one model file, then the built FMU read and simulated with
    plain fmpy: (outcome, detail)."""
    model_case_, folder, reference, timeout_s = case
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "model.py").write_text(model_case_.text)
    for name, text in model_case_.files.items():
        (folder / name).write_text(text)
    cwd = folder / "cwd"     # not the model's folder: `python -m` puts the cwd on sys.path
    cwd.mkdir(exist_ok=True)
    before = snapshot(folder)
    out = folder / "out"
    ran = run_command(tool("generate-fmu", str(folder / "model.py"), "--output-dir", str(out),
                           *model_case_.args), cwd, timeout_s)
    escaped = new_files(folder, before, allowed=[out])
    if escaped:
        return "escaped", f"wrote {escaped[0]} outside {out}"
    refused = classify_refusal(ran, "generate-fmu: error: ", model_case_.names)
    if refused is not None:
        if refused[0] == "clear error" and model_case_.valid:
            return "unclear error", "refused a valid model: " + refused[1]
        return refused
    if ran.code != 0:
        return "unclear error", f"exit code {ran.code}: {ran.stderr.strip()[:200]!r}"
    fmu = Path((ran.stdout.strip().splitlines() or [""])[-1])
    if not fmu.is_file():
        return "silent wrong", f"exit 0 but the printed FMU {fmu} does not exist"
    try:
        values = final_states(fmu)
    except Exception as exc:      # an FMU that fmpy cannot open or simulate
        return "silent wrong", f"built an FMU plain fmpy cannot use: {type(exc).__name__}: {exc}"
    if not np.all(np.isfinite(values)):
        return "silent nonfinite", "the built FMU's final states are not finite"
    if reference is not None and (len(values) != len(reference) or not np.allclose(
            values, reference, rtol=1e-6, atol=1e-9)):
        return "silent wrong", (f"final states {np.array2string(values, precision=5)} differ "
                                f"from the same model with plain names "
                                f"{np.array2string(reference, precision=5)}")
    return "ok", f"built {fmu.name}; final states as the reference's"


def models_campaign(n_cases, work_dir, timeout_s=120.0, log=None):
    """The first n model cases through generate-fmu; the oracle's reference is the
    same model with plain names (built and simulated first)."""
    work_dir = Path(work_dir)
    base = ModelCase("reference", model_file_text(), valid=True)
    (ref_outcome, ref_detail), = run_in_children(
        _reference_case, [(base, work_dir / "reference", timeout_s)], timeout_s + 60)
    if ref_outcome != "ok":
        raise RuntimeError(f"the reference model does not build and simulate: {ref_detail}")
    reference = np.array(json.loads(ref_detail))
    chosen = model_cases()[:n_cases]
    cases = [(c, work_dir / f"case{k}", reference if _same_structure(c) else None, timeout_s)
             for k, c in enumerate(chosen)]
    out = [record("models", "model file", c.label, outcome, detail)
           for c, (outcome, detail) in zip(chosen, run_in_children(model_case, cases,
                                                                    timeout_s + 60))]
    if log:
        log(f"  models: {len(out)} model files done")
    return out


def _same_structure(case):
    """A case that changes only names and texts of the reference model: its FMU must
    simulate as the reference does."""
    return "LagrangianModel" in case.text and "raise" not in case.text and not case.args


def _reference_case(case):
    base, folder, timeout_s = case
    outcome, detail = model_case((base, folder, None, timeout_s))
    if outcome != "ok":
        return outcome, detail
    fmu = next((Path(folder) / "out").glob("*.fmu"))
    return "ok", json.dumps(final_states(fmu).tolist())


# ---- study files through `codesign study` --------------------------------------------
def study_sections(fmu):
    """The campaign's study (the oscillator: c in [0.2, 10], k fixed; a P-opt stage,
    then a sampling stage around it) as {section: {key: TOML value text}}; stages
    are sections "stage.0", "stage.1"."""
    return {"study": {"name": '"fuzz"'},
            "model": {"fmu": json.dumps(str(fmu))},
            "simulation": {"path": '"me"', "relative_tolerance": "1e-10"},
            "design": {"c": "{ lower = 0.2, upper = 10.0, start = 0.5 }"},
            "fixed": {"k": "4.0"},
            "stage.0": {"name": '"popt"', "type": '"popt"'},
            "stage.1": {"name": '"check"', "type": '"sampling"', "around": '"popt"',
                        "box": "{ c = 0.05 }", "sampling": "{ samples = 3 }"}}


def study_text(sections):
    """TOML text of `study_sections` after edits: a section of None is left out."""
    lines = []
    for section, keys in sections.items():
        if keys is None:
            continue
        kind, _, index = section.partition(".")
        lines.append(f"[[{kind}]]" if index else f"[{section}]")
        lines += [f"{k} = {v}" for k, v in keys.items() if v is not None]
    return "\n".join(lines) + "\n"


def edited(sections, edits):
    """A copy of `sections` with edits {(section, key): value text or None}; key None:
    the whole section (a dict or None)."""
    out = {s: dict(k) for s, k in sections.items()}
    for (section, key), value in edits.items():
        if key is None:
            out[section] = value
        else:
            out.setdefault(section, {})[key] = value
    return out


@dataclasses.dataclass
class StudyCase:
    """A study file (edits of the campaign's study, or raw bytes), whether it is
    only checked (--check) or run, and what a refusal must name."""
    label: str
    edits: dict = dataclasses.field(default_factory=dict)
    names: tuple = ()
    run: bool = False
    raw: bytes = None       # bytes appended to the file (invalid UTF-8)


def study_cases():
    """The --check cases, then the run cases, each list the most telling first."""
    C = StudyCase
    checks = [
        C("unknown top-level table", {("bogus", None): {"x": "1"}}, ("bogus",)),
        C("unknown key [simulation]", {("simulation", "bogus"): "1"}, ("bogus",)),
        C("unknown key in a design variable",
          {("design", "c"): "{ lower = 0.2, upper = 10.0, bogus = 1 }"}, ("bogus",)),
        C("unknown key of a stage", {("stage.0", "bogus"): "1"}, ("bogus",)),
        C("relative_tolerance a string", {("simulation", "relative_tolerance"): '"x"'},
          ("relative_tolerance",)),
        C("output_interval a list", {("simulation", "output_interval"): "[1]"},
          ("output_interval",)),
        C("stop_time a boolean", {("simulation", "stop_time"): "true"}, ("stop_time",)),
        C("design variable a number", {("design", "c"): "3"}, ("[design] c",)),
        C("stage type a number", {("stage.0", "type"): "5"}, ("type",)),
        C("fixed value a string", {("fixed", "k"): '"four"'}, ("'k'",)),
        C("relative_tolerance nan", {("simulation", "relative_tolerance"): "nan"},
          ("relative_tolerance",)),
        C("output_interval inf", {("simulation", "output_interval"): "inf"},
          ("output_interval",)),
        C("stop_time negative", {("simulation", "stop_time"): "-1.0"}, ("stop_time",)),
        C("output_interval 1e-12", {("simulation", "output_interval"): "1e-12"},
          ("output_interval",)),
        C("stop_time 1e300", {("simulation", "stop_time"): "1e300"}, ("stop_time",)),
        C("samples 1e12", {("stage.1", "sampling"): "{ samples = 1000000000000 }"},
          ("samples",)),
        C("lower bound nan", {("design", "c"): "{ lower = nan, upper = 10.0 }"}, ("lower",)),
        C("start inf", {("design", "c"): "{ lower = 0.2, upper = 10.0, start = inf }"},
          ("start",)),
        C("fixed value inf", {("fixed", "k"): "inf"}, ("'k'",)),
        C("max_wall_time negative", {("simulation", "max_wall_time"): "-1.0"},
          ("max_wall_time",)),
        C("maxiter 1e12 (a float)", {("optimizer", "maxiter"): "1e12"}, ("maxiter",)),
        C("workers 0", {("parallel", "workers"): "0"}, ("workers",)),
        C("box offset negative", {("stage.1", "box"): "{ c = -1.0 }"}, ("box",)),
        C("invalid UTF-8", raw=b'\n# caf\xe9 \xff\xfe\n', names=("study.toml",)),
        C("study name absolute path", {("study", "name"): '"/tmp/fuzz-escaped"'},
          ("name", "/tmp/fuzz-escaped")),
        C("unknown [cost] output", {("cost", "output"): '"nope"'}, ("[cost]", "nope")),
        C("unknown [metrics] peak", {("metrics", "peaks"): '["nope"]'}, ("[metrics]", "nope")),
        C("unknown [metrics] sensitivity", {("metrics", "sensitivities"): '[["nope", "c"]]'},
          ("[metrics]", "nope")),
        C("unknown [report] output", {("report", "outputs"): '["nope"]'}, ("[report]", "nope")),
        C("unknown constraint output",
          {("constraint.0", None): {"name": '"lim"', "kind": '"final"', "output": '"nope"',
                                    "upper": "1.0"}}, ("constraint", "nope")),
        C("unknown sampling output",
          {("stage.1", "sampling"): '{ samples = 3, outputs = ["nope"] }'}, ("nope",)),
        C("unknown design variable", {("design", "nope"): "{ lower = 0.0, upper = 1.0 }"},
          ("nope",)),
        C("screen function os:system",
          {("screen.0", None): {"name": '"s"', "function": '"os:system"'}}, ("os:system",)),
    ]
    runs = [
        C("the campaign's study", run=True),
        C("study name ../../escaped", {("study", "name"): '"../../escaped"'},
          ("name", "../../escaped"), run=True),
        C("equal bounds", {("design", "c"): "{ lower = 1.0, upper = 1.0, start = 1.0 }"},
          ("[design] c",), run=True),
        C("screen function os:system",
          {("screen.0", None): {"name": '"s"', "function": '"os:system"'}}, ("os:system",),
          run=True),
        C("stop_time 1e300", {("simulation", "stop_time"): "1e300"}, ("stop_time",), run=True),
        C("stage name ../../evil", {("stage.0", "name"): '"../../evil"', ("stage.1", None): None},
          ("name", "../../evil"), run=True),
        C("samples 1e12", {("stage.1", "sampling"): "{ samples = 1000000000000 }"},
          ("samples",), run=True),
        C("output_interval 1e-12", {("simulation", "output_interval"): "1e-12"},
          ("output_interval",), run=True),
        C("samples 1", {("stage.1", "sampling"): "{ samples = 1 }"}, ("samples",), run=True),
    ]
    return checks, runs


def _write_study(case, folder, fmu):
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "study.toml"
    text = study_text(edited(study_sections(fmu), case.edits)).encode()
    path.write_bytes(text + (case.raw or b""))
    return path


def study_case(case):
    """`codesign study FILE --check`, or a short real run, on one study file."""
    study, folder, fmu, timeout_s = case
    path = _write_study(study, folder, fmu)
    cwd = Path(folder) / "cwd"        # a real run writes results/<study name> here
    cwd.mkdir(exist_ok=True)
    before = snapshot(folder)
    if study.run:
        ran = run_command(tool("codesign", "study", str(path), "--workers", "1"), cwd,
                          timeout_s)
    else:
        from codesign.optimizer.cli import main
        ran = run_in_this_process(main, ["study", str(path), "--check"], cwd)
    escaped = new_files(folder, before, allowed=[cwd / "results"])
    if escaped:
        return "escaped", f"wrote {escaped[0]} outside {cwd / 'results'}"
    refused = classify_refusal(ran, "codesign: error: ", study.names)
    if refused is not None:
        return refused
    if study.run:
        written = list((cwd / "results").rglob("results.json"))
        if not written:
            return "lost", f"exit {ran.code} but no results.json under {cwd / 'results'}"
        return "ok", f"completed (exit {ran.code}) in {ran.wall_s:.1f} s"
    return "ok", "the check passed"


def studies_campaign(n_checks, n_runs, fmu, work_dir, timeout_s=30.0, log=None):
    work_dir = Path(work_dir)
    checks, runs = study_cases()
    chosen = checks[:n_checks] + runs[:n_runs]
    cases = [(c, work_dir / f"case{k}", fmu, timeout_s) for k, c in enumerate(chosen)]
    out = [record("studies", "oscillator", ("run: " if c.run else "check: ") + c.label,
                  outcome, detail)
           for c, (outcome, detail) in zip(chosen, run_in_children(study_case, cases,
                                                                    timeout_s + 30))]
    if log:
        log(f"  studies: {len(out)} study files done")
    return out


# ---- damaged results.json through --resume --------------------------------------------
def _cut(text):
    return text[:len(text) // 2]


def _edit(path_in_json, value):
    """A damage that sets one value of the results (a list of keys) and keeps its hash."""
    def damage(text):
        data = json.loads(text)
        where = data
        for key in path_in_json[:-1]:
            where = where[key]
        if value is _DELETE:
            del where[path_in_json[-1]]
        else:
            where[path_in_json[-1]] = value
        return json.dumps(data, indent=2)
    return damage


_DELETE = object()

# label: (how the text of results.json is damaged, the stages whose content was changed)
RESULTS_DAMAGES = {
    "truncated": (_cut, ()),
    "hand-edited cost, old hash": (_edit(["popt", "cost"], -1.0), ("popt",)),
    "wrong shape []": (lambda text: "[]", ()),
    "empty": (lambda text: "", ()),
    "binary": (lambda text: "\x00\x89PNG\r\n\x1a\n\udcff", ()),
    "wrong shape null": (lambda text: "null", ()),
    'wrong shape "x"': (lambda text: '"x"', ()),
    'wrong shape {"popt": 1}': (lambda text: '{"popt": 1}', ()),
    'stage study "x"': (_edit(["popt", "study"], "x"), ()),
    "stage without its design": (_edit(["popt", "design"], _DELETE), ("popt",)),
    "design without c": (_edit(["popt", "design", "c"], _DELETE), ("popt",)),
    "hand-edited design, old hash": (_edit(["popt", "design", "c"], 3.0), ("popt",)),
    "second stage removed": (_edit(["check"], _DELETE), ()),
    "second stage's numbers edited": (_edit(["check", "largest_relative_cost_change"], 0.0),
                                      ("check",)),
}


def _write_damaged(path, text):
    if "\udcff" in text:           # the binary case: bytes that are not UTF-8
        path.write_bytes(text.encode("utf-8", "surrogateescape"))
    else:
        path.write_text(text)


def results_case(case):
    """A damaged results.json of a finished study, then `codesign study --resume`:
    one error line naming the file, or every stage in the new results.json as the
    undamaged run's (a damaged stage run again)."""
    label, study_path, base_out, folder, timeout_s = case
    damage, changed = RESULTS_DAMAGES[label]
    folder = Path(folder)
    out = folder / "out"
    shutil.copytree(base_out, out)
    good = json.loads((Path(base_out) / "results.json").read_text())
    _write_damaged(out / "results.json", damage((Path(base_out) / "results.json").read_text()))
    ran = run_command(tool("codesign", "study", str(study_path), "--output-dir", str(out),
                           "--resume", "--workers", "1"), folder, timeout_s)
    refused = classify_refusal(ran, "codesign: error: ", ("results.json",))
    if refused is not None:
        return refused
    try:
        now = json.loads((out / "results.json").read_text())
    except (OSError, ValueError) as exc:
        return "lost", f"exit {ran.code}; results.json unreadable after --resume: {exc}"
    for stage, entry in good.items():
        if not isinstance(now, dict) or not isinstance(now.get(stage), dict):
            return "lost", f"stage {stage!r} missing from results.json after --resume"
        if _numbers(now[stage]) != _numbers(entry):
            return "silent wrong", (f"stage {stage!r} after --resume differs from the undamaged "
                                    f"run's: {_numbers(now[stage])[:150]}")
    return "ok", f"resumed (exit {ran.code})"


def _numbers(entry):
    """What a stage decided: its design, cost and samples (not its timing or log)."""
    keys = ("design", "cost", "start_cost", "status", "points", "largest_relative_cost_change")
    return json.dumps({k: entry.get(k) for k in keys}, sort_keys=True, default=str)


def _base_run(study_path, out, timeout_s):
    ran = run_command(tool("codesign", "study", str(study_path), "--output-dir", str(out),
                           "--workers", "1"), Path(study_path).parent, timeout_s)
    if ran.code not in (0, 1) or not (Path(out) / "results.json").is_file():
        raise RuntimeError(f"the campaign's study does not run: exit {ran.code}, "
                           f"{ran.stderr.strip()[-300:]}")
    return ran


def results_campaign(n_cases, fmu, work_dir, timeout_s=60.0, log=None):
    work_dir = Path(work_dir)
    study_path = _write_study(StudyCase("base"), work_dir, fmu)
    base_out = work_dir / "base"
    _base_run(study_path, base_out, timeout_s)
    labels = list(RESULTS_DAMAGES)[:n_cases]
    cases = [(label, study_path, base_out, work_dir / f"case{k}", timeout_s)
             for k, label in enumerate(labels)]
    out = [record("results", "oscillator", label, outcome, detail)
           for label, (outcome, detail) in zip(labels, run_in_children(results_case, cases,
                                                                       timeout_s + 30))]
    if log:
        log(f"  results: {len(out)} damaged results files done")
    return out


# ---- output folders: two studies at once, kill -9, unwritable --------------------------
def _long_study(fmu, folder, name, k, samples, workers):
    """The campaign's study with a longer sampling stage (so that it is still running
    when the campaign interferes) in a pool of `workers`."""
    sections = edited(study_sections(fmu), {
        ("study", "name"): json.dumps(name), ("fixed", "k"): repr(float(k)),
        ("stage.1", "sampling"): f"{{ samples = {samples} }}",
        ("parallel", "workers"): str(workers)})
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.toml"
    path.write_text(study_text(sections))
    return path


def _wait_for(condition, timeout_s, step_s=0.05):
    end = time.perf_counter() + timeout_s
    while time.perf_counter() < end:
        if condition():
            return True
        time.sleep(step_s)
    return False


def _results(path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def two_studies_case(fmu, folder, timeout_s):
    """A second study into the folder of a running one: refused, or both intact."""
    out = folder / "out"
    # the first's sampling stage outlasts the second's start (a new Python process)
    # by seconds, also on a loaded machine
    first = _long_study(fmu, folder, "first", 4.0, 1000, 1)
    second = _long_study(fmu, folder, "second", 5.0, 3, 1)
    t0 = time.perf_counter()
    proc = start_command(tool("codesign", "study", str(first), "--output-dir", str(out)), folder)
    _wait_for(lambda: (out / "results.json").is_file() or proc.poll() is not None, timeout_s)
    running = proc.poll() is None
    ran2 = run_command(tool("codesign", "study", str(second), "--output-dir", str(out)),
                       folder, timeout_s)
    overlapped = proc.poll() is None      # the first still ran when the second had ended
    ran1 = finish_command(proc, timeout_s, t0)
    if not running:
        return classify_refusal(ran1, "codesign: error: ", ()) or (
            "ok", f"{NOT_EXERCISED}: the first study ended before the second started")
    for ran in (ran1, ran2):
        refused = classify_refusal(ran, "codesign: error: ", ())
        if refused is not None and refused[0] != "clear error":
            return refused
    if ran1.code not in (0, 1):
        return "lost", f"the first study failed: {ran1.stderr.strip()[:200]!r}"
    final = _results(out / "results.json") or {}
    names = {e.get("study", {}).get("name") for e in final.values() if isinstance(e, dict)}
    if ran2.code in (0, 1) and not overlapped:     # one after the other: no conflict shown
        return "ok", f"{NOT_EXERCISED}: the first study ended before the second did"
    if ran2.code in (0, 1):
        return "lost", (f"both studies wrote {out} (exit {ran1.code} and {ran2.code}); "
                        f"results.json holds only {sorted(map(str, names))}'s results")
    refused = classify_refusal(ran2, "codesign: error: ", ("first",))
    if refused[0] != "clear error":
        return "unclear error", "the second study's refusal does not name the first: " + \
            refused[1]
    if names != {"first"} or set(final) != {"popt", "check"}:
        return "lost", f"the first study's results.json holds {sorted(final)} of {names}"
    return "clear error", refused[1]


def kill_case(fmu, folder, timeout_s):
    """kill -9 of a study in its pool stage, then --resume: no worker left alive, the
    finished stage kept, every stage in the end."""
    out = folder / "out"
    study = _long_study(fmu, folder, "killed", 4.0, 150, 2)
    t0 = time.perf_counter()
    proc = start_command(tool("codesign", "study", str(study), "--output-dir", str(out)), folder)
    workers = []

    def pool_running():
        workers[:] = children_of(proc.pid)
        return ((out / "results.json").is_file() and len(workers) >= 2) or \
            proc.poll() is not None
    _wait_for(pool_running, timeout_s)
    if proc.poll() is not None:
        ran = finish_command(proc, 1, t0)
        return classify_refusal(ran, "codesign: error: ", ()) or (
            "ok", f"{NOT_EXERCISED}: the study ended before its pool was seen")
    finished = _results(out / "results.json") or {}
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    for f in proc.output_files:
        f.close()
    _wait_for(lambda: not any(_proc_stat(p) for p in workers), 5.0)
    orphans = [p for p in workers if _proc_stat(p)]
    orphan_parent = (_proc_stat(orphans[0]) or ("?",))[0] if orphans else None
    orphan_cmdline = _cmdline(orphans[0]) if orphans else ""
    for pid in orphans:                  # the campaign's own processes: end them
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    left = "" if not orphans else (
        f"{len(orphans)} worker(s) alive 5 s after kill -9 of the study (parent pid then "
        f"{orphan_parent}): {orphan_cmdline[:100]}; ")
    outcome, detail = _resumed(study, out, folder, finished, timeout_s)
    if orphans:
        return "hang", left + "then " + detail
    return outcome, detail


def _resumed(study, out, folder, finished, timeout_s):
    """--resume after the kill: every stage in the end, the one finished before kept."""
    ran = run_command(tool("codesign", "study", str(study), "--output-dir", str(out),
                           "--resume"), folder, timeout_s)
    refused = classify_refusal(ran, "codesign: error: ", ())
    if refused is not None:
        return ("lost" if refused[0] == "clear error" else refused[0]), \
            "--resume after kill -9 refused: " + refused[1]
    final = _results(out / "results.json") or {}
    for stage, entry in finished.items():
        if stage not in final or final[stage].get("wall_s") != entry.get("wall_s"):
            return "lost", f"stage {stage!r} finished before the kill was not kept by --resume"
    if set(final) != {"popt", "check"}:
        return "lost", f"results.json after --resume holds {sorted(final)}"
    return "ok", f"{sorted(finished)} kept; resumed in {ran.wall_s:.1f} s"


NOT_EXERCISED = "not exercised"     # a case whose timing did not happen on this machine


def _read_only_folder(folder):
    """A folder this process cannot write to: chmod 555, or for root (whom modes do
    not stop) a folder of a read-only file system (sysfs); None if there is none."""
    if os.geteuid() != 0:
        ro = folder / "read-only"
        ro.mkdir(parents=True, exist_ok=True)
        ro.chmod(0o555)
        return ro
    candidate = Path("/sys/kernel")
    if candidate.is_dir():
        try:
            (candidate / "results.json").open("x").close()
        except OSError:
            return candidate
        (candidate / "results.json").unlink()
    return None


def unwritable_case(fmu, folder, timeout_s, where):
    """A study into a read-only folder, a file, or a folder under a file: one error
    line naming the path, and the file untouched."""
    study = _write_study(StudyCase("base"), folder, fmu)
    if where == "read-only folder":
        out = _read_only_folder(folder)
        if out is None:
            return "ok", f"{NOT_EXERCISED}: no read-only folder on this machine"
        before = sorted(p.name for p in out.iterdir())
    else:
        blocker = folder / "a-file"
        blocker.write_text("keep me\n")
        out = blocker if where == "output path a file" else blocker / "sub"
    ran = run_command(tool("codesign", "study", str(study), "--output-dir", str(out),
                           "--workers", "1"), folder, timeout_s)
    if where == "read-only folder":
        if sorted(p.name for p in out.iterdir()) != before:
            return "escaped", f"wrote into the read-only folder {out}"
    elif (folder / "a-file").read_text() != "keep me\n":
        return "lost", f"the file {folder / 'a-file'} was replaced"
    refused = classify_refusal(ran, "codesign: error: ", (str(out),))
    if refused is None:
        return "silent wrong", f"exit {ran.code}: a study into {where} {out} 'succeeded'"
    return refused


FOLDER_CASES = ("two studies into one folder", "kill -9 then --resume", "read-only folder",
                "output path a file", "output path under a file")


def folders_campaign(n_cases, fmu, work_dir, timeout_s=90.0, log=None):
    work_dir = Path(work_dir)
    out = []
    for k, label in enumerate(FOLDER_CASES[:n_cases]):
        folder = work_dir / f"case{k}"
        folder.mkdir(parents=True, exist_ok=True)
        try:
            if label == "two studies into one folder":
                outcome, detail = two_studies_case(fmu, folder, timeout_s)
            elif label == "kill -9 then --resume":
                outcome, detail = kill_case(fmu, folder, timeout_s)
            else:
                outcome, detail = unwritable_case(fmu, folder, timeout_s, label)
        except Exception:
            outcome, detail = "crash", "the campaign's case failed: " + traceback.format_exc(
                limit=2)
        out.append(record("folders", "oscillator", label, outcome, detail))
    if log:
        log(f"  folders: {len(out)} cases done")
    return out


def oscillator_fmu(folder):
    """The hand-written oscillator FMU of the tests (a C file, compiled in a second)."""
    sys.path.insert(0, str(ROOT / "tests"))
    try:
        from third_party.build import build_oscillator_fmu
    finally:
        sys.path.remove(str(ROOT / "tests"))
    return build_oscillator_fmu(folder)


# ---- the campaign ---------------------------------------------------------------------
SETTINGS = {
    # runs per FMU of each campaign (parameters, calls, states, files); cases of the
    # campaigns of the command lines (models, studies checked, studies run, results, folders)
    "suite": {"parameters": 12, "calls": 8, "states": 12, "files": 4, "length": 20,
              "models": 3, "study_checks": 33, "study_runs": 2, "results": 2, "folders": 2},
    "quick": {"parameters": 20, "calls": 10, "states": 12, "files": 9, "length": 25,
              "models": 6, "study_checks": 33, "study_runs": 5, "results": 6, "folders": 5},
    "full": {"parameters": 200, "calls": 100, "states": 120, "files": 27, "length": 40,
             "models": 43, "study_checks": 33, "study_runs": 9, "results": 14, "folders": 5},
}


def campaign(fmus, setting, seed, work_dir, log=None, budget_s=2.0, timeout_s=30.0):
    """All campaigns; a list of records.  work_dir holds the corrupted FMUs, the model
    files, study files and output folders of the command-line campaigns."""
    rng = random.Random(seed)
    s = SETTINGS[setting] if isinstance(setting, str) else setting
    work_dir = Path(work_dir).resolve()   # the command lines run in other folders
    rows = []
    rows += parameter_campaign(fmus, rng, s["parameters"], budget_s, timeout_s, log)
    rows += calls_campaign(fmus, rng, s["calls"], s["length"], timeout_s, log)
    rows += states_campaign(fmus, rng, s["states"], timeout_s, log)
    rows += files_campaign(fmus, rng, s["files"], work_dir / "corrupted", 2 * timeout_s, log)
    rows += models_campaign(s["models"], work_dir / "models", log=log)
    oscillator = oscillator_fmu(work_dir / "oscillator")
    rows += studies_campaign(s["study_checks"], s["study_runs"], oscillator,
                             work_dir / "studies", log=log)
    rows += results_campaign(s["results"], oscillator, work_dir / "results", log=log)
    rows += folders_campaign(s["folders"], oscillator, work_dir / "folders", log=log)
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
    parser.add_argument("--quick", action="store_true", help="a smaller campaign (~5 min)")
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
    work = out / "work"
    shutil.rmtree(work, ignore_errors=True)       # the cases of an earlier campaign
    rows = campaign(fmus, setting, args.seed, work, log, budget_s=args.budget)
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
