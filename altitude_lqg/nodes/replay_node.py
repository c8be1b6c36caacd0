"""`replay`: publish a rosbag2 bag's messages with their recorded timing, as `ros2 bag play` would.

The bag (sqlite3 or mcap, read with rosbags' AnyReader) is played in timestamp order; each message's
serialized bytes are published as they are (rclpy publishes bytes raw), on publishers of the recorded
types and QoS. ``--rate`` scales time (2 = twice as fast), ``--loop`` repeats, ``--clock [HZ]``
publishes /clock with the bag's time (monotonic across loops), so that nodes with ``use_sim_time``
see the recorded timeline, for instance the controller's estimator run against recorded sensor data.

    altitude-lqg replay BAG [--rate X] [--topics T ...] [--loop] [--clock [HZ]] [--delay S]
                        [--wait-for-subscribers S] [--ros-args ...]
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.procs import OneLineArgumentParser, run_command, strip_ros_args
from altitude_lqg.nodes.recorder_core import StopFlag, import_message_type

CLOCK_TOPIC = "/clock"
DEFAULT_CLOCK_HZ = 100.0  # ros2 bag play publishes /clock at 40 Hz by default; 100 Hz resolves 10 ms
DEFAULT_DEPTH = 1000


@dataclass(frozen=True)
class Event:
    """One thing to publish ``wall_offset_s`` after playback start: a message, or a /clock tick."""

    wall_offset_s: float
    bag_time_ns: int  # on the playback timeline (monotonic across loops)
    topic: str  # CLOCK_TOPIC for a clock tick
    data: bytes | None  # serialized message; None for a clock tick


def schedule(
    messages: Iterable[tuple[str, int, bytes]],
    start_ns: int,
    rate: float = 1.0,
    clock_period_ns: int | None = None,
    time_offset_ns: int = 0,
) -> Iterator[Event]:
    """Playback events for ``messages`` (topic, timestamp [ns], bytes) in timestamp order.

    A message recorded at t is due ``(t - start_ns) / rate`` seconds (wall) after playback start;
    with ``clock_period_ns`` a clock tick is due at every bag time ``start_ns + k * period`` up to
    the last message, each before the messages of its time. ``time_offset_ns`` shifts the timeline
    (bag time and wall offset), which keeps a looped playback's clock monotonic.
    """
    if not rate > 0:
        raise UserError(f"--rate must be positive, got {rate}")
    next_tick = start_ns
    for topic, t_ns, data in messages:
        if clock_period_ns:
            while next_tick <= t_ns:
                yield Event(
                    (next_tick - start_ns + time_offset_ns) / rate / 1e9, next_tick + time_offset_ns, CLOCK_TOPIC, None
                )
                next_tick += clock_period_ns
        yield Event((t_ns - start_ns + time_offset_ns) / rate / 1e9, t_ns + time_offset_ns, topic, data)


class BagSource:
    """A bag opened for playback: its connections (optionally filtered) and a message iterator."""

    def __init__(self, path: str | Path, topics: list[str] | None = None, skip: Iterable[str] = ()) -> None:
        from rosbags.highlevel import AnyReader

        self.path = Path(path)
        if not self.path.exists():
            raise UserError(f"bag {self.path} not found")
        try:
            self.reader = AnyReader([self.path])
            self.reader.open()
        except Exception as err:  # rosbags raises several error types for damaged bags
            raise UserError(f"cannot read bag {self.path}: {_one_line(err)}") from None
        available = sorted({c.topic for c in self.reader.connections})
        wanted = None if not topics else {t if t.startswith("/") else "/" + t for t in topics}
        if wanted is not None:
            unknown = sorted(wanted - set(available))
            if unknown:
                self.reader.close()
                raise UserError(f"topic(s) {', '.join(unknown)} not in {self.path}; it has: {', '.join(available)}")
        skip = set(skip)
        self.connections = [
            c
            for c in self.reader.connections
            if (wanted is None or c.topic in wanted) and c.topic not in skip and c.msgcount > 0
        ]
        if not self.connections:
            self.reader.close()
            raise UserError(f"bag {self.path} has no messages to play (topics: {', '.join(available) or 'none'})")
        self.start_ns = self.reader.start_time
        self.end_ns = self.reader.end_time

    def messages(self) -> Iterator[tuple[str, int, bytes]]:
        try:
            for conn, t_ns, data in self.reader.messages(connections=self.connections):
                yield conn.topic, t_ns, bytes(data)
        except Exception as err:  # a truncated file fails while reading
            raise UserError(f"cannot read bag {self.path}: {_one_line(err)}") from None

    def close(self) -> None:
        self.reader.close()


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__


def parse_args(argv: list[str]):
    parser = OneLineArgumentParser(prog="replay", description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", help="rosbag2 bag directory (sqlite3 or mcap)")
    parser.add_argument("--rate", type=float, default=1.0, help="time scale: 2 plays twice as fast (default 1)")
    parser.add_argument("--topics", nargs="+", metavar="T", help="play only these topics (default: all)")
    parser.add_argument("--loop", action="store_true", help="repeat until interrupted")
    parser.add_argument(
        "--clock",
        nargs="?",
        type=float,
        const=DEFAULT_CLOCK_HZ,
        metavar="HZ",
        help=f"publish /clock with the bag's time at HZ (default {DEFAULT_CLOCK_HZ:g}) of bag time",
    )
    parser.add_argument("--delay", type=float, default=0.0, metavar="S", help="wait S seconds before playing")
    parser.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="S",
        help="before playing, wait up to S seconds until every topic has a subscriber",
    )
    args = parser.parse_args(argv)
    if not args.rate > 0:
        parser.error(f"--rate must be positive, got {args.rate:g}")
    if args.clock is not None and not args.clock > 0:
        parser.error(f"--clock rate must be positive, got {args.clock:g}")
    if args.delay < 0 or args.wait_for_subscribers < 0:
        parser.error("--delay and --wait-for-subscribers must not be negative")
    return args


def main(argv: list[str] | None = None) -> int:
    return run_command("replay", _run, argv)


def _qos_for(conn):
    """The recorded publisher QoS (reliability, durability), as ros2 bag play offers it."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    offered = list(getattr(conn.ext, "offered_qos_profiles", None) or [])
    reliability = ReliabilityPolicy.RELIABLE
    durability = DurabilityPolicy.VOLATILE
    if offered and not isinstance(offered, str):
        names = {q.reliability.name for q in offered}
        if names == {"BEST_EFFORT"}:
            reliability = ReliabilityPolicy.BEST_EFFORT
        if {q.durability.name for q in offered} == {"TRANSIENT_LOCAL"}:
            durability = DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=DEFAULT_DEPTH, reliability=reliability, durability=durability
    )


