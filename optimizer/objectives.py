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

__all__ = ["Response", "FinalValue", "Samples", "SensitivitySamples", "Epigraph", "Linear",
           "Integral", "Variability", "DesignFunction", "Signal", "Square", "SquaredError",
           "variability", "sens"]


def sens(var, p):
    """Name of the FMU output that holds the sensitivity of `var` with respect to `p`.

    Parameters
    ----------
    var : str
        A state or output of the FMU.
    p : str
        A parameter of the FMU.

    Returns
    -------
    str
        ``"d(var)/d(p)"``, the name this project's FMUs give that output.

    Examples
    --------
    >>> sens("theta", "L")
    'd(theta)/d(L)'
    """
    return f"d({var})/d({p})"


class Response:
    """Base class of the responses: the objective and constraint functions of a problem.

    A response reads one simulation (its `case`, a name of the problem's cases;
    None: it reads none) and returns a 1-D array of values.  Subclasses set
    the class attributes and override the methods they need.

    Attributes
    ----------
    case : str or None
        The case whose simulation the response reads ("nominal" by default).
    second_order : bool
        True if the response is built from sensitivity outputs: its gradient is
        then taken by central differences of its value (see the module docstring).
    end_only : bool
        True if it reads only the values at the end time (a simulation may then
        record a single communication step).
    """
    case = "nominal"
    second_order = False
    end_only = False      # reads only the end values of its simulation

    def outputs(self, params):
        """The output variables the response needs, given the parameters its case varies.

        Parameters
        ----------
        params : list of str
            The FMU parameters the response's case varies: an exact gradient reads
            the sensitivity outputs with respect to them (empty: values only).

        Returns
        -------
        list of str
            The output variables a simulation must record.
        """
        return []

    def value(self, traj, x):
        """The response's values at one design.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.

        Returns
        -------
        numpy.ndarray
            A 1-D array of values.

        Raises
        ------
        NotImplementedError
            On the base class: every response defines its values.
        """
        raise NotImplementedError

    def param_jacobian(self, traj, x, params):
        """The exact derivative of the values with respect to the case's parameters.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case, with the sensitivity outputs.
        x : dict
            The design, {design variable: value}.
        params : list of str
            The FMU parameters the case varies.

        Returns
        -------
        numpy.ndarray or None
            d(value)/d(params), shape (m, len(params)); None: the problem takes
            central finite differences instead (the base class's answer).
        """
        return None

    def x_jacobian(self, x, names, m):
        """The direct derivative of the values with respect to the design vector.

        Parameters
        ----------
        x : dict
            The design, {design variable: value}.
        names : list of str
            The problem's design variables, in the order of the columns.
        m : int
            The number of values of the response (the rows).

        Returns
        -------
        numpy.ndarray or None
            Shape (m, len(names)); None: no direct dependence (the base class's answer).
        """
        return None

    def describe(self):
        """A short label of the response for reports.

        Returns
        -------
        str
            The class name, unless a subclass says more.
        """
        return type(self).__name__


class FinalValue(Response):
    """The value of an output at the end time, e.g. the cost J(tf); exact gradient.

    Parameters
    ----------
    var : str
        The state or output, e.g. a cost integral the FMU integrates.
    case : str, optional
        The case whose simulation it reads (default "nominal").

    Examples
    --------
    >>> import numpy as np
    >>> from optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> r = FinalValue("y")
    >>> r.outputs(["a"])
    ['y', 'd(y)/d(a)']
    >>> r.value(traj, {}), r.param_jacobian(traj, {}, ["a"])
    (array([1.]), array([[2.]]))
    """
    end_only = True

    def __init__(self, var, case="nominal"):
        self.var, self.case = var, case

    def outputs(self, params):
        """The output and its sensitivities with respect to `params`.

        Parameters
        ----------
        params : list of str
            The FMU parameters the response's case varies: an exact gradient reads
            the sensitivity outputs with respect to them (empty: values only).

        Returns
        -------
        list of str
            The output variables a simulation must record.
        """
        return [self.var] + [sens(self.var, p) for p in params]

    def value(self, traj, x):
        """The output's value at the end time, as a one-element array.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.

        Returns
        -------
        numpy.ndarray
            Shape (1,), in the output's unit.
        """
        return np.array([traj[self.var][-1]])

    def param_jacobian(self, traj, x, params):
        """The final values of the output's sensitivity outputs.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case, with the sensitivity outputs.
        x : dict
            The design, {design variable: value}.
        params : list of str
            The FMU parameters the case varies.

        Returns
        -------
        numpy.ndarray
            Shape (1, len(params)).
        """
        return np.array([[traj[sens(self.var, p)][-1] for p in params]])

    def describe(self):
        """The label ``var(tf)``.

        Returns
        -------
        str
        """
        return f"{self.var}(tf)"


