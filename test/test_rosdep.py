"""package.xml's rosdep keys: each one resolves on Ubuntu noble for Jazzy, every third-party import is declared,
and the README's rosdep step runs (the real rosdep, offline, on the recorded copy of ros/rosdistro's entries).

``test/rosdep/`` holds the entries of ros/rosdistro the package uses (``rosdep/python.yaml``, the
``jazzy`` index entry and the releasing repositories of ``jazzy/distribution.yaml``; the commit is in each
file's header); ``rosdep/altitude_lqg.yaml`` is the package's own source for the key ros/rosdistro lacks.
"""

from __future__ import annotations

import ast
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from catkin_pkg.package import parse_package

ROOT = Path(__file__).resolve().parent.parent
RECORDED = ROOT / "test" / "rosdep"
OWN_SOURCE = ROOT / "rosdep" / "altitude_lqg.yaml"
PLATFORM = ("ubuntu", "noble")

# third-party module -> its rosdep key (a ROS package's key is its name)
MODULE_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "PIL": "python3-pil",
    "control": "python-control-pip",
    "rosbags": "python3-rosbags-pip",
    "pyulog": "python3-pyulog-pip",
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
    "catkin_pkg": "python3-catkin-pkg",
    "ruff": "python3-ruff-pip",
}
# what the tests run as programs, beside what they import
TEST_PROGRAM_KEYS = {
    "ruff": "python3-ruff-pip",
    "colcon": "python3-colcon-common-extensions",
    "rosdep": "python3-rosdep",
}


def _manifest(condition_env: dict[str, str] | None = None):
    pkg = parse_package(str(ROOT / "package.xml"))
    pkg.evaluate_conditions({"ALQ_WITH_PX4": "", **(condition_env or {})})
    return pkg


def _names(deps) -> set[str]:
    return {d.name for d in deps if d.evaluated_condition is not False}


def _recorded_rules() -> dict[str, object]:
    rules = yaml.safe_load((RECORDED / "python.yaml").read_text())
    own = yaml.safe_load(OWN_SOURCE.read_text())
    assert not set(rules) & set(own), "the package's own source repeats a ros/rosdistro key"
    return {**rules, **own}


def _released_packages() -> dict[str, str]:
    """ROS package -> its Jazzy release repository (the releasing repositories of the recorded copy)."""
    dist = yaml.safe_load((RECORDED / "jazzy" / "distribution.yaml").read_text())
    assert PLATFORM[1] in dist["release_platforms"][PLATFORM[0]]
    out = {}
    for repo, entry in dist["repositories"].items():
        release = entry.get("release")
        if release and release.get("version"):
            for name in release.get("packages", [repo]):
                out[name] = repo
    return out


def _resolves_on_noble(rule: object) -> bool:
    entry = rule.get(PLATFORM[0]) if isinstance(rule, dict) else None
    if isinstance(entry, dict) and PLATFORM[1] in entry:
        entry = entry[PLATFORM[1]]
    elif isinstance(entry, dict) and "*" in entry:
        entry = entry["*"]
    if isinstance(entry, list):
        return bool(entry)
    return isinstance(entry, dict) and any(isinstance(v, dict) and v.get("packages") for v in entry.values())


@pytest.mark.smoke
def test_every_key_is_a_recorded_rosdep_key_that_resolves_on_noble() -> None:
    pkg = _manifest()
    keys = _names(pkg.exec_depends + pkg.build_depends + pkg.test_depends + pkg.buildtool_depends)
    rules, released = _recorded_rules(), _released_packages()
    unknown = sorted(k for k in keys if k not in rules and k not in released)
    assert not unknown, f"package.xml names keys that are no rosdep keys: {unknown}"
    assert not [k for k in keys if k in rules and not _resolves_on_noble(rules[k])]
    # the copy is of the entries the package uses, no more
    assert set(rules) <= keys, sorted(set(rules) - keys)
    assert {r for k, r in released.items() if k in keys} == {
        "ament_index", "common_interfaces", "rcl_interfaces", "rclpy", "launch", "launch_ros"
    }
    # px4_msgs only with ALQ_WITH_PX4=1, and then from the workspace (it has no release in Jazzy)
    assert "px4_msgs" not in keys and "px4_msgs" in _names(_manifest({"ALQ_WITH_PX4": "1"}).exec_depends)
    assert "px4_msgs" not in released


