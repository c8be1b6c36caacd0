"""`record`: a live session over Fast DDS written to sqlite3 and mcap bags, read back with rosbags.

A publisher in the test process feeds a recorder process; a topic that appears only after the
recorder started must be recorded too, and nothing published may be missing from the bag.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from itertools import pairwise
from pathlib import Path

import pytest
import yaml
from rosbags.highlevel import AnyReader

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.procs import NodeProcess, command, ros_env
from altitude_lqg.nodes.recorder_node import LOST_KEY, BagWriter, clock_ns_from_cdr, import_message_type, main

N_MESSAGES = 300
SIM_T0_S = 100.0  # sim time of the first /clock in the use_sim_time run


def test_existing_output_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists already" in err


def test_bad_command_lines_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (
        ["--storage", "zip", "-o", str(tmp_path / "b")],
        ["-o", str(tmp_path / "b"), "--all", "--topics", "x"],
        ["-o", str(tmp_path / "b"), "--duration", "-1"],
        ["--ros-args", "-r", "__ns:=/uav1"],  # no -o
    ):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, err
    # and as a command: status 2, one line, no bag created
    proc = subprocess.run(command("record"), env=ros_env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert not (tmp_path / "b").exists()


def test_bag_writer_rejects_bad_paths(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="does not exist"):
        BagWriter(tmp_path / "no" / "bag")
    with pytest.raises(UserError, match="unknown storage"):
        BagWriter(tmp_path / "bag", "rosbag1")
    with pytest.raises(UserError, match="not a ROS message type"):
        import_message_type("Float64")
    with pytest.raises(UserError, match="not installed"):
        import_message_type("no_such_pkg/msg/Thing")


def test_default_storage_is_mcap_and_sqlite3_stays_an_option(tmp_path: Path) -> None:
    """rosbag2's default storage since Iron is mcap: `record` writes it unless told --storage sqlite3."""
    from altitude_lqg.nodes.recorder_node import parse_args

    assert parse_args(["-o", str(tmp_path / "a")]).storage == "mcap"
    assert parse_args(["-o", str(tmp_path / "b"), "--storage", "sqlite3"]).storage == "sqlite3"
    for name, storage, suffix in (("default", None, ".mcap"), ("sqlite", "sqlite3", ".db3")):
        writer = BagWriter(tmp_path / name) if storage is None else BagWriter(tmp_path / name, storage)
        writer.add_topic("/a", "std_msgs/msg/Float64")
        writer.write("/a", 1, bytes([0, 1, 0, 0]) + bytes(8), None)
        writer.close()
        meta = yaml.safe_load((tmp_path / name / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["storage_identifier"] == (storage or "mcap")
        assert [p.suffix for p in (tmp_path / name).iterdir() if p.suffix in (".mcap", ".db3")] == [suffix]
        with AnyReader([tmp_path / name]) as reader:
            assert reader.message_count == 1


def test_sequence_gaps_count_lost_messages(tmp_path: Path) -> None:
    writer = BagWriter(tmp_path / "bag", "mcap")
    writer.add_topic("/a", "std_msgs/msg/Float64")
    data = bytes([0, 1, 0, 0]) + bytes(8)
    for seq in (5, 6, 9, 10, 2, 3, None, 7, 12):  # 2 lost, a restarted publisher, untracked, 4 lost
        writer.write("/a", 1, data, seq)
    writer.reset_sequence("/a")
    writer.write("/a", 1, data, 40)  # new publisher set: not a gap
    writer.close()
    assert writer.counts["/a"] == 10 and writer.lost == {"/a": 6}
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"][LOST_KEY] == '{"/a": 6}'


def test_clock_from_cdr() -> None:
    le = bytes([0, 1, 0, 0]) + (12).to_bytes(4, "little") + (345).to_bytes(4, "little")
    be = bytes([0, 0, 0, 0]) + (12).to_bytes(4, "big") + (345).to_bytes(4, "big")
    assert clock_ns_from_cdr(le) == clock_ns_from_cdr(be) == 12_000_000_345
    assert clock_ns_from_cdr(b"\x00\x01") is None


def _clock_ns(t_s: float) -> int:
    return round(t_s * 1e9)


def _wait(predicate, timeout_s: float, spin) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        spin()
    return predicate()


@pytest.mark.ros
@pytest.mark.parametrize("storage,sim_time", [("sqlite3", False), ("mcap", True)])
def test_live_session_recorded_completely(tmp_path: Path, storage: str, sim_time: bool) -> None:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    bag = tmp_path / "bag"
    argv = ["-o", str(bag), "--storage", storage, "--topics", "thrust_cmd", "ground_truth", "never_published"]
    if sim_time:
        argv.append("--use-sim-time")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("record_test_pub", context=ctx)
    qos = QoSProfile(depth=N_MESSAGES)
    thrust = node.create_publisher(Float64, "thrust_cmd", qos)
    clock = node.create_publisher(Clock, "/clock", qos)
    recorder = NodeProcess("recorder", command("record", *argv), tmp_path / "recorder.log")
    try:

        def spin() -> None:
            time.sleep(0.05)  # publishers need no executor; only discovery has to happen

        def publish_clock(t_s: float) -> None:
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(_clock_ns(t_s), 1_000_000_000)
            clock.publish(msg)

        assert _wait(lambda: thrust.get_subscription_count() > 0, 20, spin), recorder.log_text()
        if sim_time:
            assert _wait(lambda: clock.get_subscription_count() > 0, 20, spin), recorder.log_text()
            publish_clock(SIM_T0_S)
            time.sleep(0.2)
        for i in range(N_MESSAGES):
            if sim_time:
                publish_clock(SIM_T0_S + 0.001 * i)
            thrust.publish(Float64(data=float(i)))
            time.sleep(0.001)
        # a topic that appears after the recorder has started
        truth = node.create_publisher(Odometry, "ground_truth", qos)
        assert _wait(lambda: truth.get_subscription_count() > 0, 20, spin), recorder.log_text()
        for i in range(N_MESSAGES):
            msg = Odometry()
            msg.pose.pose.position.z = float(i)
            truth.publish(msg)
        for pub in (thrust, truth, clock):
            assert pub.wait_for_all_acked(Duration(seconds=10))
        assert recorder.stop() == 0, recorder.log_text()
    finally:
        recorder.stop()
        node.destroy_node()
        rclpy.shutdown(context=ctx)

    log = recorder.log_text()
    assert "never_published never appeared" in log
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    # the fields `ros2 bag info` prints
    for key in ("version", "storage_identifier", "duration", "starting_time", "message_count", "files"):
        assert key in meta, key
    assert meta["storage_identifier"] == storage
    assert meta["message_count"] == 2 * N_MESSAGES, (meta["message_count"], meta["custom_data"], log)
    assert json.loads(meta["custom_data"][LOST_KEY]) == {}  # no sequence gaps either
    with AnyReader([bag]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {"/thrust_cmd": "std_msgs/msg/Float64", "/ground_truth": "nav_msgs/msg/Odometry"}
        values: dict[str, list[float]] = {"/thrust_cmd": [], "/ground_truth": []}
        stamps = []
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            values[conn.topic].append(msg.data if conn.topic == "/thrust_cmd" else msg.pose.pose.position.z)
            stamps.append(t_ns)
    expected = [float(i) for i in range(N_MESSAGES)]
    assert values["/thrust_cmd"] == expected  # none lost, none reordered
    assert values["/ground_truth"] == expected
    assert all(a <= b for a, b in pairwise(stamps))
    if sim_time:
        # each message stamped with the /clock published just before it, not with wall time
        with AnyReader([bag]) as reader:
            conns = [c for c in reader.connections if c.topic == "/thrust_cmd"]
            thrust_stamps = [t for _, t, _ in reader.messages(connections=conns)]
        clocks = [_clock_ns(SIM_T0_S + 0.001 * i) for i in range(N_MESSAGES)]
        # never a clock published after the message; exact unless its clock was lost on the recorder's
        # best-effort /clock subscription (counted and logged), then an earlier one
        assert all(c - 50_000_000 <= t <= c for t, c in zip(thrust_stamps, clocks, strict=True))
        m = re.search(r"/clock: (\d+) received, (\d+) lost", log)
        assert m, log
        received, lost = int(m[1]), int(m[2])
        assert received + lost >= N_MESSAGES + 1  # SIM_T0_S, then one per message
        inexact = sum(t != c for t, c in zip(thrust_stamps, clocks, strict=True))
        assert inexact <= lost, (inexact, lost)
        assert stamps[-1] == clocks[-1]  # the odometry, sent after the last clock
    else:
        assert abs(stamps[-1] / 1e9 - time.time()) < 3600


@pytest.mark.ros
def test_duration_ends_recording_cleanly(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    proc = subprocess.run(
        command("record", "-o", str(bag), "--all", "--duration", "1.0"),
        env=ros_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert "recorded" in proc.stdout and "(duration)" in proc.stderr
    assert (bag / "metadata.yaml").is_file()  # closed: the writer wrote its metadata
    with AnyReader([bag]) as reader:  # and the storage is readable
        assert sum(c.msgcount for c in reader.connections) == reader.message_count


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
