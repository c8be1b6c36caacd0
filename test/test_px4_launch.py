"""launch/px4.launch.py with the launch API stub of test_launch_file: executables, parameters, start-up."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from test_launch_file import _arguments, _log_level, _node_params, _nodes, _stub_modules

from altitude_lqg.cli.commands import COMMANDS
from altitude_lqg.nodes.controller_node import parameter_table
from altitude_lqg.px4.bridge import BRIDGE_PARAMETERS

ROOT = Path(__file__).resolve().parent.parent
LAUNCH_FILE = ROOT / "launch" / "px4.launch.py"


@pytest.fixture()
def description(monkeypatch: pytest.MonkeyPatch):
    mods = _stub_modules()
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location("px4_launch", LAUNCH_FILE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description(), mods


def test_px4_launch_starts_bridge_and_controller_on_px4_altitude(description) -> None:
    desc, mods = description
    args = _arguments(desc, mods, {"thrust_model_factor": "0.3"})
    assert args["engage_on_start"] == "false" and args["horizontal_hold"] == "false"  # nothing unasked
    nodes = {n.kwargs["executable"]: n for n in _nodes(desc, mods, args)}
    assert set(nodes) == {"px4_bridge", "controller"} and all(exe in COMMANDS for exe in nodes)
    _, bridge = _node_params(nodes["px4_bridge"], args, mods)
    _, ctl = _node_params(nodes["controller"], args, mods)
    assert bridge.pop("use_sim_time") is False and ctl.pop("use_sim_time") is False  # rclpy's own parameter
    assert set(bridge) <= {p.name for p in BRIDGE_PARAMETERS} and bridge["thrust_model_factor"] == 0.3
    assert set(ctl) <= {n for n, _, _ in parameter_table()}
    # the controller's px4 source on the bridge's px4/altitude, flown alone
    from altitude_lqg.config.params import defaults

    bridge_out = {p.name: p.default for p in BRIDGE_PARAMETERS}["altitude_topic"]
    assert defaults("controller")["px4_topic"] == bridge_out and "px4_topic" not in ctl
    assert ctl["sensor_source"] == "px4", ctl


def test_px4_launch_takes_use_sim_time_params_file_and_log_level(description) -> None:
    desc, mods = description
    default = _arguments(desc, mods)
    assert (default["use_sim_time"], default["params_file"], default["log_level"]) == ("false", "", "info")
    args = _arguments(desc, mods, {"use_sim_time": "true", "params_file": "/tmp/px4.yaml", "log_level": "warn"})
    nodes = _nodes(desc, mods, args)
    assert len(nodes) == 2
    for node in nodes:
        files, overrides = _node_params(node, args, mods)
        assert files == [Path("/tmp/px4.yaml")] and overrides["use_sim_time"] is True
        assert _log_level(node, args, mods) == "warn"
    assert all(_node_params(n, default, mods)[0] == [] for n in _nodes(desc, mods, default))


def test_px4_launch_namespaces_a_vehicle(description) -> None:
    """Issue 27, item 10: PX4's topic prefix and the vehicle's system id are launch arguments of the bridge."""
    desc, mods = description
    args = _arguments(desc, mods, {"px4_namespace": "px4_1", "target_system": "2", "namespace": "uav1"})
    nodes = {n.kwargs["executable"]: n for n in _nodes(desc, mods, args)}
    _, bridge = _node_params(nodes["px4_bridge"], args, mods)
    assert bridge["px4_namespace"] == "px4_1" and bridge["target_system"] == 2
    bridge.pop("use_sim_time")  # rclpy's own parameter
    defaults = _arguments(desc, mods)
    assert defaults["px4_namespace"] == "" and defaults["target_system"] == "1"
    from altitude_lqg.px4.bridge import BridgeConfig

    cfg = BridgeConfig.from_values({p.name: p.default for p in BRIDGE_PARAMETERS} | bridge)
    assert cfg.topic("local_position_topic") == "/px4_1/fmu/out/vehicle_local_position_v1"
    assert cfg.topic("thrust_topic") == "thrust_cmd"  # the bridge's own topics: the node's namespace
