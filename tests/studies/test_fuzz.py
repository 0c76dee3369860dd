"""The fuzz campaign of benchmarks/fuzz.py in a small setting: random, extreme
and non-finite parameters on every path, random FMI call sequences, forged
FMU states and corrupted .fmu files through `codesign simulate`; hostile model
files through `generate-fmu`, malformed study files, damaged results.json
through --resume and output folders in use, killed or unwritable.  Every run
must be ok or a clear error: no unclear error, silent non-finite or wrong
result, lost results, files outside the output folder, crash or hang.  The
larger campaign (>= 1000 runs): python benchmarks/fuzz.py."""
import random
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import fuzz  # noqa: E402

from conftest import DOUBLE_SLIDER  # noqa: E402

SLIDER_CRANK = ROOT / "fmus" / "slider_crank.py"
LOADER = ROOT / "fmus" / "loader.py"


@pytest.fixture(scope="module")
def fmus(build_fmu):
    # the session's FMUs (other tests build them too)
    return {"double_slider_lagrange_pd": build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path,
            "double_slider_multibody_minimal_pd":
                build_fmu(DOUBLE_SLIDER, "multibody-minimal-pd", "all").path,
            "slider_crank_pd": build_fmu(SLIDER_CRANK, "pd", "all").path,
            "loader_minimal": build_fmu(LOADER, "minimal", "all").path}


def _check(rows):
    table = fuzz.counts(rows)
    print("\n" + fuzz.format_table(table))
    bad = fuzz.failures(rows)
    assert not bad, "\n".join(f"{r['outcome']}: {r['campaign']} {r['fmu']} {r['case']}: "
                              f"{r['detail']}" for r in bad[:10])
    assert table["total"]["clear error"] > 0      # the campaign does try bad input
    return table


def test_parameters_on_every_path(fmus):
    rows = fuzz.parameter_campaign(fmus, random.Random(11), 12, budget_s=0.5, timeout_s=20)
    assert _check(rows)["total"]["ok"] > 0
    assert {r["case"].split()[1] for r in rows} == set(fuzz.PATHS)


def test_call_sequences(fmus):
    _check(fuzz.calls_campaign(fmus, random.Random(12), 8, length=20, timeout_s=20))


def test_forged_and_truncated_states(fmus):
    _check(fuzz.states_campaign(fmus, random.Random(13), 12, timeout_s=20))


def test_corrupted_fmu_files_through_the_command_line(fmus, tmp_path):
    _check(fuzz.files_campaign(fmus, random.Random(14), len(fuzz.CORRUPTIONS), tmp_path,
                               timeout_s=60))


# ---- the campaigns of the command lines (fuzz.SETTINGS["suite"]) ------------------------
SUITE = fuzz.SETTINGS["suite"]


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    return fuzz.oscillator_fmu(tmp_path_factory.mktemp("fuzz_oscillator"))


def test_the_oracle_of_a_command_line():
    """One error line naming the thing is a clear error; anything else is not."""
    def ran(code, stderr, stdout=""):
        return fuzz.Ran(code, stdout, stderr, 0.1)
    line = "codesign: error: study.toml: [cost] 'nope' is not a variable of x.fmu\n"
    assert fuzz.classify_refusal(ran(2, line), "codesign: error: ", ("[cost]", "nope"))[0] == \
        "clear error"
    assert fuzz.classify_refusal(ran(2, line), "codesign: error: ", ("results.json",))[0] == \
        "unclear error"                                        # names another thing
    assert fuzz.classify_refusal(ran(2, "[ERROR] cvode\n" + line), "codesign: error: ",
                                 ())[0] == "unclear error"     # a stray line
    assert fuzz.classify_refusal(ran(1, "Traceback (most recent call last):\n  x\n"),
                                 "codesign: error: ", ())[0] == "crash"
    assert fuzz.classify_refusal(ran(None, ""), "codesign: error: ", ())[0] == "hang"
    assert fuzz.classify_refusal(ran(-9, ""), "codesign: error: ", ())[0] == "crash"
    assert fuzz.classify_refusal(ran(0, ""), "codesign: error: ", ()) is None


def test_model_files_through_generate_fmu(tmp_path):
    rows = fuzz.models_campaign(SUITE["models"], tmp_path)
    _check(rows)
    assert any(r["outcome"] == "ok" for r in rows)          # the valid model builds


def test_study_files_checked_and_run(oscillator, tmp_path):
    rows = fuzz.studies_campaign(SUITE["study_checks"], SUITE["study_runs"], oscillator, tmp_path)
    _check(rows)
    assert next(r for r in rows if r["case"] == "run: the campaign's study")["outcome"] == "ok"


def test_damaged_results_through_resume(oscillator, tmp_path):
    _check(fuzz.results_campaign(SUITE["results"], oscillator, tmp_path))


def test_output_folders_in_use_killed_or_unwritable(oscillator, tmp_path):
    rows = fuzz.folders_campaign(SUITE["folders"], oscillator, tmp_path)
    assert not [r for r in rows if fuzz.NOT_EXERCISED in r["detail"]]
    _check(rows)
