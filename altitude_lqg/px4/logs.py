"""PX4 flights for identification: ULog files (pyulog) and ROS 2 bags recorded next to the px4_bridge.

What is read (PX4 names; a bag's ``px4_msgs`` types come from the definitions stored in the bag, so
no px4_msgs install is needed):

    thrust    ULog: vehicle_thrust_setpoint.xyz[2] (NED body frame: u = -xyz[2]), else
              vehicle_attitude_setpoint.thrust_body[2] (older logs: .thrust, positive);
              bag: the bridge's own /fmu/in/vehicle_attitude_setpoint(_v1) (a stock PX4 does not
              publish vehicle_thrust_setpoint over uXRCE-DDS; a bag that has it is read like a ULog)
    tilt      vehicle_attitude.q (w, x, y, z; FRD body to NED): cos(roll) cos(pitch) = 1 - 2 (x^2 + y^2)
    altitude  ``local_position``: -vehicle_local_position.z (down), resets undone with
              z_reset_counter / delta_z, samples with z_valid false rejected (the default: what
              PX4's own controller flew on);
              ``air_data``: vehicle_air_data.baro_alt_meter;
              ``sensor_baro``: sensor_baro.pressure through the package's pressure conversion.
    when      bag: vehicle_status (offboard and armed: PX4 flew the bridge's setpoints) and
              vehicle_land_detected (not landed); ULog: vehicle_land_detected.
    prior     ULog: hover_thrust_estimate (PX4's hover thrust): Tmax/m = g / thrust(hover thrust),
              the fit's start and a cross-check.

Thrust curve: PX4's output driver applies the inverse of its THR_MDL_FAC curve to the setpoint, so on a
vehicle whose THR_MDL_FAC matches its motors the setpoint is linear in thrust. The fit takes the
setpoint as linear and estimates the *residual* curvature r (thrust ~ (1 - r) c + r c^2: the bridge's
``thrust_model_factor``) where the airborne setpoint spans at least ``CURVATURE_MIN_SPAN``; otherwise r
is assumed 0 and the result says so. ``--thrust-model-factor`` gives r instead. A ULog's THR_MDL_FAC is
reported, not applied (applying it would count PX4's curve twice).

Times: a ULog's are PX4 timestamps (``timestamp_sample`` where the message has one). A bag's are the
recorder's clock: PX4's stamps (ROS time with UXRCE_DDS_SYNCT on, time since PX4's boot with it off)
and the bridge's (its ROS time) are each mapped by their smallest offset to the log times
(:func:`altitude_lqg.px4.clock.clock_offset_us`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from altitude_lqg.core.errors import UserError
from altitude_lqg.identification.bags import bag_topics
from altitude_lqg.identification.identify import FlightData, FlightFit, airborne_part, fit_flight
from altitude_lqg.plant.model import GRAVITY
from altitude_lqg.plant.sensors import altitude_series
from altitude_lqg.px4.clock import SYNCED_MAX_OFFSET_S, clock_kind, clock_offset_us

PX4_SOURCES = ("local_position", "air_data", "sensor_baro")
THRUST_MODEL_PARAM = "THR_MDL_FAC"
ULOG_MAGIC = b"ULog\x01\x12\x35"
US_PER_S = 1e6
CURVATURE_MIN_SPAN = 0.15  # airborne setpoint span (5th to 95th percentile) needed to estimate r
# r is determined when the fit's cost rises by CURVATURE_COST_RISE within CURVATURE_MAX_HALFWIDTH of the
# estimate on both sides: with N independent residuals a rise of 10 % is about sqrt(0.2 N) standard
# errors, a conservative width against the residuals' correlation (closed loop, smoothing)
CURVATURE_COST_RISE = 0.10
CURVATURE_MAX_HALFWIDTH = 0.10
CURVATURE_STEPS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.4)
CURVATURE_BOUNDS = (-0.3, 0.9)  # the search range of r (negative: THR_MDL_FAC above the motors' curve)
ENTRY_MARGIN_S = 0.5  # after PX4 starts flying the logged setpoints again: the thrust lag's memory
HOVER_CHECK_TOLERANCE = 0.05  # Tmax/m against g / hover thrust estimate: a larger difference is warned of
NAV_OFFBOARD, ARMED = 14, 2

# ULog topic / px4_msgs type of each signal
THRUST_SETPOINT = ("vehicle_thrust_setpoint", "px4_msgs/msg/VehicleThrustSetpoint")
ATTITUDE_SETPOINT = ("vehicle_attitude_setpoint", "px4_msgs/msg/VehicleAttitudeSetpoint")
ATTITUDE = ("vehicle_attitude", "px4_msgs/msg/VehicleAttitude")
STATUS = ("vehicle_status", "px4_msgs/msg/VehicleStatus")
LAND_DETECTED = ("vehicle_land_detected", "px4_msgs/msg/VehicleLandDetected")
HOVER_THRUST = ("hover_thrust_estimate", "px4_msgs/msg/HoverThrustEstimate")
TIMESYNC = ("timesync_status", "px4_msgs/msg/TimesyncStatus")
ALTITUDE = {
    "local_position": ("vehicle_local_position", "px4_msgs/msg/VehicleLocalPosition"),
    "air_data": ("vehicle_air_data", "px4_msgs/msg/VehicleAirData"),
    "sensor_baro": ("sensor_baro", "px4_msgs/msg/SensorBaro"),
}


def thrust_curve(u: np.ndarray, factor: float) -> np.ndarray:
    """Thrust fraction (1 - r) u + r u^2 of the normalised setpoint u for the curvature r."""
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
    """Raw PX4 signals of one flight, times in microseconds on one clock (see the module docstring)."""

    path: str
    format: str  # "ulog" or "bag"
    thrust_topic: str
    t_thrust_us: np.ndarray
    thrust: np.ndarray  # normalised setpoint c (up positive), NaN = motors stopped
    altitude_topic: str
    source: str
    t_alt_us: np.ndarray
    altitude_raw: np.ndarray  # up positive [m], or pressure [Pa] for sensor_baro; NaN where invalid
    attitude_topic: str | None = None
    t_att_us: np.ndarray | None = None
    q: np.ndarray | None = None  # (n, 4)
    thr_mdl_fac: float | None = None  # PX4's THR_MDL_FAC from the log's parameters (reported only)
    bridge_setpoints: bool = False  # the thrust is the bridge's stream: flown only in offboard, armed
    t_status_us: np.ndarray | None = None
    offboard_armed: np.ndarray | None = None
    t_land_us: np.ndarray | None = None
    landed: np.ndarray | None = None
    t_hover_us: np.ndarray | None = None
    hover_thrust: np.ndarray | None = None  # valid samples of hover_thrust_estimate
    clock: str = "PX4 timestamps"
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


def _hover_samples(f: dict) -> tuple[np.ndarray, np.ndarray]:
    valid = np.asarray(f.get("valid", np.ones_like(f["hover_thrust"])), dtype=bool)
    h = np.asarray(f["hover_thrust"], dtype=float)
    ok = valid & np.isfinite(h) & (h > 0.0) & (h < 1.0)
    return _stamp_us(f)[ok], h[ok]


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
    import contextlib
    import io

    from pyulog import ULog

    source = _check_source(source)
    p = Path(path)
    said = io.StringIO()
    try:
        with contextlib.redirect_stdout(said):  # pyulog prints what it finds damaged; it becomes a warning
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

    warnings = [f"pyulog: {line.strip()}" for line in said.getvalue().splitlines() if line.strip()]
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
    t_land = landed = None
    if LAND_DETECTED[0] in sets:
        fl = _ulog_fields(sets[LAND_DETECTED[0]])
        t_land, landed = np.asarray(fl["timestamp"], dtype=np.int64), np.asarray(fl["landed"], dtype=bool)
    else:
        warnings.append(f"no {LAND_DETECTED[0]} in the log: airborne from the altitude alone")
    t_hover = hover = None
    if HOVER_THRUST[0] in sets:
        t_hover, hover = _hover_samples(_ulog_fields(sets[HOVER_THRUST[0]]))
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
        thr_mdl_fac=None if param is None else float(param),
        t_land_us=t_land,
        landed=landed,
        t_hover_us=t_hover,
        hover_thrust=hover,
        warnings=warnings,
    )


# ----------------------------------------------------------------------------------------------
# ROS 2 bags recorded next to the bridge


def _fields_of(msgs: list[object], names: tuple[str, ...]) -> dict:
    out: dict[str, np.ndarray] = {}
    for name in names:
        if msgs and hasattr(msgs[0], name):
            out[name] = np.array([getattr(m, name) for m in msgs])
    return out


class _BagTopics(NamedTuple):
    """What :func:`read_px4_bag` read: the topics found for each signal (None: not in the bag), their messages and
    the recorder's receive stamps [ns]."""

    topics: dict[str, str]
    thrust: str
    altitude: str
    attitude: str | None
    status: str | None
    land: str | None
    sync: str | None
    bridge_setpoints: bool
    msgs: dict[str, list[object]]
    log_ns: dict[str, list[int]]


