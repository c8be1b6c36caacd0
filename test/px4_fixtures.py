"""PX4 logs the test suite writes itself: a ULog writer after the ULog file format spec, bags of what a
stock PX4 publishes over uXRCE-DDS next to the px4_bridge's own setpoints (px4_msgs types from
test/px4_msgs/msg), and simulated PX4 flights with known plant parameters.

The ULog writer follows PX4's "ULog File Format" page: a 16-byte header (magic, version 1, start
timestamp), then definitions (flag bits 'B', formats 'F', info 'I', parameters 'P'), then data
(subscriptions 'A', data 'D'); every message is uint16 size + uint8 type + payload, little endian.
Formats are generated from the same .msg definitions the bags use (uint64 -> uint64_t, float32 ->
float, ...), field for field; constants are not part of a format. Types PX4 logs but does not publish
over uXRCE-DDS (hover_thrust_estimate) have their definitions in test/px4_ulog_msgs.

The thrust is PX4's chain: the logged setpoint c is PX4's normalised thrust, its output driver applies the
inverse of THR_MDL_FAC's curve to it (the motor signal s), and the motors give the thrust fraction
(1 - k) s + k s^2 with their true curvature k. With THR_MDL_FAC = k the setpoint is linear in thrust.

Bags hold only what a stock PX4 sends (dds_topics.yaml: vehicle_local_position_v1 at 50 Hz,
vehicle_attitude, vehicle_status_v4 at 5 Hz, vehicle_land_detected, timesync_status) and the bridge's
own /fmu/in/vehicle_attitude_setpoint_v1 (stamped with the bridge's ROS time, as it sends it); PX4's
stamps are ROS time with UXRCE_DDS_SYNCT on, time since PX4's boot with it off; log times are the
recorder's ROS time at reception.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from altitude_lqg.plant.model import PlantParams
from altitude_lqg.plant.sensors import SensorSpec, altitude_to_pressure_pa
from altitude_lqg.px4.logs import inverse_thrust_curve, thrust_curve
from altitude_lqg.testing.synthetic_bags import STORAGES, SyntheticFlight, simulate_flights

MSG_DIR = Path(__file__).parent / "px4_msgs" / "msg"
ULOG_MSG_DIR = Path(__file__).parent / "px4_ulog_msgs"
ULOG_TYPES = {
    "uint64": ("uint64_t", "Q"),
    "int64": ("int64_t", "q"),
    "uint32": ("uint32_t", "I"),
    "int32": ("int32_t", "i"),
    "uint16": ("uint16_t", "H"),
    "int16": ("int16_t", "h"),
    "uint8": ("uint8_t", "B"),
    "int8": ("int8_t", "b"),
    "float32": ("float", "f"),
    "float64": ("double", "d"),
    "bool": ("bool", "?"),
}
# what a bag recorded next to the bridge holds: PX4's stock /fmu/out topics and the bridge's setpoints
BAG_TOPICS = {
    "VehicleAttitudeSetpoint": "/fmu/in/vehicle_attitude_setpoint_v1",
    "VehicleAttitude": "/fmu/out/vehicle_attitude",
    "VehicleLocalPosition": "/fmu/out/vehicle_local_position_v1",
    "VehicleStatus": "/fmu/out/vehicle_status_v4",
    "VehicleLandDetected": "/fmu/out/vehicle_land_detected",
    "TimesyncStatus": "/fmu/out/timesync_status",
}
ULOG_TOPICS = {
    "VehicleThrustSetpoint": "vehicle_thrust_setpoint",
    "VehicleAttitudeSetpoint": "vehicle_attitude_setpoint",
    "VehicleAttitude": "vehicle_attitude",
    "VehicleLocalPosition": "vehicle_local_position",
    "VehicleAirData": "vehicle_air_data",
    "SensorBaro": "sensor_baro",
    "VehicleLandDetected": "vehicle_land_detected",
    "VehicleStatus": "vehicle_status",
    "HoverThrustEstimate": "hover_thrust_estimate",
}
# PX4's default logger profile (logged_topics.cpp, add_default_topics): interval [ms] per topic
DEFAULT_LOGGER_MS = {
    "VehicleThrustSetpoint": 20,
    "VehicleAttitude": 50,
    "VehicleLocalPosition": 100,
    "VehicleAirData": 200,
    "SensorBaro": 1000,
    "HoverThrustEstimate": 100,
}
BOOT_US = 35_200_000  # the flight starts 35.2 s after PX4's boot
ROS_EPOCH_US = 1_765_000_000_000_000  # ROS time of the flight's start (the recorder's and the bridge's)
GROUND_PA = 97_000.0
HOME_AMSL_M = 412.0
NAV_POSCTL, NAV_OFFBOARD = 2, 14


def msg_fields(name: str) -> list[tuple[str, int, str]]:
    """(base type, array length (0 = scalar), field name) of a .msg definition, constants skipped."""
    path = MSG_DIR / f"{name}.msg"
    if not path.exists():
        path = ULOG_MSG_DIR / f"{name}.msg"
    out = []
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line:
            continue
        typ, field = line.split()[:2]
        count = 0
        if typ.endswith("]"):
            typ, n = typ[:-1].split("[")
            count = int(n)
        out.append((typ, count, field))
    return out


def px4_typestore():
    ts = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for p in sorted(MSG_DIR.glob("*.msg")):
        types.update(get_types_from_msg(p.read_text(), f"px4_msgs/msg/{p.stem}"))
    ts.register(types)
    return ts


# ----------------------------------------------------------------------------------------------
# ULog writer


class ULogWriter:
    """Writes a ULog file: definitions first (call before the first ``data``), then data messages."""

    def __init__(self, path: Path, start_us: int) -> None:
        self.f = path.open("wb")
        self.f.write(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", start_us))
        self._message(b"B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))  # no flags, no appended data
        self.formats: dict[str, list[tuple[str, int, str]]] = {}
        self.ids: dict[str, int] = {}

    def _message(self, kind: bytes, payload: bytes) -> None:
        self.f.write(struct.pack("<HB", len(payload), kind[0]) + payload)

    def add_format(self, topic: str, fields: list[tuple[str, int, str]]) -> None:
        assert fields[0][2] == "timestamp", "a ULog format starts with its uint64_t timestamp"
        parts = [f"{ULOG_TYPES[t][0]}{f'[{n}]' if n else ''} {name};" for t, n, name in fields]
        self._message(b"F", f"{topic}:{''.join(parts)}".encode())
        self.formats[topic] = fields

    def _key_value(self, kind: bytes, key: str, value: bytes) -> None:
        k = key.encode()
        self._message(kind, bytes([len(k)]) + k + value)

    def info(self, name: str, text: str) -> None:
        self._key_value(b"I", f"char[{len(text)}] {name}", text.encode())

    def parameter(self, name: str, value: float | int) -> None:
        if isinstance(value, int):
            self._key_value(b"P", f"int32_t {name}", struct.pack("<i", value))
        else:
            self._key_value(b"P", f"float {name}", struct.pack("<f", value))

    def subscribe(self, topic: str, multi_id: int = 0) -> None:
        msg_id = len(self.ids)
        self.ids[topic] = msg_id
        self._message(b"A", struct.pack("<BH", multi_id, msg_id) + topic.encode())

    def data(self, topic: str, values: dict[str, object]) -> None:
        payload = [struct.pack("<H", self.ids[topic])]
        for typ, n, name in self.formats[topic]:
            code = ULOG_TYPES[typ][1]
            v = values.get(name, 0)
            if n:
                arr = np.zeros(n) if np.isscalar(v) else np.asarray(v)
                payload.append(struct.pack(f"<{n}{code}", *(bool(x) if code == "?" else x for x in arr.tolist())))
            else:
                payload.append(struct.pack(f"<{code}", v))
        self._message(b"D", b"".join(payload))

    def close(self) -> None:
        self.f.close()


# ----------------------------------------------------------------------------------------------
# Simulated PX4 flights


@dataclass
class Px4Flight:
    """A simulated flight as PX4 logs it: messages per px4_msgs type, as (PX4 time [us], fields)."""

    plant: PlantParams
    motor_curvature: float
    thr_mdl_fac: float
    messages: dict[str, list[tuple[int, dict[str, object]]]]
    synthetic: SyntheticFlight
    hover_force: float  # the normalised vertical force of the hold, from the logged thrust and tilt
    hover_setpoint: float  # PX4's setpoint c that holds the hover (what hover_thrust_estimate learns)


def hop_reference(takeoff_s: float = 0.3, land_s: float = 4.3, height_m: float = 2.0) -> Callable[[float], float]:
    return lambda t: height_m if takeoff_s <= t < land_s else 0.0


def steps_reference(levels: list[tuple[float, float]]) -> Callable[[float], float]:
    """Setpoint [m] from (start time [s], altitude [m]) pairs, 0 before the first."""
    return lambda t: next((h for t0, h in reversed(levels) if t >= t0), 0.0)


LOCAL_POSITION = SensorSpec("local_position", rate_hz=50.0, noise_std_m=0.01, input_noise_scale=1e-5)


def setpoint_of_thrust(thrust: np.ndarray, motor_curvature: float, thr_mdl_fac: float) -> np.ndarray:
    """PX4's normalised setpoint c that gives the thrust fraction ``thrust``: the motor signal the thrust
    needs (the motors' curve inverted), expressed in PX4's setpoint units (THR_MDL_FAC's curve)."""
    return thrust_curve(inverse_thrust_curve(np.clip(thrust, 0.0, 1.0), motor_curvature), thr_mdl_fac)


def simulate_px4_flight(
    plant: PlantParams,
    duration_s: float = 6.0,
    seed: int = 3,
    motor_curvature: float = 0.3,
    thr_mdl_fac: float = 0.3,
    tilt_deg: float = 8.0,
    reference: Callable[[float], float] | None = None,
    reset_at_s: float | None = 2.5,
    reset_dz_m: float = -0.7,
    command_hold_ticks: int = 1,
) -> Px4Flight:
    """Fly ``plant`` in the package's closed loop (PX4's local position in the loop) and express it as
    PX4 logs it: the thrust setpoint c whose thrust (through PX4's THR_MDL_FAC and the motors' curve)
    times cos(roll) cos(pitch) is the vertical force command flown, a known attitude (roll/pitch
    sinusoids of ``tilt_deg``), local position with a z reset, air data and raw barometer from the true
    altitude, land detector, vehicle status (armed, offboard) and PX4's hover thrust estimate.
    ``command_hold_ticks``: PX4 flies every n-th command, held (10: through the bridge at 100 Hz)."""
    (fl,) = simulate_flights(
        [plant],
        duration_s,
        "slam",
        seed=seed,
        reference=reference or hop_reference(),
        sensor=LOCAL_POSITION,
        command_hold_ticks=command_hold_ticks,
    )
    us = lambda t: BOOT_US + np.round(np.asarray(t) * 1e6).astype(np.int64)  # noqa: E731
    tilt = math.radians(tilt_deg)
    roll = tilt * np.sin(2 * np.pi * 0.7 * fl.t_s)
    pitch = tilt * np.cos(2 * np.pi * 0.45 * fl.t_s)
    vf = np.cos(roll) * np.cos(pitch)
    c_px4 = setpoint_of_thrust(fl.u / vf, motor_curvature, thr_mdl_fac)
    # quaternion (w, x, y, z) of roll, then pitch, yaw 0.3 rad (ZYX order as PX4's Eulerf)
    yaw = 0.3
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    q = np.stack([w, x, y, z], axis=1)
    names = ("VehicleThrustSetpoint", "VehicleAttitude", "VehicleLocalPosition", "VehicleAirData", "SensorBaro")
    msgs: dict[str, list[tuple[int, dict[str, object]]]] = {k: [] for k in names}
    for i in range(fl.t_s.shape[0]):
        t = int(us(fl.t_s[i]))
        msgs["VehicleThrustSetpoint"].append(
            (t, {"timestamp": t, "timestamp_sample": t, "xyz": np.array([0.0, 0.0, -c_px4[i]], dtype=np.float32)})
        )
        if i % 4 == 0:
            msgs["VehicleAttitude"].append(
                (t, {"timestamp": t, "timestamp_sample": t, "q": q[i].astype(np.float32), "delta_q_reset": np.zeros(4)})
            )
    tm, tr, ys = fl.samples["slam"]
    counter, offset = 0, 0.0
    for a, b, y in zip(tm, tr, ys, strict=True):
        if reset_at_s is not None and counter == 0 and a >= reset_at_s:
            counter, offset = 1, reset_dz_m
        zz = -float(y) + offset
        fields = {
            "timestamp": int(us(b)),
            "timestamp_sample": int(us(a)),
            "xy_valid": True,
            "z_valid": True,
            "v_xy_valid": True,
            "v_z_valid": True,
            "z": np.float32(zz),
            "delta_z": np.float32(reset_dz_m if counter else 0.0),
            "z_reset_counter": counter,
            "epv": np.float32(0.01),
            "ref_alt": np.float32(HOME_AMSL_M),
        }
        msgs["VehicleLocalPosition"].append((int(us(b)), fields))
    tm, tr, ys = fl.samples["pressure"]
    pa = altitude_to_pressure_pa(ys, GROUND_PA)
    for a, b, y, p in zip(tm, tr, ys, pa, strict=True):
        msgs["VehicleAirData"].append(
            (
                int(us(b)),
                {
                    "timestamp": int(us(b)),
                    "timestamp_sample": int(us(a)),
                    "baro_alt_meter": np.float32(HOME_AMSL_M + y),
                    "baro_pressure_pa": np.float32(p),
                    "ambient_temperature": np.float32(15.0),
                    "rho": np.float32(1.2),
                },
            )
        )
        msgs["SensorBaro"].append(
            (
                int(us(b)),
                {"timestamp": int(us(b)), "timestamp_sample": int(us(a)), "pressure": np.float32(p)},
            )
        )
    # land detector (on change, as PX4 logs it) and vehicle status: armed in offboard from the start
    landed = fl.z <= 0.02
    changes = np.flatnonzero(np.concatenate([[True], landed[1:] != landed[:-1]]))
    msgs["VehicleLandDetected"] = [
        (int(us(fl.t_s[i])), {"timestamp": int(us(fl.t_s[i])), "landed": bool(landed[i])}) for i in changes
    ]
    msgs["VehicleStatus"] = [(int(us(0.0)), {"timestamp": int(us(0.0)), "nav_state": NAV_OFFBOARD, "arming_state": 2})]
    # PX4's hover thrust estimator: converges on the setpoint that holds the hover, in the air only
    hover_setpoint = float(setpoint_of_thrust(np.array([plant.u_trim]), motor_curvature, thr_mdl_fac)[0])
    rng = np.random.default_rng(seed + 1000)
    msgs["HoverThrustEstimate"] = [
        (
            int(us(t)),
            {
                "timestamp": int(us(t)),
                "timestamp_sample": int(us(t)),
                "hover_thrust": np.float32(hover_setpoint + rng.normal(0.0, 0.002)),
                "hover_thrust_var": np.float32(1e-5),
                "valid": bool(not landed[min(round(t / fl.dt), landed.shape[0] - 1)]),
            },
        )
        for t in np.arange(0.0, duration_s, 0.1)
    ]
    hold = (fl.z > 1.8) & (np.abs(fl.v) < 0.05)
    hover = float(np.median((c_px4 * vf)[hold])) if hold.any() else math.nan  # as if linear in thrust
    return Px4Flight(plant, motor_curvature, thr_mdl_fac, msgs, fl, hover, hover_setpoint)


def default_logger_profile(flight: Px4Flight) -> Px4Flight:
    """The flight as PX4's default logger profile keeps it: each topic at its logging interval
    (vehicle_local_position 10 Hz, vehicle_thrust_setpoint 50 Hz, ...), the latest sample of each interval."""
    msgs = {}
    for name, ms in flight.messages.items():
        interval = DEFAULT_LOGGER_MS.get(name)
        if interval is None:
            msgs[name] = ms
            continue
        kept, next_us = [], -1
        for t, f in ms:
            if t >= next_us:
                kept.append((t, f))
                next_us = t + interval * 1000
        msgs[name] = kept
    return replace(flight, messages=msgs)


def write_ulog(path: Path, flight: Px4Flight, parameters: dict[str, float] | None = None) -> Path:
    w = ULogWriter(path, BOOT_US)
    logged = {name: topic for name, topic in ULOG_TOPICS.items() if flight.messages.get(name)}
    for name, topic in logged.items():
        w.add_format(topic, msg_fields(name))
    w.info("sys_name", "PX4")
    w.info("ver_hw", "PX4_SITL")
    params = {"THR_MDL_FAC": flight.thr_mdl_fac, "MPC_THR_HOVER": 0.5} if parameters is None else parameters
    for name, value in params.items():
        w.parameter(name, value)
    for topic in logged.values():
        w.subscribe(topic)
    stream = [(t, name, f) for name, ms in flight.messages.items() if name in logged for t, f in ms]
    stream.sort(key=lambda x: x[0])
    for _, name, fields in stream:
        w.data(ULOG_TOPICS[name], fields)
    w.close()
    return path


def with_attitude_setpoint_thrust(flight: Px4Flight) -> Px4Flight:
    """The same flight logged by a PX4 without vehicle_thrust_setpoint: thrust_body of the attitude setpoint."""
    msgs = {k: v for k, v in flight.messages.items() if k != "VehicleThrustSetpoint"}
    msgs["VehicleAttitudeSetpoint"] = [
        (t, {"timestamp": t, "q_d": np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32), "thrust_body": f["xyz"]})
        for t, f in flight.messages["VehicleThrustSetpoint"]
    ]
    return replace(flight, messages=msgs)


# ----------------------------------------------------------------------------------------------
# Bags recorded next to the bridge


@dataclass(frozen=True)
class BridgeRecording:
    """How a bridge bag is recorded: PX4's UXRCE_DDS_SYNCT, the bridge's setpoint rate, stretches in which
    PX4 did not fly the bridge's setpoints (a pilot in position mode), and the transport delays."""

    timesync: bool = True
    timesync_error_us: int = 150
    setpoint_rate_hz: float = 100.0
    not_offboard: tuple[tuple[float, float], ...] = ()  # (from, to) [s]: PX4 in POSCTL, its own thrust
    stream_thrust_meanwhile: float = 0.35  # what the bridge streams then (the controller's held command)
    engaged_at_s: float = 0.1
    delay_s: float = 0.002  # PX4 -> recorder, at least
    seed: int = 7


def bridge_bag_messages(flight: Px4Flight, rec: BridgeRecording) -> list[tuple[int, str, dict[str, object]]]:
    """(log time [ns], type name, fields) of a bag recorded next to the bridge during ``flight``."""
    rng = np.random.default_rng(rec.seed)
    fl = flight.synthetic
    t0_boot = BOOT_US

    def px4_stamp(boot_us: int) -> int:
        """PX4's stamp of PX4 time ``boot_us``: in the agent's clock (ROS time) when synchronised."""
        if rec.timesync:
            return ROS_EPOCH_US + (boot_us - t0_boot) + rec.timesync_error_us
        return boot_us

    def log_ns(boot_us: int) -> int:
        delay = rec.delay_s + rng.exponential(0.001)
        return (ROS_EPOCH_US + (boot_us - t0_boot)) * 1000 + round(delay * 1e9)

    def px4_now(t_s: float) -> int:
        return t0_boot + round(t_s * 1e6)

    def offboard(t_s: float) -> bool:
        return t_s >= rec.engaged_at_s and not any(a <= t_s < b for a, b in rec.not_offboard)

    out: list[tuple[int, str, dict[str, object]]] = []
    # the bridge's setpoints at its rate: PX4's normalised thrust it sends, stamped with its ROS time
    every = max(1, round(1.0 / (rec.setpoint_rate_hz * fl.dt)))
    thrust_fields = flight.messages["VehicleThrustSetpoint"]
    for i in range(0, len(thrust_fields), every):
        t_boot, f = thrust_fields[i]
        ts = fl.t_s[i]
        c = -float(f["xyz"][2])
        if not offboard(ts):
            c = rec.stream_thrust_meanwhile  # PX4 flies its own thrust, the bridge streams what it has
        ros_us = ROS_EPOCH_US + (t_boot - t0_boot)
        out.append(
            (
                ros_us * 1000 + 200_000,  # the recorder gets it 0.2 ms later
                "VehicleAttitudeSetpoint",
                {"timestamp": ros_us, "q_d": np.array([1.0, 0.0, 0.0, 0.0]), "thrust_body": np.array([0.0, 0.0, -c])},
            )
        )
    for name in ("VehicleAttitude", "VehicleLocalPosition"):
        for t_boot, f in flight.messages[name]:
            g = dict(f)
            for key in ("timestamp", "timestamp_sample"):
                if key in g:
                    g[key] = px4_stamp(int(g[key]))
            out.append((log_ns(t_boot), name, g))
    # vehicle_status at 5 Hz and on change, vehicle_land_detected on change and at 1 Hz, timesync at 10 Hz
    states = [(ts, offboard(ts)) for ts in np.arange(0.0, fl.t_s[-1], 0.2)]
    edges = [rec.engaged_at_s] + [t for ab in rec.not_offboard for t in ab]
    for ts, _ in sorted(states + [(e, offboard(e)) for e in edges]):
        b = px4_now(ts)
        nav = NAV_OFFBOARD if offboard(ts) else NAV_POSCTL
        out.append((log_ns(b), "VehicleStatus", {"timestamp": px4_stamp(b), "nav_state": nav, "arming_state": 2}))
    landed = fl.z <= 0.02
    changes = set(np.flatnonzero(np.concatenate([[True], landed[1:] != landed[:-1]])).tolist())
    changes |= set(range(0, landed.shape[0], round(1.0 / fl.dt)))
    for i in sorted(changes):
        b = px4_now(fl.t_s[i])
        out.append((log_ns(b), "VehicleLandDetected", {"timestamp": px4_stamp(b), "landed": bool(landed[i])}))
    if rec.timesync:
        for ts in np.arange(0.0, fl.t_s[-1], 0.1):
            b = px4_now(ts)
            fields = {"timestamp": px4_stamp(b), "source_protocol": 2, "estimated_offset": rec.timesync_error_us}
            out.append((log_ns(b), "TimesyncStatus", fields))
    return sorted(out, key=lambda m: m[0])


def write_bridge_bag(
    path: Path,
    flight: Px4Flight,
    rec: BridgeRecording | None = None,
    storage: str = "mcap",
    topics: dict[str, str] | None = None,
) -> Path:
    """The flight as a bag recorded next to the bridge (module docstring); ``topics`` (type name ->
    topic) chooses which are recorded and under which names."""
    ts = px4_typestore()
    names = BAG_TOPICS if topics is None else topics
    with Writer(path, version=9, storage_plugin=STORAGES[storage]) as writer:
        conns = {
            name: writer.add_connection(topic, f"px4_msgs/msg/{name}", typestore=ts) for name, topic in names.items()
        }
        for t_ns, name, fields in bridge_bag_messages(flight, rec or BridgeRecording()):
            if name not in conns:
                continue
            cls = ts.types[f"px4_msgs/msg/{name}"]
            msg = cls(**_complete(name, fields))
            writer.write(conns[name], t_ns, ts.serialize_cdr(msg, cls.__msgtype__))
    return path


def _complete(name: str, fields: dict[str, object]) -> dict[str, object]:
    """Every field of the type (zeros where the flight sets none), with numpy arrays for arrays."""
    np_types = {"float32": np.float32, "float64": np.float64, "uint8": np.uint8, "bool": np.bool_}
    out: dict[str, object] = {}
    for typ, n, field in msg_fields(name):
        v = fields.get(field, 0)
        if n:
            out[field] = np.zeros(n, dtype=np_types.get(typ, np.float64)) + (0 if np.isscalar(v) else np.asarray(v))
            out[field] = out[field].astype(np_types.get(typ, np.float64))
        elif typ == "bool":
            out[field] = bool(v)
        elif typ.startswith(("uint", "int")):
            out[field] = int(v)
        else:
            out[field] = float(v)
    return out
