"""Run one FMU many times through fmpy, cheaply.

The FMU is unzipped, its modelDescription parsed and one instance created
once; each `simulate` call then resets the instance, sets the design, and
integrates.  A failed simulation raises `SimulationError`, a recoverable
error that carries the FMU's own log messages, so an optimiser can treat
the design as a bad point and go on.
"""
from __future__ import annotations

import collections
import ctypes
import math
import numbers
import shutil
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from multiprocessing import util as _mp_util
from pathlib import Path

import numpy as np

from . import native

__all__ = ["FMURunner", "SimulationError", "SimulationBudgetError", "StepLimitError",
           "StiffnessError", "StepSizeError", "ModelEvaluationError", "InitializationError",
           "InvalidSettingError", "FMUFileError", "check_relative_tolerance",
           "extraction_folder", "as_array", "integer_range", "check_integer_value",
           "INT32_RANGE"]


def extraction_folder(owner, prefix):
    """A temporary folder for an object's unzipped FMU, and the callable that removes it.

    The folder is removed once: by the callable, when `owner` is garbage
    collected, or when the process exits (also a multiprocessing worker, which
    leaves through os._exit without running atexit handlers; only
    multiprocessing's own finalizers run there).

    Parameters
    ----------
    owner : object
        The object the folder belongs to (its lifetime bounds the folder's).
    prefix : str
        The prefix of the folder's name.

    Returns
    -------
    tuple
        (path of the folder as str, a callable that removes it).
    """
    folder = tempfile.mkdtemp(prefix=prefix)
    return folder, _mp_util.Finalize(owner, shutil.rmtree, args=(folder,),
                                     kwargs={"ignore_errors": True}, exitpriority=0)


class SimulationError(RuntimeError):
    """The FMU could not simulate this design; the message carries the FMU's log.

    A recoverable failure: an optimiser treats the design as a bad point and
    goes on.

    Parameters
    ----------
    message : str
        What failed.
    log : sequence of (int, str), optional
        The FMU's log messages as (status, text); kept as the attribute ``log``
        and appended to the message.

    Examples
    --------
    >>> str(SimulationError("simulation failed", [(3, "parameter L = -1 is not allowed")]))
    'simulation failed: parameter L = -1 is not allowed'
    """

    def __init__(self, message, log=()):
        self.log = list(log)
        detail = "; ".join(m for _, m in self.log if m)
        super().__init__(f"{message}: {detail}" if detail else message)


class SimulationBudgetError(SimulationError):
    """The run's budget was exhausted: a bad point, and no other path is tried.

    The budget is the runner's or the call's ``max_wall_time``, or the FMU's
    ``cs_max_total_steps`` or ``cs_max_wall_time``.
    """


class StepLimitError(SimulationError):
    """An embedded solver reached its step limit before the communication point.

    ``cs_max_steps`` per communication step, and the steps were not limited by
    the method's stability: the tolerance is tight for this motion, or the
    motion fast; an implicit method would not step further.  The FMU's
    ``cs_failure`` is step_limit.
    """


class StiffnessError(StepLimitError):
    """The explicit method reached its step limit, its steps limited by its stability.

    Its stiffness detection (as Hairer's dopri5 and dop853) found h |lambda| at
    the stability boundary: an implicit method (``cs-rosenbrock``, or Model
    Exchange with CVode) steps past that limit.  The FMU's ``cs_failure`` is
    stiff.
    """


class StepSizeError(SimulationError):
    """An embedded solver's step size fell below rounding.

    The error estimate stayed above the tolerance, or the derivatives were not
    finite for every step tried (a singularity, a discontinuity).  The FMU's
    ``cs_failure`` is step_size.
    """


class ModelEvaluationError(SimulationError):
    """The model could not be evaluated during the run.

    A singular KKT matrix or configuration, a failed Newton solve of the
    minimal form, ...; the FMU's log says where.  The FMU's ``cs_failure`` is
    model, or a Model Exchange call failed.
    """


class InitializationError(SimulationError):
    """The FMU refused to initialise at this design.

    A parameter out of its allowed range, or no consistent initial state
    (fmi2EnterInitializationMode or fmi2ExitInitializationMode failed).
    """


class InvalidSettingError(SimulationError):
    """The FMU refused a value before the run: a setting to change, not a bad design.

    A start value (fmi2Set*), the experiment's setup (fmi2SetupExperiment, e.g.
    its tolerance), or an embedded solver that this FMU does not have.
    """


# cs_failure (CoSimulationFailure of the FMUs' modelDescription.xml) -> the error
_CS_FAILURE_ERRORS = {1: StepLimitError, 2: StiffnessError, 3: StepSizeError,
                      4: SimulationBudgetError, 5: ModelEvaluationError}


class FMUFileError(ValueError):
    """The .fmu file cannot be used; the message names the file and what is wrong.

    Not a zip archive, no or a broken modelDescription.xml, no binary for this
    platform, a binary that does not load or does not instantiate.
    """


def check_relative_tolerance(value, what="relative_tolerance"):
    """Check a relative tolerance: a finite number with 0 < value < 1.

    Parameters
    ----------
    value : float or str or None
        The tolerance; None stays None (the default of the caller).
    what : str, optional
        The name used in the message (default "relative_tolerance").

    Returns
    -------
    float or None
        The value as a float.

    Raises
    ------
    ValueError
        Saying what is allowed, if it is not a number or out of range.

    Examples
    --------
    >>> check_relative_tolerance("1e-8")
    1e-08
    >>> check_relative_tolerance(2.0, "--tolerance")
    Traceback (most recent call last):
    ...
    ValueError: --tolerance = 2.0 is not allowed: it must be a relative tolerance, 0 < ...
    """
    if value is None:
        return None
    try:
        rtol = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} = {value!r} is not a number") from None
    if not (math.isfinite(rtol) and 0.0 < rtol < 1.0):
        raise ValueError(f"{what} = {value!r} is not allowed: it must be a relative "
                         f"tolerance, 0 < {what} < 1 (e.g. 1e-8)")
    return rtol


