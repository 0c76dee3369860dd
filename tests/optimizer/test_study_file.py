"""The study-file format: the shipped files load, every mistake is one clear
error naming the file, the table and the key, overrides change one key."""
import subprocess
import sys
import textwrap

import pytest

from conftest import ROOT
from codesign.optimizer.errors import StudyFileError
from codesign.optimizer.study.spec import STAGE_KEYS, format_reference, load_study, parse_study

MINIMAL = """
[model]
fmu = "x.fmu"
[design]
L = {}
[[stage]]
name = "popt"
type = "popt"
"""


def parse(text, overrides=()):
    return parse_study(textwrap.dedent(text), "/somewhere/my_study.toml", overrides)


def test_shipped_studies_load():
    for name in ("double_slider", "loader", "four_bar"):
        spec = load_study(ROOT / "studies" / f"{name}.toml")
        assert [s.type for s in spec.stages][0] == "popt"
        assert spec.resolve(spec.model.file).is_file()
    loader = load_study(ROOT / "studies" / "loader.toml")
    assert [s.name for s in loader.stages] == ["popt", "popt_int", "sopt_int", "topt", "pareto"]
    assert [n for n, d in loader.design.items() if d.log] == ["a1", "a2", "c1", "c2"]


def test_minimal_file_and_defaults():
    spec = parse(MINIMAL)
    assert spec.study.name == "my_study" and spec.cost.output == "J"
    assert spec.simulation.path == "auto" and spec.optimizer.method == "SLSQP"
    assert spec.stage("popt").design is None


@pytest.mark.parametrize("text, words", [
    (MINIMAL + "[simulation]\ntolerance = 1e-8\n",
     ["my_study.toml", "[simulation]", "unknown key 'tolerance'", "relative_tolerance"]),
    (MINIMAL + "[simulation]\nrelative_tolerance = \"tight\"\n",
     ["[simulation]", "'relative_tolerance'", "number", "'tight'"]),
    (MINIMAL + "[simulation]\nrelative_tolerance = 2.0\n", ["below 1"]),
    (MINIMAL + "[simulation]\npath = \"fast\"\n", ["'path'", "'auto'", "'me'", "'fast'"]),
    (MINIMAL.replace('type = "popt"', 'type = "qopt"'), ["'type'", "popt, vopt", "'qopt'"]),
    (MINIMAL + "[[stage]]\nname = \"s\"\ntype = \"sopt\"\nsignals = [[\"theta\", \"L\"]]\n",
     ["[[stage]] 's'", "needs `reference`"]),
    (MINIMAL + "[[stage]]\nname = \"s\"\ntype = \"sopt\"\nreference = \"pop\"\n"
               "signals = [[\"theta\", \"L\"]]\n", ["'reference' names 'pop'", "earlier: popt"]),
    (MINIMAL + "[[stage]]\nname = \"s\"\ntype = \"sopt\"\nreference = \"popt\"\n"
               "signals = [\"theta\"]\n", ["'signals'", "pair"]),
    (MINIMAL + "[[stage]]\nname = \"t\"\ntype = \"topt\"\ntoleranced = [\"X\"]\n",
     ["'toleranced' names 'X'", "[design]"]),
    (MINIMAL + "[[stage]]\nname = \"t\"\ntype = \"topt\"\ntoleranced = [\"L\"]\nmargins = [1]\n",
     ["unknown key 'margins'", "toleranced"]),
    (MINIMAL + "[[stage]]\nname = \"popt\"\ntype = \"popt\"\n", ["declared twice"]),
    (MINIMAL.replace("[design]\nL = {}", "[design]\nL = {lower = 2, upper = 1}"),
     ["[design] L", "lower 2 > upper 1"]),
    (MINIMAL.replace("[design]\nL = {}", "[design]\nL = {low = 2}"),
     ["[design] L", "unknown key 'low'", "lower"]),
    (MINIMAL.replace('fmu = "x.fmu"', ""), ["[model]", "exactly one of `fmu`"]),
    (MINIMAL + "[[constraint]]\nname = \"u\"\nkind = \"peak\"\noutput = \"u\"\nlower = 1\n",
     ["'u'", "peak", "positive `upper` only"]),
    (MINIMAL + "[[constraint]]\nname = \"m\"\nkind = \"function\"\nlower = 0\n",
     ["needs `function"]),
    (MINIMAL + "[optimizer]\nmaxiter = 0\n", ["'maxiter'", "at least 1"]),
    (MINIMAL + "[optimizer]\nmaxiter = 2.5\n", ["'maxiter'", "integer"]),
    (MINIMAL + "[plots]\n", ["[plots]", "unknown table", "report"]),
    ("[model\n", ["not valid TOML"]),
])
def test_mistakes_are_one_clear_error(text, words):
    with pytest.raises(StudyFileError) as err:
        parse(text)
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_overrides():
    spec = parse(MINIMAL, ["simulation.relative_tolerance=1e-9", "stage.popt.maxiter=7",
                           "model.variant=\"v2\"", "model.sensitivities=none"])
    assert spec.simulation.relative_tolerance == 1e-9
    assert spec.stage("popt").maxiter == 7
    assert spec.model.variant == "v2" and spec.model.sensitivities == "none"
    with pytest.raises(StudyFileError, match="no stage 'nope'.*stages: popt"):
        parse(MINIMAL, ["stage.nope.maxiter=7"])
    with pytest.raises(StudyFileError, match="expected KEY=VALUE"):
        parse(MINIMAL, ["maxiter"])
    with pytest.raises(StudyFileError, match="'maxiter' must be at least 1"):
        parse(MINIMAL, ["stage.popt.maxiter=0"])


