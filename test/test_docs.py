"""The repository's text tells the truth about itself: cited files exist, hard dependencies are not
skipped, the README names what was tested."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEXT_FILES = [*ROOT.glob("altitude_lqg/**/*.py"), *ROOT.glob("docs/*.md"), ROOT / "README.md"]


def test_every_cited_markdown_file_exists():
    """Docstrings and docs cite pages of this repository only (they once cited a paper-notes.md it lacks)."""
    missing = []
    for path in TEXT_FILES:
        text = path.read_text()
        missing += [f"{path.relative_to(ROOT)} cites {n}" for n in re.findall(r"docs/[\w./-]+\.md", text)
                    if not (ROOT / n).exists()]
        if "paper-notes" in text:
            missing.append(f"{path.relative_to(ROOT)} cites paper-notes (not in the repository)")
    assert missing == []


def test_derivation_page_covers_what_the_docstrings_rely_on():
    text = (ROOT / "docs" / "derivation.md").read_text()
    for heading in ("Model", "Continuous LQG/LTR design", "Discretisation", "Robustness bounds", "identifiability"):
        assert re.search(rf"^## \d\. .*{heading}", text, re.M | re.I), heading
    for module in ("design.py", "robustness.py", "identification.py"):
        assert "docs/derivation.md" in (ROOT / "altitude_lqg" / module).read_text(), module


def test_hard_dependencies_are_imported_not_skipped():
    """rclpy, numpy, ... are requirements: a broken install must fail the suite, not skip tests."""
    tests = [p for p in ROOT.glob("test/*.py") if p.name != Path(__file__).name]
    skipping = [p.name for p in tests if "importorskip" in p.read_text()]
    assert skipping == []
