"""The animation pages in a real browser: headless Chromium from the system, through Playwright.

Each page is opened from the file system; the tests check that it logs no script error,
seek to given times and check every drawn point of every design:
- the marker's SVG attributes (cx, cy: the world's coordinates) against the trajectory;
- its position on screen (the browser's layout of the marker) against the position the
  trajectory CSV gives, mapped through the SVG's viewBox by the test itself, within 1 pixel;
- the page's own hook, ``codesignPlayer.screenPoint``, against the same.
Pages: a synthetic scene with every element type, the double slider, the loader and the
tutorial's cart-pole (from ``codesign animate``), and a study's report.html (its Pareto
points selectable).  Screenshots are written under pytest's tmp_path (their paths printed).

One browser per session.  The tests skip, saying why, only where no chromium is found
(.ci/run installs it) or Playwright is missing (the test extra has it).
"""
import csv
import importlib.util
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from codesign.optimizer.animate_html import kept_samples
from codesign.optimizer.cli import main
from conftest import DOUBLE_SLIDER, ROOT

_spec = importlib.util.spec_from_file_location(
    "animate_cases", Path(__file__).resolve().parents[1] / "optimizer" / "test_animate.py")
cases = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cases)

LOADER = ROOT / "fmus" / "loader.py"
CART_POLE = ROOT / "examples" / "cart_pole" / "cart_pole.py"
VIEWPORT = {"width": 1000, "height": 1000}
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def chromium_executable():
    """The system's Chromium: $CODESIGN_CHROMIUM, else the first of CHROMIUM_NAMES on PATH."""
    given = os.environ.get("CODESIGN_CHROMIUM")
    if given:
        return given if Path(given).is_file() else None
    return next((shutil.which(n) for n in CHROMIUM_NAMES if shutil.which(n)), None)


