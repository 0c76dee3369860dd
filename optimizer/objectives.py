"""Responses: the functions f, g of the thesis's unified form (eq. 4.1),
computed from one trajectory (and its first-order sensitivity outputs).

Every response returns a 1-D array of values.  Its gradient with respect to
the FMU parameters comes from one of two places:

- exact (`param_jacobian` returns an array): read off the FMU's
  `d(v)/d(p)` outputs -- costs, states and outputs (`FinalValue`, `Samples`);
- second order (`param_jacobian` returns None): the response is itself built
  from sensitivities (`d(theta)/d(L)`, variability), whose gradient would need
  second-order sensitivities the FMU does not carry.  The problem then
  differentiates the response by central finite differences of its value,
  i.e. of the exact first-order sensitivity outputs (`problem.py`).

Responses may also depend directly on the design vector (`x_jacobian`), e.g.
the bound variable beta of an epigraph, or a tolerance band.
"""
from __future__ import annotations

import itertools

import numpy as np
from scipy.integrate import trapezoid


def sens(var, p):
    """FMU name of the sensitivity of `var` with respect to `p`."""
    return f"d({var})/d({p})"


class Response:
    """Base class.  `case` names the simulation the response reads (None: none)."""
    case = "nominal"
    second_order = False
    end_only = False      # reads only the end values of its simulation

    def outputs(self, params):
        """Output variables needed, given the FMU parameters varied in its case."""
        return []

    def value(self, traj, x):
        raise NotImplementedError

    def param_jacobian(self, traj, x, params):
        """d(value)/d(params) as (m, len(params)); None: use finite differences."""
        return None

    def x_jacobian(self, x, names, m):
        """Direct dependence on the design vector, (m, len(names)); None: zero."""
        return None

    def describe(self):
        return type(self).__name__


class FinalValue(Response):
    """`var` at the end time, e.g. the cost J(tf).  Exact gradient."""
    end_only = True

    def __init__(self, var, case="nominal"):
        self.var, self.case = var, case

    def outputs(self, params):
        return [self.var] + [sens(self.var, p) for p in params]

    def value(self, traj, x):
        return np.array([traj[self.var][-1]])

    def param_jacobian(self, traj, x, params):
        return np.array([[traj[sens(self.var, p)][-1] for p in params]])

    def describe(self):
        return f"{self.var}(tf)"


class Samples(Response):
    """`var` at every output time (a state or output).  Exact gradient."""

    def __init__(self, var, case="nominal", scale=1.0):
        self.var, self.case, self.scale = var, case, float(scale)

    def outputs(self, params):
        return [self.var] + [sens(self.var, p) for p in params]

    def value(self, traj, x):
        return self.scale * traj[self.var]

    def param_jacobian(self, traj, x, params):
        return self.scale * np.column_stack([traj[sens(self.var, p)] for p in params])

    def describe(self):
        return f"{self.var}(t_k)"


class SensitivitySamples(Response):
    """The sensitivity `d(var)/d(wrt)` at every output time.

    Its gradient is a second-order sensitivity: finite differences of the
    exact first-order outputs (see the module docstring)."""
    second_order = True

    def __init__(self, var, wrt, case="nominal", scale=1.0):
        self.var, self.wrt, self.case, self.scale = var, wrt, case, float(scale)

    def outputs(self, params):
        return [sens(self.var, self.wrt)]

    def value(self, traj, x):
        return self.scale * traj[sens(self.var, self.wrt)]

    def describe(self):
        return f"d({self.var})/d({self.wrt})(t_k)"


class SquaredError:
    """The integrand (a - b)^2 of a tracking cost, and its first-order
    sensitivity 2 (a - b)(da/dp - db/dp) from the FMU's outputs."""

    def __init__(self, a, b):
        self.a, self.b = a, b

    def outputs(self, params):
        return [self.a, self.b] + [sens(v, p) for p in params for v in (self.a, self.b)]

    def value(self, traj):
        return (traj[self.a] - traj[self.b]) ** 2

    def sensitivity(self, traj, p):
        e = traj[self.a] - traj[self.b]
        return 2.0 * e * (traj[sens(self.a, p)] - traj[sens(self.b, p)])

    def describe(self):
        return f"({self.a} - {self.b})^2"


