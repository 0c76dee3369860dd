"""Packaging: the FMU's listed sources rebuild its binary with fmpy's own
build (any importer can recompile), and a missing compiler is a clear error."""
import shutil
import zipfile

import fmpy
import numpy as np
import pytest

from conftest import DOUBLE_SLIDER
from codesign.generator import BuildError, generate_fmu
from codesign.generator import build as build_module
from codesign.generator.loading import load_model


def test_fmpy_rebuilds_the_binary_from_the_listed_sources(build_fmu, tmp_path):
    pytest.importorskip("cmake", reason="fmpy's build needs cmake (installed with fmpy)")
    from fmpy.build import build_platform_binary
    original = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "L").path
    unzipdir = tmp_path / "unzipped"
    with zipfile.ZipFile(original) as zf:
        zf.extractall(unzipdir)
        md = fmpy.read_model_description(str(original))
        listed = [f for c in md.buildConfigurations for fs in c.sourceFileSets
                  for f in fs.sourceFiles]
    assert listed and all((unzipdir / "sources" / f).exists() for f in listed)
    shutil.rmtree(unzipdir / "binaries")
    (tmp_path / "cmake").mkdir()
    build_platform_binary(unzipdir, build_dir=tmp_path / "cmake")
    reference = fmpy.simulate_fmu(str(original), output=["theta", "d(theta)/d(L)"])
    rebuilt = fmpy.simulate_fmu(str(unzipdir), output=["theta", "d(theta)/d(L)"])
    for name in ["theta", "d(theta)/d(L)"]:
        assert np.allclose(rebuilt[name], reference[name], rtol=1e-12, atol=1e-14)
    if md.coSimulation is not None:   # the rebuilt binary keeps both interfaces
        reference = fmpy.simulate_fmu(str(original), fmi_type="CoSimulation", output=["theta"])
        rebuilt = fmpy.simulate_fmu(str(unzipdir), fmi_type="CoSimulation", output=["theta"])
        assert np.allclose(rebuilt["theta"], reference["theta"], rtol=1e-12, atol=1e-14)


def test_missing_compiler_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setattr(build_module.shutil, "which", lambda name: None)
    with pytest.raises(BuildError, match="no C compiler found"):
        generate_fmu(load_model(DOUBLE_SLIDER, "lagrange-pd"), sensitivities="none",
                     output_dir=tmp_path)
