"""ament_python package: `colcon build` installs lib/altitude_lqg/<exe>; `pip install .` gives `altitude-lqg`."""

import xml.etree.ElementTree as ET
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "altitude_lqg"
# package.xml is the one place of the version (and the URLs): colcon, rosdep and bloom read it, setup.py follows
MANIFEST = ET.parse(Path(__file__).resolve().parent / "package.xml").getroot()
VERSION = MANIFEST.findtext("version", "").strip()
URLS = {u.get("type", "website"): (u.text or "").strip() for u in MANIFEST.findall("url")}

# Each command is both a `ros2 run altitude_lqg <name>` executable and `altitude-lqg <name>`.
COMMANDS = {
    "design": "altitude_lqg.cli.design:main",
    "controller": "altitude_lqg.nodes.controller_node:main",
    "plant_simulator": "altitude_lqg.nodes.simulator_node:main",
    "record": "altitude_lqg.nodes.recorder_node:main",
    "replay": "altitude_lqg.nodes.replay_node:main",
    "demo": "altitude_lqg.demo.run:main",
    "identify": "altitude_lqg.cli.identify:main",
    "evaluate": "altitude_lqg.cli.evaluate:main",
    "px4_bridge": "altitude_lqg.nodes.px4_bridge_node:main",
    "report": "altitude_lqg.cli.report:main",
}

setup(
    name=PACKAGE,
    version=VERSION,
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml", "LICENSE", "CHANGELOG.rst"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
        ("share/" + PACKAGE + "/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="altitude_lqg maintainers",
    maintainer_email="maintainers@altitude-lqg.org",
    description="Robust LQG/LTR altitude controller for a quadrocopter, with ROS 2 nodes",
    license="Apache-2.0",
    url=URLS.get("website", ""),
    project_urls={k.capitalize(): v for k, v in URLS.items() if k != "website"},
    python_requires=">=3.11",
    # colcon test runs pytest for a package with a pytest test dependency (extras_require: ROS 2's template)
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [f"{name} = {target}" for name, target in COMMANDS.items()]
        + ["altitude-lqg = altitude_lqg.cli:main"],
    },
)
