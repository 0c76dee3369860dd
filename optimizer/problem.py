"""Declared design problems in the thesis's unified form (eq. 4.1):
minimise f(x) subject to lower <= g(x) <= upper and bounds on x.

    p = DesignProblem("build/double_slider_lagrange_pd.fmu", name="popt")
    for n in ("L", "k", "c", "Kp", "Kd"):
        p.add_design_var(n)                   # bounds from the FMU's min/max
    p.add_objective("J", FinalValue("J"))
    p.setup()

Design variables are FMU parameters, or auxiliary variables (the bound beta
of a min-max problem, a tolerance offset) that enter the simulations through
*cases*: each case is one simulation whose FMU parameters are an affine
function of the design vector (`add_case`).  The default case "nominal" sets
every parameter design variable to its value.

The optimiser works in scaled variables z = (x - ref0) / (ref - ref0)
(default ref0, ref = the bounds), or z = log(x / ref0) / log(ref / ref0) for
variables declared with `log=True` (positive quantities spanning decades,
such as controller gains), objectives divided by `ref` (default: the
objective's value at the start) and constraints by their `ref`.  Gradients in
z follow by the chain rule, dx/dz = span or x log(ref / ref0) (`dxdz`).

Screens (`add_screen`) are cheap tests of the design alone (e.g. a frozen-
loop stability test of controller gains): a design that fails one is a bad
point (`ScreenedDesign`, a `SimulationError`) and is never simulated.

Gradients (`gradients=`): with "exact", responses use the FMU's sensitivity
outputs `d(v)/d(p)` and the chain rule through the case's affine map; with
"fd", central finite differences of simulations in each FMU parameter a case
varies (step `fd_step` times the design variable's scale, one-sided where
the FMU refuses a step past its min/max), for an FMU without sensitivity outputs
(any FMI 2.0 FMU); "auto" (default) is "exact" when the FMU has every output
it needs.  Responses built from sensitivities (`second_order`: sensitivity
signals, variability) are always differentiated by central differences of
their value, since the FMU carries first-order sensitivities only; they need
an FMU with those outputs.  All simulations go through one cached
`Evaluator`: objective, constraints and gradients at one design share one
simulation; the perturbed simulations of one gradient are one batch, run in
parallel when the problem has a `mapper`.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ProblemError
from .evaluation import Evaluator
from .objectives import Response
from .runner import FMURunner, SimulationError, OPTIMISER_PATH, check_relative_tolerance

__all__ = ["DesignProblem", "DesignVariable", "Case", "Objective", "Constraint", "Point",
           "ScreenedDesign"]

GRADIENTS = ("auto", "exact", "fd")
DEFAULT_FD_STEP = 1e-4      # until solve chooses one from the simulations' error


class ScreenedDesign(SimulationError):
    """A design refused by a screen before any simulation: a bad point, never simulated.

    A subclass of `codesign.optimizer.runner.SimulationError`, so the solvers treat it as
    a failed simulation.
    """


@dataclass(frozen=True)
class DesignVariable:
    """One design variable: its bounds and the scaling the solver sees.

    The solver works in z = (x - ref0) / (ref - ref0), or, with `log`, in
    z = log(x / ref0) / log(ref / ref0).

    Parameters
    ----------
    name : str
        The variable's name (an FMU parameter's, when `parameter`).
    lower, upper : float
        Its bounds, in physical units.
    ref0 : float
        The value that maps to z = 0.
    ref : float
        The value that maps to z = 1.
    parameter : bool
        True if it is the FMU parameter of the same name, False for an
        auxiliary variable (a bound, an offset).
    log : bool, optional
        Optimise in log scale (default False).

    Examples
    --------
    >>> v = DesignVariable("L", 0.25, 2.5, ref0=0.25, ref=2.5, parameter=True)
    >>> v.scale(1.375), v.unscale(0.5), v.dx_dz(1.0)
    (0.5, 1.375, 2.25)
    >>> g = DesignVariable("Kp", 1.0, 1000.0, ref0=1.0, ref=1000.0, parameter=True, log=True)
    >>> round(g.scale(1000.0 ** 0.5), 12)          # half way, in log scale
    0.5
    >>> DesignVariable("L", 2.5, 0.25, ref0=0.25, ref=2.5, parameter=True)
    Traceback (most recent call last):
    ...
    codesign.optimizer.errors.ProblemError: design variable 'L': lower 2.5 > upper 0.25
    """
    name: str
    lower: float
    upper: float
    ref0: float
    ref: float
    parameter: bool            # True: an FMU parameter of the same name
    log: bool = False          # z = log(x / ref0) / log(ref / ref0)

    def __post_init__(self):
        what = f"design variable {self.name!r}"
        if math.isnan(self.lower) or math.isnan(self.upper):
            raise ProblemError(f"{what}: bounds [{self.lower:g}, {self.upper:g}] are not numbers")
        if self.lower > self.upper:
            raise ProblemError(f"{what}: lower {self.lower:g} > upper {self.upper:g}")
        if not (math.isfinite(self.ref0) and math.isfinite(self.ref)) or self.ref == self.ref0:
            raise ProblemError(f"{what}: the scaling needs finite ref0 and ref that differ, got "
                               f"ref0 = {self.ref0!r}, ref = {self.ref!r}")
        if self.log and not (self.lower > 0 and self.ref0 > 0 and self.ref > 0
                             and math.isfinite(self.upper)):
            raise ProblemError(f"log-scaled {self.name!r} needs finite positive bounds and "
                               f"references, got [{self.lower:g}, {self.upper:g}] "
                               f"(ref0 = {self.ref0:g}, ref = {self.ref:g})")

    @property
    def span(self):
        """The range of the linear scaling, ref - ref0 (physical units)."""
        return self.ref - self.ref0

    @property
    def log_span(self):
        """The range of the log scaling, log(ref / ref0)."""
        return math.log(self.ref / self.ref0)

    def scale(self, x):
        """The scaled value z of a physical value x.

        Parameters
        ----------
        x : float
            The physical value.

        Returns
        -------
        float
            z; for a log-scaled variable, -inf at x <= 0.
        """
        if self.log:
            return math.log(x / self.ref0) / self.log_span if x > 0 else -math.inf
        return (x - self.ref0) / self.span

    def unscale(self, z):
        """The physical value x of a scaled value z.

        Parameters
        ----------
        z : float
            The scaled value.

        Returns
        -------
        float
            x in physical units.
        """
        if self.log:
            return self.ref0 * math.exp(z * self.log_span)
        return self.ref0 + z * self.span

    def dx_dz(self, x):
        """The derivative of the physical value in the scaled one at x.

        Parameters
        ----------
        x : float
            The physical value.

        Returns
        -------
        float
            dx/dz: the span, or x log(ref / ref0) for a log-scaled variable.
        """
        return x * self.log_span if self.log else self.span


@dataclass
class Case:
    """One simulation of a problem, whose FMU parameters are affine in the design.

    parameters = base + sum over design variables of coefficient * x[variable],
    per parameter in `terms`; the parameters not in `terms` keep their `base`
    values (or the problem's fixed and FMU defaults).

    Parameters
    ----------
    name : str
        The case's name, as responses refer to it.
    base : dict
        {FMU parameter: value} set in this simulation.
    terms : dict
        {FMU parameter: {design variable: coefficient}}.

    Examples
    --------
    >>> c = Case("upper_L", base={"L": 1.0, "k": 100.0}, terms={"L": {"upper_L": 1.0}})
    >>> c.parameters({"upper_L": 0.05}), c.varied
    ({'L': 1.05, 'k': 100.0}, ['L'])
    """
    name: str
    base: dict
    terms: dict                 # parameter -> {design variable: coefficient}

    def parameters(self, x):
        """The FMU parameter values of this case at a design.

        Parameters
        ----------
        x : dict
            The design, {design variable: value}.

        Returns
        -------
        dict
            {FMU parameter: value}.
        """
        params = dict(self.base)
        for p, t in self.terms.items():
            params[p] = self.base.get(p, 0.0) + sum(c * x[v] for v, c in t.items())
        return params

    @property
    def varied(self):
        """The FMU parameters that depend on the design (the keys of `terms`)."""
        return list(self.terms)


@dataclass
class Objective:
    """The objective of a problem: a named response, and the value it is divided by.

    Parameters
    ----------
    name : str
        Its name in reports and in `Point.values`.
    response : codesign.optimizer.objectives.Response
        The function minimised (its first value).
    ref : float or None
        The scale of the objective (None: its absolute value at the start).
    """
    name: str
    response: Response
    ref: float | None

    def __post_init__(self):
        if self.ref is not None and not (math.isfinite(self.ref) and self.ref != 0):
            raise ProblemError(f"objective {self.name!r}: ref must be finite and non-zero "
                               f"(None: the objective's size at the start), got {self.ref!r}")


@dataclass
class Constraint:
    """A constraint of a problem: lower <= response <= upper, each value of the response.

    Parameters
    ----------
    name : str
        Its name in reports and in `Point.values`.
    response : codesign.optimizer.objectives.Response
        The constrained function.
    lower, upper : float or None
        The bounds (None: none on that side).
    ref : float
        The positive scale the solver divides the constraint by.
    """
    name: str
    response: Response
    lower: float | None
    upper: float | None
    ref: float

    def __post_init__(self):
        what = f"constraint {self.name!r}"
        if self.lower is None and self.upper is None:
            raise ProblemError(f"{what} needs a lower or an upper bound")
        if self.lower is not None and self.upper is not None and self.lower > self.upper:
            raise ProblemError(f"{what}: lower {self.lower:g} > upper {self.upper:g}")
        if not (math.isfinite(self.ref) and self.ref > 0):
            raise ProblemError(f"{what}: ref must be a positive finite number, got {self.ref!r}")


@dataclass
class Point:
    """Everything computed at one design: the values, and the jacobians as asked.

    Parameters
    ----------
    x : numpy.ndarray
        The physical design vector.
    values : dict
        {response name: numpy.ndarray of values}.
    trajectories : dict
        {case name: codesign.optimizer.evaluation.Trajectory} of the simulations read.
    jacobians : dict, optional
        {response name: d(values)/d(x)}, filled by `DesignProblem.jacobian`.
    differenced : set, optional
        The responses whose jacobian was taken by finite differences.
    """
    x: np.ndarray
    values: dict
    trajectories: dict
    jacobians: dict = field(default_factory=dict)
    differenced: set = field(default_factory=set)


class DesignProblem:
    """A declared design problem on one FMU: minimise f(x) s.t. lower <= g(x) <= upper.

    Declare the design variables, optional cases and screens, one objective
    and the constraints, then `setup` checks everything against the FMU before
    the first simulation (see the module docstring for scaling and gradients).
    Every ``add_*`` method returns the problem itself, so that declarations
    chain; the declared objects are in `variables`, `cases`, `objective`,
    `constraints` and `screens`.

    Parameters
    ----------
    fmu : str or pathlib.Path or codesign.optimizer.runner.FMURunner
        The .fmu (the problem then creates a runner on the optimiser's path),
        or a runner to share (the problem's `close` closes it too).
    name : str, optional
        A label for reports and messages (default "problem").
    fixed : dict, optional
        FMU parameter values set in every simulation.
    relative_tolerance : float, optional
        The relative tolerance of the simulations (default 1e-10).
    output_interval : float, optional
        Their output interval in s (default: the runner's; a single step when
        every response reads only end values on the embedded solvers).
    stop_time : float, optional
        Their stop time in s (default: the FMU's).
    fd_step : float, optional
        The step of the finite differences (second-order responses, and every
        response with ``gradients="fd"``), as a fraction of each design
        variable's scale.  None (the default): chosen by `codesign.optimizer.solve.solve`
        from the simulations' measured error (`codesign.optimizer.termination.fd_step_for`),
        `DEFAULT_FD_STEP` until then.
    gradients : {"auto", "exact", "fd"}, optional
        "exact": the FMU's sensitivity outputs; "fd": central differences of
        simulations (any FMU); "auto" (default): exact when the FMU has every
        sensitivity output needed.
    mapper : optional
        A map of `codesign.optimizer.parallel` that runs the independent simulations of
        one design (the cases, the steps of a gradient) in parallel.
    enforce_fmu_bounds : bool, optional
        Refuse bounds outside the FMU's min/max (default True).
    on_simulation : callable, optional
        Called with the evaluator after every simulation (progress reports).

    Raises
    ------
    codesign.optimizer.errors.ProblemError
        If a setting (`gradients`, `fd_step`, `relative_tolerance`,
        `output_interval`, `stop_time`) is not allowed; before the FMU is opened.

    Examples
    --------
    >>> from codesign.optimizer.objectives import FinalValue
    >>> p = (DesignProblem(fmu_path, name="popt")
    ...      .add_design_var("Kp").add_design_var("Kd")
    ...      .add_objective("J", FinalValue("J"))
    ...      .setup())
    >>> p.names, p.gradient_mode
    (['Kp', 'Kd'], 'exact')
    >>> x = p.vector({"Kp": 100.0, "Kd": 10.0})
    >>> J = p.evaluate(x).values["J"]           # one simulation
    >>> p.jacobian(x, "J").shape                # exact: from the same simulation
    (1, 2)
    >>> p.simulations
    1
    >>> p.close()
    """

    def __init__(self, fmu, *, name="problem", fixed=None, relative_tolerance=1e-10,
                 output_interval=None, stop_time=None, fd_step=None, gradients="auto",
                 mapper=None, enforce_fmu_bounds=True, on_simulation=None):
        if gradients not in GRADIENTS:
            raise ProblemError(f"gradients must be one of {', '.join(GRADIENTS)}, not "
                               f"{gradients!r}")
        if fd_step is not None and not (isinstance(fd_step, (int, float))
                                        and fd_step > 0 and math.isfinite(fd_step)):
            raise ProblemError(f"fd_step must be a positive number (None: chosen from the "
                               f"simulations' error), got {fd_step!r}")
        try:
            relative_tolerance = check_relative_tolerance(relative_tolerance)
        except ValueError as exc:
            raise ProblemError(str(exc)) from None
        for what, value in (("output_interval", output_interval), ("stop_time", stop_time)):
            if value is not None and not (isinstance(value, (int, float))
                                          and math.isfinite(value) and value > 0):
                raise ProblemError(f"{what} = {value!r} is not allowed: it must be a positive "
                                   f"number of seconds (None: the FMU's default)")
        self.runner = fmu if isinstance(fmu, FMURunner) else FMURunner(fmu, path=OPTIMISER_PATH)
        self.name = name
        self.fixed = dict(fixed or {})
        self.relative_tolerance = relative_tolerance
        self.output_interval = output_interval
        self.stop_time = stop_time
        self.fd_step = fd_step      # None: chosen from the simulations' error (solve)
        self._auto_fd_step = None
        self.gradients = gradients
        self.gradient_mode = None   # "exact" or "fd", decided by setup()
        self.mapper = mapper
        self.enforce_fmu_bounds = enforce_fmu_bounds
        self.on_simulation = on_simulation
        self.variables: list[DesignVariable] = []
        self.cases: dict[str, Case] = {}
        self.objective: Objective | None = None
        self.constraints: list[Constraint] = []
        self.screens: list = []
        self.screened = 0           # designs refused by a screen (never simulated)
        self._last_screened = None
        self.evaluator: Evaluator | None = None
        self._point: Point | None = None

    # ---- declaration ---------------------------------------------------------------
    def _check_new_name(self, name):
        if name in self.names:
            raise ProblemError(f"design variable {name!r} is declared twice")

    def add_design_var(self, name, lower=None, upper=None, *, ref=None, ref0=None, log=False):
        """Declare an FMU parameter to optimise.

        Parameters
        ----------
        name : str
            A Real parameter of the FMU.
        lower, upper : float, optional
            The bounds in the parameter's unit (default: the FMU's min and max).
            Equal bounds hold the variable at that value: `codesign.optimizer.solve.solve`
            leaves it out of the solver's vector.
        ref, ref0 : float, optional
            The values that map to 1 and 0 in the solver's scaled variable
            (default: the bounds).
        log : bool, optional
            Optimise log(x) (x > 0 on its bounds), for positive quantities that
            span decades such as controller gains (default False).

        Returns
        -------
        DesignProblem
            This problem (declarations chain).

        Raises
        ------
        codesign.optimizer.errors.ProblemError
            If the FMU has no Real parameter of that name, the name is declared
            twice, the bounds are not finite, are in the wrong order or leave the
            FMU's range (with `enforce_fmu_bounds`), or a log-scaled variable's
            bounds are not positive.
        """
        self._check_new_name(name)
        params = self.runner.parameters
        if name not in params:
            dv = ", ".join(self.runner.design_variables) or "none"
            raise ProblemError(f"unknown design variable {name!r}: {self.runner.path.name} "
                               f"has no parameter of that name (its design variables: {dv})")
        v = params[name]
        if v.type != "Real":
            raise ProblemError(f"design variable {name!r} is a {v.type} parameter of "
                               f"{self.runner.path.name}; only Real parameters can be optimised")
        fmin = float(v.min) if v.min is not None else -math.inf
        fmax = float(v.max) if v.max is not None else math.inf
        lower = fmin if lower is None else float(lower)
        upper = fmax if upper is None else float(upper)
        if not (math.isfinite(lower) and math.isfinite(upper)):
            raise ProblemError(f"design variable {name!r} needs finite bounds: "
                               f"{self.runner.path.name} declares [{fmin:g}, {fmax:g}]; give "
                               f"lower and upper")
        self._check_bounds(name, lower, upper)
        if self.enforce_fmu_bounds and (lower < fmin or upper > fmax):
            raise ProblemError(f"bounds [{lower:g}, {upper:g}] of {name!r} leave the FMU's "
                               f"range [{fmin:g}, {fmax:g}]")
        nominal = float(v.nominal) if v.nominal is not None else None
        if log and lower == upper and lower > 0:
            # held by equal bounds (solve leaves it out): any positive decade scales it
            ref0 = lower if ref0 is None else ref0
            ref = 10.0 * lower if ref is None else ref
        var = self._variable(name, lower, upper, ref, ref0, nominal, True)
        if log:
            var = dataclasses.replace(var, log=True)      # refused unless it can be log-scaled
        self.variables.append(var)
        return self

    def add_screen(self, name, test):
        """Declare a cheap test of the design alone, applied before any simulation.

        A refused design is a bad point (`ScreenedDesign`) and is not simulated.

        Parameters
        ----------
        name : str
            A label for reports.
        test : callable
            ``test({design variable: value})`` returns None (or "") to accept the
            design, else the reason for refusing it.

        Returns
        -------
        DesignProblem
            This problem (declarations chain).
        """
        self.screens.append((name, test))
        return self

    def add_auxiliary_var(self, name, lower=-math.inf, upper=math.inf, *, ref=None, ref0=None):
        """Declare a design variable that is not an FMU parameter (a bound, an offset).

        It reaches a simulation only through the terms of a case, so its name may
        equal an FMU parameter's (the multibody FMUs have a Baumgarte `beta`).

        Parameters
        ----------
        name : str
            The variable's name.
        lower, upper : float, optional
            Its bounds (default unbounded).
        ref, ref0 : float, optional
            The values that map to 1 and 0 in the scaled variable (default: the
            bounds when both are finite, else 0 and 1).

        Returns
        -------
        DesignProblem
            This problem (declarations chain).

        Raises
        ------
        codesign.optimizer.errors.ProblemError
            If the name is declared twice or the bounds are not numbers or in the
            wrong order.
        """
        self._check_new_name(name)
        self._check_bounds(name, float(lower), float(upper))
        self.variables.append(self._variable(name, float(lower), float(upper), ref, ref0,
                                             None, False))
        return self

    @staticmethod
    def _check_bounds(name, lower, upper):
        if math.isnan(lower) or math.isnan(upper):
            raise ProblemError(f"bounds of {name!r} are not numbers")
        if lower > upper:
            raise ProblemError(f"bounds of {name!r} are in the wrong order: lower {lower:g} > "
                               f"upper {upper:g}")

    @staticmethod
    def _variable(name, lower, upper, ref, ref0, nominal, parameter):
        if ref is None or ref0 is None:
            if math.isfinite(lower) and math.isfinite(upper) and upper > lower:
                ref0 = lower if ref0 is None else ref0
                ref = upper if ref is None else ref
            else:
                ref0 = 0.0 if ref0 is None else ref0
                ref = ref0 + (abs(nominal) if nominal else 1.0) if ref is None else ref
        if ref == ref0:
            raise ProblemError(f"scaling of {name!r}: ref and ref0 must differ")
        return DesignVariable(name, lower, upper, float(ref0), float(ref), parameter)

    def add_case(self, name, *, base=None, terms=None):
        """Declare a simulation whose parameters are base + sum(coefficient * x[variable]).

        Parameters
        ----------
        name : str
            The case's name, as responses refer to it (`Response.case`).
        base : dict, optional
            {FMU parameter: value} set in this simulation.
        terms : dict, optional
            {FMU parameter: {design variable: coefficient}}.

        Returns
        -------
        DesignProblem
            This problem (declarations chain).

        Raises
        ------
        codesign.optimizer.errors.ProblemError
            If a case of that name exists (`setup` checks the names it uses).
        """
        if name in self.cases:
            raise ProblemError(f"case {name!r} is declared twice")
        self.cases[name] = Case(name, dict(base or {}), {p: dict(t) for p, t in (terms or {}).items()})
        return self

    def add_objective(self, name, response, *, ref=None):
        """Declare the objective: the first value of `response`, minimised.

        Parameters
        ----------
        name : str
            Its name in reports and in `Point.values`.
        response : codesign.optimizer.objectives.Response
            The function minimised.
        ref : float, optional
            The scale the solver divides it by (default: its absolute value at the
            start, or 1 if that is 0).

        Returns
        -------
        DesignProblem
            This problem (declarations chain).

        Raises
        ------
        codesign.optimizer.errors.ProblemError
            If the problem has an objective already.
        """
        if self.objective is not None:
            raise ProblemError(f"{self.name}: one objective only ({self.objective.name!r} exists)")
        self.objective = Objective(name, response, ref)
        return self

    def add_constraint(self, name, response, *, lower=None, upper=None, ref=1.0):
        """Declare a constraint lower <= response <= upper on every value of `response`.

        Parameters
        ----------
        name : str
            Its name in reports and in `Point.values`.
        response : codesign.optimizer.objectives.Response
            The constrained function.
        lower, upper : float, optional
            The bounds in the response's unit; at least one.
        ref : float, optional
            The scale the solver divides the constraint by (default 1; its size is
            used).

        Returns
        -------
        DesignProblem
            This problem (declarations chain).

        Raises
        ------
        codesign.optimizer.errors.ProblemError
            If no bound is given, lower > upper, or `ref` is 0 or not finite.
        """
        if not ref or not math.isfinite(ref):       # its size is the scale
            raise ProblemError(f"constraint {name!r}: ref must be finite and non-zero")
        self.constraints.append(Constraint(name, response, lower, upper, abs(float(ref))))
        return self

    @property
    def names(self):
        """The design variables' names, in the order of the design vector."""
        return [v.name for v in self.variables]

    @property
    def responses(self):
        """The objective and the constraints as (name, response) pairs, the objective first."""
        items = [(self.objective.name, self.objective.response)] if self.objective else []
        return items + [(c.name, c.response) for c in self.constraints]

    # ---- setup: validate everything before the first simulation ----------------------
    def setup(self):
        """Check the declarations against the FMU and prepare the simulations.

        Adds the "nominal" case (every parameter design variable at its value)
        unless declared, checks that every case and response names what exists,
        that the FMU has every output needed, decides the gradient mode, and
        creates the cached evaluator.  `solve` and `evaluate` call it when needed.

        Returns
        -------
        DesignProblem
            This problem.

        Raises
        ------
        codesign.optimizer.errors.ProblemError
            If there is no design variable or no objective, a case or response
            names an unknown parameter, variable or case, or the FMU lacks an
            output the problem needs (sensitivity outputs for exact gradients or
            for responses built from sensitivities).
        """
        if not self.variables:
            raise ProblemError(f"{self.name}: no design variables")
        if self.objective is None:
            raise ProblemError(f"{self.name}: no objective")
        if "nominal" not in self.cases:
            self.cases["nominal"] = Case("nominal", {}, {v.name: {v.name: 1.0}
                                                         for v in self.variables if v.parameter})
        for case in self.cases.values():
            for p, t in case.terms.items():
                if p not in self.runner.parameters:
                    raise ProblemError(f"case {case.name!r} sets {p!r}, which is not a "
                                       f"parameter of {self.runner.path.name}")
                for v in t:
                    if v not in self.names:
                        raise ProblemError(f"case {case.name!r} uses {v!r}, which is not a "
                                           f"design variable")
        for name, r in self.responses:
            if r.case is not None and r.case not in self.cases:
                raise ProblemError(f"{name!r} reads case {r.case!r}, which is not declared")
        values = self._outputs(exact=False)
        self._require(values, "")
        second = [o for name, r in self.responses if r.case is not None and r.second_order
                  for o in r.outputs([])]
        self._require(second, " (its responses are built from sensitivities: they need an "
                              "FMU generated with these sensitivity outputs)")
        exact = self._outputs(exact=True)
        lacking = [o for o in exact if o not in self.runner.variables]
        if self.gradients == "exact":
            self._require(exact, " for exact gradients (generate the FMU with these "
                                 "sensitivities, or use gradients='fd')")
        self.gradient_mode = ("fd" if self.gradients == "fd" or (self.gradients == "auto"
                                                                 and lacking) else "exact")
        outputs = exact if self.gradient_mode == "exact" else values
        interval = self.output_interval
        if interval is None and self.runner.steps_independent_of_the_grid() and all(
                r.end_only for _, r in self.responses if r.case is not None):
            # only end values are read: one communication step.  On the embedded
            # solvers the steps do not depend on the output grid (they interpolate),
            # so the values are those of any grid, without a Python call per point.
            interval = float(self.stop_time or self.runner.stop_time)
        self.evaluator = Evaluator(self.runner, outputs,
                                   fixed=self.fixed, relative_tolerance=self.relative_tolerance,
                                   stop_time=self.stop_time, output_interval=interval,
                                   mapper=self.mapper, on_simulation=self.on_simulation)
        return self

    def _outputs(self, exact):
        """Outputs every simulation records: values only, or with the sensitivity
        outputs of the first-order responses' exact gradients."""
        outputs = []
        for _, r in self.responses:
            if r.case is not None:
                varied = self.cases[r.case].varied if exact and not r.second_order else []
                outputs += r.outputs(varied)
        return list(dict.fromkeys(outputs))

    def _require(self, outputs, why):
        missing = self.runner.missing(outputs)
        if missing:
            raise ProblemError(f"{self.name}: {self.runner.path.name} lacks the output(s) "
                               f"{', '.join(missing)} needed by the problem{why}")

    def describe_gradients(self):
        """How the gradients are computed, in words, for reports (after `setup`).

        Returns
        -------
        str
        """
        if self.gradient_mode == "exact":
            second = any(r.second_order for _, r in self.responses if r.case is not None)
            return ("exact (FMU sensitivity outputs)" + (
                f"; of sensitivity-based responses central differences of them, h = "
                f"{self.fd_step_used:g} x scale" if second else ""))
        return (f"finite differences (central, h = {self.fd_step_used:g} x each variable's "
                f"scale; one-sided where the FMU refuses a step past its min/max)")

    @property
    def fd_step_used(self):
        """The finite-difference step in use: `fd_step`, else the one chosen automatically."""
        if self.fd_step is not None:
            return self.fd_step
        return self._auto_fd_step if self._auto_fd_step is not None else DEFAULT_FD_STEP

    def choose_fd_step(self, step):
        """Set the automatic finite-difference step (when `fd_step` is None).

        Gradients already computed at the current point are dropped.

        Parameters
        ----------
        step : float
            The step, as a fraction of each design variable's scale.
        """
        if self.fd_step is None and step != self._auto_fd_step:
            self._auto_fd_step = float(step)
            if self._point is not None:
                self._point.jacobians.clear()

    def gradient_steps(self, x):
        """The finite-difference step of each FMU parameter that a design variable moves directly.

        Parameters
        ----------
        x : array_like
            The physical design vector.

        Returns
        -------
        dict
            {design variable: step} in physical units.
        """
        local = np.abs(self.dxdz(x))
        return {v.name: self.fd_step_used * float(s) for v, s in zip(self.variables, local)
                if v.parameter}

    # ---- vectors -------------------------------------------------------------------
    def vector(self, design):
        """The physical design vector of a {name: value} mapping.

        Parameters
        ----------
        design : dict
            A value for every design variable.

        Returns
        -------
        numpy.ndarray
            The values in the order of `names`.

        Raises
        ------
        codesign.optimizer.errors.ProblemError
            If a name is unknown or a design variable has no value.
        """
        unknown = [n for n in design if n not in self.names]
        if unknown:
            raise ProblemError(f"{self.name}: unknown design variable(s) {', '.join(unknown)}; "
                               f"declared: {', '.join(self.names)}")
        missing = [n for n in self.names if n not in design]
        if missing:
            raise ProblemError(f"{self.name}: no start value for {', '.join(missing)}")
        return np.array([float(design[n]) for n in self.names])

    def check_start(self, x):
        """Check that a start vector lies within the bounds.

        Parameters
        ----------
        x : array_like
            The physical design vector.

        Raises
        ------
        codesign.optimizer.errors.ProblemError
            Naming the first variable outside its bounds.
        """
        for v, xi in zip(self.variables, x):
            if not (v.lower <= xi <= v.upper):
                raise ProblemError(f"start value {v.name} = {xi:g} is outside its bounds "
                                   f"[{v.lower:g}, {v.upper:g}]")

    def as_dict(self, x):
        """The {name: value} mapping of a physical design vector.

        Parameters
        ----------
        x : array_like
            The physical design vector.

        Returns
        -------
        dict
        """
        return dict(zip(self.names, map(float, x)))

    def scale(self, x):
        """The scaled vector z of a physical design vector (see `DesignVariable.scale`).

        Parameters
        ----------
        x : array_like
            The physical design vector.

        Returns
        -------
        numpy.ndarray
        """
        return np.array([v.scale(xi) for v, xi in zip(self.variables, x)])

    def unscale(self, z):
        """The physical design vector of a scaled vector z.

        Parameters
        ----------
        z : array_like
            The scaled vector.

        Returns
        -------
        numpy.ndarray
        """
        return np.array([v.unscale(zi) for v, zi in zip(self.variables, z)])

    @property
    def spans(self):
        """The spans ref - ref0 of the design variables, in order."""
        return np.array([v.span for v in self.variables])

    def dxdz(self, x):
        """The derivative dx/dz of each variable at x: its span, or x log(ref/ref0) if log-scaled.

        Parameters
        ----------
        x : array_like
            The physical design vector.

        Returns
        -------
        numpy.ndarray
        """
        return np.array([v.dx_dz(float(xi)) for v, xi in zip(self.variables, x)])

    def case_matrix(self, case):
        """The derivative of a case's parameters in the design vector.

        Parameters
        ----------
        case : Case
            One of the problem's cases.

        Returns
        -------
        numpy.ndarray
            Shape (len(case.varied), number of design variables).
        """
        A = np.zeros((len(case.varied), len(self.variables)))
        for i, p in enumerate(case.varied):
            for v, c in case.terms[p].items():
                A[i, self.names.index(v)] = c
        return A

    # ---- evaluation ----------------------------------------------------------------
    def evaluate(self, x):
        """The values of every response at x, one simulation per case (cached).

        Screens are applied first; the cases' simulations are one batch (parallel
        with a mapper).

        Parameters
        ----------
        x : array_like
            The physical design vector.

        Returns
        -------
        Point
            The values, and the trajectories the jacobians are read from.

        Raises
        ------
        ScreenedDesign
            If a screen refuses the design.
        codesign.optimizer.runner.SimulationError
            If a case's simulation fails.
        """
        if self.evaluator is None:
            self.setup()
        x = np.asarray(x, dtype=float)
        if self._point is not None and np.array_equal(self._point.x, x):
            return self._point
        xd = self.as_dict(x)
        for sname, test in self.screens:
            reason = test(xd)
            if reason:
                if self._last_screened is None or not np.array_equal(self._last_screened, x):
                    self.screened += 1
                    self._last_screened = x.copy()
                raise ScreenedDesign(f"{self.name}: design refused by the {sname} screen "
                                     f"({reason})")
        # the cases' simulations are independent: one batch (parallel with a mapper)
        names = list(dict.fromkeys(r.case for _, r in self.responses if r.case is not None))
        runs = self.evaluator.trajectories([self.cases[c].parameters(xd) for c in names])
        for run in runs:
            if isinstance(run, SimulationError):
                raise run
        trajs = dict(zip(names, runs))
        values = {name: np.atleast_1d(np.asarray(r.value(trajs.get(r.case), xd), dtype=float))
                  for name, r in self.responses}
        self._point = Point(x.copy(), values, trajs)
        return self._point

    def jacobian(self, x, name, *, step=None):
        """The derivative of a response in the physical design vector.

        Exact, from the FMU's sensitivity outputs through the case's affine map,
        or by central differences (responses built from sensitivities, and with
        ``gradients="fd"``); cached with the point.  The names of the responses
        differenced so far at the point are in ``Point.differenced``.

        Parameters
        ----------
        x : array_like
            The physical design vector.
        name : str
            The objective's or a constraint's name.
        step : float, optional
            Difference with this step (a fraction of each variable's scale)
            instead of `fd_step_used`; the result is not cached (an error
            estimate compares two steps).

        Returns
        -------
        numpy.ndarray
            Shape (number of values, number of design variables).

        Raises
        ------
        codesign.optimizer.runner.SimulationError
            If a simulation the gradient needs fails (a step past the FMU's
            min/max is taken one-sided instead).
        """
        point = self.evaluate(x)
        if step is None and name in point.jacobians:
            return point.jacobians[name]
        r = dict(self.responses)[name]
        xd = self.as_dict(point.x)
        m = point.values[name].size
        jac = np.zeros((m, len(self.variables)))
        if r.case is not None:
            case = self.cases[r.case]
            A = self.case_matrix(case)
            traj = point.trajectories[r.case]
            exact = self.gradient_mode == "exact" and not r.second_order
            jp = r.param_jacobian(traj, xd, case.varied) if exact else None
            if jp is None:
                jp = self._fd_param_jacobian(r, case, A, xd, m,
                                             self.fd_step_used if step is None else step)
                point.differenced.add(name)
            jac += jp @ A
        jx = r.x_jacobian(xd, self.names, m)
        if jx is not None:
            jac += jx
        if step is None:
            point.jacobians[name] = jac
        return jac

    def _fd_param_jacobian(self, r, case, A, xd, m, fd_step):
        """Central differences of a response in each parameter its case varies.

        The step is fd_step times the scale of the design variables that move
        that parameter.  The perturbed simulations are one batch (parallel with
        a mapper), cached and counted too.  Where a perturbed simulation fails
        outside the FMU's min/max (a strict FMU may refuse such values), the
        difference is taken one-sided, to the inside; any other failure fails
        the gradient (`SimulationError`)."""
        params = case.parameters(xd)
        base = self.evaluator.trajectory(params)
        jp = np.zeros((m, len(case.varied)))
        local = np.abs(self.dxdz([xd[n] for n in self.names]))
        steps = []
        for i, p in enumerate(case.varied):
            if A[i].any():
                h = fd_step * float(np.max(np.abs(A[i]) * local))
                steps.append((i, p, h))
        trials = [{**params, p: params[p] + sign * h} for _, p, h in steps for sign in (1, -1)]
        trajs = self.evaluator.trajectories(trials)
        for k, (i, p, h) in enumerate(steps):
            pair = list(trajs[2 * k:2 * k + 2])
            ends = [params[p] + h, params[p] - h]
            v = self.runner.parameters[p]
            for j, t in enumerate(pair):
                if isinstance(t, SimulationError):
                    outside = ((v.max is not None and ends[j] > float(v.max))
                               or (v.min is not None and ends[j] < float(v.min)))
                    if not outside or isinstance(pair[1 - j], SimulationError):
                        raise t
                    ends[j] = params[p]
                    pair[j] = self.evaluator.trajectory(params)
            # a continuous response is differenced at the base run's extrema: an extremum
            # that changes its interval or rule between the two runs then does not count
            vals = [np.asarray(r.value(t, xd, at=base) if getattr(r, "reads_extrema", False)
                               else r.value(t, xd), dtype=float) for t in pair]
            one_sided = params[p] in ends
            jp[:, i] = (vals[0] - vals[1]) / ((ends[0] - ends[1]) if one_sided else 2 * h)
        return jp

    # ---- scaled interface for the solvers -------------------------------------------
    def objective_ref(self, x0):
        """The scale of the objective: its `ref`, else its size at `x0`.

        Parameters
        ----------
        x0 : array_like
            The physical start vector.

        Returns
        -------
        float
            The declared ref, else |f(x0)| (1 where that is 0 or not finite).
        """
        ref = self.objective.ref
        if ref is None:
            f0 = float(self.evaluate(x0).values[self.objective.name][0])
            ref = abs(f0) if f0 != 0 and math.isfinite(f0) else 1.0
        return ref

    def constraint_rows(self, point):
        """The scaled constraints in scipy's convention c >= 0, one block per bound.

        Parameters
        ----------
        point : Point
            A point from `evaluate`.

        Returns
        -------
        numpy.ndarray
            (upper - g) / ref and (g - lower) / ref for each constraint, in order.
        """
        out = []
        for c in self.constraints:
            g = point.values[c.name]
            if c.upper is not None:
                out.append((c.upper - g) / c.ref)
            if c.lower is not None:
                out.append((g - c.lower) / c.ref)
        return np.concatenate(out) if out else np.zeros(0)

    def constraint_jacobian_rows(self, x, jacobians=None):
        """The derivative of `constraint_rows` in the scaled variables z.

        Parameters
        ----------
        x : array_like
            The physical design vector.
        jacobians : dict, optional
            {constraint name: jacobian in the physical variables} to use instead
            of `jacobian`'s (e.g. Richardson-extrapolated differences).

        Returns
        -------
        numpy.ndarray
            Shape (number of rows, number of design variables).
        """
        out = []
        spans = self.dxdz(x)
        jacobians = jacobians or {}
        for c in self.constraints:
            j = (jacobians[c.name] if c.name in jacobians else self.jacobian(x, c.name)) \
                * spans / c.ref
            if c.upper is not None:
                out.append(-j)
            if c.lower is not None:
                out.append(j)
        return np.vstack(out) if out else np.zeros((0, len(self.variables)))

    def violation(self, point):
        """The largest scaled constraint violation at a point, 0 if it is feasible.

        Parameters
        ----------
        point : Point
            A point from `evaluate`.

        Returns
        -------
        float
        """
        rows = self.constraint_rows(point)
        return float(max(0.0, -rows.min())) if rows.size else 0.0

    def constraint_report(self, point):
        """How far each constraint is from its bounds, <= 0 when it holds.

        Parameters
        ----------
        point : Point
            A point from `evaluate`.

        Returns
        -------
        dict
            {constraint name: max(g - upper, lower - g)} over its values, in the
            response's unit.
        """
        out = {}
        for c in self.constraints:
            g = point.values[c.name]
            parts = []
            if c.upper is not None:
                parts.append(np.max(g - c.upper))
            if c.lower is not None:
                parts.append(np.max(c.lower - g))
            out[c.name] = float(max(parts))
        return out

    @property
    def simulations(self):
        """The simulations run so far (cache misses of the evaluator)."""
        return self.evaluator.simulations if self.evaluator else 0

    def close(self):
        """Close the problem's runner (also a runner it was given)."""
        self.runner.close()
