"""Run one FMU many times through fmpy, cheaply.

The FMU is unzipped, its modelDescription parsed and one instance created
once; each `simulate` call then resets the instance, sets the design, and
integrates.  A failed simulation raises `SimulationError`, a recoverable
error that carries the FMU's own log messages, so an optimiser can treat
the design as a bad point and go on.
"""
from __future__ import annotations

import ctypes
import shutil
import tempfile
from multiprocessing import util as _mp_util
from pathlib import Path

import numpy as np

from . import native


def extraction_folder(owner, prefix):
    """A temporary folder for `owner`'s unzipped FMU, and the callable that
    removes it (once).  It is also removed when `owner` is garbage-collected
    and when the process exits -- also a multiprocessing worker, which leaves
    through os._exit without running atexit handlers; only multiprocessing's
    own finalizers run there."""
    folder = tempfile.mkdtemp(prefix=prefix)
    return folder, _mp_util.Finalize(owner, shutil.rmtree, args=(folder,),
                                     kwargs={"ignore_errors": True}, exitpriority=0)


class SimulationError(RuntimeError):
    """The FMU could not simulate this design (its log says why)."""

    def __init__(self, message, log=()):
        self.log = list(log)
        detail = "; ".join(m for _, m in self.log if m)
        super().__init__(f"{message}: {detail}" if detail else message)


PATHS = ("me", "cs-dopri", "cs-rosenbrock", "cs-dop853", "auto")
# What the optimiser's studies, problems and sweeps use unless told otherwise: the
# FMU's own solvers, all in C.  At the same rtol they are also the more accurate
# path: their max error norm holds the cost J and every gradient entry to the
# tolerance, where CVode's RMS norm over ~100 states let J of the double-slider
# optimum (~1e-7) be ~1e-6 relative off at rtol 1e-10.
OPTIMISER_PATH = "auto"
# failures of an embedded solver after which another path may still succeed
_STEP_FAILURES = ("cs_max_steps", "step size", "too many steps", "underflow")


