"""The runner and `codesign simulate` against careless input: a run's budget
(a design that would run for minutes fails in seconds, naming the budget), a
file that is not a usable FMU, tolerances that are not relative tolerances."""
import json
import shutil
import time
import zipfile

import pytest

from conftest import DOUBLE_SLIDER, ROOT
from codesign.optimizer.cli import main as codesign
from codesign.optimizer.parallel import final_values
from codesign.optimizer.runner import FMUFileError, FMURunner, SimulationBudgetError, SimulationError

SLIDER_CRANK = ROOT / "fmus" / "slider_crank.py"
# the reproductions of the issue: minutes without a budget
STIFF_CRANK = {"r": 0.37085, "l": 1.24969, "Kp": 1e12, "Kd": 17.8512}
ABSURD_SLIDER = {"L": 1.6025, "k": -1e12, "c": 451.86, "Kp": 164.83, "Kd": 278.39,
                 "mb": 1505.08, "tf": 1e12}


@pytest.fixture(scope="module")
def crank(build_fmu):
    return build_fmu(SLIDER_CRANK, "pd", "all").path


@pytest.fixture(scope="module")
def slider(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path


def timed_failure(runner, parameters, **kwargs):
    t0 = time.perf_counter()
    with pytest.raises(SimulationError) as info:
        runner.simulate(parameters, **kwargs)
    return info.value, time.perf_counter() - t0


@pytest.mark.parametrize("path", ["cs-dopri", "auto"])
def test_a_stiff_design_fails_fast_on_its_wall_time_budget(crank, path):
    with FMURunner(crank, path=path, max_wall_time=1.0) as r:
        exc, seconds = timed_failure(r, STIFF_CRANK)
    assert isinstance(exc, SimulationBudgetError)
    assert "max_wall_time = 1 s" in str(exc) and "budget is exhausted" in str(exc), str(exc)
    assert seconds < 4.0       # one budget for the whole call, even on auto


def test_an_absurd_design_fails_fast_on_rosenbrock(slider):
    with FMURunner(slider, path="cs-rosenbrock") as r:
        # to the DefaultExperiment's stop time, as the issue ran it (tf = 1e12 is the
        # model's stop-time parameter: without stop_time the run would end there)
        exc, seconds = timed_failure(r, ABSURD_SLIDER, max_wall_time=1.0, stop_time=2.0)
        assert isinstance(exc, SimulationBudgetError) and seconds < 4.0, (seconds, str(exc))
        # to tf itself it fails at once, naming the step that failed
        exc, seconds = timed_failure(r, ABSURD_SLIDER, max_wall_time=1.0)
        assert seconds < 4.0 and "to t=2000000000" in str(exc), (seconds, str(exc))
        assert r.simulate({"L": 1.2}, max_wall_time=30.0)["J"][-1] > 0   # and the runner goes on


def test_the_step_budget_of_the_fmu(crank):
    with FMURunner(crank, path="cs-dopri") as r:
        exc, seconds = timed_failure(r, {**STIFF_CRANK, "cs_max_total_steps": 20000})
    assert "cs_max_total_steps = 20000" in str(exc) and seconds < 4.0, str(exc)
    assert isinstance(exc, SimulationBudgetError)


def test_model_exchange_is_bounded_by_the_budget_too(slider):
    with FMURunner(slider, path="me", max_wall_time=0.5) as r:
        # 200000 output points: ~10 s through fmpy
        exc, seconds = timed_failure(r, {}, output_interval=1e-5)
        assert isinstance(exc, SimulationBudgetError) and "max_wall_time = 0.5 s" in str(exc)
        assert seconds < 2.5
        assert r.simulate({})["time"][-1] == pytest.approx(2.0)     # a normal run still fits


def test_the_optimiser_sees_a_spent_budget_as_a_bad_point(crank):
    with FMURunner(crank, path="auto", max_wall_time=0.5) as r:
        t0 = time.perf_counter()
        out = final_values(r, (STIFF_CRANK, ["J"], 1e-8))
        assert "error" in out and "budget" in out["error"] and time.perf_counter() - t0 < 3.0
        assert set(final_values(r, ({}, ["J"], 1e-8))) == {"J"}


def test_budget_values_are_checked(crank):
    with pytest.raises(ValueError, match="max_wall_time = -1 is not allowed"):
        FMURunner(crank, max_wall_time=-1)
    with FMURunner(crank) as r, pytest.raises(ValueError, match="max_wall_time"):
        r.simulate({}, max_wall_time=float("nan"))


@pytest.mark.parametrize("tf", [0.0, -0.0, -1.0, float("nan"), float("inf")])
def test_a_stop_time_parameter_that_is_no_stop_time_is_a_bad_point(slider, tf):
    """The stop-time parameter tf = 0 (found by the fuzz campaign: a division by
    zero in the runner) is a bad point, refused by the FMU itself with its rule
    (tf > 0 and finite), not a crash of the runner."""
    with FMURunner(slider, path="auto") as r:
        with pytest.raises(SimulationError, match=r"parameter tf = \S+ is not (allowed|finite)") as info:
            r.simulate({"tf": tf}, outputs=["J"])
        assert any("tf" in m for _, m in info.value.log), info.value.log   # the FMU's words
        with pytest.raises(ValueError, match="stop_time = 0.0 is not allowed"):
            r.simulate({}, outputs=["J"], stop_time=0.0)
        with pytest.raises(ValueError, match="output_interval = nan is not allowed"):
            r.simulate({}, outputs=["J"], output_interval=float("nan"))


# ---- tolerances ------------------------------------------------------------------------
@pytest.mark.parametrize("value", [1e3, 0.0, -1e-6, 1.0, float("nan"), float("inf")])
@pytest.mark.parametrize("path", ["me", "cs-dopri", "auto"])
def test_a_tolerance_that_is_not_a_relative_tolerance_is_refused(crank, value, path):
    with FMURunner(crank, path=path) as r, pytest.raises(ValueError,
                                                          match="0 < relative_tolerance < 1"):
        r.simulate({}, relative_tolerance=value)
    with pytest.raises(ValueError, match="0 < relative_tolerance < 1"):
        FMURunner(crank, path=path, relative_tolerance=value)


# ---- files that are not usable FMUs --------------------------------------------------------
def broken_fmus(good, folder):
    """name -> (path, what the message must say)"""
    out = {}
    empty = folder / "empty.fmu"
    empty.write_bytes(b"")
    out["empty"] = (empty, "is not an FMU: an empty file")
    truncated = folder / "truncated.fmu"
    truncated.write_bytes(good.read_bytes()[:5000])
    out["truncated"] = (truncated, "the zip archive is truncated or corrupted")
    text = folder / "text.fmu"
    text.write_text("hello")
    out["text"] = (text, "the zip archive is truncated or corrupted")
    with zipfile.ZipFile(good) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}

    def rezip(name, keep=lambda n: True, change=None):
        path = folder / name
        with zipfile.ZipFile(path, "w") as zf:
            for n, data in entries.items():
                if keep(n):
                    zf.writestr(n, change(n, data) if change else data)
        return path
    out["no binary"] = (rezip("nobinary.fmu", lambda n: not n.startswith("binaries/")),
                        "has no binary for this platform")
    out["no model description"] = (rezip("noxml.fmu", lambda n: n != "modelDescription.xml"),
                                   "has no modelDescription.xml")
    out["truncated model description"] = (
        rezip("badxml.fmu", change=lambda n, d: d[:len(d) // 2] if n == "modelDescription.xml"
              else d), "modelDescription.xml cannot be read")
    out["binary truncated"] = (
        rezip("cutso.fmu", change=lambda n, d: d[:len(d) // 3] if n.startswith("binaries/")
              else d), "is truncated or corrupted")
    out["binary not a library"] = (
        rezip("badso.fmu", change=lambda n, d: b"not a library at all" if
              n.startswith("binaries/") else d), "cannot be loaded (")
    out["other GUID"] = (
        rezip("guid.fmu", change=lambda n, d: d.replace(b'guid="{', b'guid="{0') if
              n == "modelDescription.xml" else d), "fmi2Instantiate (ModelExchange) failed")
    return out


def test_the_runner_names_the_file_and_what_is_wrong(crank, tmp_path):
    for label, (path, what) in broken_fmus(crank, tmp_path).items():
        with pytest.raises(FMUFileError) as info:
            FMURunner(path)
        assert str(path) in str(info.value) and what in str(info.value), (label, str(info.value))
        assert "\n" not in str(info.value), label


def test_codesign_simulate_refuses_broken_fmus_in_one_line(crank, tmp_path, capsys):
    for label, (path, what) in broken_fmus(crank, tmp_path).items():
        out = tmp_path / f"out_{path.stem}"
        code = codesign(["simulate", str(path), "--output-dir", str(out), "--no-plot"])
        stdout, stderr = capsys.readouterr()
        assert code == 2, label
        assert stderr.count("\n") == 1 and stderr.startswith("codesign: error: ") and \
            str(path) in stderr and what in stderr, (label, stderr)
        assert not out.exists(), f"{label}: an empty output folder was left behind"


def test_codesign_study_refuses_a_broken_fmu_in_one_line(crank, tmp_path, capsys):
    path, what = broken_fmus(crank, tmp_path)["truncated"]
    out = tmp_path / "study"
    code = codesign(["study", "double-slider", "--fmu", str(path), "--output-dir", str(out),
                     "--quiet"])
    _, stderr = capsys.readouterr()
    assert code == 2 and stderr.count("\n") == 1 and what in stderr and str(path) in stderr, stderr
    assert not out.exists()


@pytest.mark.parametrize("value", ["1e3", "0", "-1", "nan"])
def test_codesign_simulate_refuses_a_bad_tolerance(crank, tmp_path, capsys, value):
    out = tmp_path / "out"
    code = codesign(["simulate", str(crank), "--tolerance", value, "--path", "me",
                     "--output-dir", str(out), "--no-plot"])
    _, stderr = capsys.readouterr()
    assert code == 2 and "--tolerance" in stderr and "0 < --tolerance < 1" in stderr, stderr
    assert not out.exists()


def test_codesign_simulate_output_folder_that_is_a_file(crank, tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("x")
    code = codesign(["simulate", str(crank), "--output-dir", str(target), "--no-plot"])
    _, stderr = capsys.readouterr()
    assert code == 2 and str(target) in stderr and "existing file" in stderr, stderr
    assert target.read_text() == "x"


def test_codesign_simulate_still_works(crank, tmp_path):
    out = tmp_path / "ok"
    assert codesign(["simulate", str(crank), "--output-dir", str(out), "--no-plot",
                     "--tolerance", "1e-7"]) == 0
    assert json.loads((out / "summary.json").read_text())["final_values"]["J"] > 0
    shutil.rmtree(out)
