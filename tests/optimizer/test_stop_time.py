"""A model's stop-time parameter (tf) is the stop time of a run that sets it,
for FMURunner, codesign simulate and the studies; the FMU names it in a
vendor annotation and stays valid."""
import json
import subprocess
import sys

import pytest

from conftest import DOUBLE_SLIDER, ROOT
from codesign.optimizer import FMURunner


@pytest.fixture(scope="module")
def fmu(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd", "L").path


def test_the_fmu_names_its_stop_time_parameter(fmu):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmu)) == []
    with FMURunner(fmu) as r:
        assert r.stop_time_parameter == "tf" and r.stop_time == 2.0


@pytest.mark.parametrize("path", ["me", "cs-dopri"])
def test_setting_tf_sets_the_stop_time(fmu, path):
    with FMURunner(fmu, path=path) as r:
        short = r.simulate({"tf": 1.5}, ["J"], relative_tolerance=1e-10)
        explicit = r.simulate({"tf": 1.5}, ["J"], relative_tolerance=1e-10, stop_time=1.5)
        default = r.simulate({}, ["J"], relative_tolerance=1e-10)
    assert short["time"][-1] == 1.5 and default["time"][-1] == 2.0
    assert short["J"][-1] == pytest.approx(explicit["J"][-1], rel=1e-12)


def test_codesign_simulate_stops_at_tf(fmu, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", "simulate", str(fmu),
                           "--set", "tf=1.5", "--output-dir", str(tmp_path), "--no-plot"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "0 .. 1.5 s" in proc.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["set"] == {"tf": 1.5}
