"""Helpers shared by the controller and simulator nodes: QoS, parameter descriptors, the main() wrapper.

rclpy is imported inside the functions, so that the entry modules (``controller_node``,
``simulator_node``) answer ``--help`` before rclpy is imported.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.parameters import Param

# Reliable, keep-last: the lockstep handshake must not lose a command or a clock tick, and a
# sensor sample lost on loopback would make a lockstep run non-deterministic.
QOS_DEPTH = 50


# The variance given to an entry of a covariance that is not estimated (x, y, the orientation, the horizontal
# and angular rates of an altitude-only estimate), as robot_localization's users expect: large (1e6 m^2, a
# 1 km std), not 0, which would claim perfect knowledge. [m^2, rad^2, (m/s)^2 or (rad/s)^2 by entry]
UNKNOWN_VARIANCE = 1e6


def diagonal_covariance(z_var: float = UNKNOWN_VARIANCE) -> list[float]:
    """A row-major 6x6 covariance (x, y, z, rotation about x, y, z) that knows only the z entry (index 14):
    ``z_var`` there (inf, NaN or more than :data:`UNKNOWN_VARIANCE`: that), UNKNOWN_VARIANCE on the rest of
    the diagonal."""
    out = [0.0] * 36
    for i in range(6):
        out[7 * i] = UNKNOWN_VARIANCE
    z_var = float(z_var)
    out[14] = z_var if math.isfinite(z_var) and z_var <= UNKNOWN_VARIANCE else UNKNOWN_VARIANCE
    return out


def shutdown_safe(callback: Callable[..., Any]) -> Callable[..., Any]:
    """The callback, ending quietly when SIGINT shuts the context down mid-call (publish then raises),
    or lands in it (rclpy chains to Python's handler: KeyboardInterrupt; the spin loop then ends)."""

    @functools.wraps(callback)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return callback(*args, **kwargs)
        except KeyboardInterrupt:
            return None
        except Exception:
            import rclpy

            if not rclpy.ok():
                return None
            raise

    return wrapper


def stream_qos(lockstep: bool) -> Any:
    """QoS of the 1 kHz publishers (thrust_cmd, thrust_setpoint, ground_truth).

    Reliable, so that reliable and best-effort subscribers both match (a best-effort subscriber gets
    best-effort delivery from it). In real time not deeper than the default: over a lossy link a deep
    reliable history delays every message to a reliable subscriber (docs/reliability.md, finding 12,
    figures from the two-host flight of test/test_two_hosts.py and benchmarks/bench_two_hosts.py).
    In lockstep nothing waits on the wire, and a deep history keeps a recorder that falls behind on a
    loaded machine from losing messages.
    """
    return reliable_qos(1000 if lockstep else QOS_DEPTH)


# Real-time subscriptions of sensor and command streams: what ROS 2 uses for sensor data (the
# qos_profile_sensor_data depth). A lost sample is a gap, not a stall of reliable in-order delivery
# (how long a stall lasts: the round trips test_two_hosts.py's 20 % loss ping/pong prints, and
# benchmarks/bench_two_hosts.py; docs/reliability.md, findings 9 and 12).
STREAM_DEPTH = 5


def stream_subscription_qos(lockstep: bool) -> Any:
    """QoS of the sensor, thrust and ground-truth subscriptions: best effort, short, in real time;
    reliable in lockstep, where a lost sample or command would stall or change the run."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    if lockstep:
        return reliable_qos()
    return QoSProfile(depth=STREAM_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)


def qos_overrides() -> Any:
    """rclpy's standard QoS overriding: read-only parameters ``qos_overrides.<topic>.subscription.*`` and
    ``qos_overrides.<topic>.publisher.*`` (reliability, depth, history, durability), for every endpoint."""
    from rclpy.qos_overriding_options import QoSOverridingOptions

    return QoSOverridingOptions.with_default_policies()


def endpoint_qos(profile: Any) -> Any:
    """A copy of ``profile`` for one endpoint: rclpy's QoS overriding writes a topic's overrides into the
    profile it is given, so a profile shared by several endpoints carried one topic's override to the others."""
    import copy

    return copy.copy(profile)


def reliable_qos(depth: int = QOS_DEPTH) -> Any:
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


def clock_qos() -> Any:
    """/clock as rclpy's TimeSource subscribes it (reliable would also match its best-effort reader)."""
    return reliable_qos(10)


def descriptor(p: Param) -> Any:
    """The ParameterDescriptor of spec entry ``p``: description (with unit and choices), range, read-only."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    text = p.text() + (f" (one of: {', '.join(p.choices)})" if p.choices else "")
    d = ParameterDescriptor(description=text, read_only=p.read_only)
    if p.lo is not None and p.hi is not None:
        if p.integer:
            d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(p.lo), to_value=float(p.hi), step=0.0)]
    return d


def declare_spec(node: Any, params: tuple[Param, ...]) -> None:
    """Declare every parameter of the spec on ``node`` (its on-set callback is registered before)."""
    node.declare_parameters("", [(p.name, p.default, descriptor(p)) for p in params])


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

    ``make_node()`` imports and builds the node (after rclpy.init); if the node has ``done()`` the
    loop ends when it returns True. Bad input (UserError, a parameter override rejected by
    validation) prints one line to stderr and returns 2. SIGINT and SIGTERM end it with status 0.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    if wants_help(args):
        print(usage)
        return 0
    # SIGINT/SIGTERM only set a flag (checked after each start-up step, and by the spin loop): never a
    # KeyboardInterrupt in the middle of an import, a callback or rclpy, which left tracebacks on stderr or
    # was swallowed by a library and lost. Once rclpy runs, its own handler shuts the context down and
    # chains to this one.
    import signal

    stop = []

    def on_signal(signum: int, frame: Any) -> None:
        stop.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    import rclpy
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    if stop:
        return 0
    node = None
    executor = None
    code = 0
    try:
        rclpy.init(args=[prog, *args])
        if not stop:
            node = make_node()
        import os

        # rclpy's EventsExecutor (C++ event queue, callbacks in arrival order) runs the lockstep loop
        # about 1.6 times faster than the SingleThreadedExecutor here; ALQ_EXECUTOR=single selects the latter
        if os.environ.get("ALQ_EXECUTOR", "events") == "single":
            executor = SingleThreadedExecutor()
        else:
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor()
        if stop or not rclpy.ok():  # SIGINT came during the start-up
            return code
        executor.add_node(node)
        done = getattr(node, "done", None)
        while rclpy.ok() and not stop and not (done is not None and done()):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except UserError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        code = 2
    except (InvalidParameterValueException, InvalidParameterTypeException) as err:
        print(f"{prog}: error: {' '.join(str(err).split())}", file=sys.stderr)
        code = 2
    except Exception:
        if rclpy.ok():
            raise
        # SIGINT/SIGTERM shut the context down while the node was being built (a publish then fails)
    finally:
        if executor is not None:
            # the EventsExecutor aborts the process ("Destroying callback manager with callbacks
            # remaining") if it is destroyed while the node's entities still have callbacks with it
            try:
                if node is not None:
                    executor.remove_node(node)
                executor.shutdown()
            except Exception:  # shutting down anyway
                pass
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


class TickTiming:
    """Wall-clock timing of a node's ticks: periods, late/missed ticks, compute time, message latency.

    The controller reports it in its diagnostics (``tick.*``, ``latency.*``); the benchmarks read it.
    """

    def __init__(self, rate_hz: float) -> None:
        self.nominal_s = 1.0 / rate_hz
        self.periods = PeriodStats()
        self.compute = PeriodStats()
        self.latency = PeriodStats()
        self.stamp_age = PeriodStats()
        # per source: header stamp -> publication of the command that used the sample (across hosts:
        # transport + waiting for the tick; needs synchronised clocks, and includes a simulated latency)
        self.stamp_to_thrust: dict[str, PeriodStats] = {}
        self.pending_arrivals: list[tuple[float, str, float]] = []  # (monotonic arrival, source, stamp [s])
        self.last_wall: float | None = None
        self.late = 0
        self.missed = 0
        self.ticks = 0
        self._rate_window: tuple[float, int] | None = None
        self.achieved_rate_hz = math.nan

    def tick_started(self, wall: float) -> None:
        if self.last_wall is not None:
            period = wall - self.last_wall
            self.periods.add(period)
            if period > 1.5 * self.nominal_s:
                self.late += 1
            if period >= 2.0 * self.nominal_s:
                self.missed += int(period / self.nominal_s) - 1
        self.last_wall = wall
        self.ticks += 1

    def sample_arrived(self, source: str, stamp_s: float) -> None:
        self.pending_arrivals.append((time.monotonic(), source, stamp_s))
        if stamp_s > 0:
            self.stamp_age.add(time.time() - stamp_s)

    def command_published(self) -> None:
        """Message arrivals (callbacks) since the last tick -> the command that used them, just published."""
        wall, epoch = time.monotonic(), time.time()
        for arrival, source, stamp in self.pending_arrivals:
            self.latency.add(wall - arrival)
            if stamp > 0:
                self.stamp_to_thrust.setdefault(source, PeriodStats()).add(epoch - stamp)
        self.pending_arrivals.clear()

    def values(self, wall: float) -> dict[str, str]:
        if self._rate_window is None:
            self._rate_window = (wall, self.ticks)
        w0, n0 = self._rate_window
        if wall - w0 > 0.2:
            self.achieved_rate_hz = (self.ticks - n0) / (wall - w0)
            self._rate_window = (wall, self.ticks)
        p50, p99 = self.periods.percentiles(50, 99)
        c50, c99 = self.compute.percentiles(50, 99)
        l50, l99 = self.latency.percentiles(50, 99)
        a50, a99 = self.stamp_age.percentiles(50, 99)
        out = {
            "tick.count": str(self.ticks),
            "tick.rate_hz": f"{self.achieved_rate_hz:.1f}",
            "tick.period_p50_ms": f"{p50 * 1e3:.3f}",
            "tick.period_p99_ms": f"{p99 * 1e3:.3f}",
            "tick.period_max_ms": f"{self.periods.max() * 1e3:.3f}",
            "tick.late_1.5T": str(self.late),
            "tick.missed_deadlines": str(self.missed),
            "tick.compute_p50_us": f"{c50 * 1e6:.1f}",
            "tick.compute_p99_us": f"{c99 * 1e6:.1f}",
            "latency.sensor_to_thrust_p50_ms": f"{l50 * 1e3:.3f}",
            "latency.sensor_to_thrust_p99_ms": f"{l99 * 1e3:.3f}",
            "latency.samples": str(self.latency.count),
            "latency.stamp_age_at_arrival_p50_ms": f"{a50 * 1e3:.3f}",
            "latency.stamp_age_at_arrival_p99_ms": f"{a99 * 1e3:.3f}",
        }
        for source, stats in sorted(self.stamp_to_thrust.items()):
            s50, s99 = stats.percentiles(50, 99)
            out[f"latency.{source}.stamp_to_thrust_p50_ms"] = f"{s50 * 1e3:.3f}"
            out[f"latency.{source}.stamp_to_thrust_p99_ms"] = f"{s99 * 1e3:.3f}"
        return out
