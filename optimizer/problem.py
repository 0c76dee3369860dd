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

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ProblemError
from .evaluation import Evaluator
from .objectives import Response
from .runner import FMURunner, SimulationError, OPTIMISER_PATH


GRADIENTS = ("auto", "exact", "fd")


class ScreenedDesign(SimulationError):
    """A design refused by a screen before any simulation (a bad point)."""


@dataclass
class DesignVariable:
    name: str
    lower: float
    upper: float
    ref0: float
    ref: float
    parameter: bool            # True: an FMU parameter of the same name
    log: bool = False          # z = log(x / ref0) / log(ref / ref0)

    @property
    def span(self):
        return self.ref - self.ref0

    @property
    def log_span(self):
        return math.log(self.ref / self.ref0)

    def scale(self, x):
        if self.log:
            return math.log(x / self.ref0) / self.log_span if x > 0 else -math.inf
        return (x - self.ref0) / self.span

    def unscale(self, z):
        if self.log:
            return self.ref0 * math.exp(z * self.log_span)
        return self.ref0 + z * self.span

    def dx_dz(self, x):
        """Derivative of the physical value in the scaled variable at x."""
        return x * self.log_span if self.log else self.span


@dataclass
class Case:
    """One simulation: FMU parameters = base + sum(coefficient * design variable)."""
    name: str
    base: dict
    terms: dict                 # parameter -> {design variable: coefficient}

    def parameters(self, x):
        params = dict(self.base)
        for p, t in self.terms.items():
            params[p] = self.base.get(p, 0.0) + sum(c * x[v] for v, c in t.items())
        return params

    @property
    def varied(self):
        return list(self.terms)


@dataclass
class Objective:
    name: str
    response: Response
    ref: float | None


@dataclass
class Constraint:
    name: str
    response: Response
    lower: float | None
    upper: float | None
    ref: float


@dataclass
class Point:
    """Everything computed at one design: values (and lazily Jacobians)."""
    x: np.ndarray
    values: dict
    trajectories: dict
    jacobians: dict = field(default_factory=dict)


