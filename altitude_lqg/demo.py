"""`demo`: the closed loop over real ROS 2, for pip-only users: a flight, a rosbag2 bag, plots, a summary.

Starts the plant simulator, the altitude controller and the recorder as separate processes (DDS on
loopback, the caller's ROS domain), then flies a scenario from a small rclpy node of its own:

    take-off from the ground to the hover altitude, hover on the first source,
    a 5 m step as in the paper's Fig. 12, hover,
    source switches during hover (pressure -> slam -> gps with the defaults), each a real
    SetParameters service call on /altitude_controller, as `ros2 param set` makes it.

Default is lockstep (the simulator publishes /clock and advances one control period per thrust
command, the controller and the recorder on sim time): the flight does not depend on machine load,
only its wall duration does (the scenario's events take effect within a few ms of simulated time).
``--realtime`` runs everything on the wall clock instead, as a vehicle would fly.

Afterwards the bag is read back (rosbags) and DIR gets ``bag/`` (rosbag2, sqlite3 unless
``--storage mcap``), ``flight.png`` (reference, estimate and true altitude; thrust; active source),
``step.png`` (the 5 m step), ``switches.png``, ``summary.md`` / ``summary.json`` (overshoot, settling,
hover RMS per source, switch shifts, achieved controller rate, messages lost) and ``logs/``.

    altitude-lqg demo [--out DIR] [--source pressure|gps|slam] [--lockstep|--realtime] [--short]
                      [--plant-draw nominal|random] [--seed N] [--storage sqlite3|mcap] [--domain-id N]

All processes keep DDS on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) in the ROS domain of
``--domain-id``, else of ROS_DOMAIN_ID, else 42; two demos at once need two domains.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from altitude_lqg.errors import UserError
from altitude_lqg.procs import OneLineArgumentParser, ProcessSet, command, ros_args, ros_env
from altitude_lqg.sensors import SOURCES

MARKER = ".altitude_lqg_demo"  # marks DIR as a demo output that a new run may overwrite
PRODUCTS = ("flight.png", "step.png", "switches.png", "summary.md", "summary.json")
CONTROLLER_NODE = "altitude_controller"
SIMULATOR_NODE = "plant_simulator"
FIRST_TICK_S = 0.001  # lockstep: the simulator holds here until the recorder is ready (pause_at_s)
BAG_TOPICS = (
    "thrust_cmd",
    "altitude_setpoint",
    "ground_truth",
    "altitude_estimate",
    "controller_state",
    "/diagnostics",
    "sensors/pressure",
    "sensors/gps",
    "slam/pose",
)
SIMULATOR_TOPICS = ("ground_truth", "sensors/pressure", "sensors/gps", "slam/pose")
START_TIMEOUT_S = 60.0  # wall time for the nodes to come up and the first data to arrive
LOCKSTEP_NICE = 10  # CPU priority of the lockstep loop below the recorder's (see fly())
STALL_TIMEOUT_S = 30.0  # wall time without the (sim) clock advancing -> the run failed


class DemoFailed(Exception):
    """The flight could not be flown (a node died, no data); one line for the user, exit 1."""


@dataclass(frozen=True)
class Scenario:
    """Times [s after the start of the flight] and altitudes [m above the start point]."""

    takeoff_s: float
    hover_m: float
    step_s: float
    step_to_m: float
    switches: tuple[tuple[float, str], ...]  # (time, new source)
    end_s: float
    first_source: str
    settle_window_s: float  # time allowed to settle after take-off and the step before a hover window
    switch_settle_s: float  # the same after a source switch (bumpless: short)

    def setpoint(self, t: float) -> float:
        if t < self.takeoff_s:
            return 0.0
        return self.step_to_m if t >= self.step_s else self.hover_m

    def hover_windows(self) -> list[tuple[str, float, float, float]]:
        """(source, start, end, setpoint) of the steady hover segments the summary reports RMS on."""
        first_switch = self.switches[0][0] if self.switches else self.end_s
        out = [
            (self.first_source, self.takeoff_s + self.settle_window_s, self.step_s, self.hover_m),
            (self.first_source, self.step_s + self.settle_window_s, first_switch, self.step_to_m),
        ]
        ends = [t for t, _ in self.switches[1:]] + [self.end_s]
        for (t0, src), t1 in zip(self.switches, ends, strict=True):
            out.append((src, t0 + self.switch_settle_s, t1, self.step_to_m))
        return [w for w in out if w[2] - w[1] > 0.5]

    def events(self) -> list[tuple[float, str, object]]:
        """(time, "setpoint" | "source", value), in time order."""
        out: list[tuple[float, str, object]] = [
            (self.takeoff_s, "setpoint", self.hover_m),
            (self.step_s, "setpoint", self.step_to_m),
        ]
        out += [(t, "source", src) for t, src in self.switches]
        return sorted(out, key=lambda e: e[0])

    @property
    def step_m(self) -> float:
        return self.step_to_m - self.hover_m


def make_scenario(first_source: str, short: bool) -> Scenario:
    """The full Fig. 12 flight (65 s), or a short one (12 s, a 1 m step) for tests."""
    others = [s for s in ("pressure", "slam", "gps") if s != first_source]
    if short:
        return Scenario(
            takeoff_s=0.5,
            hover_m=1.0,
            step_s=3.5,
            step_to_m=2.0,
            switches=((7.0, others[0]), (9.5, others[1])),
            end_s=12.0,
            first_source=first_source,
            settle_window_s=2.0,
            switch_settle_s=1.0,
        )
    return Scenario(
        takeoff_s=1.0,
        hover_m=2.0,
        step_s=15.0,
        step_to_m=7.0,
        switches=((30.0, others[0]), (45.0, others[1])),
        end_s=65.0,
        first_source=first_source,
        settle_window_s=5.0,
        switch_settle_s=2.0,
    )


# ----------------------------------------------------------------------------------------------
# The flight (processes + a small rclpy node for setpoints and parameter calls)


@dataclass
class FlightLog:
    """What the demo saw live: start time on the node clock, switch calls, wall duration."""

    t0_ns: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    switches: list[dict[str, object]] = field(default_factory=list)


def fly(scenario: Scenario, out: Path, args) -> FlightLog:
    """Start the nodes, fly ``scenario``, stop everything; the bag is in ``out / 'bag'``."""
    lockstep = not args.realtime
    env = ros_env(domain_id=args.domain_id)
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID")})
    procs = ProcessSet(out / "logs", env=env)
    # the simulator owns the time in lockstep (it publishes /clock): it runs on the wall clock itself
    sim_params: dict[str, object] = {
        "lockstep": lockstep,
        "pause_at_s": FIRST_TICK_S if lockstep else 0.0,
        "plant_draw": args.plant_draw,
        "seed": args.seed,
    }
    ctl_params: dict[str, object] = {
        "sensor_source": scenario.first_source,
        "lockstep": lockstep,
        "use_sim_time": lockstep,
    }
    if getattr(args, "gains", None):
        ctl_params["gains_file"] = str(Path(args.gains).resolve())
    rec_argv = ["-o", str(out / "bag"), "--storage", args.storage, "--topics", *BAG_TOPICS]
    if lockstep:
        rec_argv.append("--use-sim-time")
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    log = FlightLog()
    with procs:
        recorder = procs.start("recorder", command("record", *rec_argv))
        if not recorder.wait_for_log(r"writing \w+ bag", 30):
            raise DemoFailed(f"the recorder did not start: {recorder.last_line()}")
        # Lockstep results do not depend on how fast the loop runs, so the loop gets a lower CPU
        # priority: otherwise it takes both cores and the recorder falls behind and loses messages.
        nice = LOCKSTEP_NICE if lockstep else 0
        procs.start("plant_simulator", command("plant_simulator", *ros_args(sim_params)), nice=nice)
        rclpy.init(args=["demo"], signal_handler_options=SignalHandlerOptions.NO)
        try:
            pilot = _Pilot(scenario, procs, lockstep, log)
            try:
                # the controller last: in lockstep the simulator's clock starts once it is there, and by
                # then the recorder and the pilot must listen to the simulator (t = 0 is in the bag)
                pilot.wait_for_simulator()
                procs.start(CONTROLLER_NODE, command("controller", *ros_args(ctl_params)), nice=nice)
                pilot.fly()
            finally:
                pilot.close()
        finally:
            rclpy.shutdown()
        # the loop's two nodes stop together, the recorder after them (it takes their last messages)
        for proc in procs.procs:
            if proc is not recorder:
                proc.interrupt()
        codes = procs.stop_all()
    if codes.get("recorder", 0) != 0:
        raise DemoFailed(f"the recorder exited with status {codes['recorder']}: see {out / 'logs' / 'recorder.log'}")
    return log


def _param_request(name: str, value: object):
    """A SetParameters request for one parameter, as `ros2 param set` sends it."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    if isinstance(value, str):
        pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    else:
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))  # type: ignore[arg-type]
    request = SetParameters.Request()
    request.parameters = [Parameter(name=name, value=pv)]
    return request


