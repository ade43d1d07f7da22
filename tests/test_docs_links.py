"""Relative links in the project's markdown point to files that exist, and their anchors to headings.

Where this sits: outside the data flow; it reads README.md, CONTRIBUTING.md, docs/*.md, docs/journal/*.md and
the shipped model cards (policies/*/*/README.md) as text (standard library only) and checks that every
relative markdown link names a file the repository has and, for a ``#anchor`` (on another page or the same
one), a heading of that markdown file (GitHub's heading slugs). http(s) and mailto links are skipped. A model
card is read on the hub, where relative links do not resolve, so it names repository pages as code spans,
`` `docs/RESULTS.md#anchor` ``: those must resolve from the repository root.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CARDS = sorted((REPO / "policies").glob("*/*/README.md"))
# Pages whose links are checked.
PAGES = [
    REPO / "README.md",
    REPO / "CONTRIBUTING.md",
    *sorted((REPO / "docs").glob("*.md")),
    *sorted((REPO / "docs" / "journal").glob("*.md")),
    *CARDS,
]

# [text](target) or ![alt](target); the target stops at whitespace or ')'.
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^\s*(```|~~~)")
CODE_SPAN = re.compile(r"`[^`]*`")
# A repository page named in a code span: `docs/RESULTS.md` or `docs/RESULTS.md#an-anchor`.
PAGE_MENTION = re.compile(r"`((?:docs|policies)/[\w./-]+\.md)(?:#([\w-]+))?`")


def _prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) of a markdown text outside fenced code blocks."""
    lines, in_fence = [], False
    for number, line in enumerate(text.splitlines(), start=1):
        if FENCE.match(line):
            in_fence = not in_fence
            continue
        if not in_fence:
            lines.append((number, line))
    return lines


def heading_slug(heading: str) -> str:
    """GitHub's anchor for a heading's text: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def heading_anchors(path: Path) -> set[str]:
    """Every anchor the headings of a markdown file define (duplicates get -1, -2, ... as on GitHub)."""
    anchors: set[str] = set()
    counts: dict[str, int] = {}
    for _, line in _prose_lines(path.read_text(encoding="utf-8")):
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
    for number, line in _prose_lines(path.read_text(encoding="utf-8")):
        for target in LINK.findall(CODE_SPAN.sub("", line)):
            if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target):
                continue  # http(s), mailto, ...
            found.append((number, target))
    return found


def page_mentions(path: Path) -> list[tuple[int, str]]:
    """(line number, ``page#anchor``) of every repository page a model card names in a code span."""
    found = []
    for number, line in _prose_lines(path.read_text(encoding="utf-8")):
        for page, anchor in PAGE_MENTION.findall(line):
            found.append((number, f"{page}#{anchor}" if anchor else page))
    return found


def _problem(linked: Path, anchor: str, where: str) -> str | None:
    if not linked.exists():
        return f"{where} (no such file)"
    if anchor and linked.suffix == ".md" and anchor not in heading_anchors(linked):
        return f"{where} (no heading with anchor #{anchor})"
    return None


def broken_links(pages: list[Path] = PAGES, repo: Path = REPO, cards: list[Path] = CARDS) -> list[str]:
    """'page:line: target (why)' for every relative link (and card mention) whose file or anchor is missing."""
    problems = []
    for page in pages:
        checks = [(number, target, page.parent) for number, target in relative_links(page)]
        if page in cards:
            checks += [(number, target, repo) for number, target in page_mentions(page)]
        for number, target, base in checks:
            file_part, _, anchor = target.partition("#")
            linked = (base / file_part).resolve() if file_part else page
            problem = _problem(linked, anchor, f"{page.relative_to(repo)}:{number}: {target}")
            if problem:
                problems.append(problem)
    return problems


def test_every_relative_markdown_link_and_anchor_resolves():
    assert broken_links() == []


def test_the_pages_checked_include_the_front_page_the_docs_and_every_model_card():
    names = {page.relative_to(REPO).as_posix() for page in PAGES}
    assert {"README.md", "CONTRIBUTING.md", "docs/concepts.md", "docs/cli.md", "docs/RESULTS.md"} <= names
    assert len(CARDS) >= 6 and all(card.relative_to(REPO).as_posix() in names for card in CARDS)


def test_heading_slug_follows_github():
    assert heading_slug(
        "A tracker with finite memory: the driving filter drives (2026-12-17, from commit 259b169)"
    ) == ("a-tracker-with-finite-memory-the-driving-filter-drives-2026-12-17-from-commit-259b169")
    assert heading_slug("iDBF: does the barrier separate? (issue 4, section 1b)") == (
        "idbf-does-the-barrier-separate-issue-4-section-1b"
    )
    assert heading_slug("`idbf-lr check`") == "idbf-lr-check"


def test_a_missing_file_a_missing_anchor_and_a_cards_dead_mention_are_reported(tmp_path):
    page = tmp_path / "page.md"
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "other.md").write_text("# Other\n## A section\n")
    page.write_text(
        "# Top\n[ok](page.md) [web](https://example.org) [here](#top) `[span](gone.md)`\n"
        "```\n[code](gone.md)\n```\n[gone](gone.md#x)\n"
        "[there](docs/other.md#a-section) [not there](docs/other.md#b-section) [nowhere](#bottom)\n"
        "`docs/other.md#a-section` `docs/other.md#c-section` `docs/gone.md`\n"
    )
    assert broken_links([page], tmp_path, cards=[]) == [
        "page.md:6: gone.md#x (no such file)",
        "page.md:7: docs/other.md#b-section (no heading with anchor #b-section)",
        "page.md:7: #bottom (no heading with anchor #bottom)",
    ]
    assert broken_links([page], tmp_path, cards=[page])[3:] == [
        "page.md:8: docs/other.md#c-section (no heading with anchor #c-section)",
        "page.md:8: docs/gone.md (no such file)",
    ]
