"""Every ``docs/<file>.md §N`` the code and the README cite points to a section that exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CITATION = re.compile(r"docs/([a-z_]+)\.md §(\d+)(?:\.(\d+))?")


def _sections(doc: Path) -> dict[str, list[str]]:
    """Section number → its lines, for the ``## N.`` and ``### N.M`` headings of ``doc``."""
    sections: dict[str, list[str]] = {}
    current = ""
    for line in doc.read_text(encoding="utf-8").splitlines():
        heading = re.match(r"#{2,3} (\d+(?:\.\d+)?)\.? ", line)
        if heading:
            current = heading.group(1)
            sections[current] = []
        elif current:
            sections[current].append(line)
    return sections


def _cited() -> list[tuple[str, str, str, str | None]]:
    found = []
    for path in [ROOT / "README.md", *ROOT.glob("docs/*.md"), *ROOT.glob("*/**/*.py"), *ROOT.glob("*/**/*.yaml")]:
        if ".venv" in path.parts or ".ci-venv" in path.parts:
            continue
        for match in CITATION.finditer(path.read_text(encoding="utf-8")):
            found.append((str(path.relative_to(ROOT)), match.group(1), match.group(2), match.group(3)))
    return found


def test_every_cited_section_exists():
    cited = _cited()
    assert cited, "no citations found: the pattern is wrong"
    missing = []
    for where, doc, major, minor in cited:
        sections = _sections(ROOT / "docs" / f"{doc}.md")
        number = f"{major}.{minor}" if minor else major
        in_list = minor and any(re.match(rf"{minor}\. ", line) for line in sections.get(major, []))
        if number not in sections and not in_list:
            missing.append(f"{where}: docs/{doc}.md §{number}")
    assert not missing
