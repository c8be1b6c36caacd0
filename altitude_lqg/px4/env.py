"""Environment for processes that need px4_msgs built by ``scripts/build_px4_msgs.sh`` (no rclpy here).

In a ROS workspace px4_msgs comes from ``source install/setup.bash`` and nothing here is needed. In a
pip-only venv the test subset is built into ``<venv>/px4_msgs`` (or ``ALQ_PX4_MSGS_PREFIX``); its
Python package, its libraries (the dynamic loader must find them at start-up: an RPATH alone fails
with "invalid allocator") and its ament index entry must be on the child's paths.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path


def px4_msgs_prefix() -> Path:
    """Install prefix of the px4_msgs subset: $ALQ_PX4_MSGS_PREFIX or <sys.prefix>/px4_msgs."""
    env = os.environ.get("ALQ_PX4_MSGS_PREFIX")
    return Path(env) if env else Path(sys.prefix) / "px4_msgs"


def px4_msgs_built(prefix: Path | None = None) -> bool:
    p = prefix or px4_msgs_prefix()
    return (p / "lib" / "libpx4_msgs__rosidl_generator_c.so").is_file() and any(
        (p / "lib").glob("python3*/site-packages/px4_msgs/__init__.py")
    )


def _prepend(value: str, current: str | None) -> str:
    return value if not current else f"{value}{os.pathsep}{current}"


def px4_env(base: Mapping[str, str] | None = None, prefix: Path | None = None) -> dict[str, str]:
    """``base`` (default: os.environ) with PYTHONPATH, LD_LIBRARY_PATH and AMENT_PREFIX_PATH holding px4_msgs."""
    env = dict(os.environ if base is None else base)
    p = prefix or px4_msgs_prefix()
    site = p / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    env["PYTHONPATH"] = _prepend(str(site), env.get("PYTHONPATH"))
    env["LD_LIBRARY_PATH"] = _prepend(str(p / "lib"), env.get("LD_LIBRARY_PATH"))
    ament = env.get("AMENT_PREFIX_PATH") or sys.prefix
    env["AMENT_PREFIX_PATH"] = _prepend(str(p), ament)
    return env
