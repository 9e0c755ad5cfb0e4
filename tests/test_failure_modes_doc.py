"""docs/failure-modes.md: enough distinct cases, and every test it names exists."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "failure-modes.md"
# tests/test_x.py::test_name, optionally followed by a parameter id or a note in brackets.
REFERENCE = re.compile(r"(tests/test_[\w]+\.py)::(test_\w+)")


def _rows() -> list[str]:
    lines = DOC.read_text(encoding="utf-8").splitlines()
    return [line for line in lines if line.startswith("| ") and "---" not in line]


def test_the_table_has_at_least_sixty_distinct_cases():
    rows = [row for row in _rows() if not row.startswith("| bad input or scenario")]
    scenarios = {row.split("|")[1].strip() for row in rows}
    assert len(scenarios) >= 60, len(scenarios)


def test_every_test_named_in_the_table_exists():
    missing = []
    for row in _rows():
        for path, name in REFERENCE.findall(row):
            source = ROOT / path
            if not source.exists() or not re.search(rf"^def {name}\(", source.read_text(encoding="utf-8"), re.M):
                missing.append(f"{path}::{name}")
    assert not missing, missing
    assert sum(len(REFERENCE.findall(row)) for row in _rows()) >= 60  # every row names its test