class _Pilot:
    """The demo's rclpy node: waits for the loop and the recorder, then flies the scenario's events.

    Lockstep: the simulator is paused (``pause_at_s``) at every event time t_e; while it waits, the
    setpoint is published and acknowledged by the controller and the source switch is made, then the
    simulator is released to the next event. So every event takes effect exactly at tick t_e and
    the flight is the same on every run, whatever the machine's load. Real time: each event is
    given when the ground truth's stamp passes its time.

    The flight's time is the ground truth's stamp (simulated time in lockstep): the pilot needs no
    /clock subscription, which at 1 kHz would take CPU from the loop and the recorder.
    """

    def __init__(self, scenario: Scenario, procs: ProcessSet, lockstep: bool, log: FlightLog) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from rcl_interfaces.srv import GetParameters, SetParameters
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile
        from std_msgs.msg import Float64

        self.scenario, self.procs, self.lockstep, self.log = scenario, procs, lockstep, log
        self.node = rclpy.create_node("demo_pilot")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.setpoint_pub = self.node.create_publisher(
            Float64, "altitude_setpoint", QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        )
        self.stamp_ns = -1  # latest ground_truth stamp [ns]
        self.sim_paused = False  # the simulator's diagnostics: paused, at sim_t [s]
        self.sim_t = -1.0
        self.truth_sub = self.node.create_subscription(Odometry, "ground_truth", self._on_truth, 10)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.controller = self.node.create_client(SetParameters, f"/{CONTROLLER_NODE}/set_parameters")
        self.controller_get = self.node.create_client(GetParameters, f"/{CONTROLLER_NODE}/get_parameters")
        self.simulator = self.node.create_client(SetParameters, f"/{SIMULATOR_NODE}/set_parameters")

    def _on_truth(self, msg) -> None:
        self.stamp_ns = max(self.stamp_ns, _stamp_ns(msg.header.stamp))

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            kv = {v.key: v.value for v in status.values}
            if "paused" in kv and "sim_time_s" in kv:
                self.sim_paused = kv["paused"] == "True"
                self.sim_t = float(kv["sim_time_s"])

    # -- plumbing ------------------------------------------------------------------------------

    def spin(self, timeout_s: float = 0.02) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)
        dead = self.procs.dead()
        if dead:
            p = dead[0]
            raise DemoFailed(f"{p.name} exited (status {p.returncode}): {p.last_line()}")

    def wait_for(self, what: str, ready, timeout_s: float | None = None) -> None:
        timeout_s = START_TIMEOUT_S if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout_s
        while not ready():
            if time.monotonic() > deadline:
                raise DemoFailed(f"{what} after {timeout_s:.0f} s (logs in {self.procs.log_dir})")
            self.spin(0.05)

    def call(self, client, request, what: str):
        future = client.call_async(request)
        self.wait_for(f"no answer from {what}", future.done, STALL_TIMEOUT_S)
        return future.result()

    def set_param(self, client, name: str, value: object, what: str) -> tuple[bool, str]:
        result = self.call(client, _param_request(name, value), what)
        ok = bool(result and result.results and result.results[0].successful)
        return ok, "" if ok or not result or not result.results else result.results[0].reason

    def publish_setpoint(self, value: float) -> None:
        from rclpy.duration import Duration
        from std_msgs.msg import Float64

        self.setpoint_pub.publish(Float64(data=value))
        if self.lockstep:  # the controller has it before the simulator goes on
            self.setpoint_pub.wait_for_all_acked(Duration(seconds=STALL_TIMEOUT_S))

    # -- the flight ----------------------------------------------------------------------------

    def _recorder_listens(self, topics: set[str]) -> bool:
        """The recorder subscribes to every one of ``topics`` (resolved names) that has a publisher."""
        node = self.node
        published = {t for t, _ in node.get_topic_names_and_types() if t in topics and node.count_publishers(t)}
        try:
            subscribed = {t for t, _ in node.get_subscriber_names_and_types_by_node("recorder", "/")}
        except Exception:
            return False
        return published >= topics and published <= subscribed

    def _settle(self, seconds: float = 0.5) -> None:
        """Spin a moment: DDS matches the endpoints of subscriptions just created."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin(0.05)

    def wait_for_simulator(self) -> None:
        """The simulator's topics are up, and the recorder and the pilot subscribe to them."""
        node = self.node
        sim_topics = {node.resolve_topic_name(t) for t in SIMULATOR_TOPICS}
        self.wait_for("no topics from the simulator", lambda: all(node.count_publishers(t) for t in sim_topics))
        self.wait_for("the recorder did not subscribe to the simulator", lambda: self._recorder_listens(sim_topics))
        self.wait_for("no ground_truth subscription", lambda: self.truth_sub.get_publisher_count() > 0)
        self._settle()

    def wait_ready(self) -> None:
        """The loop runs (lockstep: held at its first tick), the services are up, the recorder listens."""
        if self.lockstep:  # the simulator holds at FIRST_TICK_S until released
            self.wait_for(
                "the simulation did not start",
                lambda: self.sim_paused and abs(self.sim_t - FIRST_TICK_S) < 5e-4,
            )
        else:
            self.wait_for("no ground_truth from the simulator", lambda: self.stamp_ns >= 0)
        self.wait_for("no parameter service on the controller", self.controller.service_is_ready)
        self.wait_for("no parameter service on the controller", self.controller_get.service_is_ready)
        self.wait_for("no parameter service on the simulator", self.simulator.service_is_ready)
        wanted = {self.node.resolve_topic_name(t) for t in BAG_TOPICS} - {"/altitude_setpoint"}
        self.wait_for("the recorder did not subscribe to the flight's topics", lambda: self._recorder_listens(wanted))
        self._settle()

    def fly(self) -> None:
        self.wait_ready()
        self.publish_setpoint(self.scenario.setpoint(0.0))
        t0_ns = 0 if self.lockstep else self.stamp_ns  # lockstep: simulated time from 0; real time: from now
        self.log.t0_ns = t0_ns
        wall0 = time.monotonic()
        if self.lockstep:
            self._fly_lockstep()
            self.log.sim_s = self.scenario.end_s
        else:
            self._fly_realtime(t0_ns)
            self.log.sim_s = (self.stamp_ns - t0_ns) / 1e9
        self.log.wall_s = time.monotonic() - wall0

    def _fly_lockstep(self) -> None:
        from rcl_interfaces.srv import GetParameters

        events = self.scenario.events()
        times = sorted({t for t, _, _ in events} | {self.scenario.end_s})
        previous = 0.0
        for t_e in times:
            # release the simulator from the previous pause (the first: FIRST_TICK_S) up to this event
            ok, reason = self.set_param(self.simulator, "pause_at_s", t_e, "the simulator")
            if not ok:
                raise DemoFailed(f"the simulator refused pause_at_s = {t_e:g}: {reason}")
            self.sim_paused = False
            self.wait_for(
                f"the simulation did not reach t = {t_e:g} s",
                lambda t_e=t_e: self.sim_paused and abs(self.sim_t - t_e) < 5e-4,
                STALL_TIMEOUT_S + 10.0 * (t_e - previous),  # even at a tenth of real time
            )
            previous = t_e
            for t, kind, value in events:
                if t != t_e:
                    continue
                if kind == "setpoint":
                    self.publish_setpoint(float(value))  # type: ignore[arg-type]
                else:
                    ok, reason = self.set_param(self.controller, "sensor_source", value, "the controller")
                    rec = {"scheduled_s": t, "requested_s": t, "done_s": t, "source": value}
                    self.log.switches.append({**rec, "successful": ok, "reason": reason})
            # a round trip to the controller: what it was sent is taken before the clock goes on
            request = GetParameters.Request()
            request.names = ["sensor_source"]
            self.call(self.controller_get, request, "the controller")
        # the simulator stays paused at end_s: the flight is over

    def _fly_realtime(self, t0_ns: int) -> None:
        pending = self.scenario.events()
        last_t = -1.0
        last_progress_wall = time.monotonic()
        future = None
        rec: dict[str, object] = {}
        while True:
            t = (self.stamp_ns - t0_ns) / 1e9
            if t > last_t:
                last_t, last_progress_wall = t, time.monotonic()
            elif time.monotonic() - last_progress_wall > STALL_TIMEOUT_S:
                raise DemoFailed(f"the simulation stopped advancing at t = {t:.2f} s (logs in {self.procs.log_dir})")
            if t >= self.scenario.end_s:
                return
            while pending and future is None and t >= pending[0][0]:
                t_e, kind, value = pending.pop(0)
                if kind == "setpoint":
                    self.publish_setpoint(float(value))  # type: ignore[arg-type]
                else:
                    future = self.controller.call_async(_param_request("sensor_source", value))
                    rec = {"scheduled_s": t_e, "requested_s": t, "source": value}
            if future is not None and future.done():
                result = future.result()
                ok = bool(result and result.results and result.results[0].successful)
                reason = "" if ok or not result or not result.results else result.results[0].reason
                self.log.switches.append(
                    {**rec, "done_s": (self.stamp_ns - t0_ns) / 1e9, "successful": ok, "reason": reason}
                )
                future = None
            self.spin()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


