"""`record`: topics -> an ordinary rosbag2 bag (mcap or sqlite3), since `ros2 bag` is not installable here.

Raw (serialized) subscriptions, so no message is deserialized; message types come from the ROS graph
and the graph is polled so that topics appearing later are recorded too. Each message is stamped with
its receive time: the middleware's receive timestamp, or with ``--use-sim-time`` the /clock current
when it was sent (so bags of a lockstep run have exact simulated timing); :class:`rosbags.rosbag2.Writer`
writes it. SIGINT,
SIGTERM or ``--duration`` end the recording cleanly: pending messages are taken, the writer flushes
and closes (metadata.yaml with per-topic counts, as ``ros2 bag info`` reads it). Messages the
middleware lost before they arrived (gaps in a publisher's sequence numbers) are counted, logged and
written to the metadata's custom_data. In real time the sensor, thrust and ground-truth streams
(``REALTIME_STREAMS``) are subscribed best effort, so a lossy link loses messages instead of stalling
them; other topics match their publishers' reliability.

    altitude-lqg record -o BAG [--storage mcap|sqlite3] [--topics T ...] [--all] [--duration S]
                        [--use-sim-time] [--ros-args ...]
"""

from __future__ import annotations

import signal
import sys
import time

from altitude_lqg.core.procs import OneLineArgumentParser, run_command, strip_ros_args
from altitude_lqg.nodes.recorder_core import DEFAULT_STORAGE as DEFAULT_STORAGE
from altitude_lqg.nodes.recorder_core import DEFAULT_TOPICS as DEFAULT_TOPICS
from altitude_lqg.nodes.recorder_core import DRAIN_S as DRAIN_S
from altitude_lqg.nodes.recorder_core import GRAPH_POLL_S as GRAPH_POLL_S
from altitude_lqg.nodes.recorder_core import LOST_KEY as LOST_KEY
from altitude_lqg.nodes.recorder_core import STORAGES as STORAGES
from altitude_lqg.nodes.recorder_core import BagWriter as BagWriter
from altitude_lqg.nodes.recorder_core import StopFlag as StopFlag
from altitude_lqg.nodes.recorder_core import clock_ns_from_cdr as clock_ns_from_cdr
from altitude_lqg.nodes.recorder_core import import_message_type as import_message_type


def make_recorder_node(writer: BagWriter, topics: list[str] | None, use_sim_time: bool):
    """The recorder node (rclpy imported here, so that ``record --help`` needs no ROS graph).

    See :class:`altitude_lqg.nodes.recorder_ros.RecorderNode`.
    """
    from altitude_lqg.nodes.recorder_ros import RecorderNode

    return RecorderNode(writer, topics, use_sim_time)


def parse_args(argv: list[str]):
    parser = OneLineArgumentParser(prog="record", description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", required=True, help="bag directory to create (must not exist)")
    parser.add_argument(
        "--storage",
        choices=sorted(STORAGES),
        default=DEFAULT_STORAGE,
        help=f"storage plugin (default {DEFAULT_STORAGE}, as ros2 bag since Iron)",
    )
    parser.add_argument("--topics", nargs="+", metavar="T", help=f"topics (default: {' '.join(DEFAULT_TOPICS)})")
    parser.add_argument("--all", action="store_true", help="record every (non-hidden) topic of the graph")
    parser.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="stop after S seconds of the node clock (simulated seconds with --use-sim-time)",
    )
    parser.add_argument("--use-sim-time", action="store_true", help="stamp messages with /clock time")
    args = parser.parse_args(argv)
    if args.all and args.topics:
        parser.error("--all and --topics exclude each other")
    if args.duration is not None and not args.duration > 0:
        parser.error("--duration must be a positive number of seconds")
    return args


def main(argv: list[str] | None = None) -> int:
    return run_command("record", _run, argv)


def _run(argv: list[str]) -> int:
    args = parse_args(strip_ros_args(argv))  # before importing rclpy: a bad command line fails fast
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    writer = BagWriter(args.output, args.storage)
    stop = StopFlag()
    # rclpy's own handler would shut the context down under us; ours lets the loop finish cleanly
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    node = None
    try:
        rclpy.init(args=["record", *argv], signal_handler_options=SignalHandlerOptions.NO)
        topics = None if args.all else (args.topics or list(DEFAULT_TOPICS))
        node = make_recorder_node(writer, topics, args.use_sim_time)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        log = node.get_logger()
        log.info(f"writing {args.storage} bag {writer.path}")
        start_wall = time.monotonic()
        start_clock_ns: int | None = None
        next_poll = 0.0
        reported_missing = False
        while stop.reason is None:
            now_wall = time.monotonic()
            if now_wall >= next_poll:
                node.poll_graph()
                next_poll = now_wall + GRAPH_POLL_S
                if not reported_missing and now_wall - start_wall > 5.0 and node.missing():
                    log.warning(f"no publisher yet on {', '.join(node.missing())}; still waiting")
                    reported_missing = True
            executor.spin_once(timeout_sec=0.05)
            if args.duration is not None:
                now_ns = node.now_ns()
                if start_clock_ns is None and now_ns > 0:  # sim time starts at the first /clock
                    start_clock_ns = now_ns
                if start_clock_ns is not None and now_ns - start_clock_ns >= args.duration * 1e9:
                    stop.reason = "duration"
        drain_end = time.monotonic() + DRAIN_S
        while time.monotonic() < drain_end:
            executor.spin_once(timeout_sec=0.02)
        for topic in node.missing():
            log.warning(f"topic {topic} never appeared; not in the bag")
        for topic, n in sorted(writer.lost.items()):
            log.warning(f"{topic}: {n} messages lost before they reached the recorder (publisher sequence gaps)")
        if node.use_sim_time:
            log.info(f"/clock: {node.clocks_received} received, {node.clocks_lost} lost (sequence gaps)")
        total = sum(writer.counts.values())
        log.info(f"stopped ({stop.reason}): {total} messages on {len(writer.counts)} topics")
    finally:
        if node is not None:
            node.flush_pending(final=True)
        writer.close()
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    for topic, count in sorted(writer.counts.items()):
        lost = f"  ({writer.lost[topic]} lost)" if writer.lost.get(topic) else ""
        print(f"  {topic:<32} {writer.types[topic]:<36} {count:>8}{lost}")
    print(f"recorded {sum(writer.counts.values())} messages on {len(writer.counts)} topics to {writer.path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
