"""Where the packaged data files (config/, launch/) live, in a colcon install, a pip venv or a checkout."""

from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = "altitude_lqg"


def share_dir() -> Path:
    """The package's share directory: a source checkout, the ament index, then the venv prefix."""
    checkout = Path(__file__).resolve().parents[2]  # altitude_lqg/core/paths.py -> the checkout
    if (checkout / "package.xml").is_file() and (checkout / "config").is_dir():
        return checkout
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            return Path(get_package_share_directory(PACKAGE))
        except (PackageNotFoundError, ValueError, LookupError, OSError):
            pass
    except ImportError:
        pass
    return Path(sys.prefix) / "share" / PACKAGE


def config_file(name: str) -> Path:
    """Path of a packaged config file, e.g. ``config_file('plant.yaml')``."""
    return share_dir() / "config" / name