def _read_bag_topics(
    p: Path, source: str, thrust_topic: str | None, altitude_topic: str | None, attitude_topic: str | None
) -> _BagTopics:
    """Find each signal's topic in bag ``p`` by its px4_msgs type (or the option naming it) and read them."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from altitude_lqg.identification.bags import resolve_topic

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
        bridge_sp = topics[thrust_t] == ATTITUDE_SETPOINT[1] and "/fmu/in/" in thrust_t
        alt_t = pick(altitude_topic, ALTITUDE[source][1], what=f"{source} altitude")
        att_t = resolve_topic(attitude_topic, topics, p) if attitude_topic else by_type(ATTITUDE[1])
        status_t, land_t, sync_t = by_type(STATUS[1]), by_type(LAND_DETECTED[1]), by_type(TIMESYNC[1])
        if bridge_sp and status_t is None:
            raise UserError(
                f"{where} has no {STATUS[1]} topic: the thrust is the bridge's setpoint stream ({thrust_t}), "
                "which PX4 flies only in offboard and armed, and without vehicle_status the bag does not say "
                "when; record /fmu/out/vehicle_status_v4 too"
            )
        wanted = {thrust_t, alt_t} | {t for t in (att_t, status_t, land_t, sync_t) if t}
        msgs: dict[str, list[object]] = {t: [] for t in wanted}
        log_ns: dict[str, list[int]] = {t: [] for t in wanted}
        try:
            conns = [c for c in reader.connections if c.topic in wanted]
            for conn, t_ns, raw in reader.messages(connections=conns):
                msgs[conn.topic].append(reader.deserialize(raw, conn.msgtype))
                log_ns[conn.topic].append(int(t_ns))
        except Exception as exc:
            raise UserError(f"{where} is truncated or corrupt: {type(exc).__name__}: {exc}") from None
    finally:
        reader.close()
    return _BagTopics(topics, thrust_t, alt_t, att_t, status_t, land_t, sync_t, bridge_sp, msgs, log_ns)


def _bag_clock(where: str, bag: _BagTopics, ft: dict[str, np.ndarray]) -> tuple[float, float, str]:
    """PX4's clock offset and the bridge setpoints' [us] to the recorder's clock, and what was done (text)."""
    msgs, log_ns, thrust_t, bridge_sp, sync_t = bag.msgs, bag.log_ns, bag.thrust, bag.bridge_setpoints, bag.sync
    # one offset per clock: PX4's (every /fmu/out topic, fitted on their own timestamps) and, for the
    # bridge's stream, the bridge's; everything on the recorder's clock
    px4_topics = [t for t in msgs if not (bridge_sp and t == thrust_t) and msgs[t]]
    stamps = np.concatenate([_fields_of(msgs[t], ("timestamp",))["timestamp"].astype(np.int64) for t in px4_topics])
    logs = np.concatenate([np.asarray(log_ns[t], dtype=np.int64) for t in px4_topics])
    px4_off = clock_offset_us(stamps, logs)
    if not math.isfinite(px4_off):
        raise UserError(f"{where}: PX4's messages carry no timestamps")
    sp_off = clock_offset_us(ft["timestamp"], np.asarray(log_ns[thrust_t])) if bridge_sp else px4_off
    if not math.isfinite(sp_off):
        raise UserError(f"{where}: the setpoints on {thrust_t} carry no timestamps")
    # stamps already on the recorder's clock are used as they are: PX4's while it synchronises
    # (timesync_status recorded), the bridge's when it runs on the recorder's clock; the minimum offset
    # would add each one's smallest transport delay, and the two delays differ
    synced = sync_t is not None and bool(msgs[sync_t]) and abs(px4_off) <= SYNCED_MAX_OFFSET_S * US_PER_S
    clock = clock_kind(px4_off * 1e-6) + (": used as they are" if synced else ": mapped by the smallest delay")
    if synced:
        px4_off = 0.0
    if bridge_sp:
        same = abs(sp_off) <= SYNCED_MAX_OFFSET_S * US_PER_S
        clock += f"; the bridge's setpoints {sp_off * 1e-3:+.1f} ms from it" + (", used as they are" if same else "")
        if same:
            sp_off = 0.0
    return px4_off, sp_off, clock


