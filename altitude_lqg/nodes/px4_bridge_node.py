"""`px4_bridge` (node `px4_bridge`): flies the altitude controller's thrust_cmd on a PX4 vehicle over uXRCE-DDS.

- thrust_cmd (std_msgs/Float64, thrust fraction in [0, 1]) -> at ``rate_hz``: OffboardControlMode
  (attitude = true) and VehicleAttitudeSetpoint with q_d level at the latched yaw (``yaw_mode``) and
  thrust_body = [0, 0, -c], c = inverse of the residual thrust curve (``thrust_model_factor``, 0 when
  PX4's THR_MDL_FAC matches the motors) of the command.
  A LEVEL ATTITUDE SETPOINT HOLDS NO HORIZONTAL POSITION: the vehicle drifts with the wind unless
  ``horizontal_hold`` is on (a small position loop on local x/y giving roll/pitch).
- PX4's fused local position -> px4/altitude (geometry_msgs/PoseWithCovarianceStamped: z = altitude
  up, resets undone, covariance[14] = epv^2, stamp = ROS time of timestamp_sample, with PX4's clock
  mapped whether UXRCE_DDS_SYNCT is on or off) and px4/altitude_pose (geometry_msgs/PoseStamped).
- PX4's state -> px4/state (std_msgs/Float64MultiArray [engaged, armed, landed, nav_state,
  thrust_flown]) for the controller, which does not integrate while PX4 does not fly its commands.
- Offboard and arming only on request (service ~/engage, or engage_on_start), after the setpoint
  stream has warmed up; ~/disarm disarms. The services reply with PX4's answer (vehicle_command_ack:
  a refusal with PX4's result code), waiting at most ``service_wait_s``. The stream runs while
  thrust_cmd, PX4's attitude and its local position are fresh; when it stops while PX4 flies it,
  ``on_thrust_loss`` decides: PX4's offboard-loss failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT), or hold /
  land commanded at once. A returning thrust_cmd resumes the stream but does not re-engage.
- Several vehicles: ``px4_namespace`` (PX4's px4_1, ... prefix of /fmu) and ``target_system``.

Lockstep (simulation only, ``lockstep: true``): per /clock tick of the simulator the bridge publishes
the altitude samples that arrived, relays the clock to the controller (``lockstep_clock_topic``;
start the controller with ``-r /clock:=/px4_bridge/clock``), waits for its thrust_cmd, sends the
setpoints that are due and acknowledges the tick (``lockstep_ack_topic``, std_msgs/UInt64MultiArray
[t_ns, setpoints, control modes, commands sent]) so that the simulator can step.

    altitude-lqg px4_bridge [--ros-args -p engage_on_start:=true -p on_thrust_loss:=land ...]
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

from rclpy.node import Node

from altitude_lqg.core.errors import UserError
from altitude_lqg.px4.bridge import (
    BRIDGE_PARAMETERS,
    AltitudeSample,
    BridgeConfig,
    LocalPositionInput,
    attitude_setpoint,
    yaw_of,
)
from altitude_lqg.px4.link import Command, OffboardLink, VehicleState
from altitude_lqg.px4.lockstep import LockstepRelay, Watchdog

NODE_NAME = "px4_bridge"
# parameters that may change in flight; the rest are read-only
MUTABLE = (
    "thrust_timeout_s",
    "thrust_model_factor",
    "engage_warmup_s",
    "command_retry_s",
    "command_retries",
    "on_thrust_loss",
    "status_timeout_s",
    "attitude_timeout_s",
    "local_position_timeout_s",
)
MUTABLE_HOLD = ("horizontal_hold", "hold_kp", "hold_kd", "hold_max_tilt_deg")
MUTABLE_YAW = ("yaw_mode", "yaw_setpoint_deg")
STATE_LABELS = ("engaged", "armed", "landed", "nav_state", "thrust_flown")
STATE_PERIOD_S = 0.02  # px4/state at least this often (and on every change)
MISSING_PX4_MSGS = (
    "px4_msgs is not installed: build it in your ROS workspace as PX4 documents "
    "(https://docs.px4.io/main/en/ros2/user_guide), or run scripts/build_px4_msgs.sh and use "
    "altitude_lqg.px4.env for a pip venv"
)

USAGE = (
    __doc__.split("\n\n")[0]
    + """