def test_hash_follows_what_decides_the_results():
    a, b = parse(MINIMAL), parse(MINIMAL, ["optimizer.tol=1e-9"])
    c = parse(MINIMAL, ["parallel.workers=3"])
    assert a.content_hash() != b.content_hash()
    assert a.content_hash() == c.content_hash()           # workers change no result


def test_reference_lists_every_declared_key():
    rows = format_reference()
    keys = {(t, k) for t, k, *_ in rows}
    assert ("[[stage]]", "margins") in keys and ("[design] NAME = {...}", "log") in keys
    assert all(doc for *_, doc in rows)                    # every key documented
    stage_keys = {k for t, k, *_ in rows if t == "[[stage]]"}
    for keys_of_type in STAGE_KEYS.values():
        assert set(keys_of_type) <= stage_keys


def test_cli_names_and_errors(tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", "study", *args],
                              capture_output=True, text=True, cwd=ROOT, timeout=120)
    listed = run("--list")
    assert listed.returncode == 0
    assert all(n in listed.stdout for n in ("double-slider", "four-bar", "loader"))
    ref = run("--reference")
    assert ref.returncode == 0 and "[[stage]]" in ref.stdout and "margins" in ref.stdout
    bad = run("double-slidr", "--output-dir", str(tmp_path))
    assert bad.returncode == 2 and "unknown study 'double-slidr'" in bad.stderr
    assert "double-slider, four-bar, loader" in bad.stderr and "Traceback" not in bad.stderr
    f = tmp_path / "s.toml"
    f.write_text(MINIMAL + "[simulation]\ntolerance = 1e-8\n")
    proc = run(str(f), "--output-dir", str(tmp_path / "out"))
    assert proc.returncode == 2 and "unknown key 'tolerance'" in proc.stderr
    assert str(f) in proc.stderr and "Traceback" not in proc.stderr


def test_a_study_that_cannot_start_leaves_no_folder(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(MINIMAL.replace('"x.fmu"', '"missing.fmu"'))
    out = tmp_path / "new" / "out"
    proc = subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", "study", str(f),
                           "--output-dir", str(out)], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)
    assert proc.returncode == 2 and "missing.fmu does not exist" in proc.stderr
    assert not (tmp_path / "new").exists()
