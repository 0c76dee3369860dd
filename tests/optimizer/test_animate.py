"""codesign animate without a browser: the visual description, the scene, the frames, the errors.

- the format is checked key by key (one line naming the key);
- a scene's motion is the FMU's, against plain fmpy at the same design;
- a matplotlib frame puts every point where the trajectory says, rods between their points;
- a GIF has the frames its duration and fps give;
- bad input (a foreign FMU, an empty parameter set, an unknown stage, a results folder
  from another version or without visual columns) gets one clear line.

The FMUs are the session's double slider; where it has no visual description of its own
(a generator without it), `visual_fmu` writes a hand-made one into a copy (the format of
docs/fmu.md), so the player is tested against the contract either way.
"""
import json
import math
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from codesign.optimizer.animate import (AnimationError, DesignMotion, Scene, VisualDescription,
                                        declared_ghost, motion_from_columns, parse_design,
                                        read_visual, scene_from_fmu, scene_from_results,
                                        visual_json, write_animation)
from codesign.optimizer.animate_html import kept_samples, scene_data
from codesign.optimizer.cli import main
from conftest import DOUBLE_SLIDER, ROOT

LOADER = ROOT / "fmus" / "loader.py"
CART_POLE = ROOT / "examples" / "cart_pole" / "cart_pole.py"

# hand-made descriptions on variables the FMUs have without a visual description of their
# own: only the format is tested with them, not the mechanism's geometry
HAND_MADE = {
    "double_slider_lagrange_pd": {
        "points": {"S1": {"x": "x1", "y": 0.0}, "S2": {"x": 0.0, "y": "v1"},
                   "G0": {"x": -0.2, "y": -0.05}, "G1": {"x": 1.5, "y": -0.05}},
        "elements": [{"type": "ground", "points": ["G0", "G1"]},
                     {"type": "rod", "points": ["S1", "S2"], "width": 0.02},
                     {"type": "block", "center": "S1", "angle": 0.0, "width": 0.1,
                      "height": 0.05}, {"type": "circle", "center": "S2", "radius": 0.015},
                     {"type": "spring", "points": ["G0", "S1"]}, {"type": "path", "point": "S2"}]},
    "cart_pole": {
        "points": {"cart": {"x": "x", "y": 0.0}, "tilt": {"x": "x", "y": "th"}},
        "elements": [{"type": "block", "center": "cart", "angle": 0.0, "width": 0.2,
                      "height": 0.1}, {"type": "rod", "points": ["cart", "tilt"], "width": 0.02}]},
    "loader": {
        "points": {f"B{k}": {"x": f"x{k}", "y": f"y{k}"} for k in range(2, 9)},
        "elements": [{"type": "rod", "points": [f"B{k}", f"B{k + 1}"], "width": 0.05}
                     for k in range(2, 8)]
        + [{"type": "polygon", "points": ["B2", "B3", "B5"]}]},
}


def _with_visual(fmu, data, out):
    """A copy of an FMU with `data` as its resources/visual.json, named by the annotation."""
    out = Path(out)
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            content = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                xml = content.decode("utf-8")
                tag = '<Visual file="visual.json" format="codesign-visual" version="1"/>'
                # FMI 2.0 allows one element in a <Tool>: the generator's <Experiment>
                if '<Tool name="codesign-fmi">' in xml:
                    xml = xml.replace("<Experiment>", f"<Experiment>\n        {tag}", 1)
                else:
                    xml = xml.replace("  <ModelVariables>", f'  <VendorAnnotations><Tool '
                                      f'name="codesign-fmi"><Experiment>{tag}</Experiment>'
                                      f'</Tool></VendorAnnotations>\n  <ModelVariables>', 1)
                content = xml.encode("utf-8")
            elif item.filename == "resources/visual.json":
                continue
            dst.writestr(item, content)
        dst.writestr("resources/visual.json", json.dumps(data))
    return out


def without_visual(fmu, out):
    """A copy of an FMU with no visual description (as another tool's FMU would be)."""
    out = Path(out)
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            content = src.read(item.filename)
            if item.filename == "resources/visual.json":
                continue
            if item.filename == "modelDescription.xml":
                xml = content.decode("utf-8")
                lines = [ln for ln in xml.splitlines(keepends=True) if "<Visual " not in ln]
                content = "".join(lines).encode("utf-8")
            dst.writestr(item, content)
    return out