usage: px4_bridge [--ros-args -p NAME:=VALUE ... | --params-file FILE]

Parameters (docs/px4.md documents each):
  """
    + ", ".join(p.name for p in BRIDGE_PARAMETERS)
    + """
Topics: sub thrust_cmd, /fmu/out/vehicle_attitude, /fmu/out/vehicle_local_position_v1,
  /fmu/out/vehicle_status_v4, /fmu/out/vehicle_command_ack_v1, /fmu/out/vehicle_land_detected,
  /fmu/out/timesync_status; pub /fmu/in/offboard_control_mode, /fmu/in/vehicle_attitude_setpoint_v1,
  /fmu/in/vehicle_command, px4/altitude, px4/altitude_pose, px4/state, /diagnostics
  (/fmu under px4_namespace).
Services: ~/engage (std_srvs/Trigger: offboard + arm), ~/disarm (std_srvs/Trigger); both reply with
  PX4's answer (a refusal with its result code) within service_wait_s.
A level attitude setpoint holds no horizontal position: see horizontal_hold.
With the controller:
  altitude-lqg px4_bridge &
  altitude-lqg controller --ros-args -p sensor_source:=slam -p slam_topic:=px4/altitude_pose
"""
)


PX4_TYPES = (
    "OffboardControlMode",
    "VehicleAttitude",
    "VehicleAttitudeSetpoint",
    "VehicleCommand",
    "VehicleCommandAck",
    "VehicleLandDetected",
    "VehicleLocalPosition",
    "VehicleStatus",
    "TimesyncStatus",
)


def import_px4_msgs() -> SimpleNamespace:
    """The px4_msgs classes the bridge uses; UserError (one line) when px4_msgs is missing or unusable."""
    try:
        import px4_msgs.msg as msgs
    except ImportError as err:
        raise UserError(f"{MISSING_PX4_MSGS} ({err})") from None
    missing = [name for name in PX4_TYPES if not hasattr(msgs, name)]
    if missing:
        raise UserError(f"px4_msgs found but without {', '.join(missing)} (a px4_msgs older than the bridge needs)")
    classes = [getattr(msgs, name) for name in PX4_TYPES]
    for cls in classes:
        try:
            # the C type support loads here; without the library path it fails (ImportError or rclpy's own)
            cls.__class__.__import_type_support__()
        except Exception as err:
            why = " ".join(str(err).split())
            raise UserError(f"px4_msgs found but its type support does not load: {why}") from None
        if getattr(cls, "_TYPE_SUPPORT", None) is None:
            raise UserError(f"px4_msgs found but the type support of {cls.__name__} did not load")
    return SimpleNamespace(**dict(zip(PX4_TYPES, classes, strict=True)))


def px4_in_qos() -> Any:
    """Our writers to /fmu/in: reliable (matches PX4's best-effort and reliable readers alike)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
        history=HistoryPolicy.KEEP_LAST,
    )