class DesignProblem:
    """A declared design problem on one FMU (see the module docstring).

    Parameters:
        fmu: path of the .fmu or an `FMURunner` (shared, not closed by the problem)
        name: a label for reports
        fixed: FMU parameter values set in every simulation
        relative_tolerance, output_interval, stop_time: simulation settings
        fd_step: step of the finite differences (second-order responses, and every
            response with gradients="fd"), as a fraction of each design variable's scale
        gradients: "exact", "fd" or "auto" (see the module docstring)
        mapper: a `parallel` map for the perturbed simulations of a gradient
        enforce_fmu_bounds: refuse bounds outside the FMU's min/max
        on_simulation: called after every simulation (progress reports)
    """

    def __init__(self, fmu, *, name="problem", fixed=None, relative_tolerance=1e-10,
                 output_interval=None, stop_time=None, fd_step=1e-4, gradients="auto",
                 mapper=None, enforce_fmu_bounds=True, on_simulation=None):
        if gradients not in GRADIENTS:
            raise ProblemError(f"gradients must be one of {', '.join(GRADIENTS)}, not "
                               f"{gradients!r}")
        if not (fd_step > 0 and math.isfinite(fd_step)):
            raise ProblemError(f"fd_step must be a positive number, got {fd_step!r}")
        self.runner = fmu if isinstance(fmu, FMURunner) else FMURunner(fmu, path=OPTIMISER_PATH)
        self.name = name
        self.fixed = dict(fixed or {})
        self.relative_tolerance = relative_tolerance
        self.output_interval = output_interval
        self.stop_time = stop_time
        self.fd_step = fd_step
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
        """An FMU parameter to optimise.  Bounds default to the FMU's min/max.

        log: optimise log(x) (x > 0 on its bounds; z = log(x/ref0)/log(ref/ref0))."""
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
        var = self._variable(name, lower, upper, ref, ref0, nominal, True)
        if log:
            if not (lower > 0 and var.ref0 > 0 and var.ref > 0 and math.isfinite(upper)):
                raise ProblemError(f"log-scaled {name!r} needs finite positive bounds and "
                                   f"references, got [{lower:g}, {upper:g}]")
            var.log = True
        self.variables.append(var)
        return self

    def add_screen(self, name, test):
        """A cheap test of the design alone: `test({name: value})` returns None (or
        an empty string) to accept, else the reason for refusing the design, which
        then is a bad point (`ScreenedDesign`) and is not simulated."""
        self.screens.append((name, test))
        return self

    def add_auxiliary_var(self, name, lower=-math.inf, upper=math.inf, *, ref=None, ref0=None):
        """A design variable that is not an FMU parameter (a bound, an offset).

        Its name may equal an FMU parameter's (the multibody FMUs have a
        Baumgarte `beta`): it reaches a simulation only through a case's terms."""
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
        """A simulation whose parameters are base + sum(coeff * x[var]) per parameter."""
        if name in self.cases:
            raise ProblemError(f"case {name!r} is declared twice")
        self.cases[name] = Case(name, dict(base or {}), {p: dict(t) for p, t in (terms or {}).items()})
        return self

    def add_objective(self, name, response, *, ref=None):
        if self.objective is not None:
            raise ProblemError(f"{self.name}: one objective only ({self.objective.name!r} exists)")
        self.objective = Objective(name, response, ref)
        return self

    def add_constraint(self, name, response, *, lower=None, upper=None, ref=1.0):
        if lower is None and upper is None:
            raise ProblemError(f"constraint {name!r} needs a lower or an upper bound")
        if lower is not None and upper is not None and lower > upper:
            raise ProblemError(f"constraint {name!r}: lower {lower:g} > upper {upper:g}")
        if not ref or not math.isfinite(ref):
            raise ProblemError(f"constraint {name!r}: ref must be finite and non-zero")
        self.constraints.append(Constraint(name, response, lower, upper, abs(float(ref))))
        return self

    @property
    def names(self):
        return [v.name for v in self.variables]

    @property
    def responses(self):
        items = [(self.objective.name, self.objective.response)] if self.objective else []
        return items + [(c.name, c.response) for c in self.constraints]

    # ---- setup: validate everything before the first simulation ----------------------
    def setup(self):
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
        """How gradients are computed, for reports (after setup)."""
        if self.gradient_mode == "exact":
            second = any(r.second_order for _, r in self.responses if r.case is not None)
            return ("exact (FMU sensitivity outputs)" + (
                f"; of sensitivity-based responses central differences of them, h = "
                f"{self.fd_step:g} x scale" if second else ""))
        return (f"finite differences (central, h = {self.fd_step:g} x each variable's "
                f"scale; one-sided where the FMU refuses a step past its min/max)")

    def gradient_steps(self, x):
        """The finite-difference step of each FMU parameter a design variable
        moves directly, at x (physical units)."""
        local = np.abs(self.dxdz(x))
        return {v.name: self.fd_step * float(s) for v, s in zip(self.variables, local)
                if v.parameter}

    # ---- vectors -------------------------------------------------------------------
    def vector(self, design):
        """Physical design vector from a {name: value} mapping (all names required)."""
        unknown = [n for n in design if n not in self.names]
        if unknown:
            raise ProblemError(f"{self.name}: unknown design variable(s) {', '.join(unknown)}; "
                               f"declared: {', '.join(self.names)}")
        missing = [n for n in self.names if n not in design]
        if missing:
            raise ProblemError(f"{self.name}: no start value for {', '.join(missing)}")
        return np.array([float(design[n]) for n in self.names])

    def check_start(self, x):
        for v, xi in zip(self.variables, x):
            if not (v.lower <= xi <= v.upper):
                raise ProblemError(f"start value {v.name} = {xi:g} is outside its bounds "
                                   f"[{v.lower:g}, {v.upper:g}]")

    def as_dict(self, x):
        return dict(zip(self.names, map(float, x)))

    def scale(self, x):
        return np.array([v.scale(xi) for v, xi in zip(self.variables, x)])

    def unscale(self, z):
        return np.array([v.unscale(zi) for v, zi in zip(self.variables, z)])

    @property
    def spans(self):
        return np.array([v.span for v in self.variables])

    def dxdz(self, x):
        """d(x)/d(z) per variable at x: the span, or x log(ref/ref0) if log-scaled."""
        return np.array([v.dx_dz(float(xi)) for v, xi in zip(self.variables, x)])

    def case_matrix(self, case):
        """d(parameters)/d(x) of a case: (len(case.varied), n)."""
        A = np.zeros((len(case.varied), len(self.variables)))
        for i, p in enumerate(case.varied):
            for v, c in case.terms[p].items():
                A[i, self.names.index(v)] = c
        return A

    # ---- evaluation ----------------------------------------------------------------
    def evaluate(self, x):
        """Values of every response at x (one simulation per case); cached."""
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

    def jacobian(self, x, name):
        """d(response)/d(x) (physical units), exact or by FD of the sensitivities."""
        point = self.evaluate(x)
        if name in point.jacobians:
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
                jp = self._fd_param_jacobian(r, case, A, xd, m)
            jac += jp @ A
        jx = r.x_jacobian(xd, self.names, m)
        if jx is not None:
            jac += jx
        point.jacobians[name] = jac
        return jac

    def _fd_param_jacobian(self, r, case, A, xd, m):
        """Central differences of a response in each parameter its case varies.

        The step is fd_step times the scale of the design variables that move
        that parameter.  The perturbed simulations are one batch (parallel with
        a mapper), cached and counted too.  Where a perturbed simulation fails
        outside the FMU's min/max (a strict FMU may refuse such values), the
        difference is taken one-sided, to the inside; any other failure fails
        the gradient (`SimulationError`)."""
        params = case.parameters(xd)
        jp = np.zeros((m, len(case.varied)))
        local = np.abs(self.dxdz([xd[n] for n in self.names]))
        steps = []
        for i, p in enumerate(case.varied):
            if A[i].any():
                h = self.fd_step * float(np.max(np.abs(A[i]) * local))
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
            vals = [np.asarray(r.value(t, xd), dtype=float) for t in pair]
            one_sided = params[p] in ends
            jp[:, i] = (vals[0] - vals[1]) / ((ends[0] - ends[1]) if one_sided else 2 * h)
        return jp

    # ---- scaled interface for the solvers -------------------------------------------
    def objective_ref(self, x0):
        ref = self.objective.ref
        if ref is None:
            f0 = float(self.evaluate(x0).values[self.objective.name][0])
            ref = abs(f0) if f0 != 0 and math.isfinite(f0) else 1.0
        return ref

    def constraint_rows(self, point):
        """Scaled constraints c >= 0 (scipy's convention), one block per bound."""
        out = []
        for c in self.constraints:
            g = point.values[c.name]
            if c.upper is not None:
                out.append((c.upper - g) / c.ref)
            if c.lower is not None:
                out.append((g - c.lower) / c.ref)
        return np.concatenate(out) if out else np.zeros(0)

    def constraint_jacobian_rows(self, x):
        out = []
        spans = self.dxdz(x)
        for c in self.constraints:
            j = self.jacobian(x, c.name) * spans / c.ref
            if c.upper is not None:
                out.append(-j)
            if c.lower is not None:
                out.append(j)
        return np.vstack(out) if out else np.zeros((0, len(self.variables)))

    def violation(self, point):
        """Largest constraint violation (physical units / ref), 0 if feasible."""
        rows = self.constraint_rows(point)
        return float(max(0.0, -rows.min())) if rows.size else 0.0

    def constraint_report(self, point):
        """{name: max(g - upper, lower - g)} per constraint, <= 0 when satisfied."""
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
        return self.evaluator.simulations if self.evaluator else 0

    def close(self):
        self.runner.close()


__all__ = ["DesignProblem", "DesignVariable", "ProblemError", "ScreenedDesign",
           "SimulationError"]