# fmi2Integer is a C int: 32 bits on every platform FMI 2.0 runs on
INT32_RANGE = (-2**31, 2**31 - 1)


def integer_range(variable):
    """What an Integer or Enumeration variable may be set to.

    Parameters
    ----------
    variable : fmpy.model_description.ScalarVariable
        An Integer or Enumeration variable.

    Returns
    -------
    tuple
        (lowest, highest, items): the bounds, from the variable's (or its
        declared type's) min and max where the modelDescription gives them,
        else those of a 32-bit fmi2Integer; items is {value: name} of an
        Enumeration's items (then the only values allowed), else None.
    """
    declared = getattr(variable, "declaredType", None)
    lowest, highest = INT32_RANGE
    for source in (declared, variable):
        for attribute in ("min", "max"):
            bound = getattr(source, attribute, None)
            try:
                bound = int(bound)
            except (TypeError, ValueError):
                continue
            if attribute == "min":
                lowest = max(lowest, bound)
            else:
                highest = min(highest, bound)
    items = None
    if variable.type == "Enumeration" and getattr(declared, "items", None):
        items = {int(item.value): item.name for item in declared.items}
    return lowest, highest, items


def check_integer_value(name, value, allowed):
    """Check a value for an Integer or Enumeration variable and return it as an int.

    fmi2SetInteger takes a 32-bit int: without this check 2.9 would become 2
    and 4294967298 would wrap to 2, silently another setting.

    Parameters
    ----------
    name : str
        The variable's name, for the message.
    value : object
        The value given: an int, or a float with an integral value.
    allowed : tuple
        `integer_range` of the variable.

    Returns
    -------
    int

    Raises
    ------
    ValueError
        Naming the variable, the value and what is allowed: not a number, not
        an integer (2.9, nan, inf), out of the range, or not an item.

    Examples
    --------
    >>> check_integer_value("cs_max_steps", 5000.0, (1, 2**31 - 1, None))
    5000
    >>> check_integer_value("cs_solver", 2.9, (-2**31, 2**31 - 1, {1: "DormandPrince", 2: "Rosenbrock"}))
    Traceback (most recent call last):
    ...
    ValueError: parameter cs_solver = 2.9 is not allowed: it must be one of 1 (DormandPrince), 2 (Rosenbrock)
    """
    lowest, highest, items = allowed
    if items:
        rule = "one of " + ", ".join(f"{v} ({n})" for v, n in sorted(items.items()))
    else:
        rule = f"an integer in {lowest}..{highest}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"parameter {name} = {value!r} is not allowed: it is not a number; "
                         f"it must be {rule}")
    if isinstance(value, numbers.Integral):
        integer = int(value)
    elif math.isfinite(value) and float(value).is_integer():
        integer = int(value)
    else:
        raise ValueError(f"parameter {name} = {value!r} is not allowed: it must be {rule}")
    if not lowest <= integer <= highest or (items and integer not in items):
        raise ValueError(f"parameter {name} = {value!r} is not allowed: it must be {rule}")
    return integer


def _check_budget(value, what="max_wall_time"):
    if value is None:
        return None
    try:
        seconds = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} = {value!r} is not a number of seconds") from None
    if not (math.isfinite(seconds) and seconds > 0.0):
        raise ValueError(f"{what} = {value!r} is not allowed: it must be a positive, "
                         f"finite number of seconds (None: no limit)")
    return seconds


# fmpy's CVode calls the FMU from ctypes callbacks; a failed call there raises
# in the callback, which Python can only print ("Exception ignored on calling
# ctypes callback function" with a traceback) before CVode reports the failure.
# The FMU's message is in the runner's log and the SimulationError, so while the
# runner drives fmpy these are dropped; any other unraisable exception is not.
_hook_lock = threading.Lock()
_hook_users = 0
_saved_hook = None


def _from_fmpy_callback(unraisable):
    from fmpy.fmi1 import FMICallException
    return isinstance(unraisable.exc_value, FMICallException)


def _quiet_hook(unraisable):
    if not _from_fmpy_callback(unraisable):
        (_saved_hook or sys.__unraisablehook__)(unraisable)


@contextmanager
def _quiet_fmpy_callbacks():
    global _hook_users, _saved_hook
    with _hook_lock:
        if _hook_users == 0:
            _saved_hook = sys.unraisablehook
            sys.unraisablehook = _quiet_hook
        _hook_users += 1
    try:
        yield
    finally:
        with _hook_lock:
            _hook_users -= 1
            if _hook_users == 0:
                sys.unraisablehook = _saved_hook
                _saved_hook = None


# the embedded solvers' counters that `FMURunner.solver_statistics` reads
SOLVER_STATISTICS = ("cs_steps", "cs_rejected_steps", "cs_rhs_evaluations",
                     "cs_jacobian_evaluations", "cs_lu_decompositions",
                     "cs_stability_limited_steps")
PATHS = ("me", "cs-dopri", "cs-rosenbrock", "cs-dop853", "cs-adams", "cs", "auto")
# the paths on this generator's embedded solvers: their cs_solver value
EMBEDDED_SOLVERS = {"cs-dopri": 1, "cs-rosenbrock": 2, "cs-dop853": 3, "cs-adams": 4}
# each path's item of the FMU's cs_solver enumeration (an FMU generated before
# a method existed does not list it)
_EMBEDDED_SOLVER_ITEMS = {"cs-dopri": "DormandPrince", "cs-rosenbrock": "Rosenbrock",
                          "cs-dop853": "DOP853", "cs-adams": "Adams"}
