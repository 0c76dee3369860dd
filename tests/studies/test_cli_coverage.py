"""The command lines' options and failures (issue 19 item 11), run in-process.

codesign simulate on an .fmu with --set, --tolerance, --path, --no-plot, its
malformed input and a failing simulation; codesign study with --workers,
--method trust-constr and --scheduler (a local Dask cluster, and a malformed
address); generate-fmu --nominals; the parallel maps with a design that does
not simulate and with a task that raises.  Results are compared with runs of
fmpy itself, with the serial map, and with an independent simulation.
"""
import json
import subprocess
import sys
import time

import fmpy
import numpy as np
import pytest

from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator.build import PROBE_FLOOR
from codesign.generator.cli import main as generate_fmu_main
from codesign.optimizer.cli import main as codesign_main
from codesign.optimizer.parallel import ProcessMap, SerialMap, final_values

SLIDER = "double_slider_lagrange_pd"


@pytest.fixture(scope="module")
def fmu(build_fmu):
    return str(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path)


def run(capsys, main, *args):
    """(exit status, stdout, stderr) of a command line called in this process."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def one_error_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("codesign: error: "), err
    return lines[0]


# ---- codesign simulate ----------------------------------------------------------------

def test_simulate_an_fmu_with_set_tolerance_path_and_no_plot(fmu, tmp_path, capsys):
    out = tmp_path / "sim"
    code, stdout, err = run(capsys, codesign_main, "simulate", fmu, "--set", "L=1.2",
                            "--set", "Kp = 200", "--tolerance", "1e-9", "--path", "me",
                            "--no-plot", "--output-dir", out)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["set"] == {"L": 1.2, "Kp": 200.0}
    assert summary["path"] == "Model Exchange, fmpy CVode" and "fmpy CVode" in stdout
    assert summary["generation_s"] == 0.0 and not (out / "fmu").exists()   # not generated
    assert not (out / "trajectories.png").exists()
    assert (out / "trajectories.csv").is_file()
    # fmpy alone, on its own output grid: the same design at the same tolerance
    J = summary["final_values"]["J"]
    ref = {rtol: float(fmpy.simulate_fmu(fmu, fmi_type="ModelExchange", relative_tolerance=rtol,
                                         start_values={"L": 1.2, "Kp": 200.0},
                                         output=["J"])["J"][-1]) for rtol in (1e-9, 1e-4)}
    assert abs(J - ref[1e-9]) < 1e-9 * J < 1e-2 * abs(ref[1e-4] - ref[1e-9])
    nominal = float(fmpy.simulate_fmu(fmu, fmi_type="ModelExchange", relative_tolerance=1e-9,
                                      output=["J"])["J"][-1])
    assert abs(J - nominal) > 1e-3 * J                   # --set changed the design


def test_simulate_path_auto_runs_the_embedded_solver(fmu, tmp_path, capsys):
    out = tmp_path / "sim"
    code, stdout, err = run(capsys, codesign_main, "simulate", fmu, "--no-plot",
                            "--output-dir", out)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["path"] == "Co-Simulation, embedded Dormand-Prince 5(4)"
    ref = fmpy.simulate_fmu(fmu, fmi_type="ModelExchange", relative_tolerance=1e-10,
                            output=["J"])
    assert summary["final_values"]["J"] == pytest.approx(float(ref["J"][-1]), rel=1e-6)


@pytest.mark.parametrize("args, message", [
    (["--set", "L"], "--set 'L': expected NAME=VALUE"),
    (["--set", "L=abc"], "--set 'L=abc': 'abc' is not a number"),
    (["--set", "Q=1"], "Q is not a parameter of double_slider_lagrange_pd.fmu; parameters: "),
    (["--tolerance", "2"], "--tolerance = 2.0 is not allowed: it must be a relative tolerance"),
    (["--set", "L=-1"], "parameter L = -1 is not allowed: it must be positive"),
])
def test_simulate_refuses_bad_input_with_one_line(fmu, tmp_path, capsys, args, message):
    out = tmp_path / "sim"
    code, _, err = run(capsys, codesign_main, "simulate", fmu, *args, "--output-dir", out)
    assert code == 2
    assert message in one_error_line(err)
    assert not out.exists()                   # nothing written, no empty folder left


def test_simulate_a_missing_fmu(tmp_path, capsys):
    code, _, err = run(capsys, codesign_main, "simulate", tmp_path / "missing.fmu",
                       "--output-dir", tmp_path / "sim")
    assert code == 2 and "missing.fmu does not exist" in one_error_line(err)


# ---- codesign study ------------------------------------------------------------------

STUDY = """
[model]
fmu = "{fmu}"

