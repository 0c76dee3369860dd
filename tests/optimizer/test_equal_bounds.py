"""A design variable with equal bounds (lower = upper) is held at that value and left
out of the solver's vector, as scipy and IPOPT treat lb == ub: every method, exact and
differenced gradients, the low-level `solve` and a study's stage.

The reference is the oscillator's closed form J = c / (2 k) + 1 / (2 c): with k held
at 4 the optimum is c = sqrt(k) = 2 and J = 1/2; with every variable held, J at the
held values.
"""
import math
import textwrap

import pytest

from codesign.optimizer import ipopt_driver
from codesign.optimizer.errors import StudyFileError
from codesign.optimizer.objectives import FinalValue
from codesign.optimizer.problem import DesignProblem
from codesign.optimizer.solve import HELD_MESSAGE, solve
from codesign.optimizer.study import load_study, parse_study, run_study
from codesign.optimizer.study.preflight import check_study
from third_party.build import build_oscillator_fmu

METHODS = ["SLSQP", "trust-constr"] + (["IPOPT"] if ipopt_driver.available() else [])


def closed_form_j(c, k):
    return c / (2 * k) + 1 / (2 * c)


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    return build_oscillator_fmu(tmp_path_factory.mktemp("oscillator"))


def problem(fmu, bounds, log=()):
    p = DesignProblem(fmu, name="held", relative_tolerance=1e-10)
    for name, (lower, upper) in bounds.items():
        p.add_design_var(name, lower, upper, log=name in log)
    p.add_objective("J", FinalValue("J"))
    return p


@pytest.mark.parametrize("gradients", ["exact", "fd"])
@pytest.mark.parametrize("method", METHODS)
def test_a_held_variable_stays_and_the_free_one_reaches_the_closed_form(oscillator, method,
                                                                        gradients):
    p = problem(oscillator, {"c": (0.2, 10.0), "k": (4.0, 4.0)})
    result = solve(p, {"c": 0.5, "k": 4.0}, method=method, gradients=gradients)
    p.close()
    assert result.status == "converged"
    assert result.design["k"] == 4.0
    assert result.design["c"] == pytest.approx(2.0, rel=1e-4)
    assert result.objective == pytest.approx(closed_form_j(2.0, 4.0), rel=1e-8)


@pytest.mark.parametrize("log", [(), ("c", "k")])
@pytest.mark.parametrize("method", METHODS)
def test_every_variable_held_is_judged_at_the_start_without_a_run(oscillator, method, log):
    p = problem(oscillator, {"c": (1.5, 1.5), "k": (4.0, 4.0)}, log=log)
    result = solve(p, {"c": 1.5, "k": 4.0}, method=method, gradients="fd")
    p.close()
    assert result.status == "converged" and result.solver_iterations == 0
    assert result.termination.solver_message == HELD_MESSAGE
    assert result.design == {"c": 1.5, "k": 4.0}
    assert result.objective == pytest.approx(closed_form_j(1.5, 4.0), rel=1e-8)


STUDY = """\
[model]
fmu = "{fmu}"
[simulation]
path = "me"
relative_tolerance = 1e-10
[design]
c = {{ lower = 0.2, upper = 10.0, start = 0.5 }}
k = {{ lower = 4.0, upper = 4.0 }}
[[stage]]
name = "popt"
type = "popt"
"""


def test_a_stage_holds_a_variable_with_equal_bounds_and_says_so(oscillator, tmp_path):
    path = tmp_path / "held.toml"
    path.write_text(STUDY.format(fmu=oscillator))
    lines = []
    results, *_ = run_study(load_study(path), tmp_path / "out", log=lines.append)
    popt = results["popt"]
    assert popt["status"] == "converged" and popt["design"]["k"] == 4.0
    assert popt["design"]["c"] == pytest.approx(2.0, rel=1e-4)
    assert any("[design] 'k': lower = upper = 4: held at 4, left out of the optimisation "
               "of 'popt'" in line for line in lines)


def test_every_variable_held_in_a_stage_ends_converged(oscillator, tmp_path):
    # the campaign's reproduction: one variable, lower = upper (SLSQP raised
    # AttributeError 'nit' and the stage failed)
    path = tmp_path / "all_held.toml"
    path.write_text(STUDY.format(fmu=oscillator).replace(
        "c = { lower = 0.2, upper = 10.0, start = 0.5 }\nk = { lower = 4.0, upper = 4.0 }",
        "c = { lower = 1.0, upper = 1.0 }\n[fixed]\nk = 4.0"))
    results, *_ = run_study(load_study(path), tmp_path / "out", log=lambda line: None)
    popt = results["popt"]
    assert popt["status"] == "converged" and popt["design"] == {"c": 1.0}
    assert popt["cost"] == pytest.approx(closed_form_j(1.0, 4.0), rel=1e-8)


def test_a_start_that_contradicts_equal_bounds_is_refused_at_load_time(oscillator):
    spec = parse_study(STUDY.format(fmu=oscillator).replace(
        "k = { lower = 4.0, upper = 4.0 }", "k = { lower = 4.0, upper = 4.0, start = 3.0 }"),
        "held.toml")
    with pytest.raises(StudyFileError) as info:
        check_study(spec)
    assert str(info.value) == ("held.toml: [design] 'k': lower = upper = 4 holds it at 4, "
                               "but start = 3; remove start (or make it 4), or widen the "
                               "bounds")
