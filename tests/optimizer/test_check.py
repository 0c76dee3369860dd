"""codesign check: the FMU's sensitivity outputs against finite differences of
the FMU itself; it passes on a correct FMU and names a planted error."""
import subprocess
import sys

import pytest

from conftest import DOUBLE_SLIDER, ROOT
from optimizer import FMURunner
from optimizer.check import check_sensitivities, passes
from optimizer.errors import OptimizerError


@pytest.fixture(scope="module")
def fmu(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd", "L,Kp").path


def test_a_correct_fmu_passes(fmu):
    with FMURunner(fmu, path="auto") as r:
        reports = check_sensitivities(r, {"L": 1.2})
    assert {c.parameter for c in reports} == {"L", "Kp"}
    assert passes(reports, 1e-6), [(c.parameter, c.worst, c.signal) for c in reports]
    assert all("d(J)/d(" + c.parameter + ")" in c.signals for c in reports)


def test_a_planted_error_is_found_and_named(fmu):
    """One sensitivity output off by 0.5 % over the second half of the run."""
    with FMURunner(fmu, path="auto") as r:
        def wrong(params, outputs):
            res = r.simulate(params, outputs, relative_tolerance=1e-10).copy()
            if "d(theta)/d(L)" in outputs:
                late = res["time"] > 1.0
                res["d(theta)/d(L)"][late] *= 1.005
            return res
        reports = check_sensitivities(r, simulate=wrong)
    by = {c.parameter: c for c in reports}
    assert by["L"].signal == "d(theta)/d(L)" and by["L"].time > 1.0
    assert 1e-3 < by["L"].worst < 1e-2
    assert by["Kp"].worst < 1e-6 and not passes(reports, 1e-4)


def test_cli(fmu, tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "optimizer.cli", "check", *args],
                              capture_output=True, text=True, cwd=ROOT, timeout=300)
    ok = run(str(fmu), "--set", "L=0.8")
    assert ok.returncode == 0, ok.stderr
    assert "all within the threshold" in ok.stdout and "d(" in ok.stdout
    strict = run(str(fmu), "--threshold", "1e-14")
    assert strict.returncode == 1 and "ABOVE THE THRESHOLD" in strict.stdout
    bad = run(str(fmu), "--threshold", "0")
    assert bad.returncode == 2 and "--threshold must be positive" in bad.stderr


def test_an_fmu_without_sensitivities_is_refused(build_fmu):
    with FMURunner(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "none").path) as r:
        with pytest.raises(OptimizerError, match="no sensitivity outputs"):
            check_sensitivities(r)
