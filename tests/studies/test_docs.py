"""The documentation says what the code does: the study-file reference is the
format's declarations, files shown in the docs are the files shipped, every
relative link leads somewhere, and nothing refers to material a clone of the
repository does not have."""
import re

import pytest

from conftest import ROOT
from codesign.optimizer.study.spec import reference_markdown

DOCS = sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]
BLOCK = re.compile(r"^```(\w+)([^\n]*)\n(.*?)^```", re.M | re.S)
LINK = re.compile(r"\]\(([^)#\s]+)(#[^)]*)?\)")


def test_the_study_file_reference_is_generated_from_the_format():
    text = (ROOT / "docs" / "studies.md").read_text()
    section = text.split("<!-- reference:start -->\n", 1)[1].split("<!-- reference:end -->")[0]
    assert section == reference_markdown(), ("docs/studies.md's reference is out of date: "
                                             "regenerate it from codesign.optimizer.study.spec."
                                             "reference_markdown()")


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_files_shown_are_the_files_shipped(doc):
    for _, info, body in BLOCK.findall(doc.read_text()):
        info = info.strip()
        if info.startswith("file="):
            path = ROOT / info.split("=", 1)[1]
            assert path.is_file() and path.read_text() == body, f"{doc.name} shows another {path}"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_lead_somewhere(doc):
    for target, _ in LINK.findall(doc.read_text()):
        if "://" in target or target.startswith("mailto:"):
            continue
        assert (doc.parent / target).exists(), f"{doc.name} links to {target}, which is missing"


def test_nothing_refers_to_material_outside_the_repository():
    pattern = re.compile(r"(\.\./)?shared/(reference|models|conventions|style|tools)")
    offenders = []
    for path in list(ROOT.glob("**/*.py")) + list(ROOT.glob("**/*.md")) + list(
            ROOT.glob("**/*.toml")):
        if any(part.startswith(".") or part in ("build", "results") for part in
               path.relative_to(ROOT).parts):
            continue
        for k, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if pattern.search(line):
                offenders.append(f"{path.relative_to(ROOT)}:{k}")
    assert not offenders, offenders


def test_the_tutorials_frame_is_built_from_the_fmu(tmp_path):
    """docs/figures/cart_pole_frame.png is what docs/figures/make_figures.py draws
    from the cart-pole's FMU today: rebuilt here, it differs from the shipped
    picture in almost no pixel (a changed drawing, pose or motion moves many), and
    the drawn points are the FMU's own (the pole's length from its parameter)."""
    import importlib.util

    import matplotlib.image as mpimg
    import numpy as np
    spec = importlib.util.spec_from_file_location("make_figures",
                                                  ROOT / "docs" / "figures" / "make_figures.py")
    make_figures = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_figures)
    assert "figures/cart_pole_frame.png" in (ROOT / "docs" / "tutorial.md").read_text()
    path, shown = make_figures.cart_pole_frame(tmp_path, tmp_path / "fmu")
    rebuilt, shipped = mpimg.imread(path), mpimg.imread(ROOT / "docs" / "figures" /
                                                        "cart_pole_frame.png")
    assert rebuilt.shape == shipped.shape
    differing = np.mean(np.any(np.abs(rebuilt - shipped) > 0.1, axis=-1))
    assert differing < 0.005, f"{differing:.2%} of the pixels differ: rerun make_figures.py"
    import fmpy
    points = {p: np.array(xy) for (_, p), xy in shown.items()}
    (fmu,) = (tmp_path / "fmu").glob("*.fmu")
    pole = next(v for v in fmpy.read_model_description(str(fmu)).modelVariables if v.name == "l")
    assert np.linalg.norm(points["tip"] - points["cart"]) == pytest.approx(float(pole.start),
                                                                           rel=1e-9)
