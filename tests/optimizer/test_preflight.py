"""A study is checked against its FMU when it is loaded, before the FMU is generated
and before the first stage: every problem at once, one line each, an unknown name
with the closest one.

The FMU is read (an .fmu, here the double slider's and the hand-written oscillator,
which declares no bounds) or planned from the model file without generating it
(the double slider with ``sensitivities = ["k"]``, whose S-opt on d(theta)/d(L) is
refused before its P-opt runs).  The shipped studies and the tutorial's pass.
"""
import glob
import textwrap

import pytest

from conftest import DOUBLE_SLIDER, ROOT
from codesign.optimizer.cli import main as codesign_main
from codesign.optimizer.errors import StudyFileError
from codesign.optimizer.study import run_study
from codesign.optimizer.study.preflight import check_study
from codesign.optimizer.study.spec import load_study, parse_study
from third_party.build import build_oscillator_fmu

SLIDER = "double_slider_lagrange_pd"


@pytest.fixture(scope="module")
def slider_fmu(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "lagrange-pd").path


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    return build_oscillator_fmu(tmp_path_factory.mktemp("oscillator"))


def study(model, body, path="study.toml"):
    """A study on an .fmu (a path) or a model file (``file = ...`` lines)."""
    head = f'[model]\nfmu = "{model}"\n' if str(model).endswith(".fmu") else model
    return parse_study(head + textwrap.dedent(body), path)


def generated(sensitivities='"all"'):
    return (f'[model]\nfile = "{DOUBLE_SLIDER}"\nvariant = "lagrange-pd"\n'
            f"sensitivities = {sensitivities}\n")


POPT = """
[[stage]]
name = "popt"
type = "popt"
"""


def problems(spec, **kw):
    """The lines of the StudyFileError check_study raises (the file's name stripped)."""
    with pytest.raises(StudyFileError) as exc:
        check_study(spec, **kw)
    text = str(exc.value)
    lines = text.splitlines()
    if len(lines) == 1:
        return [text.split(": ", 1)[1]]
    assert lines[0].startswith(f"{spec.path}: {len(lines) - 1} problems")
    return [line.strip().split(": ", 1)[1] for line in lines[1:]]


# ---- names ------------------------------------------------------------------------------

@pytest.mark.parametrize("fmu_from", ["fmu", "model file"])
def test_a_misspelt_design_variable_suggests_the_closest_parameter(slider_fmu, fmu_from):
    model = slider_fmu if fmu_from == "fmu" else generated()
    label = f"{SLIDER}.fmu" if fmu_from == "fmu" else SLIDER
    spec = study(model, "[design]\nKpp = {}\nL = {}\n" + POPT)
    assert problems(spec) == [f"[design] 'Kpp' is not a parameter of {label}; did you mean "
                              f"'Kp'?"]


def test_a_misspelt_fixed_parameter_suggests_the_closest_one(slider_fmu):
    spec = study(slider_fmu, "[design]\nL = {}\n[fixed]\nmb = 0.5\ncc = 1.0\n" + POPT)
    assert problems(spec) == [f"[fixed] 'cc' is not a parameter of {SLIDER}.fmu; did you "
                              f"mean 'c'?"]


def test_a_name_with_nothing_close_lists_the_design_variables(slider_fmu):
    (line,) = problems(study(slider_fmu, "[design]\nspring_rate = {}\n" + POPT))
    assert line == (f"[design] 'spring_rate' is not a parameter of {SLIDER}.fmu (its design "
                    f"variables: L, k, c, Kp, Kd)")


def test_misspelt_outputs_of_metrics_report_and_constraints_are_all_listed(slider_fmu):
    spec = study(slider_fmu, """
        [design]
        L = {}
        [metrics]
        peaks = ["uu"]
        [report]
        plots = [{ title = "angle", signals = ["theta", "thetta"] }]
        [[constraint]]
        name = "torque"
        kind = "peak"
        output = "u_"
        upper = 100.0
        """ + POPT)
    assert problems(spec) == [
        f"[metrics] peaks: 'uu' is not a variable of {SLIDER}.fmu; did you mean 'u'?",
        f"[report] plots item 1 ('angle'): 'thetta' is not a variable of {SLIDER}.fmu; did "
        f"you mean 'theta'?",
        f"[[constraint]] 'torque': output 'u_' is not a variable of {SLIDER}.fmu; did you "
        f"mean 'u'?"]


