"""The controller node class (rclpy): messages and parameters in, estimator calls, commands out.

The estimator is ``FusedEstimator`` by default (``estimator: fused``, gains designed at start-up with
``FUSED_WEIGHTS`` unless ``gains_file`` or ``--params-file`` gives them), ``AltitudeEstimator`` (the paper's LTR)
with ``estimator:=ltr``: built by ``estimators.factory.make_estimator`` and driven through the
``estimators.interface.Estimator`` protocol only (this module never asks which one flies). Sensor messages are
:mod:`~altitude_lqg.nodes.controller_inputs`' to convert, the estimate and diagnostics
:mod:`~altitude_lqg.nodes.controller_outputs`' to publish.

Started by :mod:`altitude_lqg.nodes.controller_node` (the entry point, which answers ``--help``
without importing this module). Parameters come from ``altitude_lqg.config.params.CONTROLLER``: the on-set
callback, registered before they are declared (so ``-p`` and ``--params-file`` overrides are
validated too), builds the new :class:`EstimatorConfig` (the core checks it) and rejects an invalid
one with the reason, leaving the node unchanged; the post-set callback hands it to the estimator's
``reconfigure``, which applies only what changed. A parameter that only the other estimator reads
(``params.Param.estimators``) is refused at run time with a reason naming that estimator, and logged as a
warning at start-up when it is not at its default (``config/controller.yaml`` sets every parameter).

QoS: in real time the sensor subscriptions are best effort with a short history (a lost sample is a
gap, not a stall of in-order delivery); in lockstep reliable. Every subscription and publisher can be
overridden with rclpy's ``qos_overrides.<topic>.{subscription,publisher}.*`` parameters.
"""

from __future__ import annotations

import math
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, NavSatFix
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from altitude_lqg.config import params
from altitude_lqg.core.errors import UserError
from altitude_lqg.core.node_names import CONTROLLER_NODE as NODE_NAME
from altitude_lqg.core.node_names import CONTROLLER_STATE_LABELS as STATE_LABELS
from altitude_lqg.estimators.factory import check_settings, design_weights, make_estimator
from altitude_lqg.estimators.interface import Estimator
from altitude_lqg.estimators.ltr import PressureConverter
from altitude_lqg.nodes.common import (
    TickTiming,
    clock_qos,
    declare_spec,
    endpoint_qos,
    qos_overrides,
    reliable_qos,
    s_to_stamp,
    shutdown_safe,
    stamp_to_s,
    stream_qos,
    stream_subscription_qos,
)
from altitude_lqg.nodes.controller_config import config_from, fused_from, load_gains
from altitude_lqg.nodes.controller_inputs import SampleInputs
from altitude_lqg.nodes.controller_outputs import EstimateOutputs


