"""A fake PX4 for the bridge tests: the package's plant behind PX4's uXRCE-DDS topics (node `fake_px4`).

Run as its own process with the px4_msgs environment (altitude_lqg.px4_env). What it models of PX4:

- /fmu/out: vehicle_local_position_v1 (NED, z = -altitude + noise, epv, z resets on request),
  vehicle_attitude, vehicle_status_v4 (nav_state, arming_state); stamps in microseconds since a boot
  ``boot_offset_s`` before ROS time 0.
- /fmu/in: offboard_control_mode, vehicle_attitude_setpoint_v1, vehicle_command. DO_SET_MODE to
  offboard is accepted only while an attitude OffboardControlMode stream is fresh; ARM_DISARM arms
  only on command. The attitude setpoint's thrust flies the plant (altitude_lqg.model.NonlinearPlant)
  through the thrust curve ``thrust_model_factor`` only when armed, in offboard, with a fresh stream.
  Offboard stream silent for ``offboard_loss_timeout_s`` (PX4's COM_OF_LOSS_T): failsafe to
  AUTO_LAND (a slow descent, then disarm on the ground).
- Tilt follows q_d with a first-order lag; the horizontal thrust share and ``horizontal_force_n``
  (from ``disturbance_start_s``) move the vehicle horizontally.

Lockstep (the only mode): per step k publish the PX4 topics that are due, ground_truth,
fake_px4/state and /clock t_k; wait for the bridge's acknowledgement of t_k (and for the setpoints
and commands it counts); apply them; integrate one step. ``pause_at_s`` stops the clock there.

fake_px4/state (std_msgs/Float64MultiArray), see STATE_LABELS.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np

from altitude_lqg.model import NonlinearPlant, PlantParams
from altitude_lqg.px4 import (
    ARMING_STATE_ARMED,
    ARMING_STATE_DISARMED,
    NAVIGATION_STATE_AUTO_LAND,
    NAVIGATION_STATE_OFFBOARD,
    VEHICLE_CMD_COMPONENT_ARM_DISARM,
    VEHICLE_CMD_DO_SET_MODE,
    body_z_in_ned,
    quaternion_from_euler,
    thrust_curve,
)

NAVIGATION_STATE_POSCTL = 2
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
)


def _params(d: Any) -> list[tuple[str, Any, Any]]:
    return [
        ("dt_s", 0.001, d("step [s] (the controller's period)")),
        ("boot_offset_s", 12.5, d("PX4 booted this long before ROS time 0 [s]")),
        ("local_position_rate_hz", 100.0, d("vehicle_local_position rate [Hz]")),
        ("attitude_rate_hz", 100.0, d("vehicle_attitude rate [Hz]")),
        ("status_rate_hz", 2.0, d("vehicle_status rate (and on change) [Hz]")),
        ("state_rate_hz", 100.0, d("fake_px4/state and ground_truth rate [Hz]")),
        ("noise_std_m", 0.01, d("local position z noise [m]")),
        ("seed", 1, d("noise seed")),
        ("thrust_model_factor", 0.0, d("THR_MDL_FAC of the simulated motors")),
        ("offboard_loss_timeout_s", 1.0, d("COM_OF_LOSS_T [s]")),
        ("setpoint_timeout_s", 0.5, d("attitude setpoint older than this is not flown [s]")),
        ("yaw_rad", 0.6, d("vehicle yaw [rad]")),
        ("tilt_time_constant_s", 0.05, d("attitude tracking lag [s]")),
        ("horizontal_force_n", [0.0, 0.0], d("horizontal disturbance force north, east [N]")),
        ("disturbance_start_s", 0.0, d("the force acts from this time [s]")),
        ("z_reset_at_s", 0.0, d("a vertical estimator reset at this time (0 = none) [s]")),
        ("z_reset_m", 0.0, d("z shift of that reset [m]")),
        ("z_invalid_from_s", 0.0, d("z_valid false from this time (0 = never) [s]")),
        ("pause_at_s", 0.001, d("stop the clock here (0 = never); set it later to resume")),
        ("lockstep_ack_topic", "/px4_bridge/lockstep_ack", d("the bridge's acknowledgements")),
    ]


def make_node() -> Any:
    import rclpy  # noqa: F401
    from nav_msgs.msg import Odometry
    from px4_msgs.msg import (
        OffboardControlMode,
        VehicleAttitude,
        VehicleAttitudeSetpoint,
        VehicleCommand,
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
            self.dt = float(g("dt_s"))
            self.params = PlantParams()
            self.plant = NonlinearPlant(self.params, self.dt)
            self.plant.reset(z=0.0, thrust_n=0.0)
            self.rng = np.random.default_rng(int(g("seed")))
            self.boot_us = round(float(g("boot_offset_s")) * 1e6)
            self.f = float(g("thrust_model_factor"))
            self.k = 0
            self.t = 0.0
            self.x = np.zeros(2)
            self.v = np.zeros(2)
            self.roll = 0.0
            self.pitch = 0.0
            self.yaw = float(g("yaw_rad"))
            self.nav_state = NAVIGATION_STATE_POSCTL
            self.arming_state = ARMING_STATE_DISARMED
            self.offboard_since = math.nan
            self.last_ocm_t = -math.inf
            self.last_sp_t = -math.inf
            self.sp: Any = None
            self.counts = [0, 0, 0]  # setpoints, control modes, commands received
            self.rejected_switches = 0
            self.landed_since = math.nan
            self.z_counter = 0
            self.z_shift = 0.0
            self.last_tc = 0.0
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
            self.pos_pub = self.create_publisher(VehicleLocalPosition, "/fmu/out/vehicle_local_position_v1", qout)
            self.att_pub = self.create_publisher(VehicleAttitude, "/fmu/out/vehicle_attitude", qout)
            self.status_pub = self.create_publisher(VehicleStatus, "/fmu/out/vehicle_status_v4", qout)
            self.gt_pub = self.create_publisher(Odometry, "ground_truth", reliable_qos(1000))
            self.state_pub = self.create_publisher(Float64MultiArray, "fake_px4/state", reliable_qos(1000))
            self.clock_pub = self.create_publisher(Clock, "/clock", reliable_qos(10))
            self.create_subscription(OffboardControlMode, "/fmu/in/offboard_control_mode", self._on_ocm, qin)
            self.create_subscription(VehicleAttitudeSetpoint, "/fmu/in/vehicle_attitude_setpoint_v1", self._on_sp, qin)
            self.create_subscription(VehicleCommand, "/fmu/in/vehicle_command", self._on_cmd, qin)
            self.ack_sub = self.create_subscription(
                UInt64MultiArray, str(g("lockstep_ack_topic")), shutdown_safe(self._on_ack), reliable_qos(100)
            )
            self.create_timer(0.05, shutdown_safe(self._watchdog))
            self._msgs = (VehicleLocalPosition, VehicleAttitude, VehicleStatus, Odometry, Float64MultiArray, Clock)
            self._every = {
                "pos": max(1, round(1.0 / (float(g("local_position_rate_hz")) * self.dt))),
                "att": max(1, round(1.0 / (float(g("attitude_rate_hz")) * self.dt))),
                "status": max(1, round(1.0 / (float(g("status_rate_hz")) * self.dt))),
                "state": max(1, round(1.0 / (float(g("state_rate_hz")) * self.dt))),
            }
            self._status_dirty = True
            self._s_to_stamp = s_to_stamp
            self.add_post_set_parameters_callback(self._on_params)
            self.get_logger().info("fake PX4 up (lockstep), waiting for the bridge")

        # -- parameters ------------------------------------------------------------------------

        def _on_params(self, params: list[Any]) -> None:
            for p in params:
                if p.name == "pause_at_s" and self.paused and self.started and not self._pause_due():
                    self.paused = False
                    self._publish_step()

        def _pause_due(self) -> bool:
            at = float(self.get_parameter("pause_at_s").value)
            return at > 0 and self.t >= at - 1e-9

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
            self._try_step()

        def _on_cmd(self, msg: Any) -> None:
            self.counts[2] += 1
            if msg.command == VEHICLE_CMD_DO_SET_MODE and round(msg.param2) == 6:
                if self.t - self.last_ocm_t <= float(self.get_parameter("offboard_loss_timeout_s").value):
                    if self.nav_state != NAVIGATION_STATE_OFFBOARD:
                        self.offboard_since = self.t
                    self.nav_state = NAVIGATION_STATE_OFFBOARD
                else:
                    self.rejected_switches += 1  # PX4: "offboard not available" without the stream
            elif msg.command == VEHICLE_CMD_COMPONENT_ARM_DISARM:
                self.arming_state = ARMING_STATE_ARMED if msg.param1 > 0.5 else ARMING_STATE_DISARMED
            self._status_dirty = True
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
            now_us = self.boot_us + round(t * 1e6)
            if k % self._every["pos"] == 0:
                self._publish_position(now_us)
            if k % self._every["att"] == 0:
                q = quaternion_from_euler(self.roll, self.pitch, self.yaw)
                self.att_pub.publish(self._msgs[1](timestamp=now_us, timestamp_sample=now_us, q=list(q)))
            if self._status_dirty or k % self._every["status"] == 0:
                self._status_dirty = False
                self.status_pub.publish(
                    self._msgs[2](timestamp=now_us, nav_state=self.nav_state, arming_state=self.arming_state)
                )
            if k % self._every["state"] == 0:
                self._publish_state()
            m = self._msgs[5]()
            self._s_to_stamp(t, m.clock)
            self.waiting = True
            self.clock_pub.publish(m)

        def _publish_position(self, now_us: int) -> None:
            reset_at = float(self.get_parameter("z_reset_at_s").value)
            if reset_at > 0 and self.z_counter == 0 and self.t >= reset_at:
                self.z_counter = 1
                self.z_shift = float(self.get_parameter("z_reset_m").value)
            noise = float(self.get_parameter("noise_std_m").value)
            z_alt = float(self.plant.state[0, 0]) + (self.rng.normal(0.0, noise) if noise > 0 else 0.0)
            m = self._msgs[0](timestamp=now_us, timestamp_sample=now_us)
            m.xy_valid = m.z_valid = m.v_xy_valid = m.v_z_valid = True
            invalid_from = float(self.get_parameter("z_invalid_from_s").value)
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
            gt = self._msgs[3]()
            self._s_to_stamp(t, gt.header.stamp)
            gt.pose.pose.position.z = float(self.plant.state[0, 0])
            gt.twist.twist.linear.z = float(self.plant.state[0, 1])
            gt.pose.pose.position.x, gt.pose.pose.position.y = float(self.x[0]), float(self.x[1])
            self.gt_pub.publish(gt)
            st = self._msgs[4]()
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

        def _step(self) -> None:
            t = self.t
            p = self.params
            z, vz = float(self.plant.state[0, 0]), float(self.plant.state[0, 1])
            offboard_fresh = t - self.last_ocm_t <= float(self.get_parameter("offboard_loss_timeout_s").value)
            if self.nav_state == NAVIGATION_STATE_OFFBOARD and not offboard_fresh:
                self.nav_state = NAVIGATION_STATE_AUTO_LAND  # PX4's offboard-loss failsafe
                self._status_dirty = True
                self.get_logger().info(f"offboard signal lost at {t:.3f} s: failsafe, landing")
            roll_sp = pitch_sp = 0.0
            armed = self.arming_state == ARMING_STATE_ARMED
            sp_age = t - self.last_sp_t
            sp_fresh = self.sp is not None and sp_age <= float(self.get_parameter("setpoint_timeout_s").value)
            if armed and self.nav_state == NAVIGATION_STATE_OFFBOARD and sp_fresh:
                c = -float(self.sp.thrust_body[2])
                tc = thrust_curve(c if math.isfinite(c) else 0.0, self.f)
                w, qx, qy, qz = (float(v) for v in self.sp.q_d)
                roll_sp = math.atan2(2 * (w * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
                pitch_sp = math.asin(max(-1.0, min(1.0, 2 * (w * qy - qz * qx))))
            elif armed and self.nav_state == NAVIGATION_STATE_AUTO_LAND:
                tc = p.u_trim + 0.1 * (-0.5 - vz)  # descend at 0.5 m/s
                if z <= 0.0:
                    self.landed_since = t if math.isnan(self.landed_since) else self.landed_since
                    if t - self.landed_since > 1.0:
                        self.arming_state = ARMING_STATE_DISARMED
                        self._status_dirty = True
            else:
                tc = 0.0
            a = self.dt / max(float(self.get_parameter("tilt_time_constant_s").value), self.dt)
            self.roll += a * (roll_sp - self.roll)
            self.pitch += a * (pitch_sp - self.pitch)
            q = quaternion_from_euler(self.roll, self.pitch, self.yaw)
            bz = body_z_in_ned(q)
            self.last_tc = tc
            self.plant.step(tc * bz[2])  # the vertical share of the thrust
            thrust_n = float(self.plant.state[0, 2]) / max(bz[2], 0.3)  # the total thrust along the body axis
            if float(self.plant.state[0, 0]) > 0.0:
                force = np.array([-thrust_n * bz[0], -thrust_n * bz[1]])
                if t >= float(self.get_parameter("disturbance_start_s").value):
                    force += np.asarray(self.get_parameter("horizontal_force_n").value, dtype=float)[:2]
                acc = force / p.m - (p.zeta / p.m) * self.v
                self.v = self.v + acc * self.dt
                self.x = self.x + self.v * self.dt
            else:
                self.v[:] = 0.0  # on the ground: friction holds it
            self.k += 1
            self.t = self.k * self.dt

    return FakePx4()


def main(argv: list[str] | None = None) -> int:
    from altitude_lqg.nodes.common import run_node

    return run_node("fake_px4", argv, __doc__ or "", make_node)


if __name__ == "__main__":
    sys.exit(main())
