"""docs/decisions.md: grouped by topic, every decision under its own number.

The code and the other pages cite decisions by number ("decision 46"), and the
site gives each the anchor ``decision-N`` from its list's numbering
(docs/conf.py), so a decision must be shown with the number it is written with:
in Markdown only a list's first number counts, so two decisions whose numbers do
not follow must be in separate lists.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DECISIONS = ROOT / "docs" / "decisions.md"
ITEM = re.compile(r"^(\d+)\. ")
#: A decision longer than this is a diary of measurements: those go to BENCHMARKS.md.
MAX_ENTRY_LINES = 20


def parse(text: str) -> tuple[list[list[int]], dict[int, str], dict[int, int]]:
    """The numbered lists of a Markdown page as their written numbers (a list ends
    at a line that is neither an item, indented, nor blank), the heading each
    decision sits under, and each decision's length in lines."""
    lists: list[list[int]] = []
    heading, under, length = "", {}, {}
    current: list[int] | None = None
    for line in text.splitlines():
        item = ITEM.match(line)
        if item:
            number = int(item.group(1))
            if current is None:
                current = []
                lists.append(current)
            current.append(number)
            under[number], length[number] = heading, 1
        elif line.startswith(" ") and current is not None:
            length[current[-1]] += 1
        elif line.strip():
            current = None
            if line.startswith("## "):
                heading = line[3:]
    return lists, under, length


def test_every_decision_is_shown_with_its_own_number_once():
    lists, _, _ = parse(DECISIONS.read_text(encoding="utf-8"))
    written = [number for numbers in lists for number in numbers]
    assert sorted(written) == list(range(1, len(written) + 1))
    shown_otherwise = [numbers for numbers in lists
                       if numbers != list(range(numbers[0], numbers[0] + len(numbers)))]
    assert not shown_otherwise, f"lists whose numbers do not follow: {shown_otherwise}"


def test_the_decisions_are_grouped_by_topic():
    _, under, _ = parse(DECISIONS.read_text(encoding="utf-8"))
    outside = sorted(number for number, heading in under.items() if not heading)
    assert not outside, f"decisions before the first topic: {outside}"
    assert len(set(under.values())) >= 8


def test_no_decision_is_a_diary_of_measurements():
    _, _, length = parse(DECISIONS.read_text(encoding="utf-8"))
    long = {number: lines for number, lines in length.items() if lines > MAX_ENTRY_LINES}
    assert not long, f"decisions over {MAX_ENTRY_LINES} lines (lines): {long}"


def test_every_cited_decision_exists():
    _, under, _ = parse(DECISIONS.read_text(encoding="utf-8"))
    sources = [*ROOT.glob("src/sparselqg/**/*.py"), *ROOT.glob("docs/*.md"),
               ROOT / "README.md", ROOT / "BENCHMARKS.md"]
    cited = {(path.relative_to(ROOT).as_posix(), int(number))
             for path in sources
             for number in re.findall(r"\b[Dd]ecisions? (\d+)\b", path.read_text("utf-8"))}
    missing = sorted((path, number) for path, number in cited if number not in under)
    assert not missing, f"citations of decisions that do not exist: {missing}"