def visual_fmu(fmu, folder):
    """The FMU if it has a visual description, else a copy with the hand-made one."""
    if read_visual(fmu) is not None:
        return Path(fmu)
    stem = Path(fmu).stem
    key = next(k for k in HAND_MADE if stem.startswith(k))
    data = {"format": "codesign-visual", "version": 1, "model": key, "units": "m",
            **HAND_MADE[key]}
    return _with_visual(fmu, data, Path(folder) / f"{stem}_hand_visual.fmu")


def synthetic_visual(declared=None):
    """A double slider drawn by the format's every element type, on named outputs."""
    return VisualDescription.parse({
        "format": "codesign-visual", "version": 1, "model": "synthetic", "units": "m",
        "points": {"W": {"x": -0.3, "y": 0.0}, "A": {"x": "visual.A.x", "y": "visual.A.y"},
                   "B": {"x": "visual.B.x", "y": "visual.B.y"},
                   "C": {"x": "visual.C.x", "y": "visual.C.y"}},
        "elements": [{"type": "ground", "points": ["W", "A"]},
                     {"type": "rod", "points": ["A", "B"], "width": 0.02, "body": "rod"},
                     {"type": "block", "center": "A", "angle": 0.0, "width": 0.1,
                      "height": 0.05},
                     {"type": "block", "center": "B", "angle": "visual.B.angle", "width": 0.05,
                      "height": 0.1},
                     {"type": "circle", "center": "A", "radius": 0.015},
                     {"type": "polygon", "points": ["A", "B", "C"]},
                     {"type": "spring", "points": ["W", "A"]},
                     {"type": "damper", "points": ["W", "B"]},
                     {"type": "path", "point": "C"}],
        **({"declared": declared} if declared else {})})


def synthetic_motion(visual, L, label, n=201, stop=2.0):
    """theta(t) = pi/6 + pi/3 (t/2)^2; A = (L sin theta, 0), B = (0, L cos theta), C = mid."""
    t = np.linspace(0.0, stop, n)
    th = math.pi / 6 + math.pi / 3 * (t / 2) ** 2
    ax, by = L * np.sin(th), L * np.cos(th)
    cols = {"visual.A.x": ax, "visual.A.y": 0 * t, "visual.B.x": 0 * t, "visual.B.y": by,
            "visual.C.x": ax / 2, "visual.C.y": by / 2, "visual.B.angle": th}
    return motion_from_columns(visual, label, {"L": L}, t, cols, "synthetic")


def synthetic_scene():
    """Two designs, a T-opt envelope of two corners and a declared pose away from assembly."""
    visual = synthetic_visual(declared={"A": [0.6, 0.0], "B": [0.0, 0.8]})
    designs = [synthetic_motion(visual, 1.0, "L=1"), synthetic_motion(visual, 1.3, "L=1.3")]
    corners = [synthetic_motion(visual, 0.95, "c-"), synthetic_motion(visual, 1.05, "c+")]
    scene = Scene(visual, designs, title="synthetic", envelope=corners, envelope_design="L=1")
    x0, y0, x1, y1 = scene.bounds()
    scene.ghost = declared_ghost(visual, designs[0], max(x1 - x0, y1 - y0))
    return scene


# ---- the format -----------------------------------------------------------------------------
def _visual_data(**changes):
    data = {"format": "codesign-visual", "version": 1, "model": "m", "units": "m",
            "points": {"A": {"x": "visual.A.x", "y": "visual.A.y"}, "B": {"x": 0.0, "y": 1.0}},
            "elements": [{"type": "rod", "points": ["A", "B"], "width": 0.02}]}
    data.update(changes)
    return data