# `auto` integrates with DOP853 instead of Dormand-Prince 5(4) at this relative
# tolerance and below: where, at the same tolerance, it is the faster of the two on
# every shipped mechanism (benchmarks/work_precision.py; the double slider and the
# chains cross over by 1e-6, the stability-limited maximal loader between 1e-8
# and 1e-10)
AUTO_DOP853_BELOW = 1e-9
# `auto` gives the explicit method this many step attempts; past them it takes
# the Rosenbrock method if the explicit one detected stiffness, else it runs the
# explicit one again without the cap (a stiff design took Dormand-Prince 5
# million steps, 10 s, where Rosenbrock needed 7 ms)
AUTO_EXPLICIT_STEPS = 100_000
# What the optimiser's studies, problems and sweeps use unless told otherwise: the
# FMU's own solvers, all in C.  At the same rtol they are also the more accurate
# path: their max error norm holds the cost J and every gradient entry to the
# tolerance, where CVode's RMS norm over ~100 states let J of the double-slider
# optimum (~1e-7) be ~1e-6 relative off at rtol 1e-10.
OPTIMISER_PATH = "auto"
# the FMI calls whose failure means the FMU refused a setting, or the design at
# initialisation; any other failed call is a failure of the run itself
_SETTING_CALLS = ("fmi2Set", "fmi2SetupExperiment")
_INITIALIZATION_CALLS = ("fmi2EnterInitializationMode", "fmi2ExitInitializationMode")


def _stop_time_parameter(unzipdir, parameters):
    """The parameter this generator's FMUs name as their stop time (a vendor
    annotation, e.g. tf), if the FMU has one."""
    import xml.etree.ElementTree as ET
    try:
        root = ET.parse(Path(unzipdir) / "modelDescription.xml").getroot()
    except (OSError, ET.ParseError):
        return None
    # <Tool><Experiment><StopTime/> (older FMUs: <Tool><StopTime/>)
    node = root.find("VendorAnnotations/Tool[@name='codesign-fmi']//StopTime")
    name = node.get("parameter") if node is not None else None
    return name if name in parameters else None