def test_a_misspelt_cost_and_variation_are_refused(slider_fmu):
    spec = study(slider_fmu, """
        [design]
        L = {}
        [cost]
        output = "JJ"
        [metrics.variability]
        integrand = { squared_error = ["v1", "v1d"] }
        variations = { LL = 0.01 }
        """ + POPT)
    assert problems(spec) == [
        f"[cost] output: 'JJ' is not a variable of {SLIDER}.fmu; did you mean 'J'?",
        f"[metrics.variability] variations: 'LL' is not a parameter of {SLIDER}.fmu; did you "
        f"mean 'L'?"]


# ---- sensitivity outputs ------------------------------------------------------------------

SOPT_ON_L = """
[design]
L = {}
k = {}
[[stage]]
name = "popt"
type = "popt"
[[stage]]
name = "sopt"
type = "sopt"
reference = "popt"
signals = [["theta", "L"]]
"""


def test_a_later_sopt_without_its_sensitivity_outputs_is_refused_before_generation(tmp_path):
    spec = study(generated('["k"]'), SOPT_ON_L)
    lines = []
    out = tmp_path / "out"
    with pytest.raises(StudyFileError) as exc:
        run_study(spec, out, log=lines.append)
    assert str(exc.value) == (
        f"study.toml: [[stage]] 'sopt': needs d(theta)/d(L) (its signals), which "
        f"{SLIDER}_sens_k will not have: [model] sensitivities = [\"k\"] leaves out 'L' "
        f"(add it, or \"all\")")
    # nothing ran: no FMU generated, no simulation, no stage, no folder left
    assert lines == [] and not out.exists()
    # the same study on every sensitivity passes, its P-opt's gradients exact
    report = check_study(study(generated(), SOPT_ON_L))
    assert report.planned and report.fmu == SLIDER and report.notes == []


def test_an_fmu_without_the_sensitivities_of_a_signal_names_them(build_fmu):
    nosens = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "none").path
    (line,) = problems(study(nosens, SOPT_ON_L))
    assert line == (f"[[stage]] 'sopt': needs d(theta)/d(L) (its signals), which "
                    f"{SLIDER}_nosens.fmu does not have (an FMU generated with the "
                    f"sensitivities of 'L' has them)")


def test_a_misspelt_signal_names_its_output_or_parameter(slider_fmu):
    spec = study(slider_fmu, SOPT_ON_L.replace('[["theta", "L"]]',
                                               '[["theta", "LL"], ["thta", "L"]]'))
    assert problems(spec) == [
        f"[[stage]] 'sopt': d(theta)/d(LL) differentiates by 'LL', which is not a parameter "
        f"of {SLIDER}.fmu; did you mean 'L'?",
        f"[[stage]] 'sopt': d(thta)/d(L) reads 'thta', which is not a variable of "
        f"{SLIDER}.fmu; did you mean 'theta'?"]


def test_exact_gradients_need_the_cost_sensitivities_auto_notes_finite_differences():
    body = "[design]\nL = {}\nk = {}\n" + POPT
    exact = study(generated('["k"]'), "[optimizer]\ngradients = \"exact\"\n" + body)
    (line,) = problems(exact)
    assert line.startswith("[[stage]] 'popt': needs d(J)/d(L) for exact gradients")
    assert "leaves out 'L'" in line
    notes = []
    report = check_study(study(generated('["k"]'), body), log=notes.append)
    assert notes == report.notes == [f"popt: gradients by finite differences: "
                                     f"{SLIDER}_sens_k has no d(J)/d(L) (gradients = \"auto\")"]


def test_a_misspelt_sensitivity_selection_is_refused():
    (line,) = problems(study(generated('["k", "Kpp"]'), "[design]\nk = {}\n" + POPT))
    assert line.startswith(f"[model] sensitivities: 'Kpp' is not a design variable of "
                           f"{SLIDER}_sens_k; did you mean 'Kp'?")


def test_a_sampling_stage_on_a_lean_fmu_has_no_sensitivity_outputs():
    body = """
        [design]
        L = {}
        [[stage]]
        name = "popt"
        type = "popt"
        [[stage]]
        name = "around"
        type = "sampling"
        box = { L = 0.01 }
        sampling = { samples = 4, outputs = ["theta", "d(theta)/d(L)"] }
        """
    (line,) = problems(study(generated(), body))
    assert line.startswith("[[stage]] 'around' sampling outputs: needs d(theta)/d(L), which "
                           f"{SLIDER}_nosens will not have: the stage runs on a lean FMU")
    check_study(study(generated() + "lean = false\n", body))      # the study's FMU has it


