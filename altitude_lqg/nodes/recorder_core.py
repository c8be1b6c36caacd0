"""The recorder's parts that need no rclpy: the bag writer (rosbags), QoS and /clock conversions, the
topics it records by default, the signal flag. The node class is :mod:`altitude_lqg.nodes.recorder_ros`, the
`record` command :mod:`altitude_lqg.nodes.recorder_node`."""

from __future__ import annotations

import importlib
import json
import signal
import struct
from collections.abc import Iterable
from pathlib import Path
from types import FrameType

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from altitude_lqg.core.errors import UserError
from altitude_lqg.identification.bags import LOST_KEY as LOST_KEY

STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
# rosbag2's default storage since Iron (``ros2 bag record`` writes mcap unless told -s sqlite3)
DEFAULT_STORAGE = "mcap"

# What a flight of the controller and simulator nodes publishes (relative names, resolved in the
# recorder's namespace, so `-r __ns:=/uav1` records vehicle uav1). /clock is left out: replay
# regenerates it from the bag's timestamps with --clock.
DEFAULT_TOPICS = (
    "thrust_cmd",
    "altitude_setpoint",
    "sensors/pressure",
    "sensors/gps",
    "slam/pose",
    "ground_truth",
    "altitude_estimate",
    "controller_state",
    "/diagnostics",
)

# The real-time streams, subscribed best effort in real time (without --use-sim-time) as the nodes'
# own subscriptions are: over a lossy link a reliable subscription stalls in-order delivery for every
# lost packet (and can slow the publisher's other readers); the recorder keeps what arrives and
# reports what was lost (publication sequence-number gaps).
REALTIME_STREAMS = ("thrust_cmd", "thrust_setpoint", "ground_truth", "sensors/pressure", "sensors/gps", "slam/pose")

GRAPH_POLL_S = 0.1  # how often the graph is searched for topics not yet subscribed (cheap: a local cache)
DRAIN_S = 0.3  # after a stop request: time spent taking messages already delivered
QUEUE_DEPTH = 1000  # per subscription; a 1 kHz topic may wait up to 1 s for the executor


