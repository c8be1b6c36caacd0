"""PX4-specific pieces of the `px4_bridge`, free of ROS: thrust curve, attitude, clocks, offboard handshake.

- PX4's normalised thrust ``c`` in [0, 1] gives a thrust fraction ``(1 - f) c + f c^2``
  (``THR_MDL_FAC`` = f); the controller commands the thrust fraction ``u``, so the bridge sends
  :func:`inverse_thrust_curve` (u, f).
- Quaternions are PX4's: Hamilton, ``[w, x, y, z]``, rotating the FRD body frame into NED.
- PX4 stamps are microseconds since PX4's boot; :class:`Px4ClockMapper` maps them to ROS time with
  the smallest offset between reception time and stamp seen in a sliding window (the transport only
  ever adds delay, so the smallest offset is the closest to the true one).
- :class:`LocalPositionInput` turns PX4's local position into the altitude sample the bridge publishes
  (stamped at PX4's sample time, resets undone); :func:`attitude_setpoint` is the attitude and
  normalised thrust sent for a thrust command (level, or tilted by :class:`HorizontalHold`).
- :data:`BRIDGE_PARAMETERS` is the one table of the bridge's parameters (:class:`BridgeConfig` validates).
- :class:`OffboardLink` is the offboard state machine: stream setpoints while ``thrust_cmd`` is fresh,
  switch to offboard and arm only on request, after the stream has run for a warm-up time, and stop
  streaming when ``thrust_cmd`` goes quiet so that PX4's own offboard-loss failsafe takes over.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from altitude_lqg.errors import UserError
from altitude_lqg.params import Param

# PX4 constants used on the wire (px4_msgs VehicleCommand / VehicleStatus)
VEHICLE_CMD_DO_SET_MODE = 176
VEHICLE_CMD_COMPONENT_ARM_DISARM = 400
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6.0
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1.0
NAVIGATION_STATE_OFFBOARD = 14
NAVIGATION_STATE_AUTO_LAND = 18
ARMING_STATE_DISARMED = 1
ARMING_STATE_ARMED = 2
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


# -- PX4 time --------------------------------------------------------------------------------------


class Px4ClockMapper:
    """PX4 microseconds since boot -> ROS time [s]: ros = px4_us * 1e-6 + offset.

    ``observe(px4_us, received_s)`` feeds a message's PX4 ``timestamp`` and its reception time; the
    offset is the smallest (received - stamp) over the last ``window`` observations. A stamp that jumps
    back by more than ``reboot_s`` (PX4 rebooted) restarts the estimate.
    """

    def __init__(self, window: int = 200, reboot_s: float = 1.0) -> None:
        self.window = int(window)
        self.reboot_s = float(reboot_s)
        self._offsets: deque[float] = deque(maxlen=self.window)
        self._last_px4_s = -math.inf
        self.resets = 0

    @property
    def ready(self) -> bool:
        return bool(self._offsets)

    @property
    def offset_s(self) -> float:
        return min(self._offsets) if self._offsets else math.nan

    def observe(self, px4_us: int, received_s: float) -> None:
        px4_s = px4_us * 1e-6
        if px4_s < self._last_px4_s - self.reboot_s:
            self._offsets.clear()
            self.resets += 1
        self._last_px4_s = px4_s
        self._offsets.append(received_s - px4_s)

    def to_ros(self, px4_us: int) -> float:
        return px4_us * 1e-6 + self.offset_s

    def to_px4_us(self, ros_s: float) -> int:
        """A ROS time as a PX4 stamp (for the stamps of messages sent to PX4); 0 before the first observation."""
        return max(0, round((ros_s - self.offset_s) * 1e6)) if self._offsets else 0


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


# -- offboard state machine --------------------------------------------------------------------------


@dataclass(frozen=True)
class LinkConfig:
    thrust_timeout_s: float = 0.2
    warmup_s: float = 1.0
    retry_s: float = 0.5
    max_retries: int = 10


@dataclass
class Command:
    """A VehicleCommand to send: command id and param1/param2."""

    command: int
    param1: float = 0.0
    param2: float = 0.0


# MAV_CMD_DO_SET_MODE with the custom-mode flag and PX4 main mode OFFBOARD
OFFBOARD_MODE_COMMAND = Command(
    VEHICLE_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_CUSTOM_MAIN_MODE_OFFBOARD
)


@dataclass
class OffboardLink:
    """Streaming, engagement (offboard + arm on request) and the thrust_cmd timeout, as named conditions.

    ``step(now)`` returns whether to send setpoints this tick and the commands to send. Times in
    seconds on one clock (the node's).
    """

    config: LinkConfig = field(default_factory=LinkConfig)
    last_thrust_s: float = -math.inf
    stream_since_s: float | None = None
    nav_state: int | None = None
    arming_state: int | None = None
    engage_requested: bool = False
    disarm_requested: bool = False
    _next_try_s: float = -math.inf
    _tries: int = 0
    events: list[str] = field(default_factory=list)
    timeouts: int = 0

    def on_thrust(self, now: float) -> None:
        self.last_thrust_s = now

    def on_status(self, nav_state: int, arming_state: int) -> None:
        if (nav_state, arming_state) != (self.nav_state, self.arming_state):
            self.events.append(f"PX4 status: nav_state {nav_state}, arming_state {arming_state}")
        self.nav_state, self.arming_state = int(nav_state), int(arming_state)

    @property
    def engaged(self) -> bool:
        return self.nav_state == NAVIGATION_STATE_OFFBOARD and self.arming_state == ARMING_STATE_ARMED

    def status(self) -> tuple[bool, str]:
        """(healthy, one line) for the diagnostics: not healthy while no fresh thrust_cmd is streamed."""
        if self.stream_since_s is None:
            return False, "no fresh thrust_cmd: not streaming setpoints"
        if self.engaged:
            return True, "offboard, armed: flying thrust_cmd"
        return True, "streaming setpoints, not engaged"

    def request_engage(self) -> str:
        self.engage_requested = True
        self.disarm_requested = False
        self._tries = 0
        self._next_try_s = -math.inf
        return "offboard and arm requested; sent once the setpoint stream has warmed up"

    def request_disarm(self) -> str:
        self.disarm_requested = True
        self.engage_requested = False
        self._tries = 0
        self._next_try_s = -math.inf
        return "disarm requested"

    def step(self, now: float) -> tuple[bool, list[Command]]:
        thrust_fresh = now - self.last_thrust_s <= self.config.thrust_timeout_s
        if not thrust_fresh:
            if self.stream_since_s is not None:
                self.timeouts += 1
                self.events.append(
                    f"thrust_cmd silent for more than {self.config.thrust_timeout_s:g} s: offboard setpoints "
                    "stopped, PX4's offboard-loss failsafe takes over"
                )
                if self.engage_requested and not self.engaged:
                    self.events.append("pending offboard/arm request cancelled")
                self.engage_requested = False
            self.stream_since_s = None
            return False, self._disarm_commands(now)
        if self.stream_since_s is None:
            self.stream_since_s = now
            self.events.append("thrust_cmd fresh: streaming offboard setpoints")
        commands = self._disarm_commands(now)
        stream_warm = now - self.stream_since_s >= self.config.warmup_s
        if self.engage_requested and stream_warm and now >= self._next_try_s:
            if self.engaged:
                self.engage_requested = False
                self.events.append("PX4 in offboard and armed")
            elif self._tries >= self.config.max_retries:
                self.engage_requested = False
                self.events.append(f"PX4 did not enter offboard/armed after {self._tries} tries; giving up")
            else:
                self._tries += 1
                self._next_try_s = now + self.config.retry_s
                if self.nav_state != NAVIGATION_STATE_OFFBOARD:
                    commands.append(OFFBOARD_MODE_COMMAND)
                if self.arming_state != ARMING_STATE_ARMED:
                    commands.append(Command(VEHICLE_CMD_COMPONENT_ARM_DISARM, 1.0))
        return True, commands

    def _disarm_commands(self, now: float) -> list[Command]:
        if not self.disarm_requested or now < self._next_try_s:
            return []
        if self.arming_state == ARMING_STATE_DISARMED or self._tries >= self.config.max_retries:
            self.disarm_requested = False
            return []
        self._tries += 1
        self._next_try_s = now + self.config.retry_s
        return [Command(VEHICLE_CMD_COMPONENT_ARM_DISARM, 0.0)]


# -- bridge parameters --------------------------------------------------------------------------------

# The one table of the px4_bridge's parameters, in the spec form of the other nodes (params.Param: the
# node declares them with nodes.common.declare_spec); BridgeConfig.from_values validates a set of values.


def _p(name: str, default: object, description: str, **kw: Any) -> Param:
    return Param(name, description, default=default, **kw)


RO = {"read_only": True}
BRIDGE_PARAMETERS: tuple[Param, ...] = (
    _p("rate_hz", 100.0, "attitude setpoint rate [Hz]", lo=20.0, hi=250.0, **RO),
    _p("thrust_timeout_s", 0.2, "no thrust_cmd this long: stop the setpoints (PX4 failsafe) [s]", lo=0.01, hi=10.0),
    _p("thrust_model_factor", 0.0, "PX4 THR_MDL_FAC of the vehicle: thrust ~ (1-f) c + f c^2", lo=0.0, hi=1.0),
    _p("engage_on_start", False, "switch PX4 to offboard and arm once the setpoint stream has warmed up", **RO),
    _p("engage_warmup_s", 1.0, "setpoint stream time before the offboard switch [s]", lo=0.1, hi=30.0),
    _p("command_retry_s", 0.5, "resend offboard/arm commands after [s]", lo=0.05, hi=10.0),
    _p("command_retries", 10, "tries before an offboard/arm request gives up", lo=1, hi=1000),
    _p("target_system", 1, "MAVLink system id of the PX4 vehicle", lo=0, hi=255),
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
    _p("lockstep", False, "simulation lockstep: relay /clock to the controller, acknowledge each tick", **RO),
    _p("clock_topic", "/clock", "lockstep: the simulator's clock", **RO),
    _p("lockstep_clock_topic", "/px4_bridge/clock", "lockstep: the clock relayed to the controller", **RO),
    _p("lockstep_ack_topic", "/px4_bridge/lockstep_ack", "lockstep: per-tick acknowledgement", **RO),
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
                if name.endswith("_topic") and not v and name not in ("altitude_topic", "altitude_pose_topic"):
                    raise UserError(f"{name} must not be empty")
            out[name] = v
        unknown = set(out) - {p.name for p in BRIDGE_PARAMETERS}
        if unknown:
            raise UserError(f"unknown px4_bridge parameter(s): {', '.join(sorted(unknown))}")
        return cls(out)

    def __getitem__(self, name: str) -> object:
        return self.values[name]

    @property
    def link(self) -> LinkConfig:
        v = self.values
        return LinkConfig(
            thrust_timeout_s=float(v["thrust_timeout_s"]),  # type: ignore[arg-type]
            warmup_s=float(v["engage_warmup_s"]),  # type: ignore[arg-type]
            retry_s=float(v["command_retry_s"]),  # type: ignore[arg-type]
            max_retries=int(v["command_retries"]),  # type: ignore[call-overload]
        )

    def hold(self) -> HorizontalHold:
        v = self.values
        return HorizontalHold(
            kp=float(v["hold_kp"]),  # type: ignore[arg-type]
            kd=float(v["hold_kd"]),  # type: ignore[arg-type]
            max_tilt_rad=math.radians(float(v["hold_max_tilt_deg"])),  # type: ignore[arg-type]
        )
