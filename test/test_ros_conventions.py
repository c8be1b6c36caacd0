"""What ROS users expect of the nodes' messages, checked on nodes built in this process (each in a context of
its own, not spun: the handlers and publishers are called directly): QoS overrides for publishers,
covariances in and out, frame ids.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import pytest
import rclpy
from rclpy.qos import ReliabilityPolicy

pytestmark = pytest.mark.ros


@contextlib.contextmanager
def node(kind: str, *ros_args: str) -> Iterator[Any]:
    """The controller or simulator node with ``--ros-args`` ``ros_args`` (parameters, QoS overrides)."""
    context = rclpy.context.Context()
    rclpy.init(context=context, args=["test", "--ros-args", *ros_args])
    n = None
    try:
        if kind == "controller":
            from altitude_lqg.nodes.controller_ros import AltitudeControllerNode

            n = AltitudeControllerNode(context=context)
        else:
            from altitude_lqg.nodes.simulator_ros import PlantSimulatorNode

            n = PlantSimulatorNode(context=context)
        yield n
    finally:
        if n is not None:
            n.destroy_node()
        rclpy.shutdown(context=context)


def test_publishers_take_qos_overrides() -> None:
    with node("controller") as ctl:
        default_depth = ctl.thrust_pub.qos_profile.depth
    overrides = [
        "-p", "qos_overrides./thrust_cmd.publisher.depth:=7",
        "-p", "qos_overrides./altitude_estimate.publisher.reliability:=best_effort",
    ]
    with node("controller", *overrides) as ctl:
        assert default_depth != 7 and ctl.thrust_pub.qos_profile.depth == 7
        assert ctl.estimate_pub.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        assert ctl.setpoint_pub.qos_profile.depth == default_depth  # the others as they were
        desc = ctl.describe_parameter("qos_overrides./thrust_cmd.publisher.depth")
        assert desc.read_only
    sim_overrides = [
        "-p", "qos_overrides./sensors/pressure.publisher.reliability:=best_effort",
        "-p", "qos_overrides./ground_truth.publisher.depth:=3",
        "-p", "qos_overrides./thrust_cmd.subscription.depth:=9",
    ]
    with node("simulator", *sim_overrides) as sim:
        assert sim.pubs["pressure"].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        assert sim.pubs["gps"].qos_profile.reliability == ReliabilityPolicy.RELIABLE
        assert sim.gt_pub.qos_profile.depth == 3
        assert sim.thrust_sub.qos_profile.depth == 9  # the subscriptions' overrides as before


def test_a_subscription_override_stays_on_its_topic() -> None:
    """rclpy writes an override into the profile it is given: the sensor subscriptions shared one."""
    with node("controller", "-p", "qos_overrides./sensors/pressure.subscription.depth:=17") as ctl:
        depths = {s.topic_name: s.qos_profile.depth for s in ctl.subscriptions}
    assert depths["/sensors/pressure"] == 17
    assert depths["/sensors/gps"] == depths["/slam/pose"] != 17, depths


# -- helpers driving a lockstep controller in this process ---------------------------------------------------

def _stamp(t_s: float) -> Any:
    return rclpy.time.Time(nanoseconds=round(t_s * 1e9)).to_msg()


def _tick(ctl: Any, t_s: float) -> None:
    from rosgraph_msgs.msg import Clock

    ctl._on_clock(Clock(clock=_stamp(t_s)))


def _pressure(t_s: float, pressure_pa: float, variance_pa2: float = 0.0) -> Any:
    from sensor_msgs.msg import FluidPressure

    m = FluidPressure(fluid_pressure=pressure_pa, variance=variance_pa2)
    m.header.stamp = _stamp(t_s)
    return m


# -- item: altitude_estimate carries the estimator's variances -------------------------------------------------

@pytest.mark.parametrize("estimator", ["ltr", "fused"])
def test_altitude_estimate_carries_the_estimators_variances(estimator: str) -> None:
    from altitude_lqg.nodes.common import UNKNOWN_VARIANCE

    args = ["-p", "lockstep:=true", "-p", f"estimator:={estimator}", "-p", "initial_altitude_m:=2.0"]
    with node("controller", *args) as ctl:
        sent: list[tuple[Any, tuple[float, float]]] = []
        ctl.estimate_pub.publish = lambda m: sent.append((m, ctl.estimator.estimate_variances()))
        _tick(ctl, 0.001)
        first = sent[-1][0]
        for k in range(2, 1500):
            t = k * 1e-3
            if k % 20 == 0:
                ctl._on_pressure(_pressure(t, 101325.0 - 0.3 * ((k // 20) % 3 - 1)))
            _tick(ctl, t)
        last, (var_z, var_v) = sent[-1]
    assert len(sent) >= 70  # 50 Hz over 1.5 s
    pose, twist = list(last.pose.covariance), list(last.twist.covariance)
    assert 0 < var_z < 0.01 and 0 < var_v < 1.0, (var_z, var_v)
    assert pose[14] == pytest.approx(var_z) and twist[14] == pytest.approx(var_v)
    # the entries an altitude estimator does not estimate: a large variance, never 0 (perfect knowledge)
    for cov in (pose, twist):
        assert [cov[7 * i] for i in (0, 1, 3, 4, 5)] == [UNKNOWN_VARIANCE] * 5
        assert all(cov[i] == 0.0 for i in range(36) if i % 7)  # off the diagonal
    if estimator == "ltr":  # before its first sample the LTR estimate vouches for nothing
        assert first.pose.covariance[14] == first.twist.covariance[14] == UNKNOWN_VARIANCE
    else:
        assert first.pose.covariance[14] < UNKNOWN_VARIANCE  # the fused filter's own P from the start


# -- item: inputs with covariance --------------------------------------------------------------------------------

def _submissions(ctl: Any) -> list[tuple[str, object, float | None]]:
    """Record (source, value or reason, std) of what the handlers submit to the estimator."""
    seen: list[tuple[str, object, float | None]] = []
    submit = ctl.estimator.submit

    def record(source, value, stamp_s, now_s, std_m=None):
        seen.append((source, value, std_m))
        return submit(source, value, stamp_s, now_s, std_m)

    ctl.estimator.submit = record
    return seen


def test_message_variances_are_each_samples_noise() -> None:
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import NavSatFix

    from altitude_lqg.plant.sensors import pressure_altitude_scale_m_per_pa

    k = pressure_altitude_scale_m_per_pa(101325.0)
    with node("controller", "-p", "lockstep:=true", "-p", "slam_msg_type:=pose_with_covariance") as ctl:
        seen = _submissions(ctl)
        _tick(ctl, 0.001)
        ctl._on_pressure(_pressure(0.001, 101325.0, (0.2 / k) ** 2))  # 0.2 m as Pa^2
        ctl._on_pressure(_pressure(0.001, 101325.0, 0.0))  # 0: pressure.noise_std_m
        ctl._on_pressure(_pressure(0.001, 101325.0, float("nan")))  # malformed: rejected, counted
        fix = NavSatFix(altitude=350.0)
        fix.header.stamp = _stamp(0.001)
        fix.position_covariance = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 4.0]
        for kind in (NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN, NavSatFix.COVARIANCE_TYPE_KNOWN,
                     NavSatFix.COVARIANCE_TYPE_APPROXIMATED, NavSatFix.COVARIANCE_TYPE_UNKNOWN):
            fix.position_covariance_type = kind
            ctl._on_gps(fix)
        pose = PoseWithCovarianceStamped()
        pose.header.stamp = _stamp(0.001)
        for variance in (0.0004, 0.0, -1.0):
            pose.pose.covariance[14] = variance
            ctl._on_slam(pose)
        rejected = ctl.estimator.status(0.001)
    assert [(s, round(std, 9) if std else std) for s, _, std in seen if s == "pressure"] == [
        ("pressure", 0.2), ("pressure", None), ("pressure", None)
    ]
    assert [v for s, v, _ in seen if s == "pressure"][2] == "non_finite"
    assert [std for s, _, std in seen if s == "gps"] == [2.0, 2.0, None, None]  # known types only
    assert [(v if isinstance(v, str) else "value", std) for s, v, std in seen if s == "slam"] == [
        ("value", pytest.approx(0.02)), ("value", None), ("out_of_range", None)
    ]
    assert rejected["pressure.rejected.non_finite"] == 1 and rejected["slam.rejected.out_of_range"] == 1
    # Odometry on the SLAM input: its pose covariance too
    with node("controller", "-p", "lockstep:=true", "-p", "slam_msg_type:=odometry") as ctl:
        seen = _submissions(ctl)
        _tick(ctl, 0.001)
        odom = Odometry()
        odom.header.stamp = _stamp(0.001)
        odom.pose.covariance[14] = 0.0009
        ctl._on_slam(odom)
    assert seen[-1][0] == "slam" and seen[-1][2] == pytest.approx(0.03)


def _fused_variance_after(noise_std_m: float, variance_pa2: float) -> float:
    """The fused estimate's z variance after 1 s of barometer samples carrying ``variance_pa2``."""
    args = ["-p", "lockstep:=true", "-p", "initial_altitude_m:=2.0", "-p", f"pressure.noise_std_m:={noise_std_m}"]
    with node("controller", *args) as ctl:
        for k in range(1, 1000):
            t = k * 1e-3
            if k % 20 == 0:
                ctl._on_pressure(_pressure(t, 101325.0, variance_pa2))
            _tick(ctl, t)
        return ctl.estimator.estimate_variances()[0]