def read_px4_bag(
    path: str | Path,
    source: str | None = None,
    thrust_topic: str | None = None,
    altitude_topic: str | None = None,
    attitude_topic: str | None = None,
) -> Px4Signals:
    """The signals of a bag recorded next to the bridge (/fmu/out/..., any version suffix, any namespace).

    Topics are found by their px4_msgs type; a topic option names one explicitly."""
    source = _check_source(source)
    p = Path(path)
    where = f"bag {p}"
    bag = _read_bag_topics(p, source, thrust_topic, altitude_topic, attitude_topic)
    topics, msgs, bridge_sp = bag.topics, bag.msgs, bag.bridge_setpoints
    thrust_t, alt_t, att_t, status_t, land_t = bag.thrust, bag.altitude, bag.attitude, bag.status, bag.land
    for t in (thrust_t, alt_t):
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
    px4_off, sp_off, clock = _bag_clock(where, bag, ft)
    px4_us = lambda a: np.asarray(a, dtype=np.int64) + round(px4_off)  # noqa: E731
    warnings: list[str] = []
    t_att = q = None
    if att_t:
        fq = _fields_of(msgs[att_t], ("timestamp", "q"))
        t_att, q = px4_us(fq["timestamp"]), fq["q"].astype(float)
    else:
        warnings.append(f"no {ATTITUDE[1]} topic in the bag: thrust taken as vertical (no tilt correction)")
    t_status = oa = None
    if status_t and msgs[status_t]:
        fs = _fields_of(msgs[status_t], ("timestamp", "nav_state", "arming_state"))
        t_status = px4_us(fs["timestamp"])
        oa = (fs["nav_state"].astype(int) == NAV_OFFBOARD) & (fs["arming_state"].astype(int) == ARMED)
    t_land = landed = None
    if land_t and msgs[land_t]:
        fl = _fields_of(msgs[land_t], ("timestamp", "landed"))
        t_land, landed = px4_us(fl["timestamp"]), fl["landed"].astype(bool)
    else:
        warnings.append(f"no {LAND_DETECTED[1]} topic in the bag: airborne from the altitude alone")
    return Px4Signals(
        path=str(p),
        format="bag",
        thrust_topic=thrust_t,
        t_thrust_us=ft["timestamp"].astype(np.int64) + round(sp_off),
        thrust=u,
        altitude_topic=alt_t,
        source=source,
        t_alt_us=px4_us(_stamp_us(fa)),
        altitude_raw=_altitude_values(source, fa),
        attitude_topic=att_t,
        t_att_us=t_att,
        q=q,
        bridge_setpoints=bridge_sp,
        t_status_us=t_status,
        offboard_armed=oa,
        t_land_us=t_land,
        landed=landed,
        clock=clock,
        warnings=warnings,
    )


