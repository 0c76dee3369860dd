"""The runner's simulation paths: Model Exchange through fmpy, the FMU's own
embedded solvers through Co-Simulation, and 'auto' (the fastest that meets the
tolerance, saying which it used)."""
import numpy as np
import pytest

from conftest import DOUBLE_SLIDER, ROOT
from codesign.optimizer import FMURunner, SimulationError


@pytest.fixture(scope="module")
def fmu(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path


@pytest.mark.solver_check        # every path of the same FMU against one another
def test_every_path_gives_the_same_states_and_sensitivities(fmu):
    names = ["theta", "J", "d(theta)/d(L)", "d(J)/d(Kp)"]
    with FMURunner(fmu) as r:
        ref = r.simulate(outputs=names, relative_tolerance=1e-12, output_interval=0.02)
    from codesign.optimizer.runner import AUTO_DOP853_BELOW
    for path in ["me", "cs-dopri", "cs-rosenbrock", "cs-dop853", "cs-adams", "auto"]:
        with FMURunner(fmu, path=path) as r:
            res = r.simulate(outputs=names, relative_tolerance=1e-8, output_interval=0.02)
            auto = "cs-dop853" if 1e-8 <= AUTO_DOP853_BELOW else "cs-dopri"
            assert r.last_path == (path if path != "auto" else auto)
            assert r.describe_last_path()
        for n in names:
            scale = np.max(np.abs(ref[n]))
            assert np.max(np.abs(res[n] - ref[n])) < 1e-6 * scale, (path, n)


def test_auto_falls_back_when_an_embedded_solver_fails(fmu):
    """cs_max_steps = 5 (per communication step of 1 s) makes the embedded solvers fail;
    auto then uses Model Exchange."""
    with FMURunner(fmu, path="auto") as r:
        res = r.simulate({"cs_max_steps": 5}, outputs=["J"], relative_tolerance=1e-8,
                         output_interval=1.0)
        assert r.last_path == "me" and res["J"][-1] > 0
    with FMURunner(fmu, path="cs-dopri") as r, pytest.raises(SimulationError, match="cs_max_steps"):
        r.simulate({"cs_max_steps": 5}, outputs=["J"], relative_tolerance=1e-8, output_interval=1.0)


def test_unknown_path_is_an_error(fmu):
    with pytest.raises(ValueError, match="path 'fast' is unknown"):
        FMURunner(fmu, path="fast")


def test_the_double_slider_study_default_is_accurate_where_it_matters(fmu):
    """The study's default (OPTIMISER_PATH, its tolerance for that path) against an
    independent reference, scipy's DOP853 at rtol 1e-12 on the FMU's right-hand side,
    at a design like P-opt (stiff gains at their bounds, J ~ 1e-7): J to 1e-7 of
    itself and its gradient to 1e-6 of its largest scaled entry."""
    from codesign.optimizer.runner import OPTIMISER_PATH
    from codesign.optimizer.scipy_driver import ScipyFMUIntegrator
    from codesign.optimizer.study.spec import load_study
    design = {"L": 0.25, "k": 56.13, "c": 61.26, "Kp": 500.0, "Kd": 500.0}
    names = ["J"] + [f"d(J)/d({p})" for p in design]
    with ScipyFMUIntegrator(fmu) as s:
        states = [u.variable.derivative.name for u in s.md.derivatives]
        x = s.simulate(np.array([0.0, 2.0]), design, method="DOP853", rtol=1e-12, atol=1e-24)
        ref = np.array([x[-1, states.index(n)] for n in names])
    spec = load_study(ROOT / "studies" / "double_slider.toml")
    assert spec.simulation.path == OPTIMISER_PATH
    rtol = spec.simulation.relative_tolerance["cs"]
    with FMURunner(fmu, path=OPTIMISER_PATH) as r:
        res = r.simulate(design, names, relative_tolerance=rtol)
        got = np.array([res[n][-1] for n in names])
        scale = np.array([float(r.design_variables[p].nominal) for p in design])
    assert abs(got[0] / ref[0] - 1) < 1e-7, (got[0], ref[0])
    g, gr = got[1:] * scale, ref[1:] * scale        # d(J)/d(p / nominal)
    assert np.max(np.abs(g - gr)) < 1e-6 * np.max(np.abs(gr)), (g, gr)


def test_end_value_problems_take_one_communication_step(fmu):
    """A problem that reads only end values (P-opt: J(tf) and its gradient) is
    simulated with one communication step on the embedded solvers, and gets the
    same numbers as with a 500-point output grid (their steps do not depend on
    the grid: they interpolate)."""
    from codesign.optimizer import formulations as F
    with FMURunner(fmu, path="cs-dopri") as r:
        p = F.tracking_problem(r, ["L", "Kp"], relative_tolerance=1e-8).setup()
        assert p.evaluator.output_interval == r.stop_time
        tr = p.evaluator.trajectory({"L": 1.1, "Kp": 80.0})
        assert len(tr.time) == 2
        grid = r.simulate({"L": 1.1, "Kp": 80.0}, ["J", "d(J)/d(L)", "d(J)/d(Kp)"],
                          relative_tolerance=1e-8, output_interval=r.stop_time / 500)
        for n in ["J", "d(J)/d(L)", "d(J)/d(Kp)"]:
            assert tr[n][-1] == pytest.approx(grid[n][-1], rel=1e-13, abs=0), n
    with FMURunner(fmu, path="me") as r:    # CVode's steps follow fmpy's grid: not here
        assert F.tracking_problem(r, ["L"]).setup().evaluator.output_interval is None


def _run_both(fmu, monkeypatch, runs):
    """Each run of `runs` (simulate's arguments) on one runner with cs_run in C
    (compiled on first use), then on one with its Python twin: a result, or
    the SimulationError's text and log."""
    from codesign.optimizer import native
    assert native.cs_run() is not None          # a C compiler is there (FMUs need it)

    def outcomes():
        found = []
        with FMURunner(fmu, path="cs-dopri") as r:
            for args, kwargs in runs:
                try:
                    found.append(r.simulate(*args, **kwargs))
                except SimulationError as exc:
                    found.append((str(exc), exc.log))
        return found
    in_c = outcomes()
    monkeypatch.setitem(native._loaded, "cs_run", None)
    return in_c, outcomes()


def test_the_c_run_equals_the_python_one(fmu, monkeypatch):
    """cs_run in C and its Python twin make the same FMI calls, so they give
    identical tables, on a fresh instance and on a reset one."""
    names = ["theta", "J", "d(J)/d(Kp)", "cs_steps"]
    run = (({"Kp": 120.0}, names), dict(relative_tolerance=1e-8, output_interval=0.01))
    in_c, in_python = _run_both(fmu, monkeypatch, [run, run])
    assert len(in_c[0]) == 201
    for c, p in zip(in_c, in_python):
        for n in ["time"] + names:
            assert np.array_equal(c[n], p[n]), n
    assert all(np.array_equal(in_c[0][n], in_c[1][n]) for n in names)


def test_mixed_type_outputs_keep_their_order_and_values(fmu):
    """Real and Integer outputs interleaved: each lands in its own column, in the
    order asked for, with the values of a run that asks for that type alone."""
    names = ["cs_steps", "theta", "cs_rhs_evaluations", "J", "d(J)/d(Kp)"]
    kw = dict(relative_tolerance=1e-6, output_interval=0.05)
    with FMURunner(fmu, path="cs-dopri") as r:
        mixed = r.simulate({"Kp": 80.0}, outputs=names, **kw)
        reals = r.simulate({"Kp": 80.0}, outputs=["theta", "J", "d(J)/d(Kp)"], **kw)
        ints = r.simulate({"Kp": 80.0}, outputs=["cs_steps", "cs_rhs_evaluations"], **kw)
    assert mixed.dtype.names == ("time", *names)
    for n in names:
        expected = (reals if n in reals.dtype.names else ints)[n]
        assert np.array_equal(mixed[n], expected), n
    assert np.array_equal(mixed["time"], reals["time"])
    assert mixed["cs_steps"][-1] > 0 and mixed["cs_rhs_evaluations"][-1] > mixed["cs_steps"][-1]


def test_the_c_run_fails_as_the_python_one(fmu, monkeypatch):
    """A failed FMI call ends the run with fmpy's text for it (which call,
    which status) and the FMU's error messages, in C as in Python; the next
    run resets the instance and simulates."""
    kw = dict(relative_tolerance=1e-8)
    # the runner refuses cs_max_steps = 0 itself, from the declared min="1"; without
    # the declared minimum the value reaches the FMU, whose fmi2SetInteger refuses it
    from codesign.optimizer import runner as runner_module
    declared = runner_module.integer_range
    monkeypatch.setattr(runner_module, "integer_range",
                        lambda v: (runner_module.INT32_RANGE + (None,)) if v.name == "cs_max_steps"
                        else declared(v))
    runs = [(({"cs_max_steps": 0}, ["J"]), kw),                       # fmi2SetInteger
            (({"L": -1.0}, ["J"]), kw),                               # initialization
            (({"cs_max_steps": 5}, ["J"]), dict(kw, output_interval=1.0)),  # fmi2DoStep
            (({"L": "x"}, ["J"]), kw),                                # not a number
            (({}, ["J"]), kw)]
    in_c, in_python = _run_both(fmu, monkeypatch, runs)
    assert in_c[:-1] == in_python[:-1]
    assert np.array_equal(in_c[-1]["J"], in_python[-1]["J"])
    (set_int, log), (init, _), (step, _), (value, _) = in_c[:-1]
    assert "failed (fmi2SetInteger failed with status 3 (error).)" in set_int
    assert log == [(3, "fmi2SetInteger: parameter cs_max_steps = 0 is not allowed: "
                       "it must be >= 1")]
    assert "(fmi2ExitInitializationMode failed with status 3 (error).)" in init
    assert "parameter L = -1 is not allowed" in init
    assert "(fmi2DoStep from t=0 returned status 3)" in step and "cs_max_steps" in step
    assert "could not convert string to float: 'x'" in value


def test_a_repeated_run_is_checked_as_the_first(fmu):
    """A run with the settings of an earlier one skips simulate's checks
    (they were made then): its results are the first run's bit for bit, a
    changed design gives the changed results, and what the checks would
    refuse is still refused -- a value of the wrong type, a new unknown
    name, a runner tolerance that changed in between."""
    names = ["theta", "J", "d(J)/d(Kp)"]
    with FMURunner(fmu, path="cs-adams") as r:
        kw = dict(outputs=names, relative_tolerance=1e-8, output_interval=0.05)
        first = r.simulate({"Kp": 120.0}, **kw)
        again = r.simulate({"Kp": 120.0}, **kw)
        assert np.array_equal(first.view(np.float64), again.view(np.float64))
        other = r.simulate({"Kp": 130.0}, **kw)
        assert other["J"][-1] != first["J"][-1]
        with FMURunner(fmu, path="cs-adams") as fresh:
            assert np.array_equal(fresh.simulate({"Kp": 130.0}, **kw).view(np.float64),
                                  other.view(np.float64))
        with pytest.raises(SimulationError):
            r.simulate({"Kp": "fast"}, **kw)
        with pytest.raises(KeyError, match="Kq is not a parameter"):
            r.simulate({"Kq": 1.0}, **kw)
        assert r.simulations == 4
        r.relative_tolerance = 1e-4
        loose = r.simulate({"Kp": 120.0}, outputs=names, output_interval=0.05)
        r.relative_tolerance = 2.0       # (the FMU refuses it)
        with pytest.raises(SimulationError, match="not a relative tolerance"):
            r.simulate({"Kp": 120.0}, outputs=names, output_interval=0.05)
        assert loose["J"][-1] != first["J"][-1]


def test_a_repeated_auto_run_still_falls_back(fmu):
    """auto with settings it has checked before still tries its paths in turn:
    the embedded solvers fail (cs_max_steps = 5), Model Exchange takes over,
    the second time as the first."""
    with FMURunner(fmu, path="auto") as r:
        runs = [r.simulate({"cs_max_steps": 5}, outputs=["J"], relative_tolerance=1e-8,
                           output_interval=1.0) for _ in range(2)]
        assert r.last_path == "me" and runs[0]["J"][-1] == runs[1]["J"][-1] > 0


def test_an_output_named_twice_is_an_error(fmu):
    with FMURunner(fmu, path="cs-dopri") as r, pytest.raises(
            ValueError, match="outputs name J more than once"):
        r.simulate(outputs=["theta", "J", "J"], output_interval=0.1)


def test_solver_statistics_are_the_counters_the_fmu_records(fmu):
    """solver_statistics() after a run reads the same counters as recording them
    as outputs at every point (their last row); nothing before a run or after a
    Model Exchange run; a failed run's own counters, not the last good run's."""
    names = ["cs_steps", "cs_rejected_steps", "cs_rhs_evaluations"]
    with FMURunner(fmu, path="cs-adams") as r:
        assert r.solver_statistics() == {}
        recorded = r.simulate(outputs=names, relative_tolerance=1e-8, output_interval=0.02)
        stats = r.solver_statistics()
        assert {n: int(recorded[n][-1]) for n in names} == {n: stats[n] for n in names}
        assert stats["cs_rhs_evaluations"] > stats["cs_steps"] > 0
        r.simulate(outputs=["J"], relative_tolerance=1e-4, output_interval=0.02)
        assert r.solver_statistics()["cs_rhs_evaluations"] < stats["cs_rhs_evaluations"]
        with pytest.raises(SimulationError):
            r.simulate({"cs_max_steps": 2}, outputs=["J"], relative_tolerance=1e-10,
                       output_interval=1.0)
        failed = r.solver_statistics()
        assert 0 < failed["cs_steps"] <= 2 < stats["cs_steps"]
        r.simulate(outputs=["J"], relative_tolerance=1e-8, path="me")
        assert r.solver_statistics() == {}