# ----------------------------------------------------------------------------------------------
# Reading the bag back, the figures


@dataclass
class Series:
    t: np.ndarray  # [s] since the flight start (header stamp if the type has one, else receive time)
    y: np.ndarray


@dataclass
class FlightData:
    truth: Series  # z [m]
    truth_v: Series  # z' [m/s]
    estimate: Series  # z_hat [m]
    thrust: Series  # Tc [1]
    setpoint: Series  # [m]
    source_t: np.ndarray  # diagnostics times [s]
    source: list[str]  # active source at those times
    reference: Series  # the controller's (possibly shaped) reference, from controller_state
    diagnostics: list[tuple[float, dict[str, str]]] = field(default_factory=list)  # the controller's
    sim_diagnostics: list[tuple[float, dict[str, str]]] = field(default_factory=list)  # the simulator's
    lost: dict[str, int] = field(default_factory=dict)  # messages the recorder saw missing, per topic


def _stamp_ns(stamp: object) -> int:
    from altitude_lqg.bags import stamp_ns

    return stamp_ns(stamp)


def read_flight(bag: Path, t0_ns: int) -> FlightData:
    """The demo's topics from ``bag``, times relative to ``t0_ns`` (UserError if it lacks one)."""
    from rosbags.highlevel import AnyReader

    want = {
        "/ground_truth",
        "/altitude_estimate",
        "/thrust_cmd",
        "/altitude_setpoint",
        "/diagnostics",
        "/controller_state",
    }
    cols: dict[str, list[tuple[float, ...]]] = {k: [] for k in want}
    sources: list[tuple[float, str]] = []
    refs: list[tuple[float, float]] = []
    diag: list[tuple[float, dict[str, str]]] = []
    sim_diag: list[tuple[float, dict[str, str]]] = []
    try:
        reader = AnyReader([bag])
        reader.open()
    except Exception as err:  # rosbags raises several error types for damaged bags
        raise UserError(f"cannot read bag {bag}: {err}") from None
    try:
        conns = [c for c in reader.connections if c.topic in want]
        missing = want - {c.topic for c in conns if c.msgcount > 0}
        if missing - {"/altitude_estimate", "/diagnostics", "/controller_state"}:
            have = ", ".join(sorted(c.topic for c in reader.connections)) or "none"
            raise UserError(f"bag {bag} has no messages on {', '.join(sorted(missing))} (it has: {have})")
        for conn, t_ns, raw in reader.messages(connections=conns):
            t = (t_ns - t0_ns) / 1e9
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/diagnostics":
                ts = _stamp_ns(msg.header.stamp)
                t = (ts - t0_ns) / 1e9 if ts > 0 else t
                for status in msg.status:
                    kv = {v.key: v.value for v in status.values}
                    if "active_source" in kv:
                        sources.append((t, kv["active_source"]))
                    if "active_source" in kv:
                        diag.append((t, kv))
                    elif "sim_to_wall_ratio" in kv:
                        sim_diag.append((t, kv))
            elif conn.topic == "/controller_state":
                labels = msg.layout.dim[0].label.split(",") if msg.layout.dim else []
                if "reference_m" in labels and len(msg.data) == len(labels):
                    refs.append((t, float(msg.data[labels.index("reference_m")])))
            elif conn.msgtype == "nav_msgs/msg/Odometry":
                # the state's own stamp (exact simulated time), not when the recorder got it
                ts = _stamp_ns(msg.header.stamp)
                t = (ts - t0_ns) / 1e9 if ts > 0 else t
                cols[conn.topic].append((t, msg.pose.pose.position.z, msg.twist.twist.linear.z))
            elif conn.msgtype == "geometry_msgs/msg/PoseStamped":
                cols[conn.topic].append((t, msg.pose.position.z, math.nan))
            elif hasattr(msg, "data"):
                cols[conn.topic].append((t, float(msg.data)))
    finally:
        reader.close()

    def series(topic: str, col: int = 1) -> Series:
        rows = cols[topic]
        if not rows:
            return Series(np.zeros(0), np.zeros(0))
        arr = np.array(rows, dtype=float)
        return Series(arr[:, 0], arr[:, col])

    ref = np.array(refs, dtype=float).reshape(-1, 2)
    return FlightData(
        truth=series("/ground_truth"),
        truth_v=series("/ground_truth", 2),
        estimate=series("/altitude_estimate"),
        thrust=series("/thrust_cmd"),
        setpoint=series("/altitude_setpoint"),
        source_t=np.array([s[0] for s in sources]),
        source=[s[1] for s in sources],
        reference=Series(ref[:, 0], ref[:, 1]),
        diagnostics=diag,
        sim_diagnostics=sim_diag,
        lost=_lost_messages(bag),
    )