@pytest.mark.parametrize("changes, needle", [
    ({"format": "other"}, "format is 'other'"),
    ({"version": 2}, "version 2 is not supported"),
    ({"points": {}}, "'points' must be a non-empty object"),
    ({"points": {"A": {"x": "a"}}}, "points.A must be"),
    ({"elements": [{"type": "rod", "points": ["A", "Z"]}]}, "point 'Z' is not in 'points'"),
    ({"elements": [{"type": "wheel", "points": ["A"]}]}, "type 'wheel' is not one of"),
    ({"elements": [{"type": "rod", "points": ["A"]}]}, "names 1 point(s), 2 allowed"),
    ({"elements": [{"type": "circle", "center": "A"}]}, "needs 'radius'"),
    ({"elements": [{"type": "circle", "center": "A", "radius": -1}]}, "must be positive"),
    ({"elements": [{"type": "block", "center": "A", "width": 1, "height": 1, "angle": None}]},
     "angle"),
    ({"declared": {"Q": [0, 0]}}, "declared.Q: no such point"),
    ({"extent": [0, 0, 0, 1]}, "is empty"),
])
def test_a_malformed_description_is_refused_naming_the_key(changes, needle):
    with pytest.raises(AnimationError) as err:
        VisualDescription.parse(_visual_data(**changes), "x.fmu: resources/visual.json")
    message = str(err.value)
    assert needle in message and message.startswith("x.fmu: resources/visual.json")
    assert "\n" not in message


def test_a_description_reads_back_as_it_is_written():
    v = VisualDescription.parse(_visual_data(declared={"A": [0.5, 0.0]}, extent=[0, 0, 1, 1]))
    again = VisualDescription.parse(json.loads(json.dumps(visual_json(v))))
    assert again == v
    assert v.variables() == ["visual.A.x", "visual.A.y"]


@pytest.mark.parametrize("text, needle", [("", "an empty parameter set"),
                                          (" , ", "an empty parameter set"),
                                          ("L", "'L' is not NAME=VALUE"),
                                          ("L=long", "'long' (for L) is not a number")])
def test_a_bad_design_is_refused_in_one_line(text, needle):
    with pytest.raises(AnimationError, match="--design") as err:
        parse_design(text)
    assert needle in str(err.value)


def test_kept_samples_are_rows_of_the_trajectory_with_both_ends():
    for n in (1, 2, 100, 601, 602, 2001):
        keep = kept_samples(n)
        assert keep[0] == 0 and keep[-1] == n - 1 and len(keep) <= 601
        assert np.all(np.diff(keep) > 0)


def test_the_ghost_is_drawn_only_where_the_declared_pose_differs():
    visual = synthetic_visual(declared={"A": [0.5, 0.0], "B": [0.0, math.sqrt(3) / 2]})
    assembled = synthetic_motion(visual, 1.0, "nominal")   # A = (0.5, 0) at t = 0
    assert declared_ghost(visual, assembled, 2.0) is None
    moved = synthetic_visual(declared={"A": [0.6, 0.0], "B": [0.0, math.sqrt(3) / 2]})
    assert declared_ghost(moved, synthetic_motion(moved, 1.0, "n"), 2.0) == {
        "A": (0.6, 0.0), "B": (0.0, math.sqrt(3) / 2)}
    assert declared_ghost(moved, None, 2.0) is None


# ---- the page's data --------------------------------------------------------------------------
def test_the_page_data_holds_each_design_at_its_kept_rows():
    scene = synthetic_scene()
    data = scene_data(scene)
    assert [d["label"] for d in data["designs"]] == ["L=1", "L=1.3"]
    assert len({d["colour"] for d in data["designs"]}) == 2
    for d, m in zip(data["designs"], scene.designs):
        keep = kept_samples(len(m.time))
        assert np.allclose(d["t"], m.time[keep], atol=1e-9)
        ax, _ = m.xy(scene.visual, "A")
        assert np.allclose(d["xy"]["A"][0], ax[keep], atol=1e-4)
        assert d["xy"]["W"] == [[-0.3], [0.0]]          # a fixed point: one number
    assert len(data["envelope"]["corners"]) == 2
    assert data["envelope"]["colour"] == data["designs"][0]["colour"]
    assert data["ghost"] == {"A": [0.6, 0.0], "B": [0.0, 0.8]}


def test_the_page_is_self_contained(tmp_path):
    path = write_animation(synthetic_scene(), tmp_path / "motion.html")
    text = path.read_text()
    assert "<svg" in text and "window.codesignPlayer" in text
    for remote in ("http://", "https://", "src=\"//"):
        assert remote not in text.replace("http://www.w3.org/2000/svg", "")


