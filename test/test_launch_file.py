"""launch/sim.launch.py, loaded with a stub of the launch API (`launch`/`launch_ros` are not installable here).

The stub records what the file declares; the test resolves the substitutions with the default (and
some given) arguments the way `ros2 launch` would, and checks that the executables, parameter files,
parameter names and launch arguments exist in this package.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import pytest
import yaml

from altitude_lqg.cli.commands import COMMANDS
from altitude_lqg.config import params

ROOT = Path(__file__).resolve().parent.parent
LAUNCH_FILE = ROOT / "launch" / "sim.launch.py"


class _Recorded:
    """Base of the stub classes: keeps constructor arguments."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.args = args
        self.kwargs = kwargs


def _stub_modules() -> dict[str, types.ModuleType]:
    """Fake launch, launch.actions, launch.substitutions, launch_ros.{actions,substitutions}."""

    class LaunchDescription(_Recorded):
        @property
        def entities(self) -> list[object]:
            return list(self.args[0]) if self.args else list(self.kwargs.get("initial_entities", []))

    class DeclareLaunchArgument(_Recorded):
        @property
        def name(self) -> str:
            return str(self.args[0])

    class LaunchConfiguration(_Recorded):
        def perform(self, context: object) -> str:
            return str(context.launch_configurations[str(self.args[0])])  # type: ignore[attr-defined]

    class OpaqueFunction(_Recorded):
        pass

    class PathJoinSubstitution(_Recorded):
        pass

    class FindPackageShare(_Recorded):
        pass

    class Node(_Recorded):
        pass

    mods = {name: types.ModuleType(name) for name in ("launch", "launch.actions", "launch.substitutions")}
    mods.update({name: types.ModuleType(name) for name in ("launch_ros", "launch_ros.actions")})
    mods["launch_ros.substitutions"] = types.ModuleType("launch_ros.substitutions")
    mods["launch"].LaunchDescription = LaunchDescription
    mods["launch.actions"].DeclareLaunchArgument = DeclareLaunchArgument
    mods["launch.actions"].OpaqueFunction = OpaqueFunction
    mods["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    mods["launch.substitutions"].PathJoinSubstitution = PathJoinSubstitution
    mods["launch_ros.actions"].Node = Node
    mods["launch_ros.substitutions"].FindPackageShare = FindPackageShare
    return mods


@pytest.fixture()
def description(monkeypatch: pytest.MonkeyPatch):
    mods = _stub_modules()
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location("sim_launch", LAUNCH_FILE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description(), mods


def _resolve(value: object, args: dict[str, object], mods: dict[str, types.ModuleType]) -> object:
    """Evaluate a stub substitution as launch would: configurations from args, shares -> this checkout."""
    if isinstance(value, mods["launch.substitutions"].LaunchConfiguration):
        name = str(value.args[0])
        assert name in args, f"LaunchConfiguration('{name}') is not a declared argument"
        return _resolve(args[name], args, mods)
    if isinstance(value, mods["launch_ros.substitutions"].FindPackageShare):
        assert value.args[0] == "altitude_lqg"
        return str(ROOT)  # setup.py installs config/ and launch/ under share/altitude_lqg as in the checkout
    if isinstance(value, mods["launch.substitutions"].PathJoinSubstitution):
        return str(Path(*[str(_resolve(part, args, mods)) for part in value.args[0]]))
    if isinstance(value, (list, tuple)):
        return "".join(str(_resolve(v, args, mods)) for v in value)
    return value


def _arguments(desc, mods, given: dict[str, str] | None = None) -> dict[str, object]:
    declared = [e for e in desc.entities if isinstance(e, mods["launch.actions"].DeclareLaunchArgument)]
    args: dict[str, object] = {}
    for arg in declared:  # in declaration order, so a default may refer to an earlier argument
        assert arg.kwargs.get("description"), f"launch argument {arg.name} has no description"
        args[arg.name] = (given or {}).get(arg.name, arg.kwargs.get("default_value"))
        args[arg.name] = _resolve(args[arg.name], args, mods)
    return args


def _nodes(desc, mods, args: dict[str, object]) -> list[object]:
    """The Node actions, OpaqueFunctions called as launch calls them (a context holding the arguments)."""
    context = types.SimpleNamespace(launch_configurations=args)
    out = []
    for e in desc.entities:
        if isinstance(e, mods["launch.actions"].OpaqueFunction):
            out += list(e.kwargs["function"](context))
        else:
            out.append(e)
    return [n for n in out if isinstance(n, mods["launch_ros.actions"].Node)]


def _log_level(node, args, mods) -> str:
    """The --log-level a node is given (ros_arguments), resolved."""
    ros = [str(_resolve(a, args, mods)) for a in node.kwargs.get("ros_arguments", [])]
    assert ros[:1] == ["--log-level"] and len(ros) == 2, ros
    return ros[1]


def _node_params(node, args, mods) -> tuple[list[Path], dict[str, object]]:
    files, overrides = [], {}
    for entry in node.kwargs["parameters"]:
        if isinstance(entry, dict):
            overrides.update({k: yaml.safe_load(str(_resolve(v, args, mods))) for k, v in entry.items()})
        else:
            files.append(Path(str(_resolve(entry, args, mods))))
    return files, overrides


def test_declares_the_arguments_of_the_issue(description) -> None:
    desc, mods = description
    args = _arguments(desc, mods)
    for name in ("sensor_source", "plant_draw", "seed", "lockstep", "use_sim_time", "params_file", "log_level"):
        assert name in args
    assert args["sensor_source"] == "pressure" and args["plant_draw"] == "nominal"
    assert args["use_sim_time"] == args["lockstep"] == "false"
    assert args["params_file"] == "" and args["log_level"] == "info"


def test_params_file_and_log_level_reach_both_nodes(description) -> None:
    desc, mods = description
    default = _arguments(desc, mods)
    for node in _nodes(desc, mods, default):
        files, _ = _node_params(node, default, mods)
        assert [f.parent for f in files] == [ROOT / "config"]  # no user file unless given
        assert _log_level(node, default, mods) == "info"
    given = _arguments(desc, mods, {"params_file": "/tmp/mine.yaml", "log_level": "debug"})
    nodes = _nodes(desc, mods, given)
    assert len(nodes) == 2
    for node in nodes:
        files, _ = _node_params(node, given, mods)
        # after the packaged defaults (it overrides them), before the launch arguments' own overrides
        assert files[-1] == Path("/tmp/mine.yaml") and files[0].parent == ROOT / "config"
        entries = node.kwargs["parameters"]
        assert isinstance(entries[-1], dict) and entries[-2] == "/tmp/mine.yaml"
        assert _log_level(node, given, mods) == "debug"


def test_nodes_executables_and_parameter_files_exist(description) -> None:
    desc, mods = description
    args = _arguments(desc, mods, {"sensor_source": "slam", "lockstep": "true", "seed": "7"})
    nodes = _nodes(desc, mods, args)
    by_exe = {n.kwargs["executable"]: n for n in nodes}
    assert set(by_exe) == {"controller", "plant_simulator"}
    assert by_exe["controller"].kwargs["name"] == "altitude_controller"
    setup_text = (ROOT / "setup.py").read_text()
    for exe, node in by_exe.items():
        assert node.kwargs["package"] == "altitude_lqg"
        assert exe in COMMANDS and f'"{exe}":' in setup_text  # a console script, so `ros2 run` finds it
        files, overrides = _node_params(node, args, mods)
        assert files, f"{exe} takes no parameters file from config/"
        declared = params.by_name("controller" if exe == "controller" else "simulator")
        for path in files:
            assert path.parent == ROOT / "config" and path.is_file(), path
            content = yaml.safe_load(path.read_text())
            # a ROS 2 parameters file that applies to this node: {"/**" or node name: {ros__parameters: ...}}
            keys = [k for k in content if k in ("/**", node.kwargs["name"], "/" + node.kwargs["name"])]
            assert keys and "ros__parameters" in content[keys[0]], f"{path} has no section for {node.kwargs['name']}"
        for name in overrides:
            if name != "use_sim_time":  # declared by rclpy itself
                assert name in declared, f"{exe} declares no parameter {name}"
        if exe == "controller":
            assert overrides["use_sim_time"] is True  # follows lockstep unless given
        else:  # the lockstep simulator owns /clock; on sim time its own wall-clock watchdog would never run
            assert "use_sim_time" not in overrides
    ctl_files, ctl = _node_params(by_exe["controller"], args, mods)
    sim_files, sim = _node_params(by_exe["plant_simulator"], args, mods)
    assert ctl["sensor_source"] == "slam" and sim["seed"] == 7 and sim["lockstep"] is True
    assert {p.name for p in ctl_files + sim_files} == {"controller.yaml", "simulator.yaml"}


def test_launch_file_is_installed(description) -> None:
    setup_text = (ROOT / "setup.py").read_text()
    assert 'glob("launch/*.py")' in setup_text and LAUNCH_FILE.name.endswith(".launch.py")


@pytest.mark.ros
def test_nodes_accept_the_launch_parameters(description, tmp_path: Path) -> None:
    """Start both nodes the way `ros2 launch` would: parameters file, then the overrides."""
    from altitude_lqg.core.procs import ProcessSet, command, ros_args

    desc, mods = description
    # a user's parameters file with a section per node, and a log level, as `ros2 launch` passes them
    mine = tmp_path / "mine.yaml"
    mine.write_text(
        "altitude_controller:\n  ros__parameters:\n    source_priority: [gps, pressure]\n"
        "plant_simulator:\n  ros__parameters:\n    initial_altitude_m: 1.5\n"
    )
    args = _arguments(
        desc, mods, {"lockstep": "true", "sensor_source": "slam", "seed": "3", "params_file": str(mine),
                     "log_level": "debug"}
    )
    nodes = _nodes(desc, mods, args)
    # the start-up lines show the user file's values (over config/'s) reached each node
    started = {"plant_simulator": r"plant m=.*z0=1\.50 m", "controller": r"fallback order \['gps', 'pressure'\]"}
    with ProcessSet(tmp_path / "logs") as procs:
        running = []
        for node in nodes:
            files, overrides = _node_params(node, args, mods)
            assert len(files) == 2 and files[1] == mine
            argv = ros_args(overrides, params_file=files[0], node_name=node.kwargs["name"])
            at = argv.index("--params-file") + 2  # the user's file after config/'s, as launch orders them
            argv[at:at] = ["--params-file", str(files[1]), "--log-level", _log_level(node, args, mods)]
            running.append((procs.start(node.kwargs["executable"], command(node.kwargs["executable"], *argv)), node))
        for proc, node in running:
            assert proc.wait_for_log(started[node.kwargs["executable"]], 60), proc.log_text()
            assert proc.wait_for_log(r"\[DEBUG\]", 10), proc.log_text()[-2000:]  # log_level:=debug
        # in lockstep the simulator starts its clock once the controller is there: the pair flies
        sim = next(p for p, n in running if n.kwargs["executable"] == "plant_simulator")
        assert sim.wait_for_log("starting the clock", 60), sim.log_text()
        assert not procs.dead(), [p.log_text() for p in procs.dead()]
        codes = procs.stop_all()
    assert all(code == 0 for code in codes.values()), codes
