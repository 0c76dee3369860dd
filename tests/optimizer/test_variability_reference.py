"""The variability of the thesis (eq. 4.2-4.5) against perturbed simulations.

V^u and V^l of an integrand f are first order: sum_i df/dp_i Delta p_i, each
term at the end of its variation that makes it largest (V^u) or smallest
(V^l).  `variability`, `Variability` and the integrands' `sensitivity` read
df/dp_i off the FMU's sensitivity outputs.  The references here read none:

- df/dp_i: Richardson-extrapolated central differences of the integrand's
  *values* in simulations at p_i +- h;
- V^u, V^l: the largest and smallest linearised change over the corners of
  the box of variations (not the sign rule of `variability`), and the change
  of the integrand in simulations at those corners, which V^u and V^l must
  match to first order (the remainder halves with the variations);
- the gradient of V^u (-V^l) in the design, which `DesignProblem` takes by
  differences of the exact first-order outputs: second and mixed central
  differences of the integrand's values (Richardson-extrapolated).

On the double slider (lagrange-pd): the tracking integrand (v1 - v1d)^2, whose
reference v1d = L cos(thetad) dthetad/dt depends on the design too, x1 and u^2.
"""
import itertools

import numpy as np
import pytest

from conftest import DOUBLE_SLIDER
from codesign.optimizer import (DesignProblem, FinalValue, FMURunner, Signal, Square, SquaredError,
                       Trajectory, Variability, variability)
from codesign.optimizer.objectives import sens

RTOL = 1e-12
INTERVAL = 0.01                                  # s: 201 output times
DESIGN = {"L": 1.0, "k": 100.0, "c": 10.0, "Kp": 100.0, "Kd": 10.0}
VARIATIONS = {"L": (-0.02, 0.01), "k": (-5.0, 5.0)}   # m and N/m; asymmetric in L
STEPS = {"L": 1e-3, "k": 0.1, "Kp": 0.1}         # of the reference differences
OPTIMISED = ["L", "k", "Kp"]                     # the design the gradients are taken in
INTEGRANDS = {"(v1 - v1d)^2": SquaredError("v1", "v1d"), "x1": Signal("x1"),
              "u^2": Square("u")}
# measured: ~1e-10 (first order), ~2e-6 (gradients: the second differences' noise)
VALUE_TOL = 1e-7
GRADIENT_TOL = 1e-4


class Perturbed:
    """Simulations of the double slider at designs near DESIGN; the references
    use only the integrands' values of them."""

    def __init__(self, runner):
        self.runner = runner
        self.outputs = sorted({o for f in INTEGRANDS.values() for o in f.outputs(OPTIMISED)})
        self._cache = {}

    def trajectory(self, **change):
        design = {**DESIGN, **change}
        key = tuple(sorted(design.items()))
        if key not in self._cache:
            res = self.runner.simulate(design, self.outputs, relative_tolerance=RTOL,
                                       output_interval=INTERVAL)
            self._cache[key] = Trajectory.from_result(design, res)
        return self._cache[key]

    def value(self, f, **change):
        return f.value(self.trajectory(**change))

    def derivative(self, f, p):
        """df/dp(t): (4 D(h/2) - D(h)) / 3 of central differences D."""
        def d(h):
            return (self.value(f, **{p: DESIGN[p] + h})
                    - self.value(f, **{p: DESIGN[p] - h})) / (2 * h)
        return (4 * d(STEPS[p] / 2) - d(STEPS[p])) / 3

    def second(self, f, p, q):
        """d2f/dp dq(t): second (p = q) or mixed central differences, Richardson."""
        def d(scale):
            hp, hq = scale * STEPS[p], scale * STEPS[q]
            if p == q:
                return (self.value(f, **{p: DESIGN[p] + hp}) - 2 * self.value(f)
                        + self.value(f, **{p: DESIGN[p] - hp})) / hp ** 2
            total = 0.0
            for a, b in itertools.product((1, -1), (1, -1)):
                total = total + a * b * self.value(f, **{p: DESIGN[p] + a * hp,
                                                         q: DESIGN[q] + b * hq})
            return total / (4 * hp * hq)
        return (4 * d(0.5) - d(1.0)) / 3


CORNERS = np.array(list(itertools.product(*VARIATIONS.values())))   # (2^n, n), product order


def linearised_changes(sims, f):
    """sum_i df/dp_i Delta p_i at every corner of the variations, (2^n, times)."""
    s = np.array([sims.derivative(f, p) for p in VARIATIONS])
    return CORNERS @ s