def _lost_messages(bag: Path) -> dict[str, int]:
    """The recorder's count of messages lost in transport (custom data of metadata.yaml)."""
    import yaml

    from altitude_lqg.nodes.recorder_node import LOST_KEY

    try:
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return {str(k): int(v) for k, v in json.loads((meta.get("custom_data") or {})[LOST_KEY]).items()}
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return {}


def _window(s: Series, t0: float, t1: float) -> np.ndarray:
    return s.y[(s.t >= t0) & (s.t < t1)]


def _mean(x: np.ndarray) -> float | None:
    return float(np.mean(x)) if x.size else None


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(x**2))) if x.size else None


def step_figures(truth: Series, t_step: float, t_end: float, before_m: float, after_m: float) -> dict[str, object]:
    """Overshoot [%], 10-90 % rise time [s], settling time [s] into +-2 % of the step (at least 10 cm)."""
    sel = (truth.t >= t_step) & (truth.t < t_end)
    t, z = truth.t[sel] - t_step, truth.y[sel]
    size = after_m - before_m
    band = max(0.02 * abs(size), 0.1)
    if t.size < 2 or size == 0:
        return {"step_m": size, "overshoot_pct": None, "rise_time_s": None, "settling_time_s": None}
    frac = (z - before_m) / size
    overshoot = max(0.0, float(np.max(frac) - 1.0) * 100.0)
    t10 = t[np.argmax(frac >= 0.1)] if np.any(frac >= 0.1) else None
    t90 = t[np.argmax(frac >= 0.9)] if np.any(frac >= 0.9) else None
    outside = np.nonzero(np.abs(z - after_m) > band)[0]
    if outside.size == 0:
        settling: float | None = 0.0
    elif outside[-1] + 1 < t.size:
        settling = float(t[outside[-1] + 1])
    else:
        settling = None  # never settled inside the window
    return {
        "step_m": size,
        "band_m": band,
        "overshoot_pct": overshoot,
        "rise_time_s": None if t10 is None or t90 is None else float(t90 - t10),
        "settling_time_s": settling,
        "peak_m": float(np.max(z)),
    }