def px4_out_qos() -> Any:
    """Our readers of /fmu/out: best effort, as PX4's documentation subscribes (PX4 writes best effort,
    transient local; a volatile reader matches it)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=5,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
        history=HistoryPolicy.KEEP_LAST,
    )


# -- node set-up (module level, so that the class holds only the behaviour) ---------------------------


def altitude_publishers(node: Node, c: BridgeConfig) -> tuple[Any, Any]:
    """Publishers of px4/altitude and px4/altitude_pose (None where the topic is '')."""
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped

    from altitude_lqg.nodes.common import reliable_qos

    alt = str(c["altitude_topic"])
    pose = str(c["altitude_pose_topic"])
    return (
        node.create_publisher(PoseWithCovarianceStamped, alt, reliable_qos()) if alt else None,
        node.create_publisher(PoseStamped, pose, reliable_qos()) if pose else None,
    )


def altitude_messages(sample: AltitudeSample, frame_id: str) -> tuple[Any, Any]:
    """px4/altitude (z up, covariance[14] = variance) and px4/altitude_pose of one sample."""
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped

    from altitude_lqg.nodes.common import s_to_stamp

    m = PoseWithCovarianceStamped()
    s_to_stamp(sample.stamp_s, m.header.stamp)
    m.header.frame_id = frame_id
    m.pose.pose.position.z = sample.altitude_m
    m.pose.pose.orientation.w = 1.0
    cov = [0.0] * 36
    cov[14] = sample.variance_m2
    m.pose.covariance = cov
    p = PoseStamped()
    s_to_stamp(sample.stamp_s, p.header.stamp)
    p.header.frame_id = frame_id
    p.pose.position.z = sample.altitude_m
    p.pose.orientation.w = 1.0
    return m, p


def vehicle_command(px4: SimpleNamespace, cmd: Command, c: BridgeConfig, stamp_us: int) -> Any:
    """The px4_msgs VehicleCommand of ``cmd``, addressed with the configured MAVLink ids."""
    return px4.VehicleCommand(
        timestamp=stamp_us,
        command=int(cmd.command),
        param1=float(cmd.param1),
        param2=float(cmd.param2),
        param3=float(cmd.param3),
        target_system=int(c["target_system"]),  # type: ignore[call-overload]
        target_component=int(c["target_component"]),  # type: ignore[call-overload]
        source_system=int(c["source_system"]),  # type: ignore[call-overload]
        source_component=int(c["source_component"]),  # type: ignore[call-overload]
        from_external=True,
    )


def validation_result(values: dict[str, Any], params: list[Any]) -> Any:
    """The on-set answer for ``params`` applied to ``values``: rejected with BridgeConfig's reason."""
    from rcl_interfaces.msg import SetParametersResult

    merged = dict(values)
    for p in params:
        if p.name in merged:
            merged[p.name] = p.value
    try:
        BridgeConfig.from_values(merged)
    except UserError as err:
        return SetParametersResult(successful=False, reason=str(err))
    return SetParametersResult(successful=True)


def startup_line(c: BridgeConfig) -> str:
    lockstep, hold = bool(c["lockstep"]), bool(c["horizontal_hold"])
    return (
        f"px4_bridge at {float(c['rate_hz']):g} Hz ({'lockstep' if lockstep else 'timer'}), "  # type: ignore[arg-type]
        f"setpoints on {c.topic('attitude_setpoint_topic')}, residual thrust curvature "
        f"{float(c['thrust_model_factor']):g}, on_thrust_loss {c['on_thrust_loss']}, yaw {c['yaw_mode']}, "  # type: ignore[arg-type]
        f"horizontal hold {'on' if hold else 'OFF (a level attitude holds no position)'}, "
        f"engage {'on start' if c['engage_on_start'] else 'on request (~/engage)'}"
    )


def diagnostic_array(node: Node, level: int, text: str, values: dict[str, str]) -> Any:
    """The bridge's /diagnostics message: its level (0 OK, 1 WARN, 2 ERROR), status line and ``values``."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    status = DiagnosticStatus(
        level=bytes([level]) if isinstance(DiagnosticStatus.OK, bytes) else level,
        name=f"{node.get_fully_qualified_name()}: PX4 bridge",
        message=text,
        hardware_id="px4",
        values=[KeyValue(key=k, value=v) for k, v in values.items()],
    )
    arr = DiagnosticArray(status=[status])
    arr.header.stamp = node.get_clock().now().to_msg()
    return arr


def state_message(state: VehicleState, msg: Any) -> Any:
    """px4/state: [engaged, armed, landed, nav_state, thrust_flown] (1/0 flags; thrust NaN when unknown)."""
    msg.data = [
        1.0 if state.engaged else 0.0,
        1.0 if state.armed else 0.0,
        1.0 if state.landed else 0.0,
        float(state.nav_state),
        float(state.thrust_flown),
    ]
    return msg


class ServiceThread:
    """~/engage and ~/disarm on a node of their own, spun in a thread: a reply waits for PX4's answer
    (``service_wait_s`` of wall time) while the bridge's executor goes on serving PX4 and the lockstep."""

    def __init__(self, bridge: Px4BridgeNode) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from std_srvs.srv import Trigger

        self.node = rclpy.create_node(f"{NODE_NAME}_services", namespace=bridge.get_namespace())
        base = bridge.get_fully_qualified_name()
        self.node.create_service(Trigger, f"{base}/engage", lambda req, resp: bridge.answer(resp, "engage"))
        self.node.create_service(Trigger, f"{base}/disarm", lambda req, resp: bridge.answer(resp, "disarm"))
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, name="px4_bridge_services", daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        import rclpy

        while rclpy.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:  # the context went down under us at shutdown
                break


