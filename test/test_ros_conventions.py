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