def analyse(data: FlightData, scenario: Scenario, log: FlightLog) -> dict[str, object]:
    """The summary's figures (plain JSON values)."""
    first_switch = scenario.switches[0][0] if scenario.switches else scenario.end_s
    takeoff = step_figures(data.truth, scenario.takeoff_s, scenario.step_s, 0.0, scenario.hover_m)
    step = step_figures(data.truth, scenario.step_s, first_switch, scenario.hover_m, scenario.step_to_m)
    hover = []
    for source, t0, t1, r in scenario.hover_windows():
        err = _window(data.truth, t0, t1) - r
        est_err = _window(data.estimate, t0, t1) - r
        hover.append(
            {
                "source": source,
                "from_s": t0,
                "to_s": t1,
                "rms_m": _rms(err),
                "mean_error_m": _mean(err),
                "max_abs_error_m": float(np.max(np.abs(err))) if err.size else None,
                "estimate_rms_m": _rms(est_err),
            }
        )
    switches = []
    for rec in log.switches:
        ts = float(rec.get("done_s", rec["requested_s"]))
        window = 2.0 if scenario.end_s < 30 else 3.0
        before, after = (ts - window, ts), (ts, ts + window)
        z_b, z_a = _mean(_window(data.truth, *before)), _mean(_window(data.truth, *after))
        u_b, u_a = _mean(_window(data.thrust, *before)), _mean(_window(data.thrust, *after))
        e_b = _window(data.estimate, ts - 0.05, ts)
        e_a = _window(data.estimate, ts, ts + 0.05)
        r = scenario.setpoint(ts)
        dev = _window(data.truth, *after) - r
        # the source the controller reports until the next event (diagnostics come at a few Hz)
        next_event = min([t for t, _ in scenario.switches if t > ts + 1e-6] + [scenario.end_s])
        reported = [(t, src) for t, src in zip(data.source_t, data.source, strict=True) if ts < t < next_event]
        new_seen = [t for t, src in reported if src == rec["source"]]
        switches.append(
            {
                **rec,
                "active_after": reported[-1][1] if reported else None,
                "first_reported_after_s": new_seen[0] - ts if new_seen else None,
                "window_s": window,
                "mean_altitude_shift_m": None if z_b is None or z_a is None else z_a - z_b,
                "mean_thrust_shift": None if u_b is None or u_a is None else u_a - u_b,
                "estimate_jump_m": float(e_a[0] - e_b[-1]) if e_a.size and e_b.size else None,
                "max_abs_deviation_after_m": float(np.max(np.abs(dev))) if dev.size else None,
            }
        )
    return {
        "takeoff": takeoff,
        "step": step,
        "hover": hover,
        "switches": switches,
        "controller_rate": rate_figures(data, scenario),
    }


