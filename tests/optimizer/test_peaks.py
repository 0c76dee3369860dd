"""Peaks from the continuous trajectory (optimizer/peaks.py), and everywhere a peak is read.

- The interpolants against closed forms: a sine sampled at 5-7 points per
  period, whose grid maximum misses the peak by more than 10 %, refined to
  within the stated bound (Hermite h^4 M4 / 384; the four-point cubic
  max|w| M4 / 24), with and without derivatives; cubics reproduced exactly;
  a kink at an output time (overshoot within the stated bound); a monotone
  interval (the maximum at its end); the minimum, for |s|; the gradient of a
  refined peak (envelope theorem) against differences of closed forms.
- On FMUs, against the true peak from an independent simulation on a 1e-5 s
  grid: the double slider's d(theta)/d(L) (Hermite with the recorded
  der(d(theta)/d(L))) through the study metrics and S-opt's epigraph rows;
  the hand-written oscillator's v with and without its der(v) (a foreign
  FMU's fallback).
- The exact gradient of a refined `peak` constraint, and S-opt's continuous
  rows, against finite differences (check_gradients), at a design where every
  row is smooth over the differences' stencil (checked, not assumed).
"""
import math
import textwrap
from functools import partial

import numpy as np
import pytest

from conftest import DOUBLE_SLIDER
from codesign.optimizer.evaluation import Trajectory
from codesign.optimizer.formulations import BETA, sensitivity_problem
from codesign.optimizer.objectives import (FinalValue, Samples, Signal, Square, SquaredError, peak_abs_of,
                                  sens, variability_peak, with_time_derivatives)
from codesign.optimizer.peaks import (CUBIC_BOUND, HERMITE_BOUND, UNDER_RESOLVED, PiecewiseCubic, der,
                             grid_shortfall, peak, peak_abs)
from codesign.optimizer.problem import DesignProblem
from codesign.optimizer.runner import FMURunner
from codesign.optimizer.solve import check_gradients
from codesign.optimizer.study.problems import StudyProblems
from codesign.optimizer.study.spec import parse_study
from third_party.build import build_oscillator_fmu

TOL = 1e-5            # the gradient checks' tolerance (as tests/optimizer/test_optimizer_gradients.py)


# ---- the interpolants against closed forms -------------------------------------------------

def sine(points_per_period, phase):
    """sin(w t + phase) on [0, 2 periods] at `points_per_period` output intervals per period."""
    w = 2 * np.pi
    t = np.linspace(0.0, 2.0, 2 * points_per_period + 1)
    return t, np.sin(w * t + phase), w * np.cos(w * t + phase), w


@pytest.mark.parametrize("n", [5, 6, 7])
def test_a_sine_between_samples_is_refined_within_the_stated_bound(n):
    # the peaks at the middle of an output interval: the grid misses the most there
    h = 1.0 / n
    phase = np.pi / 2 - 2 * np.pi * (3.5 * h)         # crest at t = 3.5 h, an inner interval
    t, y, dy, w = sine(n, phase)
    grid = float(np.max(y))
    assert 1 - grid == pytest.approx(1 - math.cos(np.pi / n))     # 0.19, 0.13, 0.099
    assert 1 - grid > (0.10 if n <= 6 else 0.09)
    m4 = w ** 4                                        # |d^4/dt^4 sin(w t)| <= w^4
    hermite = PiecewiseCubic(t, y, dy)
    cubic = PiecewiseCubic(t, y)
    for pc, bound in ((hermite, HERMITE_BOUND * h ** 4 * m4), (cubic, None)):
        mx, mn = pc.maxima(), pc.minima()
        k = int(np.argmax(mx.value))
        kmin = int(np.argmin(mn.value))
        # the bound of the interval where the peak is, from the stated formula
        b_max = pc.error_bound(m4)[k] if bound is None else bound
        b_min = pc.error_bound(m4)[kmin] if bound is None else bound
        assert abs(mx.value[k] - 1.0) <= b_max, (pc.method, mx.value[k], b_max)
        assert abs(mn.value[kmin] + 1.0) <= b_min, (pc.method, mn.value[kmin], b_min)
        assert abs(mx.value[k] - 1.0) < (1 - grid) / 3        # far better than the grid
        # the time of the peak: a crest at t = 3.5 h (+ one period)
        assert abs((mx.time[k] - 3.5 * h + 0.5) % 1.0 - 0.5) < 0.1 * h
    # the stated bound itself: h^4 / 24 on every interval of a uniform grid
    assert np.allclose(cubic.error_bound(1.0) / h ** 4, CUBIC_BOUND)
    assert peak_abs(t, y, dy) == pytest.approx(max(hermite.maxima().value.max(),
                                                   -hermite.minima().value.min()))


