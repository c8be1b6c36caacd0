"""`px4_bridge` (node `px4_bridge`): flies the altitude controller's thrust_cmd on a PX4 vehicle over uXRCE-DDS.

- thrust_cmd (std_msgs/Float64, thrust fraction in [0, 1]) -> at ``rate_hz``: OffboardControlMode
  (attitude = true) and VehicleAttitudeSetpoint with q_d level at the current yaw and
  thrust_body = [0, 0, -c], c = inverse thrust curve (THR_MDL_FAC) of the command.
  A LEVEL ATTITUDE SETPOINT HOLDS NO HORIZONTAL POSITION: the vehicle drifts with the wind unless
  ``horizontal_hold`` is on (a small position loop on local x/y giving roll/pitch).
- PX4's fused local position -> px4/altitude (geometry_msgs/PoseWithCovarianceStamped: z = altitude
  up, resets undone, covariance[14] = epv^2, stamp = ROS time of timestamp_sample) and
  px4/altitude_pose (geometry_msgs/PoseStamped) for the controller's pose input.
- Offboard and arming only on request (service ~/engage, or engage_on_start), after the setpoint
  stream has warmed up; ~/disarm disarms. If thrust_cmd stops for longer than thrust_timeout_s the
  bridge stops sending offboard setpoints and PX4's offboard-loss failsafe (COM_OF_LOSS_T,
  COM_OBL_RC_ACT) takes over; a returning thrust_cmd resumes the stream but does not re-engage.

Lockstep (simulation only, ``lockstep: true``): per /clock tick of the simulator the bridge publishes
the altitude samples that arrived, relays the clock to the controller (``lockstep_clock_topic``;
start the controller with ``-r /clock:=/px4_bridge/clock``), waits for its thrust_cmd, sends the
setpoints that are due and acknowledges the tick (``lockstep_ack_topic``, std_msgs/UInt64MultiArray
[t_ns, setpoints, control modes, commands sent]) so that the simulator can step.

    altitude-lqg px4_bridge [--ros-args -p thrust_model_factor:=0.3 -p engage_on_start:=true ...]
"""

from __future__ import annotations

import math
import sys
import time
from types import SimpleNamespace
from typing import Any

from rclpy.node import Node

from altitude_lqg.errors import UserError
from altitude_lqg.px4 import (
    BRIDGE_PARAMETERS,
    AltitudeSample,
    BridgeConfig,
    Command,
    LocalPositionInput,
    OffboardLink,
    attitude_setpoint,
    yaw_of,
)
from altitude_lqg.px4_lockstep import LockstepRelay, Watchdog