[design]
k = {{}}                      # an interior optimum of J(k) near 6.5 N/m

[simulation]
relative_tolerance = 1e-9

[optimizer]
maxiter = 40

[[stage]]
name = "popt"
type = "popt"

[[stage]]
name = "sampling"
type = "sampling"
around = "popt"
box = {{ k = 1.0 }}
sampling = {{ samples = 6 }}
"""


@pytest.fixture(scope="module")
def study(fmu, tmp_path_factory):
    path = tmp_path_factory.mktemp("study") / "slider.toml"
    path.write_text(STUDY.format(fmu=fmu))
    return path


def run_study(capsys, study, out, *options):
    code, stdout, err = run(capsys, codesign_main, "study", study, "--output-dir", out,
                            "--quiet", *options)
    assert code == 0, err
    assert stdout == ""                               # --quiet
    return json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def serial(study, tmp_path_factory):
    """The reference: the study on one worker, SLSQP."""
    from codesign.optimizer.study import load_study, run_study as run
    results, *_ = run(load_study(study), tmp_path_factory.mktemp("serial"),
                      log=lambda line: None, workers=1)
    return results


def sample_costs(results):
    return [p["cost"] for p in results["sampling"]["points"]]


def test_study_workers_run_the_samples_on_a_pool(study, serial, tmp_path, capsys):
    results = run_study(capsys, study, tmp_path / "out", "--workers", "2")
    assert serial["sampling"]["workers"] == 1 and results["sampling"]["workers"] == 2
    assert sample_costs(results) == sample_costs(serial)          # the same simulations
    assert results["popt"]["design"] == serial["popt"]["design"]


def test_study_method_trust_constr(study, serial, tmp_path, capsys):
    results = run_study(capsys, study, tmp_path / "out", "--method", "trust-constr")
    p, ref = results["popt"], serial["popt"]
    assert p["study"]["method"] == "trust-constr" and ref["study"]["method"] == "SLSQP"
    assert "termination condition is satisfied" in p["termination"]["solver_message"]
    assert p["status"] == "converged" and p["success"]
    # another solver, the same minimum of J(k)
    assert p["design"]["k"] == pytest.approx(ref["design"]["k"], rel=1e-4)
    assert p["cost"] == pytest.approx(ref["cost"], rel=1e-9)
    assert p["cost"] < 0.5 * p["start_cost"]


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  protocol="tcp://", dashboard_address=None) as c:
        yield c


def test_study_scheduler_runs_the_samples_on_dask(study, serial, cluster, tmp_path, capsys):
    assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
    results = run_study(capsys, study, tmp_path / "out", "--scheduler",
                        cluster.scheduler_address)
    assert results["sampling"]["workers"] == 2
    assert sample_costs(results) == sample_costs(serial)


@pytest.mark.parametrize("address, message", [
    ("nonsense://127.0.0.1:8786", "unknown address scheme 'nonsense'"),
    ("127.0.0.1", "missing port number in address '127.0.0.1'"),
])
def test_study_scheduler_address_that_is_malformed(study, tmp_path, address, message):
    """One line, at once, and the process ends: a Client that failed on such an
    address used to hold the exit for a minute."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", "study", str(study),
                           "--output-dir", str(tmp_path / "out"), "--quiet", "--scheduler",
                           address], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 2
    line = one_error_line(proc.stderr)
    assert "stage 'sampling' failed" in line and message in line
    assert time.perf_counter() - t0 < 20            # neither a timeout nor a held exit
    # the finished stage is kept for --resume
    assert list(json.loads((tmp_path / "out" / "results.json").read_text())) == ["popt"]


