"""`replay`: a bag written with rosbags is published again over Fast DDS and received in order.

The playback schedule (rate scaling, /clock ticks, loop offsets) is a pure function tested on its
own; the live test checks counts, order and the published /clock, not wall-clock timing.
"""

from __future__ import annotations

import subprocess
import time
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.procs import NodeProcess, command, ros_env
from altitude_lqg.nodes.replay_node import CLOCK_TOPIC, BagSource, main, schedule

N = 100
SPACING_NS = 10_000_000  # 10 ms between messages: a 0.99 s bag
T0_NS = 1_000 * 1_000_000_000


def _write_bag(path: Path, storage: StoragePlugin = StoragePlugin.SQLITE3, n: int = N) -> None:
    """Float64 data=i on /thrust_cmd and Odometry z=i with header stamp = log time on /ground_truth."""
    store = get_typestore(Stores.ROS2_JAZZY)
    Float64 = store.types["std_msgs/msg/Float64"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=9, storage_plugin=storage) as writer:
        c_thrust = writer.add_connection("/thrust_cmd", "std_msgs/msg/Float64", typestore=store)
        c_truth = writer.add_connection("/ground_truth", "nav_msgs/msg/Odometry", typestore=store)
        c_empty = writer.add_connection("/unused", "std_msgs/msg/Float64", typestore=store)
        del c_empty
        for i in range(n):
            t = T0_NS + i * SPACING_NS
            writer.write(c_thrust, t, store.serialize_cdr(Float64(data=float(i)), "std_msgs/msg/Float64"))
            odo = _odometry(store, Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="map"), float(i))
            writer.write(c_truth, t, store.serialize_cdr(odo, "nav_msgs/msg/Odometry"))


def _odometry(store, header, z: float):
    """A rosbags Odometry with position z (all other fields zero)."""
    t = store.types
    vec = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)

    pose = t["geometry_msgs/msg/PoseWithCovariance"](
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=z),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        covariance=np.zeros(36),
    )
    twist = t["geometry_msgs/msg/TwistWithCovariance"](
        twist=t["geometry_msgs/msg/Twist"](linear=vec, angular=vec), covariance=np.zeros(36)
    )
    return t["nav_msgs/msg/Odometry"](header=header, child_frame_id="base", pose=pose, twist=twist)


def test_schedule_scales_time_and_interleaves_clock() -> None:
    msgs = [("/a", T0_NS + i * SPACING_NS, b"x") for i in range(N)]
    for rate in (0.5, 1.0, 4.0):
        events = list(schedule(msgs, T0_NS, rate, clock_period_ns=5_000_000))
        data = [e for e in events if e.data is not None]
        ticks = [e for e in events if e.data is None]
        assert [e.bag_time_ns for e in data] == [t for _, t, _ in msgs]
        assert all(abs(e.wall_offset_s - (e.bag_time_ns - T0_NS) / rate / 1e9) < 1e-12 for e in events)
        assert len(ticks) == 2 * (N - 1) + 1 and all(e.topic == CLOCK_TOPIC for e in ticks)
        assert [e.wall_offset_s for e in events] == sorted(e.wall_offset_s for e in events)
        # a tick at a message's time comes before the message
        first_at_t0 = [e for e in events if e.bag_time_ns == T0_NS]
        assert first_at_t0[0].data is None and first_at_t0[1].data == b"x"
    looped = list(schedule(msgs, T0_NS, 2.0, None, time_offset_ns=10**9))
    assert looped[0].bag_time_ns == T0_NS + 10**9 and looped[0].wall_offset_s == pytest.approx(0.5)
    with pytest.raises(UserError):
        list(schedule(msgs, T0_NS, 0.0))


def test_bad_bags_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    not_a_bag = tmp_path / "plain"
    not_a_bag.mkdir()
    good = tmp_path / "good"
    _write_bag(good, n=3)
    empty = tmp_path / "empty"
    _write_bag(empty, n=0)
    for argv, expect in (
        ([str(tmp_path / "missing")], "not found"),
        ([str(corrupt)], "cannot read bag"),
        ([str(not_a_bag)], "cannot read bag"),
        ([str(empty)], "no messages"),
        ([str(good), "--topics", "nope"], "it has: /ground_truth, /thrust_cmd, /unused"),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and expect in err, err
    truncated = tmp_path / "truncated"
    _write_bag(truncated, n=50)
    db = truncated / "truncated.db3"
    db.write_bytes(db.read_bytes()[:2000])
    with pytest.raises(UserError, match="cannot read bag"):
        source = BagSource(truncated)
        list(source.messages())
    proc = subprocess.run(command("replay", str(good), "--rate", "0"), env=ros_env(), capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1


@pytest.mark.ros
@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_replay_publishes_bag_in_order(tmp_path: Path, storage: StoragePlugin) -> None:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    bag = tmp_path / "bag"
    _write_bag(bag, storage)
    loop = storage == StoragePlugin.MCAP  # the second run also loops, stopped by SIGINT
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("replay_test_sub", context=ctx)
    thrust: list[float] = []
    truth: list[tuple[float, int]] = []
    clock: list[int] = []
    qos = QoSProfile(depth=1000)
    node.create_subscription(Float64, "thrust_cmd", lambda m: thrust.append(m.data), qos)
    node.create_subscription(
        Odometry,
        "ground_truth",
        lambda m: truth.append((m.pose.pose.position.z, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)),
        qos,
    )
    node.create_subscription(Clock, "/clock", lambda m: clock.append(m.clock.sec * 10**9 + m.clock.nanosec), qos)
    argv = [str(bag), "--rate", "4", "--clock", "--wait-for-subscribers", "20", "--topics", "thrust_cmd"]
    argv += ["/ground_truth"] + (["--loop"] if loop else [])
    player = NodeProcess("replay", command("replay", *argv), tmp_path / "replay.log")
    executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (player.alive() if not loop else len(thrust) < 2 * N + 10):
            executor.spin_once(timeout_sec=0.05)
        code = player.stop()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        player.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert code == 0, player.log_text()
    assert "published" in player.log_text()
    if not loop:
        assert thrust == [float(i) for i in range(N)]
        assert [z for z, _ in truth] == [float(i) for i in range(N)]
        assert len(clock) == (N - 1) * SPACING_NS // 10_000_000 + 1  # 100 Hz of bag time
    else:
        assert len(thrust) >= 2 * N + 10
        assert thrust[: 2 * N] == [float(i % N) for i in range(2 * N)]
    assert [s for _, s in truth[:N]] == [T0_NS + i * SPACING_NS for i in range(N)]
    # /clock carries the bag's time, monotonic (also across loop passes)
    assert clock[0] == T0_NS and all(a < b for a, b in pairwise(clock))