NODE_NAME = "px4_bridge"
# parameters that may change in flight; the rest are read-only
MUTABLE = ("thrust_timeout_s", "thrust_model_factor", "engage_warmup_s", "command_retry_s", "command_retries")
MUTABLE_HOLD = ("horizontal_hold", "hold_kp", "hold_kd", "hold_max_tilt_deg")
MISSING_PX4_MSGS = (
    "px4_msgs is not installed: build it in your ROS workspace as PX4 documents "
    "(https://docs.px4.io/main/en/ros2/user_guide), or run scripts/build_px4_msgs.sh and use "
    "altitude_lqg.px4_env for a pip venv"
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
  /fmu/out/vehicle_status_v4; pub /fmu/in/offboard_control_mode, /fmu/in/vehicle_attitude_setpoint_v1,
  /fmu/in/vehicle_command, px4/altitude, px4/altitude_pose, /diagnostics.
Services: ~/engage (std_srvs/Trigger: offboard + arm), ~/disarm (std_srvs/Trigger).
A level attitude setpoint holds no horizontal position: see horizontal_hold.
With the controller:
  altitude-lqg px4_bridge &
  altitude-lqg controller --ros-args -p sensor_source:=slam -p slam_topic:=px4/altitude_pose
"""
)


def import_px4_msgs() -> SimpleNamespace:
    """The px4_msgs classes the bridge uses; UserError (one line) when px4_msgs is missing or unusable."""
    try:
        from px4_msgs.msg import (
            OffboardControlMode,
            VehicleAttitude,
            VehicleAttitudeSetpoint,
            VehicleCommand,
            VehicleLocalPosition,
            VehicleStatus,
        )
    except ImportError as err:
        raise UserError(f"{MISSING_PX4_MSGS} ({err})") from None
    classes = (OffboardControlMode, VehicleAttitude, VehicleAttitudeSetpoint, VehicleCommand, VehicleLocalPosition)
    for cls in (*classes, VehicleStatus):
        try:
            # the C type support loads here; without the library path it fails (ImportError or rclpy's own)
            cls.__class__.__import_type_support__()
        except Exception as err:
            why = " ".join(str(err).split())
            raise UserError(f"px4_msgs found but its type support does not load: {why}") from None
        if getattr(cls, "_TYPE_SUPPORT", None) is None:
            raise UserError(f"px4_msgs found but the type support of {cls.__name__} did not load")
    return SimpleNamespace(
        OffboardControlMode=OffboardControlMode,
        VehicleAttitude=VehicleAttitude,
        VehicleAttitudeSetpoint=VehicleAttitudeSetpoint,
        VehicleCommand=VehicleCommand,
        VehicleLocalPosition=VehicleLocalPosition,
        VehicleStatus=VehicleStatus,
    )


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
        f"setpoints on {c['attitude_setpoint_topic']}, THR_MDL_FAC {float(c['thrust_model_factor']):g}, "  # type: ignore[arg-type]
        f"horizontal hold {'on' if hold else 'OFF (a level attitude holds no position)'}, "
        f"engage {'on start' if c['engage_on_start'] else 'on request (~/engage)'}"
    )


def diagnostic_array(node: Node, link: OffboardLink, values: dict[str, str]) -> Any:
    """The bridge's /diagnostics message: the link's status line and ``values``."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    healthy, text = link.status()
    status = DiagnosticStatus(
        level=DiagnosticStatus.OK if healthy else DiagnosticStatus.WARN,
        name=f"{node.get_fully_qualified_name()}: PX4 bridge",
        message=text,
        hardware_id="px4",
        values=[KeyValue(key=k, value=v) for k, v in values.items()],
    )
    arr = DiagnosticArray(status=[status])
    arr.header.stamp = node.get_clock().now().to_msg()
    return arr


class Px4BridgeNode(Node):
    """thrust_cmd -> PX4 attitude setpoints; PX4 local position -> px4/altitude; offboard handshake."""

    def __init__(self, px4: SimpleNamespace | None = None) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger

        from altitude_lqg.nodes.common import declare_spec, shutdown_safe, stream_qos

        self.px4 = px4 if px4 is not None else import_px4_msgs()
        super().__init__(NODE_NAME)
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
        self.hold = c.hold()
        self.hold_on = bool(c["horizontal_hold"])
        self.thrust_model_factor = float(c["thrust_model_factor"])  # type: ignore[arg-type]
        self.position = LocalPositionInput()
        self.lockstep = bool(c["lockstep"])
        self.period_s = 1.0 / float(c["rate_hz"])  # type: ignore[arg-type]
        self.u = math.nan
        self.yaw = math.nan
        self.pos: tuple[float, float, float, float] | None = None  # x, y, vx, vy (NED) when xy_valid
        self.counts = {"setpoints": 0, "control_modes": 0, "commands": 0, "altitude": 0, "z_invalid": 0}
        self._next_setpoint_t = -math.inf
        self.frame_id = str(c["frame_id"])

        px4 = self.px4
        qin, qout = px4_in_qos(), px4_out_qos()
        self.ocm_pub = self.create_publisher(px4.OffboardControlMode, str(c["offboard_control_mode_topic"]), qin)
        self.sp_pub = self.create_publisher(px4.VehicleAttitudeSetpoint, str(c["attitude_setpoint_topic"]), qin)
        self.cmd_pub = self.create_publisher(px4.VehicleCommand, str(c["vehicle_command_topic"]), qin)
        self.alt_pub, self.pose_pub = altitude_publishers(self, c)
        self.create_subscription(px4.VehicleAttitude, str(c["attitude_topic"]), self._on_attitude, qout)
        self.create_subscription(px4.VehicleLocalPosition, str(c["local_position_topic"]), self._on_position, qout)
        self.create_subscription(px4.VehicleStatus, str(c["status_topic"]), self._on_status, qout)
        self.thrust_sub = self.create_subscription(
            Float64, str(c["thrust_topic"]), shutdown_safe(self._on_thrust), stream_qos(self.lockstep)
        )
        self.create_service(Trigger, "~/engage", self._srv_engage)
        self.create_service(Trigger, "~/disarm", self._srv_disarm)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(1.0 / float(c["diagnostics_rate_hz"]), shutdown_safe(self._publish_diagnostics))  # type: ignore[arg-type]

        # lockstep: the tick being served, the samples waiting for it, the handshake's counting
        self._t = 0.0
        self._pending_positions: list[Any] = []
        self._pending_clock: Any = None
        self.relay = LockstepRelay(float(c["lockstep_thrust_wait_s"]))  # type: ignore[arg-type]
        if self.lockstep:
            self._create_lockstep(c)
        else:
            self.create_timer(self.period_s, shutdown_safe(self._on_timer))
        if c["engage_on_start"]:
            self.get_logger().info(self.link.request_engage())
        self.get_logger().info(startup_line(c))

    def _create_lockstep(self, c: BridgeConfig) -> None:
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import UInt64MultiArray

        from altitude_lqg.nodes.common import reliable_qos, shutdown_safe

        self._ack_msg = UInt64MultiArray()
        self.relay_pub = self.create_publisher(Clock, str(c["lockstep_clock_topic"]), reliable_qos(10))
        self.ack_pub = self.create_publisher(UInt64MultiArray, str(c["lockstep_ack_topic"]), reliable_qos(100))
        self.create_subscription(Clock, str(c["clock_topic"]), shutdown_safe(self._on_clock), reliable_qos(10))
        self.create_timer(0.02, shutdown_safe(self._lockstep_watchdog))

    # -- parameters --------------------------------------------------------------------------------

    def _validate(self, params: list[Any]) -> Any:
        return validation_result(self._values, params)

    def _apply(self, params: list[Any]) -> None:
        for p in params:
            if p.name in self._values:
                self._values[p.name] = p.value
        if not hasattr(self, "link"):
            return  # declaration: the constructor builds everything from the values
        self.cfg = BridgeConfig.from_values(self._values)
        names = {p.name for p in params}
        if names & set(MUTABLE):
            self.link.config = self.cfg.link
            self.thrust_model_factor = float(self.cfg["thrust_model_factor"])  # type: ignore[arg-type]
        if names & set(MUTABLE_HOLD):
            ref = self.hold.ref
            self.hold = self.cfg.hold()
            self.hold.ref = ref if self.hold_on and bool(self.cfg["horizontal_hold"]) else None
            self.hold_on = bool(self.cfg["horizontal_hold"])
        self.get_logger().info(f"parameters set: {', '.join(sorted(names))}")

    # -- services ----------------------------------------------------------------------------------

    def _srv_engage(self, request: Any, response: Any) -> Any:
        response.message = self.link.request_engage()
        response.success = True
        self.get_logger().info(response.message)
        return response

    def _srv_disarm(self, request: Any, response: Any) -> Any:
        response.message = self.link.request_disarm()
        response.success = True
        self.get_logger().info(response.message)
        return response

    # -- inputs ------------------------------------------------------------------------------------

    def _now(self) -> float:
        return self._t if self.lockstep else self.get_clock().now().nanoseconds * 1e-9

    def _on_thrust(self, msg: Any) -> None:
        u = float(msg.data)
        if not math.isfinite(u):
            self.get_logger().warning(f"thrust_cmd {u!r} rejected", throttle_duration_sec=2.0)
        else:
            self.u = min(max(u, 0.0), 1.0)
            self.link.on_thrust(self._now())
        if self.lockstep and self.relay.on_thrust(time.monotonic()):
            self._finish_tick()

    def _on_attitude(self, msg: Any) -> None:
        q = [float(v) for v in msg.q]
        if all(math.isfinite(v) for v in q) and any(q):
            self.yaw = yaw_of(q)

    def _on_status(self, msg: Any) -> None:
        self.link.on_status(int(msg.nav_state), int(msg.arming_state))
        self._log_events()

    def _on_position(self, msg: Any) -> None:
        if self.lockstep:
            self._pending_positions.append(msg)  # published at the simulator's tick (see module doc)
        else:
            self._handle_position(msg, self._now())

    def _handle_position(self, msg: Any, now: float) -> None:
        self.pos = self.position.horizontal(msg)
        sample = self.position.sample(msg, now)
        if sample is None:
            self.counts["z_invalid"] += 1
            self.get_logger().warning("PX4 local position: z not valid, no altitude sent", throttle_duration_sec=2.0)
            return
        alt_msg, pose_msg = altitude_messages(sample, self.frame_id)
        if self.alt_pub is not None:
            self.alt_pub.publish(alt_msg)
        if self.pose_pub is not None:
            self.pose_pub.publish(pose_msg)
        self.counts["altitude"] += 1

    # -- output ------------------------------------------------------------------------------------

    def _on_timer(self) -> None:
        self._tick(self._now())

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
        stamp_us = max(0, round(now * 1e6))  # ROS time, as px4_ros_com stamps (PX4's timesync maps it)
        for cmd in commands:
            self._send_command(cmd, stamp_us)
        if stream and math.isfinite(self.u):
            self._send_setpoint(stamp_us)
        else:
            self.hold.reset()  # PX4 flies meanwhile: hold where the vehicle is when the stream resumes
        self._log_events()

    def _send_setpoint(self, stamp_us: int) -> None:
        px4 = self.px4
        hold = self.hold if self.hold_on else None
        q, c = attitude_setpoint(self.u, self.yaw, self.pos, hold, self.thrust_model_factor)
        sp = px4.VehicleAttitudeSetpoint(timestamp=stamp_us)
        sp.q_d = [float(v) for v in q]
        sp.thrust_body = [0.0, 0.0, -float(c)]
        sp.yaw_sp_move_rate = math.nan
        self.ocm_pub.publish(px4.OffboardControlMode(timestamp=stamp_us, attitude=True))
        self.sp_pub.publish(sp)
        self.counts["control_modes"] += 1
        self.counts["setpoints"] += 1

    def _send_command(self, cmd: Command, stamp_us: int) -> None:
        self.cmd_pub.publish(vehicle_command(self.px4, cmd, self.cfg, stamp_us))
        self.counts["commands"] += 1
        self.get_logger().info(f"VehicleCommand {cmd.command} ({cmd.param1:g}, {cmd.param2:g}) sent")

    def _log_events(self) -> None:
        for line in self.link.events:
            self.get_logger().info(line)
        self.link.events.clear()

    # -- lockstep (the counting is px4_lockstep.LockstepRelay's) -------------------------------------

    def _on_clock(self, msg: Any) -> None:
        from altitude_lqg.nodes.common import stamp_to_s

        t = stamp_to_s(msg.clock)
        if self.relay.tick_open:
            self.get_logger().warning("lockstep: a new clock before the last tick finished; finishing it now")
            self._finish_tick()
        self._t = t
        for m in self._pending_positions:
            self._handle_position(m, t)
        self._pending_positions.clear()
        self._pending_clock = msg
        if self.relay.on_clock(self._controller_ready):
            self._relay()
        # else: the watchdog relays it once the controller is there

    def _controller_ready(self) -> bool:
        return self.relay_pub.get_subscription_count() > 0 and self.thrust_sub.get_publisher_count() > 0

    def _relay(self) -> None:
        finish_now = self.relay.relayed(time.monotonic())
        self.relay_pub.publish(self._pending_clock)
        if finish_now:
            self._finish_tick()

    def _lockstep_watchdog(self) -> None:
        action = self.relay.watchdog(time.monotonic(), self._controller_ready)
        if action is Watchdog.RELAY:
            self.get_logger().info("lockstep: controller found, relaying the clock")
            self._relay()
        elif action is Watchdog.RESEND:
            self.get_logger().info("lockstep: no answer to the first clock yet; sending it again")
            self.relay_pub.publish(self._pending_clock)
        elif action is Watchdog.TIMEOUT:
            self.get_logger().warning(
                f"lockstep: no thrust_cmd within {self.cfg['lockstep_thrust_wait_s']} s of wall time; "
                "ticking on without waiting until it answers again"
            )
            self._finish_tick()

    def _finish_tick(self) -> None:
        self.relay.close()
        self._tick(self._t)
        k = self.counts
        self._ack_msg.data = [round(self._t * 1e9), k["setpoints"], k["control_modes"], k["commands"]]
        self.ack_pub.publish(self._ack_msg)

    # -- diagnostics -------------------------------------------------------------------------------

    def diagnostics_values(self) -> dict[str, str]:
        link = self.link
        return {
            **{k: str(v) for k, v in self.counts.items()},
            "streaming": str(link.stream_since_s is not None),
            "engaged": str(link.engaged),
            "nav_state": str(link.nav_state),
            "arming_state": str(link.arming_state),
            "thrust_timeouts": str(link.timeouts),
            "px4_clock_offset_s": f"{self.position.clock_map.offset_s:.6f}",
            "z_resets": str(self.position.altitude.resets),
            "horizontal_hold": str(self.hold_on),
        }

    def _publish_diagnostics(self) -> None:
        self.diag_pub.publish(diagnostic_array(self, self.link, self.diagnostics_values()))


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
