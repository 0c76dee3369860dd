"""Stage types beyond the shipped studies' use, against closed forms: the
sampling stage and the tolerance front on the hand-written oscillator
(J(c) = c / (2k) + 1 / (2c)), the variability front on the double slider
against its V-opt stage."""
import json
import math
import subprocess
import sys
import textwrap

import pytest

from conftest import DOUBLE_SLIDER, ROOT
from third_party.build import build_oscillator_fmu, oscillator_study_text

K = 4.0


def J(c):
    return c / (2 * K) + 1 / (2 * c)


def run(*args):
    return subprocess.run([sys.executable, "-m", "codesign.optimizer.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=600)


@pytest.fixture(scope="module")
def oscillator_study(tmp_path_factory):
    folder = tmp_path_factory.mktemp("oscillator_stages")
    fmu = build_oscillator_fmu(folder)
    study = folder / "stages.toml"
    study.write_text(oscillator_study_text(fmu, K) + textwrap.dedent(f"""\
        [[stage]]
        name = "around_popt"
        type = "sampling"
        around = "popt"
        box = {{ c = [-0.5, 1.0] }}
        sampling = {{ samples = 7, method = "grid" }}
        [[stage]]
        name = "budget"
        type = "pareto"
        front = "tolerance"
        reference = "popt"
        around = "popt"
        toleranced = ["c"]
        spans = {{ c = 2.0 }}
        start_band = {{ c = 0.2 }}     # P-opt is a minimum of J: no slope at a tiny band
        margins = [0.01, 0.05]
        [parallel]
        workers = 1
        """))
    out = folder / "out"
    proc = run("study", str(study), "--output-dir", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out, json.loads((out / "results.json").read_text())


def test_sampling_stage_gives_the_cost_over_its_box(oscillator_study):
    out, res = oscillator_study
    s = res["around_popt"]
    c0 = res["popt"]["design"]["c"]
    assert s["samples"] == 7 and s["failed"] == 0 and s["box"] == {"c": [-0.5, 1.0]}
    cs = [p["c"] for p in s["points"]]
    assert cs == pytest.approx([c0 - 0.5 + 1.5 * k / 6 for k in range(7)])
    for p in s["points"]:
        assert p["cost"] == pytest.approx(J(p["c"]), rel=1e-6)
    assert s["cost_min"] == pytest.approx(min(J(c) for c in cs), rel=1e-6)
    assert (out / "samples_around_popt.csv").is_file()


def test_tolerance_front_is_the_closed_form_band(oscillator_study):
    """J(c* + d) <= (1 + e) J* for d in [c1 - c*, c2 - c*], the roots of
    c^2 - 4 (1 + e) c + 4 = 0 at k = 4: a band of 4 sqrt(2 e + e^2)."""
    out, res = oscillator_study
    front = res["budget"]
    assert front["front"] == "tolerance" and front["objective"] == "tolerance band"
    for p in front["points"]:
        e = p["margin"]
        lo, hi = p["tolerances"]["c"]
        assert hi - lo == pytest.approx(4 * math.sqrt(2 * e + e * e), rel=1e-4)
        assert p["value"] == pytest.approx(hi - lo)
        c0 = p["design"]["c"]
        assert c0 + hi == pytest.approx(2 * (1 + e) + 2 * math.sqrt((1 + e) ** 2 - 1), rel=1e-4)
    assert (out / "budget.csv").is_file() and (out / "budget.png").is_file()


def test_variability_front_point_is_the_vopt_design(build_fmu, tmp_path):
    fmu = build_fmu(DOUBLE_SLIDER, "lagrange-pd").path
    shipped = (ROOT / "studies" / "double_slider.toml").read_text()
    head, *stages = shipped.split("[[stage]]")
    keep = [s for s in stages if 'type = "popt"' in s or 'type = "vopt"' in s]
    study = tmp_path / "variability_front.toml"
    study.write_text(head + "".join("[[stage]]" + s for s in keep) + textwrap.dedent("""
        [[stage]]
        name = "pareto"
        type = "pareto"
        front = "variability"
        reference = "popt"
        margins = [0.02, 0.05]
        chains = 1
        """))
    proc = run("study", str(study), "--fmu", str(fmu), "--output-dir", str(tmp_path / "out"),
               "--quiet", "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert list(res) == ["popt", "vopt", "pareto"]
    front = res["pareto"]
    assert front["objective"] == "peak variability"
    low, five = front["points"]
    assert five["value"] < low["value"]              # more cost allowed, less variability
    # the 5 % point solves V-opt's problem (warm-started from the 2 % point)
    assert five["value"] == pytest.approx(res["vopt"]["max_variability"], rel=1e-3)
    assert five["cost"] <= 1.05 * res["popt"]["cost"] * (1 + 1e-6)


def test_parallel_cases_and_differences_give_the_serial_numbers(build_fmu):
    """A problem's independent simulations (a tolerance box's cases, the steps
    of finite differences) through a process pool: the same values and
    gradients as one after the other."""
    import numpy as np
    from codesign.optimizer import FMURunner
    from codesign.optimizer import formulations as F
    from codesign.optimizer.parallel import ProcessMap
    fmu = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "none").path
    design = {"L": 0.8, "k": 90.0, "c": 20.0, "Kp": 300.0, "Kd": 40.0}
    with FMURunner(fmu, path="cs-dopri") as runner, ProcessMap(fmu, workers=2) as pool:
        got = []
        for mapper in (None, pool):
            p = F.tolerance_problem(runner, design, ["L", "k"], nominal_cost=0.01,
                                    corners=True, relative_tolerance=1e-9, mapper=mapper)
            p.setup()
            x = p.vector({"lower_L": -0.01, "upper_L": 0.02, "lower_k": -2.0, "upper_k": 1.0})
            point = p.evaluate(x)
            jac = {c.name: p.jacobian(x, c.name) for c in p.constraints}
            got.append((point.values, jac, p.simulations))
        (v0, j0, n0), (v1, j1, n1) = got
        # 8 cases; the 4 ends vary one parameter (2 steps), the 4 corners two (4 steps)
        assert p.gradient_mode == "fd" and n0 == n1 == 8 + 4 * 2 + 4 * 4
        for name in v0:
            assert np.array_equal(v0[name], v1[name]), name
        for name in j0:
            assert np.array_equal(j0[name], j1[name]), name


def test_long_silences_get_progress_lines(tmp_path):
    """During a stage, a line says every heartbeat_s how far it is (here every
    simulation), without the solver's own iteration lines."""
    from codesign.optimizer.study import load_study, run_study
    fmu = build_oscillator_fmu(tmp_path)
    study = tmp_path / "s.toml"
    study.write_text(textwrap.dedent(f"""\
        [model]
        fmu = "{fmu}"
        [design]
        c = {{ lower = 0.2, upper = 10.0, start = 0.5 }}
        [[stage]]
        name = "popt"
        type = "popt"
        """))
    lines = []
    run_study(load_study(study), tmp_path / "out", log=lines.append, progress=None,
              heartbeat_s=0.0)
    beats = [line for line in lines if "simulations so far" in line]
    assert beats and all(line.startswith("  popt: ") for line in beats)
    counts = [int(line.split()[1]) for line in beats]
    assert counts == sorted(counts) and counts[-1] > 5
