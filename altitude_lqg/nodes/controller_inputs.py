"""The controller node's sensor inputs: each message converted to an altitude sample (the converters set
the frame: pressure -> ISA altitude, GPS -> above its home, SLAM and PX4 -> above their first pose) and
submitted to the estimator with its stamp and, where the message carries one, its own noise.

A positive variance in the message is that sample's noise (the fused estimator weighs it so; the LTR
observer's gains are fixed per source and ignore it); 0 or absent: the source's noise_std_m. A malformed
variance (a reason) rejects the sample, counted, before its value reaches the converter (a first pressure or
GPS fix sets the frame)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from geometry_msgs.msg import PoseWithCovarianceStamped, TwistStamped
from sensor_msgs.msg import FluidPressure, NavSatFix

from altitude_lqg.estimators.ltr import GpsConverter, PressureConverter, SlamConverter
from altitude_lqg.nodes.common import stamp_to_s
from altitude_lqg.plant.sensors import navsat_altitude_variance_m2, pressure_sample_std_m, sample_std_m

if TYPE_CHECKING:
    from altitude_lqg.nodes.controller_ros import AltitudeControllerNode


class SampleInputs:
    """The sensor callbacks of an :class:`~altitude_lqg.nodes.controller_ros.AltitudeControllerNode`."""

    def __init__(self, node: AltitudeControllerNode, v: dict[str, Any]) -> None:
        self.node = node
        self.conv_pressure = PressureConverter(float(v["reference_pressure_pa"]))
        self.conv_gps = GpsConverter(home_samples=int(v["gps_home_samples"]))
        self.conv_slam = SlamConverter()
        self.conv_px4 = SlamConverter()

    def submit(self, source: str, value: float | str, stamp: Any, std_m: float | None = None) -> None:
        node = self.node
        assert node.estimator is not None
        st = stamp_to_s(stamp)
        reason = node.estimator.submit(source, value, st, node._now(), std_m)
        if reason is None and not node.lockstep:
            node.timing.sample_arrived(source, st)
        elif reason is not None and reason != "initialising":
            node.get_logger().warning(f"{source} sample rejected: {reason}", throttle_duration_sec=2.0)

    def on_pressure(self, msg: FluidPressure) -> None:
        pressure = float(msg.fluid_pressure)
        std = pressure_sample_std_m(pressure, float(msg.variance))
        if isinstance(std, str):
            self.submit("pressure", std, msg.header.stamp)
            return
        self.submit("pressure", self.conv_pressure(pressure), msg.header.stamp, std)

    def on_gps(self, msg: NavSatFix) -> None:
        std = sample_std_m(navsat_altitude_variance_m2(int(msg.position_covariance_type), msg.position_covariance))
        if isinstance(std, str):
            self.submit("gps", std, msg.header.stamp)
            return
        self.submit("gps", self.conv_gps(int(msg.status.status), float(msg.altitude)), msg.header.stamp, std)

    def on_gps_velocity(self, msg: TwistStamped) -> None:
        node = self.node
        # the LTR estimator flies the altitude alone (and so does gps.velocity_noise_std_mps 0)
        est = node.estimator
        if est is None or not est.fuses_velocity("gps"):
            return
        reason = est.submit_velocity("gps", float(msg.twist.linear.z), stamp_to_s(msg.header.stamp), node._now())
        if reason is not None:
            node.get_logger().warning(f"gps velocity sample rejected: {reason}", throttle_duration_sec=2.0)

    def on_slam(self, msg: Any) -> None:
        # PoseStamped: pose.position; Odometry and PoseWithCovarianceStamped: pose.pose and pose.covariance
        with_cov = hasattr(msg.pose, "covariance")
        pose = msg.pose.pose if with_cov else msg.pose
        std = sample_std_m(float(msg.pose.covariance[14])) if with_cov else None
        if isinstance(std, str):
            self.submit("slam", std, msg.header.stamp)
            return
        self.submit("slam", self.conv_slam(float(pose.position.z)), msg.header.stamp, std)

    def on_px4(self, msg: PoseWithCovarianceStamped) -> None:
        # epv^2 as each sample's noise, as the px4_bridge publishes it
        std = sample_std_m(float(msg.pose.covariance[14]))
        if isinstance(std, str):
            self.submit("px4", std, msg.header.stamp)  # counted as the malformed sample it is
            return
        self.submit("px4", self.conv_px4(float(msg.pose.pose.position.z)), msg.header.stamp, std)
