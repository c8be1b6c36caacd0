"""The recorder node class (rclpy), started by :mod:`altitude_lqg.nodes.recorder_node` (``record``).
"""

from __future__ import annotations

import bisect
import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from altitude_lqg.core.errors import UserError
from altitude_lqg.nodes.recorder_core import (
    CLOCK_DEPTH,
    CLOCK_HISTORY,
    QUEUE_DEPTH,
    REALTIME_STREAMS,
    BagWriter,
    _drain,
    clock_ns_from_cdr,
    import_message_type,
    qos_to_rosbags,
    sequence_gap,
)


class RecorderNode(Node):
    """Subscribes (raw) to the wanted topics as they appear in the graph and writes each message to
    ``writer``; ``topics`` None records every topic (--all).

    Throughput: rclpy's executor rebuilds its wait set for every message it hands out, which caps a
    Python subscriber at a few thousand messages per second on these machines. So each callback
    also takes whatever else is already queued on its subscription (the executor's own take call)
    before returning. For the same reason the simulated clock is tracked from a raw /clock
    subscription drained the same way, instead of rclpy's TimeSource (a full callback per tick);
    stamps come from each message's middleware info, so a drained burst keeps its real timing.
    """

    def __init__(self, writer: BagWriter, topics: list[str] | None, use_sim_time: bool) -> None:
        super().__init__("recorder")
        self.writer = writer
        self.wanted = None if topics is None else [self.resolve_topic_name(t) for t in topics]
        self.best_effort = set() if use_sim_time else {self.resolve_topic_name(t) for t in REALTIME_STREAMS}
        self.subscribed: dict[str, object] = {}
        self.skipped: dict[str, str] = {}  # topic -> why it cannot be recorded
        # sequence numbers identify lost messages only while a topic has exactly one publisher
        self._single: dict[str, bool] = {}
        self.use_sim_time = use_sim_time
        self.sim_now_ns = 0  # latest /clock [ns]; 0 until the first one
        # every /clock seen: its publisher's (wall) source timestamp and its simulated time
        self._clock_src: list[int] = []
        self._clock_sim: list[int] = []
        self._clock_trimmed = False
        # sim time: messages sent after the newest /clock seen wait here until a later /clock
        # arrives, since the clock current when they were sent may still be in transit
        self._pending: list[tuple[int, str, bytes, int | None]] = []
        # /clock is best effort (to match every clock publisher): what it lost stamps messages with
        # the clock before, so it is counted (publisher sequence gaps) and reported
        self.clocks_received = 0
        self.clocks_lost = 0
        self._clock_seq: int | None = None
        if use_sim_time:
            # best effort matches a reliable /clock publisher too
            qos = QoSProfile(depth=CLOCK_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT)
            self._clock_sub = self.create_subscription(Clock, "/clock", self._on_clock, qos, raw=True)

    def now_ns(self) -> int:
        """The node's time: the latest /clock with --use-sim-time, else the system clock (as ROS time)."""
        return self.sim_now_ns if self.use_sim_time else time.time_ns()

    def stamp_ns(self, info: dict) -> int:
        """A message's receive time, from its middleware info, exact even for a drained burst.

        Wall clock: the middleware's receive timestamp. Sim time: the /clock that was current
        when the message was sent (the last clock published before it, by the publishers'
        source timestamps on this machine's clock); in lockstep, transport takes no
        simulated time, so this is the simulated receive time. A message sent after the newest
        /clock seen is held (``write_or_hold``) until a later one arrives, so a clock still in
        transit cannot make it take the one before (on a loaded machine that gave duplicate
        and missing thrust stamps).
        """
        if not self.use_sim_time:
            return int(info.get("received_timestamp") or time.time_ns())
        return self._sim_stamp(info.get("source_timestamp"))

    def _sim_stamp(self, src: int | None) -> int:
        if not src or not self._clock_src:
            return self.sim_now_ns
        i = bisect.bisect_right(self._clock_src, src) - 1
        if i < 0:
            return self._clock_sim[0] if self._clock_trimmed else 0  # sent before the first /clock
        return self._clock_sim[i]

    def _on_clock(self, data: bytes, info: dict) -> None:
        self._add_clock(data, info)
        self.drain_clock()
        self.flush_pending()

    def write_or_hold(self, topic: str, data: bytes, info: dict, seq: int | None) -> None:
        src = int(info.get("source_timestamp") or 0)
        if self.use_sim_time and src and (self._pending or not self._clock_src or src >= self._clock_src[-1]):
            self._pending.append((src, topic, data, seq))
            return
        self.writer.write(topic, self.stamp_ns(info), data, seq)

    def flush_pending(self, final: bool = False) -> None:
        """Write the held messages whose clock is now known (all of them when ``final``)."""
        if not self._pending:
            return
        newest = self._clock_src[-1] if self._clock_src else None
        n = 0
        for src, _, _, _ in self._pending:
            if not (final or (newest is not None and src < newest)):
                break
            n += 1
        for src, topic, data, seq in self._pending[:n]:
            self.writer.write(topic, self._sim_stamp(src), data, seq)
        del self._pending[:n]

    def drain_clock(self) -> None:
        """Take the /clock messages already queued, so that messages sent after them stamp right."""
        if self.use_sim_time:
            _drain(self._clock_sub, Clock, self._add_clock)

    def _add_clock(self, data: bytes, info: dict) -> None:
        t = clock_ns_from_cdr(data)
        if t is None:
            return
        self.clocks_received += 1
        seq = info.get("publication_sequence_number")
        if seq is not None:
            self.clocks_lost += sequence_gap(self._clock_seq, seq)
        self._clock_seq = seq  # a smaller number: another publisher, counting restarts
        src = int(info.get("source_timestamp") or 0)
        if self._clock_src and src < self._clock_src[-1]:
            src = self._clock_src[-1]  # keep the list sorted (several /clock publishers)
        self._clock_src.append(src)
        self._clock_sim.append(t)
        self.sim_now_ns = max(self.sim_now_ns, t)
        if len(self._clock_src) > CLOCK_HISTORY:
            del self._clock_src[: CLOCK_HISTORY // 2], self._clock_sim[: CLOCK_HISTORY // 2]
            self._clock_trimmed = True

    def poll_graph(self) -> None:
        """Subscribe to wanted topics that now have a publisher and a type."""
        for topic, sub in self.subscribed.items():
            single = sub.get_publisher_count() == 1
            if single != self._single[topic]:
                self._single[topic] = single
                self.writer.reset_sequence(topic)
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subscribed or topic in self.skipped:
                continue
            if self.wanted is None:
                # --all: hidden topics are skipped as ros2 bag does
                if any(part.startswith("_") for part in topic.split("/")):
                    continue
            elif topic not in self.wanted:
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                # only subscribers so far: wait for a publisher, whose QoS the subscription must match
                continue
            self._subscribe(topic, types, publishers)

    def _subscribe(self, topic: str, types: list[str], publishers: list) -> None:
        msgtype = types[0]
        if len(types) > 1:
            self.get_logger().warning(f"{topic} has several types {types}; recording {msgtype}")
        if not self.writer.knows_type(msgtype):
            self.skipped[topic] = f"type {msgtype} unknown to the rosbags Jazzy typestore"
            self.get_logger().warning(f"not recording {topic}: {self.skipped[topic]}")
            return
        try:
            cls = import_message_type(msgtype)
        except UserError as err:
            self.skipped[topic] = str(err)
            self.get_logger().warning(f"not recording {topic}: {err}")
            return
        offered = [info.qos_profile for info in publishers]
        # request no more than every publisher offers, else DDS refuses the match
        reliable = (
            bool(offered)
            and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
            and topic not in self.best_effort
        )
        latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=QUEUE_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        self.writer.add_topic(topic, msgtype, [qos_to_rosbags(q) for q in offered])

        def write(data: bytes, info: dict, topic: str = topic) -> None:
            seq = info.get("publication_sequence_number") if self._single[topic] else None
            self.write_or_hold(topic, data, info, seq)

        def on_message(data: bytes, info: dict, topic: str = topic) -> None:
            self.drain_clock()
            write(data, info)
            _drain(self.subscribed[topic], cls, write)

        self._single[topic] = len(publishers) == 1
        self.subscribed[topic] = self.create_subscription(cls, topic, on_message, qos, raw=True)
        self.get_logger().info(f"recording {topic} [{msgtype}]")

    def missing(self) -> list[str]:
        """Wanted topics never seen in the graph."""
        if self.wanted is None:
            return []
        return [t for t in self.wanted if t not in self.subscribed and t not in self.skipped]