def locked(method: Callable[..., Any]) -> Callable[..., Any]:
    """Run a bridge method (or one of its parts', which share its ``cond``) under the bridge's lock and wake a
    waiting service reply afterwards."""

    def wrapper(self: Px4BridgeNode | LockstepClock, *args: Any) -> Any:
        with self.cond:
            out = method(self, *args)
            self.cond.notify_all()
            return out

    wrapper.__name__ = method.__name__
    return wrapper


class Px4BridgeNode(Node):
    """thrust_cmd -> PX4 attitude setpoints; PX4 local position -> px4/altitude; PX4 state -> px4/state;
    offboard handshake. Every callback that touches the link runs under ``cond`` (the service thread waits
    on it for PX4's answers)."""

    def __init__(self, px4: SimpleNamespace | None = None) -> None:
        from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

        from altitude_lqg.nodes.common import declare_spec, reliable_qos, shutdown_safe, stream_qos

        self.px4 = px4 if px4 is not None else import_px4_msgs()
        super().__init__(NODE_NAME)
        self.cond = threading.Condition(threading.RLock())
        defaults = {p.name: p.default for p in BRIDGE_PARAMETERS}
        self._values: dict[str, Any] = dict(defaults)
        # validate before declaring, so that -p and --params-file overrides are validated too
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        declare_spec(self, BRIDGE_PARAMETERS)
        self._values = {n: self.get_parameter(n).value for n in defaults}
        self.cfg = BridgeConfig.from_values(self._values)
        c = self.cfg
        self.link = OffboardLink(c.link)
        self.yaw_latch = c.yaw_latch()
        self.hold = c.hold()
        self.hold_on = bool(c["horizontal_hold"])
        self.thrust_model_factor = float(c["thrust_model_factor"])  # type: ignore[arg-type]
        self.position = LocalPositionInput()
        self.lockstep = bool(c["lockstep"])
        self.period_s = 1.0 / float(c["rate_hz"])  # type: ignore[arg-type]
        self.u = math.nan
        self.yaw = math.nan
        self.pos: tuple[float, float, float, float] | None = None  # x, y, vx, vy (NED) when xy_valid
        self.counts = {
            "setpoints": 0,
            "control_modes": 0,
            "commands": 0,
            "altitude": 0,
            "z_invalid": 0,
            "acks": 0,
            "acks_for_others": 0,
        }
        self._next_setpoint_t = -math.inf
        self.frame_id = str(c["frame_id"])
        self.system_mismatch = ""

        px4 = self.px4
        qin, qout = px4_in_qos(), px4_out_qos()
        t = c.topic
        self.ocm_pub = self.create_publisher(px4.OffboardControlMode, t("offboard_control_mode_topic"), qin)
        self.sp_pub = self.create_publisher(px4.VehicleAttitudeSetpoint, t("attitude_setpoint_topic"), qin)
        self.cmd_pub = self.create_publisher(px4.VehicleCommand, t("vehicle_command_topic"), qin)
        self.alt_pub, self.pose_pub = altitude_publishers(self, c)
        state_topic = str(c["state_topic"])
        self.state_pub = self.create_publisher(Float64MultiArray, state_topic, reliable_qos()) if state_topic else None
        self._state_msg = Float64MultiArray()
        self._state_msg.layout.dim = [
            MultiArrayDimension(label=",".join(STATE_LABELS), size=len(STATE_LABELS), stride=len(STATE_LABELS))
        ]
        self._last_state: tuple[Any, ...] | None = None
        self._last_state_t = -math.inf
        sub = self.create_subscription
        sub(px4.VehicleAttitude, t("attitude_topic"), shutdown_safe(self._on_attitude), qout)
        sub(px4.VehicleLocalPosition, t("local_position_topic"), shutdown_safe(self._on_position), qout)
        sub(px4.VehicleStatus, t("status_topic"), shutdown_safe(self._on_status), qout)
        sub(px4.VehicleCommandAck, t("command_ack_topic"), shutdown_safe(self._on_ack), qout)
        sub(px4.VehicleLandDetected, t("land_detected_topic"), shutdown_safe(self._on_land_detected), qout)
        sub(px4.TimesyncStatus, t("timesync_topic"), shutdown_safe(self._on_timesync), qout)
        self.thrust_sub = self.create_subscription(
            Float64, str(c["thrust_topic"]), shutdown_safe(self._on_thrust), stream_qos(self.lockstep)
        )
        from diagnostic_msgs.msg import DiagnosticArray

        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(1.0 / float(c["diagnostics_rate_hz"]), shutdown_safe(self._publish_diagnostics))  # type: ignore[arg-type]

        # lockstep: the tick being served, the samples waiting for it, the handshake's counting
        self._t = 0.0
        self._pending_positions: list[Any] = []
        self.relay = LockstepRelay(float(c["lockstep_thrust_wait_s"]))  # type: ignore[arg-type]
        self.clock_relay = LockstepClock(self, c) if self.lockstep else None
        if not self.lockstep:
            self.create_timer(self.period_s, shutdown_safe(self._on_timer))
        if c["engage_on_start"]:
            self.get_logger().info(self.link.request_engage())
        self.service_thread = ServiceThread(self)
        self.get_logger().info(startup_line(c))

    # -- parameters --------------------------------------------------------------------------------

    def _validate(self, params: list[Any]) -> Any:
        return validation_result(self._values, params)

    @locked
    def _apply(self, params: list[Any]) -> None:
        for p in params:
            if p.name in self._values:
                self._values[p.name] = p.value
        if not hasattr(self, "link"):
            return  # declaration: the constructor builds everything from the values
        self.cfg = BridgeConfig.from_values(self._values)
        names = {p.name for p in params}
        if names & set(MUTABLE):
            self.link.set_config(self.cfg.link)
            self.thrust_model_factor = float(self.cfg["thrust_model_factor"])  # type: ignore[arg-type]
        if names & set(MUTABLE_HOLD):
            ref = self.hold.ref
            self.hold = self.cfg.hold()
            self.hold.ref = ref if self.hold_on and bool(self.cfg["horizontal_hold"]) else None
            self.hold_on = bool(self.cfg["horizontal_hold"])
        if names & set(MUTABLE_YAW):
            latched = self.yaw_latch.latched
            self.yaw_latch = self.cfg.yaw_latch()
            self.yaw_latch.latched = latched
        self.get_logger().info(f"parameters set: {', '.join(sorted(names))}")

    # -- services (their own thread: ServiceThread) ------------------------------------------------

    def answer(self, response: Any, kind: str) -> Any:
        """~/engage or ~/disarm: request it, then wait (``service_wait_s``) for PX4's answer to reply with."""
        with self.cond:
            text = self.link.request_engage() if kind == "engage" else self.link.request_disarm()
            rid = self.link.request_id
            self.get_logger().info(text)
            self._log_events()
            wait_s = float(self.cfg["service_wait_s"])  # type: ignore[arg-type]
            self.cond.wait_for(lambda: rid in self.link.outcomes, timeout=wait_s)
            outcome = self.link.outcomes.get(rid)
        if outcome is None:
            response.success = True  # not refused: still pending (the log and diagnostics follow it)
            response.message = f"{text}; no answer from PX4 within {wait_s:g} s, still pending" if wait_s else text
        else:
            response.success, response.message = outcome[0], outcome[1]
        return response

    # -- inputs ------------------------------------------------------------------------------------

    def _now(self) -> float:
        return self._t if self.lockstep else self.get_clock().now().nanoseconds * 1e-9

    @locked
    def _on_thrust(self, msg: Any) -> None:
        u = float(msg.data)
        if not math.isfinite(u):
            self.get_logger().warning(f"thrust_cmd {u!r} rejected", throttle_duration_sec=2.0)
        else:
            self.u = min(max(u, 0.0), 1.0)
            self.link.on_thrust(self._now())
        if self.clock_relay is not None and self.relay.on_thrust(time.monotonic()):
            self.clock_relay.finish_tick()

    @locked
    def _on_attitude(self, msg: Any) -> None:
        q = [float(v) for v in msg.q]
        if all(math.isfinite(v) for v in q) and any(q):
            self.yaw = yaw_of(q)
            self.link.on_attitude(self._now())

    @locked
    def _on_status(self, msg: Any) -> None:
        sys_id = int(getattr(msg, "system_id", 0))
        self.link.on_status(int(msg.nav_state), int(msg.arming_state), self._now(), sys_id)
        target = int(self.cfg["target_system"])  # type: ignore[call-overload]
        mismatch = (
            f"PX4 reports system id {sys_id}, target_system is {target}: PX4 ignores this bridge's commands"
            if target != 0 and sys_id != 0 and sys_id != target
            else ""
        )
        if mismatch and mismatch != self.system_mismatch:
            self.get_logger().error(mismatch)
        self.system_mismatch = mismatch
        self._log_events()
        self._maybe_publish_state(self._now())

    @locked
    def _on_land_detected(self, msg: Any) -> None:
        self.link.on_land_detected(bool(msg.landed))
        self._log_events()
        self._maybe_publish_state(self._now())

    @locked
    def _on_ack(self, msg: Any) -> None:
        c = self.cfg
        if int(msg.target_system) != int(c["source_system"]) or int(msg.target_component) != int(c["source_component"]):  # type: ignore[call-overload]
            self.counts["acks_for_others"] += 1  # another sender's command (a ground station, another bridge)
            return
        self.counts["acks"] += 1
        self.link.on_ack(int(msg.command), int(msg.result), self._now())
        for line in self.link.events:
            self.get_logger().warning(line) if "refused" in line else self.get_logger().info(line)
        self.link.events.clear()

    @locked
    def _on_timesync(self, msg: Any) -> None:
        self.position.clock_map.on_timesync(self._now())

    def _on_position(self, msg: Any) -> None:
        if self.lockstep:
            self._pending_positions.append(msg)  # published at the simulator's tick (see module doc)
        else:
            with self.cond:
                self._handle_position(msg, self._now())

    def _handle_position(self, msg: Any, now: float) -> None:
        self.pos = self.position.horizontal(msg)
        sample = self.position.sample(msg, now)
        if sample is None:
            self.counts["z_invalid"] += 1
            self.get_logger().warning("PX4 local position: z not valid, no altitude sent", throttle_duration_sec=2.0)
            return
        self.link.on_position(now)
        alt_msg, pose_msg = altitude_messages(sample, self.frame_id)
        if self.alt_pub is not None:
            self.alt_pub.publish(alt_msg)
        if self.pose_pub is not None:
            self.pose_pub.publish(pose_msg)
        self.counts["altitude"] += 1

    # -- output ------------------------------------------------------------------------------------

    @locked
    def _on_timer(self) -> None:
        self._tick(self._now())

    def _maybe_publish_state(self, now: float) -> None:
        if self.state_pub is None:
            return
        state = self.link.vehicle_state(now)
        key = (state.engaged, state.armed, state.landed, state.nav_state, state.thrust_flown)
        if key == self._last_state and now - self._last_state_t < STATE_PERIOD_S:
            return
        self._last_state, self._last_state_t = key, now
        self.state_pub.publish(state_message(state, self._state_msg))

    def _tick(self, now: float) -> None:
        if now < self._next_setpoint_t:
            return
        self._next_setpoint_t = max(self._next_setpoint_t + self.period_s, now)
        if not math.isfinite(self.yaw):
            # a level setpoint at a guessed yaw would turn the vehicle: nothing is sent before PX4's attitude
            self.get_logger().warning(
                "no vehicle_attitude from PX4 yet: no setpoints, no commands", throttle_duration_sec=5.0
            )
            return
        stream, commands = self.link.step(now)
        stamp_us = max(0, round(now * 1e6))  # ROS time, as px4_ros_com stamps (PX4 maps it, clamped to its now)
        for cmd in commands:
            self._send_command(cmd, stamp_us)
        if stream and math.isfinite(self.u):
            self._send_setpoint(stamp_us, self.link.is_engaged(now))
        else:
            self.hold.reset()  # PX4 flies meanwhile: hold where the vehicle is when the stream resumes
            self.yaw_latch.latched = None
        self._log_events()
        self._maybe_publish_state(now)

    def _send_setpoint(self, stamp_us: int, engaged: bool) -> None:
        px4 = self.px4
        hold = self.hold if self.hold_on else None
        yaw = self.yaw_latch.yaw(self.yaw, engaged)
        q, c = attitude_setpoint(self.u, yaw, self.pos, hold, self.thrust_model_factor)
        sp = px4.VehicleAttitudeSetpoint(timestamp=stamp_us)
        sp.q_d = [float(v) for v in q]
        sp.thrust_body = [0.0, 0.0, -float(c)]
        sp.yaw_sp_move_rate = math.nan
        self.ocm_pub.publish(px4.OffboardControlMode(timestamp=stamp_us, attitude=True))
        self.sp_pub.publish(sp)
        self.link.thrust_flown = self.u  # the vertical thrust fraction PX4 flies while engaged
        self.counts["control_modes"] += 1
        self.counts["setpoints"] += 1

    def _send_command(self, cmd: Command, stamp_us: int) -> None:
        self.cmd_pub.publish(vehicle_command(self.px4, cmd, self.cfg, stamp_us))
        self.counts["commands"] += 1
        self.get_logger().info(f"VehicleCommand {cmd.name} ({cmd.param1:g}, {cmd.param2:g}, {cmd.param3:g}) sent")

    def _log_events(self) -> None:
        for line in self.link.events:
            self.get_logger().info(line)
        self.link.events.clear()

    # -- diagnostics -------------------------------------------------------------------------------

    def diagnostics_values(self, now: float) -> dict[str, str]:
        return bridge_diagnostics(self, now)

    @locked
    def _publish_diagnostics(self) -> None:
        now = self._now()
        level, text = self.link.status(now)
        if self.system_mismatch:
            level, text = 2, self.system_mismatch
        self.diag_pub.publish(diagnostic_array(self, level, text, self.diagnostics_values(now)))


