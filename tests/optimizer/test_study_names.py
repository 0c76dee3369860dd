"""Names that become file names (the study's, the stages') are refused when the file is
loaded unless they are safe: letters, digits, '_', '.', '-', not starting with '.'.
`../../escaped` as a study name wrote outside results/; a stage `../../evil` ran, then
failed writing trajectories_../../evil.csv."""
import textwrap

import pytest

from codesign.optimizer.errors import StudyFileError
from codesign.optimizer.study.spec import StageSpec, StudyInfo, parse_study

TEXT = """\
[study]
name = "STUDY"
[model]
fmu = "x.fmu"
[design]
L = {}
[[stage]]
name = "STAGE"
type = "popt"
[[stage]]
name = "front"
type = "pareto"
reference = "STAGE"
signals = [["x", "L"]]
"""
RULE = ("must be letters, digits, '_', '.' and '-', not starting with '.' (it becomes a file "
        "name in the output folder)")


def parse(study="s", stage="popt", path="names.toml"):
    return parse_study(TEXT.replace("STUDY", study).replace("STAGE", stage), path)


@pytest.mark.parametrize("name", ["s", "popt_int", "run-2.5", "P-opt.v2"])
def test_safe_names_load(name):
    spec = parse(name, name)
    assert spec.study.name == name and spec.stages[0].name == name


@pytest.mark.parametrize("name", ["../../escaped", "a/b", "a:b", ".hidden", "..", "two words",
                                  "café"])
def test_a_study_name_that_is_no_safe_file_name_is_refused(name):
    with pytest.raises(StudyFileError) as info:
        parse(study=name)
    assert str(info.value) == f"names.toml: [study]: key 'name' {RULE}, got {name!r}"


@pytest.mark.parametrize("name", ["../../evil", "a/b", ".x", "", "p opt"])
def test_a_stage_name_that_is_no_safe_file_name_is_refused(name):
    with pytest.raises(StudyFileError) as info:
        parse(stage=name)
    assert str(info.value) == f"names.toml: [[stage]] {name!r}: key 'name' {RULE}, got {name!r}"


def test_a_file_whose_name_is_no_safe_default_needs_a_study_name():
    text = TEXT.replace('[study]\nname = "STUDY"\n', "").replace("STAGE", "popt")
    with pytest.raises(StudyFileError) as info:
        parse_study(text, "my study.toml")
    assert str(info.value).startswith("my study.toml: [study]: the study's name defaults to "
                                      "the file's, 'my study', which cannot be a file name")
    assert parse_study(text, "my_study.toml").study.name == "my_study"


def test_the_tables_built_in_python_are_checked_too():
    with pytest.raises(StudyFileError, match="key 'name' must be letters"):
        StageSpec(name="../evil", type="popt")
    with pytest.raises(StudyFileError, match="key 'name' must be letters"):
        StudyInfo(name="../escaped")
    assert StudyInfo().name == ""               # the default: the file's name


def test_the_escaping_study_name_is_refused_by_the_command_line(tmp_path):
    # the campaign's reproduction, through the command line: refused before any folder
    from codesign.optimizer.cli import main
    study = tmp_path / "s.toml"
    study.write_text(textwrap.dedent(TEXT.replace("STUDY", "../../escaped")
                                     .replace("STAGE", "popt")))
    assert main(["study", str(study), "--check"]) == 2
    assert not (tmp_path.parent / "escaped").exists()