def test_the_bounds_hold_at_every_phase():
    """The worst case over the phase: the bound is never exceeded, and nearly reached
    (it is a bound of this error, not a loose one)."""
    n = 6
    h = 1.0 / n
    worst = {"hermite": 0.0, "cubic": 0.0}
    for phase in np.linspace(0.0, 2 * np.pi, 73):
        t, y, dy, w = sine(n, phase)
        for pc in (PiecewiseCubic(t, y, dy), PiecewiseCubic(t, y)):
            bound = pc.error_bound(w ** 4).max()
            err = max(abs(pc.maxima().value.max() - 1.0), abs(pc.minima().value.min() + 1.0))
            assert err <= bound
            worst[pc.method] = max(worst[pc.method], err / bound)
    assert worst["hermite"] > 0.5 and worst["cubic"] > 0.5, worst


@pytest.mark.parametrize("derivatives", [True, False])
def test_a_cubic_is_reproduced_and_its_extrema_are_the_closed_form(derivatives):
    P = np.polynomial.polynomial
    coeffs = P.polyfromroots([0.3, 1.1, 2.4])                # (t - 0.3)(t - 1.1)(t - 2.4)
    dcoeffs = P.polyder(coeffs)

    def f(t):
        return P.polyval(t, coeffs)

    t = np.array([0.0, 0.7, 1.5, 2.2, 3.0])                   # a non-uniform grid
    pc = PiecewiseCubic(t, f(t), P.polyval(t, dcoeffs) if derivatives else None)
    tt = np.linspace(0.0, 3.0, 301)
    assert np.allclose(pc(tt), f(tt), atol=1e-12)
    crit = np.sort(P.polyroots(dcoeffs).real)                  # the local max, then min
    for extrema, at in ((pc.maxima(), crit[0]), (pc.minima(), crit[1])):
        k = int(np.searchsorted(t, at)) - 1                  # the interval holding it
        assert extrema.time[k] == pytest.approx(at, abs=1e-9)
        assert extrema.value[k] == pytest.approx(f(at), abs=1e-12)
    assert pc.maxima().value.max() == f(3.0)                 # the last sample, exactly


def test_a_monotone_interval_has_its_extrema_at_its_ends():
    t = np.linspace(0.0, 1.0, 6)
    y = t ** 3 + t                                            # increasing
    for pc in (PiecewiseCubic(t, y, 3 * t ** 2 + 1), PiecewiseCubic(t, y)):
        mx, mn = pc.maxima(), pc.minima()
        assert np.array_equal(mx.position, np.ones(5)) and np.array_equal(mx.value, y[1:])
        assert np.array_equal(mn.position, np.zeros(5)) and np.array_equal(mn.value, y[:-1])
    assert peak(t, y) == y[-1] and peak_abs(t, -y) == y[-1]


def test_the_minimum_gives_the_peak_of_a_negative_swing():
    t, y, dy, w = sine(6, np.pi / 2 - 2 * np.pi * 3.5 / 6)
    s, ds = -0.2 - 3.0 * y, -3.0 * dy   # in [-3.2, 2.8]: its largest |s| is the trough
    assert np.max(np.abs(s)) < 3.2 * 0.9
    refined = peak_abs(t, s, ds)
    bound = HERMITE_BOUND * (1 / 6) ** 4 * 3.0 * w ** 4
    assert abs(refined - 3.2) <= bound
    assert refined == -PiecewiseCubic(t, s, ds).minima().value.min()
    assert abs(peak(t, s, ds) - 2.8) <= bound           # the crest: the other side, lower


def kinked(shape, c, t):
    """Piecewise linear signals with a kink (or a jump) at t = c."""
    return {"saturation": np.minimum(t, c), "crest": -np.abs(t - c),
            "jump": (t > c).astype(float)}[shape]


