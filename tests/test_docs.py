"""The product stands alone: its pages link only to files and sections it holds, and nothing
in it points to a design page or folder outside the repository. The README stays the user's
page: short, and no page carries dates or issue numbers (history lives in commit messages)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")
SOURCES = [p for d in ("rig", "sim", "sensors", "replay", "bench", "examples", "tests", "docs")
           for p in (ROOT / d).rglob("*") if p.suffix in {".py", ".md", ".toml", ".json5", ".proto"}]


README_MAX_LINES = 250
HISTORY = re.compile(r"20\d\d-\d\d-\d\d|\bissues? #?\d", re.IGNORECASE)


def _local_links(page: Path, *, anchors: bool = False) -> list[str]:
    """The page's links to files of the repository (``anchors``: with their ``#section``,
    and same-page ``#section`` links as ``page.md#section``)."""
    out = []
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+://", target) or target.startswith("mailto:"):
            continue
        if target.startswith("#"):
            if anchors:
                out.append(page.name + target)
            continue
        out.append(target if anchors else target.split("#", 1)[0])
    return out


def _slugs(page: Path) -> set[str]:
    """The anchors a Markdown renderer (GitHub's rule) gives the page's headings: lower case,
    punctuation dropped, spaces as hyphens, a repeated heading numbered -1, -2, ..."""
    count: dict[str, int] = {}
    slugs: set[str] = set()
    fenced = False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            fenced = not fenced
        m = None if fenced else re.match(r"#{1,6} +(.*?) *#*$", line)
        if m:
            slug = re.sub(r"[^\w\- ]", "", m.group(1).lower()).replace(" ", "-")
            n = count.get(slug, 0)
            count[slug] = n + 1
            slugs.add(f"{slug}-{n}" if n else slug)
    return slugs


def test_the_pages_exist_and_have_links():
    assert (ROOT / "docs" / "design.md").is_file()
    assert sum(len(_local_links(p)) for p in PAGES) > 5     # the check below looks at something


def test_every_local_link_resolves_inside_the_repo():
    broken = []
    for page in PAGES:
        for target in _local_links(page):
            path = (page.parent / target).resolve()
            if not path.exists() or ROOT not in path.parents:
                broken.append(f"{page.relative_to(ROOT)} → {target}")
    assert not broken, broken


def test_nothing_points_outside_the_repo():
    this = Path(__file__).resolve()
    hits = [f"{p.relative_to(ROOT)}: {m.group(0)}" for p in SOURCES if p.resolve() != this
            for m in re.finditer(r"DESIGN\.md|\.\./shared|/work/shared", p.read_text(encoding="utf-8", errors="replace"))]
    assert SOURCES and not hits, hits


def test_every_section_link_names_a_heading_of_its_page():
    links = [(page, t) for page in PAGES for t in _local_links(page, anchors=True) if "#" in t]
    broken = []
    for page, target in links:
        path, anchor = target.split("#", 1)
        file = (page.parent / path).resolve()
        if file.suffix == ".md" and file.is_file() and anchor not in _slugs(file):
            broken.append(f"{page.relative_to(ROOT)} → {target}")
    assert links and not broken, broken


def test_the_readme_is_short():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}): move detail to docs/"


def test_no_page_carries_dates_or_issue_numbers():
    hits = [f"{page.relative_to(ROOT)}:{i}: {line.strip()}" for page in PAGES
            for i, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1) if HISTORY.search(line)]
    assert not hits, hits
