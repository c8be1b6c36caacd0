"""Reading rosbag2 bags (sqlite3 and mcap) into time series, with one-line errors for bad bags.

Reading goes through :class:`rosbags.highlevel.AnyReader`, so the message types come from the bag
itself. Each requested topic becomes a :class:`TopicSeries`: log (receive) times, header stamps
where the type has a header, and the scalar the identification needs from each message:

    std_msgs/msg/Float64                 data                      (thrust_cmd, altitude_setpoint)
    sensor_msgs/msg/FluidPressure        fluid_pressure [Pa]
    sensor_msgs/msg/NavSatFix            altitude [m] (NaN when the receiver reports no fix)
    geometry_msgs/msg/PoseStamped        pose.position.z [m]
    geometry_msgs/msg/PoseWithCovarianceStamped, nav_msgs/msg/Odometry: pose.pose.position.z [m]

Every problem a user can cause (no such path, not a bag, empty, truncated or corrupt storage, a
missing topic, a topic of another type) raises :class:`~altitude_lqg.core.errors.UserError` with one line.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from altitude_lqg.core.errors import UserError

LOST_KEY = "altitude_lqg.lost_messages"  # custom_data in metadata.yaml (the recorder): JSON {topic: messages lost}

NS_PER_S = 1_000_000_000


def stamp_ns(stamp: object) -> int:
    """A builtin_interfaces/msg/Time as integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)  # type: ignore[attr-defined]


def _navsat_altitude(msg: object) -> float:
    # NavSatStatus.STATUS_NO_FIX = -1: the altitude of such a fix means nothing
    if msg.status.status < 0:  # type: ignore[attr-defined]
        return math.nan
    return float(msg.altitude)  # type: ignore[attr-defined]


# message type -> (value extractor, has a header stamp)
EXTRACTORS: dict[str, tuple[Callable[[object], float], bool]] = {
    "std_msgs/msg/Float64": (lambda m: float(m.data), False),  # type: ignore[attr-defined]
    "geometry_msgs/msg/Vector3Stamped": (lambda m: float(m.vector.z), True),  # type: ignore[attr-defined]
    "sensor_msgs/msg/FluidPressure": (lambda m: float(m.fluid_pressure), True),  # type: ignore[attr-defined]
    "sensor_msgs/msg/NavSatFix": (_navsat_altitude, True),
    "geometry_msgs/msg/PoseStamped": (lambda m: float(m.pose.position.z), True),  # type: ignore[attr-defined]
    "geometry_msgs/msg/PoseWithCovarianceStamped": (
        lambda m: float(m.pose.pose.position.z),  # type: ignore[attr-defined]
        True,
    ),
    "nav_msgs/msg/Odometry": (lambda m: float(m.pose.pose.position.z), True),  # type: ignore[attr-defined]
}


@dataclass
class TopicSeries:
    """One topic of a bag: n messages in log-time order.

    Times are seconds from ``origin_ns`` (the bag's start time, ns on the recorder's clock), taken in
    integer nanoseconds first so that wall-clock epochs (1.7e9 s) keep their microseconds.
    log_time_s (n,): time the recorder received each message [s];
    stamp_s (n,) or None: header stamps [s] on the same origin (None for types without a header);
    values (n,): the extracted scalar (units per :data:`EXTRACTORS`), NaN where a message has none.
    """

    topic: str
    msgtype: str
    origin_ns: int
    log_time_s: np.ndarray
    stamp_s: np.ndarray | None
    values: np.ndarray

    def __len__(self) -> int:
        return int(self.values.shape[0])


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _open(path: Path) -> AnyReader:
    if not path.exists():
        raise UserError(f"bag not found: {path}")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated types for unreadable storage
        raise UserError(f"cannot open bag {path} (not a rosbag2 bag, or corrupt): {_first_line(exc)}") from None
    return reader


def bag_topics(path: str | Path) -> dict[str, str]:
    """Topic name -> message type of every connection in the bag."""
    path = Path(path)
    reader = _open(path)
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def _describe(topics: dict[str, str]) -> str:
    return ", ".join(f"{t} [{m}]" for t, m in sorted(topics.items())) or "none"


def resolve_topic(name: str, topics: dict[str, str], path: Path) -> str:
    """The bag topic meant by ``name``: exact, then with/without the leading '/', then a unique
    namespaced match ('/uav1/thrust_cmd' for 'thrust_cmd'); else a UserError listing the topics."""
    if name in topics:
        return name
    bare = name.lstrip("/")
    for candidate in (bare, "/" + bare):
        if candidate in topics:
            return candidate
    if not name.startswith("/"):
        matches = [t for t in topics if t.endswith("/" + bare)]
        if len(matches) == 1:
            return matches[0]
        if len(matches) > 1:
            raise UserError(f"bag {path}: topic '{name}' is ambiguous ({', '.join(sorted(matches))}); give it in full")
    raise UserError(f"bag {path} has no topic '{name}' (topics: {_describe(topics)})")