@pytest.mark.parametrize("shape", ["saturation", "crest", "jump"])
def test_a_kink_costs_no_overshoot_away_from_the_grids_ends(shape):
    """The samples cannot tell a kink from a smooth crest beside it; of the cubics
    containing an interval, one on a side of the kink sees a straight line and
    departs least: three or more intervals from the ends, no overshoot at all,
    wherever the kink is (at an output time or between two).  Nearer the ends,
    at most 0.19 h |D| (slope jump D = 1 or 2 here) or 0.26 x a jump of the value.
    The true extremes from a 1e-4 grid of the same signal."""
    h = 1.0
    t = np.arange(0.0, 12.0 + h / 2, h)
    tt = np.linspace(0.0, 12.0, 120001)
    jump = {"saturation": 1.0, "crest": 2.0, "jump": None}[shape]
    for c in np.linspace(0.0, 12.0, 97):
        pc = PiecewiseCubic(t, kinked(shape, c, t))
        f = kinked(shape, c, tt)
        over = max(pc.maxima().value.max() - f.max(), f.min() - pc.minima().value.min())
        assert over >= -1e-12                       # never below the samples' own extremes
        last = 9 if shape != "jump" else 8         # a jump at c is inside (c, c + h]
        if 3 <= c <= last:
            assert over <= 1e-12, (shape, c, over)
        else:
            assert over <= (0.19 * h * jump if jump else 0.26), (shape, c, over)
    # the centred cubic alone would overshoot a saturation at an output time by
    # h |D| / (9 sqrt 3): the choice among the cubics is what removes it
    c = 6.0
    y = kinked("saturation", c, t)
    centred = PiecewiseCubic(t, y).coefficients[int(c)]     # the interval after the kink
    x = np.linspace(0.0, 1.0, 10001)
    bulge = (centred[0] + x * (centred[1] + x * (centred[2] + x * centred[3]))).max() - c
    assert bulge == pytest.approx(h / (9 * math.sqrt(3)), rel=1e-6)
    assert peak(t, y) == c


def test_the_hermite_cubic_at_a_kink_overshoots_at_most_4_27_h_d():
    """With the one-sided derivative recorded at the kink (the slope after it)."""
    h = 0.5
    t = np.arange(0.0, 5.01, h)
    y = np.minimum(t, 3.0)
    one_sided = np.where(t < 3.0, 1.0, 0.0)
    over = peak(t, y, one_sided) - 3.0
    assert 0 <= over <= 4 / 27 * h * 1.0 + 1e-12
    assert grid_shortfall(3.0, 3.0 + over) < UNDER_RESOLVED


def test_a_boundary_layer_narrower_than_the_grid_does_not_invent_a_peak():
    """y = 1 - exp(-t / tau), tau = h / 100: the recorded y'(0) = 1 / tau is 100
    times the first secant; unlimited, the Hermite cubic would rise to about
    1 + 4/27 h / tau = 15.8.  Limited to SLOPE_LIMIT times the secant, the cubic
    is monotone on that interval (Fritsch-Carlson) and the peak is the plateau."""
    h = 0.01
    tau = h / 100
    t = np.arange(0.0, 0.2 + h / 2, h)
    y, dy = 1.0 - np.exp(-t / tau), np.exp(-t / tau) / tau
    pc = PiecewiseCubic(t, y, dy)
    assert pc.limited[0] and not pc.limited[1:].any()
    assert peak(t, y, dy) == pytest.approx(1.0, abs=1e-12)
    # what the limiter prevents: the same cubic with the raw derivative
    x = np.linspace(0.0, 1.0, 1001)
    raw = y[0] + x * h * dy[0] + x ** 2 * (3 * (y[1] - y[0]) - 2 * h * dy[0] - h * dy[1]) \
        + x ** 3 * (2 * (y[0] - y[1]) + h * dy[0] + h * dy[1])
    assert raw.max() > 10.0


@pytest.mark.parametrize("n", [3, 4, 6, 12])
def test_the_limiter_never_acts_on_a_resolved_oscillation(n):
    """On a sine sampled at 3 or more output times per period, |y'| stays within
    2.42 times the larger neighbouring secant: the limiter keeps every derivative,
    so the Hermite bound holds unchanged."""
    for phase in np.linspace(0.0, 2 * np.pi, 37):
        t, y, dy, _ = sine(n, phase)
        assert not PiecewiseCubic(t, y, dy).limited.any(), (n, phase)