# ---- bounds and starts ------------------------------------------------------------------

def test_a_design_variable_without_bounds_is_refused_where_a_stage_optimises_it(oscillator):
    spec = study(oscillator, "[design]\nc = { start = 0.5 }\nk = { start = 4.0 }\n"
                             "[cost]\noutput = \"J\"\n" + POPT.replace(
                                 'type = "popt"', 'type = "popt"\ndesign = ["c"]'))
    # k is not optimised by any stage: it needs no bounds
    assert problems(spec) == ["[design] 'c' needs finite bounds (optimised by 'popt'): "
                              "oscillator.fmu declares [-inf, inf]; give lower and upper"]


def test_bounds_outside_the_fmu_log_scaling_and_start_are_checked(slider_fmu):
    spec = study(slider_fmu, """
        [design]
        L = { upper = 9.0 }
        k = { lower = 0.0, log = true }
        Kp = { start = 1e6 }
        """ + POPT)
    lines = problems(spec)
    assert lines[0] == (f"[design] 'L': bounds [0.25, 9] leave {SLIDER}.fmu's range "
                        f"[0.25, 2.5]")
    assert lines[1].startswith("[design] 'k': log = true needs positive bounds")
    assert lines[2].startswith("[design] 'Kp': the start 1e+06 is outside the bounds") and \
        "'popt' start(s) from the nominal design" in lines[2]
    assert len(lines) == 3


# ---- studies that pass ------------------------------------------------------------------

@pytest.mark.parametrize("path", sorted(glob.glob(str(ROOT / "studies" / "*.toml")))
                         + [str(ROOT / "examples" / "cart_pole" / "cart_pole.toml")],
                         ids=lambda p: p.rsplit("/", 1)[-1])
def test_the_shipped_studies_pass(path):
    report = check_study(load_study(path))
    assert report.planned and report.notes == []


def test_a_shipped_study_passes_on_its_fmu_given_by_fmu(slider_fmu):
    spec = load_study(ROOT / "studies" / "double_slider.toml")
    report = check_study(spec, fmu=slider_fmu)
    assert report.fmu == f"{SLIDER}.fmu" and not report.planned


# ---- the command line --------------------------------------------------------------------

def test_codesign_study_check_lists_the_problems_and_writes_nothing(tmp_path, capsys):
    good = tmp_path / "good.toml"
    good.write_text(generated() + textwrap.dedent(SOPT_ON_L))
    out = tmp_path / "out"
    assert codesign_main(["study", str(good), "--check", "--output-dir", str(out)]) == 0
    stdout, _ = capsys.readouterr()
    assert stdout.strip().endswith("no problems")
    assert f"2 stage(s) checked against {SLIDER} (planned from the model file" in stdout
    assert not out.exists()
    bad = tmp_path / "bad.toml"
    bad.write_text(good.read_text().replace('sensitivities = "all"', 'sensitivities = ["k"]')
                   .replace("L = {}", "L = {}\nKpp = {}"))
    assert codesign_main(["study", str(bad), "--check", "--output-dir", str(out)]) == 2
    _, stderr = capsys.readouterr()
    first, *lines = stderr.strip().splitlines()
    assert first == (f"codesign: error: {bad}: 2 problems (checked against {SLIDER}_sens_k "
                     f"before running anything):")
    assert [line.split(": ", 1)[1].split(" ", 2)[:2] for line in lines] == [
        ["[design]", "'Kpp'"], ["[[stage]]", "'sopt':"]]
    assert not out.exists()


def test_a_function_the_file_names_must_be_importable(slider_fmu, tmp_path):
    hook = tmp_path / "hooks.py"
    hook.write_text("def stable(design):\n    return None\n")
    spec = study(slider_fmu, """
        [design]
        L = {}
        [[screen]]
        name = "stable"
        function = "hooks.py:stabel"
        """ + POPT, tmp_path / "study.toml")
    (line,) = problems(spec)
    assert line == "[[screen]] 'stable': 'hooks.py:stabel': hooks.py has no function 'stabel'"
