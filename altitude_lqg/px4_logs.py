"""PX4 flights for identification: ULog files (pyulog) and ROS 2 bags of the uXRCE-DDS bridge.

What is read (PX4 names; a bag's ``px4_msgs`` types come from the definitions stored in the bag, so
no px4_msgs install is needed):

    thrust    vehicle_thrust_setpoint.xyz[2]              NED body frame: negative is up, so u = -xyz[2]
              else vehicle_attitude_setpoint.thrust_body[2] (older logs: .thrust, positive)
    tilt      vehicle_attitude.q (w, x, y, z; FRD body to NED): cos(roll) cos(pitch) = 1 - 2 (x^2 + y^2)
    altitude  ``local_position``: -vehicle_local_position.z (down), resets undone with
              z_reset_counter / delta_z, samples with z_valid false rejected (the default: what
              PX4's own controller flew on);
              ``air_data``: vehicle_air_data.baro_alt_meter;
              ``sensor_baro``: sensor_baro.pressure through the package's pressure conversion.

Times are PX4 timestamps (microseconds since boot; ``timestamp_sample`` where the message has one),
not log times. PX4's normalised thrust u passes the thrust curve ``THR_MDL_FAC`` f (thrust
proportional to (1 - f) u + f u^2); the command the plant model sees is that normalised force times
the tilt factor (its vertical part). f comes from ``--thrust-model-factor``, else the ULog parameter,
else 0 (a bag has no parameters), and the result says which was used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from altitude_lqg.bags import bag_topics
from altitude_lqg.errors import UserError
from altitude_lqg.identification import FlightData
from altitude_lqg.sensors import altitude_series

PX4_SOURCES = ("local_position", "air_data", "sensor_baro")
THRUST_MODEL_PARAM = "THR_MDL_FAC"
ULOG_MAGIC = b"ULog\x01\x12\x35"
US_PER_S = 1e6

# ULog topic / px4_msgs type of each signal
THRUST_SETPOINT = ("vehicle_thrust_setpoint", "px4_msgs/msg/VehicleThrustSetpoint")
ATTITUDE_SETPOINT = ("vehicle_attitude_setpoint", "px4_msgs/msg/VehicleAttitudeSetpoint")
ATTITUDE = ("vehicle_attitude", "px4_msgs/msg/VehicleAttitude")
ALTITUDE = {
    "local_position": ("vehicle_local_position", "px4_msgs/msg/VehicleLocalPosition"),
    "air_data": ("vehicle_air_data", "px4_msgs/msg/VehicleAirData"),
    "sensor_baro": ("sensor_baro", "px4_msgs/msg/SensorBaro"),
}


def thrust_curve(u: np.ndarray, factor: float) -> np.ndarray:
    """PX4's thrust model: normalised force (1 - f) u + f u^2 of the normalised setpoint u."""
    return (1.0 - factor) * u + factor * u * u


def inverse_thrust_curve(force: np.ndarray, factor: float) -> np.ndarray:
    """The setpoint u whose :func:`thrust_curve` is ``force`` (both in [0, 1])."""
    force = np.asarray(force, dtype=float)
    if factor == 0:
        return force
    return (-(1.0 - factor) + np.sqrt((1.0 - factor) ** 2 + 4.0 * factor * force)) / (2.0 * factor)