class FMURunner:
    """One FMU instance, reused for every simulation.

    Parameters:
        fmu_path: the .fmu file
        path: how to simulate --
            'me'             Model Exchange, integrated by fmpy (`solver`: 'CVode' or 'Euler');
            'cs-dopri'       Co-Simulation, the FMU's embedded Dormand-Prince 5(4) (all in C);
            'cs-rosenbrock'  Co-Simulation, the FMU's embedded Rosenbrock-W (stiff problems);
            'cs-dop853'      Co-Simulation, the FMU's embedded DOP853 (tight tolerances);
            'auto'           the fastest that meets the tolerance: cs-dopri, then on a
                             step failure (stiffness) cs-rosenbrock, then me.
            `last_path` says which one the last simulation used.
        solver: fmpy's solver for the 'me' path
        relative_tolerance: default for every run (None: the FMU's DefaultExperiment)
        output_interval: default output interval (None: stop time / 500)
    """

    def __init__(self, fmu_path, *, solver="CVode", relative_tolerance=None,
                 output_interval=None, path="me"):
        import fmpy
        self.path = Path(fmu_path)
        if not self.path.is_file():
            raise FileNotFoundError(f"FMU {self.path} does not exist")
        self._tmp, self._remove_tmp = extraction_folder(self, "fmurunner_")
        self.unzipdir = fmpy.extract(str(self.path), unzipdir=self._tmp)
        self.model_description = fmpy.read_model_description(self.unzipdir)
        self.variables = {v.name: v for v in self.model_description.modelVariables}
        self.parameters = {v.name: v for v in self.model_description.modelVariables
                           if v.causality == "parameter"}
        self.design_variables = {n: v for n, v in self.parameters.items()
                                 if v.min is not None and v.max is not None
                                 and v.nominal is not None}
        self.solver = solver
        self.relative_tolerance = relative_tolerance
        self.output_interval = output_interval
        self._log = []
        self._logger = self._make_logger()
        if path not in PATHS:
            raise ValueError(f"path {path!r} is unknown; allowed: {', '.join(PATHS)}")
        self.has_embedded_solvers = (self.model_description.coSimulation is not None
                                     and "cs_solver" in self.variables)
        if path.startswith("cs") and not self.has_embedded_solvers:
            raise ValueError(f"path {path!r}: {self.path.name} has no embedded solvers "
                             f"(no Co-Simulation interface with cs_solver)")
        self.path_choice = path
        self.last_path = None
        self.fmu = fmpy.instantiate_fmu(self.unzipdir, self.model_description,
                                        fmi_type="ModelExchange", logger=self._logger)
        self._slave = None
        self._fresh = {"me": True, "cs": True}
        self._plans = {}            # Co-Simulation run plans by (inputs, outputs, grid)
        self._addresses = None      # FMI function addresses of the Co-Simulation instance
        self.simulations = 0

    def _make_logger(self):
        log = self._log

        def logger(component, instance_name, status, category, message):
            text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
            log.append((int(status), text))
        return logger

    @property
    def default_experiment(self):
        return self.model_description.defaultExperiment

    def sensitivity_names(self, variable, design_variables=None):
        names = design_variables or list(self.design_variables)
        return [f"d({variable})/d({p})" for p in names]

    def check_variables(self, names):
        unknown = [n for n in names if n not in self.variables]
        if unknown:
            raise KeyError(f"the FMU {self.path.name} has no variable(s) {', '.join(unknown)}")

    @property
    def stop_time(self):
        de = self.default_experiment
        return float(de.stopTime)

    def simulate(self, parameters=None, outputs=None, *, relative_tolerance=None,
                 stop_time=None, output_interval=None, solver=None, step_size=None,
                 path=None):
        """Simulate once; returns fmpy's structured array (field 'time' + outputs).
        `path` overrides the runner's path for this run (see the class)."""
        parameters = dict(parameters or {})
        unknown = [n for n in parameters if n not in self.parameters]
        if unknown:
            raise KeyError(f"{', '.join(unknown)} {'is not a parameter' if len(unknown) == 1 else 'are not parameters'} "
                           f"of {self.path.name}; parameters: {', '.join(self.parameters)}")
        if outputs is not None:
            self.check_variables(outputs)
        de = self.default_experiment
        stop = float(stop_time if stop_time is not None else de.stopTime)
        rtol = relative_tolerance or self.relative_tolerance or (
            float(de.tolerance) if de and de.tolerance else None)
        interval = output_interval or self.output_interval or stop / 500
        if path is not None and path not in PATHS:
            raise ValueError(f"path {path!r} is unknown; allowed: {', '.join(PATHS)}")
        choice = path or self.path_choice
        if choice.startswith("cs") and not self.has_embedded_solvers:
            raise ValueError(f"path {choice!r}: {self.path.name} has no embedded solvers")
        if solver is not None and solver != "CVode":
            choice = "me"            # an explicit fmpy solver means Model Exchange
        if choice == "auto":
            candidates = (["cs-dopri", "cs-rosenbrock", "me"] if self.has_embedded_solvers
                          else ["me"])
        else:
            candidates = [choice]
        self.simulations += 1
        for k, candidate in enumerate(candidates):
            try:
                result = self._run(candidate, parameters, outputs, rtol, stop, interval,
                                   solver, step_size)
            except SimulationError as exc:
                last = k == len(candidates) - 1
                step_failure = any(w in str(exc) for w in _STEP_FAILURES) or \
                    "not allowed: this model does not provide" in str(exc)
                if last or not step_failure:
                    raise
                continue
            self.last_path = candidate
            return result

    def _instance(self, interface):
        if interface == "me":
            return self.fmu
        if self._slave is None:
            import fmpy
            self._slave = fmpy.instantiate_fmu(self.unzipdir, self.model_description,
                                               fmi_type="CoSimulation", logger=self._logger)
        return self._slave

    def _run(self, path, parameters, outputs, rtol, stop, interval, solver, step_size):
        interface = "me" if path == "me" else "cs"
        fmu = self._instance(interface)
        reset = not self._fresh[interface]
        self._fresh[interface] = False
        start_values = dict(parameters)
        if interface == "cs":
            start_values["cs_solver"] = {"cs-dopri": 1, "cs-rosenbrock": 2, "cs-dop853": 3}[path]
        if interface == "cs" and step_size is None:    # cs_run resets in the same call
            self._log.clear()
            return self._run_co_simulation(path, start_values, outputs, rtol, stop,
                                           interval, reset)
        import fmpy
        if reset:
            fmu.reset()
        self._log.clear()
        try:
            return fmpy.simulate_fmu(
                self.unzipdir, model_description=self.model_description, fmu_instance=fmu,
                fmi_type="ModelExchange" if interface == "me" else "CoSimulation",
                solver=solver or self.solver, relative_tolerance=rtol, stop_time=stop,
                output_interval=interval, step_size=step_size, start_values=start_values,
                output=outputs, validate=False, terminate=True)
        except Exception as exc:   # fmpy raises bare Exceptions for failed FMI calls
            raise SimulationError(f"simulation of {self.path.name} ({path}) failed ({exc})",
                                  [m for m in self._log if m[0] >= 3]) from None

    def _fmi_addresses(self, fmu):
        """The FMI functions a Co-Simulation run calls, as plain addresses for
        cs_run: fmpy's checked wrappers cost ~1-2 us a call, more than a small
        model's integration between two communication points."""
        if self._addresses is None:
            self._addresses = {name: ctypes.cast(getattr(fmu.dll, "fmi2" + name),
                                                 ctypes.c_void_p).value
                               for name in _FMI_FUNCTIONS}
        return self._addresses

    def _start_value_groups(self, inputs, addresses):
        """One fmi2Set* call per variable type, in the order of the types' first
        appearance (as fmpy's apply_start_values, without walking every model
        variable on every run): its setter, value references, a value buffer
        that each run fills, and where in `inputs` its values come from."""
        groups = {}
        for k, name in enumerate(inputs):
            v = self.variables[name]
            groups.setdefault(v.type, []).append((k, v.valueReference))
        result = []
        for typ, members in groups.items():
            kind, ctype, convert = _SET_TYPES.get(typ, _SET_TYPES["Integer"])
            n = len(members)
            result.append({"kind": kind, "set": addresses["Set" + kind], "convert": convert,
                           "positions": [k for k, _ in members],
                           "vrs": (ctypes.c_uint * n)(*[vr for _, vr in members]),
                           "values": (ctype * n)()})
        return result

    def _output_groups(self, names, addresses):
        """One fmi2Get* call per variable type and communication point: Real
        first, which writes columns 1.. of the [time | Real outputs] table;
        Integer and Boolean outputs get int32 tables of their own."""
        groups = {}
        for k, n in enumerate(names):
            v = self.variables[n]
            kind = "Real" if v.type == "Real" else ("Boolean" if v.type == "Boolean"
                                                     else "Integer")
            groups.setdefault(kind, []).append((k, v.valueReference))
        return [{"kind": kind, "get": addresses["Get" + kind],
                 "cols": [c for c, _ in groups[kind]],
                 "vrs": (ctypes.c_uint * len(groups[kind]))(*[vr for _, vr in groups[kind]])}
                for kind in sorted(groups, key=lambda k: k != "Real")]

    def _plan(self, key):
        """A Co-Simulation run with these start values (by name), outputs (None:
        the FMU's) and grid, prepared once and cached under `key`: the cs_run
        argument (_CsRun) with its value buffers and result tables.  Only the
        values and the tolerance change from run to run; the tables are copied
        out after each."""
        inputs, outputs, n_points, stop = key
        addresses = self._fmi_addresses(self._slave)
        names = list(outputs) if outputs is not None else [
            v.name for v in self.model_description.modelVariables if v.causality == "output"]
        sets = self._start_value_groups(inputs, addresses)
        gets = self._output_groups(names, addresses)
        times = np.linspace(0.0, stop, n_points + 1)
        real_cols = gets[0]["cols"] if gets and gets[0]["kind"] == "Real" else []
        real = np.empty((n_points + 1, 1 + len(real_cols)))
        real[:, 0] = times
        others = [np.empty((n_points + 1, len(g["cols"])), dtype=np.int32)
                  for g in gets[1 if real_cols else 0:]]
        tables = ([real.ctypes.data + 8] if real_cols else []) + [t.ctypes.data for t in others]
        run = _CsRun(component=self._slave.component,
                     **{field: addresses[name] for field, name in _CS_RUN_FUNCTIONS.items()},
                     stop=stop, n_sets=len(sets), n_steps=n_points, n_groups=len(gets))
        run.set = _pointers(g["set"] for g in sets)
        run.set_vrs = _pointers(ctypes.addressof(g["vrs"]) for g in sets)
        run.set_counts = (ctypes.c_size_t * len(sets))(*[len(g["vrs"]) for g in sets])
        run.set_values = _pointers(ctypes.addressof(g["values"]) for g in sets)
        run.times = times.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        run.get = _pointers(g["get"] for g in gets)
        run.vrs = _pointers(ctypes.addressof(g["vrs"]) for g in gets)
        run.counts = (ctypes.c_size_t * len(gets))(*[len(g["cols"]) for g in gets])
        run.row_bytes = (ctypes.c_size_t * len(gets))(*[
            8 * (1 + len(real_cols)) if g["kind"] == "Real" else 4 * len(g["cols"])
            for g in gets])
        run.tables = _pointers(tables)
        dtype = np.dtype([("time", np.float64)] + [(names[c], np.float64) for c in real_cols])
        plan = {"run": run, "address": ctypes.addressof(run), "names": names,
                "sets": sets, "fills": [(g["values"], g["positions"], g["convert"]) for g in sets],
                "gets": gets, "times": times, "real": real, "real_cols": real_cols,
                "others": others, "table": real.view(dtype).reshape(-1),
                "result_dtype": np.dtype([("time", np.float64)] + [(n, np.float64) for n in names]),
                "result_columns": ([(_columns(real_cols), real[:, 1:])] if real_cols else []) + [
                    (_columns(g["cols"]), t) for g, t in zip(gets[1 if real_cols else 0:], others)]}
        if len(self._plans) > 32:
            self._plans.clear()
        self._plans[key] = plan
        return plan

    def _run_co_simulation(self, path, start_values, outputs, rtol, stop, interval, reset):
        """One Co-Simulation run, lean: fmi2Reset (`reset`), setup, the start
        values by value reference, initialization, per communication point one
        fmi2DoStep and one fmi2Get* per variable type straight into the result
        table, fmi2Terminate -- in one call of cs_run (optimizer/native/cs_loop.c)
        where it can be compiled, else of its Python twin.  fmpy's general loop
        (inputs, recorder, step callbacks) costs ~12 us a point, this one ~0.3 us,
        against a small model's integration between two points of ~1 us; and a
        run's fixed cost is ~5 us instead of ~20 us through fmpy's wrappers."""
        n_points = max(1, int(round(stop / interval)))
        key = (tuple(start_values), None if outputs is None else tuple(outputs), n_points, stop)
        plan = self._plans.get(key) or self._plan(key)
        run = plan["run"]
        values = list(start_values.values())
        try:
            for buffer, positions, convert in plan["fills"]:
                buffer[:] = [convert(values[k]) for k in positions]
        except Exception as exc:   # a value of the wrong type, as fmpy's setters would raise
            raise self._cs_failed(path, exc) from None
        run.do_reset = reset
        run.tolerance_defined = rtol is not None
        run.tolerance = rtol or 0.0
        cs_run = native.cs_run()
        failed = cs_run(plan["address"]) if cs_run is not None else _cs_run_python(run)
        if failed != _CS_OK:
            self._raise_cs_failure(path, plan)
        if not plan["others"]:              # all Real: the table is the result
            return plan["table"].copy()
        return self._cs_result(plan)

    def _cs_failed(self, path, what):
        """A failed Co-Simulation run: `what` failed, the FMU's errors say why."""
        return SimulationError(f"simulation of {self.path.name} ({path}) failed ({what})",
                               [m for m in self._log if m[0] >= 3])

    def _raise_cs_failure(self, path, plan):
        """The failed call of cs_run as the exception fmpy's checked calls gave:
        fmi2Reset and fmi2Terminate its FMICallException (they were outside the
        run's error handling), the others a SimulationError with the FMU's log."""
        from fmpy.fmi1 import FMICallException
        run = plan["run"]
        call, status, index = run.failed, run.status, run.index
        if call in (_CS_RESET, _CS_TERMINATE):
            raise FMICallException(_CS_CALLS[call], status)
        if call == _CS_DO_STEP:
            what = f"fmi2DoStep from t={plan['times'][index]:g} returned status {status}"
        elif call == _CS_GET:
            what = f"fmi2Get* at t={plan['times'][index]:g} returned status {status}"
        else:
            name = ("fmi2Set" + plan["sets"][index]["kind"] if call == _CS_SET
                    else _CS_CALLS[call])
            what = FMICallException(name, status)
        raise self._cs_failed(path, what)

    def _cs_result(self, plan):
        """This run's results with Integer or Boolean outputs, copied out of the
        plan's tables (the next run overwrites them): fmpy's structured array,
        'time' then the outputs in their order, all float64.  Filled through a
        2-D float64 view, one assignment per variable type, with the dtype built
        once per plan: field by field and with a new dtype each run it took ~40 us
        for 96 outputs, a fifth of a small model's run."""
        names, real = plan["names"], plan["real"]
        flat = np.empty((len(real), 1 + len(names)))
        flat[:, 0] = plan["times"]
        for columns, table in plan["result_columns"]:
            flat[:, columns] = table
        return flat.view(plan["result_dtype"]).reshape(-1)

    def describe_last_path(self):
        return {"me": "Model Exchange, fmpy " + self.solver,
                "cs-dopri": "Co-Simulation, embedded Dormand-Prince 5(4)",
                "cs-rosenbrock": "Co-Simulation, embedded Rosenbrock-W ROS34PW2",
                "cs-dop853": "Co-Simulation, embedded DOP853",
                None: "none yet"}[self.last_path]

    def close(self):
        if self.fmu is not None:
            try:
                self.fmu.freeInstance()
                if self._slave is not None:
                    self._slave.freeInstance()
            finally:
                self.fmu = self._slave = None
                self._remove_tmp()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