class Samples(Response):
    """An output at every output time, optionally scaled; exact gradient.

    Parameters
    ----------
    var : str
        The state or output.
    case : str, optional
        The case whose simulation it reads (default "nominal").
    scale : float, optional
        A factor applied to the values and their gradient (default 1).

    Examples
    --------
    >>> import numpy as np
    >>> from optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> Samples("y", scale=2.0).value(traj, {})
    array([0.   , 0.125, 0.5  , 1.125, 2.   ])
    """

    def __init__(self, var, case="nominal", scale=1.0):
        self.var, self.case, self.scale = var, case, float(scale)

    def outputs(self, params):
        """The output and its sensitivities with respect to `params`.

        Parameters
        ----------
        params : list of str
            The FMU parameters the response's case varies: an exact gradient reads
            the sensitivity outputs with respect to them (empty: values only).

        Returns
        -------
        list of str
            The output variables a simulation must record.
        """
        return [self.var] + [sens(self.var, p) for p in params]

    def value(self, traj, x):
        """The scaled output at every output time.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.

        Returns
        -------
        numpy.ndarray
            One value per output time.
        """
        return self.scale * traj[self.var]

    def param_jacobian(self, traj, x, params):
        """The scaled sensitivity outputs at every output time.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case, with the sensitivity outputs.
        x : dict
            The design, {design variable: value}.
        params : list of str
            The FMU parameters the case varies.

        Returns
        -------
        numpy.ndarray
            Shape (number of output times, len(params)).
        """
        return self.scale * np.column_stack([traj[sens(self.var, p)] for p in params])

    def describe(self):
        """The label ``var(t_k)``.

        Returns
        -------
        str
        """
        return f"{self.var}(t_k)"


class SensitivitySamples(Response):
    """A sensitivity output d(var)/d(wrt) at every output time; gradient by differences.

    Its gradient is a second-order sensitivity, which the FMU does not carry:
    the problem takes central differences of the exact first-order outputs
    (see the module docstring).  It is the signal of an S-opt problem.

    Parameters
    ----------
    var : str
        The state or output.
    wrt : str
        The parameter it is differentiated by.
    case : str, optional
        The case whose simulation it reads (default "nominal").
    scale : float, optional
        A factor applied to the values (default 1).

    Examples
    --------
    >>> import numpy as np
    >>> from optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> SensitivitySamples("y", "a").value(traj, {})
    array([0. , 0.5, 1. , 1.5, 2. ])
    """
    second_order = True

    def __init__(self, var, wrt, case="nominal", scale=1.0):
        self.var, self.wrt, self.case, self.scale = var, wrt, case, float(scale)

    def outputs(self, params):
        """The one sensitivity output it reads (whatever the case varies).

        Parameters
        ----------
        params : list of str
            Ignored: the gradient comes from differences of the value.

        Returns
        -------
        list of str
            ``["d(var)/d(wrt)"]``.
        """
        return [sens(self.var, self.wrt)]

    def value(self, traj, x):
        """The scaled sensitivity output at every output time.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.

        Returns
        -------
        numpy.ndarray
            One value per output time.
        """
        return self.scale * traj[sens(self.var, self.wrt)]

    def describe(self):
        """The label ``d(var)/d(wrt)(t_k)``.

        Returns
        -------
        str
        """
        return f"d({self.var})/d({self.wrt})(t_k)"


