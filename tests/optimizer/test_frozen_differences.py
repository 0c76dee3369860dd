"""Finite differences of a continuous response are taken at the base run's extrema
(objectives._Sampled.extrema(at=...)): the difference quotient is then the envelope
derivative of each interval's extremum, the interpolant of the signal's own
parameter derivative at the extremum's time, whatever the perturbed runs' extrema
do.  Checked on a signal known in closed form, s(t; p) = sin(3 t + p)."""
import numpy as np
import pytest

from codesign.optimizer.evaluation import Trajectory
from codesign.optimizer.objectives import Epigraph, SensitivitySamples
from codesign.optimizer.peaks import PiecewiseCubic

T = np.linspace(0.0, 4.0, 9)                 # a coarse grid: the extrema lie between samples


def run(p):
    s, ds = np.sin(3 * T + p), 3 * np.cos(3 * T + p)
    return Trajectory({"p": p}, {"time": T, "d(y)/d(a)": s, "der(d(y)/d(a))": ds})


@pytest.mark.parametrize("hermite", [True, False])
def test_differences_at_frozen_extrema_are_the_envelope_derivative(hermite):
    r = SensitivitySamples("y", "a", continuous=True, time_derivatives=hermite)
    p0, h = 0.3, 1e-5
    base = run(p0)
    fd = (r.value(run(p0 + h), {}, at=base) - r.value(run(p0 - h), {}, at=base)) / (2 * h)
    # the envelope derivative: d s/d p = cos(3 t + p), its time derivative -3 sin(3 t + p),
    # by the same rule at the same extrema
    pc = PiecewiseCubic(T, base["d(y)/d(a)"], base["der(d(y)/d(a))"] if hermite else None)
    dv, ddv = np.cos(3 * T + p0), -3 * np.sin(3 * T + p0)
    envelope = np.concatenate([pc.at(pc.maxima(), dv, ddv if hermite else None),
                               pc.at(pc.minima(), dv, ddv if hermite else None)])
    assert np.max(np.abs(fd - envelope)) < 1e-8
    # and the frozen values at the base itself are the response's own values
    assert np.allclose(r.value(base, {}, at=base), r.value(base, {}))


def test_an_epigraph_passes_the_base_run_to_its_signal():
    e = Epigraph(SensitivitySamples("y", "a", continuous=True, time_derivatives=True), "beta")
    assert e.reads_extrema
    base, other = run(0.3), run(0.31)
    x = {"beta": 0.5}
    frozen = e.value(other, x, at=base)
    n = T.size - 1
    upper = SensitivitySamples("y", "a", continuous=True, time_derivatives=True).extrema(
        other, x, at=base)[0]
    assert np.allclose(frozen[:n], upper - 0.5)
    assert not np.allclose(frozen, e.value(other, x))      # the perturbed run's own extrema differ