def _run(argv: list[str]) -> int:
    args = parse_args(strip_ros_args(argv))  # before importing rclpy: a bad command line fails fast
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock

    skip = [CLOCK_TOPIC] if args.clock is not None else []
    bag = BagSource(args.bag, args.topics, skip=skip)
    stop = StopFlag()
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    node = None
    counts: dict[str, int] = {}
    wall_start = time.monotonic()
    try:
        rclpy.init(args=["replay", *argv], signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node("replay")
        log = node.get_logger()
        if args.clock is not None and any(c.topic == CLOCK_TOPIC for c in bag.reader.connections):
            log.warning("the bag's own /clock is not played: --clock generates it from the bag's timestamps")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        publishers = {}
        for conn in bag.connections:
            if conn.topic in publishers:
                continue
            try:
                cls = import_message_type(conn.msgtype)
            except UserError as err:
                log.warning(f"not playing {conn.topic}: {err}")
                continue
            publishers[conn.topic] = node.create_publisher(cls, conn.topic, _qos_for(conn))
            counts[conn.topic] = 0
        if not publishers:
            raise UserError(f"none of the bag's message types is installed here; nothing to play from {bag.path}")
        clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, QoSProfile(depth=10)) if args.clock else None
        if clock_pub is not None:
            counts[CLOCK_TOPIC] = 0

        def sleep_until(deadline: float) -> None:
            # spin while waiting so that the node's services (parameters) stay responsive
            while stop.reason is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                if remaining > 0.002:
                    executor.spin_once(timeout_sec=min(remaining - 0.001, 0.05))
                else:
                    time.sleep(remaining)

        if args.wait_for_subscribers > 0:
            waited = dict(publishers)
            if clock_pub is not None:
                waited[CLOCK_TOPIC] = clock_pub
            deadline = time.monotonic() + args.wait_for_subscribers
            while stop.reason is None and time.monotonic() < deadline:
                if all(p.get_subscription_count() > 0 for p in waited.values()):
                    # our side sees the match first; give the subscribers' side a moment to see ours
                    sleep_until(time.monotonic() + 0.2)
                    break
                executor.spin_once(timeout_sec=0.05)
            lonely = [t for t, p in waited.items() if p.get_subscription_count() == 0]
            if lonely:
                log.warning(f"no subscriber on {', '.join(lonely)} after {args.wait_for_subscribers:g} s; playing")
        sleep_until(time.monotonic() + args.delay)
        span_ns = bag.end_ns - bag.start_ns
        period_ns = round(1e9 / args.clock) if args.clock else None
        log.info(
            f"playing {bag.path}: {span_ns / 1e9:.3f} s, {len(publishers)} topics, rate {args.rate:g}"
            + (", loop" if args.loop else "")
        )
        wall_start = time.monotonic()
        offset_ns = 0
        clock_msg = Clock()
        while stop.reason is None:
            for ev in schedule(bag.messages(), bag.start_ns, args.rate, period_ns, offset_ns):
                sleep_until(wall_start + ev.wall_offset_s)
                if stop.reason is not None:
                    break
                if ev.data is None:
                    if clock_pub is not None:
                        clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(ev.bag_time_ns, 1_000_000_000)
                        clock_pub.publish(clock_msg)
                        counts[CLOCK_TOPIC] += 1
                elif ev.topic in publishers:
                    publishers[ev.topic].publish(ev.data)
                    counts[ev.topic] += 1
            if not args.loop:
                break
            # next pass continues the timeline (one clock period, or 1 ms, after the last message)
            offset_ns += span_ns + (period_ns or 1_000_000)
        # reliable delivery of the last messages: give DDS a moment before the publishers go away
        sleep_until(time.monotonic() + 0.3)
    finally:
        bag.close()
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    wall = time.monotonic() - wall_start
    for topic, count in sorted(counts.items()):
        print(f"  {topic:<32} {count:>8}")
    print(f"published {sum(counts.values())} messages in {wall:.2f} s" + (f" ({stop.reason})" if stop.reason else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