# ---- matplotlib frames ---------------------------------------------------------------------------
def test_a_matplotlib_frame_draws_every_point_where_the_trajectory_says():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from codesign.optimizer.animate_frames import draw_frame
    scene = synthetic_scene()
    fig, ax = plt.subplots()
    t = 1.2345                              # between output times: linear interpolation
    shown = draw_frame(ax, scene, t)
    th = lambda tt: math.pi / 6 + math.pi / 3 * (tt / 2) ** 2   # noqa: E731
    for m in scene.designs:
        L = m.design["L"]
        # the closed form at the output times around t, interpolated
        k = np.searchsorted(m.time, t)
        t0, t1 = m.time[k - 1], m.time[k]
        w = (t - t0) / (t1 - t0)
        ax_ref = (1 - w) * L * math.sin(th(t0)) + w * L * math.sin(th(t1))
        assert shown[(m.label, "A")] == pytest.approx((ax_ref, 0.0), abs=1e-12)
        markers = next(a for a in ax.lines if a.get_gid() == f"points:{m.label}")
        xs, ys = markers.get_data()
        names = list(scene.visual.points)
        assert xs[names.index("A")] == pytest.approx(ax_ref, abs=1e-12)
        # the rod is a line from A to B
        ref_b = shown[(m.label, "B")]
        assert any(line.get_xydata().shape == (2, 2) and
                   np.allclose(line.get_xydata(), [shown[(m.label, "A")], ref_b])
                   for line in ax.lines)
    plt.close(fig)


def test_a_gif_has_the_frames_of_its_duration_and_fps(tmp_path):
    from PIL import Image
    visual = synthetic_visual()
    scene = Scene(visual, [synthetic_motion(visual, 1.0, "L=1", n=11, stop=0.4)])
    path = write_animation(scene, tmp_path / "motion.gif", fps=5)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 3          # t = 0, 0.2, 0.4
    with pytest.raises(AnimationError, match="not .html, .gif or .mp4"):
        write_animation(scene, tmp_path / "motion.avi")


# ---- real FMUs ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def slider_fmu(build_fmu, tmp_path_factory):
    fmu = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path
    return visual_fmu(fmu, tmp_path_factory.mktemp("visual"))


def test_the_scene_of_an_fmu_is_its_motion_at_each_design(slider_fmu):
    import fmpy
    designs = [{"L": 0.8}, {"L": 1.2, "Kp": 300.0}]
    scene = scene_from_fmu(slider_fmu, designs)
    assert [m.label for m in scene.designs] == ["L=0.8", "L=1.2, Kp=300"]
    names = scene.visual.variables()
    for m, d in zip(scene.designs, designs):
        # plain fmpy, the FMU's own Co-Simulation, on the same output grid
        ref = fmpy.simulate_fmu(str(slider_fmu), start_values=d, output=names, stop_time=2.0,
                                output_interval=2.0 / 400, relative_tolerance=1e-8)
        assert len(ref) == len(m.time)
        for n in names:
            scale = max(1.0, float(np.max(np.abs(ref[n]))))
            assert np.max(np.abs(ref[n] - m.columns[n])) < 1e-5 * scale, n