class AltitudeControllerNode(Node):
    """Node ``altitude_controller``: the estimator and controller core on ROS topics and parameters."""

    def __init__(self, **node_kwargs: Any) -> None:
        """``node_kwargs``: rclpy Node keywords (a test's own ``context``)."""
        super().__init__(NODE_NAME, **node_kwargs)
        self._spec = params.node_params("controller")
        self._values: dict[str, Any] = params.defaults("controller")
        self.estimator: Estimator | None = None  # the one interface: which estimator flies is make_estimator's
        # validate before declaring, so -p and --params-file overrides are validated too
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        declare_spec(self, self._spec)
        self._values = {n: self.get_parameter(n).value for n in self._values}
        v = self._values
        for name in params.unread_settings(v["estimator"], v):
            self.get_logger().warning(
                f"{name} = {v[name]!r} is ignored: it is read by the "
                f"{'/'.join(params.by_name('controller')[name].estimators)} estimator only and this node runs "
                f"the {v['estimator']} estimator"
            )
        self.rate_hz = float(v["rate_hz"])
        self.lockstep = bool(v["lockstep"])
        overrides = {k: p.value for k, p in getattr(self, "_parameter_overrides", {}).items()}
        weights = design_weights(v["estimator"])
        self.gains = load_gains(v["gains_file"], v["plant_file"], self.rate_hz, overrides, weights)
        origin = (
            f"from {v['gains_file']}"
            if v["gains_file"]
            else "from --params-file"
            if "gains.kd" in overrides
            else "designed at start-up"
        )
        try:
            # the fused settings are built (so checked) only by the estimator that reads them
            self.estimator = make_estimator(v["estimator"], self.gains, config_from(v), lambda: fused_from(v))
        except UserError:
            raise
        except Exception as err:  # e.g. a Riccati solver failing for extreme noise settings
            raise UserError(f"observer design failed for these source settings: {err}") from None
        self.inputs = SampleInputs(self, v)  # sensor messages -> the estimator's samples
        self.outputs = EstimateOutputs(self)  # the estimate, controller_state and /diagnostics
        self._make_topics(v)
        self._px4_state: tuple[float, bool, float] | None = None  # arrival, engaged, thrust flown
        self.px4_state_rejected = 0
        self._next_estimate = -math.inf
        self._next_diag = -math.inf
        self._last_tick_t: float | None = None
        self.timing = TickTiming(self.rate_hz)
        self.clock_repeats = 0
        self.clock_backwards = 0
        if self.lockstep:
            self.create_subscription(Clock, "/clock", shutdown_safe(self._on_clock), clock_qos())
        else:
            self.create_timer(1.0 / self.rate_hz, shutdown_safe(self._on_timer))
        c = self.estimator.config
        self.get_logger().info(
            f"altitude controller at {self.rate_hz:g} Hz ({'lockstep on /clock' if self.lockstep else 'timer'}),"
            f" estimator {v['estimator']}, source {c.sensor_source}, fallback order {list(c.source_priority)},"
            f" gains {origin} "
            f"(kd={[round(float(k), 3) for k in self.gains.kd]})"
        )

    def _make_topics(self, v: dict[str, Any]) -> None:
        qos = reliable_qos()
        sensor_qos = stream_subscription_qos(self.lockstep)
        over = qos_overrides()
        # sensor subscriptions first: in one executor pass they are served before /clock (lockstep order)
        slam_type = {"pose": PoseStamped, "odometry": Odometry, "pose_with_covariance": PoseWithCovarianceStamped}[
            v["slam_msg_type"]
        ]
        for msg_type, topic, callback, profile in (
            (FluidPressure, v["pressure_topic"], self._on_pressure, sensor_qos),
            (NavSatFix, v["gps_topic"], self._on_gps, sensor_qos),
            (TwistStamped, v["gps_velocity_topic"], self.inputs.on_gps_velocity, sensor_qos),
            (slam_type, v["slam_topic"], self._on_slam, sensor_qos),
            (PoseWithCovarianceStamped, v["px4_topic"], self.inputs.on_px4, sensor_qos),
            (Float64, "altitude_setpoint", self._on_setpoint, qos),
        ):
            self.create_subscription(
                msg_type, topic, shutdown_safe(callback), endpoint_qos(profile), qos_overriding_options=over
            )
        if v["px4_state_topic"]:
            self.create_subscription(
                Float64MultiArray, v["px4_state_topic"], shutdown_safe(self._on_px4_state), endpoint_qos(qos)
            )
        stream = stream_qos(self.lockstep)

        def pub(msg_type: Any, topic: str, profile: Any) -> Any:  # qos_overrides.<topic>.publisher.* too
            return self.create_publisher(msg_type, topic, endpoint_qos(profile), qos_overriding_options=over)

        self.thrust_pub = pub(Float64, "thrust_cmd", stream)
        self.setpoint_pub = pub(Vector3Stamped, "thrust_setpoint", stream)
        self.estimate_pub = pub(Odometry, "altitude_estimate", qos)
        self.state_pub = pub(Float64MultiArray, "controller_state", qos)
        self.diag_pub = pub(DiagnosticArray, "/diagnostics", 10)
        self._estimate_period = 1.0 / float(v["estimate_rate_hz"])
        self._diag_period = 1.0 / float(v["diagnostics_rate_hz"])
        assert self.estimator is not None
        self._thrust_msg = Float64(data=float(self.estimator.u))
        self._stamped_msg = Vector3Stamped()
        prefix = v["frame_prefix"]
        self.frame_id = prefix + v["frame_id"]
        self.child_frame_id = prefix + v["child_frame_id"]
        self._stamped_msg.header.frame_id = self.child_frame_id
        self._state_msg = Float64MultiArray()
        self._state_msg.layout.dim = [
            MultiArrayDimension(label=",".join(STATE_LABELS), size=len(STATE_LABELS), stride=len(STATE_LABELS))
        ]

    # -- parameters ----------------------------------------------------------------------------

    def _validate(self, changes: list[Parameter]) -> SetParametersResult:
        given = {p.name: p.value for p in changes if p.name in self._values}
        merged = {**self._values, **given}
        if self.estimator is not None:  # at run time; at start-up the constructor warns instead
            for name, value in given.items():
                reason = params.refusal(self._values["estimator"], name, value, self._values[name])
                if reason is not None:
                    return SetParametersResult(successful=False, reason=reason)
        try:
            params.check_node_only("controller", given)
            cfg = config_from(merged)
            if float(merged["reference_pressure_pa"]) != 0.0:
                PressureConverter(float(merged["reference_pressure_pa"]))
            if self.estimator is not None:
                self.estimator.check_reconfigure(cfg)
            check_settings(merged["estimator"], lambda: fused_from(merged))
        except UserError as err:
            return SetParametersResult(successful=False, reason=str(err))
        except (TypeError, ValueError) as err:
            return SetParametersResult(successful=False, reason=f"bad parameter value: {err}")
        return SetParametersResult(successful=True)

    def _apply(self, changes: list[Parameter]) -> None:
        for p in changes:
            if p.name in self._values:
                self._values[p.name] = p.value
        if self.estimator is None:
            return  # declaration: the constructor builds everything from the values
        try:
            changed = self.estimator.reconfigure(config_from(self._values))
        except Exception as err:  # validated before; never let a parameter change kill the node
            self.get_logger().error(f"applying {[p.name for p in changes]} failed: {err}")
            return
        if changed:
            self.get_logger().info(f"reconfigured: {', '.join(changed)}")

    # -- inputs --------------------------------------------------------------------------------

    def _now(self) -> float:
        """Node clock [s]; in lockstep the time of the last /clock tick (so use_sim_time is optional)."""
        if self.lockstep:
            return 0.0 if self._last_tick_t is None else self._last_tick_t
        return self.get_clock().now().nanoseconds * 1e-9

    # the sensor callbacks (SampleInputs)

    def _on_pressure(self, msg: FluidPressure) -> None:
        self.inputs.on_pressure(msg)

    def _on_gps(self, msg: NavSatFix) -> None:
        self.inputs.on_gps(msg)

    def _on_slam(self, msg: Any) -> None:
        self.inputs.on_slam(msg)

    def _on_px4_state(self, msg: Float64MultiArray) -> None:
        """px4_bridge's [engaged, armed, landed, nav_state, thrust_flown]: held while PX4 does not fly us."""
        data = list(msg.data)
        if len(data) < 5 or not all(math.isfinite(v) for v in data[:4]):
            self.px4_state_rejected += 1
            self.get_logger().warning(f"px4 state {data!r} rejected (5 values expected, the first 4 finite)",
                                      throttle_duration_sec=2.0)
            return
        self._px4_state = (self._now(), data[0] > 0.5, float(data[4]))

    def _apply_px4_state(self, now: float) -> None:
        st = self._px4_state
        if st is None:
            return  # no px4_bridge: nothing to hold for
        arrived, engaged, flown = st
        stale = now - arrived > float(self._values["px4_state_timeout_s"])
        assert self.estimator is not None
        self.estimator.set_hold(stale or not engaged, None if stale else flown)

    def _on_setpoint(self, msg: Float64) -> None:
        assert self.estimator is not None
        reason = self.estimator.set_setpoint(float(msg.data))
        if reason is not None:
            self.get_logger().warning(
                f"setpoint {msg.data!r} {'clamped to' if reason == 'clamped' else 'rejected:'} "
                f"{self.estimator.setpoint_m if reason == 'clamped' else reason}",
                throttle_duration_sec=2.0,
            )

    def diagnostics_values(self, now: float) -> dict[str, str]:
        """What /diagnostics carries now (EstimateOutputs)."""
        return self.outputs.diagnostics_values(now)

    # -- ticking -------------------------------------------------------------------------------

    def _on_clock(self, msg: Clock) -> None:
        t = stamp_to_s(msg.clock)
        if self._last_tick_t is not None and t <= self._last_tick_t:
            if t == self._last_tick_t:
                # the simulator re-sent the clock (its command may be lost): answer it again
                self.clock_repeats += 1
                self._publish_command()
            else:
                self.clock_backwards += 1
                self.get_logger().warning(f"/clock went backwards to {t:.3f} s; ignored", throttle_duration_sec=2.0)
            return
        self._tick(t)

    def _on_timer(self) -> None:
        self._tick(self._now())

    def _publish_command(self) -> None:
        self.thrust_pub.publish(self._thrust_msg)
        self.setpoint_pub.publish(self._stamped_msg)

    def _tick(self, now: float) -> None:
        w0 = time.monotonic()
        self.timing.tick_started(w0)
        self._last_tick_t = now
        est = self.estimator
        assert est is not None
        self._apply_px4_state(now)
        u = float(est.tick(now))
        self._thrust_msg.data = u
        self._stamped_msg.vector.z = u
        s_to_stamp(now, self._stamped_msg.header.stamp)
        self._publish_command()
        if self.timing.pending_arrivals:
            self.timing.command_published()
        if est.events:
            for line in est.events:
                self.get_logger().info(line)
            est.events.clear()
        if now >= self._next_estimate:
            self._next_estimate = max(self._next_estimate + self._estimate_period, now)
            self.outputs.publish_estimate(now)
        if now >= self._next_diag:
            self._next_diag = max(self._next_diag + self._diag_period, now)
            self.outputs.publish_diagnostics(now)
        self.timing.compute.add(time.monotonic() - w0)

    # -- outputs -------------------------------------------------------------------------------
