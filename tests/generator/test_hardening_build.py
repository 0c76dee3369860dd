"""generate-fmu against careless input: the probe of the state nominals from a
relative output folder, a failed probe, output folders that cannot be
written, a variant that returns no model.  Each is one line on stderr that
names the file or folder, exit code 2, and no empty folder left behind."""
import fmpy
import pytest

from conftest import ROOT
from codesign.generator import ProbeError, generate_fmu
from codesign.generator.cli import main as generate_fmu_main
from codesign.generator.loading import load_model

SLIDER_CRANK = ROOT / "fmus" / "slider_crank.py"


def run_cli(capsys, *args):
    code = generate_fmu_main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out.strip(), err.strip()


def test_probe_gives_the_same_fmu_from_a_relative_and_an_absolute_folder(tmp_path, capsys,
                                                                       monkeypatch):
    monkeypatch.chdir(tmp_path)
    guids = {}
    for folder in ("rel/out", tmp_path / "abs"):
        with _no_warnings():
            code, out, err = run_cli(capsys, SLIDER_CRANK, "--variant", "pd", "--sensitivities",
                                     "none", "--nominals", "probe", "--output-dir", folder)
        assert code == 0 and not err, err
        md = fmpy.read_model_description(out)
        guids[str(folder)] = (md.guid, [v.nominal for v in md.modelVariables
                                        if v.name in ("phi_crank", "x_slider", "J")])
    (rel, a), (abs_, b) = guids.items()
    assert a == b, f"{rel}: {a} against {abs_}: {b}"
    # and the probe changed something: these are not the declared nominals
    declared = generate_fmu(load_model(SLIDER_CRANK, "pd"), sensitivities="none",
                            output_dir=tmp_path / "declared", nominals="declared")
    assert fmpy.read_model_description(str(declared.path)).guid != a[0]


class _no_warnings:
    """Fail on any warning inside (a probe that falls back used to warn)."""

    def __enter__(self):
        import warnings
        self._catch = warnings.catch_warnings()
        self._catch.__enter__()
        warnings.simplefilter("error")

    def __exit__(self, *exc):
        self._catch.__exit__(*exc)


def test_a_failed_probe_is_an_error_and_writes_no_fmu(tmp_path):
    # a gain that makes the nominal design unstable: the probe's run fails
    model = load_model(SLIDER_CRANK, "pd")
    model.parameters["Kp"].value = -1e6
    with pytest.raises(ProbeError, match=r"nominal probe .* failed.*--nominals declared"):
        generate_fmu(model, sensitivities="none", output_dir=tmp_path / "out", nominals="probe")
    assert not (tmp_path / "out").exists()


def test_output_folder_that_is_a_file(tmp_path, capsys):
    target = tmp_path / "file.txt"
    target.write_text("x")
    code, out, err = run_cli(capsys, SLIDER_CRANK, "--variant", "pd", "--sensitivities", "none",
                             "--output-dir", target)
    assert code == 2 and not out
    assert err == f"generate-fmu: error: output folder {target} is an existing file, not a folder"
    assert target.read_text() == "x"


@pytest.mark.parametrize("folder", ["/proc/x", "/proc/x/y/z"])
def test_output_folder_that_cannot_be_created(capsys, folder):
    code, out, err = run_cli(capsys, SLIDER_CRANK, "--variant", "pd", "--sensitivities", "none",
                             "--output-dir", folder)
    assert code == 2 and not out
    assert len(err.splitlines()) == 1 and f"cannot create the output folder {folder}" in err, err


def test_output_folder_under_a_file(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    code, _, err = run_cli(capsys, SLIDER_CRANK, "--variant", "pd", "--sensitivities", "none",
                           "--output-dir", tmp_path / "file" / "sub")
    assert code == 2 and "cannot create the output folder" in err and len(err.splitlines()) == 1


def test_a_failed_build_leaves_no_folder(tmp_path, capsys, monkeypatch):
    from codesign.generator import build
    monkeypatch.setattr(build.shutil, "which", lambda name: None)   # no compiler
    monkeypatch.delenv("CC", raising=False)
    code, _, err = run_cli(capsys, SLIDER_CRANK, "--variant", "pd", "--sensitivities", "none",
                           "--output-dir", tmp_path / "new" / "deeper")
    assert code == 2 and "no C compiler found" in err
    assert not (tmp_path / "new").exists()


def test_a_variant_that_returns_none(tmp_path, capsys):
    model = tmp_path / "broken_model.py"
    model.write_text("def forgot():\n    m = 1\n\nVARIANTS = {'forgot': forgot}\n")
    code, out, err = run_cli(capsys, model, "--output-dir", tmp_path / "out")
    assert code == 2 and not out
    assert err == (f"generate-fmu: error: variant 'forgot' of {model} returned None, not a "
                   f"model: its function must return a LagrangianModel or MultibodyModel")
    assert not (tmp_path / "out").exists()
