"""The tutorial (docs/tutorial.md) as a test: its files are the files in
examples/cart_pole/, its commands run as written (the console scripts
`generate-fmu` and `codesign` as `python -m codesign.generator.cli` / `python -m
codesign.optimizer.cli`, so that this checkout is what runs), and what it says it
writes is there and holds up against independent simulations.  What it says about
itself holds too: the number of commands, and that they write only into the
clone's gitignored results/ folder."""
import csv
import json
import os
import re
import shlex
import shutil
import subprocess
import sys

import fmpy
import numpy as np
import pytest

from conftest import ROOT, check_study_report

DOC = ROOT / "docs" / "tutorial.md"
BLOCK = re.compile(r"^```(\w+)([^\n]*)\n(.*?)^```", re.M | re.S)
SCRIPTS = {"generate-fmu": "codesign.generator.cli", "codesign": "codesign.optimizer.cli"}
NUMBERS = {"two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7}


def blocks():
    return [(lang, info.strip(), body) for lang, info, body in BLOCK.findall(DOC.read_text())]


def commands():
    """The command lines of the tutorial's sh blocks, in order, without comments."""
    return [line.split("#", 1)[0].strip() for lang, _, body in blocks() if lang == "sh"
            for line in body.splitlines() if line.split("#", 1)[0].strip()]


def test_the_tutorial_counts_its_commands_right():
    (count,) = re.findall(rf"run\s+({'|'.join(NUMBERS)})\s+commands", DOC.read_text())
    assert NUMBERS[count] == len(commands()), (count, commands())


def test_the_commands_write_only_into_the_ignored_results_folder():
    """Every folder a command writes (--output-dir) is under results/, which the
    repository's .gitignore ignores: running the tutorial in a clone leaves no
    untracked files."""
    assert "/results/" in (ROOT / ".gitignore").read_text().splitlines()
    written = [argv[argv.index("--output-dir") + 1] for argv in map(shlex.split, commands())
               if "--output-dir" in argv]
    assert len(written) == 3
    for folder in written:
        assert folder.startswith("results/"), folder
    for argv in map(shlex.split, commands()):      # what they read is shipped or written
        for arg in argv[1:]:
            if arg.endswith((".py", ".toml", ".fmu")):
                assert arg.startswith(("examples/", "results/")), arg


def test_the_files_shown_are_the_files_shipped():
    shown = {info.split("=", 1)[1]: body for _, info, body in blocks()
             if info.startswith("file=")}
    assert set(shown) == {"examples/cart_pole/cart_pole.py", "examples/cart_pole/cart_pole.toml"}
    for path, body in shown.items():
        assert (ROOT / path).read_text() == body, f"docs/tutorial.md shows another {path}"


@pytest.fixture(scope="module")
def tutorial(tmp_path_factory):
    """Run every command of the tutorial's sh blocks, in order, in a fresh folder."""
    work = tmp_path_factory.mktemp("tutorial")
    shutil.copytree(ROOT / "examples", work / "examples")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    outputs = []
    for line in commands():
        argv = shlex.split(line)
        assert argv[0] in SCRIPTS, f"the tutorial runs {argv[0]!r}"
        proc = subprocess.run([sys.executable, "-m", SCRIPTS[argv[0]], *argv[1:]],
                              cwd=work, env=env, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, (line, proc.stderr)
        outputs.append((line, proc.stdout))
    return work, outputs


@pytest.mark.slow
def test_every_command_ran_and_wrote_what_the_tutorial_says(tutorial):
    work, outputs = tutorial
    assert [line.split()[:2] for line, _ in outputs] == [
        ["generate-fmu", "examples/cart_pole/cart_pole.py"], ["codesign", "simulate"],
        ["codesign", "check"], ["codesign", "study"]]
    fmu = work / "results" / "tutorial" / "fmu" / "cart_pole.fmu"
    assert outputs[0][1].strip() == "results/tutorial/fmu/cart_pole.fmu"
    md = fmpy.read_model_description(str(fmu))
    assert md.numberOfContinuousStates == 30
    for name in ("trajectories.csv", "summary.json", "trajectories.png"):
        assert (work / "results" / "tutorial" / "sim" / name).is_file()
    assert "all within the threshold" in outputs[2][1]
    study = work / "results" / "tutorial" / "study"
    for name in ("results.json", "tables.txt", "trajectories_popt.csv", "trajectories_sopt.csv",
                 "trajectories_topt.csv", "popt.png", "sopt.png", "topt.png", "comparison.png",
                 "pareto.csv", "pareto.png"):
        assert (study / name).is_file(), name
    res = json.loads((study / "results.json").read_text())
    assert list(res) == ["popt", "sopt", "topt", "pareto"]
    check_study_report(study, res)          # the page shows the cart-pole moving at each design
    # every stage and every Pareto point converged, by the project's own check
    assert [res[k]["status"] for k in res] == ["converged"] * 4, [res[k]["message"] for k in res]
    assert all(p["status"] == "converged" for p in res["pareto"]["points"])


def _simulate(fmu, design, outputs):
    """An independent path: fmpy's own CVode through Model Exchange, tight."""
    return fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange", start_values=design,
                             output=outputs, relative_tolerance=1e-11, output_interval=0.01)


@pytest.mark.slow
def test_the_claims_hold_up(tutorial):
    work, _ = tutorial
    study = work / "results" / "tutorial" / "study"
    res = json.loads((study / "results.json").read_text())
    fmu = res["popt"]["study"]["fmu"]
    outs = ["J", "u", "d(th)/d(l)"]
    runs = {k: _simulate(fmu, res[k]["design"], outs) for k in ("popt", "sopt")}
    nominal = _simulate(fmu, {}, outs)
    J = {k: float(r["J"][-1]) for k, r in runs.items()}
    assert J["popt"] == pytest.approx(res["popt"]["cost"], rel=1e-6)
    assert J["popt"] < 0.5 * float(nominal["J"][-1])          # P-opt: a much better design
    assert J["sopt"] <= 1.05 * J["popt"] * (1 + 1e-5)          # S-opt within its cost bound
    peak = {k: float(np.max(np.abs(r["d(th)/d(l)"]))) for k, r in runs.items()}
    assert peak["sopt"] < 0.8 * peak["popt"]                   # ... and less sensitive
    assert res["sopt"]["max_sensitivity"] == pytest.approx(peak["sopt"], rel=1e-3)
    for k in ("popt", "sopt"):                                 # the actuator limit
        assert np.max(np.abs(runs[k]["u"])) <= 8.0 * (1 + 1e-6)
    # the screen's test (an independent eigenvalue computation) passes at the designs
    sys.path.insert(0, str(work / "examples" / "cart_pole"))
    try:
        import cart_pole
        for k in ("popt", "sopt"):
            assert cart_pole.upright_screen(res[k]["design"]) is None
    finally:
        sys.path.pop(0)
    # the tolerance band: the cost at its ends changes by the allowed 0.2 %, no more
    t = res["topt"]
    lo, hi = t["tolerances"]["l"]
    d = t["design"]
    ends = [float(_simulate(fmu, {**d, "l": d["l"] + off}, ["J"])["J"][-1]) for off in (lo, hi)]
    J_nom = float(_simulate(fmu, d, ["J"])["J"][-1])
    changes = [abs(e - J_nom) / J_nom for e in ends]
    assert max(changes) == pytest.approx(0.002, rel=1e-3)
    # the front: every point within its margin, the peak falling as the margin grows
    pts = res["pareto"]["points"]
    values = [p["value"] for p in pts]
    assert all(b < a for a, b in zip(values, values[1:]))
    for p in pts:
        assert p["cost"] <= (1 + p["margin"]) * res["popt"]["cost"] * (1 + 1e-6)
    with open(study / "pareto.csv") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["margin"]) for r in rows] == [p["margin"] for p in pts]


