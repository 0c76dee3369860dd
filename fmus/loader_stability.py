"""A stability screen for the loader's controller gains (used by studies/loader.toml).

The loader's bucket loop, frozen at one pose, is the plant k / s^2 (k the
lever dL_tilt/dth7 over the bucket's effective inertia) under the
controller (c2 s + c1)/(s^2 + a2 s + a1): its characteristic polynomial is

    s^4 + a2 s^3 + a1 s^2 + k c2 s + k c1,

which Routh's criterion calls stable (positive gains) when

    a1 a2 > k c2   and   c2 (a1 a2 - k c2) > a2^2 c1.

k is at most K_FROZEN over the pin box, so a gain trial that fails this
test is refused before it is simulated (`frozen_loop_screen`), and the two
margins in log form are smooth constraints (`frozen_loop_margin`, with its
exact gradient), so the optimiser sees the boundary coming.

Every function takes the design as a dict (the study passes all design
variables) and keyword options, as a study file's [[screen]] and
[[constraint]] kind = "function" entries call them.
"""
from __future__ import annotations

import math

import numpy as np

GAINS = ("a1", "a2", "c1", "c2")
K_FROZEN = 4.6e-4          # max (dL_tilt/dth7)/J_eff over the pin box, 1/(kg m)


def margins(a1, a2, c1, c2, k=K_FROZEN):
    """The Routh margins (log(a1 a2 / (k c2)), log(c2 (a1 a2 - k c2) / (a2^2 c1)));
    both > 0 iff stable (positive gains).  The second is -inf when the first is <= 0."""
    g1 = a1 * a2 - k * c2
    m1 = math.log(a1 * a2 / (k * c2))
    m2 = math.log(c2 * g1 / (a2 * a2 * c1)) if g1 > 0 else -math.inf
    return m1, m2


def stable(a1, a2, c1, c2, k=K_FROZEN):
    return min(margins(a1, a2, c1, c2, k)) > 0


def poles(a1, a2, c1, c2, k=K_FROZEN):
    return np.roots([1.0, a2, a1, k * c2, k * c1])


def _gains(design):
    return [float(design[n]) for n in GAINS]


def frozen_loop_screen(design, k=K_FROZEN):
    """None for a stable frozen loop, else why not (a study's screen)."""
    m1, m2 = margins(*_gains(design), k=k)
    if m1 <= 0:
        return f"a1 a2 <= k c2 at k = {k:g}: unstable frozen loop"
    if m2 <= 0:
        return f"c2 (a1 a2 - k c2) <= a2^2 c1 at k = {k:g}: unstable frozen loop"
    return None


def frozen_loop_margin(design, which, k=K_FROZEN):
    """Routh margin `which` (1 or 2) in log form, floored at -50 so that an
    unstable trial gives a large finite violation rather than -inf."""
    if which not in (1, 2):
        raise ValueError(f"which must be 1 or 2, got {which!r}")
    return max(margins(*_gains(design), k=k)[which - 1], -50.0)


def frozen_loop_margin_gradient(design, which, k=K_FROZEN):
    """d(frozen_loop_margin)/d(gain), exact."""
    a1, a2, c1, c2 = _gains(design)
    if which == 1:
        return {"a1": 1 / a1, "a2": 1 / a2, "c2": -1 / c2}
    g = a1 * a2 - k * c2
    g = g if g > 0 else math.inf
    return {"a1": a2 / g, "a2": a1 / g - 2 / a2, "c1": -1 / c1, "c2": 1 / c2 - k / g}


def frozen_loop_margins(design, k=K_FROZEN):
    """Both margins, for reports."""
    return list(margins(*_gains(design), k=k))


def frozen_loop_poles_max_real(design, k=K_FROZEN):
    """The largest real part of the frozen loop's poles (1/s), for reports."""
    return float(np.max(np.real(poles(*_gains(design), k=k))))
