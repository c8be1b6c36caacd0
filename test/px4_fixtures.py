"""PX4 logs the test suite writes itself: a ULog writer after the ULog file format spec, PX4 bags
(px4_msgs types from test/px4_msgs/msg), and simulated PX4 flights with known plant parameters.

The ULog writer follows PX4's "ULog File Format" page: a 16-byte header (magic, version 1, start
timestamp), then definitions (flag bits 'B', formats 'F', info 'I', parameters 'P'), then data
(subscriptions 'A', data 'D'); every message is uint16 size + uint8 type + payload, little endian.
Formats are generated from the same .msg definitions the bags use (uint64 -> uint64_t, float32 ->
float, ...), field for field; constants are not part of a format.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from altitude_lqg.model import PlantParams
from altitude_lqg.px4_logs import inverse_thrust_curve
from altitude_lqg.sensors import SensorSpec, altitude_to_pressure_pa
from altitude_lqg.testing.synthetic_bags import STORAGES, SyntheticFlight, simulate_flights

MSG_DIR = Path(__file__).parent / "px4_msgs" / "msg"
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
# px4_msgs main's names on the bridge (versioned topics carry their MESSAGE_VERSION)
BAG_TOPICS = {
    "VehicleThrustSetpoint": "/fmu/out/vehicle_thrust_setpoint",
    "VehicleAttitude": "/fmu/out/vehicle_attitude",
    "VehicleLocalPosition": "/fmu/out/vehicle_local_position_v1",
    "VehicleAirData": "/fmu/out/vehicle_air_data",
    "SensorBaro": "/fmu/out/sensor_baro",
}
ULOG_TOPICS = {
    "VehicleThrustSetpoint": "vehicle_thrust_setpoint",
    "VehicleAttitudeSetpoint": "vehicle_attitude_setpoint",
    "VehicleAttitude": "vehicle_attitude",
    "VehicleLocalPosition": "vehicle_local_position",
    "VehicleAirData": "vehicle_air_data",
    "SensorBaro": "sensor_baro",
}
BOOT_US = 35_200_000  # the flight starts 35.2 s after PX4's boot
GROUND_PA = 97_000.0
HOME_AMSL_M = 412.0


def msg_fields(name: str) -> list[tuple[str, int, str]]:
    """(base type, array length (0 = scalar), field name) of a .msg definition, constants skipped."""
    out = []
    for line in (MSG_DIR / f"{name}.msg").read_text().splitlines():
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
    thrust_model_factor: float
    messages: dict[str, list[tuple[int, dict[str, object]]]]
    synthetic: SyntheticFlight
    hover_force: float  # the normalised vertical force of the hold, from the logged thrust and tilt


def hop_reference(takeoff_s: float = 0.3, land_s: float = 4.3, height_m: float = 2.0):
    return lambda t: height_m if takeoff_s <= t < land_s else 0.0


LOCAL_POSITION = SensorSpec("local_position", rate_hz=50.0, noise_std_m=0.01, input_noise_scale=1e-5)


def simulate_px4_flight(
    plant: PlantParams,
    duration_s: float = 6.0,
    seed: int = 3,
    thrust_model_factor: float = 0.3,
    tilt_deg: float = 8.0,
    reference=None,
    reset_at_s: float | None = 2.5,
    reset_dz_m: float = -0.7,
) -> Px4Flight:
    """Fly ``plant`` in the package's closed loop (PX4's local position in the loop) and express it as
    PX4 logs it: the thrust setpoint u whose thrust curve times cos(roll) cos(pitch) is the vertical
    force command flown, a known attitude (roll/pitch sinusoids of ``tilt_deg``), local position with
    a z reset, air data and raw barometer from the true altitude."""
    (fl,) = simulate_flights(
        [plant], duration_s, "slam", seed=seed, reference=reference or hop_reference(), sensor=LOCAL_POSITION
    )
    us = lambda t: BOOT_US + np.round(np.asarray(t) * 1e6).astype(np.int64)  # noqa: E731
    tilt = math.radians(tilt_deg)
    roll = tilt * np.sin(2 * np.pi * 0.7 * fl.t_s)
    pitch = tilt * np.cos(2 * np.pi * 0.45 * fl.t_s)
    vf = np.cos(roll) * np.cos(pitch)
    u_px4 = inverse_thrust_curve(np.clip(fl.u / vf, 0.0, 1.0), thrust_model_factor)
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
    msgs: dict[str, list[tuple[int, dict[str, object]]]] = {k: [] for k in BAG_TOPICS}
    for i in range(fl.t_s.shape[0]):
        t = int(us(fl.t_s[i]))
        msgs["VehicleThrustSetpoint"].append(
            (t, {"timestamp": t, "timestamp_sample": t, "xyz": np.array([0.0, 0.0, -u_px4[i]], dtype=np.float32)})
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
        z = -float(y) + offset
        fields = {
            "timestamp": int(us(b)),
            "timestamp_sample": int(us(a)),
            "xy_valid": True,
            "z_valid": True,
            "v_xy_valid": True,
            "v_z_valid": True,
            "z": np.float32(z),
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
    hold = (fl.z > 1.8) & (np.abs(fl.v) < 0.05)
    force_logged = (1 - thrust_model_factor) * u_px4 + thrust_model_factor * u_px4**2
    hover = float(np.median((force_logged * vf)[hold])) if hold.any() else math.nan
    return Px4Flight(plant, thrust_model_factor, msgs, fl, hover)


def write_ulog(path: Path, flight: Px4Flight, parameters: dict[str, float] | None = None) -> Path:
    w = ULogWriter(path, BOOT_US)
    logged = {name: topic for name, topic in ULOG_TOPICS.items() if flight.messages.get(name)}
    for name, topic in logged.items():
        w.add_format(topic, msg_fields(name))
    w.info("sys_name", "PX4")
    w.info("ver_hw", "PX4_SITL")
    params = {"THR_MDL_FAC": flight.thrust_model_factor, "MPC_THR_HOVER": 0.5} if parameters is None else parameters
    for name, value in params.items():
        w.parameter(name, value)
    for topic in logged.values():
        w.subscribe(topic)
    stream = sorted(((t, name, f) for name, ms in flight.messages.items() for t, f in ms), key=lambda x: x[0])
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
    return Px4Flight(flight.plant, flight.thrust_model_factor, msgs, flight.synthetic, flight.hover_force)


def write_px4_bag(path: Path, flight: Px4Flight, storage: str = "mcap", topics: dict[str, str] | None = None) -> Path:
    """The flight as the bridge publishes it, log time = PX4 time (a bag recorded on the same machine);
    ``topics`` (type name -> topic) chooses which types are recorded and under which names."""
    ts = px4_typestore()
    names = topics or BAG_TOPICS
    with Writer(path, version=9, storage_plugin=STORAGES[storage]) as writer:
        conns = {
            name: writer.add_connection(topic, f"px4_msgs/msg/{name}", typestore=ts) for name, topic in names.items()
        }
        stream = sorted(
            ((t, name, f) for name, ms in flight.messages.items() if name in names for t, f in ms), key=lambda x: x[0]
        )
        for t_us, name, fields in stream:
            cls = ts.types[f"px4_msgs/msg/{name}"]
            msg = cls(**_complete(name, fields))
            writer.write(conns[name], 1_765_000_000_000_000_000 + t_us * 1000, ts.serialize_cdr(msg, cls.__msgtype__))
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