def test_an_fmu_without_a_visual_description_gets_one_line(slider_fmu, tmp_path, capsys):
    foreign = without_visual(slider_fmu, tmp_path / "foreign.fmu")
    assert read_visual(foreign) is None
    assert main(["animate", str(foreign), "--output", str(tmp_path / "m.html")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "foreign.fmu has no visual description" in err
    assert not (tmp_path / "m.html").exists()
    # its time plots still work
    assert main(["simulate", str(foreign), "--output-dir", str(tmp_path / "sim")]) == 0


@pytest.mark.parametrize("args, needle", [
    (["--design", ""], "an empty parameter set"),
    (["--design", "nosuch=1"], "'nosuch' is not a parameter of"),
    (["--set", "L"], "'L' is not NAME=VALUE"),
    (["--output", "x.avi"], "not .html, .gif or .mp4"),
])
def test_bad_animate_arguments_get_one_line(slider_fmu, tmp_path, capsys, args, needle):
    args = [a.replace("x.avi", str(tmp_path / "x.avi")) for a in args]
    assert main(["animate", str(slider_fmu), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("codesign: error: ") and "\n" not in err and needle in err


def test_animate_writes_the_page_of_several_designs(slider_fmu, tmp_path, capsys):
    out = tmp_path / "motion.html"
    assert main(["animate", str(slider_fmu), "--design", "L=0.8", "--design", "L=1.2,Kp=300",
                 "--output", str(out)]) == 0
    assert "2 design(s) (L=0.8, L=1.2, Kp=300)" in capsys.readouterr().out
    data = json.loads(out.read_text().split('class="cs-data">')[1].split("</script>")[0])
    assert [d["design"]["L"] for d in data["designs"]] == [0.8, 1.2]


# ---- results folders ------------------------------------------------------------------------------
def _results_folder(tmp_path, visual, motion, *, columns=True):
    folder = tmp_path / "study"
    folder.mkdir()
    entry = {"design": motion.design, "cost": 1.0, "status": "converged",
             "study": {"hash": "h", "name": "s", "title": "S", "fmu": "gone.fmu"}}
    (folder / "results.json").write_text(json.dumps({"popt": entry}))
    (folder / "visual.json").write_text(json.dumps(visual_json(visual)))
    names = visual.variables() if columns else visual.variables()[:-1]
    header = ["time"] + names
    rows = np.column_stack([motion.time] + [motion.columns[n] for n in names])
    np.savetxt(folder / "trajectories_popt.csv", rows, delimiter=",", header=",".join(header),
               comments="", fmt="%.12g")
    return folder


def test_a_results_folder_gives_its_stages_motion(tmp_path):
    visual = synthetic_visual()
    motion = synthetic_motion(visual, 1.1, "popt")
    scene = scene_from_results(_results_folder(tmp_path, visual, motion))
    assert [m.label for m in scene.designs] == ["popt"]
    assert np.allclose(scene.designs[0].columns["visual.A.x"], motion.columns["visual.A.x"])


@pytest.mark.parametrize("what, needle", [
    ("no results", "no results.json"),
    ("other version", "not a study's results"),
    ("unknown stage", "--design 'nope': no such stage"),
    ("no visual columns", "has no column 'visual.B.angle'"),
])
def test_a_bad_results_folder_gets_one_line(tmp_path, what, needle):
    visual = synthetic_visual()
    folder = _results_folder(tmp_path, visual, synthetic_motion(visual, 1.0, "popt"),
                             columns=what != "no visual columns")
    stages = None
    if what == "no results":
        (folder / "results.json").unlink()
    elif what == "other version":
        (folder / "results.json").write_text(json.dumps({"popt": {"design": {"L": 1.0}}}))
    elif what == "unknown stage":
        stages = ["nope"]
    with pytest.raises(AnimationError) as err:
        scene_from_results(folder, stages)
    assert needle in str(err.value) and "\n" not in str(err.value)


# ---- every shipped model ----------------------------------------------------------------------------
SHIPPED = [(DOUBLE_SLIDER, "multibody-pd"), (LOADER, "nominal"),
           (ROOT / "fmus" / "four_bar.py", "pd"), (ROOT / "fmus" / "slider_crank.py", "pd"),
           (ROOT / "fmus" / "chain.py", "n2"), (CART_POLE, "state-feedback")]


@pytest.mark.parametrize("model, variant", SHIPPED, ids=[f"{m.stem}-{v}" for m, v in SHIPPED])
def test_every_shipped_model_animates_from_its_own_drawing(build_fmu, tmp_path, model, variant):
    """`codesign animate` on each shipped model's FMU, with the drawing the
    generator wrote (no hand-made one): the page holds every point of the
    drawing, at the FMU's own start, and the mechanism moves."""
    import fmpy
    fmu = build_fmu(model, variant, "none").path
    visual = read_visual(fmu)
    assert visual is not None, f"{fmu.name} has no visual description"
    out = tmp_path / "motion.html"
    assert main(["animate", str(fmu), "--output", str(out)]) == 0
    data = json.loads(out.read_text().split('class="cs-data">')[1].split("</script>")[0])
    (design,) = data["designs"]
    names = visual.variables()
    ref = fmpy.simulate_fmu(str(fmu), output=names, stop_time=1e-9, output_interval=1e-9)
    scene = scene_from_fmu(fmu)
    (motion,) = scene.designs
    for n in names:
        assert motion.columns[n][0] == pytest.approx(ref[n][0], abs=1e-9), n
    moved = max(float(np.ptp(motion.columns[n])) for n in names)
    assert moved > 1e-3, f"nothing in {fmu.name}'s drawing moves ({moved:.2g} m)"
