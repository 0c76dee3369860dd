"""Shared fixtures: FMUs of the shipped models, built once per test session."""
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# tests/ on sys.path from every subfolder: `from conftest import ...`, reference_*.py,
# third_party/
sys.path.insert(0, str(Path(__file__).resolve().parent))

from codesign.generator.build import generate_fmu  # noqa: E402
from codesign.generator.loading import load_model  # noqa: E402

DOUBLE_SLIDER = ROOT / "fmus" / "double_slider.py"


def benchmark_common():
    """benchmarks/_common.py as a module (its FMU cache's manifest format)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import _common
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return _common


class FMUFactory:
    """The session's FMUs, one per (model file, variant, sensitivities).

    The folder is also a cache of the benchmarks (`--fmu-cache`): every FMU
    built here is entered in its manifest as benchmarks/_common.py's
    `cached_fmu` writes it (with the hash of the generator's sources), so a
    benchmark's smoke run reuses the session's FMUs instead of generating
    them again."""

    def __init__(self, directory):
        self.directory = Path(directory)
        self.cache = {}

    def __call__(self, model_file, variant, sensitivities="all"):
        key = (str(model_file), variant, sensitivities)
        if key not in self.cache:
            model = load_model(model_file, variant)
            self.cache[key] = built = generate_fmu(model, sensitivities=sensitivities,
                                                   output_dir=self.directory)
            if isinstance(sensitivities, str):
                self._enter_in_manifest(Path(model_file).name, variant, sensitivities, built)
        return self.cache[key]

    def _enter_in_manifest(self, model_name, variant, sensitivities, built):
        manifest_path = self.directory / "manifest.json"
        manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
        manifest[f"{model_name}|{variant}|{sensitivities}"] = {
            "file": built.path.name, "n_states": built.n_states,
            "generator_hash": benchmark_common()._generator_hash()}
        manifest_path.write_text(json.dumps(manifest, indent=1))


@pytest.fixture(scope="session")
def build_fmu(tmp_path_factory):
    """build_fmu(model_file, variant, sensitivities) -> BuildResult (cached)."""
    return FMUFactory(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="session")
def fmu_cache(build_fmu):
    """The session's FMU folder, for a benchmark's --fmu-cache."""
    return build_fmu.directory


def check_study_report(folder, results):
    """A finished study's report.html animates its designs: the page's data holds
    each stage's design (the values results.json gives), every point of the
    drawing, the T-opt envelope where there is a T-opt stage; visual.json is
    next to it."""
    import math
    folder = Path(folder)
    page = (folder / "report.html").read_text()
    data = json.loads(page.split('class="cs-data">')[1].split("</script>")[0])
    assert (folder / "visual.json").is_file()
    assert len(data["points"]) >= 2 and data["elements"]
    shown = [d["design"] for d in data["designs"]]
    for name, entry in results.items():
        design = entry.get("design") if isinstance(entry, dict) else None
        if not design or "points" in entry:             # a front's points: hidden, checked apart
            continue
        assert any(all(math.isclose(d.get(k, math.nan), v, rel_tol=1e-7, abs_tol=1e-12)
                       for k, v in design.items()) for d in shown), \
            f"report.html does not show the design of {name}"
    for d in data["designs"]:
        assert set(d["xy"]) == set(data["points"]) and len(d["t"]) > 1, d["label"]
    if any("tolerances" in e for e in results.values() if isinstance(e, dict)):
        assert data["envelope"] and data["envelope"]["corners"]


@pytest.fixture(autouse=True)
def _working_directory_kept():
    """Each test starts in the folder the last one started in.  fmpy's library
    loader changes into an FMU's binaries folder and stays there when loading
    fails (fmpy/fmi1.py); a test that leaves it so would make every later test
    run in a folder that its temporary directory's removal deletes.  Put back,
    with a warning naming the test."""
    import os
    import warnings
    before = os.getcwd()
    yield
    try:
        now = os.getcwd()
    except FileNotFoundError:
        now = None
    if now != before:
        os.chdir(before)
        warnings.warn(f"the test left the working directory at {now or 'a deleted folder'}; "
                      f"put back to {before}")