def relative(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture(scope="module")
def sims(build_fmu):
    path = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path
    with FMURunner(path, path="auto") as runner:
        yield Perturbed(runner)


def value_errors(sims, f):
    """Relative errors of V^u and V^l (variability, envelope, the branches of
    Variability) against the linearised changes at the corners."""
    ref = linearised_changes(sims, f)
    traj = sims.trajectory()
    vu, vl = variability(traj, f, VARIATIONS)
    upper = Variability(f, VARIATIONS).value(traj, DESIGN).reshape(len(CORNERS), -1)
    lower = Variability(f, VARIATIONS, bound="lower").value(traj, DESIGN).reshape(
        len(CORNERS), -1)
    eu, el = Variability(f, VARIATIONS).envelope(traj)
    return {"V^u": relative(vu, ref.max(axis=0)), "V^l": relative(vl, ref.min(axis=0)),
            "branches": relative(upper, ref), "lower branches": relative(lower, -ref),
            "envelope": max(relative(eu, ref.max(axis=0)), relative(el, ref.min(axis=0)))}


def gradient_errors(sims, f, bound):
    """Relative error of d(V^u)/dx (bound "upper") or d(-V^l)/dx ("lower") as
    DesignProblem computes it, against second differences of simulations, at
    the output times where the largest branch is unambiguous."""
    problem = DesignProblem(sims.runner, name="variability", relative_tolerance=RTOL,
                            output_interval=INTERVAL,
                            fixed={n: v for n, v in DESIGN.items() if n not in OPTIMISED})
    for n in OPTIMISED:
        problem.add_design_var(n)
    problem.add_objective("J", FinalValue("J"))
    problem.add_constraint("V", Variability(f, VARIATIONS, bound=bound), upper=1e3)
    problem.setup()
    x = problem.vector({n: DESIGN[n] for n in OPTIMISED})
    sign = 1.0 if bound == "upper" else -1.0
    branches = problem.evaluate(x).values["V"].reshape(len(CORNERS), -1)
    jac = problem.jacobian(x, "V").reshape(len(CORNERS), branches.shape[1], len(OPTIMISED))
    ref = sign * linearised_changes(sims, f)
    top = np.sort(ref, axis=0)
    clear = top[-1] - top[-2] > 1e-3 * np.max(np.abs(ref))    # one largest branch
    active = ref.argmax(axis=0)
    times = np.arange(ref.shape[1])
    # the share of those times where the problem's largest branch is another corner
    errors = {"largest branch": float(np.mean(branches.argmax(axis=0)[clear] != active[clear]))}
    for j, q in enumerate(OPTIMISED):
        # d/dq of sum_i c_i df/dp_i at the active corner c
        dref = sign * sum(CORNERS[active, i] * sims.second(f, p, q)
                          for i, p in enumerate(VARIATIONS))
        errors[q] = relative(jac[active, times, j][clear], dref[clear])
    return errors, float(np.mean(clear))


@pytest.mark.parametrize("name", INTEGRANDS)
@pytest.mark.parametrize("p", list(VARIATIONS))
def test_integrand_sensitivity_matches_differences_of_simulations(sims, name, p):
    f = INTEGRANDS[name]
    error = relative(f.sensitivity(sims.trajectory(), p), sims.derivative(f, p))
    assert error < VALUE_TOL, f"d({f.describe()})/d({p}): relative error {error:.2e}"


@pytest.mark.parametrize("name", INTEGRANDS)
def test_variability_is_the_extreme_linearised_change_over_the_corners(sims, name):
    errors = value_errors(sims, INTEGRANDS[name])
    assert max(errors.values()) < VALUE_TOL, errors


@pytest.mark.parametrize("name", INTEGRANDS)
def test_variability_is_the_first_order_change_of_perturbed_simulations(sims, name):
    """max / min over the corners of f(p + Delta) - f(p) agrees with V^u / V^l
    to first order: the relative remainder halves when the variations do."""
    f = INTEGRANDS[name]
    f0 = sims.value(f)
    remainders = []
    for scale in (1.0, 0.5, 0.25):
        box = {p: (scale * lo, scale * hi) for p, (lo, hi) in VARIATIONS.items()}
        changes = np.array([sims.value(f, **{p: DESIGN[p] + scale * c
                                             for p, c in zip(VARIATIONS, corner)}) - f0
                            for corner in CORNERS])
        vu, vl = variability(sims.trajectory(), f, box)
        remainders.append(max(relative(changes.max(axis=0), vu),
                              relative(changes.min(axis=0), vl)))
    assert remainders[-1] < 0.05, remainders
    for big, small in zip(remainders, remainders[1:]):
        assert small < 0.6 * big, remainders         # O(Delta^2) / O(Delta)


@pytest.mark.parametrize("bound", ["upper", "lower"])
@pytest.mark.parametrize("name", INTEGRANDS)
def test_variability_gradients_match_second_differences(sims, name, bound):
    errors, clear = gradient_errors(sims, INTEGRANDS[name], bound)
    assert clear > 0.5                                 # most output times are checked
    assert max(errors.values()) < GRADIENT_TOL, errors


def test_a_sensitivity_without_the_reference_term_is_caught(sims, monkeypatch):
    """The planted bug of issue 19: d(v1d)/dL dropped from the tracking
    integrand's sensitivity.  Every comparison above then fails by far."""
    def without_the_reference(self, traj, p):
        return 2.0 * (traj[self.a] - traj[self.b]) * traj[sens(self.a, p)]
    f = INTEGRANDS["(v1 - v1d)^2"]
    monkeypatch.setattr(SquaredError, "sensitivity", without_the_reference)
    assert relative(f.sensitivity(sims.trajectory(), "L"), sims.derivative(f, "L")) > 0.1
    assert min(value_errors(sims, f).values()) > 100 * VALUE_TOL
    errors, _ = gradient_errors(sims, f, "upper")
    assert errors["L"] > 100 * GRADIENT_TOL