def test_the_gradient_of_a_refined_peak_is_the_interpolant_of_the_sensitivities():
    """y(t; a) = a sin(w t + a): d/da of the refined peak (central differences of
    the whole refinement) equals the interpolant of dy/da at the peak's time
    (envelope theorem), for both rules."""
    n, w = 6, 2 * np.pi
    t = np.linspace(0.0, 2.0, 2 * n + 1)

    def signal(a):
        return a * np.sin(w * t + a), a * w * np.cos(w * t + a)

    def d_da(a):
        s = np.sin(w * t + a) + a * np.cos(w * t + a)
        ds = w * np.cos(w * t + a) - a * w * np.sin(w * t + a)
        return s, ds

    a, step = 1.3, 1e-6
    for hermite in (True, False):
        def refined(a):
            y, dy = signal(a)
            return PiecewiseCubic(t, y, dy if hermite else None).maxima().value
        y, dy = signal(a)
        pc = PiecewiseCubic(t, y, dy if hermite else None)
        s, ds = d_da(a)
        exact = pc.at(pc.maxima(), s, ds)
        fd = (refined(a + step) - refined(a - step)) / (2 * step)
        interior = (pc.maxima().position > 0) & (pc.maxima().position < 1)
        assert interior.sum() >= 2
        assert np.allclose(exact, fd, rtol=0, atol=1e-7 * np.abs(fd).max()), pc.method


def test_the_gradient_follows_the_cubic_chosen_beside_a_kink():
    """A crest at t = a next to a kink at a + 1.1: the centred cubic of the crest's
    interval straddles the kink, the one shifted left does not and is taken; the
    refined crest is exact, and its derivative in a is that cubic's interpolant
    of dy/da = 2 (t - a) + 2 [t > a + 1.1] (central differences of the whole
    refinement; the centred cubic's would not be 0)."""
    t = np.arange(0.0, 10.01, 1.0)

    def y(a):
        return -(t - a) ** 2 - 2.0 * np.maximum(0.0, t - (a + 1.1))

    a, step = 4.4, 1e-6
    pc = PiecewiseCubic(t, y(a))
    mx = pc.maxima()
    assert mx.rule[4] == 1 and 0 < mx.position[4] < 1
    assert mx.value[4] == pytest.approx(0.0, abs=1e-12) and mx.time[4] == pytest.approx(a)
    dy_da = 2.0 * (t - a) + 2.0 * (t > a + 1.1)
    exact = pc.at(mx, dy_da)
    fd = (PiecewiseCubic(t, y(a + step)).maxima().value
          - PiecewiseCubic(t, y(a - step)).maxima().value) / (2 * step)
    assert np.allclose(exact, fd, rtol=0, atol=1e-7 * np.abs(fd).max())


def test_grid_shortfall_flags_an_under_resolved_peak():
    t, y, dy, _ = sine(5, np.pi / 2 - 2 * np.pi * 3.5 / 5)
    assert grid_shortfall(np.max(y), peak(t, y, dy)) > UNDER_RESOLVED
    t, y, dy, _ = sine(40, 0.3)
    assert grid_shortfall(np.max(y), peak(t, y, dy)) < 0.01 * UNDER_RESOLVED


def test_bad_input_is_refused_clearly():
    with pytest.raises(ValueError, match="same, non-zero length"):
        PiecewiseCubic([0.0, 1.0], [1.0])
    with pytest.raises(ValueError, match="must not decrease"):
        PiecewiseCubic([0.0, 1.0, 0.5], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="derivatives must have the shape"):
        PiecewiseCubic([0.0, 1.0], [1.0, 2.0], [1.0])
    # short and degenerate grids: one sample, two, a repeated time
    assert peak([0.0], [2.0]) == 2.0
    assert peak([0.0, 1.0], [2.0, 3.0]) == 3.0
    assert peak([0.0, 1.0, 1.0, 2.0, 3.0], [0.0, 1.0, 1.0, 0.0, -1.0]) >= 1.0


# ---- on FMUs: the true peak from a 1e-5 s grid ------------------------------------------

OSCILLATING = {"L": 0.25, "Kp": 500.0, "Kd": 0.0, "k": 500.0, "c": 0.0}   # ~13.5 Hz
COARSE = 2.0 / 105            # about 4 output times per period: the grid misses > 20 %
S = sens("theta", "L")


