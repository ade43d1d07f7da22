"""Relative links in the project's markdown point to files that exist.

Where this sits: outside the data flow; it reads README.md, docs/*.md and docs/journal/*.md as text
(standard library only) and checks that every relative markdown link names a file the repository has.
For README.md and docs/RESULTS.md a ``file.md#anchor`` link must also name a heading of that file
(GitHub's heading slugs). http(s) and mailto links and links to an anchor of the same page are skipped.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# Pages whose links are checked.
PAGES = [
    REPO / "README.md",
    *sorted((REPO / "docs").glob("*.md")),
    *sorted((REPO / "docs" / "journal").glob("*.md")),
]
# Pages whose headings an anchor link is checked against.
ANCHORED = {REPO / "README.md", REPO / "docs" / "RESULTS.md"}

# [text](target) or ![alt](target); the target stops at whitespace or ')'.
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^\s*(```|~~~)")
CODE_SPAN = re.compile(r"`[^`]*`")


def _prose_lines(text: str) -> list[str]:
    """The lines of a markdown text outside fenced code blocks."""
    lines, in_fence = [], False
    for line in text.splitlines():
        if FENCE.match(line):
            in_fence = not in_fence
            continue
        if not in_fence:
            lines.append(line)
    return lines


def heading_slug(heading: str) -> str:
    """GitHub's anchor for a heading's text: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def heading_anchors(path: Path) -> set[str]:
    """Every anchor the headings of a markdown file define (duplicates get -1, -2, ... as on GitHub)."""
    anchors: set[str] = set()
    counts: dict[str, int] = {}
    for line in _prose_lines(path.read_text(encoding="utf-8")):
        match = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not match:
            continue
        slug = heading_slug(match.group(1))
        n = counts.get(slug, 0)
        counts[slug] = n + 1
        anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


def relative_links(path: Path) -> list[tuple[int, str]]:
    """(line number, target) of every relative link in a markdown file, code excluded."""
    found = []
    in_fence = False
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if FENCE.match(line):
            in_fence = not in_fence
            continue
        if in_fence:
            continue
        for target in LINK.findall(CODE_SPAN.sub("", line)):
            if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) or target.startswith("#"):
                continue  # http(s), mailto, ...; or an anchor on the same page
            found.append((number, target))
    return found


def broken_links(pages: list[Path] = PAGES, repo: Path = REPO) -> list[str]:
    """'page:line: target (why)' for every relative link whose file (or checked anchor) is missing."""
    problems = []
    for page in pages:
        for number, target in relative_links(page):
            file_part, _, anchor = target.partition("#")
            linked = (page.parent / file_part).resolve()
            where = f"{page.relative_to(repo)}:{number}: {target}"
            if not linked.exists():
                problems.append(f"{where} (no such file)")
            elif anchor and linked in ANCHORED and anchor not in heading_anchors(linked):
                problems.append(f"{where} (no heading with anchor #{anchor})")
    return problems


def test_every_relative_markdown_link_points_to_an_existing_file():
    assert broken_links() == []


def test_heading_slug_follows_github():
    assert heading_slug(
        "A tracker with finite memory: the driving filter drives (2026-12-17, from commit 259b169)"
    ) == ("a-tracker-with-finite-memory-the-driving-filter-drives-2026-12-17-from-commit-259b169")
    assert heading_slug("iDBF: does the barrier separate? (issue 4, section 1b)") == (
        "idbf-does-the-barrier-separate-issue-4-section-1b"
    )


def test_a_link_to_a_missing_file_is_reported_and_code_is_skipped(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(
        "[ok](page.md) [web](https://example.org) [here](#top) `[span](gone.md)`\n"
        "```\n[code](gone.md)\n```\n[gone](gone.md#x)\n"
    )
    assert broken_links([page], tmp_path) == ["page.md:5: gone.md#x (no such file)"]