# ---- the Co-Simulation run: cs_run of optimizer/native/cs_loop.c, or its twin

# which call of a run failed (CsRun.failed): the enum of cs_loop.c, in order
_CS_CALLS = (None, "fmi2Reset", "fmi2SetupExperiment", "fmi2Set*",
             "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2DoStep",
             "fmi2Get*", "fmi2Terminate")
(_CS_OK, _CS_RESET, _CS_SETUP_EXPERIMENT, _CS_SET, _CS_ENTER_INITIALIZATION_MODE,
 _CS_EXIT_INITIALIZATION_MODE, _CS_DO_STEP, _CS_GET, _CS_TERMINATE) = range(len(_CS_CALLS))
# the FMI functions of a run (without the fmi2 prefix)
_FMI_FUNCTIONS = ("Reset", "SetupExperiment", "EnterInitializationMode",
                  "ExitInitializationMode", "DoStep", "Terminate", "SetReal", "SetInteger",
                  "SetBoolean", "SetString", "GetReal", "GetInteger", "GetBoolean")
# CsRun's function fields and the FMI functions in them
_CS_RUN_FUNCTIONS = {"reset": "Reset", "setup_experiment": "SetupExperiment",
                     "enter_initialization_mode": "EnterInitializationMode",
                     "exit_initialization_mode": "ExitInitializationMode",
                     "do_step": "DoStep", "terminate": "Terminate"}
