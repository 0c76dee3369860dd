"""Every shipped FMU validates, has the states the selection asks for, and is
generated deterministically."""
import os
import subprocess
import sys
import zipfile

import fmpy
import pytest
from fmpy.validation import validate_fmu

from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator.loading import load_variants

VARIANTS = list(load_variants(DOUBLE_SLIDER))
SELECTIONS = ["all", "none", "L"]


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("selection", SELECTIONS)
def test_fmu_validates_and_simulates(build_fmu, variant, selection):
    result = build_fmu(DOUBLE_SLIDER, variant, selection)
    assert validate_fmu(str(result.path)) == []
    res = fmpy.simulate_fmu(str(result.path), solver="CVode")
    assert res["time"][-1] == pytest.approx(2.0)


def test_lagrange_pd_state_counts(build_fmu):
    counts = {sel: build_fmu(DOUBLE_SLIDER, "lagrange-pd", sel).n_states
              for sel in ["none", "L", "all"]}
    assert counts == {"none": 3, "L": 6, "all": 18}


def test_smaller_selection_does_none_of_the_others_work(build_fmu):
    """The L-only derivative code mentions no sensitivity of another design variable,
    and is smaller than the all-design-variables code."""
    only_l = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "L")
    everything = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all")
    with zipfile.ZipFile(only_l.path) as zf:
        xml = zf.read("modelDescription.xml").decode()
    assert "d(theta)/d(k)" not in xml and "d(theta)/d(L)" in xml
    assert only_l.c_source_bytes < everything.c_source_bytes


def test_state_nominals_and_model_structure(build_fmu):
    md = fmpy.read_model_description(str(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path))
    states = [d.variable.derivative for d in md.derivatives]
    assert all(s.nominal is not None and float(s.nominal) > 0 for s in states)
    nominal = {s.name: float(s.nominal) for s in states}
    # a sensitivity's nominal is nominal(v) / nominal(p)
    assert nominal["d(theta)/d(Kp)"] == pytest.approx(nominal["theta"] / 100.0)
    L = next(v for v in md.modelVariables if v.name == "L")
    assert (L.causality, L.variability, float(L.min), float(L.max), float(L.nominal)) == \
        ("parameter", "fixed", 0.25, 2.5, 1.0)
    assert md.defaultExperiment.stopTime == "2.0"
    der_theta = next(d for d in md.derivatives if d.variable.name == "der(theta)")
    assert [v.name for v in der_theta.dependencies] == ["dtheta"]


def _generate_in_subprocess(tmp, seed):
    env = dict(os.environ, PYTHONHASHSEED=str(seed))
    out = subprocess.run(
        [sys.executable, "-m", "codesign.generator.cli", str(DOUBLE_SLIDER), "--variant",
         "lagrange-generic", "--output-dir", str(tmp)],
        capture_output=True, text=True, env=env, cwd=ROOT, check=True)
    stage = tmp / "double_slider_lagrange_generic"
    return ((stage / "sources" / "model.c").read_bytes(),
            (stage / "modelDescription.xml").read_bytes(), out.stdout.strip())


def test_generation_is_deterministic(tmp_path):
    a = _generate_in_subprocess(tmp_path / "a", 1)
    b = _generate_in_subprocess(tmp_path / "b", 12345)
    assert a[0] == b[0] and a[1] == b[1]
    assert a[2].endswith("double_slider_lagrange_generic.fmu")