def bridge_diagnostics(bridge: Px4BridgeNode, now: float) -> dict[str, str]:
    """The key-value pairs of the bridge's /diagnostics status at ``now``."""
    link = bridge.link

    def age(name: str) -> str:
        a = now - link.topics[name].last_s
        return f"{a:.3f}" if math.isfinite(a) else "never"

    state = link.vehicle_state(now)
    return {
        **{k: str(v) for k, v in bridge.counts.items()},
        "streaming": str(link.stream_since_s is not None),
        "engaged": str(state.engaged),
        "armed": str(state.armed),
        "landed": str(state.landed),
        "nav_state": str(link.nav_state),
        "arming_state": str(link.arming_state),
        "px4_system_id": str(link.system_id),
        "thrust_timeouts": str(link.timeouts),
        "losses": str(link.losses),
        "on_thrust_loss": str(bridge.cfg["on_thrust_loss"]),
        "refusals": str(link.refusals),
        "last_refusal": link.last_refusal,
        **{f"{name}.age_s": age(name) for name in link.topics},
        **{f"{name}.stale_events": str(t.stale_events) for name, t in link.topics.items()},
        "px4_clock": bridge.position.clock_map.describe(now),
        "px4_timesync": str(bridge.position.clock_map.synced(now)),
        "px4_clock_offset_s": f"{bridge.position.clock_map.offset_s:.6f}",
        "px4_clock_steps": str(bridge.position.clock_map.steps),
        "z_resets": str(bridge.position.altitude.resets),
        "horizontal_hold": str(bridge.hold_on),
        "yaw_setpoint_rad": f"{bridge.yaw_latch.latched:.4f}" if bridge.yaw_latch.latched is not None else "follows",
    }