class SquaredError:
    """The integrand (a - b)^2 of a tracking cost, with its exact first-order sensitivity.

    The sensitivity is 2 (a - b) (da/dp - db/dp), read off the FMU's sensitivity
    outputs of both signals (the reference `b` may depend on the design too,
    such as the double slider's desired velocity v1d = L cos(thetad) dthetad/dt).

    Parameters
    ----------
    a : str
        The signal, e.g. "v1".
    b : str
        Its reference, e.g. "v1d".

    Examples
    --------
    >>> import numpy as np
    >>> from optimizer.evaluation import Trajectory
    >>> traj = Trajectory({}, {"time": np.array([0.0, 1.0]), "v": np.array([1.0, 3.0]),
    ...                        "r": np.array([0.0, 1.0]), "d(v)/d(L)": np.array([0.0, 1.0]),
    ...                        "d(r)/d(L)": np.array([1.0, 0.5])})
    >>> e = SquaredError("v", "r")
    >>> e.value(traj), e.sensitivity(traj, "L")
    (array([1., 4.]), array([-2.,  2.]))
    """

    def __init__(self, a, b):
        self.a, self.b = a, b

    def outputs(self, params):
        """Both signals and their sensitivities with respect to `params`.

        Parameters
        ----------
        params : list of str
            The parameters whose sensitivities `sensitivity` will be asked for.

        Returns
        -------
        list of str
            The output variables a simulation must record.
        """
        return [self.a, self.b] + [sens(v, p) for p in params for v in (self.a, self.b)]

    def value(self, traj):
        """The squared error (a - b)^2 at every output time.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            A simulation that recorded `outputs`.

        Returns
        -------
        numpy.ndarray
            One value per output time.
        """
        return (traj[self.a] - traj[self.b]) ** 2

    def sensitivity(self, traj, p):
        """The sensitivity 2 (a - b) (da/dp - db/dp) at every output time.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            A simulation that recorded `outputs([p])`.
        p : str
            The FMU parameter.

        Returns
        -------
        numpy.ndarray
            One value per output time.
        """
        e = traj[self.a] - traj[self.b]
        return 2.0 * e * (traj[sens(self.a, p)] - traj[sens(self.b, p)])

    def describe(self):
        """The label ``(a - b)^2``.

        Returns
        -------
        str
        """
        return f"({self.a} - {self.b})^2"


class Signal:
    """A plain output used as an integrand: its value and its sensitivity output.

    Parameters
    ----------
    var : str
        The state or output.

    Examples
    --------
    >>> import numpy as np
    >>> from optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> Signal("y").sensitivity(traj, "a")
    array([0. , 0.5, 1. , 1.5, 2. ])
    """

    def __init__(self, var):
        self.var = var

    def outputs(self, params):
        """The output and its sensitivities with respect to `params`.

        Parameters
        ----------
        params : list of str
            The parameters whose sensitivities `sensitivity` will be asked for.

        Returns
        -------
        list of str
            The output variables a simulation must record.
        """
        return [self.var] + [sens(self.var, p) for p in params]

    def value(self, traj):
        """The output at every output time.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            A simulation that recorded `outputs`.

        Returns
        -------
        numpy.ndarray
            One value per output time.
        """
        return traj[self.var]

    def sensitivity(self, traj, p):
        """The sensitivity output d(var)/d(p) at every output time.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            A simulation that recorded `outputs([p])`.
        p : str
            The FMU parameter.

        Returns
        -------
        numpy.ndarray
            One value per output time.
        """
        return traj[sens(self.var, p)]

    def describe(self):
        """The output's name.

        Returns
        -------
        str
        """
        return self.var


def variability(traj, integrand, variations):
    """The upper and lower variability V^u(t), V^l(t) of an integrand (eq. 4.2-4.5).

    To first order, a variation Delta p_i in [lower_i, upper_i] of each varied
    parameter changes the integrand f by sum_i df/dp_i Delta p_i.  V^u is the
    largest such change and V^l the smallest: each term takes the end of its
    interval that makes it largest (V^u) or smallest (V^l).

    Parameters
    ----------
    traj : optimizer.evaluation.Trajectory
        A simulation with the integrand's outputs and their sensitivities with
        respect to the varied parameters.
    integrand : Signal, Square or SquaredError
        The varied function f.
    variations : dict
        {parameter: (lower, upper)} with lower <= 0 <= upper, in the
        parameter's unit.

    Returns
    -------
    tuple of numpy.ndarray
        (V^u, V^l), one value per output time, in the integrand's unit;
        V^l <= 0 <= V^u.

    Examples
    --------
    >>> import numpy as np
    >>> from optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> vu, vl = variability(traj, Signal("y"), {"a": (-0.1, 0.2)})
    >>> vu, vl
    (array([0. , 0.1, 0.2, 0.3, 0.4]), array([ 0.  , -0.05, -0.1 , -0.15, -0.2 ]))
    """
    vu = 0.0
    vl = 0.0
    for p, (dl, du) in variations.items():
        s = integrand.sensitivity(traj, p)
        vu = vu + np.where(s >= 0, s * du, s * dl)
        vl = vl + np.where(s < 0, s * du, s * dl)
    return np.asarray(vu), np.asarray(vl)


