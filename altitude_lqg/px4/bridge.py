"""PX4-specific pieces of the `px4_bridge`, free of ROS: thrust curve, attitude, local position, parameters.

- Thrust: PX4's output driver maps its normalised thrust setpoint ``c`` to the motor signal through the
  inverse of the ``THR_MDL_FAC`` curve, so on a vehicle whose THR_MDL_FAC matches its motors ``c`` is
  already linear in thrust. What is left is a *residual* curvature r (``thrust_model_factor``, 0 on a
  tuned vehicle): thrust fraction ``(1 - r) c + r c^2``. The controller commands the thrust fraction
  ``u``, so the bridge sends :func:`inverse_thrust_curve` (u, r), which is u itself for r = 0.
- Quaternions are PX4's: Hamilton, ``[w, x, y, z]``, rotating the FRD body frame into NED.
- PX4 stamps are in PX4's clock (since boot) or, with UXRCE_DDS_SYNCT on, already in the agent's:
  :class:`~altitude_lqg.px4.clock.Px4ClockMapper` maps either to ROS time.
- :class:`LocalPositionInput` turns PX4's local position into the altitude sample the bridge publishes
  (stamped at PX4's sample time, resets undone); :func:`attitude_setpoint` is the attitude and
  normalised thrust sent for a thrust command (level, or tilted by :class:`HorizontalHold`).
- :data:`BRIDGE_PARAMETERS` is the one table of the bridge's parameters (:class:`BridgeConfig` validates).
- The offboard state machine (streaming, engagement, staleness, PX4's answers, the loss action, the
  yaw latch) is :mod:`altitude_lqg.px4.link`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.parameters import Param
from altitude_lqg.px4.clock import Px4ClockMapper

# PX4 constants used on the wire are defined with the link; re-exported for the fake PX4 and the tests
from altitude_lqg.px4.link import ARMING_STATE_ARMED as ARMING_STATE_ARMED
from altitude_lqg.px4.link import ARMING_STATE_DISARMED as ARMING_STATE_DISARMED
from altitude_lqg.px4.link import NAVIGATION_STATE_AUTO_LAND as NAVIGATION_STATE_AUTO_LAND
from altitude_lqg.px4.link import NAVIGATION_STATE_AUTO_LOITER as NAVIGATION_STATE_AUTO_LOITER
from altitude_lqg.px4.link import NAVIGATION_STATE_OFFBOARD as NAVIGATION_STATE_OFFBOARD
from altitude_lqg.px4.link import ON_THRUST_LOSS, YAW_MODES, LinkConfig, YawLatch
from altitude_lqg.px4.link import VEHICLE_CMD_COMPONENT_ARM_DISARM as VEHICLE_CMD_COMPONENT_ARM_DISARM
from altitude_lqg.px4.link import VEHICLE_CMD_DO_SET_MODE as VEHICLE_CMD_DO_SET_MODE

GRAVITY = 9.81


# -- thrust curve --------------------------------------------------------------------------------


def check_thrust_model_factor(f: float) -> float:
    if not (math.isfinite(f) and 0.0 <= f <= 1.0):
        raise UserError(f"thrust_model_factor must be in [0, 1], got {f!r}")
    return float(f)


def thrust_curve(c: float, f: float) -> float:
    """Thrust fraction of PX4's normalised thrust c (clipped to [0, 1]) for THR_MDL_FAC f."""
    c = min(max(c, 0.0), 1.0)
    return (1.0 - f) * c + f * c * c


def inverse_thrust_curve(u: float, f: float) -> float:
    """PX4 normalised thrust c in [0, 1] with thrust_curve(c, f) = u (u clipped to [0, 1]; NaN -> 0)."""
    if not u > 0.0:  # also NaN: motors at idle rather than an undefined command
        return 0.0
    u = min(u, 1.0)
    if f < 1e-9:
        return u
    # f c^2 + (1 - f) c - u = 0, the positive root in a form without cancellation for small f
    return 2.0 * u / ((1.0 - f) + math.sqrt((1.0 - f) ** 2 + 4.0 * f * u))


# -- attitude --------------------------------------------------------------------------------------