# ---- generate-fmu --nominals -----------------------------------------------------------

def state_nominals(path):
    md = fmpy.read_model_description(str(path))
    return {d.variable.derivative.name: float(d.variable.derivative.nominal)
            for d in md.derivatives}


def test_generate_fmu_nominals(build_fmu, tmp_path, capsys):
    paths = {}
    for mode in ("declared", "probe"):
        code, out, err = run(capsys, generate_fmu_main, "double_slider", "--variant",
                             "lagrange-pd", "--sensitivities", "none", "--nominals", mode,
                             "--output-dir", tmp_path / mode)
        assert code == 0, err
        paths[mode] = out.strip()
        assert paths[mode] == str(tmp_path / mode / f"{SLIDER}_nosens.fmu")
    declared, probed = state_nominals(paths["declared"]), state_nominals(paths["probe"])
    # the model's choice is the declared nominals: those of the suite's own build
    assert declared == state_nominals(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "none").path)
    assert declared == {"theta": 1.0, "dtheta": 1.0, "J": 0.01}
    # probed: each state's largest size at the nominal design (the probe simulates at
    # rtol 1e-6), here an independent CVode run at 1e-10, at least PROBE_FLOOR x declared
    ref = fmpy.simulate_fmu(paths["declared"], fmi_type="ModelExchange",
                            relative_tolerance=1e-10, output=list(declared),
                            output_interval=0.004)
    for name, nominal in probed.items():
        size = float(np.max(np.abs(ref[name])))
        assert nominal == pytest.approx(max(size, PROBE_FLOOR * declared[name]), rel=1e-4), name
    assert probed != declared
    with pytest.raises(SystemExit) as info:                  # argparse: one of the choices
        generate_fmu_main(["double_slider", "--nominals", "measured"])
    assert info.value.code == 2 and "invalid choice: 'measured'" in capsys.readouterr().err


# ---- the parallel maps -------------------------------------------------------------------

class TaskFailure(Exception):
    pass


def failing_task(runner, item):
    """Raises for a negative item, else the final J at L = item."""
    if item < 0:
        raise TaskFailure(f"item {item} refused")
    return final_values(runner, ({"L": item}, ["J"], 1e-10))["J"]


ITEMS = [({"L": 0.8}, ["J"], 1e-10), ({"L": -1.0}, ["J"], 1e-10), ({"L": 1.2}, ["J"], 1e-10)]


def test_maps_report_a_design_that_does_not_simulate_in_its_place(fmu):
    with SerialMap(fmu) as serial:
        expected = serial.map(final_values, ITEMS)
        with pytest.raises(TaskFailure, match="item -1.0 refused"):
            serial.map(failing_task, [0.8, -1.0])
    assert "error" in expected[1] and "parameter L = -1 is not allowed" in expected[1]["error"]
    assert expected[0]["J"] > 0 and expected[2]["J"] > 0
    with ProcessMap(fmu, workers=2) as pool:
        assert pool.map(final_values, ITEMS) == expected          # results in place
        # a task that raises: the exception reaches the caller, the pool is not lost
        with pytest.raises(TaskFailure, match="item -1.0 refused"):
            pool.map(failing_task, [0.8, -1.0, 1.2])
        assert pool.map(failing_task, [0.8, 1.2]) == [expected[0]["J"], expected[2]["J"]]
        assert pool.lost_workers == 0


def test_dask_map_with_a_failing_design_and_a_raising_task(fmu, cluster):
    from codesign.optimizer.parallel import DaskMap
    with SerialMap(fmu) as serial:
        expected = serial.map(final_values, ITEMS)
    with DaskMap(fmu, cluster.scheduler_address, retries=0) as dask:
        assert dask.workers == 2
        assert dask.map(final_values, ITEMS) == expected
        with pytest.raises(TaskFailure, match="item -1.0 refused"):
            dask.map(failing_task, [0.8, -1.0])
        assert dask.map(failing_task, [1.2]) == [expected[2]["J"]]