def fourth_derivative(fine, name, t0, t1):
    """max |d^4 name / dt^4| on [t0, t1], from third differences (spacing 1e-4 s) of
    the recorded der(name) of a simulation on a 1e-5 s grid."""
    t, d = fine.time[::10], fine[der(name)][::10]
    H = t[1] - t[0]
    d3 = (d[4:] - 2 * d[3:-1] + 2 * d[1:-3] - d[:-4]) / (2 * H ** 3)
    tc = t[2:-2]
    inside = (tc >= t0 - H) & (tc <= t1 + H)
    return float(np.max(np.abs(d3[inside])))


@pytest.fixture(scope="module")
def slider(build_fmu):
    with FMURunner(build_fmu(DOUBLE_SLIDER, "lagrange-pd").path, path="auto") as runner:
        outputs = [S, der(S), "u"]
        fine = Trajectory.from_result(OSCILLATING, runner.simulate(
            OSCILLATING, outputs, output_interval=1e-5))
        coarse = Trajectory.from_result(OSCILLATING, runner.simulate(
            OSCILLATING, outputs, output_interval=COARSE))
        yield runner, fine, coarse


def hermite_bound(fine, coarse, name, refined_time):
    """The stated Hermite bound on the intervals of the true and the refined peak."""
    true_time = fine.time[int(np.argmax(np.abs(fine[name])))]
    out = 0.0
    for tp in (true_time, refined_time):
        k = min(int(np.searchsorted(coarse.time, tp, side="right")) - 1, coarse.time.size - 2)
        t0, t1 = coarse.time[k], coarse.time[k + 1]
        out = max(out, HERMITE_BOUND * (t1 - t0) ** 4 * fourth_derivative(fine, name, t0, t1))
    return out


def test_the_double_sliders_sensitivity_peak_is_the_true_one(slider):
    runner, fine, coarse = slider
    true = float(np.max(np.abs(fine[S])))
    grid = float(np.max(np.abs(coarse[S])))
    assert 1 - grid / true > 0.10, "the design must hide its peak between output times"
    refined = peak_abs_of(coarse, S)                  # Hermite: der(S) is recorded
    pc = PiecewiseCubic(coarse.time, coarse[S], coarse[der(S)])
    ext = pc.maxima() if pc.maxima().value.max() >= -pc.minima().value.min() else pc.minima()
    k = int(np.argmax(np.abs(ext.value)))
    bound = hermite_bound(fine, coarse, S, ext.time[k])
    assert abs(refined - true) <= bound, (refined, true, bound)
    assert bound < 0.1 * (true - grid)                # the bound is small against the miss


def test_a_stiff_designs_boundary_layer_is_not_a_peak(slider):
    """The double slider's P-opt design (Kp = Kd = 500, L = 0.25) has a closed-loop
    mode far faster than the default 4 ms grid: d(dtheta)/d(L) dips within 0.1 ms
    of the start, where its der() is a hundred times the first secant.  The
    limited Hermite rule keeps the peak where it is (t = 1.52 s), the true one."""
    runner = slider[0]
    design = {"L": 0.25, "k": 56.14, "c": 61.26, "Kp": 500.0, "Kd": 500.0}
    name = sens("dtheta", "L")
    fine, coarse = (Trajectory.from_result(design, runner.simulate(
        design, [name, der(name)], output_interval=h)) for h in (1e-5, 0.004))
    pc = PiecewiseCubic(coarse.time, coarse[name], coarse[der(name)])
    assert pc.limited[0] and not pc.limited[1:].any()
    true = float(np.max(np.abs(fine[name])))
    refined = peak_abs_of(coarse, name)
    bound = hermite_bound(fine, coarse, name, fine.time[int(np.argmax(np.abs(fine[name])))])
    assert abs(refined - true) <= bound, (refined, true, bound)
    assert grid_shortfall(float(np.max(np.abs(coarse[name]))), refined) < 1e-4


def study_problems(runner, interval, extra=""):
    text = textwrap.dedent(f"""\
        [model]
        fmu = "x.fmu"
        [simulation]
        output_interval = {interval}
        [design]
        Kp = {{}}
        Kd = {{}}
        [fixed]
        L = {OSCILLATING['L']}
        k = {OSCILLATING['k']}
        c = {OSCILLATING['c']}
        [metrics]
        sensitivities = [["theta", "L"]]
        peaks = ["u", "dtheta"]
        variability = {{ integrand = {{ output = "theta" }}, variations = {{ L = 0.01 }}, relative = false }}
        {extra}
        [[stage]]
        name = "popt"
        type = "popt"
        """)
    return StudyProblems(parse_study(text, "study.toml"), runner)


