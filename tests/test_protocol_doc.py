"""The protocol document is the only place code comments point to: no pointer leaves the repository, and every
`PROTOCOL.md#<anchor>` a source file cites is an anchor that docs/PROTOCOL.md defines."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROTOCOL = ROOT / "docs" / "PROTOCOL.md"
SOURCES = ("magnet", "baselines", "suites", "tests")

# Built from pieces so that this file does not match its own patterns.
_MD = "." + "md"
OUTSIDE = [
    re.compile(re.escape(name))
    for name in (
        "agents" + _MD,
        "pommerman-rules" + _MD,
        "simple-agent" + _MD,
        "design" + _MD,
        "paper-results" + _MD,
        "shared" + "/spec",
        "shared" + "/conformance",
    )
]
CITATION = re.compile(r"PROTOCOL\.md#([A-Za-z0-9_-]+)")
ANCHOR = re.compile(r"<a id=\"([A-Za-z0-9_-]+)\"></a>")


def source_files() -> list[Path]:
    files = [ROOT / "Makefile"]
    for folder in SOURCES:
        files += [p for p in sorted((ROOT / folder).rglob("*")) if p.suffix in (".py", ".toml") and p.is_file()]
    return files


def anchors() -> set[str]:
    return set(ANCHOR.findall(PROTOCOL.read_text(encoding="utf-8")))


def test_the_protocol_defines_its_anchors_once():
    found = ANCHOR.findall(PROTOCOL.read_text(encoding="utf-8"))
    assert {"dead-agent-rule", "quirks", "seeds", "learning-gate", "cpu-departures"} <= set(found)
    assert len(found) == len(set(found)), sorted(a for a in found if found.count(a) > 1)


def test_no_source_file_points_outside_the_repository():
    hits = []
    for path in source_files():
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            if any(p.search(line) for p in OUTSIDE):
                hits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not hits, "pointers outside the repository (cite docs/PROTOCOL.md#<anchor>):\n" + "\n".join(hits)


def test_every_cited_anchor_exists():
    known = anchors()
    cited = 0
    missing = []
    for path in source_files():
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            for anchor in CITATION.findall(line):
                cited += 1
                if anchor not in known:
                    missing.append(f"{path.relative_to(ROOT)}:{number}: #{anchor}")
    assert cited > 0  # the comments do cite the protocol
    assert not missing, "anchors cited but not in docs/PROTOCOL.md:\n" + "\n".join(missing)


def test_the_contents_links_resolve():
    text = PROTOCOL.read_text(encoding="utf-8")
    known = anchors()
    links = set(re.findall(r"\]\(#([A-Za-z0-9_-]+)\)", text))
    assert links, "the protocol links its own sections"
    assert links <= known, sorted(links - known)
