"""The package builds and tests in a ROS 2 workspace, and its executables resolve the way `ros2 run` resolves them.

The workspace holds the checkout's files as ``git clone`` gives them (tracked and new, not ignored), so
``colcon test`` finds ``test/`` and pytest's configuration; it runs the ``smoke`` subset here (the lint
among it), and the test checks that colcon ran exactly the tests pytest selects for that marker.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _setup_commands() -> list[str]:
    """The keys of setup.py's COMMANDS: each is a console script installed as lib/altitude_lqg/<name>."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "COMMANDS":
            return [ast.literal_eval(k) for k in node.value.keys]  # type: ignore[attr-defined]
    raise AssertionError("setup.py has no COMMANDS")


EXECUTABLES = _setup_commands()


def _checkout_files() -> list[str]:
    """The files a clone of this checkout has (git: tracked and untracked, not ignored)."""
    out = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
        cwd=ROOT, capture_output=True, timeout=60,
    )
    assert out.returncode == 0, f"not a git checkout: {out.stderr.decode()[-500:]}"
    return [f for f in out.stdout.decode().split("\0") if f and (ROOT / f).is_file()]


def _colcon() -> str:
    exe = Path(sys.executable).parent / "colcon"
    return str(exe) if exe.exists() else (shutil.which("colcon") or "colcon")


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "altitude_lqg"
    src.mkdir(parents=True)
    for name in _checkout_files():
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, src / name)
    return ws


def test_every_setup_command_is_checked() -> None:
    from altitude_lqg.cli.commands import COMMANDS

    assert set(EXECUTABLES) == set(COMMANDS) and len(EXECUTABLES) == 10, EXECUTABLES


def _run(cmd: list[str], cwd: Path, env: dict[str, str] | None = None, timeout: float = 300) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, (
        f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    )
    return proc.stdout


def test_colcon_list_sees_ament_python(workspace: Path) -> None:
    out = _run([_colcon(), "list"], workspace)
    assert "altitude_lqg" in out and "(ros.ament_python)" in out, out


@pytest.fixture(scope="module")
def installed(workspace: Path) -> Path:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("AMENT_", "COLCON_"))}
    _run([_colcon(), "build", "--event-handlers", "console_direct-"], workspace, env=env)
    return workspace / "install"


def _sourced_env(install: Path) -> dict[str, str]:
    """The environment `source install/setup.bash` gives."""
    out = subprocess.run(
        ["bash", "-c", f"source {install}/setup.bash && env -0"], capture_output=True, check=True, timeout=60
    ).stdout
    env = dict(item.split("=", 1) for item in out.decode().split("\0") if "=" in item)
    return env


def test_install_layout(installed: Path) -> None:
    share = installed / "altitude_lqg" / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "altitude_lqg").is_file()
    assert (share / "altitude_lqg" / "package.xml").is_file()
    assert (share / "altitude_lqg" / "config" / "plant.yaml").is_file()
    assert (installed / "setup.bash").is_file()


@pytest.mark.parametrize("exe", EXECUTABLES)
def test_ros2_run_resolves_and_runs(installed: Path, exe: str) -> None:
    env = _sourced_env(installed)
    # what `ros2 run altitude_lqg <exe>` does: ament index prefix + lib/<package>/<exe>
    resolve = "from ament_index_python.packages import get_package_prefix; print(get_package_prefix('altitude_lqg'))"
    prefix = Path(_run([sys.executable, "-c", resolve], installed, env=env).strip())
    assert prefix == installed / "altitude_lqg"
    path = prefix / "lib" / "altitude_lqg" / exe
    assert path.is_file(), f"{path} missing; lib has {sorted(p.name for p in path.parent.iterdir())}"
    assert os.access(path, os.X_OK), f"{path} is not executable"
    out = _run([str(path), "--help"], installed, env=env, timeout=120)
    assert "usage" in out.lower(), out


def _junit_cases(xml: Path) -> list[tuple[str, str]]:
    """(test id, outcome) of a pytest junit file."""
    out = []
    for case in ET.parse(xml).getroot().iter("testcase"):
        outcome = next((c.tag for c in case if c.tag in ("failure", "error", "skipped")), "passed")
        out.append((f"{case.get('classname')}::{case.get('name')}", outcome))
    return out


def test_colcon_test_runs_the_package_tests_and_the_linter(installed: Path) -> None:
    """`colcon test` finds the package's tests and runs them: here the smoke subset, which holds the lint."""
    ws = installed.parent
    env = {k: v for k, v in os.environ.items() if not k.startswith(("AMENT_", "COLCON_", "PYTEST_"))}
    _run(
        [_colcon(), "test", "--packages-select", "altitude_lqg", "--event-handlers", "console_direct-",
         "--pytest-args", "-m", "smoke"],
        ws, env=env, timeout=600,
    )
    cases = _junit_cases(ws / "build" / "altitude_lqg" / "pytest.xml")
    # what pytest selects for the marker in the checkout: colcon must have run exactly these
    collected = _run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-m", "smoke", "-p", "no:cacheprovider"],
                     ROOT, env=env)
    expected = [line for line in collected.splitlines() if "::" in line]
    assert len(cases) == len(expected) >= 9, (cases, expected)
    names = {c.split("::")[-1] for c, _ in cases}
    assert {"test_ruff_is_clean", "test_version_lives_in_package_xml_only"} <= names, names
    assert {n.split("::")[-1] for n in expected} == names
    assert [c for c in cases if c[1] != "passed"] == []
    result = subprocess.run(
        [_colcon(), "test-result", "--test-result-base", "build/altitude_lqg", "--verbose"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0 and f"{len(cases)} tests, 0 errors, 0 failures" in result.stdout, result.stdout