def test_the_study_metrics_read_the_continuous_peaks(slider):
    runner, fine, coarse = slider
    problems = study_problems(runner, COARSE)
    outs = problems.metric_outputs()
    # the der() of the states are recorded (Hermite); u is an output: no der(u)
    assert der(S) in outs and der("dtheta") in outs and der(sens("theta", "L")) in outs
    assert der("u") not in outs
    design = {"Kp": OSCILLATING["Kp"], "Kd": OSCILLATING["Kd"]}
    traj = Trajectory.from_result(OSCILLATING, runner.simulate(
        OSCILLATING, outs, output_interval=COARSE))
    m = problems.metrics(traj, design)
    true = float(np.max(np.abs(fine[S])))
    assert m["max_sensitivity"] == m["peak_sensitivities"][S] == peak_abs_of(traj, S)
    assert abs(m["max_sensitivity"] - true) < 0.02 * true
    # V^u of theta for L +- 0.01 is 0.01 |d(theta)/d(L)|: its continuous peak too
    assert m["max_variability"] == pytest.approx(0.01 * m["max_sensitivity"], rel=1e-12)
    assert m["max_abs_u"] >= float(np.max(np.abs(traj["u"])))
    # the grid misses > 20 % of the sensitivity's peak: reported as under-resolved
    assert m["peak_resolution"][S] > 0.2 and S in m["under_resolved"]
    assert m["peak_resolution"][S] == grid_shortfall(float(np.max(np.abs(traj[S]))),
                                                     m["max_sensitivity"])
    # on a fine grid the same design is resolved, and the metrics are the true peaks
    fine_problems = study_problems(runner, 0.001)
    ft = Trajectory.from_result(OSCILLATING, runner.simulate(
        OSCILLATING, outs, output_interval=0.001))
    fm = fine_problems.metrics(ft, design)
    assert "under_resolved" not in fm
    assert fm["max_sensitivity"] == pytest.approx(true, rel=1e-6)
    assert fm["max_variability"] == pytest.approx(0.01 * true, rel=1e-6)


def test_the_integrands_sensitivity_rates_are_the_time_derivatives(slider):
    """Signal, Square and SquaredError give d/dt of their sensitivity from the der()
    outputs (the Hermite rule of a variability's branches): against central
    differences in time on a 1e-5 s grid; None where a der() is not recorded."""
    runner = slider[0]
    design = {"L": 0.8, "Kp": 150.0, "Kd": 20.0}
    integrands = [Signal("theta"), Square("theta"), SquaredError("theta", "dtheta")]
    outs = list(dict.fromkeys(n for f in integrands for n in f.outputs(["L"])
                              + f.rate_outputs(["L"])))
    tr = Trajectory.from_result(design, runner.simulate(design, outs, output_interval=1e-5))
    inner = slice(10, -10)
    for f in integrands:
        rate = f.sensitivity_rate(tr, "L")
        ref = np.gradient(f.sensitivity(tr, "L"), tr.time)
        err = np.max(np.abs(rate[inner] - ref[inner])) / np.max(np.abs(ref))
        assert err < 1e-5, (f.describe(), err)
        values_only = Trajectory(design, {n: tr[n] for n in f.outputs(["L"]) + ["time"]})
        assert f.sensitivity_rate(values_only, "L") is None


def test_variability_peak_without_derivatives_falls_back_to_the_cubic(slider):
    runner, fine, coarse = slider
    values_only = Trajectory(coarse.parameters, {n: coarse[n] for n in ("time", S)})
    v = variability_peak(values_only, Signal("theta"), {"L": (-0.01, 0.02)})
    assert v == pytest.approx(0.02 * peak(coarse.time, coarse[S]), rel=1e-12)
    vh = variability_peak(coarse, Signal("theta"), {"L": (-0.01, 0.02)})
    assert vh == pytest.approx(0.02 * peak(coarse.time, coarse[S], coarse[der(S)]), rel=1e-12)