def test_a_positive_message_variance_wins_over_noise_std_m() -> None:
    """The parameter's effect: with variance 0 in the messages, pressure.noise_std_m sets the estimate's
    variance; with a positive one, the message's variance does and the parameter no longer matters."""
    from altitude_lqg.plant.sensors import pressure_altitude_scale_m_per_pa

    var_pa2 = (0.01 / pressure_altitude_scale_m_per_pa(101325.0)) ** 2  # 1 cm
    by_param = [_fused_variance_after(n, 0.0) for n in (0.05, 0.5)]
    by_message = [_fused_variance_after(n, var_pa2) for n in (0.05, 0.5)]
    assert by_param[1] > 2 * by_param[0], by_param  # the parameter acts when the message says nothing
    assert by_message[0] == pytest.approx(by_message[1], rel=1e-9), by_message  # the message wins
    assert by_message[0] < by_param[0]  # 1 cm samples: a tighter estimate than 5 cm ones


def test_simulator_publishes_its_own_noise_variances() -> None:
    """FluidPressure.variance and NavSatFix's known covariance are the simulated noise, read back as it."""
    from sensor_msgs.msg import NavSatFix

    from altitude_lqg.nodes.simulator_ros import sample_message
    from altitude_lqg.plant.sensors import navsat_altitude_variance_m2, pressure_sample_std_m, sample_std_m
    from altitude_lqg.sim.vehicle import Sample

    with node("simulator", "-p", "pressure.noise_std_m:=0.07", "-p", "gps.noise_std_m:=1.5",
              "-p", "slam_msg_type:=pose_with_covariance", "-p", "slam.noise_std_m:=0.02") as sim:
        for pressure in (101325.0, 90000.0):  # the variance in Pa^2 follows the local dp/dz
            m = sample_message(Sample("pressure", 1.0, pressure), 1.0, sim)
            assert m.variance > 0 and pressure_sample_std_m(pressure, m.variance) == pytest.approx(0.07)
        fix = sample_message(Sample("gps", 1.0, 351.0), 1.0, sim)
        assert fix.position_covariance_type == NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
        variance = navsat_altitude_variance_m2(fix.position_covariance_type, fix.position_covariance)
        assert sample_std_m(variance) == pytest.approx(1.5)
        slam = sample_message(Sample("slam", 1.0, 0.5), 1.0, sim)
        assert type(slam).__name__ == "PoseWithCovarianceStamped"
        assert sample_std_m(slam.pose.covariance[14]) == pytest.approx(0.02)