@pytest.fixture(scope="session")
def browser():
    path = chromium_executable()
    if path is None:
        pytest.skip("no chromium found on PATH (apt-get install chromium; .ci/run installs it; "
                    "or set CODESIGN_CHROMIUM)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("the Python package playwright is not installed (pip install .[test])")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=path, args=["--no-sandbox"])
        yield b
        b.close()


class Opened:
    """A page opened from a file, with the script errors it logged."""

    def __init__(self, browser, path):
        self.errors = []
        self.page = browser.new_page(viewport=VIEWPORT)
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error"
                     else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(Path(path).resolve().as_uri())
        self.page.wait_for_function("window.codesignPlayer && window.codesignPlayer.ready",
                                    timeout=10000)

    def screenshot(self, path):
        self.page.screenshot(path=str(path), full_page=True)
        print(f"screenshot: {path}")

    def close(self):
        self.page.close()


@pytest.fixture
def opened(browser):
    pages = []

    def open_page(path):
        pages.append(Opened(browser, path))
        return pages[-1]
    yield open_page
    for p in pages:
        p.close()


FRAME_STATE = """(design) => {
  const svg = document.querySelector(".cs-svg");
  const r = svg.getBoundingClientRect();
  const markers = [...document.querySelectorAll(
      '.cs-design[data-design="' + design + '"] .cs-point')].map(function (c) {
    const b = c.getBoundingClientRect();
    return {point: c.dataset.point, cx: Number(c.getAttribute("cx")),
            cy: Number(c.getAttribute("cy")), sx: b.left + b.width / 2,
            sy: b.top + b.height / 2,
            hook: window.codesignPlayer.screenPoint(design, c.dataset.point)};
  });
  return {left: r.left + svg.clientLeft, top: r.top + svg.clientTop, width: svg.clientWidth,
          height: svg.clientHeight, viewBox: svg.getAttribute("viewBox"), markers: markers};
}"""


def to_screen(state, x, y):
    """The screen position of a world point, from the SVG's box and viewBox (meet, centred)."""
    vx, vy, vw, vh = (float(v) for v in state["viewBox"].split())
    s = min(state["width"] / vw, state["height"] / vh)
    ox = state["left"] + (state["width"] - vw * s) / 2
    oy = state["top"] + (state["height"] - vh * s) / 2
    return ox + (x - vx) * s, oy + (-y - vy) * s


def check_frame(opened_page, design, t, expected, pixel=1.0):
    """Seek to t; every marker of a design is where `expected(point)` (x, y) says."""
    page = opened_page.page
    page.evaluate(f"window.codesignPlayer.seek({float(t)!r})")
    state = page.evaluate(FRAME_STATE, design)
    assert state["markers"], f"design {design} draws no point"
    for m in state["markers"]:
        x, y = expected(m["point"])
        size = float(state["viewBox"].split()[2])
        assert m["cx"] == pytest.approx(x, abs=2e-5 * size), (m["point"], t)
        assert m["cy"] == pytest.approx(y, abs=2e-5 * size), (m["point"], t)
        sx, sy = to_screen(state, x, y)
        assert abs(m["sx"] - sx) <= pixel and abs(m["sy"] - sy) <= pixel, (m, sx, sy, t)
        assert abs(m["hook"][0] - sx) <= pixel and abs(m["hook"][1] - sy) <= pixel, (m, t)
    return state


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    data = np.array([[float(v) for v in r] for r in rows[1:]])
    return {h: data[:, k] for k, h in enumerate(rows[0])}


def point_at(visual, columns, row):
    """expected(point) at one row of a trajectory table."""
    def expected(point):
        return tuple(float(columns[c][row]) if isinstance(c, str) else float(c)
                     for c in visual.points[point])
    return expected


def check_against_table(opened_page, visual, design, columns):
    """The first, a middle and the last of the page's kept rows, and a time between rows."""
    n = len(columns["time"])
    keep = kept_samples(n)
    for row in (keep[0], keep[len(keep) // 2], keep[-1]):
        check_frame(opened_page, design, columns["time"][row], point_at(visual, columns, row))
    k0, k1 = keep[len(keep) // 3], keep[len(keep) // 3 + 1]
    t0, t1 = columns["time"][k0], columns["time"][k1]
    t = 0.5 * (t0 + t1)

    def between(point):
        a, b = point_at(visual, columns, k0)(point), point_at(visual, columns, k1)(point)
        return tuple(0.5 * (u + v) for u, v in zip(a, b))
    check_frame(opened_page, design, t, between)


# ---- a synthetic scene: every element type, the envelope, the ghost ----------------------------
def test_the_synthetic_page_draws_every_point_where_its_data_says(opened, tmp_path):
    from codesign.optimizer.animate import write_animation
    scene = cases.synthetic_scene()
    page = opened(write_animation(scene, tmp_path / "synthetic.html"))
    for k, m in enumerate(scene.designs):
        cols = {"time": m.time, **m.columns}
        check_against_table(page, scene.visual, k, cols)
    p = page.page
    assert p.evaluate("document.querySelectorAll('.cs-ghost .cs-el').length") == len(
        scene.visual.elements)
    hull = p.evaluate("document.querySelector('.cs-envelope polygon').getAttribute('points')")
    assert len(hull.split()) >= 3
    # the controls: the slider follows a seek, play advances the time, pause stops it
    p.evaluate("window.codesignPlayer.seek(0.5)")
    assert float(p.eval_on_selector(".cs-time", "e => e.value")) == pytest.approx(0.5)
    p.click(".cs-play")
    p.wait_for_timeout(300)
    p.click(".cs-play")
    assert p.evaluate("window.codesignPlayer.time()") > 0.5
    # a design switched off in the legend is hidden
    p.click(".cs-legend input >> nth=1")
    assert p.evaluate("window.codesignPlayer.visible(1)") is False
    assert p.get_attribute('.cs-design[data-design="1"]', "visibility") == "hidden"
    page.screenshot(tmp_path / "synthetic.png")
    assert page.errors == []


def test_a_matplotlib_frame_of_the_same_json_puts_the_points_where_the_page_does(opened,
                                                                                   tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from codesign.optimizer.animate import write_animation
    from codesign.optimizer.animate_frames import draw_frame
    scene = cases.synthetic_scene()
    page = opened(write_animation(scene, tmp_path / "synthetic.html"))
    fig, ax = plt.subplots()
    t = 0.777
    shown = draw_frame(ax, scene, t)
    plt.close(fig)
    for k, m in enumerate(scene.designs):
        page.page.evaluate(f"window.codesignPlayer.seek({t})")
        for point in scene.visual.points:
            world = page.page.evaluate(f"window.codesignPlayer.worldPoint({k}, {point!r})")
            assert world == pytest.approx(shown[(m.label, point)], abs=1e-4)


# ---- the shipped mechanisms through codesign animate --------------------------------------------
def _plain_fmpy_table(fmu, design, visual, path):
    """The design's visual outputs by plain fmpy on animate's default grid, written as CSV."""
    import fmpy
    from codesign.optimizer.runner import FMURunner
    with FMURunner(fmu) as r:
        stop = r.stop_time_for(design)
    res = fmpy.simulate_fmu(str(fmu), start_values=design, output=visual.variables(),
                            stop_time=stop, output_interval=stop / 400)
    names = ["time"] + visual.variables()
    np.savetxt(path, np.column_stack([res[n] for n in names]), delimiter=",",
               header=",".join(names), comments="", fmt="%.12g")
    return read_csv(path)


@pytest.mark.parametrize("model, variant, sensitivities, designs", [
    (DOUBLE_SLIDER, "lagrange-pd", "all", [{"L": 0.8}, {"L": 1.2, "Kp": 300.0}]),
    (LOADER, "nominal", "none", [{}]),
    (CART_POLE, "state-feedback", "none", [{"l": 0.6}, {"l": 1.0}]),
], ids=["double-slider", "loader", "cart-pole"])
def test_a_mechanism_page_draws_its_points_where_the_csv_says(build_fmu, opened, tmp_path,
                                                              model, variant, sensitivities,
                                                              designs):
    from codesign.optimizer.animate import read_visual
    fmu = cases.visual_fmu(build_fmu(model, variant, sensitivities).path, tmp_path)
    visual = read_visual(fmu)
    out = tmp_path / "motion.html"
    args = ["animate", str(fmu), "--output", str(out)]
    for d in designs:
        if d:
            args += ["--design", ",".join(f"{k}={v:g}" for k, v in d.items())]
    assert main(args) == 0
    page = opened(out)
    for k, d in enumerate(designs):
        table = _plain_fmpy_table(fmu, d, visual, tmp_path / f"trajectory_{k}.csv")
        check_against_table(page, visual, k, table)
    page.screenshot(tmp_path / f"{Path(fmu).stem}.png")
    assert page.errors == []


# ---- a study's report.html ------------------------------------------------------------------------
STUDY = """
[study]
name = "tiny"
title = "tiny double slider"
[model]
fmu = "{fmu}"
[simulation]
relative_tolerance = 1e-7
[design]
L = {{}}
Kp = {{}}
[cost]
output = "J"
[metrics]
sensitivities = [["theta", "L"]]
[[stage]]
name = "popt"
type = "popt"
maxiter = 2
[[stage]]
name = "topt"
type = "topt"
around = "popt"
toleranced = ["L"]
change = 0.002
sampling = {{ samples = 4, method = "grid" }}
[[stage]]
name = "pareto"
type = "pareto"
front = "sensitivity"
reference = "popt"
margins = [0.01, 0.05]
maxiter = 2
[parallel]
workers = 1
"""


@pytest.fixture(scope="module")
def tiny_study(build_fmu, tmp_path_factory):
    from codesign.optimizer.study.engine import run_study
    from codesign.optimizer.study.spec import parse_study
    folder = tmp_path_factory.mktemp("tiny")
    fmu = cases.visual_fmu(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path, folder)
    spec = parse_study(STUDY.format(fmu=fmu.as_posix()), str(folder / "tiny.toml"))
    results, _, files, _ = run_study(spec, folder / "out", log=lambda line: None)
    return folder / "out", results, files


def test_the_report_page_plays_the_study_and_selects_pareto_points(tiny_study, opened, tmp_path):
    from codesign.optimizer.animate import read_visual, VisualDescription
    out, results, files = tiny_study
    assert (out / "report.html") in files and (out / "visual.json") in files
    visual = VisualDescription.parse(__import__("json").loads((out / "visual.json").read_text()))
    page = opened(out / "report.html")
    p = page.page
    assert p.evaluate("window.codesignPlayer.designs") == [
        "P-opt", "T-opt", "pareto 1 %", "pareto 5 %"]
    # the stages' motion is the study's trajectories_<stage>.csv
    check_against_table(page, visual, 0, read_csv(out / "trajectories_popt.csv"))
    topt = read_csv(out / "trajectories_topt.csv")
    check_against_table(page, visual, 1, topt)
    corners = [h for h in topt if h.startswith(visual.variables()[0] + "[")]
    assert len(corners) == 2           # the box's two corners: the envelope
    assert p.evaluate("document.querySelectorAll('.cs-envelope polygon').length") > 0
    # the figures are embedded
    pngs = [f for f in files if f.suffix == ".png"]
    assert p.evaluate("document.querySelectorAll('img[src^=\"data:image/png\"]').length") == len(pngs)
    # a Pareto point: hidden at first, selecting it shows its design values and its motion
    assert p.evaluate("window.codesignPlayer.visible('pareto 5 %')") is False
    p.dispatch_event('.cs-pareto-point[data-label="pareto 5 %"]', "click")
    assert p.evaluate("window.codesignPlayer.visible('pareto 5 %')") is True
    details = p.inner_text(".cs-pareto-details")
    point = next(q for q in results["pareto"]["points"] if q["margin"] == 0.05)
    assert f"{point['design']['L']:.8g}" in details
    page.screenshot(tmp_path / "report.png")
    assert page.errors == []


def test_a_study_on_a_foreign_fmu_says_why_its_page_has_no_animation(build_fmu, tmp_path):
    from codesign.optimizer.study.engine import run_study
    from codesign.optimizer.study.spec import parse_study
    fmu = cases.without_visual(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path,
                               tmp_path / "foreign.fmu")
    text = STUDY.format(fmu=fmu.as_posix()).split("[[stage]]")[0] + (
        '[[stage]]\nname = "popt"\ntype = "popt"\nmaxiter = 1\n')
    spec = parse_study(text, str(tmp_path / "tiny.toml"))
    _, _, files, _ = run_study(spec, tmp_path / "out", log=lambda line: None)
    page = (tmp_path / "out" / "report.html").read_text()
    assert "No animation: foreign.fmu has no visual description" in page
    assert "codesignPlayer" in page and 'class="cs-data"' not in page
    assert not (tmp_path / "out" / "visual.json").exists()
    assert (tmp_path / "out" / "popt.png") in files          # the time plots still work


def test_the_animate_benchmark_prints_its_table(build_fmu, tmp_path):
    import json
    import subprocess
    import sys
    if chromium_executable() is None:
        pytest.skip("no chromium found on PATH (apt-get install chromium)")
    fmu = cases.visual_fmu(build_fmu(LOADER, "nominal", "none").path, tmp_path)
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "animate.py"), "--quick",
                           "--output-dir", str(tmp_path / "bench"), "--fmu", str(fmu)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "page size" in proc.stdout and "first frame" in proc.stdout
    data = json.loads((tmp_path / "bench" / "results.json").read_text())["rows"]
    assert data["page size"]["value"] == pytest.approx(
        (tmp_path / "bench" / "loader.html").stat().st_size / 1e6)
    assert data["first frame"]["value"] > 0
