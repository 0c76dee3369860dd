"""Run one FMU many times through fmpy, cheaply.

The FMU is unzipped, its modelDescription parsed and one instance created
once; each `simulate` call then resets the instance, sets the design, and
integrates.  A failed simulation raises `SimulationError`, a recoverable
error that carries the FMU's own log messages, so an optimiser can treat
the design as a bad point and go on.
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np


class SimulationError(RuntimeError):
    """The FMU could not simulate this design (its log says why)."""

    def __init__(self, message, log=()):
        self.log = list(log)
        detail = "; ".join(m for _, m in self.log if m)
        super().__init__(f"{message}: {detail}" if detail else message)


PATHS = ("me", "cs-dopri", "cs-rosenbrock", "auto")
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
        self._tmp = tempfile.mkdtemp(prefix="fmurunner_")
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
        self._plans = {}            # Co-Simulation run plans by (outputs, grid)
        self._raw = None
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
        import fmpy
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
        import fmpy
        if interface == "me":
            return self.fmu
        if self._slave is None:
            self._slave = fmpy.instantiate_fmu(self.unzipdir, self.model_description,
                                               fmi_type="CoSimulation", logger=self._logger)
        return self._slave

    def _run(self, path, parameters, outputs, rtol, stop, interval, solver, step_size):
        import fmpy
        interface = "me" if path == "me" else "cs"
        fmu = self._instance(interface)
        if not self._fresh[interface]:
            fmu.reset()
        self._fresh[interface] = False
        self._log.clear()
        start_values = dict(parameters)
        if interface == "cs":
            start_values["cs_solver"] = 1 if path == "cs-dopri" else 2
        if interface == "cs" and step_size is None:
            return self._run_co_simulation(fmu, path, start_values, outputs, rtol, stop,
                                           interval)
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

    def _set_start_values(self, fmu, values):
        """Parameters by value reference, one fmi2Set* call per type (fmpy's
        apply_start_values walks every model variable on every run)."""
        groups = {}
        for name, value in values.items():
            v = self.variables[name]
            groups.setdefault(v.type, ([], []))
            groups[v.type][0].append(v.valueReference)
            groups[v.type][1].append(value)
        for typ, (vrs, vals) in groups.items():
            if typ == "Real":
                fmu.setReal(vrs, [float(x) for x in vals])
            elif typ == "Boolean":
                fmu.setBoolean(vrs, [bool(x) for x in vals])
            elif typ == "String":
                fmu.setString(vrs, [str(x) for x in vals])
            else:
                fmu.setInteger(vrs, [int(x) for x in vals])

    def _raw_calls(self, fmu):
        """fmi2DoStep / fmi2GetReal / fmi2GetInteger / fmi2GetBoolean as bare ctypes
        prototypes on plain addresses: fmpy's checked wrappers cost several
        microseconds a call, more than a small model's integration between two
        communication points."""
        import ctypes
        if self._raw is None:
            def proto(name, *argtypes):
                address = ctypes.cast(getattr(fmu.dll, name), ctypes.c_void_p).value
                return ctypes.CFUNCTYPE(ctypes.c_int, *argtypes)(address)
            vp, sz = ctypes.c_void_p, ctypes.c_size_t
            self._raw = {"address": {n: ctypes.cast(getattr(fmu.dll, f"fmi2{n}"), vp).value
                                     for n in ("DoStep", "GetReal", "GetInteger",
                                               "GetBoolean")},
                         "DoStep": proto("fmi2DoStep", vp, ctypes.c_double, ctypes.c_double,
                                         ctypes.c_int),
                         "Real": proto("fmi2GetReal", vp, vp, sz, vp),
                         "Integer": proto("fmi2GetInteger", vp, vp, sz, vp),
                         "Boolean": proto("fmi2GetBoolean", vp, vp, sz, vp)}
        return self._raw

    def _plan(self, names, n_points, stop):
        """What a Co-Simulation run with these outputs and grid needs besides the
        results, built once and cached: the time grid, the value references and
        the ctypes arguments of the C loop.  One table holds time and every Real
        output (the C loop writes its columns 1.. in place, and the result is a
        zero-copy structured view of it); Integer and Boolean outputs get tables
        of their own."""
        import ctypes
        key = (tuple(names), n_points, stop)
        plan = self._plans.get(key)
        if plan is not None:
            return plan
        raw = self._raw_calls(self._slave)
        groups = {}
        for k, n in enumerate(names):
            v = self.variables[n]
            kind = "Real" if v.type == "Real" else ("Boolean" if v.type == "Boolean"
                                                     else "Integer")
            groups.setdefault(kind, []).append((k, v.valueReference))
        kinds = sorted(groups, key=lambda k: k != "Real")      # Real first
        vrs = [np.array([vr for _, vr in groups[k]], dtype=np.uint32) for k in kinds]
        cols = [[c for c, _ in groups[k]] for k in kinds]
        n_real = len(groups.get("Real", []))
        vp = ctypes.c_void_p
        n_g = len(kinds)
        plan = {
            "times": np.linspace(0.0, stop, n_points + 1),
            "kinds": kinds, "vrs": vrs, "cols": cols, "n_real": n_real,
            "get": (vp * n_g)(*[raw["address"]["Get" + k] for k in kinds]),
            "vr_ptrs": (vp * n_g)(*[v.ctypes.data for v in vrs]),
            "counts": (ctypes.c_size_t * n_g)(*[len(c) for c in cols]),
            "row_bytes": (ctypes.c_size_t * n_g)(*[
                8 * (1 + n_real) if k == "Real" else 4 * len(c) for k, c in zip(kinds, cols)]),
            "dtype": np.dtype([("time", np.float64)] +
                              [(names[c], np.float64) for c in cols[0]] if n_real else
                              [("time", np.float64)]),
        }
        if len(self._plans) > 32:
            self._plans.clear()
        self._plans[key] = plan
        return plan

    def _run_co_simulation(self, fmu, path, start_values, outputs, rtol, stop, interval):
        """The Co-Simulation run loop, lean: per communication point one fmi2DoStep
        and one fmi2GetReal (per variable type) that writes straight into the
        result table; in C (optimizer/native/cs_loop.c) where it can be compiled,
        else in Python.  fmpy's general loop (inputs, recorder, step callbacks)
        costs ~12 us a point, this one ~2 us in Python and ~0.3 us in C, against a
        small model's integration between two points of ~1 us."""
        import ctypes
        from . import native
        names = list(outputs) if outputs is not None else [
            v.name for v in self.model_description.modelVariables if v.causality == "output"]
        raw = self._raw_calls(fmu)
        n_points = max(1, int(round(stop / interval)))
        plan = self._plan(names, n_points, stop)
        times = plan["times"]
        # the tables of this run: [time | Real outputs], then one per other type
        real = np.empty((n_points + 1, 1 + plan["n_real"]))
        real[:, 0] = times
        other_cols = plan["cols"][1:] if plan["n_real"] else plan["cols"]
        others = [np.empty((n_points + 1, len(c)), dtype=np.int32) for c in other_cols]
        addresses = ([real.ctypes.data + 8] if plan["n_real"] else []) + \
            [t.ctypes.data for t in others]
        component = fmu.component

        def failed(what):
            return SimulationError(f"simulation of {self.path.name} ({path}) failed ({what})",
                                   [m for m in self._log if m[0] >= 3])
        try:
            fmu.setupExperiment(tolerance=rtol, startTime=0.0, stopTime=stop)
            self._set_start_values(fmu, start_values)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
        except Exception as exc:   # fmpy raises FMICallException for failed FMI calls
            raise failed(exc) from None
        loop = native.cs_loop()
        n_g = len(plan["kinds"])
        if loop is not None:
            status, what = ctypes.c_int(0), ctypes.c_int(0)
            outs = (ctypes.c_void_p * n_g)(*addresses)
            row = loop(component, raw["address"]["DoStep"], times.ctypes.data, n_points, n_g,
                       plan["get"], plan["vr_ptrs"], plan["counts"], plan["row_bytes"], outs,
                       ctypes.byref(status), ctypes.byref(what))
            if row >= 0:
                where = (f"fmi2DoStep from t={times[row]:g}" if what.value == 0 else
                         f"fmi2Get* at t={times[row]:g}")
                raise failed(f"{where} returned status {status.value}")
        else:
            getters = [(raw[k], plan["vr_ptrs"][g], plan["counts"][g], addresses[g],
                        plan["row_bytes"][g]) for g, k in enumerate(plan["kinds"])]

            def record(row):
                for get, vrs, n, table, stride in getters:
                    if get(component, vrs, n, table + row * stride) > 1:
                        raise failed(f"fmi2Get* at t={times[row]:g} returned an error")
            record(0)
            do_step = raw["DoStep"]
            for k in range(n_points):
                status = do_step(component, times[k], times[k + 1] - times[k], 1)
                if status > 1:         # fmi2Discard, fmi2Error, fmi2Fatal
                    raise failed(f"fmi2DoStep from t={times[k]:g} returned status {status}")
                record(k + 1)
        fmu.terminate()
        if not others:                 # all Real: the table is the result
            return real.view(plan["dtype"]).reshape(-1)
        result = np.empty(n_points + 1, dtype=[("time", np.float64)] +
                          [(n, np.float64) for n in names])
        result["time"] = times
        if plan["n_real"]:
            for j, c in enumerate(plan["cols"][0]):
                result[names[c]] = real[:, 1 + j]
        for table, cols in zip(others, other_cols):
            for j, c in enumerate(cols):
                result[names[c]] = table[:, j]
        return result

    def describe_last_path(self):
        return {"me": "Model Exchange, fmpy " + self.solver,
                "cs-dopri": "Co-Simulation, embedded Dormand-Prince 5(4)",
                "cs-rosenbrock": "Co-Simulation, embedded Rosenbrock-W ROS34PW2",
                None: "none yet"}[self.last_path]

    def close(self):
        if self.fmu is not None:
            try:
                self.fmu.freeInstance()
                if self._slave is not None:
                    self._slave.freeInstance()
            finally:
                self.fmu = self._slave = None
                shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def as_array(result, names):
    """Columns of a structured result as a 2-D float array (time x names)."""
    return np.column_stack([result[n] for n in names])
