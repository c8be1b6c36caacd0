"""The package builds in a ROS 2 workspace and its executables resolve the way `ros2 run` resolves them."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE_FILES = ["package.xml", "setup.py", "setup.cfg", "resource", "altitude_lqg", "config", "launch"]
EXECUTABLES = ["design", "controller", "plant_simulator", "record", "replay", "demo", "identify", "evaluate"]


def _colcon() -> str:
    exe = Path(sys.executable).parent / "colcon"
    return str(exe) if exe.exists() else (shutil.which("colcon") or "colcon")


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "altitude_lqg"
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy2(path, src / name)
    return ws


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