class Signal:
    """A plain output as an 'integrand': its value and exact sensitivity d(var)/d(p)."""

    def __init__(self, var):
        self.var = var

    def outputs(self, params):
        return [self.var] + [sens(self.var, p) for p in params]

    def value(self, traj):
        return traj[self.var]

    def sensitivity(self, traj, p):
        return traj[sens(self.var, p)]

    def describe(self):
        return self.var


def variability(traj, integrand, variations):
    """Upper and lower variability V^u(t), V^l(t) of `integrand` (eq. 4.2-4.5).

    variations: {p: (delta_lower, delta_upper)} with delta_lower <= 0 <= delta_upper.
    Each term takes the variation that makes it largest (V^u) or smallest (V^l)."""
    vu = 0.0
    vl = 0.0
    for p, (dl, du) in variations.items():
        s = integrand.sensitivity(traj, p)
        vu = vu + np.where(s >= 0, s * du, s * dl)
        vl = vl + np.where(s < 0, s * du, s * dl)
    return np.asarray(vu), np.asarray(vl)


class Variability(Response):
    """The upper (or lower) variability of an integrand at every output time,
    in a form that is smooth in the design: the concatenation over every
    choice of variation per varied parameter (2^n branches) of
    sum_i df/db_i Delta b_i.  max over branches = V^u (eq. 4.2, 4.4), so
    `branch <= beta` for all branches is exactly `V^u <= beta`; for V^l
    (eq. 4.3, 4.5) the branches are negated (so `-V^l <= beta`).

    Second order: gradient by finite differences of the exact sensitivities."""
    second_order = True
    MAX_VARIED = 4

    def __init__(self, integrand, variations, bound="upper", case="nominal"):
        if bound not in ("upper", "lower"):
            raise ValueError(f"variability bound must be 'upper' or 'lower', not {bound!r}")
        for p, (dl, du) in variations.items():
            if not dl <= 0 <= du:
                raise ValueError(f"variation of {p} must satisfy lower <= 0 <= upper, got "
                                 f"({dl}, {du})")
        if len(variations) > self.MAX_VARIED:
            raise ValueError(f"at most {self.MAX_VARIED} varied parameters (2^n branches), "
                             f"got {len(variations)}")
        self.integrand, self.variations = integrand, dict(variations)
        self.bound, self.case = bound, case

    def outputs(self, params):
        return self.integrand.outputs(list(self.variations))

    def value(self, traj, x):
        s = {p: self.integrand.sensitivity(traj, p) for p in self.variations}
        sign = 1.0 if self.bound == "upper" else -1.0
        branches = []
        for choice in itertools.product(*[self.variations[p] for p in self.variations]):
            branches.append(sign * sum(s[p] * d for p, d in zip(self.variations, choice)))
        return np.concatenate(branches)

    def envelope(self, traj):
        """(V^u, V^l) as eq. 4.2-4.5 define them."""
        return variability(traj, self.integrand, self.variations)

    def describe(self):
        return f"V^{self.bound[0]}[{self.integrand.describe()}]"


class Epigraph(Response):
    """Min-max in epigraph form: `signal - beta` (and `-signal - beta` when
    `absolute`), to be constrained `<= 0`, with beta a design variable."""

    def __init__(self, signal, bound, absolute=True):
        self.signal, self.bound, self.absolute = signal, bound, absolute
        self.case = signal.case
        self.second_order = signal.second_order
        self.end_only = signal.end_only

    def outputs(self, params):
        return self.signal.outputs(params)

    def value(self, traj, x):
        s = self.signal.value(traj, x)
        beta = x[self.bound]
        return np.concatenate([s - beta, -s - beta]) if self.absolute else s - beta

    def param_jacobian(self, traj, x, params):
        j = self.signal.param_jacobian(traj, x, params)
        if j is None:
            return None
        return np.vstack([j, -j]) if self.absolute else j

    def x_jacobian(self, x, names, m):
        jac = np.zeros((m, len(names)))
        jac[:, names.index(self.bound)] = -1.0
        return jac

    def describe(self):
        inner = self.signal.describe()
        return f"{'|' + inner + '|' if self.absolute else inner} - {self.bound}"


