"""The docs stand alone: no references to sheets or issue numbers a user cannot see, and
every relative Markdown link (file and #section) of README.md and docs/ resolves."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]
CODE = sorted((ROOT / "adp_ti").rglob("*.py")) + sorted((ROOT / "kernels").rglob("*.py"))
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))

INTERNAL = re.compile(r"MODEL\.md|ARCHITECTURE\.md|\.\./shared/|\bissues? \d|\(issue|issue-\d|§")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


@pytest.mark.parametrize("path", DOCS + NOTEBOOKS, ids=_rel)
def test_docs_cite_nothing_internal(path):
    bad = [f"{_rel(path)}:{n}: {line.strip()[:90]}"
           for n, line in enumerate(path.read_text().splitlines(), 1) if INTERNAL.search(line)]
    assert not bad, "\n".join(bad)


def test_code_docstrings_cite_no_internal_sheet():
    bad = [f"{_rel(p)}:{n}" for p in CODE
           for n, line in enumerate(p.read_text().splitlines(), 1)
           if re.search(r"MODEL\.md|ARCHITECTURE\.md|\bissue \d", line)]
    assert not bad, bad


def _anchors(md: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens,
    repeats numbered."""
    seen: dict[str, int] = {}
    out = set()
    in_code = False
    for line in md.read_text().splitlines():
        if line.startswith("```"):
            in_code = not in_code
        m = re.match(r"#{1,6} (.+)", line)
        if in_code or not m:
            continue
        slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
        k = seen.get(slug, 0)
        seen[slug] = k + 1
        out.add(slug if k == 0 else f"{slug}-{k}")
    return out


def test_the_slug_rule():
    assert re.sub(r"[^\w\- ]", "", "unit cost and pass rate".lower()).replace(" ", "-") == \
        "unit-cost-and-pass-rate"


@pytest.mark.parametrize("path", DOCS, ids=_rel)
def test_relative_links_resolve(path):
    bad = []
    for target in LINK.findall(path.read_text()):
        if re.match(r"[a-z]+:", target) or target.startswith("<"):
            continue  # http(s), mailto
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{target}: no such section in {dest.name}")
    assert not bad, bad


def test_model_page_has_the_sections_the_docs_link_to():
    a = _anchors(ROOT / "docs" / "model.md")
    for s in ("frames-grid-and-poses", "motion-primitives", "feasibility-along-a-primitive",
              "the-suspension-equilibrium", "the-eight-costs", "unit-cost-and-pass-rate",
              "the-search", "task-mode-weights"):
        assert s in a, s
