"""Long studies keep their progress: results.json after every stage, --resume
after an interruption, a failed stage names itself and loses nothing."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import DOUBLE_SLIDER, ROOT

pytestmark = pytest.mark.slow

QUICK = ["--override", "stage.pareto.margins=[0.05]", "--override", "stage.pareto.chains=1",
         "--samples", "4", "--workers", "1"]


def command(fmu, out, *extra):
    return [sys.executable, "-m", "codesign.optimizer.cli", "study", "double-slider", "--fmu", str(fmu),
            "--output-dir", str(out), *QUICK, *extra]


@pytest.fixture(scope="module")
def fmu(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd").path


def _stages(out):
    try:
        return json.loads((out / "results.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def test_interrupted_study_resumes_after_its_finished_stages(fmu, tmp_path):
    out = tmp_path / "study"
    proc = subprocess.Popen(command(fmu, out), cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while "popt" not in _stages(out) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)                 # as a lost machine would
    proc.wait()
    first = _stages(out)
    assert "popt" in first and "pareto" not in first, sorted(first)
    again = subprocess.run(command(fmu, out, "--resume"), cwd=ROOT, capture_output=True,
                           text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert "kept from" in again.stdout
    final = _stages(out)
    assert list(final) == ["popt", "vopt", "sopt", "topt", "pareto"]
    for name, entry in first.items():                 # finished stages kept as they were
        assert final[name]["design"] == entry["design"]
        assert final[name]["wall_s"] == entry["wall_s"]
    assert final["popt"]["study"]["hash"] == first["popt"]["study"]["hash"]


def test_resume_refuses_results_of_another_study(fmu, tmp_path):
    out = tmp_path / "study"
    out.mkdir()
    (out / "results.json").write_text(json.dumps({"popt": {"design": {}, "study": {
        "hash": "0" * 64}}}))
    proc = subprocess.run(command(fmu, out, "--resume"), cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 2
    assert "--resume" in proc.stderr and "hash differs" in proc.stderr


def test_a_failing_stage_is_named_and_the_finished_ones_stay(fmu, tmp_path):
    hook = tmp_path / "boom.py"
    hook.write_text("def fail(design):\n    raise RuntimeError('boom: the lab is on fire')\n")
    study = tmp_path / "failing.toml"
    study.write_text((ROOT / "studies" / "double_slider.toml").read_text().replace(
        '"../fmus/double_slider.py"', f'"{DOUBLE_SLIDER}"') + f"""
[[constraint]]
name = "fails in S-opt"
kind = "function"
function = "{hook}:fail"
upper = 1.0
stages = ["sopt"]
""")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", "study", str(study), "--fmu",
                           str(fmu), "--output-dir", str(out), *QUICK], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2
    err = proc.stderr.strip()
    assert err.count("\n") == 0 and "Traceback" not in err          # one line
    assert "stage 'sopt' failed" in err and "boom: the lab is on fire" in err
    assert str(out / "results.json") in err
    assert list(_stages(out)) == ["popt", "vopt"]