def _third_party_imports(*dirs: str) -> dict[str, set[str]]:
    """Top-level modules imported by the files under ``dirs`` that are neither stdlib nor this package."""
    local = {p.stem for p in (ROOT / "test").glob("*.py")} | {p.name for p in (ROOT / "test").iterdir() if p.is_dir()}
    out: dict[str, set[str]] = {}
    for d in dirs:
        for f in (ROOT / d).rglob("*.py"):
            for node in ast.walk(ast.parse(f.read_text(), str(f))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top not in sys.stdlib_module_names and top != "altitude_lqg" and top not in local:
                        out.setdefault(top, set()).add(str(f.relative_to(ROOT)))
    return out


@pytest.mark.smoke
def test_every_third_party_import_is_declared() -> None:
    pkg = _manifest({"ALQ_WITH_PX4": "1"})
    run = _names(pkg.exec_depends)
    test = _names(pkg.test_depends) | run
    released = _released_packages()
    for dirs, declared, kind in ((("altitude_lqg", "launch"), run, "exec_depend"), (("test",), test, "test_depend")):
        imports = _third_party_imports(*dirs)
        if kind == "exec_depend":
            assert {"pyulog", "launch_ros"} <= set(imports)  # the scan sees imports inside functions, launch/
        for module, files in sorted(imports.items()):
            key = MODULE_KEYS.get(module, module)
            assert key in declared, f"{module} (imported by {sorted(files)[0]}) needs <{kind}>{key}</{kind}>"
            assert key in MODULE_KEYS.values() or key in released or key == "px4_msgs", f"no key known for {module}"
    for program, key in TEST_PROGRAM_KEYS.items():
        assert key in test, f"the tests run {program}: <test_depend>{key}</test_depend>"


def _readme_rosdep_lines() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## In a ROS 2 Jazzy workspace", 1)[1].split("\n## ", 1)[0]
    block = [line[4:] for line in section.splitlines() if line.startswith("    ") and not line.strip().startswith("#")]
    lines = [line.split(" #", 1)[0].strip() for line in block if "rosdep" in line.split(" #", 1)[0]]
    assert [line.split()[0] for line in lines][:2] == ["sudo", "echo"], lines
    return lines


def test_readme_rosdep_step_resolves_every_key_on_noble(tmp_path: Path) -> None:
    """The README's rosdep lines as written, with the machine's paths moved into tmp_path: ``rosdep init``'s
    default sources stand for the recorded copy, and ``install`` simulates on ubuntu:noble."""
    rosdep = Path(sys.executable).parent / "rosdep"
    assert rosdep.is_file(), "rosdep is a test requirement (requirements-test.txt)"
    home = tmp_path / "home"
    ws = home / "ws"
    src = ws / "src" / "altitude_lqg"
    listed = subprocess.run(  # the checkout as a clone gives it (test/px4_msgs/package.xml inside it too)
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT, capture_output=True,
        timeout=60, check=True,
    ).stdout.decode()
    for name in (f for f in listed.split("\0") if f and (ROOT / f).is_file()):
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, src / name)
    sources = tmp_path / "sources.list.d"
    env = {
        **os.environ,
        "HOME": str(home),
        "ROS_HOME": str(tmp_path / "ros_home"),
        "ROSDEP_SOURCE_PATH": str(sources),
        "ROSDISTRO_INDEX_URL": (RECORDED / "index-v4.yaml").as_uri(),
        "PATH": f"{rosdep.parent}{os.pathsep}{os.environ.get('PATH', '')}",
    }
    outputs = []
    for line in _readme_rosdep_lines():
        if line.startswith("sudo rosdep init"):
            sources.mkdir()  # what init writes: the default sources, here the recorded ros/rosdistro entries
            (sources / "20-default.list").write_text(f"yaml {(RECORDED / 'python.yaml').as_uri()}\n")
            continue
        cmd = line.replace("/etc/ros/rosdep/sources.list.d", str(sources)).replace("sudo ", "")
        if " rosdep install " in f" {cmd} ":
            cmd += f" --os {':'.join(PLATFORM)} --simulate"
        proc = subprocess.run(["bash", "-c", cmd], cwd=home, env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"{cmd}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
        outputs.append(proc.stdout)
    assert re.search(r"Hit file://\S+/ws/src/altitude_lqg/rosdep/altitude_lqg\.yaml", outputs[1]), outputs[1]
    assert "apt-get install -y ros-jazzy-rclpy" in outputs[-1], outputs[-1]
    # every key package.xml names (build, exec and test) resolves to a package on noble
    keys = subprocess.run(
        [str(rosdep), "keys", "--from-paths", "ws/src", "--ignore-src"],
        cwd=home, env=env, capture_output=True, text=True, timeout=120, check=True,
    ).stdout.split()
    pkg = _manifest()
    assert set(keys) == _names(pkg.exec_depends + pkg.test_depends), keys
    proc = subprocess.run(
        [str(rosdep), "resolve", *keys, "--os", ":".join(PLATFORM), "--rosdistro", "jazzy"],
        cwd=home, env=env, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0 and "ERROR" not in proc.stderr, proc.stderr
    resolved = dict(re.findall(r"#ROSDEP\[(\S+)\]\n#(\w+)\n", proc.stdout))
    assert set(resolved) == set(keys), proc.stdout
    assert resolved["python3-pyulog-pip"] == resolved["python-control-pip"] == "pip" and resolved["rclpy"] == "apt"
    echo = next(line for line in _readme_rosdep_lines() if line.startswith("echo"))
    assert shlex.split(echo)[1] == "yaml file://$HOME/ws/src/altitude_lqg/rosdep/altitude_lqg.yaml"
