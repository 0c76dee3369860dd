"""Messages that point at the right thing: an unknown [cost] output names `[cost] output`,
an .fmu that is a folder says so, a function that is no screen is refused naming the key
and the function, a study file that is not UTF-8 names the file and the byte."""
import textwrap

import pytest

from codesign.optimizer.cli import main as codesign_main
from codesign.optimizer.errors import StageError, StudyFileError
from codesign.optimizer.runner import FMURunner
from codesign.optimizer.study import load_study, parse_study, run_study
from codesign.optimizer.study.preflight import check_study
from codesign.optimizer.study.problems import StudyProblems
from third_party.build import build_oscillator_fmu, oscillator_study_text

K = 4.0


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    return build_oscillator_fmu(tmp_path_factory.mktemp("oscillator"))


def study(fmu, extra="", path="osc.toml"):
    return parse_study(oscillator_study_text(fmu, K) + textwrap.dedent(extra), path)


# ---- [cost] output -----------------------------------------------------------------------
def test_an_unknown_cost_output_names_cost_output(oscillator):
    spec = study(oscillator, "[cost]\noutput = \"JJ\"\n")
    expected = ("osc.toml: [cost] output: 'JJ' is not a variable of oscillator.fmu; did you "
                "mean 'J'?")
    with pytest.raises(StudyFileError) as info:
        check_study(spec)                                   # before anything runs
    assert str(info.value) == expected
    with FMURunner(oscillator) as runner, pytest.raises(StudyFileError) as info:
        StudyProblems(spec, runner)                        # the API, without the check
    assert str(info.value) == expected


# ---- an .fmu that is a folder ------------------------------------------------------------
def test_an_fmu_that_is_a_folder_says_so(tmp_path, capsys):
    folder = tmp_path / "model.fmu"
    folder.mkdir()
    spec = study(folder)
    with pytest.raises(StudyFileError) as info:
        check_study(spec)
    assert str(info.value) == (f"osc.toml: [model] fmu: {folder} is a folder, not an FMU file "
                               f"(an .fmu is one zip archive)")
    with pytest.raises(FileNotFoundError, match=r"is a folder, not an FMU file"):
        FMURunner(folder)
    study_file = tmp_path / "s.toml"
    study_file.write_text(oscillator_study_text(tmp_path / "x.fmu", K))
    assert codesign_main(["study", str(study_file), "--fmu", str(folder), "--check"]) == 2
    assert f"--fmu {folder} is a folder, not an FMU file" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="does not exist"):
        FMURunner(tmp_path / "missing.fmu")
    with pytest.raises(StudyFileError, match=r"study file .* is a folder, not a file"):
        load_study(folder)


# ---- screens -----------------------------------------------------------------------------
SCREEN = """\
[[screen]]
name = "shell"
function = "FUNCTION"
"""


def test_a_function_that_is_no_screen_fails_naming_the_key_and_the_function(oscillator,
                                                                            tmp_path):
    # the campaign's reproduction: os.system given the design dict
    path = tmp_path / "screen.toml"
    path.write_text(oscillator_study_text(oscillator, K) + SCREEN.replace("FUNCTION",
                                                                           "os:system"))
    with pytest.raises(StageError) as info:        # at the first call, in the stage
        run_study(load_study(path), tmp_path / "out", log=lambda line: None)
    message = str(info.value)
    assert f"{path}: [[screen]] 'shell': function 'os:system' failed on the design " \
           f"{{'c': 0.5}}: TypeError: expected str" in message
    assert "not dict" in message and "\n" not in message


def test_a_screen_that_returns_no_reason_is_refused(oscillator, tmp_path):
    path = tmp_path / "screen.toml"
    path.write_text(oscillator_study_text(oscillator, K) + SCREEN.replace("FUNCTION",
                                                                           "builtins:len"))
    with pytest.raises(StageError) as info:        # at the first call, in the stage
        run_study(load_study(path), tmp_path / "out", log=lambda line: None)
    assert (f"{path}: [[screen]] 'shell': function 'builtins:len' returned 1 (int) for the "
            f"design {{'c': 0.5}}; a screen returns None") in str(info.value)


def test_a_function_that_cannot_take_the_options_is_refused_at_load_time(oscillator):
    spec = study(oscillator, SCREEN.replace("FUNCTION", "textwrap:dedent")
                 + "options = { scale = 2.0 }\n")
    with pytest.raises(StudyFileError) as info:
        check_study(spec)
    assert str(info.value) == ("osc.toml: [[screen]] 'shell': 'textwrap:dedent' cannot be called "
                               "as f(design, **options) with options {'scale': 2.0}: got an "
                               "unexpected keyword argument 'scale'")


# ---- a study file that is not UTF-8 ------------------------------------------------------
def test_a_study_file_that_is_not_utf8_names_the_file_and_the_byte(tmp_path):
    path = tmp_path / "latin1.toml"
    text = '[study]\ntitle = "Mécanisme"\n'
    path.write_bytes(text.encode("latin-1"))
    offset = text.encode("latin-1").index(b"\xe9")
    with pytest.raises(StudyFileError) as info:
        load_study(path)
    assert str(info.value) == (f"{path}: not UTF-8 text: byte {offset} (0xe9) does not decode "
                               f"(invalid continuation byte); TOML files are UTF-8")
