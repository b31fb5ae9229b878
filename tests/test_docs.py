"""The product stands alone: its pages link only to files it holds, and nothing in it
points to a design page or folder outside the repository."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")
SOURCES = [p for d in ("rig", "sim", "sensors", "replay", "bench", "examples", "tests", "docs")
           for p in (ROOT / d).rglob("*") if p.suffix in {".py", ".md", ".toml", ".json5", ".proto"}]


def _local_links(page: Path) -> list[str]:
    out = []
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+://", target) or target.startswith(("#", "mailto:")):
            continue
        out.append(target.split("#", 1)[0])
    return out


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
