"""The repository's text tells the truth about itself: cited files exist, hard dependencies are not
skipped, the README names what was tested."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEXT_FILES = [*ROOT.glob("altitude_lqg/**/*.py"), *ROOT.glob("docs/*.md"), ROOT / "README.md"]


@pytest.mark.smoke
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
    for module in ("synthesis/design.py", "analysis/robustness.py", "identification/identify.py"):
        assert "docs/derivation.md" in (ROOT / "altitude_lqg" / module).read_text(), module


def test_hard_dependencies_are_imported_not_skipped():
    """rclpy, numpy, ... are requirements: a broken install must fail the suite, not skip tests."""
    tests = [p for p in ROOT.glob("test/*.py") if p.name != Path(__file__).name]
    skipping = [p.name for p in tests if "importorskip" in p.read_text()]
    assert skipping == []


def test_setup_refuses_an_old_interpreter_in_one_line(tmp_path):
    """scripts/setup.sh checks the interpreter before pip: a Python 3.10 gets one line naming the versions."""
    fake = tmp_path / "python3.10"
    fake.write_text('#!/bin/sh\ncase "$2" in *platform*) echo 3.10.13;; *) exit 1;; esac\n')
    fake.chmod(0o755)
    env = {**os.environ, "PYTHON": str(fake), "VENV": str(tmp_path / "venv")}
    proc = subprocess.run([str(ROOT / "scripts" / "setup.sh")], capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 2 and proc.stdout == ""
    (line,) = proc.stderr.strip().splitlines()
    assert "3.11 to 3.13" in line and "found 3.10.13" in line and "PYTHON=" in line
    assert not (tmp_path / "venv").exists()


def test_readme_names_the_interpreters_tested():
    text = " ".join((ROOT / "README.md").read_text().split())
    smoke = (ROOT / "scripts" / "smoke_pythons.sh").read_text()
    assert "Python 3.11 to 3.13" in text and "3.10 to" not in text
    assert re.search(r"versions=\(3\.12 3\.13\)", smoke)
    assert "smoke run" in text and "3.12.1" in text and "3.13.0" in text
    assert "./scripts/smoke_pythons.sh" in (ROOT / "scripts" / "test.sh").read_text()


def test_reliability_page_does_not_contradict_its_soak_result():
    text = " ".join((ROOT / "docs" / "reliability.md").read_text().split())
    assert "Last LTR result (30.1 min" in text and "passed (exit 0)" in text
    assert not re.search(r"30 min run[^.]*has not been made", text)
    # the default's published soak is the 30 min run, in the docs and in the README
    assert "Last result on the shipped default (`estimator: fused`): `scripts/soak.py` (30.1 min" in text
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert "30.1 min): passed; hover RMS error median 1.6 cm, max 2.6 cm" in readme


def test_docs_evaluation_holds_what_the_documented_evaluate_command_writes(tmp_path, monkeypatch) -> None:
    """docs/evaluation/* (checked by nothing else): the command docs/results-evaluation.md gives writes
    there, with the paper's loop and the stated seed, source and draws, exactly the files the directory
    holds (evaluation.md and .json from evaluation_cli, the figures from write_figures, gust.png because
    the run has gusts), each non-empty, the PNGs PNGs, and the Markdown shows every figure."""
    import json
    import shlex
    from types import SimpleNamespace

    from altitude_lqg.cli import evaluate as evaluation_cli
    from altitude_lqg.evaluation import figures as evaluation_figures
    doc = (ROOT / "docs" / "results-evaluation.md").read_text()
    (cmd,) = [ln.split("#")[0] for ln in doc.splitlines() if "evaluate" in ln and "--out docs/evaluation" in ln]
    argv = shlex.split(cmd)
    args = evaluation_cli._parser().parse_args(argv[argv.index("evaluate") + 1 :])
    assert args.estimator == "ltr" and args.out == "docs/evaluation" and not args.no_gusts
    data = json.loads((ROOT / "docs" / "evaluation" / "evaluation.json").read_text())
    assert data["config"]["seed"] == 0 and data["config"]["random_draws"] == 1000  # "seed 0, ... 1000 random draws"
    assert data["config"]["sensor"]["name"] == "pressure" and data["gusts"]  # "barometer"; gusts flown
    # the names write_figures gives (each figure function replaced by one that only touches its file)
    for name in ("monte_carlo_figure", "steps_figure", "gust_figure"):
        monkeypatch.setattr(evaluation_figures, name, lambda report, path: (path.touch(), path)[1])
    figures = [p.name for p in evaluation_figures.write_figures(SimpleNamespace(gust_traces=[1]), tmp_path)]
    on_disk = {p.name: p for p in (ROOT / "docs" / "evaluation").iterdir()}
    assert set(on_disk) == {"evaluation.md", "evaluation.json", *figures}
    assert all(p.stat().st_size > 0 for p in on_disk.values())
    assert all(on_disk[f].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in figures)
    md = on_disk["evaluation.md"].read_text()
    assert all(f"]({f})" in md for f in figures)
    assert "docs/evaluation/evaluation.{md,json}" in doc
