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

Signals sampled on the output grid (`Samples`, `SensitivitySamples`,
`Variability`) can be read `continuous`: instead of one value per output
time, the largest and the smallest value on every output interval of the
piecewise cubic through the samples (`codesign.optimizer.peaks`), so that a peak
between two output times counts.  There are always 2 (n - 1) such values
for n output times (a fixed number of constraint rows, as SLSQP needs), each
continuous and piecewise smooth in the design.  With `time_derivatives` the
cubic is the Hermite interpolant of the values and of their recorded time
derivatives ``der(<name>)`` (which this project's FMUs expose for every
state, sensitivity states included); without, the four-point cubic (of the
cubics through four output times containing an interval, the one departing
least beyond its samples).  The functions `peak_abs_of` and
`variability_peak` give the same continuous peaks of a trajectory for
reports.
"""
from __future__ import annotations

import itertools

import numpy as np
from scipy.integrate import trapezoid

from .peaks import PiecewiseCubic, der, peak, peak_abs

__all__ = ["Response", "FinalValue", "Samples", "SensitivitySamples", "Epigraph", "Linear",
           "Integral", "Variability", "DesignFunction", "Signal", "Square", "SquaredError",
           "variability", "sens", "split_sens", "peak_abs_of", "variability_peak", "with_time_derivatives"]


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


def split_sens(name):
    """The variable and the parameter of a sensitivity output's name: `sens` read back.

    Parameters
    ----------
    name : str
        A variable name.

    Returns
    -------
    tuple
        ``(var, p)`` for ``"d(var)/d(p)"`` (`var` may itself be a sensitivity:
        the parameter is what follows the last ``)/d(``, since a parameter's
        name has no parentheses); ``(None, None)`` for any other name.

    Examples
    --------
    >>> split_sens("d(theta)/d(L)")
    ('theta', 'L')
    >>> split_sens("theta")
    (None, None)
    """
    if name.startswith("d(") and name.endswith(")") and ")/d(" in name:
        var, _, p = name[2:-1].rpartition(")/d(")
        return var, p
    return None, None


def peak_abs_of(traj, name):
    """The continuous peak of |name(t)| in a trajectory (`codesign.optimizer.peaks.peak_abs`).

    Hermite where the trajectory also holds ``der(name)``, else the
    four-point cubic (`codesign.optimizer.peaks`).

    Parameters
    ----------
    traj : codesign.optimizer.evaluation.Trajectory
        A simulation that recorded `name`.
    name : str
        A state or output (e.g. a sensitivity output).

    Returns
    -------
    float
        At least the largest |sample|.

    Examples
    --------
    >>> import numpy as np
    >>> from codesign.optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 7)
    >>> w = 2 * np.pi
    >>> traj = Trajectory({}, {"time": t, "y": np.sin(w * t - np.pi / 3),
    ...                        "der(y)": w * np.cos(w * t - np.pi / 3)})
    >>> round(float(np.max(np.abs(traj["y"]))), 4), round(peak_abs_of(traj, "y"), 4)
    (0.866, 0.9969)
    """
    rate = traj[der(name)] if der(name) in traj else None
    return peak_abs(traj.time, traj[name], rate)


def with_time_derivatives(make, variables):
    """A sampled response read with the Hermite rule if the FMU records the der() it needs.

    Parameters
    ----------
    make : callable
        ``make(time_derivatives=...)`` returns the response (e.g. a
        ``functools.partial`` of `Samples` with ``continuous=True``).
    variables : collection of str
        The FMU's variables (`codesign.optimizer.runner.FMURunner.variables`).

    Returns
    -------
    Response
        ``make(time_derivatives=True)`` when every output its value reads is a
        variable of the FMU, else ``make(time_derivatives=False)``.

    Examples
    --------
    >>> from functools import partial
    >>> r = with_time_derivatives(partial(Samples, "u", continuous=True), {"u", "theta"})
    >>> r.time_derivatives, r.outputs([])
    (False, ['u'])
    """
    r = make(time_derivatives=True)
    if all(n in variables for n in r.outputs([])):
        return r
    return make(time_derivatives=False)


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
        traj : codesign.optimizer.evaluation.Trajectory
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
        traj : codesign.optimizer.evaluation.Trajectory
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
    >>> from codesign.optimizer.evaluation import Trajectory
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
        traj : codesign.optimizer.evaluation.Trajectory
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
        traj : codesign.optimizer.evaluation.Trajectory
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


class _Sampled(Response):
    """A signal sampled at the output times, read on the grid or `continuous`ly.

    On the grid, the values are the samples.  Read continuous, they are the
    largest value of the piecewise cubic through the samples on every output
    interval, then the smallest (`codesign.optimizer.peaks`): 2 (n - 1) values for n
    output times, whatever the design.  Subclasses say which smooth series
    they sample (`series`).
    """
    continuous = False
    time_derivatives = False
    reads_extrema = True        # value(traj, x, at=...) reads at another trajectory's extrema

    def series(self, traj):
        """The smooth signals the response samples, with their time derivatives.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The simulation of the response's case.

        Returns
        -------
        list of tuple
            (values, derivatives) at the output times; derivatives is None
            without `time_derivatives`.
        """
        raise NotImplementedError

    def _pieces(self, traj):
        return [PiecewiseCubic(traj.time, y, dy if self.time_derivatives else None)
                for y, dy in self.series(traj)]

    def extrema(self, traj, x, at=None):
        """The largest and the smallest value of each series, per output interval or sample.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.
        at : codesign.optimizer.evaluation.Trajectory, optional
            Read `traj`'s interpolants where the extrema of this trajectory's are
            (the same times, by the same rules): a smooth function of the data,
            whose differences are the extrema's derivatives (envelope theorem:
            an extremum's own move does not count).  What finite differences of
            a continuous response take, so that an extremum that changes its
            interval or its rule between two perturbed runs does not.

        Returns
        -------
        tuple of numpy.ndarray
            (upper, lower): continuous, the interpolants' maxima and minima on
            every output interval, series after series; on the grid, the
            samples twice.
        """
        if not self.continuous:
            s = np.concatenate([y for y, _ in self.series(traj)])
            return s, s
        if at is None:
            pieces = self._pieces(traj)
            return (np.concatenate([pc.maxima().value for pc in pieces]),
                    np.concatenate([pc.minima().value for pc in pieces]))
        upper, lower = [], []
        for pc, (y, dy) in zip(self._pieces(at), self.series(traj)):
            dy = dy if self.time_derivatives else None
            upper.append(pc.at(pc.maxima(), y, dy))
            lower.append(pc.at(pc.minima(), y, dy))
        return np.concatenate(upper), np.concatenate(lower)

    def _label(self, name):
        return f"{name}(t)" if self.continuous else f"{name}(t_k)"


class Samples(_Sampled):
    """An output at every output time, optionally scaled; exact gradient.

    Read `continuous`, the values are the largest value of the output's
    interpolant on every output interval, then the smallest (see `_Sampled`):
    bounding them bounds the output between the output times too.  The
    gradient stays exact: at the fixed time of each extremum the interpolant
    is a linear combination of the node data, so its derivative is the same
    combination of the nodes' sensitivity outputs (and, with
    `time_derivatives`, of their time derivatives ``der(d(var)/d(p))``).

    Parameters
    ----------
    var : str
        The state or output.
    case : str, optional
        The case whose simulation it reads (default "nominal").
    scale : float, optional
        A factor applied to the values and their gradient (default 1).
    continuous : bool, optional
        Read the interpolant's extrema per output interval (default False: the samples).
    time_derivatives : bool, optional
        With `continuous`: the Hermite interpolant of the values and of the
        recorded ``der(var)`` (default False: the four-point cubic).

    Examples
    --------
    >>> import numpy as np
    >>> from codesign.optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> Samples("y", scale=2.0).value(traj, {})
    array([0.   , 0.125, 0.5  , 1.125, 2.   ])
    >>> traj.data["z"] = t * (0.6 - t)                   # its peak 0.09 at t = 0.3
    >>> traj["z"]
    array([ 0.    ,  0.0875,  0.05  , -0.1125, -0.4   ])
    >>> Samples("z", continuous=True).value(traj, {}).reshape(2, -1)   # maxima, then minima
    array([[ 0.0875,  0.09  ,  0.05  , -0.1125],
           [ 0.    ,  0.05  , -0.1125, -0.4   ]])
    """

    def __init__(self, var, case="nominal", scale=1.0, *, continuous=False,
                 time_derivatives=False):
        self.var, self.case, self.scale = var, case, float(scale)
        self.continuous, self.time_derivatives = bool(continuous), bool(time_derivatives)

    def _hermite(self):
        return self.continuous and self.time_derivatives

    def outputs(self, params):
        """The output and its sensitivities with respect to `params`, and their der() if read.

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
        names = [self.var] + [sens(self.var, p) for p in params]
        return names + [der(n) for n in names] if self._hermite() else names

    def series(self, traj):
        """The scaled output and, with `time_derivatives`, its scaled der().

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The simulation of the response's case.

        Returns
        -------
        list of tuple
            One (values, derivatives or None).
        """
        dy = self.scale * traj[der(self.var)] if self._hermite() else None
        return [(self.scale * traj[self.var], dy)]

    def value(self, traj, x, at=None):
        """The scaled output at every output time, or its interpolant's extrema per interval.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.
        at : codesign.optimizer.evaluation.Trajectory, optional
            Read continuous: at the extrema of this trajectory's interpolants
            (`_Sampled.extrema`), as finite differences of the response do.

        Returns
        -------
        numpy.ndarray
            One value per output time; continuous, the n - 1 interval maxima
            followed by the n - 1 interval minima.
        """
        if not self.continuous:
            return self.scale * traj[self.var]
        return np.concatenate(self.extrema(traj, x, at))

    def extrema_jacobian(self, traj, x, params):
        """The exact derivative of `extrema` with respect to the case's parameters.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The simulation of the response's case, with the sensitivity outputs.
        x : dict
            The design, {design variable: value}.
        params : list of str
            The FMU parameters the case varies.

        Returns
        -------
        tuple of numpy.ndarray
            The derivatives of (upper, lower), each of shape (rows, len(params)).
        """
        def column(p):
            s = self.scale * traj[sens(self.var, p)]
            return s, (self.scale * traj[der(sens(self.var, p))] if self._hermite() else None)

        if not self.continuous:
            j = np.column_stack([column(p)[0] for p in params])
            return j, j
        pc, = self._pieces(traj)
        upper, lower = pc.maxima(), pc.minima()
        cols = [column(p) for p in params]
        return (np.column_stack([pc.at(upper, s, ds) for s, ds in cols]),
                np.column_stack([pc.at(lower, s, ds) for s, ds in cols]))

    def param_jacobian(self, traj, x, params):
        """The scaled sensitivity outputs at every output time, or at each extremum's time.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The simulation of the response's case, with the sensitivity outputs.
        x : dict
            The design, {design variable: value}.
        params : list of str
            The FMU parameters the case varies.

        Returns
        -------
        numpy.ndarray
            Shape (number of values, len(params)).
        """
        upper, lower = self.extrema_jacobian(traj, x, params)
        return np.vstack([upper, lower]) if self.continuous else upper

    def describe(self):
        """The label ``var(t_k)`` (``var(t)`` continuous).

        Returns
        -------
        str
        """
        return self._label(self.var)


