"""A fake PX4 for the bridge tests: the package's plant behind PX4's uXRCE-DDS topics (node `fake_px4`).

Run as its own process with the px4_msgs environment (altitude_lqg.px4.env). What it models of PX4:

- /fmu/out (with the ``px4_namespace`` prefix): vehicle_local_position_v1 (NED, z = -altitude + noise,
  epv, z resets on request, timestamp_sample ``sample_age_s`` before timestamp) and vehicle_attitude at
  50 Hz, vehicle_status_v4 at 5 Hz and on change (nav_state, arming_state, system_id),
  vehicle_land_detected at 1 Hz and on change, vehicle_command_ack_v1 for every command addressed to
  it, timesync_status at 10 Hz while ``timesync`` is on: the rates and topics of PX4's dds_topics.yaml.
- Stamps (UXRCE_DDS_SYNCT): ``timesync`` on (PX4's default), the agent's clock = ROS time plus PX4's
  residual timesync error ``timesync_error_us``; off: microseconds since a boot ``boot_offset_s``
  before ROS time 0.
- /fmu/in: offboard_control_mode, vehicle_attitude_setpoint_v1, vehicle_command. Commands whose
  target_system is neither 0 nor ``system_id`` are ignored (no ack), as PX4's commander does.
  DO_SET_MODE to offboard is accepted only while an attitude OffboardControlMode stream is fresh (else
  TEMPORARILY_REJECTED), to AUTO/LOITER, AUTO/LAND and POSCTL at any time; ARM_DISARM arms only on
  command (TEMPORARILY_REJECTED with ``refuse_arming``), disarms only on the ground.
- Thrust, as PX4's output driver and the motors chain it: the attitude setpoint's thrust c -> motor
  signal s with PX4's inverse curve of its ``thr_mdl_fac`` (THR_MDL_FAC) -> thrust fraction with the
  motors' true curve ``motor_curvature`` ((1 - k) s + k s^2). In offboard, armed, the last setpoint is
  flown for as long as offboard lasts (PX4 keeps flying it); the offboard stream silent for
  ``offboard_loss_timeout_s`` (COM_OF_LOSS_T): failsafe ``offboard_loss_action`` (COM_OBL_RC_ACT:
  position -> POSCTL, hold -> AUTO_LOITER, land -> AUTO_LAND). POSCTL and AUTO_LOITER hold the
  altitude with PX4's own controller (its thrust from the true hover thrust); AUTO_LAND descends at
  0.5 m/s and disarms 1 s after touchdown.
- A pilot: at ``pilot_switch_at_s`` PX4 goes to POSCTL and climbs ``pilot_climb_m`` there; at
  ``pilot_return_at_s`` the pilot switches back to offboard (as PX4 does: only with a fresh stream).
- Attitude: roll/pitch follow q_d with a first-order lag; in offboard, yaw follows q_d's yaw (0.2 s)
  against a yaw disturbance ``yaw_drift_rad_s`` (the vehicle turns at that rate unless the setpoint
  holds); the horizontal thrust share and
  ``horizontal_force_n`` (from ``disturbance_start_s``) move the vehicle horizontally.

Lockstep (the only mode): per step k publish the PX4 topics that are due, ground_truth,
fake_px4/state and ``clock_topic`` t_k; wait for the bridge's acknowledgement of t_k (and for the
setpoints and commands it counts); apply them; integrate one step. ``pause_at_s`` stops the clock there.

fake_px4/state (std_msgs/Float64MultiArray), see STATE_LABELS.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np

from altitude_lqg.plant.model import NonlinearPlant, PlantParams
from altitude_lqg.px4.bridge import (
    ARMING_STATE_ARMED,
    ARMING_STATE_DISARMED,
    NAVIGATION_STATE_AUTO_LAND,
    NAVIGATION_STATE_OFFBOARD,
    VEHICLE_CMD_COMPONENT_ARM_DISARM,
    VEHICLE_CMD_DO_SET_MODE,
    body_z_in_ned,
    inverse_thrust_curve,
    quaternion_from_euler,
    thrust_curve,
    yaw_of,
)

NAVIGATION_STATE_POSCTL = 2
NAVIGATION_STATE_AUTO_LOITER = 4
RESULT_ACCEPTED, RESULT_TEMPORARILY_REJECTED, RESULT_DENIED, RESULT_UNSUPPORTED = 0, 1, 2, 3
LOSS_ACTIONS = {  # COM_OBL_RC_ACT
    "position": NAVIGATION_STATE_POSCTL,
    "hold": NAVIGATION_STATE_AUTO_LOITER,
    "land": NAVIGATION_STATE_AUTO_LAND,
}
STATE_LABELS = (
    "t",
    "z",
    "vz",
    "x",
    "y",
    "nav_state",
    "arming_state",
    "setpoints",
    "control_modes",
    "commands",
    "last_setpoint_t",
    "tc",
    "roll",
    "pitch",
    "offboard_since_t",
    "rejected_mode_switches",
    "z_resets",
    "yaw",
    "sp_yaw",
    "ignored_commands",
    "acks",
    "last_ocm_t",
)


def _params(d: Any) -> list[tuple[str, Any, Any]]:
    return [
        ("dt_s", 0.001, d("step [s] (the controller's period)")),
        ("px4_namespace", "", d("prefix of the /fmu topics (PX4's multi-vehicle namespace, e.g. px4_1)")),
        ("clock_topic", "/clock", d("the lockstep clock published")),
        ("system_id", 1, d("MAV_SYS_ID: commands for another system are ignored")),
        ("timesync", True, d("UXRCE_DDS_SYNCT: stamps in the agent's clock (ROS time), timesync_status")),
        ("timesync_error_us", 300, d("PX4's residual timesync error while synchronised [us]")),
        ("boot_offset_s", 12.5, d("PX4 booted this long before ROS time 0 [s] (timesync off)")),
        ("sample_age_s", 0.005, d("local position timestamp_sample this much before timestamp [s]")),
        ("local_position_rate_hz", 50.0, d("vehicle_local_position rate [Hz]")),
        ("attitude_rate_hz", 50.0, d("vehicle_attitude rate [Hz]")),
        ("status_rate_hz", 5.0, d("vehicle_status rate (and on change) [Hz]")),
        ("land_detected_rate_hz", 1.0, d("vehicle_land_detected rate (and on change) [Hz]")),
        ("state_rate_hz", 100.0, d("fake_px4/state and ground_truth rate [Hz]")),
        ("noise_std_m", 0.01, d("local position z noise [m]")),
        ("seed", 1, d("noise seed")),
        ("thr_mdl_fac", 0.3, d("PX4's THR_MDL_FAC: its output driver's inverse thrust curve")),
        ("motor_curvature", 0.3, d("the motors' true curve: thrust = (1 - k) s + k s^2 of the signal s")),
        ("offboard_loss_timeout_s", 1.0, d("COM_OF_LOSS_T [s]")),
        ("offboard_loss_action", "position", d("COM_OBL_RC_ACT: position, hold or land")),
        ("refuse_arming", False, d("arming refused (TEMPORARILY_REJECTED), as by a failing pre-flight check")),
        ("yaw_rad", 0.6, d("vehicle yaw at start [rad]")),
        ("yaw_drift_rad_s", 0.0, d("yaw disturbance: turn rate without a yaw loop [rad/s]")),
        ("tilt_time_constant_s", 0.05, d("attitude tracking lag [s]")),
        ("horizontal_force_n", [0.0, 0.0], d("horizontal disturbance force north, east [N]")),
        ("disturbance_start_s", 0.0, d("the force acts from this time [s]")),
        ("z_reset_at_s", 0.0, d("a vertical estimator reset at this time (0 = none) [s]")),
        ("z_reset_m", 0.0, d("z shift of that reset [m]")),
        ("z_invalid_from_s", 0.0, d("z_valid false from this time (0 = never) [s]")),
        ("pilot_switch_at_s", 0.0, d("the pilot switches to POSCTL here (0 = never) [s]")),
        ("pilot_climb_m", 0.0, d("and moves the vehicle up by this much there [m]")),
        ("pilot_return_at_s", 0.0, d("the pilot switches back to offboard here (0 = never) [s]")),
        ("pause_at_s", 0.001, d("stop the clock here (0 = never); set it later to resume")),
        ("lockstep_ack_topic", "/px4_bridge/lockstep_ack", d("the bridge's acknowledgements")),
    ]


def thrust_chain(c: float, thr_mdl_fac: float, motor_curvature: float) -> float:
    """The thrust fraction PX4's setpoint c gives: PX4's inverse curve (THR_MDL_FAC), then the motors' curve."""
    return thrust_curve(inverse_thrust_curve(c, thr_mdl_fac), motor_curvature)