def _diag_float(values: dict[str, str], key: str) -> float | None:
    try:
        v = float(values[key])
    except (KeyError, ValueError):
        return None
    return v if math.isfinite(v) else None


def rate_figures(data: FlightData, scenario: Scenario) -> dict[str, object]:
    """Commands per second of the bag's clock, and the controller's own tick statistics (wall clock)."""
    t = data.thrust.t
    # away from the start and the end, where the nodes come up and are stopped
    a, b = 1.0, scenario.end_s - 1.0
    n_inside = int(np.count_nonzero((t >= a) & (t < b)))
    ctl = data.diagnostics[-1][1] if data.diagnostics else {}
    sim = data.sim_diagnostics[-1][1] if data.sim_diagnostics else {}
    sim_commands = _diag_float(sim, "commands")
    return {
        "thrust_messages": int(t.size),
        "recorder_lost": dict(data.lost),
        "commands_per_s": n_inside / (b - a) if b > a else None,
        "simulator_commands": None if sim_commands is None else int(sim_commands),
        "simulator_sim_to_wall": _diag_float(sim, "sim_to_wall_ratio"),
        "tick_rate_hz_wall": _diag_float(ctl, "tick.rate_hz"),
        "tick_period_p50_ms": _diag_float(ctl, "tick.period_p50_ms"),
        "tick_period_p99_ms": _diag_float(ctl, "tick.period_p99_ms"),
        "tick_period_max_ms": _diag_float(ctl, "tick.period_max_ms"),
        "tick_missed_deadlines": _diag_float(ctl, "tick.missed_deadlines"),
        "tick_compute_p50_us": _diag_float(ctl, "tick.compute_p50_us"),
        "tick_compute_p99_us": _diag_float(ctl, "tick.compute_p99_us"),
    }


def _held(s: Series, t0: float, t1: float) -> Series:
    """``s`` as a zero-order hold on [t0, t1]: the value before t0, the samples inside, the last at t1."""
    before = s.t < t0
    inside = (s.t >= t0) & (s.t <= t1)
    t = list(s.t[inside])
    y = list(s.y[inside])
    if np.any(before):
        t.insert(0, t0)
        y.insert(0, float(s.y[before][-1]))
    if y:
        t.append(t1)
        y.append(y[-1])
    return Series(np.array(t, dtype=float), np.array(y, dtype=float))


