"""Command-line conventions: --version, python -m, a closed pipe."""
import os
import subprocess
import sys

from conftest import ROOT


def run(*args, **kw):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=120, **kw)


def test_python_m_runs_both_tools():
    for module, prog in (("codesign.optimizer", "codesign"), ("codesign.generator", "generate-fmu")):
        proc = run("-m", module, "--help")
        assert proc.returncode == 0 and proc.stdout.startswith(f"usage: {prog}"), proc.stderr


def test_a_users_folders_do_not_shadow_the_tools(tmp_path):
    """A user's project with its own `studies/`, `optimizer/`, `generator/` or
    `fmus/` packages (run from there, so they are first on sys.path): the tools
    live under the `codesign` namespace and still find their shipped files."""
    for name in ("studies", "optimizer", "generator", "fmus"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("raise ImportError('the user package')\n")
    listed = subprocess.run([sys.executable, "-m", "codesign.optimizer", "study", "--list"],
                            capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert listed.returncode == 0 and "double-slider" in listed.stdout, listed.stderr
    variants = subprocess.run([sys.executable, "-m", "codesign.generator", "double_slider",
                               "--list-variants"], capture_output=True, text=True, cwd=tmp_path,
                              timeout=120)
    assert variants.returncode == 0 and "lagrange-pd" in variants.stdout, variants.stderr


def test_version():
    proc = run("-m", "codesign.optimizer", "--version")
    assert proc.returncode == 0 and proc.stdout.startswith("codesign ")


def test_a_closed_pipe_is_not_an_error():
    """`codesign study --reference | head -1`: the reader has gone before the
    writer is done (here before it starts, so every write fails)."""
    read, write = os.pipe()
    os.close(read)
    try:
        proc = subprocess.run([sys.executable, "-m", "codesign.optimizer", "study", "--reference"],
                              stdout=write, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                              timeout=120)
    finally:
        os.close(write)
    assert proc.returncode == 0 and "Broken pipe" not in proc.stderr, proc.stderr


def test_one_model_naming_scheme(tmp_path):
    """Shipped models by either spelling; a wrong name lists the right ones."""
    for name in ("double_slider", "double-slider"):
        proc = run("-m", "codesign.generator", name, "--list-variants")
        assert proc.returncode == 0 and "lagrange-pd" in proc.stdout, proc.stderr
    bad = run("-m", "codesign.optimizer", "simulate", "double-slidr", "--output-dir", str(tmp_path))
    assert bad.returncode == 2 and "double_slider, four_bar, loader" in bad.stderr
    assert "Traceback" not in bad.stderr