# start values by modelDescription type: the fmi2Set* function, its C type and the
# conversion of a value (fmpy's; any other type is set as Integer, as fmpy does)
_SET_TYPES = {"Real": ("Real", ctypes.c_double, float),
              "Integer": ("Integer", ctypes.c_int, int),
              "Boolean": ("Boolean", ctypes.c_int, bool),
              "String": ("String", ctypes.c_char_p, lambda x: str(x).encode("utf-8"))}

_vp, _size = ctypes.c_void_p, ctypes.c_size_t


def _columns(cols):
    """Where output columns `cols` go in a result row (after 'time'): a slice
    when they are consecutive, as they usually are, else an index array."""
    if list(cols) == list(range(cols[0], cols[0] + len(cols))):
        return slice(1 + cols[0], 1 + cols[0] + len(cols))
    return 1 + np.asarray(cols)


class _CsRun(ctypes.Structure):
    """The argument of cs_run: struct CsRun of cs_loop.c, field for field."""
    _fields_ = [("component", _vp)] + [(f, _vp) for f in _CS_RUN_FUNCTIONS] + [
        ("do_reset", ctypes.c_int), ("tolerance_defined", ctypes.c_int),
        ("tolerance", ctypes.c_double), ("stop", ctypes.c_double),
        ("n_sets", ctypes.c_int), ("set", ctypes.POINTER(_vp)),
        ("set_vrs", ctypes.POINTER(_vp)), ("set_counts", ctypes.POINTER(_size)),
        ("set_values", ctypes.POINTER(_vp)),
        ("times", ctypes.POINTER(ctypes.c_double)), ("n_steps", ctypes.c_int),
        ("n_groups", ctypes.c_int), ("get", ctypes.POINTER(_vp)),
        ("vrs", ctypes.POINTER(_vp)), ("counts", ctypes.POINTER(_size)),
        ("row_bytes", ctypes.POINTER(_size)), ("tables", ctypes.POINTER(_vp)),
        ("failed", ctypes.c_int), ("status", ctypes.c_int), ("index", ctypes.c_int)]