def test_the_sopt_rows_contain_the_refined_peak(slider):
    runner, fine, coarse = slider
    fixed = {n: OSCILLATING[n] for n in ("L", "k", "c")}
    design = {"Kp": OSCILLATING["Kp"], "Kd": OSCILLATING["Kd"], BETA: 0.0}
    rows, trajs = {}, {}
    for continuous in (True, False):
        p = sensitivity_problem(runner, ["Kp", "Kd"], [("theta", "L")], cost_limit=1.0,
                                output_interval=COARSE, fixed=fixed, continuous=continuous)
        p.setup()
        signal = p.constraints[0].response.signal
        assert signal.continuous is continuous and signal.time_derivatives is continuous
        point = p.evaluate(p.vector(design))
        rows[continuous] = point.values[p.constraints[0].name]
        trajs[continuous] = point.trajectories["nominal"]
    traj = trajs[True]
    assert der(S) in traj and der(S) not in trajs[False]
    n = coarse.time.size
    assert rows[True].size == 2 * (n - 1) and rows[False].size == 2 * n    # fixed by the grid
    # with beta = 0, the largest row is the peak bounded
    assert rows[False].max() == pytest.approx(float(np.max(np.abs(traj[S]))), rel=1e-12)
    assert rows[True].max() == pytest.approx(peak_abs_of(traj, S), rel=1e-12)
    # the rows s - beta at each interval's largest value, then -s - beta at its smallest
    pc = PiecewiseCubic(traj.time, traj[S], traj[der(S)])
    assert np.array_equal(rows[True], np.concatenate([pc.maxima().value, -pc.minima().value]))
    true = float(np.max(np.abs(fine[S])))
    assert abs(rows[True].max() - true) < 0.02 * true < 0.2 * (true - rows[False].max())


def test_the_oscillators_peak_with_and_without_its_derivative(tmp_path):
    """A foreign FMU: der(v) recorded (Hermite) and not (the four-point cubic);
    the bound from v'''' = (2 c k - c^3) v' + (k^2 - c^2 k) v (the ODE)."""
    fmu = build_oscillator_fmu(tmp_path)
    k, c = 400.0, 0.5
    pars = {"k": k, "c": c}
    with FMURunner(fmu, path="cs") as runner:
        fine = Trajectory.from_result(pars, runner.simulate(
            pars, ["v", "der(v)"], output_interval=1e-5, stop_time=12 * 0.052))
        coarse = Trajectory.from_result(pars, runner.simulate(
            pars, ["v", "der(v)"], output_interval=0.052, stop_time=12 * 0.052))
    m4 = np.abs((2 * c * k - c ** 3) * fine["der(v)"] + (k ** 2 - c ** 2 * k) * fine["v"])
    true = float(np.max(np.abs(fine["v"])))
    grid = float(np.max(np.abs(coarse["v"])))
    assert 1 - grid / true > 0.10
    for pc in (PiecewiseCubic(coarse.time, coarse["v"], coarse["der(v)"]),
               PiecewiseCubic(coarse.time, coarse["v"])):
        refined = max(pc.maxima().value.max(), -pc.minima().value.min())
        k_peak = int(np.argmin(pc.minima().value))        # v's peak is its first trough
        t0, t1 = coarse.time[k_peak], coarse.time[k_peak + 1]
        bound = pc.error_bound(float(np.max(m4[(fine.time >= t0) & (fine.time <= t1)])))
        assert abs(refined - true) <= bound[k_peak], (pc.method, refined, true, bound[k_peak])
        assert abs(refined - true) < 0.3 * (true - grid)
    values_only = Trajectory(pars, {"time": coarse.time, "v": coarse["v"]})
    assert peak_abs_of(values_only, "v") == pytest.approx(peak_abs(coarse.time, coarse["v"]))
    assert peak_abs_of(coarse, "v") == pytest.approx(
        peak_abs(coarse.time, coarse["v"], coarse["der(v)"]))


# ---- exact and second-order gradients of the continuous rows -------------------------------

SMOOTH = {"L": 0.3, "Kp": 500.0, "Kd": 10.0}    # a design where no row switches branch nearby
STEPS = (1e-3, 5e-4, 1e-4)                       # check_gradients' stencil, the problems' fd_step