class FMURunner:
    """One FMU instance, reused for every simulation.

    The FMU is unzipped, its model description read and one instance created
    once; each `simulate` resets the instance, sets the design and integrates.
    Use it as a context manager, or call `close`.

    Parameters
    ----------
    fmu_path : str or pathlib.Path
        The .fmu file (any FMI 2.0 FMU).
    solver : {"CVode", "Euler"}, optional
        fmpy's solver on the "me" path (default "CVode").
    relative_tolerance : float, optional
        The default of every run, 0 < value < 1 (None: the FMU's DefaultExperiment).
    output_interval : float, optional
        The default output interval in s (None: stop time / 500).
    path : {"me", "cs-dopri", "cs-rosenbrock", "cs-dop853", "cs-adams", "cs", "auto"}, optional
        How to simulate (default None: "me" for an FMU with Model Exchange, else
        "auto", which takes the FMU's Co-Simulation):

        - "me": Model Exchange, integrated by fmpy (`solver`);
        - "cs-dopri": Co-Simulation, the FMU's embedded Dormand-Prince 5(4), all in C;
        - "cs-rosenbrock": Co-Simulation, the FMU's embedded Rosenbrock-W (stiff problems);
        - "cs-dop853": Co-Simulation, the FMU's embedded DOP853 of order 8 (tight
          tolerances on non-stiff models);
        - "cs-adams": Co-Simulation, the FMU's embedded Adams method of variable
          order (the fewest right-hand sides on small non-stiff models; it does
          not detect stiffness);
        - "cs": Co-Simulation with the FMU's own solver, for any FMU;
        - "auto": the fastest that meets the tolerance: cs-dopri (cs-dop853 at
          tolerances up to AUTO_DOP853_BELOW); if it detects stiffness
          (`StiffnessError`) cs-rosenbrock, and if a solver gives up otherwise
          (`StepLimitError`, `StepSizeError`) me; for an FMU without this
          generator's embedded solvers, me (or cs without Model Exchange).

        `last_path` says which one the last simulation used.
    max_wall_time : float, optional
        The budget of one `simulate` call in s, over all the paths it tries
        (None: no limit); when it is spent the run fails with a
        `SimulationBudgetError`.  On the embedded solvers the FMU enforces it
        between steps, on Model Exchange the runner between output points.

    Attributes
    ----------
    variables : dict
        {name: fmpy ScalarVariable} of every model variable.
    parameters : dict
        The variables of causality "parameter".
    design_variables : dict
        The parameters with min, max and nominal: the ones a study can optimise.
    model_description : fmpy.model_description.ModelDescription
        The FMU's model description.
    last_path : str or None
        The path of the last simulation.
    simulations : int
        The `simulate` calls so far.

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    FMUFileError
        If the file is not a usable FMU.
    ValueError
        If the path is unknown or the FMU lacks the interface it needs.

    Examples
    --------
    >>> runner = FMURunner(fmu_path, path="auto")
    >>> res = runner.simulate({"L": 1.2}, outputs=["J", "d(J)/d(L)"])
    >>> res.dtype.names, len(res), runner.last_path
    (('time', 'J', 'd(J)/d(L)'), 501, 'cs-dopri')
    >>> f"J = {res['J'][-1]:.4f} m2/s, dJ/dL = {res['d(J)/d(L)'][-1]:.4f} m/s"
    'J = 0.0871 m2/s, dJ/dL = 0.4433 m/s'
    >>> try:
    ...     runner.simulate({"L": -1.0}, outputs=["J"])
    ... except SimulationError as exc:
    ...     print("a bad point:", "parameter L = -1 is not allowed" in str(exc))
    a bad point: True
    >>> runner.close()
    """

    def __init__(self, fmu_path, *, solver="CVode", relative_tolerance=None,
                 output_interval=None, path=None, max_wall_time=None):
        self.fmu = self._slave = None
        self.path = Path(fmu_path)
        if not self.path.is_file():
            raise FileNotFoundError(f"FMU {self.path} " + ("is a folder, not an FMU file (an "
                                    ".fmu is one zip archive)" if self.path.is_dir()
                                    else "does not exist"))
        if path is not None and path not in PATHS:
            raise ValueError(f"path {path!r} is unknown; allowed: {', '.join(PATHS)}")
        relative_tolerance = check_relative_tolerance(relative_tolerance)
        self._max_wall_time = _check_budget(max_wall_time)
        self._tmp, self._remove_tmp = extraction_folder(self, "fmurunner_")
        try:
            self._load(path)
        except BaseException:
            self.close()
            raise
        self.solver = solver
        self.relative_tolerance = relative_tolerance
        self.output_interval = output_interval
        self.path_choice = self._default_path(path)
        self.last_path = None
        self._last_interface = None   # of the last run tried (solver_statistics)
        self._budget = None         # max_wall_time of the current run
        self._fresh = {"me": True, "cs": True}
        self._plans = {}            # Co-Simulation run plans by (inputs, outputs, grid)
        self._checked = {}          # simulate's settings already checked (_repeat_key)
        self._addresses = None      # FMI function addresses of the Co-Simulation instance
        self.simulations = 0

    def _load(self, path):
        """Unzip, read the model description and instantiate, each failure as an
        FMUFileError that says which file and what is wrong."""
        import zipfile
        import zlib

        import fmpy
        name = self.path
        try:
            with zipfile.ZipFile(self.path) as zf:
                if "modelDescription.xml" not in zf.namelist():
                    raise FMUFileError(f"{name} is not an FMU: the archive has no "
                                       f"modelDescription.xml")
            self.unzipdir = fmpy.extract(str(self.path), unzipdir=self._tmp)
        except (zipfile.BadZipFile, EOFError, zipfile.LargeZipFile, zlib.error) as exc:
            if self.path.stat().st_size == 0:
                raise FMUFileError(f"{name} is not an FMU: an empty file") from None
            raise FMUFileError(f"{name} is not an FMU: the zip archive is truncated or "
                               f"corrupted ({exc})") from None
        try:
            self.model_description = fmpy.read_model_description(self.unzipdir)
        except Exception as exc:   # lxml's XMLSyntaxError, fmpy's validation Exceptions
            raise FMUFileError(f"{name}: modelDescription.xml cannot be read: "
                               f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
        self.has_model_exchange = self.model_description.modelExchange is not None
        self.has_co_simulation = self.model_description.coSimulation is not None
        if not (self.has_model_exchange or self.has_co_simulation):
            raise FMUFileError(f"{name} declares neither Model Exchange nor Co-Simulation")
        self.variables = {v.name: v for v in self.model_description.modelVariables}
        self.parameters = {v.name: v for v in self.model_description.modelVariables
                           if v.causality == "parameter"}
        self.stop_time_parameter = _stop_time_parameter(self.unzipdir, self.parameters)
        # what each Integer and Enumeration parameter may be set to (simulate checks)
        self._integer_parameters = {n: integer_range(v) for n, v in self.parameters.items()
                                    if v.type in ("Integer", "Enumeration")}
        self.design_variables = {n: v for n, v in self.parameters.items()
                                 if v.min is not None and v.max is not None
                                 and v.nominal is not None}
        self._log = []
        self._callbacks = self._make_logger()    # must outlive the instances
        self.has_embedded_solvers = self.has_co_simulation and "cs_solver" in self.variables
        self.embedded_solver_names = _enumeration_items(self.model_description, "cs_solver")
        # the Rosenbrock method needs the generated state Jacobian, which the FMUs
        # that have it declare as directional derivatives (the minimal form has none)
        self.has_rosenbrock = (self.has_embedded_solvers and "Rosenbrock" in
                               self.embedded_solver_names and
                               bool(self.model_description.coSimulation.providesDirectionalDerivative))
        self._check_path(path)
        # instantiate now, so that a broken binary is an error here and not in a run
        if self.has_model_exchange:
            self.fmu = self._instantiate("ModelExchange")
        else:
            self._slave = self._instantiate("CoSimulation")

    def _default_path(self, path):
        """The path `path=None` stands for: Model Exchange through fmpy where the
        FMU has it (the former default, so that its results do not change), else
        auto, which takes a Co-Simulation-only FMU's own solver (or the
        generator's embedded ones)."""
        if path is not None:
            return path
        return "me" if self.has_model_exchange else "auto"

    def _check_path(self, path):
        path = self._default_path(path)
        if path not in PATHS:
            raise ValueError(f"path {path!r} is unknown; allowed: {', '.join(PATHS)}")
        if path in EMBEDDED_SOLVERS and not self.has_embedded_solvers:
            raise ValueError(f"path {path!r}: {self.path.name} has no embedded solvers "
                             f"(no Co-Simulation interface with cs_solver); use 'me', 'cs' "
                             f"or 'auto'")
        if (path in EMBEDDED_SOLVERS and self.embedded_solver_names
                and _EMBEDDED_SOLVER_ITEMS[path] not in self.embedded_solver_names):
            raise ValueError(f"path {path!r}: the cs_solver of {self.path.name} has no "
                             f"{_EMBEDDED_SOLVER_ITEMS[path]} (it offers "
                             f"{', '.join(self.embedded_solver_names)}; regenerate the FMU "
                             f"for the others)")
        if path == "cs" and not self.has_co_simulation:
            raise ValueError(f"path 'cs': {self.path.name} has no Co-Simulation interface")
        if path == "me" and not self.has_model_exchange:
            raise ValueError(f"path 'me': {self.path.name} has no Model Exchange interface")

    def _check_binary(self, fmi_type):
        """A truncated ELF binary makes the dynamic loader fault (SIGBUS) instead of
        failing: check that its headers and loadable segments lie within the file.
        (Only the file's integrity: the binary itself is trusted code.)"""
        import struct
        iface = (self.model_description.coSimulation if fmi_type == "CoSimulation"
                 else self.model_description.modelExchange)
        from fmpy import platform as fmpy_platform, sharedLibraryExtension
        library = Path(self.unzipdir, "binaries", fmpy_platform,
                       iface.modelIdentifier + sharedLibraryExtension)
        if not library.is_file():
            return                       # fmpy says it is missing
        data = library.read_bytes()
        if data[:4] != b"\x7fELF":
            return
        where = f"{library.relative_to(self.unzipdir).as_posix()}"
        bad = FMUFileError(f"{self.path}: its binary {where} is truncated or corrupted "
                           f"({len(data)} bytes)")
        if len(data) < 64 or data[4] != 2 or data[5] != 1:     # 64-bit little-endian only
            if len(data) < 64:
                raise bad
            return
        phoff, shoff = struct.unpack_from("<QQ", data, 32)
        phentsize, phnum, shentsize, shnum = struct.unpack_from("<HHHH", data, 54)
        if phoff + phentsize * phnum > len(data) or shoff + shentsize * shnum > len(data):
            raise bad
        for k in range(phnum):
            p_type, _, p_offset = struct.unpack_from("<IIQ", data, phoff + k * phentsize)
            (p_filesz,) = struct.unpack_from("<Q", data, phoff + k * phentsize + 32)
            if p_type == 1 and p_offset + p_filesz > len(data):      # PT_LOAD
                raise bad

    def _instantiate(self, fmi_type):
        """An instance of the unzipped FMU; a binary that is missing, does not
        load or refuses to instantiate is an FMUFileError."""
        import os
        self._log.clear()
        self._check_binary(fmi_type)
        cwd = os.getcwd()
        from fmpy.fmi2 import FMU2Model, FMU2Slave
        iface = (self.model_description.coSimulation if fmi_type == "CoSimulation"
                 else self.model_description.modelExchange)
        try:
            fmu = (FMU2Slave if fmi_type == "CoSimulation" else FMU2Model)(
                guid=self.model_description.guid, unzipDirectory=self.unzipdir,
                modelIdentifier=iface.modelIdentifier, instanceName=self.path.stem)
            fmu.instantiate(callbacks=self._callbacks)
            return fmu
        except OSError as exc:    # ctypes: not a shared library, or the wrong one
            raise FMUFileError(f"{self.path}: its binary cannot be loaded: {exc}") from None
        except Exception as exc:  # fmpy: "Cannot find shared library ...", "Failed to instantiate"
            text = str(exc)
            inside = lambda p: Path(p).relative_to(self.unzipdir).as_posix() \
                if Path(p).is_relative_to(self.unzipdir) else p        # noqa: E731
            if "Cannot find shared library" in text:
                library = text.split("Cannot find shared library", 1)[1].strip(" .")
                raise FMUFileError(f"{self.path} has no binary for this platform: "
                                   f"{inside(library)} is missing") from None
            if "Failed to load shared library" in text:
                library = text.split("Failed to load shared library", 1)[1].split()[0].rstrip(".")
                reason = text.rsplit(": ", 1)[-1]
                raise FMUFileError(f"{self.path}: its binary {inside(library)} cannot be "
                                   f"loaded ({reason})") from None
            log = "; ".join(m for _, m in self._log if m)
            raise FMUFileError(f"{self.path}: fmi2Instantiate ({fmi_type}) failed: "
                               f"{log or text}") from None
        finally:
            os.chdir(cwd)    # fmpy stays in the binary's folder if loading it fails

    def _make_logger(self):
        """The FMI logger of this runner's instances, as its own callbacks struct.
        fmpy's instantiate_fmu(logger=...) routes the messages of every FMU through
        one global proxy: with two runners in a process the messages of one would
        land in the other's log, and once that runner is gone a message of any FMU
        would call a freed callback (a segmentation fault).  The FMU passes each
        message formatted, with '%' doubled for printf-like loggers."""
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        log = self._log

        def logger(component, instance_name, status, category, message):
            text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
            log.append((int(status), text.replace("%%", "%")))
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        return callbacks

    @property
    def default_experiment(self):
        """The FMU's DefaultExperiment (fmpy's object; None if it declares none)."""
        return self.model_description.defaultExperiment

    def sensitivity_names(self, variable, design_variables=None):
        """The names of the sensitivity outputs of a variable.

        Parameters
        ----------
        variable : str
            A state or output.
        design_variables : list of str, optional
            The parameters (default: every design variable of the FMU).

        Returns
        -------
        list of str
            ``d(variable)/d(p)`` for each p (whether or not the FMU has them).

        Examples
        --------
        >>> with FMURunner(fmu_path) as runner:
        ...     runner.sensitivity_names("J", ["L", "k"])
        ['d(J)/d(L)', 'd(J)/d(k)']
        """
        names = design_variables or list(self.design_variables)
        return [f"d({variable})/d({p})" for p in names]

    def steps_independent_of_the_grid(self, path=None):
        """Whether the solver's steps on a path do not depend on the output grid.

        True on this generator's embedded solvers, which interpolate at
        communication points: a run that needs only end values may then take a
        single communication step.  Not so for fmpy's CVode, nor for another
        FMU's own Co-Simulation.

        Parameters
        ----------
        path : str, optional
            A path (default: the runner's).

        Returns
        -------
        bool
        """
        choice = path or self.path_choice
        return self.has_embedded_solvers and (choice in EMBEDDED_SOLVERS or choice == "auto")

    def missing(self, names):
        """The names that are not variables of the FMU, in order and once each.

        Parameters
        ----------
        names : iterable of str
            Variable names.

        Returns
        -------
        list of str
        """
        return [n for n in dict.fromkeys(names) if n not in self.variables]

    def check_variables(self, names):
        """Check that the FMU has every named variable.

        Parameters
        ----------
        names : iterable of str
            Variable names.

        Raises
        ------
        KeyError
            Naming the unknown ones.
        """
        unknown = [n for n in names if n not in self.variables]
        if unknown:
            raise KeyError(f"the FMU {self.path.name} has no variable(s) {', '.join(unknown)}")

    @property
    def max_wall_time(self):
        """The budget of one `simulate` call in s (None: no limit); checked when set."""
        return self._max_wall_time

    @max_wall_time.setter
    def max_wall_time(self, value):
        """Set the budget: a positive, finite number of seconds, or None (a ValueError otherwise)."""
        self._max_wall_time = _check_budget(value)

    @property
    def stop_time(self):
        """The DefaultExperiment's stop time in s (1 s, as fmpy, where it has none)."""
        de = self.default_experiment
        return float(de.stopTime) if de is not None and de.stopTime is not None else 1.0

    def stop_time_for(self, parameters):
        """The stop time of a run with these parameter values.

        Parameters
        ----------
        parameters : dict
            The run's parameter values.

        Returns
        -------
        float
            The value given to the model's stop-time parameter (e.g. tf, named by
            this generator's FMUs), else `stop_time`.
        """
        p = self.stop_time_parameter
        return float(parameters[p]) if p is not None and p in parameters else self.stop_time

    def simulate(self, parameters=None, outputs=None, *, relative_tolerance=None,
                 stop_time=None, output_interval=None, solver=None, step_size=None,
                 path=None, max_wall_time=None):
        """Simulate once.

        Parameters
        ----------
        parameters : dict, optional
            {parameter: value} for this run (the others keep their start values).
        outputs : list of str, optional
            The variables recorded (default: fmpy's, the FMU's outputs).
        relative_tolerance : float, optional
            0 < value < 1 (default: the runner's, else the FMU's DefaultExperiment).
        stop_time : float, optional
            In s (default: `stop_time_for` the parameters).
        output_interval : float, optional
            In s (default: the runner's, else stop time / 500).
        solver : str, optional
            fmpy's solver; any other than "CVode" means the "me" path.
        step_size : float, optional
            fmpy's fixed step (Euler), or a Co-Simulation communication step
            through fmpy.
        path : str, optional
            The path of this run (default: the runner's; see the class).
        max_wall_time : float, optional
            The budget of this call in s (default: the runner's), over every path
            it tries.

        Returns
        -------
        numpy.ndarray
            fmpy's structured array: the field "time", then the outputs.

        Raises
        ------
        SimulationError
            If the FMU cannot simulate the design (its log says why); the
            subclass says why: `SimulationBudgetError` (the budget is spent),
            `StepLimitError`, `StiffnessError`, `StepSizeError` (the solver gave
            up), `ModelEvaluationError`, `InitializationError` (the design),
            `InvalidSettingError` (a value the FMU refused).
        KeyError
            If a parameter or output is not a variable of the FMU.
        ValueError
            If the tolerance, budget or path is not allowed, or an output is
            named twice.
        """
        if parameters and not self._integer_parameters.keys().isdisjoint(parameters):
            parameters = self._with_checked_integers(parameters)
        repeat = self._repeat_key(parameters, outputs, relative_tolerance, stop_time,
                                  output_interval, solver, step_size, path, max_wall_time)
        settings = self._checked.get(repeat) if repeat is not None else None
        if settings is None:
            settings = self._check_settings(parameters, outputs, relative_tolerance,
                                            stop_time, output_interval, solver, path,
                                            max_wall_time)
            if repeat is not None:      # the same settings again skip the checks
                if len(self._checked) > 32:      # (a sixth of a small model's run)
                    self._checked.clear()
                self._checked[repeat] = settings
        choice, rtol, stop, interval, budget = settings
        self._budget = budget
        parameters = parameters or {}
        deadline = time.monotonic() + budget if budget else None
        candidates = self._auto_candidates(rtol) if choice == "auto" else [choice]
        self.simulations += 1
        # auto caps the explicit method's steps, so that a stiff design costs it
        # little before the implicit method takes over
        user_cap = int(parameters.get("cs_max_total_steps") or 0)
        cap = (AUTO_EXPLICIT_STEPS if choice == "auto" and len(candidates) > 1
               and candidates[0] in ("cs-dopri", "cs-dop853") and "cs_stiff" in self.variables
               and not 0 < user_cap <= AUTO_EXPLICIT_STEPS else None)
        while True:
            candidate = candidates.pop(0)
            run_cap, cap = cap, None       # the first attempt only
            try:
                result = self._run(candidate, dict(parameters, cs_max_total_steps=run_cap)
                                   if run_cap else parameters, outputs, rtol, stop, interval,
                                   solver, step_size, deadline, budget)
            except SimulationBudgetError:
                if not run_cap or (self._cs_value("cs_steps") + self._cs_value("cs_rejected_steps")
                                   < run_cap):
                    raise            # the caller's budget: it covers every path
                # auto's cap: stiff -> the implicit method, else the explicit one
                # again without the cap
                if not self._cs_value("cs_stiff"):
                    candidates.insert(0, candidate)
                continue
            except (StiffnessError, StepLimitError, StepSizeError) as exc:
                # other failures are the design's or the settings': only a solver
                # that gave up leaves others to try
                if not isinstance(exc, StiffnessError):   # an implicit method would
                    candidates = [c for c in candidates if c != "cs-rosenbrock"]  # not help
                if not candidates:
                    raise
                continue
            self.last_path = candidate
            return result

    def _with_checked_integers(self, parameters):
        """`parameters` with the values of Integer and Enumeration parameters
        checked and made ints, on every path: a value that fmi2SetInteger's
        32-bit int would truncate or wrap is an InvalidSettingError instead."""
        checked = None
        for name, allowed in self._integer_parameters.items():
            value = parameters.get(name)
            if value is None and name not in parameters:
                continue
            lowest, highest, items = allowed
            if type(value) is int and lowest <= value <= highest and (   # the usual case
                    items is None or value in items):
                continue
            try:
                value = check_integer_value(name, value, allowed)
            except ValueError as exc:
                raise InvalidSettingError(f"simulation of {self.path.name} failed before "
                                          f"it started: {exc}") from None
            checked = checked or dict(parameters)
            checked[name] = value
        return checked or parameters

    def _check_settings(self, parameters, outputs, relative_tolerance, stop_time,
                        output_interval, solver, path, max_wall_time):
        """`simulate`'s arguments checked and resolved: (path choice, rtol, stop
        time, output interval, budget); raises what `simulate` documents."""
        relative_tolerance = check_relative_tolerance(relative_tolerance)
        budget = self._budget = _check_budget(max_wall_time) or self.max_wall_time
        parameters = parameters or {}
        unknown = [n for n in parameters if n not in self.parameters]
        if unknown:
            raise KeyError(f"{', '.join(unknown)} {'is not a parameter' if len(unknown) == 1 else 'are not parameters'} "
                           f"of {self.path.name}; parameters: {', '.join(self.parameters)}")
        if outputs is not None:
            self.check_variables(outputs)
            repeated = sorted(n for n, k in collections.Counter(outputs).items() if k > 1)
            if repeated:
                raise ValueError(f"outputs name {', '.join(repeated)} more than once: each "
                                 f"variable can be recorded once")
        de = self.default_experiment
        stop = float(stop_time if stop_time is not None else self.stop_time_for(parameters))
        if not (math.isfinite(stop) and stop > 0.0):
            if stop_time is not None:
                raise ValueError(f"stop_time = {stop_time!r} is not allowed: it must be a "
                                 f"finite time after the start time 0")
            # the stop-time parameter of this design: a bad point.  The FMU judges
            # the design first (its message names its own rule, e.g. tf > 0): an
            # initialisation without integrating, to a stop time it can reach
            self._refusal_at_initialization(parameters, rtol=relative_tolerance)
            raise InitializationError(
                f"simulation of {self.path.name} failed before it started: parameter "
                f"{self.stop_time_parameter} = {stop:g} is not allowed: it is the stop time, "
                f"which must be finite and after the start time 0")
        rtol = next((r for r in (relative_tolerance, self.relative_tolerance) if r is not None),
                    float(de.tolerance) if de and de.tolerance else None)
        interval = output_interval or self.output_interval or stop / 500
        if not (math.isfinite(interval) and interval > 0.0):
            raise ValueError(f"output_interval = {interval!r} is not allowed: it must be a "
                             f"positive, finite time in s")
        if path is not None:
            self._check_path(path)
        choice = path or self.path_choice
        if solver is not None and solver != "CVode":
            choice = "me"            # an explicit fmpy solver means Model Exchange
        return choice, rtol, stop, interval, budget

    def _repeat_key(self, parameters, outputs, relative_tolerance, stop_time,
                    output_interval, solver, step_size, path, max_wall_time):
        """The key under which `_check_settings`' result for these arguments is
        kept, or None where the checks must be made every time (the stop time
        taken from a parameter's value).  Only the names of the parameters and
        outputs count: their values are checked as the FMU takes them."""
        if parameters and self.stop_time_parameter in parameters:
            return None
        try:
            key = (path or self.path_choice, tuple(parameters) if parameters else (),
                   None if outputs is None else tuple(outputs), relative_tolerance,
                   self.relative_tolerance, stop_time, output_interval, self.output_interval,
                   solver, step_size, max_wall_time, self._max_wall_time)
            hash(key)
        except TypeError:          # an unhashable argument: the checks will say
            return None
        return key

    def _auto_candidates(self, rtol):
        """The paths `auto` tries in order: the explicit embedded method for the
        tolerance, the Rosenbrock method if the FMU has it (taken only when the
        explicit one detected stiffness), then Model Exchange."""
        if not self.has_embedded_solvers:
            return ["me"] if self.has_model_exchange else ["cs"]
        explicit = ("cs-dop853" if rtol is not None and rtol <= AUTO_DOP853_BELOW
                    and "DOP853" in self.embedded_solver_names else "cs-dopri")
        return ([explicit] + (["cs-rosenbrock"] if self.has_rosenbrock else [])
                + (["me"] if self.has_model_exchange else []))

    def _refusal_at_initialization(self, parameters, rtol=None):
        """Initialise the FMU with `parameters` and take one tiny step: raises its
        SimulationError if it refuses the design, returns if it accepts it."""
        path = "me" if self.has_model_exchange else ("cs-dopri" if self.has_embedded_solvers
                                                     else "cs")
        tiny = 1e-9 * (self.stop_time if math.isfinite(self.stop_time) and self.stop_time > 0
                       else 1.0)
        self._run(path, parameters, None, rtol, tiny, tiny, None, None)

    def _instance(self, interface):
        if interface == "me":
            if self.fmu is None:
                self.fmu = self._instantiate("ModelExchange")
            return self.fmu
        if self._slave is None:
            self._slave = self._instantiate("CoSimulation")
        return self._slave

    def _run(self, path, parameters, outputs, rtol, stop, interval, solver, step_size,
             deadline=None, budget=None):
        interface = self._last_interface = "me" if path == "me" else "cs"
        remaining = None
        if deadline is not None:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                raise SimulationBudgetError(
                    f"simulation of {self.path.name} ({path}) was not started: the run's "
                    f"budget max_wall_time = {budget:g} s is exhausted")
        fmu = self._instance(interface)
        reset = not self._fresh[interface]
        self._fresh[interface] = False
        start_values = dict(parameters)
        if path in EMBEDDED_SOLVERS:
            start_values["cs_solver"] = EMBEDDED_SOLVERS[path]
        if interface == "cs":
            if remaining is not None and "cs_max_wall_time" in self.variables:
                start_values["cs_max_wall_time"] = remaining   # enforced between steps
        if interface == "cs" and step_size is None:    # cs_run resets in the same call
            self._log.clear()
            return self._run_co_simulation(path, start_values, outputs, rtol, stop,
                                           interval, reset)
        import fmpy
        if reset:
            fmu.reset()
        self._log.clear()
        in_time = None
        if deadline is not None:
            # between output points; within one, fmpy's CVode stops after 500 steps
            def in_time(t, recorder):
                return time.monotonic() < deadline
        try:
            with _quiet_fmpy_callbacks():
                result = fmpy.simulate_fmu(
                    self.unzipdir, model_description=self.model_description, fmu_instance=fmu,
                    fmi_type="ModelExchange" if interface == "me" else "CoSimulation",
                    solver=solver or self.solver, relative_tolerance=rtol, stop_time=stop,
                    output_interval=interval, step_size=step_size, start_values=start_values,
                    output=outputs, validate=False, terminate=True, step_finished=in_time)
        except Exception as exc:   # fmpy raises bare Exceptions for failed FMI calls
            raise self._failure(path, exc) from None
        reached = float(result["time"][-1]) if len(result) else 0.0
        if deadline is not None and reached < stop - 1e-9 * max(1.0, abs(stop)):
            raise SimulationBudgetError(
                f"simulation of {self.path.name} ({path}) failed: the run's wall-time "
                f"budget is exhausted at t={reached:.17g}: max_wall_time = {budget:g} s")
        return result

    def _failure(self, path, what, function=None):
        """The SimulationError of a failed run (`what` failed, in the FMI call
        `function` if known), with the FMU's error messages; its class says why,
        from which call failed and, for fmi2DoStep on the embedded solvers, from
        the FMU's cs_failure -- never from the messages' text."""
        errors = [m for m in self._log if m[0] >= 3]
        if function is None:
            function = getattr(what, "function", None)
        cls = SimulationError
        if function == "fmi2DoStep":
            # cs_failure: 0 (none) also for an FMU of another tool, which has none
            cls = _CS_FAILURE_ERRORS.get(self._cs_value("cs_failure"), SimulationError)
        elif function is not None and function.startswith(_SETTING_CALLS):
            cls = InvalidSettingError
        elif function in _INITIALIZATION_CALLS:
            cls = InitializationError
        elif function is not None and path == "me" and function != "fmi2Terminate":
            cls = ModelEvaluationError   # a call of fmpy's integration loop
        if cls is SimulationBudgetError:
            budget = (f"the run's budget max_wall_time = {self._budget:g} s is exhausted, "
                      if self._budget else "the run's budget is exhausted, ")
            return cls(f"simulation of {self.path.name} ({path}) failed: {budget}{what}", errors)
        return cls(f"simulation of {self.path.name} ({path}) failed ({what})", errors)

    def _cs_value(self, name):
        """An Integer, Enumeration or Boolean runtime variable of the
        Co-Simulation instance as an int (0 if the FMU has no such variable)."""
        variable = self.variables.get(name)
        if variable is None or self._slave is None:
            return 0
        get = self._slave.getBoolean if variable.type == "Boolean" else self._slave.getInteger
        try:
            return int(get([variable.valueReference])[0])
        except Exception:          # an FMU in a state where it answers nothing
            return 0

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
                "others": others, "table_dtype": dtype,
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
            raise self._failure(path, exc, "fmi2Set") from None
        run.do_reset = reset
        run.tolerance_defined = rtol is not None
        run.tolerance = rtol or 0.0
        cs_run = native.cs_run()
        failed = cs_run(plan["address"]) if cs_run is not None else _cs_run_python(run)
        if failed != _CS_OK:
            self._raise_cs_failure(path, plan)
        if not plan["others"]:              # all Real: the table is the result
            # copied as plain doubles, then taken as the structured array's
            # buffer: copying the structured view goes field by field (~12 us
            # for 101 x 19 values, a sixth of a small model's run), and
            # .view() checks the dtypes in Python (~1.5 us); this ~3 us
            table = plan["real"].copy()
            return np.ndarray((len(table),), plan["table_dtype"], buffer=table)
        return self._cs_result(plan)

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
            name = "fmi2DoStep"
            what = f"fmi2DoStep from t={plan['times'][index]:g} returned status {status}"
        elif call == _CS_GET:
            name = "fmi2Get*"
            what = f"fmi2Get* at t={plan['times'][index]:g} returned status {status}"
        else:
            name = ("fmi2Set" + plan["sets"][index]["kind"] if call == _CS_SET
                    else _CS_CALLS[call])
            what = FMICallException(name, status)
        raise self._failure(path, what, name)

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
        # the buffer of the structured array, not .view(): that checks the
        # dtypes in Python, ~5 us of ~9 for 101 x 20 values
        return np.ndarray((len(real),), plan["result_dtype"], buffer=flat)

    def describe_last_path(self):
        """The last simulation's path in words.

        Returns
        -------
        str
            E.g. "Co-Simulation, embedded Dormand-Prince 5(4)"; "none yet" before
            the first simulation.
        """
        return {"me": "Model Exchange, fmpy " + self.solver,
                "cs-dopri": "Co-Simulation, embedded Dormand-Prince 5(4)",
                "cs-rosenbrock": "Co-Simulation, embedded Rosenbrock-W ROS34PW2",
                "cs-dop853": "Co-Simulation, embedded DOP853",
                "cs-adams": "Co-Simulation, embedded Adams (variable order)",
                "cs": "Co-Simulation, the FMU's own solver",
                None: "none yet"}[self.last_path]

    def solver_statistics(self):
        """The embedded solver's counters after the last simulation.

        Read once after the run (one fmi2GetInteger each), so that a caller
        who wants them need not record them at every output point.

        Returns
        -------
        dict
            {FMU variable name: value} for those of `SOLVER_STATISTICS` the FMU
            has, counted since the last run's initialisation (a failed run's
            too); empty if the last run was not through Co-Simulation, none has
            run yet, or the FMU has no embedded solvers.
        """
        if self._last_interface != "cs" or not self.has_embedded_solvers:
            return {}
        return {name: self._cs_value(name) for name in SOLVER_STATISTICS
                if name in self.variables}

    def close(self):
        """Free the FMU instances and remove the unzipped files (safe to call twice)."""
        fmu, slave = getattr(self, "fmu", None), getattr(self, "_slave", None)
        self.fmu = self._slave = None
        try:
            if fmu is not None:
                fmu.freeInstance()
            if slave is not None:
                slave.freeInstance()
        finally:
            remove = getattr(self, "_remove_tmp", None)
            if remove is not None:
                remove()          # once: a multiprocessing Finalize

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


def _enumeration_items(model_description, name):
    """The item names of the Enumeration variable `name` ([] if there is none)."""
    variable = next((v for v in model_description.modelVariables if v.name == name), None)
    declared = getattr(variable, "declaredType", None)
    return [item.name for item in getattr(declared, "items", None) or []]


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
    """Columns of a structured result as a 2-D float array.

    Parameters
    ----------
    result : numpy.ndarray
        A structured result (`FMURunner.simulate`).
    names : list of str
        The fields, in order.

    Returns
    -------
    numpy.ndarray
        Shape (number of output times, len(names)).
    """
    return np.column_stack([result[n] for n in names])
