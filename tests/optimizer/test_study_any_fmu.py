"""The optimiser on FMUs without sensitivity outputs: finite-difference
gradients, checked against independent values.

- An FMU this generator did not make (a damped oscillator written by hand
  in C against the FMI 2.0 headers, built here): P-opt of its damping
  against the closed-form optimum c* = sqrt(k), J* = 1/sqrt(k), through
  Model Exchange and through the FMU's own Co-Simulation.
- The double slider generated with --sensitivities none: P-opt reaches the
  design the exact gradients reach.
"""
import json
import math
import subprocess
import sys
import textwrap

import pytest

from conftest import DOUBLE_SLIDER, ROOT
from third_party.build import build_oscillator_fmu

K = 4.0


def run(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=timeout)


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    return build_oscillator_fmu(tmp_path_factory.mktemp("oscillator"))


def oscillator_study(folder, fmu, path, extra=""):
    f = folder / f"oscillator_{path}.toml"
    f.write_text(textwrap.dedent(f"""\
        [model]
        fmu = "{fmu}"
        [simulation]
        path = "{path}"
        relative_tolerance = 1e-10
        [design]
        c = {{ lower = 0.2, upper = 10.0, start = 0.5 }}
        [fixed]
        k = {K}
        [cost]
        output = "J"
        [[stage]]
        name = "popt"
        type = "popt"
        """) + textwrap.dedent(extra))
    return f


@pytest.mark.parametrize("path", ["me", "cs"])
def test_popt_on_a_hand_written_fmu_reaches_the_closed_form_optimum(oscillator, tmp_path, path):
    study = oscillator_study(tmp_path, oscillator, path)
    proc = run("study", str(study), "--output-dir", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    popt = res["popt"]
    # J(c) = c / (2k) + 1 / (2c) for x(0) = 1 (Lyapunov equation): least at sqrt(k)
    assert popt["design"]["c"] == pytest.approx(math.sqrt(K), rel=1e-5)
    assert popt["cost"] == pytest.approx(1 / math.sqrt(K), rel=1e-8)
    assert popt["status"] == "converged" and popt["study"]["path"] == path
    assert popt["gradients"].startswith("finite differences (central")
    # the step follows the simulations' error (fd_step_for), in c's scale (its range)
    step = popt["termination"]["accuracy"]["fd_step"]
    assert popt["gradient_steps"]["c"] == pytest.approx(step * (10.0 - 0.2))
    assert 1e-6 <= step <= 1e-2
    start = popt["start_cost"]
    assert start == pytest.approx(0.5 / (2 * K) + 1 / (2 * 0.5), rel=1e-4)   # J(0.5), 20 s
    assert "finite differences" not in proc.stderr


def test_sensitivity_stages_need_a_sensitivity_fmu(oscillator, tmp_path):
    study = oscillator_study(tmp_path, oscillator, "me", """
        [[stage]]
        name = "sopt"
        type = "sopt"
        reference = "popt"
        signals = [["x", "c"]]
        """)
    proc = run("study", str(study), "--output-dir", str(tmp_path / "out"))
    assert proc.returncode == 2
    msg = proc.stderr
    assert "[[stage]] 'sopt'" in msg and "d(x)/d(c)" in msg and "sensitivities" in msg
    assert "Traceback" not in msg and msg.count("\n") == 1
    # refused when the study is loaded: the P-opt before it did not run
    assert not (tmp_path / "out").exists()


def test_design_variable_without_bounds_is_refused(oscillator, tmp_path):
    study = oscillator_study(tmp_path, oscillator, "me")
    study.write_text(study.read_text().replace("c = { lower = 0.2, upper = 10.0, start = 0.5 }",
                                               "c = { start = 0.5 }"))
    proc = run("study", str(study), "--output-dir", str(tmp_path / "out"))
    assert proc.returncode == 2
    assert "'c' needs finite bounds" in proc.stderr and "lower and upper" in proc.stderr


DS_POPT = """
[model]
fmu = "{fmu}"
[simulation]
path = "auto"
relative_tolerance = 1e-7
[design]
L = {{}}
k = {{}}
c = {{}}
Kp = {{}}
Kd = {{}}
[optimizer]
gradients = "{gradients}"
[[stage]]
name = "popt"
type = "popt"
"""


def test_double_slider_without_sensitivities_reaches_the_exact_gradient_optimum(build_fmu,
                                                                                tmp_path):
    designs = {}
    for sens, gradients in (("all", "exact"), ("none", "auto")):
        fmu = build_fmu(DOUBLE_SLIDER, "lagrange-pd", sens).path
        f = tmp_path / f"ds_{sens}.toml"
        f.write_text(DS_POPT.format(fmu=fmu, gradients=gradients))
        out = tmp_path / sens
        proc = run("study", str(f), "--output-dir", str(out), "--quiet")
        assert proc.returncode == 0, proc.stderr
        popt = json.loads((out / "results.json").read_text())["popt"]
        assert popt["success"], popt["message"]
        designs[sens] = popt
    exact, fd = designs["all"], designs["none"]
    assert exact["gradients"].startswith("exact")
    assert fd["gradients"].startswith("finite differences")
    for n, v in exact["design"].items():
        assert fd["design"][n] == pytest.approx(v, rel=1e-4), n
    assert fd["cost"] == pytest.approx(exact["cost"], rel=1e-6)
    assert fd["simulations"] > 5 * exact["simulations"]    # 2 per variable per gradient


def test_a_simulation_over_its_budget_is_a_named_failure(oscillator, tmp_path):
    """[simulation] max_wall_time reaches every simulation: here no design can
    simulate in 1 us, so the nominal design fails, naming the budget."""
    study = oscillator_study(tmp_path, oscillator, "me")
    study.write_text(study.read_text().replace("relative_tolerance = 1e-10",
                                               "relative_tolerance = 1e-10\nmax_wall_time = 1e-6"))
    proc = run("study", str(study), "--output-dir", str(tmp_path / "out"))
    assert proc.returncode == 2
    assert "max_wall_time = 1e-06 s" in proc.stderr
    assert "the nominal design does not simulate" in proc.stderr