# ----------------------------------------------------------------------------------------------


def _state_at(t_query: np.ndarray, t_state: np.ndarray, state: np.ndarray, before: bool) -> np.ndarray:
    """The latest state at each query time; ``before`` for query times before the first state."""
    k = np.argsort(t_state, kind="stable")
    idx = np.searchsorted(t_state[k], t_query, side="right") - 1
    return np.where(idx >= 0, state[k][np.clip(idx, 0, None)], before)


def _entry_margin(t: np.ndarray, valid: np.ndarray, margin_us: float) -> np.ndarray:
    """``valid`` without the first ``margin_us`` of each stretch that starts after an invalid one."""
    out = valid.copy()
    starts = np.flatnonzero(valid[1:] & ~valid[:-1]) + 1
    for i in starts:
        out &= ~((t >= t[i]) & (t < t[i] + margin_us))
    return out


def flight_data(sig: Px4Signals, curvature: float = 0.0) -> FlightData:
    """The signals as the identification's FlightData for the residual thrust curvature ``curvature``:
    u = vertical normalised force, altitude relative to its first valid sample, seconds from the first
    thrust setpoint, ``valid_y`` where PX4 flew the logged setpoints and was not landed."""
    where = f"{'ULog' if sig.format == 'ulog' else 'bag'} {sig.path}"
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
    force = thrust_curve(np.clip(u, 0.0, 1.0), curvature)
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
    t_alt = sig.t_alt_us[valid]
    y = z[valid]
    k = np.argsort(t_alt, kind="stable")
    t_alt, y = t_alt[k], y[k]
    flown = np.ones(t_alt.shape, dtype=bool)
    what = []
    if sig.bridge_setpoints and sig.t_status_us is not None and sig.offboard_armed is not None:
        flown &= _state_at(t_alt, sig.t_status_us, sig.offboard_armed, before=False).astype(bool)
        what.append("vehicle_status offboard and armed")
    if sig.t_land_us is not None and sig.landed is not None:
        flown &= ~_state_at(t_alt, sig.t_land_us, sig.landed, before=False).astype(bool)
        what.append("vehicle_land_detected airborne")
    flown = _entry_margin(t_alt, flown, ENTRY_MARGIN_S * US_PER_S)
    t0 = t_us[0]
    t_y = (t_alt - t0) / US_PER_S
    uniq = np.concatenate([[True], np.diff(t_y) > 0])
    t_u = (t_us - t0) / US_PER_S
    keep_u = np.concatenate([[True], np.diff(t_u) > 0])
    info = {
        "format": sig.format,
        "thrust_topic": sig.thrust_topic,
        "altitude_topic": sig.altitude_topic,
        "attitude_topic": sig.attitude_topic,
        "thrust_model_factor": float(curvature),
        "thrust_model_from": "given",
        "thr_mdl_fac": sig.thr_mdl_fac,
        "clock": sig.clock,
        "windows_from": " and ".join(what) or "the altitude alone",
        "flown_s": float(np.sum(np.diff(t_y[uniq]) * flown[uniq][1:])) if t_y.shape[0] > 1 else 0.0,
    }
    return FlightData(
        bag=sig.path,
        source=sig.source,
        t_u=t_u[keep_u],
        u=force[keep_u],
        t_y=t_y[uniq],
        y=y[uniq],
        time_base="px4" if sig.format == "ulog" else "log",
        rejected_samples=rejected,
        warnings=warnings,
        info=info,
        valid_y=flown[uniq] if what else None,
    )