def _pointers(addresses):
    addresses = list(addresses)
    return (_vp * len(addresses))(*addresses)


_ComponentFn = ctypes.CFUNCTYPE(ctypes.c_int, _vp)
_SetupExperimentFn = ctypes.CFUNCTYPE(ctypes.c_int, _vp, ctypes.c_int, ctypes.c_double,
                                      ctypes.c_double, ctypes.c_int, ctypes.c_double)
_DoStepFn = ctypes.CFUNCTYPE(ctypes.c_int, _vp, ctypes.c_double, ctypes.c_double, ctypes.c_int)
_ValuesFn = ctypes.CFUNCTYPE(ctypes.c_int, _vp, _vp, _size, _vp)


def _cs_run_python(run):
    """cs_run of cs_loop.c in Python, call for call, for where it cannot be
    compiled; returns (and sets) run.failed."""
    def fail(call, status, index=0):
        run.failed, run.status, run.index = call, status, index
        return call
    c = run.component
    run.failed = _CS_OK
    if run.do_reset and (s := _ComponentFn(run.reset)(c)) > 1:
        return fail(_CS_RESET, s)
    s = _SetupExperimentFn(run.setup_experiment)(c, run.tolerance_defined, run.tolerance,
                                                 0.0, 1, run.stop)
    if s > 1:
        return fail(_CS_SETUP_EXPERIMENT, s)
    for g in range(run.n_sets):
        s = _ValuesFn(run.set[g])(c, run.set_vrs[g], run.set_counts[g], run.set_values[g])
        if s > 1:
            return fail(_CS_SET, s, g)
    if (s := _ComponentFn(run.enter_initialization_mode)(c)) > 1:
        return fail(_CS_ENTER_INITIALIZATION_MODE, s)
    if (s := _ComponentFn(run.exit_initialization_mode)(c)) > 1:
        return fail(_CS_EXIT_INITIALIZATION_MODE, s)
    getters = [(_ValuesFn(run.get[g]), run.vrs[g], run.counts[g], run.tables[g],
                run.row_bytes[g]) for g in range(run.n_groups)]
    do_step, times = _DoStepFn(run.do_step), run.times
    for k in range(-1, run.n_steps):
        if k >= 0:
            s = do_step(c, times[k], times[k + 1] - times[k], 1)
            if s > 1:              # fmi2Discard, fmi2Error, fmi2Fatal
                return fail(_CS_DO_STEP, s, k)
        for get, vrs, n, table, stride in getters:
            if (s := get(c, vrs, n, table + (k + 1) * stride)) > 1:
                return fail(_CS_GET, s, k + 1)
    if (s := _ComponentFn(run.terminate)(c)) > 1:
        return fail(_CS_TERMINATE, s)
    return _CS_OK


def as_array(result, names):
    """Columns of a structured result as a 2-D float array (time x names)."""
    return np.column_stack([result[n] for n in names])