def read_topics(
    path: str | Path,
    names: list[str],
    expected: dict[str, tuple[str, ...]] | list[tuple[str, ...]] | None = None,
) -> dict | list[TopicSeries]:
    """Read the topics ``names`` (resolved with :func:`resolve_topic`) of the bag at ``path``.

    ``expected`` optionally gives the message types accepted for each requested name: a dict
    {name: types} (returns {requested name: TopicSeries}) or a list aligned with ``names`` (returns a
    list of TopicSeries in that order; a name requested twice is checked against each list entry).
    Raises UserError for every bad-bag case.
    """
    path = Path(path)
    reader = _open(path)
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        if not topics or all(c.msgcount == 0 for c in reader.connections):
            raise UserError(f"bag {path} is empty (no messages)")
        resolved = {name: resolve_topic(name, topics, path) for name in names}
        if isinstance(expected, list):
            checks = [(resolved[name], types) for name, types in zip(names, expected, strict=True)]
        else:
            checks = [(topic, (expected or {}).get(name)) for name, topic in resolved.items()]
        for topic, types in checks:
            msgtype = topics[topic]
            allowed = types or tuple(EXTRACTORS)
            if msgtype not in allowed or msgtype not in EXTRACTORS:
                raise UserError(
                    f"bag {path}: topic {topic} has type {msgtype}, expected {' or '.join(a for a in allowed)}"
                )
        wanted = set(resolved.values())
        conns = [c for c in reader.connections if c.topic in wanted]
        origin = int(reader.start_time)
        raw_data: dict[str, tuple[list[int], list[bytes]]] = {t: ([], []) for t in wanted}
        decoded: dict[str, tuple[list[int], np.ndarray, np.ndarray]] = {}
        try:
            for conn, log_ns, raw in reader.messages(connections=conns):
                logs, raws = raw_data[conn.topic]
                logs.append(log_ns)
                raws.append(raw)
            for topic, (logs, raws) in raw_data.items():
                stamps, values = _decode(reader, topics[topic], raws, origin)
                decoded[topic] = (logs, stamps, values)
        except UserError:
            raise
        except Exception as exc:  # truncated file, corrupt chunk or record, undecodable message
            raise UserError(f"bag {path} is truncated or corrupt: {_first_line(exc)}") from None
    finally:
        reader.close()
    out = {}
    for name, topic in resolved.items():
        logs, stamps, values = decoded[topic]
        if not logs:
            raise UserError(f"bag {path}: topic {topic} has no messages")
        log_ns = np.asarray(logs, dtype=np.int64)
        order = np.argsort(log_ns, kind="stable")
        log_s = (log_ns[order] - origin) / NS_PER_S
        has_header = EXTRACTORS[topics[topic]][1]
        stamp = stamps[order] / NS_PER_S if has_header else None
        out[name] = TopicSeries(topic, topics[topic], origin, log_s, stamp, values[order])
    return [out[name] for name in names] if isinstance(expected, list) else out


_CDR_LE = b"\x00\x01\x00\x00"


def _decode(reader: AnyReader, msgtype: str, raws: list[bytes], origin: int) -> tuple[np.ndarray, np.ndarray]:
    """Header stamps [ns from origin] (zeros without a header) and values of serialized messages."""
    n = len(raws)
    if msgtype == "std_msgs/msg/Float64" and n and all(len(r) == 12 and r[:4] == _CDR_LE for r in raws):
        # thrust_cmd comes at 1 kHz: decode the fixed little-endian CDR layout (4-byte encapsulation
        # header, then the float64) in one numpy call instead of 60 000 deserialize() calls
        records = np.frombuffer(b"".join(raws), dtype=np.dtype([("head", "<u4"), ("data", "<f8")]))
        return np.zeros(n, dtype=np.int64), records["data"].astype(float)
    extract, has_header = EXTRACTORS[msgtype]
    stamps = np.zeros(n, dtype=np.int64)
    values = np.empty(n)
    for i, raw in enumerate(raws):
        msg = reader.deserialize(raw, msgtype)
        if has_header:
            stamps[i] = stamp_ns(msg.header.stamp) - origin  # type: ignore[attr-defined]
        values[i] = extract(msg)
    return stamps, values
