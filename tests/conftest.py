"""Shared fixtures: FMUs of the shipped models, built once per test session."""
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))   # reference_*.py

from generator.build import generate_fmu  # noqa: E402
from generator.loading import load_model  # noqa: E402

DOUBLE_SLIDER = ROOT / "fmus" / "double_slider.py"


class FMUFactory:
    def __init__(self, directory):
        self.directory = Path(directory)
        self.cache = {}

    def __call__(self, model_file, variant, sensitivities="all"):
        key = (str(model_file), variant, sensitivities)
        if key not in self.cache:
            model = load_model(model_file, variant)
            self.cache[key] = generate_fmu(model, sensitivities=sensitivities,
                                           output_dir=self.directory)
        return self.cache[key]


@pytest.fixture(scope="session")
def build_fmu(tmp_path_factory):
    """build_fmu(model_file, variant, sensitivities) -> BuildResult (cached)."""
    return FMUFactory(tmp_path_factory.mktemp("fmus"))