# -- item: frames are parameters, with a prefix ------------------------------------------------------------------

def test_frames_are_parameters_with_a_prefix() -> None:
    from altitude_lqg.nodes.simulator_ros import sample_message
    from altitude_lqg.sim.vehicle import Sample

    with node("controller", "-p", "lockstep:=true") as ctl:
        sent: list[Any] = []
        ctl.estimate_pub.publish = sent.append
        _tick(ctl, 0.001)
        assert (sent[-1].header.frame_id, sent[-1].child_frame_id) == ("odom", "base_link")  # the defaults
    args = ["-p", "lockstep:=true", "-p", "frame_prefix:=uav1/", "-p", "child_frame_id:=base_stabilized"]
    with node("controller", *args) as ctl:
        sent = []
        setpoints: list[Any] = []
        ctl.estimate_pub.publish = sent.append
        ctl.setpoint_pub.publish = setpoints.append
        _tick(ctl, 0.001)
        assert (sent[-1].header.frame_id, sent[-1].child_frame_id) == ("uav1/odom", "uav1/base_stabilized")
        assert setpoints[-1].header.frame_id == "uav1/base_stabilized"
    sim_args = ["-p", "frame_prefix:=uav2/", "-p", "pressure.frame_id:=baro_link", "-p", "gps.frame_id:=gnss",
                "-p", "child_frame_id:=body", "-p", "slam_msg_type:=odometry"]
    with node("simulator", *sim_args) as sim:
        frames = {
            s: sample_message(Sample(s, 1.0, v), 1.0, sim).header.frame_id
            for s, v in (("pressure", 101325.0), ("gps", 350.0), ("slam", 0.0), ("px4", 0.0))
        }
        assert frames == {"pressure": "uav2/baro_link", "gps": "uav2/gnss", "slam": "uav2/odom", "px4": "uav2/odom"}
        assert sample_message(Sample("slam", 1.0, 0.0), 1.0, sim).child_frame_id == "uav2/body"
        truth: list[Any] = []
        velocity: list[Any] = []
        sim.gt_pub.publish = truth.append
        sim.gps_velocity_pub.publish = velocity.append
        for _ in range(300):  # 0.3 s: a ground-truth message and a GPS fix with its velocity
            sim.vehicle.step(0.0)
            sim._publish_samples(sim.vehicle.t)
        assert (truth[-1].header.frame_id, truth[-1].child_frame_id) == ("uav2/odom", "uav2/body")
        assert velocity and velocity[-1].header.frame_id == "uav2/gnss"


def test_a_bad_frame_id_is_a_one_line_error() -> None:
    import subprocess

    from altitude_lqg.core.procs import command, ros_env

    for exe, param in (("controller", "frame_id:=/odom"), ("plant_simulator", "gps.frame_id:=my gps")):
        proc = subprocess.run(
            command(exe, "--ros-args", "-p", param), env=ros_env(), capture_output=True, text=True, timeout=120
        )
        assert proc.returncode == 2, proc.stderr[-2000:]
        lines = [line for line in proc.stderr.splitlines() if "error" in line.lower()]
        assert len(lines) == 1 and "frame id" in lines[0] and "Traceback" not in proc.stderr, proc.stderr[-2000:]