def load_px4_flight(
    path: str | Path,
    source: str | None = None,
    thrust_topic: str | None = None,
    altitude_topic: str | None = None,
    attitude_topic: str | None = None,
    thrust_model_factor: float | None = None,
) -> FlightData:
    """A ULog file or a PX4 bag as FlightData for the residual curvature ``thrust_model_factor`` (default 0;
    :func:`fit_px4_flight` estimates it); UserError for every bad input."""
    return flight_data(read_px4(path, source, thrust_topic, altitude_topic, attitude_topic), thrust_model_factor or 0.0)


def read_px4(
    path: str | Path,
    source: str | None = None,
    thrust_topic: str | None = None,
    altitude_topic: str | None = None,
    attitude_topic: str | None = None,
) -> Px4Signals:
    """The signals of a ULog file or a PX4 bag."""
    reader = read_ulog if is_ulog(path) else read_px4_bag
    return reader(path, source, thrust_topic, altitude_topic, attitude_topic)


# ----------------------------------------------------------------------------------------------
# The fit with the residual thrust curvature


@dataclass(frozen=True)
class CurvatureProfile:
    """The fit's cost over the residual curvature r (the profile the estimate minimises)."""

    r: tuple[float, ...]
    cost: tuple[float, ...]


def setpoint_span(data: FlightData) -> float:
    """5th to 95th percentile of the (vertical) thrust setpoint over the airborne samples the fit uses."""
    air = airborne_part(data)
    u_at_y = np.interp(data.t_y[air.mask], data.t_u, data.u)
    if u_at_y.shape[0] < 2:
        return 0.0
    lo, hi = np.percentile(u_at_y, [5.0, 95.0])
    return float(hi - lo)


