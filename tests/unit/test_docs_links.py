"""The README and docs/ link only to pages and headings that exist in the repository.

Every relative Markdown link ``[text](path#anchor)`` in README.md and
docs/*.md must name a file of the repository (resolved from the page that
links it, never outside the repository), and an anchor must be a heading of
that page as GitHub slugs it (lower case, punctuation dropped, spaces to
hyphens).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def slug(heading: str) -> str:
    """GitHub's anchor for a Markdown heading."""
    text = re.sub(r"[`*]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """Every heading anchor of ``page`` (code blocks skipped)."""
    found: set[str] = set()
    in_code = False
    for line in page.read_text().splitlines():
        if line.startswith("```"):
            in_code = not in_code
            continue
        if not in_code and line.startswith("#"):
            found.add(slug(line.lstrip("#")))
    return found


def links(page: Path) -> list[str]:
    """The relative link targets of ``page`` outside code blocks."""
    out: list[str] = []
    in_code = False
    for line in page.read_text().splitlines():
        if line.startswith("```"):
            in_code = not in_code
            continue
        if in_code:
            continue
        for target in LINK.findall(line):
            if not re.match(r"^[a-z]+:", target):
                out.append(target)
    return out


def test_slug_follows_github() -> None:
    assert slug(" The nonlinear airframe (JSBSim)") == "the-nonlinear-airframe-jsbsim"
    assert slug(" `tools/bench_scale.py`: 3 to 250") == "toolsbench_scalepy-3-to-250"
    assert slug(" `mavform web`: the map in the browser") == "mavform-web-the-map-in-the-browser"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_resolves(page: Path) -> None:
    broken: list[str] = []
    for target in links(page):
        path_part, _, anchor = target.partition("#")
        dest = (page.parent / path_part).resolve() if path_part else page
        if ROOT not in (dest, *dest.parents):
            broken.append(f"{target}: outside the repository")
        elif not dest.exists():
            broken.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading #{anchor}")
    assert not broken, broken