class Variability(Response):
    """The upper (or lower) variability of an integrand at every output time, smooth in the design.

    The value is the concatenation over every choice of one end of each
    parameter's variation (2^n branches) of sum_i df/dp_i Delta p_i: the
    largest branch is V^u (eq. 4.2, 4.4), so ``branch <= beta`` for every
    branch is exactly ``V^u <= beta``, with smooth constraints.  With
    ``bound="lower"`` the branches are negated, so the constraint reads
    ``-V^l <= beta`` (eq. 4.3, 4.5).  Second order: its gradient is taken by
    central differences of the exact sensitivity outputs.

    Parameters
    ----------
    integrand : Signal, Square or SquaredError
        The varied function.
    variations : dict
        {parameter: (lower, upper)}, lower <= 0 <= upper, in the parameter's
        unit; at most `MAX_VARIED` parameters.
    bound : {"upper", "lower"}, optional
        Which variability (default "upper").
    case : str, optional
        The case whose simulation it reads (default "nominal").

    Raises
    ------
    ValueError
        If `bound` is neither, a variation does not contain 0, or more than
        `MAX_VARIED` parameters vary.

    Examples
    --------
    >>> import numpy as np
    >>> from optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> v = Variability(Signal("y"), {"a": (-0.1, 0.2)})
    >>> branches = v.value(traj, {}).reshape(2, -1)     # Delta a = -0.1, then +0.2
    >>> np.array_equal(branches.max(axis=0), v.envelope(traj)[0])
    True
    """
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
        """The integrand's outputs and their sensitivities to the varied parameters.

        Parameters
        ----------
        params : list of str
            Ignored: the gradient comes from differences of the value.

        Returns
        -------
        list of str
            The output variables a simulation must record.
        """
        return self.integrand.outputs(list(self.variations))

    def value(self, traj, x):
        """Every branch of the variability, concatenated (negated for the lower bound).

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.

        Returns
        -------
        numpy.ndarray
            2^n blocks of one value per output time, in the order of
            ``itertools.product`` over the variations' (lower, upper) ends.
        """
        s = {p: self.integrand.sensitivity(traj, p) for p in self.variations}
        sign = 1.0 if self.bound == "upper" else -1.0
        branches = []
        for choice in itertools.product(*[self.variations[p] for p in self.variations]):
            branches.append(sign * sum(s[p] * d for p, d in zip(self.variations, choice)))
        return np.concatenate(branches)

    def envelope(self, traj):
        """The variabilities (V^u, V^l) as eq. 4.2-4.5 define them.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case.

        Returns
        -------
        tuple of numpy.ndarray
            (V^u, V^l), one value per output time (see `variability`).
        """
        return variability(traj, self.integrand, self.variations)

    def describe(self):
        """The label ``V^u[integrand]`` (or ``V^l[...]``).

        Returns
        -------
        str
        """
        return f"V^{self.bound[0]}[{self.integrand.describe()}]"