def fit_px4_flight(
    sig: Px4Signals,
    mass_kg: float,
    thrust_model_factor: float | None = None,
    g: float = GRAVITY,
    **fit_kwargs: object,
) -> FlightFit:
    """Fit (tau, Tmax/m, zeta/m) and the residual thrust curvature r to a PX4 flight.

    ``thrust_model_factor`` given: r is that. Else r is estimated (the fit's cost minimised over r in
    CURVATURE_BOUNDS) when the airborne setpoint spans CURVATURE_MIN_SPAN, otherwise assumed 0 (said in
    the result). A ULog's hover_thrust_estimate h starts Tmax/m at g / thrust(h) and cross-checks it."""
    import scipy.optimize

    data0 = flight_data(sig, 0.0)
    if data0.valid_y is not None:
        flown = float(data0.info["flown_s"])
        if flown < 2.0:
            raise UserError(
                f"{'ULog' if sig.format == 'ulog' else 'bag'} {sig.path}: PX4 flew the logged setpoints for "
                f"{flown:.1f} s only ({data0.info['windows_from']}); at least 2 s are needed"
            )
    warnings: list[str] = []
    hover = _hover_thrust(sig, data0)

    def fit_at(r: float) -> FlightFit:
        data = flight_data(sig, r)
        start = g / float(thrust_curve(np.array(hover), r)) if hover is not None else None
        return fit_flight(data, mass_kg, g=g, tmax_over_m_start=start, **fit_kwargs)  # type: ignore[arg-type]

    span = setpoint_span(data0)
    profile: CurvatureProfile | None = None
    if thrust_model_factor is not None:
        r, how = float(thrust_model_factor), "--thrust-model-factor"
        fit = fit_at(r)
    elif span >= CURVATURE_MIN_SPAN:
        costs: dict[float, float] = {}

        def cost(r: float) -> float:
            try:
                c = fit_at(r).cost
            except UserError:
                c = math.inf
            costs[round(float(r), 6)] = c
            return c

        res = scipy.optimize.minimize_scalar(cost, bounds=CURVATURE_BOUNDS, method="bounded", options={"xatol": 0.005})
        r = float(res.x)
        fit = fit_at(r)
        zero = costs.get(0.0, cost(0.0))
        halfwidth = _cost_halfwidth(cost, r, fit.cost)
        keys = sorted(costs)
        profile = CurvatureProfile(tuple(keys), tuple(costs[k] for k in keys))
        if halfwidth > CURVATURE_MAX_HALFWIDTH:
            how = (
                f"assumed 0, not determined: the fit's cost stays within {100 * CURVATURE_COST_RISE:.0f} % of its "
                f"minimum (r = {r:.2f}) over +-{halfwidth:.2f} (at most +-{CURVATURE_MAX_HALFWIDTH:.2f} needed); "
                "Tmax/m refers to a setpoint linear in thrust"
            )
            warnings.append(f"residual thrust curvature {how}; fly larger steps to determine it")
            r, fit = 0.0, fit_at(0.0)
        else:
            how = (
                f"estimated: within +-{halfwidth:.2f} the cost rises {100 * CURVATURE_COST_RISE:.0f} %; cost at r = 0 "
                f"{zero / fit.cost:.2f} times the minimum; airborne thrust setpoint spans {span:.2f}"
            )
        fit.info["thrust_curvature_halfwidth"] = halfwidth
        if r < -1e-3:
            warnings.append(
                f"residual thrust curvature {r:.3f} < 0: PX4's THR_MDL_FAC bends the setpoint more than the motors "
                "need; lower THR_MDL_FAC (the bridge's thrust_model_factor cannot be negative)"
            )
    else:
        r = 0.0
        how = (
            f"assumed 0, not estimated: the airborne thrust setpoint spans {span:.2f} (at least "
            f"{CURVATURE_MIN_SPAN:.2f} needed); Tmax/m refers to a setpoint linear in thrust"
        )
        warnings.append(f"residual thrust curvature {how}")
        fit = fit_at(0.0)
    fit.info.update(
        thrust_model_factor=r,
        thrust_model_from=how,
        thrust_setpoint_span=span,
        thrust_curvature_profile=None if profile is None else {"r": list(profile.r), "cost": list(profile.cost)},
    )
    if sig.thr_mdl_fac is not None:
        fit.info["thr_mdl_fac_note"] = (
            f"PX4's {THRUST_MODEL_PARAM} = {sig.thr_mdl_fac:g} linearises the setpoint in its output driver; "
            "not applied again"
        )
    if hover is not None:
        a_hover = g / float(thrust_curve(np.array(hover), r))
        diff = fit.tmax_over_m.value / a_hover - 1.0
        fit.info.update(hover_thrust_estimate=hover, tmax_over_m_from_hover_thrust=a_hover, hover_thrust_check=diff)
        if abs(diff) > HOVER_CHECK_TOLERANCE:
            warnings.append(
                f"Tmax/m {fit.tmax_over_m.value:.3f} differs by {100 * diff:+.1f} % from g / PX4's hover thrust "
                f"estimate {hover:.3f} ({a_hover:.3f}): check the mass, the thrust curve or the log"
            )
    fit.warnings.extend(warnings)
    return fit


