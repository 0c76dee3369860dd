"""The method of a study: IPOPT through the study file, and one clear line when it
cannot be had."""
import math
import textwrap

import pytest

from codesign.optimizer import ipopt_driver
from codesign.optimizer.errors import StudyFileError
from codesign.optimizer.study import load_study, parse_study, run_study
from third_party.build import build_oscillator_fmu, oscillator_study_text

K = 4.0


def study(fmu, method_lines):
    return oscillator_study_text(fmu, K) + textwrap.dedent(method_lines)


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    return build_oscillator_fmu(tmp_path_factory.mktemp("oscillator"))


@pytest.mark.skipif(not ipopt_driver.available(), reason="cyipopt is not installed")
def test_a_study_with_ipopt_reaches_the_closed_form_optimum(oscillator, tmp_path):
    path = tmp_path / "ipopt.toml"
    path.write_text(study(oscillator, "[optimizer]\nmethod = \"IPOPT\"\n"))
    results, *_ = run_study(load_study(path), tmp_path / "out", log=lambda line: None)
    popt = results["popt"]
    assert popt["status"] == "converged" and popt["study"]["method"] == "IPOPT"
    assert popt["design"]["c"] == pytest.approx(math.sqrt(K), rel=1e-5)   # J = c/2k + 1/2c
    assert "Solve_Succeeded" in popt["termination"]["solver_message"]


@pytest.mark.parametrize("where, lines", [
    ("[optimizer]", "[optimizer]\nmethod = \"IPOPT\"\n"),
    ("[[stage]] 'popt'", "method = \"IPOPT\"\n"),
])
def test_ipopt_without_cyipopt_is_one_clear_line_at_load_time(monkeypatch, where, lines):
    monkeypatch.setattr(ipopt_driver, "available", lambda: False)
    text = study("x.fmu", "")
    text = text + lines if where == "[optimizer]" else text.rstrip("\n") + "\n" + lines
    with pytest.raises(StudyFileError) as info:
        parse_study(text, "osc.toml")
    message = str(info.value)
    assert message.startswith(f"osc.toml: {where}: method 'IPOPT' needs cyipopt")
    assert 'pip install "codesign-fmi[ipopt]"' in message and "\n" not in message


def test_an_unknown_method_names_the_allowed_ones():
    with pytest.raises(StudyFileError, match="must be one of 'SLSQP', 'trust-constr', 'IPOPT'"):
        parse_study(study("x.fmu", "[optimizer]\nmethod = \"ipopt\"\n"), "osc.toml")