def vertical_factor(q: np.ndarray) -> np.ndarray:
    """cos(roll) cos(pitch) of quaternions (n, 4) in PX4's (w, x, y, z) order (normalised first)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)


def undo_resets(z: np.ndarray, counter: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """A reset-free position: at each change of ``counter`` the estimate jumped by ``delta``."""
    counter = np.asarray(counter)
    jumped = np.concatenate([[False], counter[1:] != counter[:-1]])
    return np.asarray(z, dtype=float) - np.cumsum(np.where(jumped, delta, 0.0))


@dataclass
class Px4Signals:
    """Raw PX4 signals of one flight, times in PX4 microseconds since boot."""

    path: str
    format: str  # "ulog" or "bag"
    thrust_topic: str
    t_thrust_us: np.ndarray
    thrust: np.ndarray  # normalised setpoint u (up positive), NaN = motors stopped
    altitude_topic: str
    source: str
    t_alt_us: np.ndarray
    altitude_raw: np.ndarray  # up positive [m], or pressure [Pa] for sensor_baro; NaN where invalid
    attitude_topic: str | None = None
    t_att_us: np.ndarray | None = None
    q: np.ndarray | None = None  # (n, 4)
    thrust_model_param: float | None = None  # THR_MDL_FAC from the log's parameters
    warnings: list[str] = field(default_factory=list)


def is_ulog(path: str | Path) -> bool:
    p = Path(path)
    if not p.is_file():
        return False
    with p.open("rb") as f:
        return f.read(len(ULOG_MAGIC)) == ULOG_MAGIC


def is_px4_bag(path: str | Path) -> bool:
    """A rosbag2 bag with px4_msgs types (bad bags are left to the ordinary reader's errors)."""
    p = Path(path)
    if not p.is_dir():
        return False
    try:
        return any(t.startswith("px4_msgs/") for t in bag_topics(p).values())
    except UserError:
        return False


def _check_source(source: str | None) -> str:
    source = source or "local_position"
    if source not in PX4_SOURCES:
        raise UserError(f"altitude source '{source}' is not one of a PX4 log's: {', '.join(PX4_SOURCES)}")
    return source


def _stamp_us(fields: dict) -> np.ndarray:
    """timestamp_sample where the message has one (and it is set), else timestamp."""
    sample = fields.get("timestamp_sample")
    if sample is not None and np.all(np.asarray(sample) > 0):
        return np.asarray(sample, dtype=np.int64)
    return np.asarray(fields["timestamp"], dtype=np.int64)


def _altitude_values(source: str, f: dict) -> np.ndarray:
    """Up-positive altitude [m] (or pressure [Pa]) from the fields of the altitude topic; NaN if invalid."""
    if source == "local_position":
        z = undo_resets(f["z"], f["z_reset_counter"], f["delta_z"])
        alt = -z
        valid = np.asarray(f["z_valid"]).astype(bool)
        return np.where(valid, alt, np.nan)
    if source == "air_data":
        return np.asarray(f["baro_alt_meter"], dtype=float)
    return np.asarray(f["pressure"], dtype=float)


def _thrust_from_attitude_setpoint(f: dict, where: str) -> np.ndarray:
    if "thrust_body" in f:
        return -np.asarray(f["thrust_body"], dtype=float)[:, 2]
    if "thrust" in f:  # older PX4: a positive scalar throttle demand
        return np.asarray(f["thrust"], dtype=float)
    raise UserError(f"{where}: vehicle_attitude_setpoint has neither thrust_body nor thrust")


# ----------------------------------------------------------------------------------------------
# ULog


def _ulog_fields(data: object) -> dict:
    """pyulog's flat field dict ('xyz[2]') as arrays ('xyz' -> (n, 3))."""
    flat: dict[str, np.ndarray] = data.data  # type: ignore[attr-defined]
    out: dict[str, np.ndarray] = {}
    arrays: dict[str, dict[int, np.ndarray]] = {}
    for key, value in flat.items():
        if key.endswith("]") and "[" in key:
            name, idx = key[:-1].split("[", 1)
            arrays.setdefault(name, {})[int(idx)] = value
        else:
            out[key] = value
    for name, parts in arrays.items():
        out[name] = np.stack([parts[i] for i in sorted(parts)], axis=1)
    return out


def read_ulog(
    path: str | Path,
    source: str | None = None,
    thrust_topic: str | None = None,
    altitude_topic: str | None = None,
    attitude_topic: str | None = None,
) -> Px4Signals:
    """The signals of a ULog file (topic names as PX4 logs them, e.g. vehicle_local_position)."""
    from pyulog import ULog

    source = _check_source(source)
    p = Path(path)
    try:
        ulog = ULog(str(p))
    except Exception as exc:  # pyulog raises several unrelated types for damaged files
        text = str(exc).strip().splitlines()
        raise UserError(f"cannot read ULog {p}: {type(exc).__name__}{': ' + text[0] if text else ''}") from None
    sets = {}
    for d in ulog.data_list:
        if d.multi_id == 0 or d.name not in sets:
            sets[d.name] = d
    where = f"ULog {p}"
    topics = ", ".join(sorted(sets)) or "none"

    def need(name: str) -> dict:
        if name not in sets:
            raise UserError(f"{where} has no topic '{name}' (topics: {topics})")
        return _ulog_fields(sets[name])

    warnings: list[str] = []
    if thrust_topic:
        thrust_name = thrust_topic
    else:
        thrust_name = THRUST_SETPOINT[0] if THRUST_SETPOINT[0] in sets else ATTITUDE_SETPOINT[0]
    ft = need(thrust_name)
    if "xyz" in ft:
        u = -np.asarray(ft["xyz"], dtype=float)[:, 2]
    else:
        u = _thrust_from_attitude_setpoint(ft, where)
    alt_name = altitude_topic or ALTITUDE[source][0]
    fa = need(alt_name)
    needed = {"local_position": "z", "air_data": "baro_alt_meter", "sensor_baro": "pressure"}[source]
    if needed not in fa:
        raise UserError(f"{where}: topic {alt_name} has no field '{needed}' for the {source} altitude")
    att_name = attitude_topic or ATTITUDE[0]
    t_att = q = None
    if att_name in sets:
        fq = _ulog_fields(sets[att_name])
        t_att, q = np.asarray(fq["timestamp"], dtype=np.int64), np.asarray(fq["q"], dtype=float)
    else:
        att_name = None
        warnings.append(f"no {ATTITUDE[0]} in the log: thrust taken as vertical (no tilt correction)")
    param = ulog.initial_parameters.get(THRUST_MODEL_PARAM)
    return Px4Signals(
        path=str(p),
        format="ulog",
        thrust_topic=thrust_name,
        t_thrust_us=np.asarray(ft["timestamp"], dtype=np.int64),
        thrust=u,
        altitude_topic=alt_name,
        source=source,
        t_alt_us=_stamp_us(fa),
        altitude_raw=_altitude_values(source, fa),
        attitude_topic=att_name,
        t_att_us=t_att,
        q=q,
        thrust_model_param=None if param is None else float(param),
        warnings=warnings,
    )


# ----------------------------------------------------------------------------------------------
# ROS 2 bags of the uXRCE-DDS bridge


def _fields_of(msgs: list[object], names: tuple[str, ...]) -> dict:
    out: dict[str, np.ndarray] = {}
    for name in names:
        if msgs and hasattr(msgs[0], name):
            out[name] = np.array([getattr(m, name) for m in msgs])
    return out


def read_px4_bag(
    path: str | Path,
    source: str | None = None,
    thrust_topic: str | None = None,
    altitude_topic: str | None = None,
    attitude_topic: str | None = None,
) -> Px4Signals:
    """The signals of a bag recorded from the bridge (/fmu/out/..., any version suffix).

    Topics are found by their px4_msgs type; a topic option names one explicitly."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from altitude_lqg.bags import resolve_topic

    source = _check_source(source)
    p = Path(path)
    where = f"bag {p}"
    try:
        reader = AnyReader([p], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except Exception as exc:
        raise UserError(f"cannot open bag {p} (not a rosbag2 bag, or corrupt): {type(exc).__name__}") from None
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        listing = ", ".join(f"{t} [{m}]" for t, m in sorted(topics.items()))

        def by_type(msgtype: str) -> str | None:
            found = sorted(t for t, m in topics.items() if m == msgtype)
            if len(found) > 1:
                raise UserError(f"{where}: several {msgtype} topics ({', '.join(found)}); name one with a topic option")
            return found[0] if found else None

        def pick(option: str | None, *types: str, what: str) -> str:
            if option:
                return resolve_topic(option, topics, p)
            for t in types:
                found = by_type(t)
                if found:
                    return found
            raise UserError(f"{where} has no {what} topic ({' or '.join(types)}; topics: {listing})")

        thrust_t = pick(thrust_topic, THRUST_SETPOINT[1], ATTITUDE_SETPOINT[1], what="thrust")
        alt_t = pick(altitude_topic, ALTITUDE[source][1], what=f"{source} altitude")
        att_t = resolve_topic(attitude_topic, topics, p) if attitude_topic else by_type(ATTITUDE[1])
        wanted = {thrust_t, alt_t} | ({att_t} if att_t else set())
        msgs: dict[str, list[object]] = {t: [] for t in wanted}
        try:
            conns = [c for c in reader.connections if c.topic in wanted]
            for conn, _, raw in reader.messages(connections=conns):
                msgs[conn.topic].append(reader.deserialize(raw, conn.msgtype))
        except Exception as exc:
            raise UserError(f"{where} is truncated or corrupt: {type(exc).__name__}: {exc}") from None
    finally:
        reader.close()
    for t in wanted:
        if not msgs[t]:
            raise UserError(f"{where}: topic {t} has no messages")
    ft = _fields_of(msgs[thrust_t], ("timestamp", "xyz", "thrust_body", "thrust"))
    if "timestamp" not in ft:
        raise UserError(f"{where}: topic {thrust_t} [{topics[thrust_t]}] is not a PX4 thrust setpoint")
    u = -ft["xyz"].astype(float)[:, 2] if "xyz" in ft else _thrust_from_attitude_setpoint(ft, where)
    names = ("z", "z_valid", "z_reset_counter", "delta_z", "baro_alt_meter", "pressure")
    fa = _fields_of(msgs[alt_t], ("timestamp", "timestamp_sample", *names))
    needed = {"local_position": "z", "air_data": "baro_alt_meter", "sensor_baro": "pressure"}[source]
    if needed not in fa or "timestamp" not in fa:
        raise UserError(f"{where}: topic {alt_t} [{topics[alt_t]}] has no field '{needed}' for the {source} altitude")
    warnings: list[str] = []
    t_att = q = None
    if att_t:
        fq = _fields_of(msgs[att_t], ("timestamp", "q"))
        t_att, q = fq["timestamp"].astype(np.int64), fq["q"].astype(float)
    else:
        warnings.append(f"no {ATTITUDE[1]} topic in the bag: thrust taken as vertical (no tilt correction)")
    return Px4Signals(
        path=str(p),
        format="bag",
        thrust_topic=thrust_t,
        t_thrust_us=ft["timestamp"].astype(np.int64),
        thrust=u,
        altitude_topic=alt_t,
        source=source,
        t_alt_us=_stamp_us(fa),
        altitude_raw=_altitude_values(source, fa),
        attitude_topic=att_t,
        t_att_us=t_att,
        q=q,
        warnings=warnings,
    )


# ----------------------------------------------------------------------------------------------


def flight_data(sig: Px4Signals, thrust_model_factor: float | None = None) -> FlightData:
    """The signals as the identification's FlightData: u = vertical normalised force command,
    altitude relative to its first valid sample, seconds from the first thrust setpoint."""
    where = f"{'ULog' if sig.format == 'ulog' else 'bag'} {sig.path}"
    if thrust_model_factor is not None:
        factor, factor_from = float(thrust_model_factor), "--thrust-model-factor"
    elif sig.thrust_model_param is not None:
        factor, factor_from = sig.thrust_model_param, f"the log's parameter {THRUST_MODEL_PARAM}"
    else:
        factor, factor_from = 0.0, f"default (no {THRUST_MODEL_PARAM} in the {sig.format}; a linear thrust curve)"
    if not (math.isfinite(factor) and 0.0 <= factor <= 1.0):
        raise UserError(f"{where}: thrust model factor must be in [0, 1], got {factor:g} ({factor_from})")
    order = np.argsort(sig.t_thrust_us, kind="stable")
    t_us, u = sig.t_thrust_us[order], sig.thrust[order]
    u = np.where(np.isnan(u), 0.0, u)  # NaN: motors stopped
    bad = ~(np.isfinite(u) & (u >= -1e-6) & (u <= 1.0 + 1e-6))
    if bad.any():
        i = int(np.argmax(bad))
        raise UserError(
            f"{where}: {int(bad.sum())} thrust setpoints on {sig.thrust_topic} outside [0, 1] upwards (first "
            f"{float(u[i]):.6g} at {(t_us[i] - t_us[0]) / US_PER_S:.3f} s); expected PX4's NED body frame (negative up)"
        )
    force = thrust_curve(np.clip(u, 0.0, 1.0), factor)
    warnings = list(sig.warnings)
    if sig.q is not None and sig.t_att_us is not None and sig.q.shape[0]:
        ok = np.all(np.isfinite(sig.q), axis=1) & (np.linalg.norm(sig.q, axis=1) > 0.5)
        if ok.any():
            ta, qa = sig.t_att_us[ok], sig.q[ok]
            k = np.argsort(ta, kind="stable")
            force = force * np.interp(t_us, ta[k], vertical_factor(qa[k]))
    alt_source = "pressure" if sig.source == "sensor_baro" else "slam"  # pose-like: finite, origin = first
    try:
        z, valid, _ = altitude_series(alt_source, sig.altitude_raw)
    except UserError:
        raise UserError(f"{where}: topic {sig.altitude_topic} has no valid {sig.source} sample") from None
    rejected = int((~valid).sum())
    if rejected:
        warnings.append(
            f"{rejected} altitude samples of {sig.altitude_topic} rejected (invalid, not finite or out of range)"
        )
    t0 = t_us[0]
    t_y = (sig.t_alt_us[valid] - t0) / US_PER_S
    y = z[valid]
    k = np.argsort(t_y, kind="stable")
    t_y, y = t_y[k], y[k]
    uniq = np.concatenate([[True], np.diff(t_y) > 0])
    t_u = (t_us - t0) / US_PER_S
    keep_u = np.concatenate([[True], np.diff(t_u) > 0])
    info = {
        "format": sig.format,
        "thrust_topic": sig.thrust_topic,
        "altitude_topic": sig.altitude_topic,
        "attitude_topic": sig.attitude_topic,
        "thrust_model_factor": factor,
        "thrust_model_from": factor_from,
    }
    return FlightData(
        bag=sig.path,
        source=sig.source,
        t_u=t_u[keep_u],
        u=force[keep_u],
        t_y=t_y[uniq],
        y=y[uniq],
        time_base="px4",
        rejected_samples=rejected,
        warnings=warnings,
        info=info,
    )


def load_px4_flight(
    path: str | Path,
    source: str | None = None,
    thrust_topic: str | None = None,
    altitude_topic: str | None = None,
    attitude_topic: str | None = None,
    thrust_model_factor: float | None = None,
) -> FlightData:
    """A ULog file or a PX4 bag as FlightData (UserError for every bad input)."""
    reader = read_ulog if is_ulog(path) else read_px4_bag
    return flight_data(reader(path, source, thrust_topic, altitude_topic, attitude_topic), thrust_model_factor)
