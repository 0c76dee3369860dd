"""generate-fmu's command line: --version, defaults shown in the help, a default
output folder apart from packaging's build/, and --list-variants with each
variant's full description in the model file's order."""
import inspect
import re
import subprocess
import sys

from codesign import generator
from conftest import ROOT
from codesign.generator import build, cli
from codesign.generator.loading import describe_variant, load_variants


def run(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "codesign.generator", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=120)


def test_version():
    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"generate-fmu {cli.version()}"
    assert re.fullmatch(r"generate-fmu \d+\.\d+\.\d+\S*", proc.stdout.strip()), proc.stdout


def test_every_option_with_a_value_shows_its_default():
    parser = cli.build_parser()
    for action in parser._actions:
        if action.option_strings and action.nargs != 0:
            assert "(default: " in (action.help or ""), action.option_strings
    help_text = " ".join(run("--help").stdout.split())      # unwrapped
    assert "(default: all)" in help_text and "(default: fmu-build)" in help_text


def test_the_default_output_folder_is_not_packagings_build():
    assert cli.build_parser().get_default("output_dir") == "fmu-build"
    for function in (generator.generate_fmu, build.generate_fmu):
        assert inspect.signature(function).parameters["output_dir"].default == "fmu-build"
    assert "fmu-build/" in (ROOT / ".gitignore").read_text().splitlines()
    # the docs and the README name the same folder
    for doc in sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]:
        for k, line in enumerate(doc.read_text().splitlines(), 1):
            assert not re.search(r"(?<![-\w])build/", line), f"{doc.name}:{k}: {line}"


def test_list_variants_prints_full_descriptions_in_the_files_order():
    for model in ("double_slider", "chain", "loader"):
        proc = run(model, "--list-variants")
        assert proc.returncode == 0, proc.stderr
        variants = load_variants(model)
        lines = proc.stdout.splitlines()
        assert [line.split()[0] for line in lines] == list(variants)
        for line, entry in zip(lines, variants.values()):
            description = describe_variant(entry)
            assert line.split(None, 1)[1] == description and description.endswith(".")
    chain = run("chain", "--list-variants").stdout.splitlines()     # lambdas, with Variant
    assert chain[0].startswith("n2                       A chain of 2 links hanging")
    loader = run("loader", "--list-variants").stdout.splitlines()
    assert [line.split()[0] for line in loader] == ["nominal", "minimal", "energy-audit"]