def _cost_halfwidth(cost, r: float, j_min: float) -> float:
    """The smallest step of CURVATURE_STEPS at which the cost has risen CURVATURE_COST_RISE on both sides
    of ``r`` (a side beyond CURVATURE_BOUNDS counts as risen); inf if none does."""
    lo_b, hi_b = CURVATURE_BOUNDS
    target = j_min * (1.0 + CURVATURE_COST_RISE)
    risen = {-1: False, 1: False}
    for step in CURVATURE_STEPS:
        for side in (-1, 1):
            x = r + side * step
            if not risen[side]:
                risen[side] = not (lo_b <= x <= hi_b) or cost(x) >= target
        if all(risen.values()):
            return step
    return math.inf


def _hover_thrust(sig: Px4Signals, data: FlightData) -> float | None:
    """Median of PX4's valid hover thrust estimates over the airborne samples the fit uses (None if none)."""
    if sig.t_hover_us is None or sig.hover_thrust is None or not sig.hover_thrust.shape[0]:
        return None
    air = airborne_part(data)
    t0 = sig.t_thrust_us.min()
    t_h = (sig.t_hover_us - t0) / US_PER_S
    t_air = data.t_y[air.mask]
    if not t_air.shape[0]:
        return None
    near = np.abs(t_air[np.clip(np.searchsorted(t_air, t_h), 0, t_air.shape[0] - 1)] - t_h) < 0.2
    return float(np.median(sig.hover_thrust[near])) if near.any() else None