def yaw_of(q: Sequence[float]) -> float:
    """Yaw [rad] of a PX4 quaternion [w, x, y, z] (ZYX Euler angles)."""
    w, x, y, z = (float(v) for v in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def tilt_cosine(q: Sequence[float]) -> float:
    """cos(roll) cos(pitch): the share of body thrust that points up (the NED z-axis of the body z-axis)."""
    w, x, y, z = (float(v) for v in q)
    n2 = w * w + x * x + y * y + z * z
    return 1.0 - 2.0 * (x * x + y * y) / n2 if n2 > 0 else 1.0


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """PX4 quaternion [w, x, y, z] of ZYX Euler angles [rad]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def level_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Level attitude (roll = pitch = 0) at the given yaw."""
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def body_z_in_ned(q: Sequence[float]) -> tuple[float, float, float]:
    """The body z-axis (FRD: down) expressed in NED; thrust acts along minus this vector."""
    w, x, y, z = (float(v) for v in q)
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


# -- local position --------------------------------------------------------------------------------


class AltitudeTracker:
    """PX4 local position -> continuous altitude up [m]: -z with the vertical resets (z_reset_counter, delta_z) undone.

    PX4 moves its z estimate by delta_z at a reset and counts the reset; summing the deltas keeps the
    altitude given to the controller continuous (the controller's observer would see a step otherwise).
    """

    def __init__(self) -> None:
        self._counter: int | None = None
        self.shift_m = 0.0
        self.resets = 0

    def __call__(self, z_m: float, z_reset_counter: int, delta_z_m: float) -> float:
        if self._counter is not None and z_reset_counter != self._counter and math.isfinite(delta_z_m):
            self.shift_m += delta_z_m
            self.resets += 1
        self._counter = int(z_reset_counter)
        return -(z_m - self.shift_m)


@dataclass(frozen=True)
class AltitudeSample:
    """One altitude for the controller: altitude up [m], its stamp [s, ROS time], variance [m^2] (0: unknown)."""

    altitude_m: float
    stamp_s: float
    variance_m2: float


class LocalPositionInput:
    """PX4 VehicleLocalPosition (any object with its fields) -> the horizontal state and the altitude sample.

    Holds the clock map (PX4 ``timestamp`` against the reception time) and the reset tracker, so that
    the sample is stamped at PX4's ``timestamp_sample`` in ROS time and stays continuous across resets.
    """

    def __init__(self) -> None:
        self.clock_map = Px4ClockMapper()
        self.altitude = AltitudeTracker()

    @staticmethod
    def horizontal(msg: Any) -> tuple[float, float, float, float] | None:
        """x, y, vx, vy (NED) when PX4 says position and velocity are valid, else None."""
        if msg.xy_valid and msg.v_xy_valid:
            return (float(msg.x), float(msg.y), float(msg.vx), float(msg.vy))
        return None

    def sample(self, msg: Any, now_s: float) -> AltitudeSample | None:
        """The altitude of ``msg`` received at ``now_s`` [s, ROS time]; None when z is not valid."""
        z = float(msg.z)
        if not (msg.z_valid and math.isfinite(z)):
            return None
        if msg.timestamp > 0:
            self.clock_map.observe(int(msg.timestamp), now_s)
        altitude = self.altitude(z, int(msg.z_reset_counter), float(msg.delta_z))
        sample_us = int(msg.timestamp_sample) or int(msg.timestamp)
        stamp_s = self.clock_map.to_ros(sample_us) if self.clock_map.ready and sample_us > 0 else now_s
        epv = float(msg.epv)
        return AltitudeSample(altitude, stamp_s, epv * epv if math.isfinite(epv) and epv > 0 else 0.0)


# -- horizontal hold ---------------------------------------------------------------------------------


@dataclass
class HorizontalHold:
    """A small PD position loop on local x/y (NED) giving roll/pitch; it holds the position it was started at.

    Desired horizontal acceleration a = -kp (p - p0) - kd v, turned into tilt at the current yaw
    (small angles: a_forward = -g tan(pitch), a_right = g tan(roll) / cos(pitch)), limited to max_tilt.
    """

    kp: float = 0.5
    kd: float = 1.2
    max_tilt_rad: float = math.radians(10.0)
    ref: tuple[float, float] | None = None

    def reset(self) -> None:
        self.ref = None

    def attitude(self, x: float, y: float, vx: float, vy: float, yaw: float) -> tuple[float, float]:
        if self.ref is None:
            self.ref = (x, y)
        an = -self.kp * (x - self.ref[0]) - self.kd * vx
        ae = -self.kp * (y - self.ref[1]) - self.kd * vy
        cy, sy = math.cos(yaw), math.sin(yaw)
        a_fwd = cy * an + sy * ae
        a_right = -sy * an + cy * ae
        pitch = math.atan2(-a_fwd, GRAVITY)
        roll = math.atan2(a_right * math.cos(pitch), GRAVITY)
        lim = self.max_tilt_rad
        return min(max(roll, -lim), lim), min(max(pitch, -lim), lim)


def attitude_setpoint(
    u: float,
    yaw: float,
    pos: tuple[float, float, float, float] | None,
    hold: HorizontalHold | None,
    thrust_model_factor: float,
) -> tuple[tuple[float, float, float, float], float]:
    """The attitude setpoint of thrust fraction ``u`` at ``yaw``: quaternion [w, x, y, z] and PX4 normalised thrust.

    Level, unless ``hold`` is given and the horizontal state ``pos`` (x, y, vx, vy) is known: then the
    hold's roll/pitch, with the thrust divided by their cosines so that its vertical share stays ``u``.
    """
    if hold is not None and pos is not None:
        roll, pitch = hold.attitude(*pos, yaw)
        q = quaternion_from_euler(roll, pitch, yaw)
        u = u / max(math.cos(roll) * math.cos(pitch), 0.5)  # keep the vertical share of the thrust
    else:
        q = level_quaternion(yaw)
    return q, inverse_thrust_curve(u, thrust_model_factor)


# -- bridge parameters --------------------------------------------------------------------------------

# The one table of the px4_bridge's parameters, in the spec form of the other nodes (params.Param: the
# node declares them with nodes.common.declare_spec); BridgeConfig.from_values validates a set of values.


def _p(name: str, default: object, description: str, **kw: Any) -> Param:
    return Param(name, description, default=default, **kw)


RO = {"read_only": True}
OPTIONAL_TOPICS = ("altitude_topic", "altitude_pose_topic", "state_topic")  # '' = not published
BRIDGE_PARAMETERS: tuple[Param, ...] = (
    _p("rate_hz", 100.0, "attitude setpoint rate [Hz]", lo=20.0, hi=250.0, **RO),
    _p("thrust_timeout_s", 0.2, "no thrust_cmd this long: stop the setpoints (on_thrust_loss) [s]", lo=0.01, hi=10.0),
    _p(
        "on_thrust_loss",
        "stop_stream",
        "when the stream stops while PX4 flies it: stop_stream (PX4's COM_OF_LOSS_T, then COM_OBL_RC_ACT), "
        "hold or land (that mode commanded at once)",
        choices=ON_THRUST_LOSS,
    ),
    _p(
        "thrust_model_factor",
        0.0,
        "residual thrust curvature r after PX4's THR_MDL_FAC linearisation: thrust ~ (1-r) c + r c^2 "
        "(0: PX4's setpoint linear in thrust; identify reports it)",
        lo=0.0,
        hi=1.0,
    ),
    _p("status_timeout_s", 1.0, "vehicle_status older than this: not engaged, diagnostics ERROR [s]", lo=0.05, hi=10.0),
    _p("attitude_timeout_s", 0.1, "vehicle_attitude older than this: yaw stale, no setpoints [s]", lo=0.01, hi=5.0),
    _p(
        "local_position_timeout_s",
        0.1,
        "vehicle_local_position older than this: altitude stale, no setpoints [s]",
        lo=0.01,
        hi=5.0,
    ),
    _p(
        "yaw_mode",
        "latch",
        "setpoint yaw: latch (the vehicle's, held from the moment PX4 flies the setpoints) or fixed (yaw_setpoint_deg)",
        choices=YAW_MODES,
    ),
    _p("yaw_setpoint_deg", 0.0, "the yaw setpoint of yaw_mode fixed (NED, from north) [deg]", lo=-180.0, hi=180.0),
    _p("engage_on_start", False, "switch PX4 to offboard and arm once the setpoint stream has warmed up", **RO),
    _p("engage_warmup_s", 1.0, "setpoint stream time before the offboard switch [s]", lo=0.1, hi=30.0),
    _p("command_retry_s", 0.5, "resend offboard/arm commands after [s]", lo=0.05, hi=10.0),
    _p("command_retries", 10, "tries before an offboard/arm request gives up", lo=1, hi=1000),
    _p(
        "service_wait_s",
        5.0,
        "~/engage and ~/disarm wait this long (wall time) for PX4's answer before they reply [s]",
        lo=0.0,
        hi=60.0,
    ),
    _p("px4_namespace", "", "PX4's topic namespace (px4_1, ...: /px4_1/fmu/...); prefixes every /fmu topic", **RO),
    _p("target_system", 1, "MAVLink system id of the PX4 vehicle (its MAV_SYS_ID)", lo=0, hi=255),
    _p("target_component", 1, "MAVLink component id of PX4", lo=0, hi=255),
    _p("source_system", 1, "our MAVLink system id in commands", lo=0, hi=255),
    _p("source_component", 1, "our MAVLink component id in commands", lo=0, hi=65535),
    _p("horizontal_hold", False, "hold the horizontal position with roll/pitch (off: level attitude, position drifts)"),
    _p("hold_kp", 0.5, "horizontal hold position gain [1/s^2]", lo=0.0, hi=10.0),
    _p("hold_kd", 1.2, "horizontal hold velocity gain [1/s]", lo=0.0, hi=20.0),
    _p("hold_max_tilt_deg", 10.0, "horizontal hold tilt limit [deg]", lo=0.0, hi=35.0),
    _p("thrust_topic", "thrust_cmd", "std_msgs/Float64 thrust command in [0, 1]", **RO),
    _p("altitude_topic", "px4/altitude", "geometry_msgs/PoseWithCovarianceStamped altitude out ('' = off)", **RO),
    _p("altitude_pose_topic", "px4/altitude_pose", "geometry_msgs/PoseStamped altitude out ('' = off)", **RO),
    _p(
        "state_topic",
        "px4/state",
        "std_msgs/Float64MultiArray PX4 state for the controller: engaged, armed, landed, nav_state, "
        "thrust_flown ('' = off)",
        **RO,
    ),
    _p("frame_id", "odom", "frame_id of the altitude messages", **RO),
    _p("offboard_control_mode_topic", "/fmu/in/offboard_control_mode", "px4_msgs/OffboardControlMode topic", **RO),
    _p(
        "attitude_setpoint_topic",
        "/fmu/in/vehicle_attitude_setpoint_v1",
        "px4_msgs/VehicleAttitudeSetpoint topic (PX4 1.15: no _v1)",
        **RO,
    ),
    _p("vehicle_command_topic", "/fmu/in/vehicle_command", "px4_msgs/VehicleCommand topic", **RO),
    _p("attitude_topic", "/fmu/out/vehicle_attitude", "px4_msgs/VehicleAttitude topic", **RO),
    _p(
        "local_position_topic",
        "/fmu/out/vehicle_local_position_v1",
        "px4_msgs/VehicleLocalPosition topic (PX4 1.15: no _v1)",
        **RO,
    ),
    _p("status_topic", "/fmu/out/vehicle_status_v4", "px4_msgs/VehicleStatus topic (PX4 1.15: vehicle_status)", **RO),
    _p(
        "command_ack_topic",
        "/fmu/out/vehicle_command_ack_v1",
        "px4_msgs/VehicleCommandAck topic (PX4 1.15: vehicle_command_ack)",
        **RO,
    ),
    _p("land_detected_topic", "/fmu/out/vehicle_land_detected", "px4_msgs/VehicleLandDetected topic", **RO),
    _p("timesync_topic", "/fmu/out/timesync_status", "px4_msgs/TimesyncStatus topic (UXRCE_DDS_SYNCT on)", **RO),
    _p("lockstep", False, "simulation lockstep: relay /clock to the controller, acknowledge each tick", **RO),
    _p("clock_topic", "/clock", "lockstep: the simulator's clock", **RO),
    _p("lockstep_clock_topic", "~/clock", "lockstep: the clock relayed to the controller", **RO),
    _p("lockstep_ack_topic", "~/lockstep_ack", "lockstep: per-tick acknowledgement", **RO),
    # longer than Fast DDS's 3 s heartbeat period: a sample a stopped (or starved) controller missed is
    # repaired within one period, and a wait shorter than that turns a stall into a lost controller
    _p("lockstep_thrust_wait_s", 10.0, "lockstep: wall time a tick waits for thrust_cmd [s]", lo=0.01, hi=60.0),
    _p("diagnostics_rate_hz", 1.0, "/diagnostics rate [Hz]", lo=0.1, hi=50.0, **RO),
)


@dataclass(frozen=True)
class BridgeConfig:
    """The validated values of :data:`BRIDGE_PARAMETERS`."""

    values: dict[str, object]

    @classmethod
    def from_values(cls, values: dict[str, object]) -> BridgeConfig:
        """Check ranges and types (raises UserError with the reason), as the node does before declaring."""
        out = dict(values)
        for p in BRIDGE_PARAMETERS:
            name, default = p.name, p.default
            v = out.get(name, default)
            if isinstance(default, bool):
                if not isinstance(v, bool):
                    raise UserError(f"{name} must be true or false, got {v!r}")
            elif isinstance(default, (int, float)):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                    raise UserError(f"{name} must be a finite number, got {v!r}")
                if p.integer and int(v) != v:
                    raise UserError(f"{name} must be an integer, got {v!r}")
                lo, hi = p.lo, p.hi
                if lo is not None and hi is not None and not lo <= float(v) <= hi:
                    raise UserError(f"{name} must be in [{lo}, {hi}], got {v!r}")
                v = int(v) if p.integer else float(v)
            elif isinstance(default, str):
                if not isinstance(v, str):
                    raise UserError(f"{name} must be a string, got {v!r}")
                if name.endswith("_topic") and not v and name not in OPTIONAL_TOPICS:
                    raise UserError(f"{name} must not be empty")
                if p.choices and v not in p.choices:
                    raise UserError(f"{name} must be one of {', '.join(p.choices)}, got {v!r}")
                if name == "px4_namespace" and not _valid_namespace(v):
                    raise UserError(f"px4_namespace must be a name like px4_1 (letters, digits, _), got {v!r}")
            out[name] = v
        unknown = set(out) - {p.name for p in BRIDGE_PARAMETERS}
        if unknown:
            raise UserError(f"unknown px4_bridge parameter(s): {', '.join(sorted(unknown))}")
        return cls(out)

    def __getitem__(self, name: str) -> object:
        return self.values[name]

    def topic(self, name: str) -> str:
        """The topic of parameter ``name``; PX4's /fmu topics under ``px4_namespace`` (PX4's multi-vehicle
        prefix: /px4_1/fmu/...), the bridge's own names as they are (the node's namespace applies)."""
        t = str(self.values[name])
        ns = str(self.values["px4_namespace"]).strip("/")
        return f"/{ns}{t}" if ns and t.startswith("/fmu/") else t

    @property
    def link(self) -> LinkConfig:
        v = self.values
        return LinkConfig(
            thrust_timeout_s=float(v["thrust_timeout_s"]),  # type: ignore[arg-type]
            warmup_s=float(v["engage_warmup_s"]),  # type: ignore[arg-type]
            retry_s=float(v["command_retry_s"]),  # type: ignore[arg-type]
            max_retries=int(v["command_retries"]),  # type: ignore[call-overload]
            on_thrust_loss=str(v["on_thrust_loss"]),
            status_timeout_s=float(v["status_timeout_s"]),  # type: ignore[arg-type]
            attitude_timeout_s=float(v["attitude_timeout_s"]),  # type: ignore[arg-type]
            local_position_timeout_s=float(v["local_position_timeout_s"]),  # type: ignore[arg-type]
        )

    def yaw_latch(self) -> YawLatch:
        return YawLatch(str(self.values["yaw_mode"]), math.radians(float(self.values["yaw_setpoint_deg"])))  # type: ignore[arg-type]

    def hold(self) -> HorizontalHold:
        v = self.values
        return HorizontalHold(
            kp=float(v["hold_kp"]),  # type: ignore[arg-type]
            kd=float(v["hold_kd"]),  # type: ignore[arg-type]
            max_tilt_rad=math.radians(float(v["hold_max_tilt_deg"])),  # type: ignore[arg-type]
        )


def _valid_namespace(ns: str) -> bool:
    parts = ns.strip("/").split("/") if ns.strip("/") else []
    return all(p and (p[0].isalpha() or p[0] == "_") and all(ch.isalnum() or ch == "_" for ch in p) for p in parts)