def import_message_type(msgtype: str) -> type:
    """The rclpy message class of ``pkg/msg/Name`` (also ``pkg/Name``); UserError if not importable."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise UserError(f"not a ROS message type name: '{msgtype}'")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError):
        raise UserError(f"message type {msgtype} is not installed in this Python environment") from None


def sequence_gap(last: int | None, sequence: int) -> int:
    """Messages lost between a publisher's sequence numbers ``last`` and ``sequence`` (0 after a restart,
    when the number went back)."""
    return sequence - last - 1 if last is not None and sequence > last + 1 else 0


class BagWriter:
    """A rosbag2 bag being written: topics (connections), message counts, close. No rclpy here.

    ``path`` must not exist (UserError otherwise). Types must be known to rosbags' Jazzy typestore,
    which carries their definitions (written into the bag as ``ros2 bag`` does).
    """

    def __init__(self, path: str | Path, storage: str = DEFAULT_STORAGE) -> None:
        self.path = Path(path)
        if storage not in STORAGES:
            raise UserError(f"unknown storage '{storage}' (one of: {', '.join(STORAGES)})")
        if self.path.exists():
            raise UserError(f"output path {self.path} exists already; choose a new bag path")
        if not self.path.parent.is_dir():
            raise UserError(f"output directory {self.path.parent} does not exist")
        self.storage = storage
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
            self._writer.open()
        except (WriterError, OSError) as err:
            raise UserError(f"cannot create bag {self.path}: {err}") from None
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.types: dict[str, str] = {}
        self.lost: dict[str, int] = {}  # messages missing between received ones (publisher sequence gaps)
        self._last_seq: dict[str, int] = {}
        self.closed = False

    def knows_type(self, msgtype: str) -> bool:
        return msgtype in self.typestore.fielddefs

    def add_topic(self, topic: str, msgtype: str, offered_qos: Iterable[Qos] = ()) -> None:
        """Add a connection for ``topic`` (fully qualified) of ``msgtype`` (``pkg/msg/Name``)."""
        conn = self._writer.add_connection(
            topic, msgtype, typestore=self.typestore, offered_qos_profiles=list(offered_qos)
        )
        self._connections[topic] = conn
        self.counts[topic] = 0
        self.types[topic] = msgtype

    def write(self, topic: str, timestamp_ns: int, data: bytes, sequence: int | None = None) -> None:
        """Append one serialized (CDR) message received at ``timestamp_ns``.

        ``sequence``: the publisher's sequence number, given while the topic has a single publisher;
        a jump counts the messages in between as lost (the middleware dropped them, for instance
        because a reliable publisher's history overflowed while the recorder was starved of CPU).
        """
        self._writer.write(self._connections[topic], max(0, int(timestamp_ns)), data)
        self.counts[topic] += 1
        if sequence is None:
            self._last_seq.pop(topic, None)
            return
        gap = sequence_gap(self._last_seq.get(topic), sequence)
        if gap:
            self.lost[topic] = self.lost.get(topic, 0) + gap
        self._last_seq[topic] = sequence  # a smaller number: a new publisher, tracking restarts

    def reset_sequence(self, topic: str) -> None:
        """The topic's publishers changed: the next sequence number starts a new count."""
        self._last_seq.pop(topic, None)

    def close(self) -> None:
        """Flush and write metadata.yaml (with the lost-message counts as custom data); idempotent."""
        if not self.closed:
            self.closed = True
            self._writer.set_custom_data(LOST_KEY, json.dumps(self.lost, sort_keys=True))
            self._writer.close()


def _qos_time(duration_ns: int) -> QosTime:
    sec, nsec = divmod(int(duration_ns), 1_000_000_000)
    return QosTime(sec=sec, nsec=nsec)


def qos_to_rosbags(profile) -> Qos:
    """An rclpy QoSProfile as the rosbags Qos stored in the bag's offered_qos_profiles."""
    return Qos(
        history=QosHistory[profile.history.name],
        depth=int(profile.depth),
        reliability=QosReliability[profile.reliability.name],
        durability=QosDurability[profile.durability.name],
        deadline=_qos_time(profile.deadline.nanoseconds),
        lifespan=_qos_time(profile.lifespan.nanoseconds),
        liveliness=QosLiveliness[profile.liveliness.name],
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration.nanoseconds),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def clock_ns_from_cdr(data: bytes) -> int | None:
    """The time [ns] in a serialized rosgraph_msgs/msg/Clock (CDR: 4-byte header, int32 sec, uint32 nanosec)."""
    if len(data) < 12:
        return None
    # encapsulation header: 0x00 0x01 = little-endian CDR, 0x00 0x00 = big-endian
    sec, nsec = struct.unpack_from("<iI" if data[1] & 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nsec


CLOCK_DEPTH = 1000  # /clock messages queued for the recorder (it maps each message to its tick)
CLOCK_HISTORY = 200_000  # /clock entries kept for stamping (200 s at 1 kHz), then halved
DRAIN_MAX = 500  # messages taken per callback at most, so that one busy topic cannot starve the others


def _drain(sub, cls: type, handle) -> None:
    """Take and handle what is already queued on ``sub`` (raw), as the executor's own take would."""
    try:
        with sub.handle:
            for _ in range(DRAIN_MAX):
                taken = sub.handle.take_message(cls, True)
                if taken is None:
                    return
                handle(taken[0], taken[1])
    except AttributeError:
        return  # another rclpy version: the executor delivers the rest one by one
    except Exception as err:  # InvalidHandle while shutting down
        if type(err).__name__ != "InvalidHandle":
            raise


class StopFlag:
    """Set by SIGINT/SIGTERM; the spin loop checks it between short waits."""

    def __init__(self) -> None:
        self.reason: str | None = None

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.reason = signal.Signals(signum).name
