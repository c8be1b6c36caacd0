"""The linter as a test, so that `colcon test` runs it beside the tests (ruff: the project's linter, pyproject.toml)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINTED = ("altitude_lqg", "test", "scripts", "benchmarks", "launch")


@pytest.mark.smoke
def test_ruff_is_clean() -> None:
    try:
        import ruff  # noqa: F401
    except ImportError:
        pytest.fail("ruff is not installed: a test dependency (rosdep key python3-ruff-pip, requirements-test.txt)")
    paths = [d for d in LINTED if (ROOT / d).is_dir()]
    assert paths[:1] == ["altitude_lqg"]
    proc = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--no-cache", *paths],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
