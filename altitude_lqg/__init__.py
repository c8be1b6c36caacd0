"""Robust LQG/LTR altitude control for a quadrocopter (Rhein & Messnarz), as a ROS 2 package.

The control math (model, design, robustness, controller, sensors, simulation, identification)
imports no rclpy; the ROS 2 nodes in :mod:`altitude_lqg.nodes` are thin wrappers around it.
"""


def _version() -> str:
    """The version package.xml states (its one place): beside a source checkout, else the installed metadata."""
    from pathlib import Path

    manifest = Path(__file__).resolve().parent.parent / "package.xml"
    if manifest.is_file():
        import xml.etree.ElementTree as ET

        return ET.parse(manifest).getroot().findtext("version", "").strip()
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("altitude_lqg")
    except PackageNotFoundError:
        return "unknown"


__version__ = _version()

from altitude_lqg import _compat  # noqa: E402  (the 0.1.0 module paths, deprecated)

_compat.install()