@pytest.mark.slow
def test_the_figures_show_the_data(tutorial):
    """The figures' content, from the functions that draw them: every panel has
    its curves (finite data), a title and axis labels with units."""
    from codesign.optimizer import FMURunner
    from codesign.optimizer.study import load_study
    from codesign.optimizer.study.engine import StudyContext
    from codesign.optimizer.study.plots import comparison_figure, design_figure, pareto_figure
    work, _ = tutorial
    study = work / "results" / "tutorial" / "study"
    res = json.loads((study / "results.json").read_text())
    spec = load_study(work / "examples" / "cart_pole" / "cart_pole.toml")
    with FMURunner(res["popt"]["study"]["fmu"], path="auto") as runner:
        ctx = StudyContext(spec, study, res["popt"]["study"]["fmu"], runner,
                           log=lambda m: None, progress=None)
        ctx.results = res
        tr = ctx.plot_trajectory(res["sopt"]["design"])
        fig = design_figure(ctx, spec.stage("sopt"), tr)
        axes = [a for a in fig.axes if a.get_visible()]
        assert [a.get_title() for a in axes] == [p.title for p in spec.report.plots]
        assert [a.get_ylabel() for a in axes] == ["deg", "m", "N", "rad/m"]
        for a in axes:
            assert a.get_xlabel() == "t [s]" and len(a.lines) == 1
            y = a.lines[0].get_ydata()
            assert np.all(np.isfinite(y)) and np.ptp(y) > 0
        th = axes[0].lines[0].get_ydata()
        assert th[0] == pytest.approx(np.degrees(0.1))           # drawn in degrees
        trajs = {"P-opt": ctx.plot_trajectory(res["popt"]["design"]), "S-opt": tr}
        cmp = comparison_figure(ctx, trajs)
        panels = [a for a in cmp.axes if a.get_visible()]
        assert [a.get_title() for a in panels] == [f"{n}: difference to P-opt"
                                                   for n in spec.report.compare]
        for a in panels:
            diff = a.lines[-1].get_ydata()
            assert np.all(np.isfinite(diff)) and np.max(np.abs(diff)) > 0
        front = pareto_figure(res["pareto"], ctx)
        (ax,) = front.axes
        assert "d(th)/d(l)" in ax.get_ylabel() and "%" in ax.get_xlabel()
        assert len(ax.lines[0].get_xdata()) == len(res["pareto"]["points"])
        assert {t.get_text() for t in ax.get_legend().get_texts()} >= {"P-opt", "S-opt"}
        ctx.close()