def plot(data: FlightData, scenario: Scenario, out: Path) -> list[Path]:
    """flight.png, step.png, switches.png in ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    order = list(SOURCES)
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True, gridspec_kw={"height_ratios": [3, 2, 1]})
    ax = axes[0]
    held = _held(data.setpoint, -0.5, scenario.end_s)
    if held.t.size:
        ax.step(held.t, held.y, where="post", color="k", lw=1, label="setpoint")
    if data.reference.t.size:
        ax.plot(data.reference.t, data.reference.y, color="0.5", lw=1, ls="--", label="reference (controller)")
    if data.estimate.t.size:
        ax.plot(data.estimate.t, data.estimate.y, color="tab:orange", lw=0.8, label="estimate")
    ax.plot(data.truth.t, data.truth.y, color="tab:blue", lw=1.2, label="true altitude")
    ax.set_ylabel("altitude [m]")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    axes[1].plot(data.thrust.t, data.thrust.y, color="tab:red", lw=0.6)
    axes[1].set_ylabel("thrust command Tc")
    axes[1].set_ylim(-0.05, 1.05)
    axes[1].grid(alpha=0.3)
    if data.source_t.size:
        idx = [order.index(s) if s in order else -1 for s in data.source]
        axes[2].step(data.source_t, idx, where="post", color="tab:green")
    axes[2].set_yticks(range(-1, len(order)), ["none", *order])
    axes[2].set_ylabel("active source")
    axes[2].set_xlabel("time [s]")
    axes[2].grid(alpha=0.3)
    for t, _src in scenario.switches:
        for a in axes:
            a.axvline(t, color="tab:green", lw=0.6, ls=":")
    # the flight only: in real time the nodes also run before the start and after the end
    axes[2].set_xlim(-0.5, scenario.end_s + 0.5)
    fig.suptitle(f"altitude_lqg demo: take-off, hover, {scenario.step_m:g} m step, source switches")
    fig.tight_layout()
    paths.append(out / "flight.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    first_switch = scenario.switches[0][0] if scenario.switches else scenario.end_s
    t0, t1 = scenario.step_s - 1.0, min(first_switch, scenario.step_s + 15.0)
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    held = _held(data.setpoint, t0, t1)
    ax[0].step(held.t - scenario.step_s, held.y, where="post", color="k", lw=1, label="setpoint")
    for s, label, kw in (
        (data.estimate, "estimate", {"color": "tab:orange", "lw": 0.8}),
        (data.truth, "true altitude", {"color": "tab:blue", "lw": 1.2}),
    ):
        sel = (s.t >= t0) & (s.t <= t1)
        ax[0].plot(s.t[sel] - scenario.step_s, s.y[sel], label=label, **kw)
    ax[0].set_ylabel("altitude [m]")
    ax[0].legend(fontsize=8)
    ax[0].grid(alpha=0.3)
    sel = (data.thrust.t >= t0) & (data.thrust.t <= t1)
    ax[1].plot(data.thrust.t[sel] - scenario.step_s, data.thrust.y[sel], color="tab:red", lw=0.6)
    ax[1].set_ylabel("thrust command Tc")
    ax[1].set_xlabel("time after the step [s]")
    ax[1].grid(alpha=0.3)
    fig.suptitle(f"{scenario.step_m:g} m step (cf. the paper's Fig. 12)")
    fig.tight_layout()
    paths.append(out / "step.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    n = max(1, len(scenario.switches))
    fig, axes = plt.subplots(2, n, figsize=(5 * n, 6), squeeze=False, sharey="row")
    for k, (ts, src) in enumerate(scenario.switches):
        w0, w1 = ts - 3.0, ts + 5.0
        for s, label, kw in (
            (data.estimate, "estimate", {"color": "tab:orange", "lw": 0.8}),
            (data.truth, "true altitude", {"color": "tab:blue", "lw": 1.2}),
        ):
            sel = (s.t >= w0) & (s.t <= w1)
            axes[0][k].plot(s.t[sel] - ts, s.y[sel], label=label, **kw)
        axes[0][k].axhline(scenario.setpoint(ts), color="k", lw=0.8)
        axes[0][k].set_title(f"switch to {src} at {ts:g} s")
        sel = (data.thrust.t >= w0) & (data.thrust.t <= w1)
        axes[1][k].plot(data.thrust.t[sel] - ts, data.thrust.y[sel], color="tab:red", lw=0.6)
        axes[1][k].set_xlabel("time after the switch request [s]")
        for a in (axes[0][k], axes[1][k]):
            a.axvline(0.0, color="tab:green", lw=0.6, ls=":")
            a.grid(alpha=0.3)
    axes[0][0].set_ylabel("altitude [m]")
    axes[0][0].legend(fontsize=8)
    axes[1][0].set_ylabel("thrust command Tc")
    fig.tight_layout()
    paths.append(out / "switches.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def _fmt(v: object, unit: str = "", digits: int = 3) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.{digits}g}{unit}"
    return f"{v}{unit}"


def _lost_text(lost: dict[str, int]) -> str:
    return ", ".join(f"{n} on {topic}" for topic, n in sorted(lost.items())) if lost else "none"


def write_summary(summary: dict[str, object], out: Path) -> tuple[Path, Path]:
    """summary.json (everything) and summary.md (the same figures as tables)."""
    js = out / "summary.json"
    js.write_text(json.dumps(summary, indent=2, default=float) + "\n")
    f = summary["figures"]
    run = summary["run"]
    lines = [
        "# altitude_lqg demo",
        "",
        f"Mode: {run['mode']}, plant: {run['plant_draw']} (seed {run['seed']}), first source: {run['first_source']}, "
        f"simulated {_fmt(run['sim_s'], ' s')} in {_fmt(run['wall_s'], ' s')} wall "
        f"(real-time factor {_fmt(run['real_time_factor'])}). Bag: `{run['bag']}`.",
        "",
        "## Take-off and step (true altitude)",
        "",
        "| manoeuvre | step | overshoot | rise 10-90 % | settling (band) |",
        "|---|---|---|---|---|",
    ]
    for name in ("takeoff", "step"):
        s = f[name]
        lines.append(
            f"| {name} | {_fmt(s['step_m'], ' m')} | {_fmt(s['overshoot_pct'], ' %')} | {_fmt(s['rise_time_s'], ' s')} "
            f"| {_fmt(s['settling_time_s'], ' s')} (+-{_fmt(s.get('band_m'), ' m')}) |"
        )
    lines += ["", "## Hover (true altitude minus setpoint)", "", "| source | window | RMS | mean | max abs |"]
    lines.append("|---|---|---|---|---|")
    for h in f["hover"]:
        lines.append(
            f"| {h['source']} | {h['from_s']:g}-{h['to_s']:g} s | {_fmt(h['rms_m'], ' m')} | "
            f"{_fmt(h['mean_error_m'], ' m')} | {_fmt(h['max_abs_error_m'], ' m')} |"
        )
    lines += ["", "## Source switches (SetParameters on /altitude_controller)", ""]
    lines.append(
        "| to | accepted | reported active | after | mean altitude shift | mean thrust shift | estimate jump "
        "| max abs dev. |"
    )
    lines.append("|---|---|---|---|---|---|---|---|")
    for s in f["switches"]:
        lines.append(
            f"| {s['source']} | {s.get('successful')} | {s['active_after']} "
            f"| {_fmt(s['first_reported_after_s'], ' s')} | {_fmt(s['mean_altitude_shift_m'], ' m')} "
            f"| {_fmt(s['mean_thrust_shift'])} | {_fmt(s['estimate_jump_m'], ' m')} "
            f"| {_fmt(s['max_abs_deviation_after_m'], ' m')} |"
        )
    r = f["controller_rate"]
    lines += [
        "",
        "## Controller rate",
        "",
        f"Recorded: {r['thrust_messages']} thrust commands (the simulator counted {_fmt(r['simulator_commands'])}; "
        f"lost in transport, by publisher sequence gaps: {_lost_text(r['recorder_lost'])}), "
        f"{_fmt(r['commands_per_s'], ' per second', 4)} of {run['clock']} time. "
        f"The controller's own tick statistics (wall clock): {_fmt(r['tick_rate_hz_wall'], ' Hz', 4)}, "
        f"period p50 {_fmt(r['tick_period_p50_ms'], ' ms')}, p99 {_fmt(r['tick_period_p99_ms'], ' ms')}, "
        f"max {_fmt(r['tick_period_max_ms'], ' ms')}, missed deadlines {_fmt(r['tick_missed_deadlines'])}, "
        f"compute p50 {_fmt(r['tick_compute_p50_us'], ' us')}, p99 {_fmt(r['tick_compute_p99_us'], ' us')}"
        + (
            " (in lockstep the tick rate is the simulation speed, not a deadline).\n"
            if run["mode"] == "lockstep"
            else ".\n"
        ),
        "Plots: `flight.png`, `step.png`, `switches.png`. Node logs: `logs/`.",
        "",
    ]
    md = out / "summary.md"
    md.write_text("\n".join(lines))
    return js, md


# ----------------------------------------------------------------------------------------------
# Command line


def parse_args(argv: list[str]):
    parser = OneLineArgumentParser(prog="demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    parser.add_argument("--source", choices=SOURCES, default="pressure", help="altitude source at take-off")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="simulated time, deterministic (default)")
    mode.add_argument("--realtime", action="store_true", help="wall-clock time")
    parser.add_argument("--short", action="store_true", help="a shortened scenario (12 s, a 1 m step) for tests")
    parser.add_argument("--plant-draw", choices=("nominal", "random"), default="nominal", help="simulated plant")
    parser.add_argument("--seed", type=int, default=0, help="seed of the plant draw and the sensor noise")
    parser.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3", help="bag storage")
    parser.add_argument("--domain-id", type=int, help="ROS domain of all processes (default: ROS_DOMAIN_ID or 42)")
    parser.add_argument("--gains", help="gains file for the controller (from `design`; default: design at start-up)")
    args = parser.parse_args(argv)
    if args.domain_id is not None and not 0 <= args.domain_id <= 101:
        parser.error(f"--domain-id must be in 0..101 (Fast DDS ports), got {args.domain_id}")
    return args


def _terminate(signum: int, frame: object) -> None:
    # SIGTERM (e.g. a CI timeout) takes the same path as Ctrl-C: the nodes are stopped, the bag closed
    raise KeyboardInterrupt


def prepare_out(out: Path) -> None:
    """Create ``out``; clear the products of an earlier demo there, refuse to touch anything else."""
    bag = out / "bag"
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a directory")
    if bag.exists():
        if not (out / MARKER).exists():
            raise UserError(f"{bag} exists and is not from an earlier demo; choose another --out")
        shutil.rmtree(bag)
        for name in PRODUCTS:
            (out / name).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by `altitude-lqg demo`; a new demo run may replace bag/, plots, summary\n")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    out = Path(args.out)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        prepare_out(out)
        scenario = make_scenario(args.source, args.short)
        wall0 = time.monotonic()
        log = fly(scenario, out, args)
        data = read_flight(out / "bag", log.t0_ns)
        if data.truth.t.size == 0 or data.thrust.t.size == 0:
            raise DemoFailed(f"no flight data in {out / 'bag'}")
        figures = analyse(data, scenario, log)
        plots = plot(data, scenario, out)
    except UserError as err:
        print(f"demo: error: {err}", file=sys.stderr)
        return 2
    except DemoFailed as err:
        print(f"demo: failed: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("demo: interrupted", file=sys.stderr)
        return 130
    summary = {
        "run": {
            "mode": "realtime" if args.realtime else "lockstep",
            "clock": "wall" if args.realtime else "simulated",
            "plant_draw": args.plant_draw,
            "seed": args.seed,
            "first_source": args.source,
            "short": args.short,
            "t0_ns": log.t0_ns,  # bag time of the flight's t = 0
            "sim_s": log.sim_s,
            "wall_s": log.wall_s,
            "real_time_factor": log.sim_s / log.wall_s if log.wall_s > 0 else None,
            "total_wall_s": time.monotonic() - wall0,
            "bag": str(out / "bag"),
            "plots": [p.name for p in plots],
        },
        "scenario": asdict(scenario),
        "figures": figures,
    }
    js, md = write_summary(summary, out)
    print(md.read_text())
    print(f"demo: wrote {out / 'bag'}, {', '.join(p.name for p in plots)}, {md.name}, {js.name} in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
