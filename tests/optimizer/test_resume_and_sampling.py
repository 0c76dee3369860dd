"""Where a study claims a result, a test that can fail.

- `--resume` keeps a stage only for the same study on the same FMU: after the
  model file changes (another default stiffness, so the regenerated FMU's bytes
  differ) or a ``[model] fmu`` file is replaced, the finished stages are refused;
  an unchanged rerun keeps them (so the refusal is not vacuous).
- A T-opt's samples span the whole band it claims, and the band is the closed
  form's: on the hand-written oscillator J(c) = c / (2k) + 1 / (2c) (a Lyapunov
  equation), around the P-opt design c0 = sqrt(k) the cost rises by `change` at
  c = k (a +- sqrt(a^2 - 1/k)) with a = (1 + change) J(c0).
"""
import json
import math
import shutil
import textwrap

import pytest

from codesign.optimizer.errors import OptimizerError
from codesign.optimizer.study import run_study
from codesign.optimizer.study.spec import parse_study
from third_party.build import build_oscillator_fmu, oscillator_study_text

TINY_MODEL = '''\
"""A damped oscillator whose default stiffness the test changes."""
from codesign.generator import LagrangianModel


def oscillator():
    m = LagrangianModel("tiny_oscillator", stop_time=5.0)
    k = m.design_variable("k", {k}, (1.0, 10.0), unit="N/m")
    c = m.design_variable("c", 0.5, (0.1, 5.0), unit="N*s/m")
    x, dx = m.coordinate("x", initial=1, unit="m")
    m.set_kinetic_energy(dx**2 / 2)
    m.set_potential_energy(k * x**2 / 2)
    m.add_generalized_force(x, -c * dx)
    m.cost("J", x**2)
    return m


VARIANTS = {{"damped": oscillator}}
'''

POPT = """
[design]
c = {}
[simulation]
relative_tolerance = 1e-8
[[stage]]
name = "popt"
type = "popt"
"""


def run(spec, out, **kw):
    lines = []
    results, *_ = run_study(spec, out, log=lines.append, max_iterations=2, workers=1, **kw)
    return results, lines


def test_resume_refuses_the_stages_of_another_fmu_and_keeps_those_of_the_same(tmp_path):
    model = tmp_path / "tiny.py"
    model.write_text(TINY_MODEL.format(k=4.0))
    generated = parse_study('[model]\nfile = "tiny.py"\n' + POPT, tmp_path / "generated.toml")
    out = tmp_path / "generated"
    first, _ = run(generated, out)
    fmu_k4 = tmp_path / "k4.fmu"
    shutil.copyfile(out / "fmu" / "tiny_oscillator.fmu", fmu_k4)

    # the same model again: the stage is kept, as it was
    kept, lines = run(generated, out, resume=True)
    assert any("kept from" in line for line in lines)
    assert kept["popt"]["wall_s"] == first["popt"]["wall_s"]

    # another default k: the same study file, an FMU with other bytes
    model.write_text(TINY_MODEL.format(k=5.0))
    with pytest.raises(OptimizerError, match="hash differs"):
        run(generated, out, resume=True)
    assert json.loads((out / "results.json").read_text())["popt"]["wall_s"] == \
        first["popt"]["wall_s"]                     # refused, not overwritten
    fmu_k5 = out / "fmu" / "tiny_oscillator.fmu"    # the regenerated one
    assert fmu_k5.read_bytes() != fmu_k4.read_bytes()

    # [model] fmu: the same file resumes, replaced bytes are refused
    given = tmp_path / "given.fmu"
    shutil.copyfile(fmu_k4, given)
    on_file = parse_study('[model]\nfmu = "given.fmu"\n' + POPT, tmp_path / "on_file.toml")
    out = tmp_path / "on_file"
    first, _ = run(on_file, out)
    kept, lines = run(on_file, out, resume=True)
    assert any("kept from" in line for line in lines)
    assert kept["popt"]["wall_s"] == first["popt"]["wall_s"]
    shutil.copyfile(fmu_k5, given)
    with pytest.raises(OptimizerError, match="hash differs"):
        run(on_file, out, resume=True)


K = 4.0
CHANGE = 0.002


def J(c):
    """The oscillator's cost over an infinite time (its 20 s differ by e^-40)."""
    return c / (2 * K) + 1 / (2 * c)


@pytest.fixture(scope="module")
def topt(tmp_path_factory):
    folder = tmp_path_factory.mktemp("topt_band")
    fmu = build_oscillator_fmu(folder)
    spec = parse_study(oscillator_study_text(fmu, K) + textwrap.dedent(f"""\
        [[stage]]
        name = "topt"
        type = "topt"
        toleranced = ["c"]
        change = {CHANGE}
        start_band = {{ c = 0.05 }}      # at the minimum of J the slope vanishes
        sampling = {{ samples = 9, method = "grid" }}
        [parallel]
        workers = 1
        """), folder / "band.toml")
    results, *_ = run_study(spec, folder / "out", log=lambda line: None)
    return results["topt"]


def test_the_samples_of_a_topt_span_its_whole_band(topt):
    c0 = topt["design"]["c"]
    lo, hi = topt["tolerances"]["c"]
    sampled = [p["c"] for p in topt["sampling"]["points"]]
    assert len(sampled) == 9
    assert min(sampled) == pytest.approx(c0 + lo, abs=1e-12)
    assert max(sampled) == pytest.approx(c0 + hi, abs=1e-12)
    # and evenly between: the grid's fractions 0, 1/8, ..., 1 of the band
    assert sorted(sampled) == pytest.approx([c0 + lo + (hi - lo) * j / 8 for j in range(9)],
                                            abs=1e-12)
    # the band's ends are where the cost reaches the bound, in the samples too
    ends = [p["relative_cost_change"] for p in topt["sampling"]["points"]
            if p["c"] in (min(sampled), max(sampled))]
    assert ends == pytest.approx([CHANGE, CHANGE], rel=1e-4)


def test_the_band_of_a_topt_is_the_closed_form_band(topt):
    c0 = topt["design"]["c"]
    assert c0 == pytest.approx(math.sqrt(K), rel=1e-5)          # the P-opt minimum
    assert topt["cost_nominal"] == pytest.approx(J(c0), rel=1e-9)
    a = (1 + CHANGE) * J(c0)
    root = math.sqrt(a * a - 1 / K)
    lower, upper = K * (a - root), K * (a + root)               # J(c) = a
    lo, hi = topt["tolerances"]["c"]
    assert c0 + lo == pytest.approx(lower, rel=1e-6)
    assert c0 + hi == pytest.approx(upper, rel=1e-6)
    assert topt["sampling"]["within_bound"]
