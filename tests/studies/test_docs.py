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