class SensitivitySamples(_Sampled):
    """A sensitivity output d(var)/d(wrt) at every output time; gradient by differences.

    Its gradient is a second-order sensitivity, which the FMU does not carry:
    the problem takes central differences of the exact first-order outputs
    (see the module docstring).  It is the signal of an S-opt problem.
    Read `continuous`, its values are the interpolant's largest and smallest
    value on every output interval (see `_Sampled`).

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
    continuous : bool, optional
        Read the interpolant's extrema per output interval (default False: the samples).
    time_derivatives : bool, optional
        With `continuous`: the Hermite interpolant with the recorded
        ``der(d(var)/d(wrt))`` (a sensitivity state's; default False: the
        four-point cubic).

    Examples
    --------
    >>> import numpy as np
    >>> from codesign.optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> SensitivitySamples("y", "a").value(traj, {})
    array([0. , 0.5, 1. , 1.5, 2. ])
    """
    second_order = True

    def __init__(self, var, wrt, case="nominal", scale=1.0, *, continuous=False,
                 time_derivatives=False):
        self.var, self.wrt, self.case, self.scale = var, wrt, case, float(scale)
        self.continuous, self.time_derivatives = bool(continuous), bool(time_derivatives)

    def outputs(self, params):
        """The one sensitivity output it reads (and its der() with the Hermite rule).

        Parameters
        ----------
        params : list of str
            Ignored: the gradient comes from differences of the value.

        Returns
        -------
        list of str
            ``["d(var)/d(wrt)"]``, then ``"der(d(var)/d(wrt))"`` if read.
        """
        name = sens(self.var, self.wrt)
        return [name, der(name)] if self.continuous and self.time_derivatives else [name]

    def series(self, traj):
        """The scaled sensitivity output and, with `time_derivatives`, its scaled der().

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The simulation of the response's case.

        Returns
        -------
        list of tuple
            One (values, derivatives or None).
        """
        name = sens(self.var, self.wrt)
        dy = (self.scale * traj[der(name)] if self.continuous and self.time_derivatives
              else None)
        return [(self.scale * traj[name], dy)]

    def value(self, traj, x, at=None):
        """The scaled sensitivity output at every output time, or its extrema per interval.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.
        at : codesign.optimizer.evaluation.Trajectory, optional
            Read continuous: at the extrema of this trajectory's interpolants
            (`_Sampled.extrema`), as finite differences of the response do.

        Returns
        -------
        numpy.ndarray
            One value per output time; continuous, the n - 1 interval maxima
            followed by the n - 1 interval minima.
        """
        if not self.continuous:
            return self.scale * traj[sens(self.var, self.wrt)]
        return np.concatenate(self.extrema(traj, x, at))

    def describe(self):
        """The label ``d(var)/d(wrt)(t_k)`` (``(t)`` continuous).

        Returns
        -------
        str
        """
        return self._label(f"d({self.var})/d({self.wrt})")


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
    >>> from codesign.optimizer.evaluation import Trajectory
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
        traj : codesign.optimizer.evaluation.Trajectory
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
        traj : codesign.optimizer.evaluation.Trajectory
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

    def rate_outputs(self, params):
        """The der() outputs the time derivative of the sensitivities reads.

        Parameters
        ----------
        params : list of str
            The parameters.

        Returns
        -------
        list of str
            der(a), der(b) and der(d(a)/d(p)), der(d(b)/d(p)) for each p.
        """
        return [der(self.a), der(self.b)] + [der(sens(v, p)) for p in params
                                             for v in (self.a, self.b)]

    def sensitivity_rate(self, traj, p):
        """The time derivative of `sensitivity`, if the trajectory holds the der() it needs.

        d/dt [2 (a - b) (a_p - b_p)] = 2 (a' - b') (a_p - b_p) + 2 (a - b) (a_p' - b_p').

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            A simulation.
        p : str
            The FMU parameter.

        Returns
        -------
        numpy.ndarray or None
            One value per output time; None if a der() output is not recorded.
        """
        if any(n not in traj for n in self.rate_outputs([p])):
            return None
        a, b = self.a, self.b
        return 2.0 * ((traj[der(a)] - traj[der(b)]) * (traj[sens(a, p)] - traj[sens(b, p)])
                      + (traj[a] - traj[b]) * (traj[der(sens(a, p))] - traj[der(sens(b, p))]))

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
    >>> from codesign.optimizer.evaluation import Trajectory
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
        traj : codesign.optimizer.evaluation.Trajectory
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
        traj : codesign.optimizer.evaluation.Trajectory
            A simulation that recorded `outputs([p])`.
        p : str
            The FMU parameter.

        Returns
        -------
        numpy.ndarray
            One value per output time.
        """
        return traj[sens(self.var, p)]

    def rate_outputs(self, params):
        """The der() outputs the time derivative of the sensitivities reads.

        Parameters
        ----------
        params : list of str
            The parameters.

        Returns
        -------
        list of str
            der(d(var)/d(p)) for each p.
        """
        return [der(sens(self.var, p)) for p in params]

    def sensitivity_rate(self, traj, p):
        """The time derivative of `sensitivity`, if the trajectory holds der(d(var)/d(p)).

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            A simulation.
        p : str
            The FMU parameter.

        Returns
        -------
        numpy.ndarray or None
            One value per output time; None if it is not recorded.
        """
        name = der(sens(self.var, p))
        return traj[name] if name in traj else None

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
    traj : codesign.optimizer.evaluation.Trajectory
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
    >>> from codesign.optimizer.evaluation import Trajectory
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


def _branches(traj, integrand, variations, sign, rates):
    """The 2^n branches sign * sum_i df/dp_i Delta p_i of a variability, with their
    time derivatives when `rates` (None where a der() output is not recorded)."""
    s = {p: integrand.sensitivity(traj, p) for p in variations}
    ds = {p: integrand.sensitivity_rate(traj, p) for p in variations} if rates else {}
    have_rates = bool(rates) and all(v is not None for v in ds.values())
    zero = np.zeros_like(traj.time)
    out = []
    for choice in itertools.product(*[variations[p] for p in variations]):
        y = sign * sum((s[p] * d for p, d in zip(variations, choice)), zero)
        dy = (sign * sum((ds[p] * d for p, d in zip(variations, choice)), zero)
              if have_rates else None)
        out.append((y, dy))
    return out


MAX_BRANCHED = 12     # variability_peak: beyond 2^12 branches, the envelope is interpolated


def variability_peak(traj, integrand, variations, bound="upper"):
    """The continuous peak of a variability: max over t of V^u(t), or of -V^l(t).

    V^u is, at every time, the largest of the 2^n branches sum_i df/dp_i
    Delta p_i (`Variability`); each branch is a smooth signal, so the peak of
    V^u is the largest of the branches' continuous peaks (`codesign.optimizer.peaks`):
    Hermite where the trajectory holds the der() outputs the integrand's
    sensitivities need (`rate_outputs`), else the four-point cubic.  These
    are the values the rows of a continuous `Variability` bound.  Beyond
    `MAX_BRANCHED` varied parameters, the envelope itself is interpolated by
    the four-point cubic (its kinks, where a sensitivity changes sign, are
    then read as `codesign.optimizer.peaks` reads kinks).

    Parameters
    ----------
    traj : codesign.optimizer.evaluation.Trajectory
        A simulation with the integrand's outputs and their sensitivities (and
        der() outputs, for the Hermite rule).
    integrand : Signal, Square or SquaredError
        The varied function.
    variations : dict
        {parameter: (lower, upper)}, lower <= 0 <= upper.
    bound : {"upper", "lower"}, optional
        max V^u (default) or max -V^l.

    Returns
    -------
    float
        In the integrand's unit; at least the largest sample of V^u (-V^l).

    Examples
    --------
    >>> import numpy as np
    >>> from codesign.optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 3.0, 4)
    >>> traj = Trajectory({}, {"time": t, "y": t, "d(y)/d(a)": t * (3.0 - t)})
    >>> round(variability_peak(traj, Signal("y"), {"a": (-0.1, 0.2)}), 12)   # 0.2 max(t (3 - t))
    0.45
    """
    sign = 1.0 if bound == "upper" else -1.0
    if len(variations) > MAX_BRANCHED:
        vu, vl = variability(traj, integrand, variations)
        return peak(traj.time, vu if bound == "upper" else -vl)
    return max(peak(traj.time, y, dy)
               for y, dy in _branches(traj, integrand, variations, sign, rates=True))


class Variability(_Sampled):
    """The upper (or lower) variability of an integrand at every output time, smooth in the design.

    The value is the concatenation over every choice of one end of each
    parameter's variation (2^n branches) of sum_i df/dp_i Delta p_i: the
    largest branch is V^u (eq. 4.2, 4.4), so ``branch <= beta`` for every
    branch is exactly ``V^u <= beta``, with smooth constraints.  With
    ``bound="lower"`` the branches are negated, so the constraint reads
    ``-V^l <= beta`` (eq. 4.3, 4.5).  Second order: its gradient is taken by
    central differences of the exact sensitivity outputs.  Read `continuous`,
    each branch gives the largest value of its interpolant on every output
    interval instead of its samples (`codesign.optimizer.peaks`), so the bound holds
    between the output times too.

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
    continuous : bool, optional
        Read each branch's interpolant maxima per output interval (default
        False: the samples).
    time_derivatives : bool, optional
        With `continuous`: the Hermite interpolant, with the time derivatives
        of the sensitivities from the recorded der() outputs (the integrand's
        `rate_outputs`; default False: the four-point cubic).

    Raises
    ------
    ValueError
        If `bound` is neither, a variation does not contain 0, or more than
        `MAX_VARIED` parameters vary.

    Examples
    --------
    >>> import numpy as np
    >>> from codesign.optimizer.evaluation import Trajectory
    >>> t = np.linspace(0.0, 1.0, 5)
    >>> traj = Trajectory({}, {"time": t, "y": t**2, "d(y)/d(a)": 2 * t})
    >>> v = Variability(Signal("y"), {"a": (-0.1, 0.2)})
    >>> branches = v.value(traj, {}).reshape(2, -1)     # Delta a = -0.1, then +0.2
    >>> np.array_equal(branches.max(axis=0), v.envelope(traj)[0])
    True
    """
    second_order = True
    MAX_VARIED = 4

    def __init__(self, integrand, variations, bound="upper", case="nominal", *,
                 continuous=False, time_derivatives=False):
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
        self.continuous, self.time_derivatives = bool(continuous), bool(time_derivatives)

    def outputs(self, params):
        """The integrand's outputs and their sensitivities to the varied parameters.

        Parameters
        ----------
        params : list of str
            Ignored: the gradient comes from differences of the value.

        Returns
        -------
        list of str
            The output variables a simulation must record (with the der()
            outputs of the Hermite rule).
        """
        names = self.integrand.outputs(list(self.variations))
        if self.continuous and self.time_derivatives:
            names += self.integrand.rate_outputs(list(self.variations))
        return list(dict.fromkeys(names))

    def series(self, traj):
        """The 2^n branches (negated for the lower bound), with their time derivatives.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The simulation of the response's case.

        Returns
        -------
        list of tuple
            (values, derivatives or None) per branch, in the order of
            ``itertools.product`` over the variations' (lower, upper) ends.
        """
        sign = 1.0 if self.bound == "upper" else -1.0
        return _branches(traj, self.integrand, self.variations, sign,
                         rates=self.continuous and self.time_derivatives)

    def value(self, traj, x, at=None):
        """Every branch of the variability, concatenated (negated for the lower bound).

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.
        at : codesign.optimizer.evaluation.Trajectory, optional
            Read continuous: at the extrema of this trajectory's interpolants
            (`_Sampled.extrema`), as finite differences of the response do.

        Returns
        -------
        numpy.ndarray
            2^n blocks of one value per output time (continuous: per output
            interval, each branch's largest value there), in the order of
            ``itertools.product`` over the variations' (lower, upper) ends.
        """
        return self.extrema(traj, x, at)[0]

    def envelope(self, traj):
        """The variabilities (V^u, V^l) as eq. 4.2-4.5 define them.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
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
    of the signal (of its absolute value when `absolute`).  A signal read
    `continuous` (`Samples`, `SensitivitySamples`, `Variability`) gives one
    row per output interval instead of one per output time: its largest
    value there minus beta (and minus its smallest value minus beta), so the
    bound holds between the output times too.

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
    >>> from codesign.optimizer.evaluation import Trajectory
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
        self.reads_extrema = isinstance(signal, _Sampled)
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

    def _extrema(self, traj, x, at=None):
        """(upper, lower) of the signal: a sampled signal's extrema (per output
        interval when it is read continuous; at `at`'s extrema with `at`), else
        its values twice."""
        if isinstance(self.signal, _Sampled):
            return self.signal.extrema(traj, x, at)
        s = self.signal.value(traj, x)
        return s, s

    def value(self, traj, x, at=None):
        """``signal - beta``, followed by ``-signal - beta`` when `absolute`.

        For a signal read continuous, ``signal`` is its largest value on each
        output interval in the first rows and its smallest in the second.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            The simulation of the response's case.
        x : dict
            The design, {design variable: value} in physical units.
        at : codesign.optimizer.evaluation.Trajectory, optional
            Read continuous: at the extrema of this trajectory's interpolants
            (`_Sampled.extrema`), as finite differences of the response do.

        Returns
        -------
        numpy.ndarray
            The constraint values, <= 0 where the bound holds.
        """
        upper, lower = self._extrema(traj, x, at)
        beta = x[self.bound]
        return np.concatenate([upper - beta, -lower - beta]) if self.absolute else upper - beta

    def param_jacobian(self, traj, x, params):
        """The signal's exact jacobian, stacked with its negative when `absolute`.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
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
        if isinstance(self.signal, Samples):
            ju, jl = self.signal.extrema_jacobian(traj, x, params)
        else:
            ju = jl = self.signal.param_jacobian(traj, x, params)
            if ju is None:
                return None
        return np.vstack([ju, -jl]) if self.absolute else ju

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
    >>> from codesign.optimizer.evaluation import Trajectory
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
        traj : codesign.optimizer.evaluation.Trajectory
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
        traj : codesign.optimizer.evaluation.Trajectory
            A simulation that recorded `outputs([p])`.
        p : str
            The FMU parameter.

        Returns
        -------
        numpy.ndarray
            One value per output time.
        """
        return 2.0 * traj[self.var] * traj[sens(self.var, p)]

    def rate_outputs(self, params):
        """The der() outputs the time derivative of the sensitivities reads.

        Parameters
        ----------
        params : list of str
            The parameters.

        Returns
        -------
        list of str
            der(var) and der(d(var)/d(p)) for each p.
        """
        return [der(self.var)] + [der(sens(self.var, p)) for p in params]

    def sensitivity_rate(self, traj, p):
        """The time derivative 2 (var' d(var)/d(p) + var d(var)/d(p)') of `sensitivity`.

        Parameters
        ----------
        traj : codesign.optimizer.evaluation.Trajectory
            A simulation.
        p : str
            The FMU parameter.

        Returns
        -------
        numpy.ndarray or None
            One value per output time; None if a der() output is not recorded.
        """
        if any(n not in traj for n in self.rate_outputs([p])):
            return None
        v, s = self.var, sens(self.var, p)
        return 2.0 * (traj[der(v)] * traj[s] + traj[v] * traj[der(s)])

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
    >>> from codesign.optimizer.evaluation import Trajectory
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
        traj : codesign.optimizer.evaluation.Trajectory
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
        traj : codesign.optimizer.evaluation.Trajectory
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