def branches(traj, name, hermite):
    """Which candidate each continuous row takes: the left end, the right end or inside."""
    pc = PiecewiseCubic(traj.time, traj[name], traj[der(name)] if hermite else None)
    pos = np.concatenate([pc.maxima().position, pc.minima().position])
    return np.where(pos == 0, 0, np.where(pos == 1, 1, 2))


def assert_rows_smooth_over_the_stencil(problem, x, signals):
    """Each row is a smooth function of the design only while it keeps its branch:
    a finite-difference check means something only where no row switches within it."""
    z = problem.scale(x)
    base = {n: branches(problem.evaluate(x).trajectories["nominal"], n, h) for n, h in signals}
    for i in range(z.size):
        for step in STEPS:
            for sign in (1, -1):
                zz = z.copy()
                zz[i] += sign * step
                tr = problem.evaluate(problem.unscale(zz)).trajectories["nominal"]
                for n, h in signals:
                    assert np.array_equal(branches(tr, n, h), base[n]), (
                        f"a row of {n} switches branch within the stencil at this design: "
                        f"choose another design for the check")
    problem.evaluate(x)
    return base


def test_the_exact_gradient_of_a_refined_peak_constraint(slider):
    runner = slider[0]
    p = DesignProblem(runner, output_interval=0.05, fixed={"c": 0.0, "k": 500.0})
    for n in SMOOTH:
        p.add_design_var(n)
    p.add_objective("J", FinalValue("J"))
    for n in ("dtheta", "u"):                        # a state (Hermite), an output (cubic)
        p.add_constraint(f"|{n}|", with_time_derivatives(partial(Samples, n, continuous=True),
                                                         runner.variables),
                         lower=-1e3, upper=1e3)
    p.setup()
    assert p.gradient_mode == "exact"
    hermite = {c.name: c.response.time_derivatives for c in p.constraints}
    assert hermite == {"|dtheta|": True, "|u|": False}
    for o in (der("dtheta"), der(sens("dtheta", "Kd"))):
        assert o in p.evaluator.outputs
    x = p.vector(SMOOTH)
    base = assert_rows_smooth_over_the_stencil(p, x, [("dtheta", True), ("u", False)])
    for b in base.values():            # a largest and a smallest value inside an interval
        m = b.size // 2
        assert (b[:m] == 2).any() and (b[m:] == 2).any()
    for c in check_gradients(p, x):
        assert c.kind == "exact" and c.relative_error < TOL, c


def test_the_continuous_sopt_rows_match_finite_differences(slider):
    runner = slider[0]
    s = sensitivity_problem(runner, list(SMOOTH), [("theta", "L")], cost_limit=1.0,
                            output_interval=0.05, fixed={"c": 0.0, "k": 500.0}).setup()
    x = s.vector({**SMOOTH, BETA: 0.1})
    assert_rows_smooth_over_the_stencil(s, x, [(S, True)])
    for c in check_gradients(s, x):
        assert c.relative_error < TOL, c


def test_a_study_peak_constraint_bounds_the_continuous_output(slider):
    runner, fine, coarse = slider
    extra = textwrap.dedent("""\
        [[constraint]]
        name = "|u| <= 40"
        kind = "peak"
        output = "u"
        upper = 40.0
        [[constraint]]
        name = "|dtheta| <= 30"
        kind = "peak"
        output = "dtheta"
        upper = 30.0
        """)
    problems = study_problems(runner, COARSE, extra)
    stage = problems.spec.stage("popt")
    design = {"Kp": OSCILLATING["Kp"], "Kd": OSCILLATING["Kd"]}
    p = problems.popt(stage, design).setup()
    by_name = {c.name: c for c in p.constraints}
    u, dth = by_name["|u| <= 40"], by_name["|dtheta| <= 30"]
    assert (u.lower, u.upper) == (-40.0, 40.0)
    assert u.response.continuous and not u.response.time_derivatives
    assert dth.response.continuous and dth.response.time_derivatives
    values = p.evaluate(p.vector(design)).values
    traj = p.evaluate(p.vector(design)).trajectories["nominal"]
    for name, var in (("|u| <= 40", "u"), ("|dtheta| <= 30", "dtheta")):
        v = values[name]
        assert v.size == 2 * (traj.time.size - 1)
        assert max(v.max(), -v.min()) == pytest.approx(peak_abs_of(traj, var), rel=1e-12)
        assert max(v.max(), -v.min()) >= float(np.max(np.abs(traj[var])))