class Epigraph(Response):
    """A min-max signal in epigraph form, ``signal - beta``, to be kept <= 0.

    With `absolute`, the rows ``-signal - beta`` follow.  With beta a design
    variable, minimising beta subject to these constraints minimises the peak
    of the signal (of its absolute value when `absolute`).

    Parameters
    ----------
    signal : Response
        The signal whose peak is bounded (its case and order are the epigraph's).
    bound : str
        The name of the design variable beta.
    absolute : bool, optional
        Bound |signal| (True, the default) or the signal itself.

    Examples
    --------
    >>> import numpy as np
    >>> from optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> e = Epigraph(Samples("y"), "beta")
    >>> e.value(traj, {"beta": 1.0})[:5]
    array([-1.    , -0.9375, -0.75  , -0.4375,  0.    ])
    >>> e.x_jacobian({"beta": 1.0}, ["L", "beta"], 10)[0]
    array([ 0., -1.])
    """

    def __init__(self, signal, bound, absolute=True):
        self.signal, self.bound, self.absolute = signal, bound, absolute
        self.case = signal.case
        self.second_order = signal.second_order
        self.end_only = signal.end_only

    def outputs(self, params):
        """The outputs of its signal.

        Parameters
        ----------
        params : list of str
            The FMU parameters the response's case varies: an exact gradient reads
            the sensitivity outputs with respect to them (empty: values only).

        Returns
        -------
        list of str
            The output variables a simulation must record.
        """
        return self.signal.outputs(params)

    def value(self, traj, x):
        """``signal - beta``, followed by ``-signal - beta`` when `absolute`.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.

        Returns
        -------
        numpy.ndarray
            The constraint values, <= 0 where the bound holds.
        """
        s = self.signal.value(traj, x)
        beta = x[self.bound]
        return np.concatenate([s - beta, -s - beta]) if self.absolute else s - beta

    def param_jacobian(self, traj, x, params):
        """The signal's exact jacobian, stacked with its negative when `absolute`.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case, with the sensitivity outputs.
        x : dict
            The design, {design variable: value}.
        params : list of str
            The FMU parameters the case varies.

        Returns
        -------
        numpy.ndarray or None
            None when the signal has no exact gradient.
        """
        j = self.signal.param_jacobian(traj, x, params)
        if j is None:
            return None
        return np.vstack([j, -j]) if self.absolute else j

    def x_jacobian(self, x, names, m):
        """The -1 of beta in every row.

        Parameters
        ----------
        x : dict
            The design, {design variable: value}.
        names : list of str
            The problem's design variables, in the order of the columns.
        m : int
            The number of values of the response (the rows).

        Returns
        -------
        numpy.ndarray
            Shape (m, len(names)), -1 in beta's column, else 0.
        """
        jac = np.zeros((m, len(names)))
        jac[:, names.index(self.bound)] = -1.0
        return jac

    def describe(self):
        """The label ``|signal| - beta`` (or ``signal - beta``).

        Returns
        -------
        str
        """
        inner = self.signal.describe()
        return f"{'|' + inner + '|' if self.absolute else inner} - {self.bound}"


class Linear(Response):
    """A linear function of the design vector alone: sum_j c_j x_j + constant.

    It reads no simulation: the objective beta of a min-max problem, or minus
    the tolerance band of T-opt.

    Parameters
    ----------
    coefficients : dict
        {design variable: coefficient}.
    constant : float, optional
        The constant term (default 0).

    Examples
    --------
    >>> f = Linear({"upper_L": -1.0, "lower_L": 1.0})
    >>> f.value(None, {"upper_L": 0.2, "lower_L": -0.1})
    array([-0.3])
    >>> f.x_jacobian({}, ["lower_L", "upper_L"], 1)
    array([[ 1., -1.]])
    """
    case = None

    def __init__(self, coefficients, constant=0.0):
        self.coefficients, self.constant = dict(coefficients), float(constant)

    def value(self, traj, x):
        """The linear function's value.

        Parameters
        ----------
        traj : None
            Unused (the response reads no simulation).
        x : dict
            The design, {design variable: value}.

        Returns
        -------
        numpy.ndarray
            Shape (1,).
        """
        return np.array([self.constant + sum(c * x[n] for n, c in self.coefficients.items())])

    def x_jacobian(self, x, names, m):
        """The coefficients, in the order of `names` (0 for a variable not in them).

        Parameters
        ----------
        x : dict
            The design, {design variable: value}.
        names : list of str
            The problem's design variables, in the order of the columns.
        m : int
            The number of values of the response (the rows).

        Returns
        -------
        numpy.ndarray
            Shape (1, len(names)).
        """
        return np.array([[self.coefficients.get(n, 0.0) for n in names]])

    def describe(self):
        """The label ``c1*x1 + c2*x2 ...``.

        Returns
        -------
        str
        """
        return " + ".join(f"{c:g}*{n}" for n, c in self.coefficients.items())


class Square:
    """The integrand var^2, with its exact first-order sensitivity 2 var d(var)/d(p).

    Parameters
    ----------
    var : str
        The state or output.

    Examples
    --------
    >>> import numpy as np
    >>> from optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> float(Square("y").sensitivity(traj, "a")[-1])    # 2 y dy/da at t = 1
    4.0
    """

    def __init__(self, var):
        self.var = var

    def outputs(self, params):
        """The output and its sensitivities with respect to `params`.

        Parameters
        ----------
        params : list of str
            The parameters whose sensitivities `sensitivity` will be asked for.

        Returns
        -------
        list of str
            The output variables a simulation must record.
        """
        return [self.var] + [sens(self.var, p) for p in params]

    def value(self, traj):
        """The square of the output at every output time.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            A simulation that recorded `outputs`.

        Returns
        -------
        numpy.ndarray
            One value per output time.
        """
        return traj[self.var] ** 2

    def sensitivity(self, traj, p):
        """The sensitivity 2 var d(var)/d(p) at every output time.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            A simulation that recorded `outputs([p])`.
        p : str
            The FMU parameter.

        Returns
        -------
        numpy.ndarray
            One value per output time.
        """
        return 2.0 * traj[self.var] * traj[sens(self.var, p)]

    def describe(self):
        """The label ``var^2``.

        Returns
        -------
        str
        """
        return f"{self.var}^2"


