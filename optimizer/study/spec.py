"""The study file: a whole co-design study declared in TOML.

    spec = load_study("studies/double_slider.toml", ["stage.topt.sampling.samples=8"])

Every key of the format is declared once below, with its type, default and
a one-line description (`format_reference()` lists them, `reference_markdown()`
is the user guide's reference).  An unknown key, a value of the wrong
type or a reference to an undeclared stage or variable is one
`StudyFileError` that names the file, the table and the key.

The parsed study is a tree of frozen dataclasses (`StudySpec`); nothing in
it is changed after loading (overrides are applied to the TOML text's
table first; a changed copy is `dataclasses.replace`).  Each table's
dataclass checks its keys where it is created (``__post_init__``), so one
built in Python, or replaced, gets the messages a file gets, without the
file's name.  Paths in the file are relative to the file's folder.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import StudyFileError

if sys.version_info >= (3, 11):
    import tomllib
else:                                  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["parse_study", "load_study", "StudySpec", "StageSpec", "Integrand", "StudyInfo",
           "ModelSpec", "SimulationSpec", "DesignVarSpec", "CostSpec", "VariabilitySpec",
           "FunctionSpec", "MetricsSpec", "ScreenSpec", "ConstraintSpec", "OptimizerSpec",
           "ParallelSpec", "SamplingSpec", "PlotPanel", "ReportSpec", "format_reference",
           "stage_keys_reference", "reference_markdown", "key", "kind_name", "output_points",
           "time_grid_problem", "time_grids", "LIMITS", "safe_name_problem", "SAFE_NAME_RULE"]

REQUIRED = object()
PATHS = ("auto", "me", "cs-dopri", "cs-rosenbrock", "cs-dop853", "cs-adams", "cs")
METHODS = ("SLSQP", "trust-constr", "IPOPT")
STAGE_TYPES = ("popt", "vopt", "sopt", "topt", "sampling", "pareto")
# stages that optimise the design itself (global constraints apply to them)
DESIGN_STAGES = ("popt", "vopt", "sopt", "pareto")
STAGE_TITLES = {"popt": "P-opt", "vopt": "V-opt", "sopt": "S-opt", "topt": "T-opt",
                "sampling": "sampling", "pareto": "Pareto front"}


class _Bad(Exception):
    """A value that does not fit its key (converted to StudyFileError)."""


# ---- value kinds: (description for messages and docs, converter) -------------------------

def _type_name(v):
    return {bool: "boolean", int: "integer", float: "number", str: "string", list: "array",
            dict: "table"}.get(type(v), type(v).__name__)


def _string(v):
    if not isinstance(v, str):
        raise _Bad(f"must be a string, got {v!r} ({_type_name(v)})")
    return v


_SAFE_NAME = re.compile(r"[A-Za-z0-9_.-]+")
SAFE_NAME_RULE = ("letters, digits, '_', '.' and '-', not starting with '.' (it becomes a "
                  "file name in the output folder)")


def safe_name_problem(name):
    """Why a name cannot become a file name in the output folder, or None.

    Parameters
    ----------
    name : str
        A study's or a stage's name.

    Returns
    -------
    str or None

    Examples
    --------
    >>> safe_name_problem("popt_int"), safe_name_problem("pareto-1.5")
    (None, None)
    >>> safe_name_problem("../../evil")
    "must be letters, digits, '_', '.' and '-', not starting with '.' (it becomes a file name in the output folder), got '../../evil'"
    """
    if _SAFE_NAME.fullmatch(name) and not name.startswith("."):
        return None
    return f"must be {SAFE_NAME_RULE}, got {name!r}"


def _file_name(v):
    v = _string(v)
    problem = safe_name_problem(v)
    if problem:
        raise _Bad(problem)
    return v


_file_name.kind = "name ([A-Za-z0-9_.-], not starting with '.')"


def _file_name_or_empty(v):
    return v if v == "" else _file_name(v)


_file_name_or_empty.kind = _file_name.kind


def _boolean(v):
    if not isinstance(v, bool):
        raise _Bad(f"must be true or false, got {v!r} ({_type_name(v)})")
    return v


def _number(v):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _Bad(f"must be a number, got {v!r} ({_type_name(v)})")
    v = float(v)
    if not math.isfinite(v):
        raise _Bad(f"must be a finite number, got {v!r}")
    return v


def _integer(v):
    if isinstance(v, bool) or not isinstance(v, int):
        raise _Bad(f"must be an integer, got {v!r} ({_type_name(v)})")
    return v


def _at_least(convert, low, strict, words):
    """`convert`, then refuse values below `low` (or at it, when strict)."""
    def conv(v):
        v = convert(v)
        if v < low or (strict and v == low):
            raise _Bad(f"must be {words}, got {v:g}")
        return v
    return conv


_positive = _at_least(_number, 0.0, True, "positive")
_nonnegative = _at_least(_number, 0.0, False, "zero or positive")
_positive_integer = _at_least(_integer, 1, False, "at least 1")

# ---- limits: what a study may ask for, checked when it is loaded -------------------------
# (docs/studies.md#limits states them with these reasons)
MAX_STARTS = 1000            # each start is a whole solve
MAX_FRONT_POINTS = 1000      # each margin of a front is a whole solve
MAX_REFINE_ROUNDS = 100      # each round is a whole solve of the box
MIN_SAMPLES = 2              # a box is checked at both ends of a band at least
MAX_SAMPLES = 100_000        # each sample is a simulation (at 10 ms, 17 min on one core)
MAX_CORNERS = 1024           # 2^n corners of an n-variable box (n <= 10), each a
#                              simulation per iteration and a row of the constraints
MAX_OUTPUT_POINTS = 100_000  # a trajectory holds points x outputs x 8 bytes: 80 MB at 100
#                              outputs (the default grid has 501 points)
MAX_STOP_TIME = 1e9          # s, about 32 years: beyond it a stop time is a mistyped
#                              exponent, which the integrator meets with its own error line
LIMITS = {"starts": MAX_STARTS, "front points": MAX_FRONT_POINTS,
          "refine rounds": MAX_REFINE_ROUNDS, "samples": MAX_SAMPLES, "corners": MAX_CORNERS,
          "output points": MAX_OUTPUT_POINTS, "stop time": MAX_STOP_TIME}


def _integer_in(low, high, why, low_why=""):
    """An integer from `low` to `high`; `why` says what each unit costs, `low_why` why
    fewer will not do."""
    def conv(v):
        v = _integer(v)
        if v < low:
            raise _Bad(f"must be at least {low}{f' ({low_why})' if low_why else ''}, got {v}")
        if v > high:
            raise _Bad(f"must be at most {high} ({why}), got {v}")
        return v
    conv.kind = f"integer {low} to {high}"
    return conv


_starts = _integer_in(1, MAX_STARTS, "each start is a whole solve")
_samples = _integer_in(MIN_SAMPLES, MAX_SAMPLES, "each sample is a simulation",
                       "both ends of a band")
_refine_rounds = _integer_in(0, MAX_REFINE_ROUNDS, "each round is a whole solve of the box")
_chains = _integer_in(1, MAX_FRONT_POINTS, "each chain solves its margins in turn")


def _stop_time(v):
    v = _positive(v)
    if v > MAX_STOP_TIME:
        raise _Bad(f"must be at most {MAX_STOP_TIME:g} s (a longer run is a mistyped "
                   f"exponent), got {v:g}")
    return v


_stop_time.kind = f"number > 0, at most {MAX_STOP_TIME:g}"


def output_points(stop_time, interval):
    """The number of output times of a simulation: 0, interval, ..., stop_time.

    Parameters
    ----------
    stop_time : float
        The stop time, in s.
    interval : float
        The output interval, in s.

    Returns
    -------
    float
        ``stop_time / interval + 1``, rounded up (a float: a mistyped interval
        gives more points than an integer should hold).

    Examples
    --------
    >>> output_points(3.0, 0.01), output_points(2.0, 1e-12)
    (301.0, 2000000000001.0)
    """
    return float(math.ceil(stop_time / interval - 1e-9)) + 1.0


def time_grid_problem(stop_time, interval, what="output_interval", stop_what="stop_time"):
    """What is wrong with a time grid, or None: one to `MAX_OUTPUT_POINTS` - 1 intervals.

    Parameters
    ----------
    stop_time : float
        The stop time, in s.
    interval : float
        The output (or plot) interval, in s.
    what : str, optional
        The interval's key, for the message.
    stop_what : str, optional
        Where the stop time comes from, for the message.

    Returns
    -------
    str or None

    Examples
    --------
    >>> time_grid_problem(2.0, 0.01) is None
    True
    >>> time_grid_problem(2.0, 1e-12)
    'output_interval = 1e-12 with stop_time = 2 gives 2e+12 output points; allowed: at most 100000 (a trajectory holds points x outputs x 8 bytes: 80 MB at 100 outputs)'
    """
    if interval > stop_time:
        return (f"{what} = {interval:g} is longer than {stop_what} = {stop_time:g}; allowed: "
                f"at most the stop time (one output interval)")
    points = output_points(stop_time, interval)
    if points > MAX_OUTPUT_POINTS:
        return (f"{what} = {interval:g} with {stop_what} = {stop_time:g} gives {points:.3g} "
                f"output points; allowed: at most {MAX_OUTPUT_POINTS} (a trajectory holds "
                f"points x outputs x 8 bytes: 80 MB at 100 outputs)")
    return None


def _list_of(convert, what):
    def conv(v):
        if not isinstance(v, list):
            raise _Bad(f"must be an array of {what}, got {v!r} ({_type_name(v)})")
        out = []
        for k, item in enumerate(v):
            try:
                out.append(convert(item))
            except _Bad as exc:
                raise _Bad(f"item {k + 1} {exc}") from None
        return tuple(out)
    conv.kind = f"array of {what}"
    return conv


def _pair(v):
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(s, str) for s in v)):
        raise _Bad(f"must be a pair [\"output\", \"parameter\"], got {v!r}")
    return tuple(v)


def _table(v):
    if not isinstance(v, dict):
        raise _Bad(f"must be a table, got {v!r} ({_type_name(v)})")
    return v


def _table_of(convert, what):
    def conv(v):
        v = _table(v)
        out = {}
        for k, item in v.items():
            try:
                out[k] = convert(item)
            except _Bad as exc:
                raise _Bad(f"entry {k!r} {exc}") from None
        return out
    conv.kind = f"table of {what}"
    return conv


def _one_of(*allowed):
    def conv(v):
        v = _string(v)
        if v not in allowed:
            raise _Bad(f"must be one of {', '.join(repr(a) for a in allowed)}, got {v!r}")
        return v
    conv.allowed = allowed
    return conv


def _sensitivities(v):
    if isinstance(v, str):
        if v in ("all", "none"):
            return v
        raise _Bad(f"must be \"all\", \"none\" or an array of design variable names, got {v!r}")
    return ",".join(_list_of(_string, "names")(v))


def _tolerance(v):
    """A relative tolerance: a number, or a table by path kind (me, cs)."""
    if isinstance(v, dict):
        unknown = [k for k in v if k not in ("me", "cs")]
        if unknown:
            raise _Bad(f"table keys must be 'me' (Model Exchange) and 'cs' (Co-Simulation), "
                       f"got {', '.join(unknown)}")
        out = {k: _tolerance(x) for k, x in v.items()}
        return out
    v = _positive(v)
    if v >= 1:
        raise _Bad(f"must be below 1 (a relative tolerance), got {v:g}")
    return v


def _offsets(v):
    """A variation or tolerance: a number d (meaning [-d, +d]) or [lower, upper]."""
    if isinstance(v, list):
        lo, hi = _list_of(_number, "numbers")(v) if len(v) == 2 else (None, None)
        if lo is None:
            raise _Bad(f"must be a number or a pair [lower, upper], got {v!r}")
        if not lo <= 0 <= hi:
            raise _Bad(f"must satisfy lower <= 0 <= upper, got [{lo:g}, {hi:g}]")
        return (lo, hi)
    d = _nonnegative(v)
    return (-d, d)


def _integrand(v):
    v = _table(v)
    kinds = [k for k in ("output", "square", "squared_error") if k in v]
    unknown = [k for k in v if k not in ("output", "square", "squared_error")]
    if unknown or len(kinds) != 1:
        raise _Bad("must be a table with exactly one of output = \"y\" (the integrand y), "
                   "square = \"y\" (y^2) or squared_error = [\"a\", \"b\"] ((a - b)^2), "
                   f"got {v!r}")
    kind = kinds[0]
    if kind == "squared_error":
        a, b = _pair(v[kind])
        return Integrand(kind, (a, b))
    return Integrand(kind, (_string(v[kind]),))


def key(convert, default=REQUIRED, doc=""):
    """Declare a key of a study-file table: a field with its converter, default and description.

    Parameters
    ----------
    convert : callable
        Converts and checks the TOML value (raises on a value that does not
        fit, which the reader turns into a `StudyFileError` naming the key).
    default : object, optional
        The default; the module's ``REQUIRED`` (the default) makes the key
        required.  A dict or list default is copied for each instance.
    doc : str, optional
        The one-line description shown by ``codesign study --reference``.

    Returns
    -------
    dataclasses.Field
    """
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda d=default: type(d)(d),
                     metadata={"convert": convert, "doc": doc, "required": False})
    return field(default=None if default is REQUIRED else default,
                 metadata={"convert": convert, "doc": doc, "required": default is REQUIRED})


KIND_NAMES = {_string: "string", _boolean: "boolean", _number: "number", _positive: "number > 0",
              _nonnegative: "number >= 0", _integer: "integer",
              _positive_integer: "integer >= 1", _table: "table", _pair: "[output, parameter]",
              _sensitivities: "\"all\", \"none\" or array of names",
              _tolerance: "number, or table {me, cs}", _offsets: "number or [lower, upper]",
              _integrand: "integrand table"}


def kind_name(convert):
    """The name of a key's kind, for messages and the reference.

    Parameters
    ----------
    convert : callable
        A key's converter.

    Returns
    -------
    str
        E.g. "number > 0", "string", or the allowed values ("SLSQP" | "trust-constr").
    """
    if convert in KIND_NAMES:
        return KIND_NAMES[convert]
    if hasattr(convert, "allowed"):
        return " | ".join(f'"{a}"' for a in convert.allowed)
    return getattr(convert, "kind", "value")


def _named(convert, name):
    convert.kind = name
    return convert


def _invalid(table, detail):
    """The StudyFileError of a table's dataclass built with a value it does not allow:
    "TABLE: DETAIL", with `detail` kept for the reader (which names the file)."""
    exc = StudyFileError(f"{table}: {detail}")
    exc.detail = detail
    return exc


def _as_toml(value):
    """A parsed value as the TOML value it was converted from, for re-checking:
    tuples as arrays, an Integrand as its table, a nested table's dataclass as a
    table (it checked itself when it was built)."""
    if isinstance(value, Integrand):
        return {value.kind: list(value.names) if value.kind == "squared_error"
                else value.names[0]}
    if dataclasses.is_dataclass(value):
        return {}
    if isinstance(value, tuple):
        return [_as_toml(v) for v in value]
    if isinstance(value, dict):
        return {k: _as_toml(v) for k, v in value.items()}
    return value


class _Checked:
    """The tables' dataclasses check their values where they are created.

    Every key declared with `key` is checked with its converter, whether the
    dataclass comes from a study file or is constructed directly; `_check`
    adds the rules that relate keys.  A value that does not fit is a
    `StudyFileError` naming the table, the key, the value and what is allowed.
    """

    def __post_init__(self):
        table = type(self).__name__
        for f in dataclasses.fields(self):
            convert = f.metadata.get("convert")
            value = getattr(self, f.name)
            if convert is None or value is None:
                continue
            if convert is _sensitivities and isinstance(value, str) and \
                    value not in ("all", "none"):
                value = value.split(",")            # as parsed: the names joined by commas
            try:
                convert(_as_toml(value))
            except _Bad as exc:
                raise _invalid(table, f"key {f.name!r} {exc}") from None
        problem = self._check()
        if problem:
            raise _invalid(table, problem)

    def _check(self):
        """What is wrong across keys (None: nothing)."""
        return None


# ---- the tables ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Integrand:
    """The integrand of a cost integral or of a variability: y, y^2 or (a - b)^2.

    Parameters
    ----------
    kind : {"output", "square", "squared_error"}
        Which of the three.
    names : tuple of str
        (y,), or (a, b) for a squared error.

    Examples
    --------
    >>> Integrand("squared_error", ("v1", "v1d")).describe()
    '(v1 - v1d)^2'
    """
    kind: str                 # "output" | "square" | "squared_error"
    names: tuple

    def describe(self):
        """The integrand as a formula, e.g. ``(v1 - v1d)^2``.

        Returns
        -------
        str
        """
        if self.kind == "squared_error":
            return f"({self.names[0]} - {self.names[1]})^2"
        return f"{self.names[0]}^2" if self.kind == "square" else self.names[0]


@dataclass(frozen=True)
class StudyInfo(_Checked):
    """The keys of the [study] table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    """
    name: str = key(_file_name_or_empty, "", "short name (default: the file's name): the "
                    "default output folder results/NAME")
    title: str = key(_string, "", "a line printed with the results and on the plots")
    description: str = key(_string, "", "what the study shows (free text)")


@dataclass(frozen=True)
class ModelSpec(_Checked):
    """The keys of the [model] table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    Exactly one of `fmu` and `file` is given.
    """
    fmu: str = key(_string, None, "an existing .fmu (any FMI 2.0 FMU), relative to the study "
                   "file; or give `file`")
    file: str = key(_string, None, "a model file (.py defining VARIANTS) or a shipped model "
                    "name, relative to the study file; the FMU is generated into "
                    "OUTPUT_DIR/fmu")
    variant: str = key(_string, None, "the model file's variant (default: its first)")
    sensitivities: str = key(_sensitivities, "all", "sensitivities to generate: \"all\", "
                             "\"none\" or an array of design variables")
    nominals: str = key(_one_of("declared", "probe"), None, "state nominals of the generated "
                        "FMU (default: the model's choice)")
    lean: bool = key(_boolean, True, "topt, sampling and tolerance-front stages run on FMUs "
                     "generated with only the sensitivities they need (the toleranced "
                     "variables', or none), cached in OUTPUT_DIR/fmu; with `file` only")

    def _check(self):
        if (self.fmu is None) == (self.file is None):
            return ("give exactly one of `fmu` (an existing .fmu) and `file` (a model file to "
                    "generate it from)")
        return None


@dataclass(frozen=True)
class SimulationSpec(_Checked):
    """The keys of the [simulation] table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    """
    path: str = key(_one_of(*PATHS), "auto", "how the FMU is simulated: auto (the FMU's "
                    "embedded solvers, then Model Exchange), me (fmpy's CVode), cs-dopri, "
                    "cs-rosenbrock, cs-dop853 (order 8, tight tolerances), cs-adams (variable order, "
                    "small non-stiff models), cs (the FMU's own Co-Simulation, any FMU)")
    relative_tolerance: object = key(_tolerance, None, "relative tolerance: a number, or "
                                     "{me = ..., cs = ...} by path (default: the FMU's)")
    output_interval: float = key(_positive, None, "output interval in s (default: stop "
                                 "time / 500)")
    stop_time: float = key(_stop_time, None, "stop time in s (default: the FMU's "
                           "DefaultExperiment)")
    max_wall_time: float = key(_positive, 60.0, "the budget of one simulation in s: a design "
                               "whose simulation takes longer is a bad point")

    def _check(self):
        if self.stop_time is not None and self.output_interval is not None:
            return time_grid_problem(self.stop_time, self.output_interval)
        return None


@dataclass(frozen=True)
class DesignVarSpec(_Checked):
    """The keys of the ``[design] NAME = {...}`` table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    One design variable: an FMU parameter of that name.
    """
    lower: float = key(_number, None, "lower bound (default: the FMU's min)")
    upper: float = key(_number, None, "upper bound (default: the FMU's max)")
    start: float = key(_number, None, "value of the nominal design (default: the FMU's start)")
    log: bool = key(_boolean, False, "optimise log(x) (positive quantities spanning decades, "
                    "such as gains)")
    ref0: float = key(_number, None, "scaling: the value that maps to 0 (default: lower)")
    ref: float = key(_number, None, "scaling: the value that maps to 1 (default: upper)")

    def _check(self):
        if self.lower is not None and self.upper is not None and self.lower > self.upper:
            return f"lower {self.lower:g} > upper {self.upper:g}"
        return None


@dataclass(frozen=True)
class CostSpec(_Checked):
    """The keys of the [cost] table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    """
    kind: str = key(_one_of("final", "integral"), "final", "final: the value of `output` at "
                    "the stop time (a cost integral the FMU integrates, such as J); integral: "
                    "the trapezoidal integral of `integrand` over the output grid")
    output: str = key(_string, "J", "the output whose final value is the cost (kind = final)")
    integrand: Integrand = key(_integrand, None, "kind = integral: {output = \"y\"}, "
                               "{square = \"y\"} or {squared_error = [\"a\", \"b\"]}")

    def _check(self):
        if self.kind == "integral" and self.integrand is None:
            return ("kind = \"integral\" needs an integrand, e.g. integrand = "
                    "{squared_error = [\"y\", \"y_ref\"]}")
        return None


@dataclass(frozen=True)
class VariabilitySpec(_Checked):
    """The keys of the [metrics.variability] table (and of a stage's ``variability``).

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    """
    integrand: Integrand = key(_integrand, REQUIRED, "the varied signal: {output = \"y\"}, "
                               "{square = \"y\"} or {squared_error = [\"a\", \"b\"]}")
    variations: dict = key(_table_of(_offsets, "offsets"), REQUIRED, "{parameter = d} "
                           "(meaning [-d, +d]) or {parameter = [lower, upper]}")
    relative: bool = key(_boolean, True, "variations are fractions of the FMU's nominal of "
                         "each parameter (false: absolute values)")


@dataclass(frozen=True)
class FunctionSpec(_Checked):
    """The keys of the ``[metrics] functions = [{...}]`` table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    One reported function of the design.
    """
    name: str = key(_string, REQUIRED, "the key it is reported under")
    function: str = key(_string, REQUIRED, "\"file.py:name\" (relative to the study file) or "
                        "\"module:name\": called with the design (a dict) and `options`")
    options: dict = key(_table, {}, "keyword arguments of the function")


@dataclass(frozen=True)
class MetricsSpec(_Checked):
    """The keys of the [metrics] table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    """
    sensitivities: tuple = key(_list_of(_pair, "pairs"), (), "[[output, parameter], ...]: "
                               "reported as max_sensitivity (the largest |d(output)/d(p)| over "
                               "time) and peak_sensitivities; default signals of sopt stages")
    variability: VariabilitySpec = key(_table, None, "the variability V^u of an integrand: "
                                       "reported as max_variability; default of vopt stages")
    peaks: tuple = key(_list_of(_string, "names"), (), "outputs reported as max_abs_<name>")
    functions: tuple = key(_list_of(_table, "tables"), (), "[{name, function, options}]: "
                           "functions of the design reported under their name")


@dataclass(frozen=True)
class ScreenSpec(_Checked):
    """The keys of the [[screen]] table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    One screen: a cheap test of the design before it is simulated.
    """
    name: str = key(_string, REQUIRED, "a label for reports")
    function: str = key(_string, REQUIRED, "\"file.py:name\" or \"module:name\": called with "
                        "the design (a dict) and `options`; returns None to accept, else the "
                        "reason (a string): the design is then a bad point, never simulated")
    options: dict = key(_table, {}, "keyword arguments of the function")
    stages: tuple = key(_list_of(_string, "stage names"), None, "stages it applies to (default: "
                        "every popt, vopt, sopt and pareto stage)")


@dataclass(frozen=True)
class ConstraintSpec(_Checked):
    """The keys of the [[constraint]] table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    One constraint of the design stages.
    """
    name: str = key(_string, REQUIRED, "a label for reports and results.json")
    kind: str = key(_one_of("final", "samples", "peak", "function"), REQUIRED,
                    "final: an output at the stop time; samples: an output at every output "
                    "time; peak: |output| at every time, between the output times too "
                    "(upper only); function: a "
                    "function of the design alone (no simulation)")
    output: str = key(_string, None, "the output (kinds final, samples, peak)")
    function: str = key(_string, None, "kind = function: \"file.py:name\" or \"module:name\", "
                        "called with the design (a dict) and `options`; returns a number or "
                        "an array")
    gradient: str = key(_string, None, "kind = function: its exact gradient, called the same "
                        "way, returns {variable: derivative} (or a list of them); default: "
                        "central differences")
    options: dict = key(_table, {}, "keyword arguments of the functions")
    lower: float = key(_number, None, "lower bound")
    upper: float = key(_number, None, "upper bound")
    ref: float = key(_positive, None, "scale of the constraint (default: the largest bound's "
                     "size, or 1)")
    stages: tuple = key(_list_of(_string, "stage names"), None, "stages it applies to (default: "
                        "every popt, vopt, sopt and pareto stage)")

    def _check(self):
        if self.lower is None and self.upper is None:
            return "needs a lower or an upper bound"
        if self.lower is not None and self.upper is not None and self.lower > self.upper:
            return f"lower {self.lower:g} > upper {self.upper:g}"
        if self.kind == "function":
            if self.function is None:
                return "kind = \"function\" needs `function = \"file.py:name\"`"
            if self.output is not None:
                return "kind = \"function\" reads no output; remove `output`"
        else:
            if self.output is None:
                return f"kind = {self.kind!r} needs `output`"
            if self.function is not None or self.gradient is not None:
                return f"kind = {self.kind!r} takes no `function` or `gradient`"
        if self.kind == "peak" and (self.lower is not None or self.upper is None
                                    or self.upper <= 0):
            return "kind = \"peak\" bounds |output| from above: give a positive `upper` only"
        return None


@dataclass(frozen=True)
class OptimizerSpec(_Checked):
    """The keys of the [optimizer] table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    The solver defaults of every stage.
    """
    method: str = key(_one_of(*METHODS), "SLSQP", "the solver: SLSQP or trust-constr "
                      "(scipy), or IPOPT (needs cyipopt: the extra codesign-fmi[ipopt])")
    maxiter: int = key(_positive_integer, 300, "iterations per solve")
    tol: float = key(_positive, None, "the solver's own stopping tolerance on the scaled "
                     "problem: SLSQP ftol (default 1e-14), trust-constr gtol and xtol "
                     "(1e-14), IPOPT tol (1e-8); a result's status does not depend on it")
    gradients: str = key(_one_of("auto", "exact", "fd"), "auto", "exact: the FMU's d(v)/d(p) "
                         "outputs; fd: central finite differences of simulations; auto: exact "
                         "where the FMU has the outputs")
    fd_step: float = key(_positive, None, "finite-difference step, as a fraction of each "
                         "design variable's scale (its bound range, or a decade for log-scaled "
                         "ones); default: the cube root of the simulations' relative error, "
                         "measured at the start design")


@dataclass(frozen=True)
class ParallelSpec(_Checked):
    """The keys of the [parallel] table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    """
    workers: int = key(_positive_integer, None, "processes of the local pool (default: the "
                       "cores; 1: serial)")
    scheduler: str = key(_string, None, "a Dask scheduler address (tcp://host:port) instead "
                         "of the local pool")
    simulations: bool = key(_boolean, False, "run each problem's independent simulations (the "
                            "cases of a tolerance box, the steps of finite differences) "
                            "through the pool too (worth it when one simulation takes more "
                            "than a few ms)")


@dataclass(frozen=True)
class SamplingSpec(_Checked):
    """The keys of the ``sampling = {...}`` table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    The samples that check a box (topt and sampling stages).
    """
    samples: int = key(_samples, 32, "number of samples (corners included); a full grid "
                       "of several variables has about samples^(1/n) points per axis, at least 2")
    method: str = key(_one_of("grid", "halton"), None, "grid: evenly spaced (one toleranced "
                      "variable) or a full grid; halton: the corners, the face centres, then "
                      "scrambled Halton points (default: grid for one variable, else halton)")
    seed: int = key(_integer, 6, "seed of the Halton sequence")
    outputs: tuple = key(_list_of(_string, "names"), (), "outputs recorded besides the cost")


@dataclass(frozen=True)
class PlotPanel(_Checked):
    """The keys of the ``[report] plots = [{...}]`` table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    One panel of each design's figure: signals against time, or a path y(x).
    """
    title: str = key(_string, "", "panel title")
    signals: tuple = key(_list_of(_string, "names"), (), "outputs drawn against time")
    x: str = key(_string, None, "for a path plot: the output on the x axis (with `y`)")
    y: str = key(_string, None, "for a path plot: the output on the y axis")
    unit: str = key(_string, None, "display unit (e.g. deg, mrad, mm, kN; default: the "
                    "FMU's unit)")
    band: bool = key(_boolean, False, "draw each signal with its variability band (needs "
                     "[metrics.variability])")
    corners: bool = key(_boolean, True, "on a T-opt figure, also draw the corners of the box")


@dataclass(frozen=True)
class ReportSpec(_Checked):
    """The keys of the [report] table, as parsed and validated.

    Each key is declared below with its kind, default and description
    (``codesign study --reference`` prints them, `format_reference` returns them).
    """
    designs_title: str = key(_string, "optimal designs", "title of the designs table")
    tolerances_title: str = key(_string, "tolerances", "title of the tolerances table")
    outputs: tuple = key(_list_of(_string, "names"), (), "extra outputs written to the "
                         "trajectory CSVs")
    compare: tuple = key(_list_of(_string, "names"), (), "signals of the comparison figure, "
                         "drawn as differences to the first design stage")
    plots: tuple = key(_list_of(_table, "tables"), (), "panels of each design's figure: "
                       "[{title, signals, unit, band, corners}] or [{title, x, y}]")
    plot_interval: float = key(_positive, None, "output interval of the figures' simulations "
                               "(default: the study's; finer to draw fast modes)")


@dataclass(frozen=True)
class StageSpec(_Checked):
    """One stage of the chain, a ``[[stage]]`` table; which keys it takes depends on its type.

    Each key is declared below with its kind, default and description;
    `stage_keys_reference` lists the keys of each type.
    """
    name: str = key(_file_name, REQUIRED, "unique name: the stage's key in results.json and "
                    "its files' names (trajectories_NAME.csv, NAME.png, ...)")
    type: str = key(_one_of(*STAGE_TYPES), REQUIRED, "popt, vopt, sopt, topt, sampling or "
                    "pareto")
    title: str = key(_string, None, "label in tables and plots (default: P-opt, V-opt, ...)")
    design: tuple = key(_list_of(_string, "names"), None, "design variables optimised (default: "
                        "all of [design]); the others stay at the start design")
    start: str = key(_string, None, "\"nominal\" or an earlier stage whose design is the "
                     "start (default: nominal for popt, `reference` for vopt, sopt, pareto)")
    method: str = key(_one_of(*METHODS), None, "overrides [optimizer] method")
    maxiter: int = key(_positive_integer, None, "overrides [optimizer] maxiter")
    tol: float = key(_positive, None, "overrides [optimizer] tol")
    gradients: str = key(_one_of("auto", "exact", "fd"), None, "overrides [optimizer] gradients")
    fd_step: float = key(_positive, None, "overrides [optimizer] fd_step")
    simulation: dict = key(_table, {}, "overrides of [simulation] for this stage "
                           "(relative_tolerance, output_interval)")
    # popt, vopt, sopt: more starts than the given one
    starts: int = key(_starts, 1, "popt, vopt, sopt: solve from this many starts, the given "
                      "one and scrambled Halton points inside the bounds, in parallel; the "
                      "best converged optimum is the stage's result, the distinct local "
                      "optima are listed (at most 1000)")
    starts_seed: int = key(_integer, 0, "popt, vopt, sopt: the seed of the starts' Halton "
                           "sequence")
    # vopt, sopt, pareto: the cost bound
    reference: str = key(_string, None, "vopt, sopt, pareto: the stage whose cost bounds this "
                         "one: cost <= (1 + margin) cost(reference)")
    margin: float = key(_nonnegative, 0.05, "vopt, sopt: the cost margin")
    # sopt, pareto (sensitivity)
    signals: tuple = key(_list_of(_pair, "pairs"), None, "sopt: [[output, parameter], ...] whose "
                         "largest |d(output)/d(parameter)| over time is minimised (default: "
                         "[metrics] sensitivities)")
    # vopt, pareto (variability)
    variability: VariabilitySpec = key(_table, None, "vopt: the integrand and variations "
                                       "(default: [metrics.variability])")
    bound: str = key(_one_of("upper", "lower"), "upper", "vopt: minimise the upper variability "
                     "V^u or the lower one (-V^l)")
    # topt, sampling, pareto (tolerance)
    around: str = key(_string, None, "topt, sampling: the stage whose design is the nominal "
                      "(default: the last vopt, sopt or popt stage before it)")
    toleranced: tuple = key(_list_of(_string, "names"), None, "topt: the variables given "
                            "tolerances")
    change: float = key(_positive, 0.002, "topt: allowed |cost - cost_nominal| / cost_nominal "
                        "in the whole box")
    spans: dict = key(_table_of(_positive, "numbers"), {}, "topt: largest offset per variable "
                      "(default: a quarter of its value)")
    start_band: dict = key(_table_of(_positive, "numbers"), {}, "topt, tolerance front: the "
                           "half-width to start from per variable (default: 1e-4 of its value; "
                           "around a minimum of the cost, where its slope vanishes, start "
                           "wider)")
    corners: bool = key(_boolean, True, "topt: constrain the cost at every corner of the box "
                        "(several variables)")
    face_centres: bool = key(_boolean, False, "topt: also at the centre of every face of the "
                             "box")
    objective: str = key(_one_of("sum", "log"), "sum", "topt: maximise the sum of the bands, "
                         "or the log-volume of the box (widens every band)")
    compare: tuple = key(_list_of(_string, "stage names"), (), "topt: also find the band the "
                         "designs of these stages tolerate")
    current: dict = key(_table_of(_positive, "numbers"), {}, "topt: a given half-width per "
                        "variable whose largest cost change is reported (today's tolerances)")
    refine_rounds: int = key(_refine_rounds, 0, "topt: re-solves with the worst failing samples "
                             "added as constraint points")
    slack: float = key(_nonnegative, 1e-5, "topt: samples within change x (1 + slack) pass "
                       "(the box's ends sit on the bound, to the solver's feasibility "
                       "tolerance)")
    sampling: SamplingSpec = key(_table, None, "topt, sampling: the samples that check the box")
    box: dict = key(_table_of(_offsets, "offsets"), None, "sampling: {variable = d or [lower, "
                    "upper]} around the design (default: the tolerances of `around`, a topt "
                    "stage)")
    # pareto
    front: str = key(_one_of("sensitivity", "variability", "tolerance"), "sensitivity",
                     "pareto: the second objective: the peak sensitivity (signals), the peak "
                     "variability (variability) or minus the tolerance band (toleranced)")
    margins: tuple = key(_list_of(_nonnegative, "numbers"), (0.005, 0.01, 0.02, 0.05, 0.1, 0.2),
                         "pareto: the cost margins of the front's points (at margin 0 only "
                         "the reference design is feasible when it is a popt of the same "
                         "variables)")
    chains: int = key(_chains, 2, "pareto: the margins are split into this many "
                      "warm-started chains, solved in parallel")
    mark: tuple = key(_list_of(_string, "stage names"), None, "pareto: stages marked on the "
                      "front's plot (default: reference and every vopt/sopt stage)")

    # the [simulation] keys a stage may override, and their kinds
    SIMULATION_KEYS = {"relative_tolerance": _tolerance, "output_interval": _positive}

    def _check(self):
        if len(self.margins) > MAX_FRONT_POINTS:
            return (f"key 'margins' has {len(self.margins)} margins; allowed: at most "
                    f"{MAX_FRONT_POINTS} (each is a whole solve)")
        for k, value in self.simulation.items():
            if k not in self.SIMULATION_KEYS:
                return (f"key 'simulation' may set relative_tolerance and output_interval, "
                        f"not {k!r}")
            try:
                self.SIMULATION_KEYS[k](value)
            except _Bad as exc:
                return f"key 'simulation': {k} {exc}"
        return None


# which stage keys each type takes (besides the common ones)
COMMON_STAGE_KEYS = ("name", "type", "title")
OPTIMISING_KEYS = ("design", "start", "method", "maxiter", "tol", "gradients", "fd_step",
                   "simulation")
STARTS_KEYS = ("starts", "starts_seed")
STAGE_KEYS = {
    "popt": OPTIMISING_KEYS + STARTS_KEYS,
    "sopt": OPTIMISING_KEYS + STARTS_KEYS + ("reference", "margin", "signals"),
    "vopt": OPTIMISING_KEYS + STARTS_KEYS + ("reference", "margin", "variability", "bound"),
    "topt": ("around", "toleranced", "change", "spans", "start_band", "corners", "face_centres",
             "objective", "compare", "current", "refine_rounds", "slack", "sampling", "method",
             "maxiter", "tol", "gradients", "fd_step", "simulation"),
    "sampling": ("around", "box", "sampling", "simulation"),
    "pareto": OPTIMISING_KEYS + ("reference", "front", "margins", "chains", "signals",
                                 "variability", "bound", "around", "toleranced", "change",
                                 "spans", "start_band", "corners", "face_centres", "mark"),
}


@dataclass(frozen=True)
class StudySpec:
    """A parsed, validated study file: a tree of frozen dataclasses.

    Nothing in it changes after loading (overrides are applied to the TOML
    table first).  Paths in the file are relative to the file's folder
    (`resolve`).

    Parameters
    ----------
    path : pathlib.Path
        The study file (or the name given to `parse_study`).
    raw : dict
        The TOML table after overrides, for the hash.
    study : StudyInfo
    model : ModelSpec
    simulation : SimulationSpec
    design : dict
        {name: DesignVarSpec}, in the file's order.
    fixed : dict
        {parameter: value} set in every simulation.
    cost : CostSpec
    metrics : MetricsSpec
    screens : tuple of ScreenSpec
    constraints : tuple of ConstraintSpec
    optimizer : OptimizerSpec
    parallel : ParallelSpec
    stages : tuple of StageSpec
        In the order they run.
    report : ReportSpec
    """
    path: Path
    raw: dict = field(repr=False)          # the table after overrides (for the hash)
    study: StudyInfo
    model: ModelSpec
    simulation: SimulationSpec
    design: dict                           # name -> DesignVarSpec
    fixed: dict                            # name -> value set in every simulation
    cost: CostSpec
    metrics: MetricsSpec
    screens: tuple
    constraints: tuple
    optimizer: OptimizerSpec
    parallel: ParallelSpec
    stages: tuple
    report: ReportSpec

    @property
    def folder(self):
        """The study file's folder, which the paths in it are relative to."""
        return self.path.parent

    def stage(self, name):
        """The stage of a name.

        Parameters
        ----------
        name : str
            A stage's name.

        Returns
        -------
        StageSpec

        Raises
        ------
        KeyError
            If no stage has that name.
        """
        for s in self.stages:
            if s.name == name:
                return s
        raise KeyError(name)

    def resolve(self, relative):
        """A path named in the file, relative to the file's folder unless absolute.

        Parameters
        ----------
        relative : str or pathlib.Path
            The path as written in the file.

        Returns
        -------
        pathlib.Path
        """
        p = Path(relative)
        return p if p.is_absolute() else (self.folder / p)

    def content_hash(self):
        """A hash of what decides the results: the table after overrides, without [parallel].

        Returns
        -------
        str
            A hexadecimal SHA-256 digest.
        """
        table = {k: v for k, v in self.raw.items() if k != "parallel"}
        return hashlib.sha256(json.dumps(table, sort_keys=True, default=str).encode()).hexdigest()

    def stage_option(self, stage, name):
        """A stage's solver option, else the [optimizer] default.

        Parameters
        ----------
        stage : StageSpec
            The stage.
        name : str
            "method", "maxiter", "tol", "gradients" or "fd_step".

        Returns
        -------
        object
            The stage's value, or the [optimizer] table's when the stage gives none.
        """
        value = getattr(stage, name)
        return getattr(self.optimizer, name) if value is None else value


TOP_LEVEL = {"study": StudyInfo, "model": ModelSpec, "simulation": SimulationSpec,
             "design": None, "fixed": None, "cost": CostSpec, "metrics": MetricsSpec,
             "screen": None, "constraint": None, "optimizer": OptimizerSpec,
             "parallel": ParallelSpec, "stage": None, "report": ReportSpec}


class _Reader:
    """Builds the dataclasses of one file, raising StudyFileError with its name."""

    def __init__(self, path):
        self.path = path

    def fail(self, where, message):
        raise StudyFileError(f"{self.path}: {where}: {message}")

    def build(self, cls, table, where, allowed=None):
        if not isinstance(table, dict):
            self.fail(where, f"must be a table, got {table!r} ({_type_name(table)})")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        names = list(fields) if allowed is None else list(allowed)
        unknown = [k for k in table if k not in names]
        if unknown:
            self.fail(where, f"unknown key {unknown[0]!r}; allowed: {', '.join(names)}")
        values = {}
        for name in names:
            f = fields[name]
            if name not in table:
                if f.metadata.get("required"):
                    self.fail(where, f"missing key {name!r} ({f.metadata['doc']})")
                continue
            try:
                values[name] = f.metadata["convert"](table[name])
            except _Bad as exc:
                self.fail(where, f"key {name!r} {exc}")
        try:
            return cls(**values)
        except StudyFileError as exc:     # a rule across keys (_Checked._check)
            self.fail(where, getattr(exc, "detail", str(exc)))


def _apply_override(table, item, path):
    """`--override KEY=VALUE`: KEY dotted (stage.NAME.key addresses a stage by its
    name), VALUE a TOML value (a bare word is a string)."""
    dotted, sep, text = item.partition("=")
    if not sep or not dotted.strip():
        raise StudyFileError(f"--override {item!r}: expected KEY=VALUE, e.g. "
                             "simulation.relative_tolerance=1e-9 or stage.topt.samples=8")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    parts = dotted.strip().split(".")
    node = table
    if parts[0] == "stage" and len(parts) >= 3:
        stages = [s for s in table.get("stage", []) if isinstance(s, dict)]
        match = [s for s in stages if s.get("name") == parts[1]]
        if not match:
            names = ", ".join(str(s.get("name")) for s in stages)
            raise StudyFileError(f"--override {item!r}: {path} has no stage {parts[1]!r} "
                                 f"(stages: {names})")
        node, parts = match[0], parts[2:]
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise StudyFileError(f"--override {item!r}: {part!r} is not a table in {path}")
        node = child
    node[parts[-1]] = value


def parse_study(text, path, overrides=()):
    """Parse and validate a study file's text.

    Parameters
    ----------
    text : str
        The TOML text.
    path : str or pathlib.Path
        Where it came from: named in the messages, and the folder of its
        relative paths.
    overrides : sequence of str, optional
        ``KEY=VALUE`` items applied to the table before it is validated: KEY is
        dotted (``stage.NAME.key`` addresses a stage by its name), VALUE a TOML
        value (a bare word is a string).

    Returns
    -------
    StudySpec

    Raises
    ------
    codesign.optimizer.errors.StudyFileError
        Naming the file, the table and the key, for invalid TOML, an unknown
        key, a value of the wrong kind, a missing required key, or a reference
        to an undeclared stage or variable.

    Examples
    --------
    >>> text = '''
    ... [model]
    ... fmu = "slider.fmu"
    ... [design]
    ... L = { lower = 0.5, upper = 2.0 }
    ... [[stage]]
    ... name = "popt"
    ... type = "popt"
    ... '''
    >>> spec = parse_study(text, "studies/slider.toml", ["optimizer.maxiter=20"])
    >>> spec.study.name, spec.design["L"].upper, spec.stage_option(spec.stages[0], "maxiter")
    ('slider', 2.0, 20)
    >>> spec.resolve(spec.model.fmu).as_posix()
    'studies/slider.fmu'
    >>> parse_study(text.replace("upper = 2.0", "upper = 'two'"), "slider.toml")
    Traceback (most recent call last):
    ...
    codesign.optimizer.errors.StudyFileError: slider.toml: [design] L: key 'upper' must be a number, ...
    """
    path = Path(path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyFileError(f"{path}: not valid TOML: {exc}") from None
    for item in overrides:
        _apply_override(raw, item, path)
    r = _Reader(path)
    unknown = [k for k in raw if k not in TOP_LEVEL]
    if unknown:
        r.fail(f"[{unknown[0]}]", f"unknown table; allowed: {', '.join(TOP_LEVEL)}")

    def section(name, cls):
        return r.build(cls, raw.get(name, {}), f"[{name}]")

    info = section("study", StudyInfo)
    if not info.name:
        if safe_name_problem(path.stem):
            r.fail("[study]", f"the study's name defaults to the file's, {path.stem!r}, which "
                              f"cannot be a file name: a name must be {SAFE_NAME_RULE}; give "
                              f"name = \"...\"")
        info = dataclasses.replace(info, name=path.stem)
    model = section("model", ModelSpec)
    simulation = section("simulation", SimulationSpec)
    design_table = raw.get("design", {})
    if not isinstance(design_table, dict) or not design_table:
        r.fail("[design]", "declare at least one design variable, e.g. [design] L = {} "
                           "(bounds from the FMU) or L = {lower = 0.25, upper = 2.5}")
    design = {n: r.build(DesignVarSpec, v, f"[design] {n}") for n, v in design_table.items()}
    fixed_table = raw.get("fixed", {})
    if not isinstance(fixed_table, dict):
        r.fail("[fixed]", "must be a table of parameter = value")
    fixed = {}
    for n, v in fixed_table.items():
        try:
            fixed[n] = _number(v)
        except _Bad as exc:
            r.fail("[fixed]", f"key {n!r} {exc}")
        if n in design:
            r.fail("[fixed]", f"{n!r} is also a design variable")
    cost = section("cost", CostSpec)
    metrics = section("metrics", MetricsSpec)
    if metrics.variability is not None:
        metrics = dataclasses.replace(metrics, variability=r.build(
            VariabilitySpec, metrics.variability, "[metrics.variability]"))
    metrics = dataclasses.replace(metrics, functions=tuple(
        r.build(FunctionSpec, f, f"[metrics] functions item {k + 1}")
        for k, f in enumerate(metrics.functions)))
    screens = tuple(r.build(ScreenSpec, s, f"[[screen]] {k + 1}")
                    for k, s in enumerate(_array(r, raw, "screen")))
    constraints = tuple(r.build(ConstraintSpec, c, _constraint_where(c, k))
                        for k, c in enumerate(_array(r, raw, "constraint")))
    optimizer = section("optimizer", OptimizerSpec)
    parallel = section("parallel", ParallelSpec)
    report = section("report", ReportSpec)
    report = dataclasses.replace(report, plots=tuple(
        r.build(PlotPanel, p, f"[report] plots item {k + 1}") for k, p in enumerate(report.plots)))
    stages = []
    for k, table in enumerate(_array(r, raw, "stage")):
        where = f"[[stage]] {k + 1}"
        if not isinstance(table, dict):
            r.fail(where, "must be a table")
        kind = table.get("type")
        if kind not in STAGE_TYPES:
            r.fail(where, f"key 'type' must be one of {', '.join(STAGE_TYPES)}, got {kind!r}")
        where = f"[[stage]] {table.get('name', k + 1)!r}"
        stage = r.build(StageSpec, table, where, COMMON_STAGE_KEYS + STAGE_KEYS[kind])
        if stage.variability is not None:
            stage = dataclasses.replace(stage, variability=r.build(
                VariabilitySpec, stage.variability, f"{where} variability"))
        if stage.sampling is not None or kind == "sampling":
            stage = dataclasses.replace(stage, sampling=r.build(
                SamplingSpec, stage.sampling or {}, f"{where} sampling"))
        stages.append(stage)
    if not stages:
        r.fail("[[stage]]", "declare at least one stage, e.g. [[stage]] name = \"popt\" "
                            "type = \"popt\"")
    spec = StudySpec(path=path, raw=raw, study=info, model=model, simulation=simulation,
                     design=design, fixed=fixed, cost=cost, metrics=metrics, screens=screens,
                     constraints=constraints, optimizer=optimizer, parallel=parallel,
                     stages=tuple(stages), report=report)
    _check_references(r, spec)
    _check_time_grids(r, spec)
    _check_sample_counts(r, spec)
    _check_methods(r, spec)
    return spec


def _check_time_grids(r, spec):
    """Every output grid the file sets fits the limits, where the file gives the stop
    time (preflight checks the others against the FMU's)."""
    stop = spec.simulation.stop_time
    if stop is None:
        return
    for where, what, interval in time_grids(spec):
        problem = time_grid_problem(stop, interval, what)
        if problem:
            r.fail(where, problem)


def time_grids(spec):
    """The output grids a study sets besides [simulation]'s, for the limits' checks.

    They are each stage's ``simulation.output_interval`` and [report]
    ``plot_interval``.

    Parameters
    ----------
    spec : StudySpec
        The study.

    Returns
    -------
    list of tuple
        (where, key, interval) per grid, for messages.
    """
    grids = []
    for stage in spec.stages:
        interval = stage.simulation.get("output_interval")
        if interval is not None:
            grids.append((f"[[stage]] {stage.name!r}", "simulation.output_interval", interval))
    if spec.report.plot_interval is not None:
        grids.append(("[report]", "plot_interval", spec.report.plot_interval))
    return grids


def _box_dimensions(spec, stage):
    """The number of variables of the box a topt or sampling stage samples."""
    if stage.type == "topt":
        return len(stage.toleranced or ())
    if stage.box is not None:
        return len(stage.box)
    around = spec.stage(stage.around) if stage.around else None
    return len(around.toleranced or ()) if around is not None else 0


def _check_sample_counts(r, spec):
    """The points a stage's sampling simulates, and a topt's corners, fit the limits: a
    full grid of n variables has max(2, round(samples^(1/n)))^n points, whatever
    `samples` says (as stages.sample_fractions builds it)."""
    for stage in spec.stages:
        where = f"[[stage]] {stage.name!r}"
        n = _box_dimensions(spec, stage) if stage.type in ("topt", "sampling") else 0
        if stage.type == "topt" and stage.corners and 2 ** n > MAX_CORNERS:
            r.fail(where, f"corners = true on {n} toleranced variables constrains "
                          f"2^{n} = {2 ** n} corners; allowed: at most {MAX_CORNERS} (each is "
                          f"a simulation per iteration): give corners = false or fewer "
                          f"toleranced variables")
        if stage.sampling is None or n < 2:
            continue
        method = stage.sampling.method or "halton"
        if method == "grid":
            per = max(2, int(round(stage.sampling.samples ** (1.0 / n))))
            if per ** n > MAX_SAMPLES:
                r.fail(where, f"sampling method = \"grid\" on {n} variables with samples = "
                              f"{stage.sampling.samples} is a grid of {per}^{n} = "
                              f"{per ** n:.3g} points; allowed: at most {MAX_SAMPLES} (each a "
                              f"simulation): give method = \"halton\" or fewer samples")


def _check_methods(r, spec):
    """A method whose package is missing is refused at load time, not at its stage."""
    for stage in spec.stages:
        if stage.type not in DESIGN_STAGES + ("topt",):
            continue
        if spec.stage_option(stage, "method") == "IPOPT":
            from ..ipopt_driver import available
            if not available():
                where = "[optimizer]" if stage.method is None else f"[[stage]] {stage.name!r}"
                r.fail(where, "method 'IPOPT' needs cyipopt, which is not installed: pip "
                              "install \"codesign-fmi[ipopt]\" (or choose SLSQP)")


def _array(r, raw, name):
    items = raw.get(name, [])
    if not isinstance(items, list):
        r.fail(f"[[{name}]]", f"must be an array of tables ([[{name}]]), got a "
                              f"{_type_name(items)}")
    return items


def _constraint_where(table, k):
    """A [[constraint]] in messages: by its name once it has one."""
    if isinstance(table, dict) and isinstance(table.get("name"), str):
        return f"[[constraint]] {table['name']!r}"
    return f"[[constraint]] {k + 1}"


def _check_references(r, spec):
    """Every stage, variable and signal a stage names is declared, in order."""
    seen = {}
    design = list(spec.design)
    for stage in spec.stages:
        where = f"[[stage]] {stage.name!r}"
        if stage.name in seen:
            r.fail(where, "a stage of this name is declared twice")
        if stage.name == "nominal":
            r.fail(where, "'nominal' names the nominal design; choose another stage name")

        def earlier(name, what, types=None):
            if name == "nominal" and what == "start":
                return
            if name not in seen:
                r.fail(where, f"key {what!r} names {name!r}, which is not an earlier stage "
                              f"(earlier: {', '.join(seen) or 'none'})")
            if types and seen[name].type not in types:
                r.fail(where, f"key {what!r} names {name!r}, a {seen[name].type} stage; "
                              f"expected a {' or '.join(types)} stage")

        for n in stage.design or ():
            if n not in spec.design:
                r.fail(where, f"key 'design' names {n!r}, which is not in [design] "
                              f"({', '.join(design)})")
        for n in stage.toleranced or ():
            if n not in spec.design:
                r.fail(where, f"key 'toleranced' names {n!r}, which is not in [design]")
        for table, what in ((stage.spans, "spans"), (stage.start_band, "start_band"),
                            (stage.current, "current"), (stage.box or {}, "box")):
            for n in table:
                if n not in spec.design:
                    r.fail(where, f"key {what!r} names {n!r}, which is not in [design]")
                if what != "box" and n not in (stage.toleranced or ()):
                    r.fail(where, f"key {what!r} names {n!r}, which is not toleranced")
        if stage.start is not None:
            earlier(stage.start, "start", DESIGN_STAGES + ("topt",))
        if stage.type in ("vopt", "sopt", "pareto"):
            if stage.reference is None:
                r.fail(where, "needs `reference`, the stage whose cost bounds it (e.g. "
                              "reference = \"popt\")")
            earlier(stage.reference, "reference", DESIGN_STAGES)
        if stage.type == "sopt" or (stage.type == "pareto" and stage.front == "sensitivity"):
            if not (stage.signals or spec.metrics.sensitivities):
                r.fail(where, "needs `signals` (or [metrics] sensitivities)")
        if stage.type == "vopt" or (stage.type == "pareto" and stage.front == "variability"):
            if stage.variability is None and spec.metrics.variability is None:
                r.fail(where, "needs `variability` (or [metrics.variability])")
        if stage.type in ("topt", "sampling") or (stage.type == "pareto"
                                                 and stage.front == "tolerance"):
            if stage.around is not None:
                earlier(stage.around, "around", DESIGN_STAGES + ("topt",))
            elif not any(s.type in DESIGN_STAGES for s in seen.values()):
                r.fail(where, "needs an earlier popt, vopt or sopt stage (or `around`)")
        if stage.type in ("topt",) or (stage.type == "pareto" and stage.front == "tolerance"):
            if not stage.toleranced:
                r.fail(where, "needs `toleranced`, the variables given tolerances")
        if stage.type == "pareto" and stage.front == "tolerance" and min(stage.margins) <= 0:
            r.fail(where, "a tolerance front needs margins > 0 (at margin 0 no box fits)")
        if stage.type == "pareto" and not stage.margins:
            r.fail(where, "needs at least one margin")
        if stage.type == "sampling":
            if stage.box is None:
                ref = seen.get(stage.around) if stage.around else None
                if ref is None or ref.type != "topt":
                    r.fail(where, "needs `box`, or `around` naming a topt stage (its box)")
        for n in stage.compare:
            earlier(n, "compare", DESIGN_STAGES)
        for n in stage.mark or ():
            earlier(n, "mark")
        seen[stage.name] = stage
    for c in spec.constraints + spec.screens:
        for n in c.stages or ():
            if n not in seen:
                r.fail(f"{c.name!r}", f"key 'stages' names {n!r}, which is not a stage")


def load_study(path, overrides=()):
    """Read and validate a study file.

    Parameters
    ----------
    path : str or pathlib.Path
        The .toml file.
    overrides : sequence of str, optional
        ``KEY=VALUE`` items, as in `parse_study`.

    Returns
    -------
    StudySpec

    Raises
    ------
    codesign.optimizer.errors.StudyFileError
        If the file does not exist or is malformed (see `parse_study`).

    Examples
    --------
    >>> from codesign.optimizer.cli import resolve_study
    >>> spec = load_study(resolve_study("double-slider"))
    >>> spec.stages[0].type, spec.model.file
    ('popt', '../fmus/double_slider.py')
    """
    path = Path(path)
    if not path.is_file():
        raise StudyFileError(f"study file {path} " + ("is a folder, not a file" if path.is_dir()
                                                       else "does not exist"))
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StudyFileError(f"{path}: not UTF-8 text: byte {exc.start} (0x{data[exc.start]:02x}) "
                             f"does not decode ({exc.reason}); TOML files are UTF-8") from None
    return parse_study(text, path, overrides)


# ---- the reference of the format, from the declarations ------------------------------------

def format_reference():
    """Every table and key of the format, from the declarations.

    Returns
    -------
    list of tuple
        (table, key, kind, default, description) per key; the default is
        "required" for a required key.
    """
    rows = []
    tables = [("[study]", StudyInfo), ("[model]", ModelSpec), ("[simulation]", SimulationSpec),
              ("[design] NAME = {...}", DesignVarSpec), ("[cost]", CostSpec),
              ("[metrics]", MetricsSpec), ("[metrics.variability]", VariabilitySpec),
              ("[metrics] functions = [{...}]", FunctionSpec), ("[[screen]]", ScreenSpec),
              ("[[constraint]]", ConstraintSpec), ("[optimizer]", OptimizerSpec),
              ("[parallel]", ParallelSpec), ("[[stage]]", StageSpec),
              ("[[stage]] sampling = {...}", SamplingSpec), ("[report]", ReportSpec),
              ("[report] plots = [{...}]", PlotPanel)]
    for title, cls in tables:
        for f in dataclasses.fields(cls):
            if "convert" not in f.metadata:
                continue
            if f.default is not dataclasses.MISSING:
                default = f.default
            elif f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
            else:
                default = None
            if f.metadata["required"]:
                default = "required"
            rows.append((title, f.name, kind_name(f.metadata["convert"]), default,
                         f.metadata["doc"]))
    return rows


def stage_keys_reference():
    """Which ``[[stage]]`` keys each stage type takes.

    Returns
    -------
    dict
        {stage type: tuple of keys}, the common ones (name, type, title) first.
    """
    return {t: COMMON_STAGE_KEYS + keys for t, keys in STAGE_KEYS.items()}


def reference_markdown():
    """The format's reference as Markdown tables (the user guide includes it).

    Returns
    -------
    str
    """
    lines, table = [], None
    for title, key_name, kind, default, doc in format_reference():
        if title != table:
            lines += ["", f"**`{title}`**", "", "| key | type | default | meaning |",
                      "|---|---|---|---|"]
            table = title
        if default == "required":
            shown = "required"
        elif default is None or default == "" or default == () or default == {}:
            shown = ""
        else:
            shown = f"`{json.dumps(list(default) if isinstance(default, tuple) else default)}`"
        lines.append(f"| `{key_name}` | {kind.replace('|', '/')} | {shown} | "
                     f"{doc.replace('|', '/')} |")
    lines += ["", "Keys of each stage type (besides `name`, `type`, `title`):", "",
              "| type | keys |", "|---|---|"]
    for t, keys in STAGE_KEYS.items():
        lines.append(f"| `{t}` | {', '.join(f'`{k}`' for k in keys)} |")
    return "\n".join(lines).strip() + "\n"