class LockstepClock:
    """The bridge in lockstep: each /clock from the simulator is relayed to the controller after PX4's state of that
    tick is out, and the tick is finished (setpoints sent, acknowledged to the simulator) when its thrust arrives
    or the watchdog gives up; the counting is :class:`altitude_lqg.px4.lockstep.LockstepRelay`'s."""

    def __init__(self, bridge: Px4BridgeNode, c: BridgeConfig) -> None:
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import UInt64MultiArray

        from altitude_lqg.nodes.common import reliable_qos, shutdown_safe

        self.bridge = bridge
        self.cond = bridge.cond  # the bridge's lock (``locked``)
        self.relay = bridge.relay
        self._pending_clock: Any = None
        self._ack_msg = UInt64MultiArray()
        self.relay_pub = bridge.create_publisher(Clock, str(c["lockstep_clock_topic"]), reliable_qos(10))
        self.ack_pub = bridge.create_publisher(UInt64MultiArray, str(c["lockstep_ack_topic"]), reliable_qos(100))
        bridge.create_subscription(Clock, str(c["clock_topic"]), shutdown_safe(self._on_clock), reliable_qos(10))
        bridge.create_timer(0.02, shutdown_safe(self._watchdog))

    @locked
    def _on_clock(self, msg: Any) -> None:
        from altitude_lqg.nodes.common import stamp_to_s

        b = self.bridge
        t = stamp_to_s(msg.clock)
        if self.relay.tick_open:
            b.get_logger().warning("lockstep: a new clock before the last tick finished; finishing it now")
            self.finish_tick()
        b._t = t
        for m in b._pending_positions:
            b._handle_position(m, t)
        b._pending_positions.clear()
        b._maybe_publish_state(t)  # the controller's tick t sees PX4's state of t
        self._pending_clock = msg
        if self.relay.on_clock(self._controller_ready):
            self._relay()
        # else: the watchdog relays it once the controller is there

    def _controller_ready(self) -> bool:
        return self.relay_pub.get_subscription_count() > 0 and self.bridge.thrust_sub.get_publisher_count() > 0

    def _relay(self) -> None:
        finish_now = self.relay.relayed(time.monotonic())
        self.relay_pub.publish(self._pending_clock)
        if finish_now:
            self.finish_tick()

    @locked
    def _watchdog(self) -> None:
        b = self.bridge
        action = self.relay.watchdog(time.monotonic(), self._controller_ready)
        if action is Watchdog.RELAY:
            b.get_logger().info("lockstep: controller found, relaying the clock")
            self._relay()
        elif action is Watchdog.RESEND:
            b.get_logger().info("lockstep: no answer to the first clock yet; sending it again")
            self.relay_pub.publish(self._pending_clock)
        elif action is Watchdog.TIMEOUT:
            b.get_logger().warning(
                f"lockstep: no thrust_cmd within {b.cfg['lockstep_thrust_wait_s']} s of wall time; "
                "ticking on without waiting until it answers again"
            )
            self.finish_tick()

    def finish_tick(self) -> None:
        b = self.bridge
        self.relay.close()
        b._tick(b._t)
        k = b.counts
        self._ack_msg.data = [round(b._t * 1e9), k["setpoints"], k["control_modes"], k["commands"]]
        self.ack_pub.publish(self._ack_msg)


def make_node() -> Px4BridgeNode:
    return Px4BridgeNode()


def main(argv: list[str] | None = None) -> int:
    from altitude_lqg.nodes.common import run_node, wants_help

    args = list(sys.argv[1:] if argv is None else argv)
    if not wants_help(args):
        try:
            import_px4_msgs()  # before rclpy.init: a missing px4_msgs is one line and exit 2
        except UserError as err:
            print(f"px4_bridge: error: {err}", file=sys.stderr)
            return 2
    return run_node("px4_bridge", args, USAGE, make_node)


if __name__ == "__main__":
    sys.exit(main())
