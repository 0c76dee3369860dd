"""Settings are validated where they are created and never changed in place.

The study file's dataclasses check every key in ``__post_init__`` (a study
built in Python gets the messages a file gets), are frozen, and
`dataclasses.replace` checks again; the problem's records and settings
likewise; a runner's budget is checked when it is set.
"""
import dataclasses
import textwrap

import pytest

from conftest import DOUBLE_SLIDER
from codesign.optimizer import DesignProblem, FMURunner
from codesign.optimizer.errors import ProblemError, StudyFileError
from codesign.optimizer.problem import Constraint, DesignVariable, Objective
from codesign.optimizer.study.spec import (ConstraintSpec, DesignVarSpec, Integrand, ModelSpec,
                                  OptimizerSpec, SamplingSpec, SimulationSpec, StageSpec,
                                  parse_study)


@pytest.mark.parametrize("make, message", [
    (lambda: SimulationSpec(path="fast"),
     "SimulationSpec: key 'path' must be one of 'auto', 'me', 'cs-dopri', 'cs-rosenbrock', "
     "'cs-dop853', 'cs-adams', 'cs', got 'fast'"),
    (lambda: SimulationSpec(relative_tolerance={"me": 1e-8, "cvode": 1e-8}),
     "SimulationSpec: key 'relative_tolerance' table keys must be 'me' (Model Exchange) and "
     "'cs' (Co-Simulation), got cvode"),
    (lambda: OptimizerSpec(maxiter=0), "OptimizerSpec: key 'maxiter' must be at least 1, got 0"),
    (lambda: OptimizerSpec(maxiter=2.5),
     "OptimizerSpec: key 'maxiter' must be an integer, got 2.5 (number)"),
    (lambda: SamplingSpec(outputs=("u", 3)),
     "SamplingSpec: key 'outputs' item 2 must be a string, got 3 (integer)"),
    (lambda: ModelSpec(), "ModelSpec: give exactly one of `fmu`"),
    (lambda: DesignVarSpec(lower=2.0, upper=1.0), "DesignVarSpec: lower 2 > upper 1"),
    (lambda: ConstraintSpec(name="u", kind="peak", output="u", lower=1.0),
     "ConstraintSpec: kind = \"peak\" bounds |output| from above"),
    (lambda: StageSpec(name="p", type="popt", simulation={"relative_tolerance": 2.0}),
     "StageSpec: key 'simulation': relative_tolerance must be below 1"),
])
def test_a_table_built_in_python_is_checked_like_a_file(make, message):
    with pytest.raises(StudyFileError) as err:
        make()
    assert str(err.value).startswith(message), str(err.value)


def test_tables_are_frozen_and_replace_checks_again():
    sim = SimulationSpec(path="me", relative_tolerance={"me": 1e-9})
    assert ModelSpec(fmu="x.fmu", sensitivities="L,k").sensitivities == "L,k"   # as parsed
    assert StageSpec(name="v", type="vopt", variability={}, signals=(("y", "L"),)).signals
    with pytest.raises(dataclasses.FrozenInstanceError):
        sim.path = "cs"
    assert dataclasses.replace(sim, path="cs-dopri").path == "cs-dopri"
    with pytest.raises(StudyFileError, match="key 'output_interval' must be positive, got -1"):
        dataclasses.replace(sim, output_interval=-1.0)
    with pytest.raises(StudyFileError, match="key 'integrand' must be a table with exactly one"):
        from codesign.optimizer.study.spec import CostSpec
        CostSpec(kind="integral", integrand=Integrand("cube", ("y",)))


def test_a_stage_simulation_override_is_checked_in_the_file():
    text = textwrap.dedent("""
        [model]
        fmu = "x.fmu"
        [design]
        L = {}
        [[stage]]
        name = "popt"
        type = "popt"
        simulation = {output_interval = "fine"}
        """)
    with pytest.raises(StudyFileError, match=r"^s\.toml: \[\[stage\]\] 'popt': key 'simulation': "
                                             r"output_interval must be a number, got 'fine'"):
        parse_study(text, "s.toml")


def test_problem_records_are_checked_and_frozen():
    with pytest.raises(ProblemError, match="design variable 'L': lower 2.5 > upper 0.25"):
        DesignVariable("L", 2.5, 0.25, ref0=0.25, ref=2.5, parameter=True)
    v = DesignVariable("L", -1.0, 2.5, ref0=-1.0, ref=2.5, parameter=True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.log = True
    with pytest.raises(ProblemError, match="log-scaled 'L' needs finite positive bounds"):
        dataclasses.replace(v, log=True)
    with pytest.raises(ProblemError, match="constraint 'c' needs a lower or an upper bound"):
        Constraint("c", None, None, None, 1.0)
    with pytest.raises(ProblemError, match="constraint 'c': ref must be a positive finite"):
        Constraint("c", None, 0.0, None, 0.0)
    with pytest.raises(ProblemError, match="objective 'J': ref must be finite and non-zero"):
        Objective("J", None, 0.0)


def test_problem_settings_are_checked_before_the_fmu_is_opened(tmp_path):
    missing = tmp_path / "missing.fmu"
    with pytest.raises(ProblemError, match="relative_tolerance = 2 is not allowed"):
        DesignProblem(missing, relative_tolerance=2)
    with pytest.raises(ProblemError, match="output_interval = -0.1 is not allowed"):
        DesignProblem(missing, output_interval=-0.1)


def test_the_runner_budget_is_checked_when_set(build_fmu):
    with FMURunner(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path) as r:
        r.max_wall_time = 5
        assert r.max_wall_time == 5.0
        with pytest.raises(ValueError, match="max_wall_time = -1 is not allowed"):
            r.max_wall_time = -1
        assert r.max_wall_time == 5.0
