"""The README stays short (<= 200 lines) and every relative link in it and in docs/*.md leads somewhere: the file
exists, and a ``#anchor`` names a heading of that file (GitHub's anchor rules). Links inside code blocks and
to web addresses are not checked."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)


def prose(text: str) -> str:
    """The page without its fenced code blocks and inline code spans."""
    return re.sub(r"`[^`\n]*`", "", FENCE.sub("", text))


def anchors(path: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation other than ``-`` and ``_`` dropped, spaces to ``-``;
    a repeated heading gets ``-1``, ``-2``, ..."""
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", path.read_text()).splitlines():
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        slug = re.sub(r"[^\w\- ]", "", m.group(1).replace("`", "").lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def relative_links(path: Path) -> list[str]:
    return [t for t in LINK.findall(prose(path.read_text())) if not re.match(r"[a-z][a-z0-9+.-]*:", t)]


def test_readme_fits_on_a_screen_or_two():
    n = len((ROOT / "README.md").read_text().splitlines())
    assert n <= 200, f"README.md has {n} lines (at most 200: move detail to a docs/ page)"


def test_the_pages_have_links_to_check():
    assert len(PAGES) > 1 and all(relative_links(p) for p in PAGES[:1])  # the README links its pages


def test_every_docs_page_is_reachable_from_the_readme():
    linked = {(ROOT / t.split("#")[0]).resolve() for t in relative_links(ROOT / "README.md") if t.split("#")[0]}
    unlinked = [p.name for p in PAGES[1:] if p.resolve() not in linked]
    assert not unlinked, f"docs pages no README link leads to: {unlinked}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_point_to_files_and_headings_that_exist(page):
    broken = []
    for target in relative_links(page):
        file_part, _, anchor = target.partition("#")
        dest = (page.parent / file_part).resolve() if file_part else page
        if not dest.exists():
            broken.append(f"{target}: no such file")
        elif anchor and (dest.suffix != ".md" or anchor not in anchors(dest)):
            broken.append(f"{target}: no heading #{anchor} in {dest.name}")
    assert not broken, f"{page.name}: " + "; ".join(broken)


def test_anchor_and_link_rules(tmp_path):
    page = tmp_path / "probe.md"
    page.write_text("# Evaluation speed, round by round\n## `gazegrasp demo`\n## Notes\n## Notes\n"
                    "```\n# not a heading\n[in code](nowhere.md)\n```\nsee [a](b.md#c), ![img](d.png), "
                    "[web](https://x.org) and `[code](span.md)`\n")
    assert anchors(page) == {"evaluation-speed-round-by-round", "gazegrasp-demo", "notes", "notes-1"}
    assert relative_links(page) == ["b.md#c", "d.png"]
