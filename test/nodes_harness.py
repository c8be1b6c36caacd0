"""Multi-process closed-loop harness: node processes (via altitude_lqg.core.procs) for the tests.

The tests drive the nodes with the package's one ROS client, :class:`altitude_lqg.demo.client.LoopClient`
(records ground truth, controller state, diagnostics and /clock; publishes setpoints, calls the
parameter services; lockstep runs advanced with the simulator's ``pause_at_s`` so that setpoints and
source switches take effect at exact simulated times whatever the machine load).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from altitude_lqg.core.paths import config_file
from altitude_lqg.core.procs import NodeProcess, ProcessSet, ros_args

CTL_MODULE = "altitude_lqg.nodes.controller_node"
SIM_MODULE = "altitude_lqg.nodes.simulator_node"


def node_argv(
    module: str,
    params: dict[str, object],
    ns: str | None = None,
    remap: dict[str, str] | None = None,
    params_file: Path | None = None,
) -> list[str]:
    rm = dict(remap or {})
    if ns:
        rm["__ns"] = ns
    return [sys.executable, "-m", module, *ros_args(params=params, params_file=params_file, remap=rm)]


def logs(procs: ProcessSet, lines: int = 15) -> str:
    out = []
    for p in procs.procs:
        text = p.log_text().splitlines()[-lines:]
        out.append(f"--- {p.name} ---\n" + "\n".join(text))
    return "\n".join(out)


def start_pair(
    procs: ProcessSet,
    sim_params: dict[str, object] | None = None,
    ctl_params: dict[str, object] | None = None,
    ns: str | None = None,
    lockstep: bool = True,
    remap: dict[str, str] | None = None,
    tag: str = "",
    config_files: bool = False,
) -> tuple[NodeProcess, NodeProcess]:
    """Simulator and controller processes; ``config_files``: load config/*.yaml with --params-file too."""
    sp = {"lockstep": lockstep, "initial_altitude_m": 2.0, "seed": 1, "pause_at_s": 0.001 if lockstep else 0.0}
    sp.update(sim_params or {})
    cp: dict[str, object] = {"lockstep": lockstep, "use_sim_time": lockstep}
    cp.update(ctl_params or {})
    # the fused controller is told where the vehicle starts (the simulator's altitude; 0 = on the ground)
    cp.setdefault("initial_altitude_m", sp["initial_altitude_m"])
    sim_yaml = config_file("simulator.yaml") if config_files else None
    ctl_yaml = config_file("controller.yaml") if config_files else None
    sim = procs.start(f"sim{tag}", node_argv(SIM_MODULE, sp, ns, remap, sim_yaml))
    ctl = procs.start(f"ctl{tag}", node_argv(CTL_MODULE, cp, ns, remap, ctl_yaml))
    return sim, ctl


def window(t: np.ndarray, x: np.ndarray, a: float, b: float) -> np.ndarray:
    return x[(t > a) & (t <= b)]


def log_dir(tmp_path: Path) -> Path:
    d = tmp_path / "logs"
    d.mkdir(parents=True, exist_ok=True)
    return d