class Linear(Response):
    """sum_j c_j x_j + constant, of the design vector only (no simulation):
    the bound variable beta, or minus the tolerance band."""
    case = None

    def __init__(self, coefficients, constant=0.0):
        self.coefficients, self.constant = dict(coefficients), float(constant)

    def value(self, traj, x):
        return np.array([self.constant + sum(c * x[n] for n, c in self.coefficients.items())])

    def x_jacobian(self, x, names, m):
        return np.array([[self.coefficients.get(n, 0.0) for n in names]])

    def describe(self):
        return " + ".join(f"{c:g}*{n}" for n, c in self.coefficients.items())


class Square:
    """The integrand var^2 and its first-order sensitivity 2 var d(var)/d(p)."""

    def __init__(self, var):
        self.var = var

    def outputs(self, params):
        return [self.var] + [sens(self.var, p) for p in params]

    def value(self, traj):
        return traj[self.var] ** 2

    def sensitivity(self, traj, p):
        return 2.0 * traj[self.var] * traj[sens(self.var, p)]

    def describe(self):
        return f"{self.var}^2"


class Integral(Response):
    """The trapezoidal integral of an integrand (`Signal`, `Square`,
    `SquaredError`) over the output grid: a cost for an FMU that does not
    integrate one itself.  Exact gradient from the integrand's sensitivity
    (to the accuracy of the quadrature on the output grid)."""

    def __init__(self, integrand, case="nominal"):
        self.integrand, self.case = integrand, case

    def outputs(self, params):
        return self.integrand.outputs(params)

    def value(self, traj, x):
        return np.array([trapezoid(self.integrand.value(traj), traj.time)])

    def param_jacobian(self, traj, x, params):
        return np.array([[trapezoid(self.integrand.sensitivity(traj, p), traj.time)
                          for p in params]])

    def describe(self):
        return f"integral of {self.integrand.describe()}"


class DesignFunction(Response):
    """A function of the design alone (no simulation), e.g. a stability margin
    of controller gains: `function(design, **options)` returns a number or an
    array; `gradient(design, **options)` (optional) returns {name: derivative}
    or a list of such per value, else central differences of the function are
    used (step `fd_step` times the variable's size, at least fd_step).  The
    design passed is `base` updated with the problem's variables."""
    case = None

    def __init__(self, function, gradient=None, *, base=None, options=None, label=None,
                 fd_step=1e-7):
        self.function, self.gradient = function, gradient
        self.base, self.options = dict(base or {}), dict(options or {})
        self.label = label or getattr(function, "__name__", "function")
        self.fd_step = fd_step

    def _design(self, x):
        return {**self.base, **{n: float(v) for n, v in x.items()}}

    def value(self, traj, x):
        return np.atleast_1d(np.asarray(self.function(self._design(x), **self.options),
                                        dtype=float))

    def x_jacobian(self, x, names, m):
        d = self._design(x)
        jac = np.zeros((m, len(names)))
        if self.gradient is not None:
            g = self.gradient(d, **self.options)
            rows = g if isinstance(g, (list, tuple)) else [g]
            for i, row in enumerate(rows):
                for n, v in row.items():
                    if n in names:
                        jac[i, names.index(n)] = v
            return jac
        for j, n in enumerate(names):
            if n not in x:
                continue
            h = self.fd_step * max(1.0, abs(d[n]))
            up, down = dict(d), dict(d)
            up[n] += h
            down[n] -= h
            jac[:, j] = (np.atleast_1d(self.function(up, **self.options))
                         - np.atleast_1d(self.function(down, **self.options))) / (2 * h)
        return jac

    def describe(self):
        return self.label