class Integral(Response):
    """The trapezoidal integral of an integrand over the output grid, as a cost.

    For an FMU that does not integrate its cost itself.  The gradient is exact
    to the accuracy of the quadrature: the trapezoidal integral of the
    integrand's sensitivity.

    Parameters
    ----------
    integrand : Signal, Square or SquaredError
        The function integrated over time.
    case : str, optional
        The case whose simulation it reads (default "nominal").

    Examples
    --------
    >>> import numpy as np
    >>> from optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> Integral(Signal("y")).value(traj, {})            # y = t^2 on 5 points
    array([0.34375])
    >>> Integral(Signal("y")).param_jacobian(traj, {}, ["a"])
    array([[1.]])
    """

    def __init__(self, integrand, case="nominal"):
        self.integrand, self.case = integrand, case

    def outputs(self, params):
        """The integrand's outputs and their sensitivities with respect to `params`.

        Parameters
        ----------
        params : list of str
            The FMU parameters the response's case varies: an exact gradient reads
            the sensitivity outputs with respect to them (empty: values only).

        Returns
        -------
        list of str
            The output variables a simulation must record.
        """
        return self.integrand.outputs(params)

    def value(self, traj, x):
        """The integral over the output grid.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.

        Returns
        -------
        numpy.ndarray
            Shape (1,), in the integrand's unit times seconds.
        """
        return np.array([trapezoid(self.integrand.value(traj), traj.time)])

    def param_jacobian(self, traj, x, params):
        """The integrals of the integrand's sensitivities.

        Parameters
        ----------
        traj : optimizer.evaluation.Trajectory
            The simulation of the response's case, with the sensitivity outputs.
        x : dict
            The design, {design variable: value}.
        params : list of str
            The FMU parameters the case varies.

        Returns
        -------
        numpy.ndarray
            Shape (1, len(params)).
        """
        return np.array([[trapezoid(self.integrand.sensitivity(traj, p), traj.time)
                          for p in params]])

    def describe(self):
        """The label ``integral of <integrand>``.

        Returns
        -------
        str
        """
        return f"integral of {self.integrand.describe()}"


class DesignFunction(Response):
    """A function of the design alone (no simulation), e.g. a stability margin of controller gains.

    The design passed to the functions is `base` updated with the problem's
    design variables.  Without `gradient`, the derivative is a central
    difference with step ``fd_step * max(1, |x|)`` per variable.

    Parameters
    ----------
    function : callable
        ``function(design, **options)`` returns a number or an array.
    gradient : callable, optional
        ``gradient(design, **options)`` returns {variable: derivative}, or a
        list of such dicts, one per value.
    base : dict, optional
        Values of the variables the problem does not optimise.
    options : dict, optional
        Keyword arguments of both functions.
    label : str, optional
        The label for reports (default: the function's name).
    fd_step : float, optional
        The relative step of the central differences (default 1e-7).

    Examples
    --------
    >>> margin = DesignFunction(lambda d, k: k - d["a"] * d["b"], options={"k": 4.0})
    >>> margin.value(None, {"a": 1.0, "b": 2.0})
    array([2.])
    >>> margin.x_jacobian({"a": 1.0, "b": 2.0}, ["a", "b"], 1).round(6)
    array([[-2., -1.]])
    """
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
        """The function's value(s) at the design.

        Parameters
        ----------
        traj : None
            Unused (the response reads no simulation).
        x : dict
            The design, {design variable: value}.

        Returns
        -------
        numpy.ndarray
            The function's values as a 1-D float array.
        """
        return np.atleast_1d(np.asarray(self.function(self._design(x), **self.options),
                                        dtype=float))

    def x_jacobian(self, x, names, m):
        """The derivative in the design variables: `gradient`'s, else central differences.

        Parameters
        ----------
        x : dict
            The design, {design variable: value}.
        names : list of str
            The problem's design variables, in the order of the columns.
        m : int
            The number of values of the response (the rows).

        Returns
        -------
        numpy.ndarray
            Shape (m, len(names)); 0 in the columns of variables the function
            does not receive.
        """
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
        """The label given, or the function's name.

        Returns
        -------
        str
        """
        return self.label
