"""Helpers shared by the controller and simulator nodes: QoS, parameter descriptors, the main() wrapper.

rclpy is imported inside the functions, so that ``--help`` works without a ROS graph and the
ROS-free parts of the node modules stay importable anywhere.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from altitude_lqg.errors import UserError

# Reliable, keep-last: the lockstep handshake must not lose a command or a clock tick, and a
# sensor sample lost on loopback would make a lockstep run non-deterministic.
QOS_DEPTH = 50


def shutdown_safe(callback: Callable[..., Any]) -> Callable[..., Any]:
    """The callback, ending quietly when SIGINT shuts the context down mid-call (publish then raises)."""

    @functools.wraps(callback)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return callback(*args, **kwargs)
        except Exception:
            import rclpy

            if not rclpy.ok():
                return None
            raise

    return wrapper


def stream_qos(lockstep: bool) -> Any:
    """QoS of the 1 kHz streams (thrust_cmd, ground_truth).

    In real time not deeper than the default: over a lossy link a deep reliable history delays every
    message (451 ms median at 10 % loss with depth 1000 against 23 ms with 50, docs/reliability.md).
    In lockstep nothing waits on the wire, and a deep history keeps a recorder that falls behind on a
    loaded machine from losing messages.
    """
    return reliable_qos(1000 if lockstep else QOS_DEPTH)


def reliable_qos(depth: int = QOS_DEPTH) -> Any:
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


def clock_qos() -> Any:
    """/clock as rclpy's TimeSource subscribes it (reliable would also match its best-effort reader)."""
    return reliable_qos(10)


def descriptor(
    description: str,
    *,
    read_only: bool = False,
    lo: float | None = None,
    hi: float | None = None,
    step: float = 0.0,
    integer: bool = False,
    choices: Sequence[str] | None = None,
) -> Any:
    """A ParameterDescriptor with a description, optional range and read-only flag."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    text = description
    if choices:
        text += f" (one of: {', '.join(choices)})"
    d = ParameterDescriptor(description=text, read_only=read_only)
    if lo is not None and hi is not None:
        if integer:
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=int(step))]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=float(step))]
    return d


def wants_help(argv: Sequence[str]) -> bool:
    """True if -h/--help is given before any --ros-args."""
    for a in argv:
        if a == "--ros-args":
            return False
        if a in ("-h", "--help"):
            return True
    return False


def stamp_to_s(stamp: Any) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def s_to_stamp(t_s: float, msg_stamp: Any) -> None:
    """Write t_s [s] (>= 0) into a builtin_interfaces/Time."""
    t_s = max(0.0, t_s)
    sec = math.floor(t_s)
    nsec = round((t_s - sec) * 1e9)
    if nsec >= 1_000_000_000:
        sec += 1
        nsec -= 1_000_000_000
    msg_stamp.sec = int(sec)
    msg_stamp.nanosec = int(nsec)


def run_node(prog: str, argv: Sequence[str] | None, usage: str, make_node: Callable[[], Any]) -> int:
    """Common main(): --help, rclpy init, spin until SIGINT/SIGTERM or the node asks to stop, one-line errors.

    ``make_node()`` builds the node (after rclpy.init); if the node has ``done()`` the loop ends when
    it returns True. Bad input (UserError, a parameter override rejected by validation) prints one
    line to stderr and returns 2.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    if wants_help(args):
        print(usage)
        return 0
    import rclpy
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init(args=[prog, *args])
    node = None
    code = 0
    try:
        node = make_node()
        import os

        # rclpy's EventsExecutor (C++ event queue, callbacks in arrival order) runs the lockstep loop
        # about 1.6 times faster than the SingleThreadedExecutor here; ALQ_EXECUTOR=single selects the latter
        if os.environ.get("ALQ_EXECUTOR", "events") == "single":
            executor = SingleThreadedExecutor()
        else:
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor()
        executor.add_node(node)
        done = getattr(node, "done", None)
        while rclpy.ok() and not (done is not None and done()):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except UserError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        code = 2
    except (InvalidParameterValueException, InvalidParameterTypeException) as err:
        print(f"{prog}: error: {' '.join(str(err).split())}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            try:
                node.destroy_node()
            except Exception:  # shutting down anyway
                pass
        if rclpy.ok():
            rclpy.try_shutdown()
    return code


class PeriodStats:
    """Wall-clock tick periods and latencies for the diagnostics and the benchmark (a ring of samples)."""

    def __init__(self, capacity: int = 5000) -> None:
        self.capacity = capacity
        self.values: list[float] = []
        self._i = 0
        self.count = 0

    def add(self, v: float) -> None:
        self.count += 1
        if len(self.values) < self.capacity:
            self.values.append(v)
        else:
            self.values[self._i] = v
            self._i = (self._i + 1) % self.capacity

    def percentiles(self, *qs: float) -> list[float]:
        if not self.values:
            return [math.nan for _ in qs]
        import numpy as np

        return [float(x) for x in np.percentile(np.asarray(self.values), qs)]

    def max(self) -> float:
        return max(self.values) if self.values else math.nan


def monotonic() -> float:
    return time.monotonic()
