"""`altitude-lqg <command>`: the pip-only way in; the same commands as `ros2 run altitude_lqg <command>`."""

from __future__ import annotations

import importlib
import sys

# command -> (module, one-line help); each module has main(argv: list[str] | None) -> int
COMMANDS: dict[str, tuple[str, str]] = {
    "design": ("altitude_lqg.cli.design", "LQG/LTR design, robustness report, gains file and figures"),
    "controller": ("altitude_lqg.nodes.controller_node", "run the altitude controller node"),
    "plant_simulator": ("altitude_lqg.nodes.simulator_node", "run the plant simulator node"),
    "record": ("altitude_lqg.nodes.recorder_node", "record topics to a rosbag2 bag"),
    "replay": ("altitude_lqg.nodes.replay_node", "publish a bag's messages with their recorded timing"),
    "demo": ("altitude_lqg.demo.run", "closed-loop demo: both nodes, a flight scenario, a bag, plots"),
    "identify": ("altitude_lqg.cli.identify", "identify plant parameters from rosbag2 bags"),
    "evaluate": ("altitude_lqg.cli.evaluate", "Monte Carlo, gusts and PX4-style baseline evaluation"),
    "px4_bridge": ("altitude_lqg.nodes.px4_bridge_node", "fly thrust_cmd on a PX4 vehicle (uXRCE-DDS, px4_msgs)"),
    "report": ("altitude_lqg.cli.report", "the README's results: run them, write the JSON, regenerate the tables"),
}


def usage() -> str:
    lines = ["usage: altitude-lqg <command> [options]", "", "commands:"]
    lines += [f"  {name:<16}{text}" for name, (_, text) in COMMANDS.items()]
    lines.append("\n'altitude-lqg <command> --help' describes a command.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"altitude-lqg: unknown command '{name}' (one of: {', '.join(COMMANDS)})", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
