"""The README is a front door and docs/*.md the rooms behind it: every page is reachable from the README, opens
with its own contents, every relative link and anchor resolves, and no page copies a measured result.

Measured results live only in the files the suites and benchmarks write (results/<scale>/*.md, results/bench/*.json);
a page links to them. A copied win rate with its interval, a dated measurement or a copied speed goes stale the
day the suite is run again, so the pages may not hold one (docs/PROTOCOL.md, the rule book, is left to its own
test, tests/test_protocol_doc.py).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = REPO / "docs"
PROTOCOL = DOCS / "PROTOCOL.md"
README_MAX_LINES = 250

FENCE = re.compile(r"^\s*(`{3,}|~{3,})")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")  # a link or an image: [text](target)
EXPLICIT_ANCHOR = re.compile(r"<a\s+(?:id|name)=\"([^\"]+)\"")
# What a copied measurement looks like: a rate with its interval ("17.3 [11.1, 26.6]"), a date ("2026-12-21"),
# a speed that is not a target ("612,000 game-steps/s"; a target reads "≥ 500,000 game-steps/s").
SPEED_UNITS = r"(?:game-steps|team steps|steps|games|decisions)/s\b"
MEASUREMENTS = {
    "a rate with its interval": re.compile(r"(?<![\w.,])\d+(?:\.\d+)?%?\s+\[-?\d+(?:\.\d+)?%?,\s*-?\d+(?:\.\d+)?%?\]"),
    "a dated measurement": re.compile(r"\b20\d\d-[01]\d(?:-[0-3]\d)?\b"),
    "a measured speed": re.compile(r"(?<![≥≤<>~] )(?<![≥≤<>~\d,.])\b\d[\d,.]*\s*(?:M\s+)?" + SPEED_UNITS),
}


def pages() -> list[Path]:
    """The pages behind the README: every docs/*.md but the protocol."""
    return sorted(p for p in DOCS.glob("*.md") if p != PROTOCOL)


def prose_lines(text: str) -> Iterator[tuple[int, str]]:
    """(line number, line) of the lines outside fenced code blocks."""
    fence = ""
    for number, line in enumerate(text.splitlines(), start=1):
        opening = FENCE.match(line)
        if opening:
            if not fence:
                fence = opening[1]
                continue
            if opening[1].startswith(fence) and not line.strip()[len(opening[1]) :].strip():
                fence = ""
                continue
        if not fence:
            yield number, line


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped (hyphens and underscores kept), spaces to -."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def headings(path: Path) -> list[tuple[int, str]]:
    """(level, text) of the page's headings, in order."""
    out = []
    for _, line in prose_lines(path.read_text(encoding="utf-8")):
        match = HEADING.match(line)
        if match:
            out.append((len(match[1]), match[2]))
    return out


def anchors(path: Path) -> set[str]:
    """Every anchor a link may name in `path`: its headings' (numbered -1, -2 when repeated) and explicit ones."""
    found: set[str] = set()
    counts: dict[str, int] = {}
    for _, text in headings(path):
        base = slug(text)
        n = counts.get(base, 0)
        found.add(base if n == 0 else f"{base}-{n}")
        counts[base] = n + 1
    found |= set(EXPLICIT_ANCHOR.findall(path.read_text(encoding="utf-8")))
    return found


def links(path: Path) -> Iterator[tuple[int, str]]:
    """(line number, target) of every Markdown link and image outside code blocks."""
    for number, line in prose_lines(path.read_text(encoding="utf-8")):
        for match in LINK.finditer(line):
            yield number, match[1]


def where(path: Path, number: int) -> str:
    return f"{path.relative_to(REPO)}:{number}"


def test_the_readme_is_a_front_door():
    lines = README.read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines; move detail to a page under docs/"


def test_every_page_is_linked_from_the_readme():
    targets = {(README.parent / t.split("#")[0]).resolve() for _, t in links(README) if not re.match(r"\w+:", t)}
    unlinked = [p.name for p in [*pages(), PROTOCOL] if p.resolve() not in targets]
    assert not unlinked, f"docs pages the README does not link: {unlinked}"


@pytest.mark.parametrize("page", pages(), ids=lambda p: p.name)
def test_each_page_opens_with_its_contents(page: Path):
    """A title, then (before the first section) a list linking every section of the page, in the page's order."""
    text = page.read_text(encoding="utf-8")
    found = headings(page)
    assert found and found[0][0] == 1, f"{page.name}: the first heading must be the page's title (# ...)"
    assert [level for level, _ in found].count(1) == 1, f"{page.name}: one title only"
    sections = [slug(t) for level, t in found if level == 2]
    assert sections, f"{page.name}: no sections"
    first_section = next(n for n, line in prose_lines(text) if line.startswith("## "))
    listed = [
        target[1:]
        for number, target in links(page)
        if number < first_section and target.startswith("#")
    ]  # fmt: skip
    assert listed == sections, f"{page.name}: the contents list {listed}, the sections are {sections}"


@pytest.mark.parametrize("path", [README, *pages(), PROTOCOL], ids=lambda p: p.name)
def test_every_relative_link_resolves(path: Path):
    broken = []
    for number, target in links(path):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:, ...
            continue
        file_part, _, anchor = target.partition("#")
        file = (path.parent / file_part).resolve() if file_part else path
        if not file.exists():
            broken.append(f"{where(path, number)}: {target} (no such file)")
        elif anchor and file.suffix == ".md" and anchor not in anchors(file):
            broken.append(f"{where(path, number)}: {target} (no such anchor in {file.name})")
        elif not file.is_relative_to(REPO):
            broken.append(f"{where(path, number)}: {target} (outside the repository)")
    assert not broken, "broken links:\n" + "\n".join(broken)


@pytest.mark.parametrize("path", [README, *pages()], ids=lambda p: p.name)
def test_no_page_copies_a_measured_result(path: Path):
    """Link the generated file (results/<scale>/*.md, results/bench/*.json) instead of copying its numbers."""
    copied = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        for what, pattern in MEASUREMENTS.items():
            for match in pattern.finditer(line):
                copied.append(f"{where(path, number)}: {what}: {match[0]!r}")
    assert not copied, "measured results copied into the docs (link the generated file instead):\n" + "\n".join(copied)


def test_the_patterns_catch_what_they_are_for():
    """The measurement patterns find copied figures and leave targets, budgets and the paper's numbers alone."""
    caught = ["17.3 [11.1, 26.6]", "won 13.4% [11.4, 15.7]", "on 2026-12-21", "612,000 game-steps/s", "3.48 M games/s"]
    kept = ["≥ 500,000 game-steps/s", "71.3 ± 0.7", "1,000 games each", "[0, 100]", "gamma^(T - t_death)", "< 10 MB"]
    for text in caught:
        assert any(p.search(text) for p in MEASUREMENTS.values()), text
    for text in kept:
        assert not any(p.search(text) for p in MEASUREMENTS.values()), text


def test_slugs_follow_github():
    assert slug("MAGnet's two stages and its graph loss") == "magnets-two-stages-and-its-graph-loss"
    assert slug("Training: `magnet-bench train`") == "training-magnet-bench-train"
    assert slug("The update-to-data ratio") == "the-update-to-data-ratio"