def make_node() -> Any:
    import rclpy  # noqa: F401
    from nav_msgs.msg import Odometry
    from px4_msgs.msg import (
        OffboardControlMode,
        TimesyncStatus,
        VehicleAttitude,
        VehicleAttitudeSetpoint,
        VehicleCommand,
        VehicleCommandAck,
        VehicleLandDetected,
        VehicleLocalPosition,
        VehicleStatus,
    )
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray, UInt64MultiArray

    from altitude_lqg.nodes.common import reliable_qos, s_to_stamp, shutdown_safe

    class FakePx4(Node):
        def __init__(self) -> None:
            super().__init__("fake_px4")
            for name, value, _ in _params(lambda text: text):
                self.declare_parameter(name, value)
            g = lambda n: self.get_parameter(n).value  # noqa: E731
            self.g = g
            self.dt = float(g("dt_s"))
            self.params = PlantParams()
            self.plant = NonlinearPlant(self.params, self.dt)
            self.plant.reset(z=0.0, thrust_n=0.0)
            self.rng = np.random.default_rng(int(g("seed")))
            self.boot_us = round(float(g("boot_offset_s")) * 1e6)
            self.timesync = bool(g("timesync"))
            self.sys_id = int(g("system_id"))
            self.thr_mdl_fac = float(g("thr_mdl_fac"))
            self.motor_curvature = float(g("motor_curvature"))
            self.loss_state = LOSS_ACTIONS[str(g("offboard_loss_action"))]
            self.k = 0
            self.t = 0.0
            self.x = np.zeros(2)
            self.v = np.zeros(2)
            self.roll = 0.0
            self.pitch = 0.0
            self.yaw = float(g("yaw_rad"))
            self.sp_yaw = math.nan
            self.nav_state = NAVIGATION_STATE_POSCTL
            self.arming_state = ARMING_STATE_DISARMED
            self.offboard_since = math.nan
            self.last_ocm_t = -math.inf
            self.last_sp_t = -math.inf
            self.sp: Any = None
            self.counts = [0, 0, 0]  # setpoints, control modes, commands received
            self.rejected_switches = 0
            self.ignored_commands = 0
            self.acks = 0
            self.landed_since = math.nan
            self.hold_z = 0.0  # POSCTL / AUTO_LOITER: the altitude PX4 holds
            self.pilot_done = [False, False]
            self.z_counter = 0
            self.z_shift = 0.0
            self.last_tc = 0.0
            self.landed = True
            self.paused = False
            self.started = False
            self.ack: list[int] | None = None
            self.waiting = False
            # PX4 writes /fmu/out best effort, transient local; /fmu/in is read reliably here (deterministic runs)
            qout = QoSProfile(
                depth=5,
                reliability=ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL,
                history=HistoryPolicy.KEEP_LAST,
            )
            qin = reliable_qos(100)
            ns = str(g("px4_namespace")).strip("/")
            fmu = f"/{ns}/fmu" if ns else "/fmu"
            pub = self.create_publisher
            self.pos_pub = pub(VehicleLocalPosition, f"{fmu}/out/vehicle_local_position_v1", qout)
            self.att_pub = pub(VehicleAttitude, f"{fmu}/out/vehicle_attitude", qout)
            self.status_pub = pub(VehicleStatus, f"{fmu}/out/vehicle_status_v4", qout)
            self.land_pub = pub(VehicleLandDetected, f"{fmu}/out/vehicle_land_detected", qout)
            # PX4 writes vehicle_command_ack reliably (its queue); a best-effort reader matches it too
            self.ack_pub = pub(VehicleCommandAck, f"{fmu}/out/vehicle_command_ack_v1", reliable_qos(10))
            self.sync_pub = pub(TimesyncStatus, f"{fmu}/out/timesync_status", qout)
            self.gt_pub = pub(Odometry, "ground_truth", reliable_qos(1000))
            self.state_pub = pub(Float64MultiArray, "fake_px4/state", reliable_qos(1000))
            self.clock_pub = pub(Clock, str(g("clock_topic")), reliable_qos(10))
            self.create_subscription(OffboardControlMode, f"{fmu}/in/offboard_control_mode", self._on_ocm, qin)
            self.create_subscription(
                VehicleAttitudeSetpoint, f"{fmu}/in/vehicle_attitude_setpoint_v1", self._on_sp, qin
            )
            self.create_subscription(VehicleCommand, f"{fmu}/in/vehicle_command", self._on_cmd, qin)
            self.ack_sub = self.create_subscription(
                UInt64MultiArray, str(g("lockstep_ack_topic")), shutdown_safe(self._on_ack), reliable_qos(100)
            )
            self.create_timer(0.05, shutdown_safe(self._watchdog))
            self._m = {
                "pos": VehicleLocalPosition,
                "att": VehicleAttitude,
                "status": VehicleStatus,
                "land": VehicleLandDetected,
                "ack": VehicleCommandAck,
                "sync": TimesyncStatus,
                "odom": Odometry,
                "state": Float64MultiArray,
                "clock": Clock,
            }
            every = lambda rate: max(1, round(1.0 / (float(rate) * self.dt)))  # noqa: E731
            self._every = {
                "pos": every(g("local_position_rate_hz")),
                "att": every(g("attitude_rate_hz")),
                "status": every(g("status_rate_hz")),
                "land": every(g("land_detected_rate_hz")),
                "sync": every(10.0),
                "state": every(g("state_rate_hz")),
            }
            self._status_dirty = True
            self._land_dirty = True
            self._s_to_stamp = s_to_stamp
            self.add_post_set_parameters_callback(self._on_params)
            self.get_logger().info(f"fake PX4 up (lockstep, {fmu}, system {self.sys_id}), waiting for the bridge")

        # -- parameters ------------------------------------------------------------------------

        def _on_params(self, params: list[Any]) -> None:
            for p in params:
                if p.name == "pause_at_s" and self.paused and self.started and not self._pause_due():
                    self.paused = False
                    self._publish_step()

        def _pause_due(self) -> bool:
            at = float(self.get_parameter("pause_at_s").value)
            return at > 0 and self.t >= at - 1e-9

        # -- time ------------------------------------------------------------------------------

        def _stamp_us(self, t: float) -> int:
            """PX4's stamp of time t: the agent's clock (ROS time) when synchronised, else since boot."""
            if self.timesync:
                return round(t * 1e6) + int(self.g("timesync_error_us"))
            return self.boot_us + round(t * 1e6)

        # -- PX4 inputs ------------------------------------------------------------------------

        def _on_ocm(self, msg: Any) -> None:
            self.counts[1] += 1
            if msg.attitude:
                self.last_ocm_t = self.t
            self._try_step()

        def _on_sp(self, msg: Any) -> None:
            self.counts[0] += 1
            self.sp = msg
            self.last_sp_t = self.t
            self.sp_yaw = yaw_of([float(v) for v in msg.q_d])
            self._try_step()

        def _stream_fresh(self) -> bool:
            return self.t - self.last_ocm_t <= float(self.g("offboard_loss_timeout_s"))

        def _set_nav(self, state: int) -> None:
            if state == NAVIGATION_STATE_OFFBOARD and self.nav_state != NAVIGATION_STATE_OFFBOARD:
                self.offboard_since = self.t
            if state in (NAVIGATION_STATE_POSCTL, NAVIGATION_STATE_AUTO_LOITER):
                self.hold_z = float(self.plant.state[0, 0])
            if state != self.nav_state:
                self.get_logger().info(f"nav_state {self.nav_state} -> {state} at {self.t:.3f} s")
            self.nav_state = state
            self._status_dirty = True

        def _on_cmd(self, msg: Any) -> None:
            self.counts[2] += 1
            if msg.target_system not in (0, self.sys_id):
                self.ignored_commands += 1  # another vehicle's: PX4's commander drops it silently
                self._try_step()
                return
            result = RESULT_ACCEPTED
            if msg.command == VEHICLE_CMD_DO_SET_MODE:
                main, sub = round(msg.param2), round(msg.param3)
                if main == 6:
                    if self._stream_fresh():
                        self._set_nav(NAVIGATION_STATE_OFFBOARD)
                    else:
                        self.rejected_switches += 1  # PX4: "offboard not available" without the stream
                        result = RESULT_TEMPORARILY_REJECTED
                elif main == 4 and sub == 3:
                    self._set_nav(NAVIGATION_STATE_AUTO_LOITER)
                elif main == 4 and sub == 6:
                    self._set_nav(NAVIGATION_STATE_AUTO_LAND)
                elif main == 3:
                    self._set_nav(NAVIGATION_STATE_POSCTL)
                else:
                    result = RESULT_UNSUPPORTED
            elif msg.command == VEHICLE_CMD_COMPONENT_ARM_DISARM:
                if msg.param1 > 0.5:
                    if bool(self.g("refuse_arming")):
                        result = RESULT_TEMPORARILY_REJECTED
                    else:
                        self.arming_state = ARMING_STATE_ARMED
                elif self.landed:
                    self.arming_state = ARMING_STATE_DISARMED
                else:
                    result = RESULT_TEMPORARILY_REJECTED  # no disarm in the air
            else:
                result = RESULT_UNSUPPORTED
            self._status_dirty = True
            a = self._m["ack"](
                timestamp=self._stamp_us(self.t),
                command=int(msg.command),
                result=result,
                target_system=int(msg.source_system),
                target_component=int(msg.source_component),
            )
            self.ack_pub.publish(a)
            self.acks += 1
            self._try_step()

        def _on_ack(self, msg: Any) -> None:
            self.ack = [int(v) for v in msg.data]
            self._try_step()

        # -- lockstep --------------------------------------------------------------------------

        def _watchdog(self) -> None:
            if self.started:
                return
            if (
                self.ack_sub.get_publisher_count() > 0
                and self.pos_pub.get_subscription_count() > 0
                and self.clock_pub.get_subscription_count() > 0
            ):
                self.started = True
                self.get_logger().info("bridge found, starting the clock")
                self._publish_step()

        def _publish_step(self) -> None:
            k, t = self.k, self.t
            now_us = self._stamp_us(t)
            m = self._m
            if k % self._every["pos"] == 0:
                self._publish_position(now_us)
            if k % self._every["att"] == 0:
                q = quaternion_from_euler(self.roll, self.pitch, self.yaw)
                self.att_pub.publish(m["att"](timestamp=now_us, timestamp_sample=now_us, q=list(q)))
            if self._status_dirty or k % self._every["status"] == 0:
                self._status_dirty = False
                self.status_pub.publish(
                    m["status"](
                        timestamp=now_us,
                        nav_state=self.nav_state,
                        arming_state=self.arming_state,
                        system_id=self.sys_id,
                        component_id=1,
                    )
                )
            if self._land_dirty or k % self._every["land"] == 0:
                self._land_dirty = False
                self.land_pub.publish(m["land"](timestamp=now_us, landed=self.landed, maybe_landed=self.landed))
            if self.timesync and k % self._every["sync"] == 0:
                err = int(self.g("timesync_error_us"))
                self.sync_pub.publish(
                    m["sync"](timestamp=now_us, source_protocol=2, estimated_offset=err, round_trip_time=800)
                )
            if k % self._every["state"] == 0:
                self._publish_state()
            c = m["clock"]()
            self._s_to_stamp(t, c.clock)
            self.waiting = True
            self.clock_pub.publish(c)

        def _publish_position(self, now_us: int) -> None:
            reset_at = float(self.g("z_reset_at_s"))
            if reset_at > 0 and self.z_counter == 0 and self.t >= reset_at:
                self.z_counter = 1
                self.z_shift = float(self.g("z_reset_m"))
            noise = float(self.g("noise_std_m"))
            z_alt = float(self.plant.state[0, 0]) + (self.rng.normal(0.0, noise) if noise > 0 else 0.0)
            age_us = round(float(self.g("sample_age_s")) * 1e6)
            m = self._m["pos"](timestamp=now_us, timestamp_sample=max(now_us - age_us, 1))
            m.xy_valid = m.z_valid = m.v_xy_valid = m.v_z_valid = True
            invalid_from = float(self.g("z_invalid_from_s"))
            if invalid_from > 0 and self.t >= invalid_from:
                m.z_valid = m.v_z_valid = False
            m.x, m.y = float(self.x[0]), float(self.x[1])
            m.z = -z_alt + self.z_shift
            m.vx, m.vy = float(self.v[0]), float(self.v[1])
            m.vz = -float(self.plant.state[0, 1])
            m.z_reset_counter = self.z_counter
            m.delta_z = self.z_shift
            m.heading = self.yaw
            m.eph, m.epv = 0.05, max(noise, 1e-3)
            self.pos_pub.publish(m)

        def _publish_state(self) -> None:
            t = self.t
            gt = self._m["odom"]()
            self._s_to_stamp(t, gt.header.stamp)
            gt.pose.pose.position.z = float(self.plant.state[0, 0])
            gt.twist.twist.linear.z = float(self.plant.state[0, 1])
            gt.pose.pose.position.x, gt.pose.pose.position.y = float(self.x[0]), float(self.x[1])
            self.gt_pub.publish(gt)
            st = self._m["state"]()
            st.data = [
                t,
                float(self.plant.state[0, 0]),
                float(self.plant.state[0, 1]),
                float(self.x[0]),
                float(self.x[1]),
                float(self.nav_state),
                float(self.arming_state),
                float(self.counts[0]),
                float(self.counts[1]),
                float(self.counts[2]),
                self.last_sp_t,
                self.last_tc,
                self.roll,
                self.pitch,
                self.offboard_since,
                float(self.rejected_switches),
                float(self.z_counter),
                self.yaw,
                self.sp_yaw,
                float(self.ignored_commands),
                float(self.acks),
                self.last_ocm_t,
            ]
            self.state_pub.publish(st)

        def _try_step(self) -> None:
            if not self.waiting or self.ack is None:
                return
            t_ns, n_sp, n_ocm, n_cmd = self.ack[:4]
            if t_ns < round(self.t * 1e9) or self.counts[0] < n_sp or self.counts[1] < n_ocm or self.counts[2] < n_cmd:
                return  # the acknowledgement of this tick, or a message it counts, is still on its way
            self.waiting = False
            self._step()
            if self._pause_due():
                self.paused = True
                self._publish_state()
                return
            self._publish_step()

        # -- physics ---------------------------------------------------------------------------

        def _pilot(self, t: float) -> None:
            switch_at, return_at = float(self.g("pilot_switch_at_s")), float(self.g("pilot_return_at_s"))
            if switch_at > 0 and not self.pilot_done[0] and t >= switch_at:
                self.pilot_done[0] = True
                self._set_nav(NAVIGATION_STATE_POSCTL)
                self.hold_z += float(self.g("pilot_climb_m"))  # the pilot moves it there
            if return_at > 0 and not self.pilot_done[1] and t >= return_at and self._stream_fresh():
                self.pilot_done[1] = True
                self._set_nav(NAVIGATION_STATE_OFFBOARD)

        def _own_thrust(self, z: float, vz: float) -> float:
            """PX4's own altitude hold (POSCTL, AUTO_LOITER): its learnt hover thrust, a PD loop, 1 m/s at most."""
            p = self.params
            v_sp = min(max(1.0 * (self.hold_z - z), -1.0), 1.0)
            return min(max(p.u_trim + 0.15 * (v_sp - vz), 0.05), 0.9)

        def _step(self) -> None:
            t = self.t
            p = self.params
            z, vz = float(self.plant.state[0, 0]), float(self.plant.state[0, 1])
            self._pilot(t)
            if self.nav_state == NAVIGATION_STATE_OFFBOARD and not self._stream_fresh():
                self.get_logger().info(f"offboard signal lost at {t:.3f} s: failsafe")
                self._set_nav(self.loss_state)
            roll_sp = pitch_sp = 0.0
            armed = self.arming_state == ARMING_STATE_ARMED
            if armed and self.nav_state == NAVIGATION_STATE_OFFBOARD and self.sp is not None:
                c = -float(self.sp.thrust_body[2])
                tc = thrust_chain(c if math.isfinite(c) else 0.0, self.thr_mdl_fac, self.motor_curvature)
                w, qx, qy, qz = (float(v) for v in self.sp.q_d)
                roll_sp = math.atan2(2 * (w * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
                pitch_sp = math.asin(max(-1.0, min(1.0, 2 * (w * qy - qz * qx))))
                yaw_sp = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
                # PX4's yaw loop (0.2 s) against a yaw disturbance: a steady error drift * 0.2 s while the
                # setpoint holds; a setpoint re-read from the attitude every tick would let it turn away
                err = math.remainder(yaw_sp - self.yaw, 2 * math.pi)
                self.yaw += self.dt * (err / 0.2 + float(self.g("yaw_drift_rad_s")))
            elif armed and self.nav_state in (NAVIGATION_STATE_POSCTL, NAVIGATION_STATE_AUTO_LOITER):
                tc = self._own_thrust(z, vz) if not (self.landed and self.hold_z <= 0.0) else 0.0
            elif armed and self.nav_state == NAVIGATION_STATE_AUTO_LAND:
                tc = p.u_trim + 0.1 * (-0.5 - vz)  # descend at 0.5 m/s
                if z <= 0.0:
                    self.landed_since = t if math.isnan(self.landed_since) else self.landed_since
                    if t - self.landed_since > 1.0:
                        self.arming_state = ARMING_STATE_DISARMED
                        self._status_dirty = True
            else:
                tc = 0.0
            self.yaw = math.remainder(self.yaw, 2 * math.pi)
            a = self.dt / max(float(self.g("tilt_time_constant_s")), self.dt)
            self.roll += a * (roll_sp - self.roll)
            self.pitch += a * (pitch_sp - self.pitch)
            q = quaternion_from_euler(self.roll, self.pitch, self.yaw)
            bz = body_z_in_ned(q)
            self.last_tc = tc
            self.plant.step(tc * bz[2])  # the vertical share of the thrust
            thrust_n = float(self.plant.state[0, 2]) / max(bz[2], 0.3)  # the total thrust along the body axis
            z_new = float(self.plant.state[0, 0])
            if z_new > 0.0:
                force = np.array([-thrust_n * bz[0], -thrust_n * bz[1]])
                if t >= float(self.g("disturbance_start_s")):
                    force += np.asarray(self.g("horizontal_force_n"), dtype=float)[:2]
                acc = force / p.m - (p.zeta / p.m) * self.v
                self.v = self.v + acc * self.dt
                self.x = self.x + self.v * self.dt
            else:
                self.v[:] = 0.0  # on the ground: friction holds it
            landed = z_new <= 0.005
            if landed != self.landed:
                self.landed = landed
                self._land_dirty = True
            self.k += 1
            self.t = self.k * self.dt

    return FakePx4()


def main(argv: list[str] | None = None) -> int:
    from altitude_lqg.nodes.common import run_node

    return run_node("fake_px4", argv, __doc__ or "", make_node)


if __name__ == "__main__":
    sys.exit(main())
