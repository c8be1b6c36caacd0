"""The px4_bridge over DDS with the fake PX4 (test/fake_px4.py) and the package's controller, in lockstep.

Processes: fake_px4 (owns /clock), px4_bridge (relays the clock to the controller, acknowledges each
tick) and the controller (sensor_source px4 on the bridge's px4/altitude, clock remapped to the bridge's).
The fake PX4 is the test's eye on the PX4 side: fake_px4/state (what it received, its mode, the
vehicle's state). px4_msgs comes from scripts/build_px4_msgs.sh (scripts/test.sh runs it).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fake_px4 import NAVIGATION_STATE_POSCTL, STATE_LABELS
from nodes_harness import CTL_MODULE, log_dir, logs, node_argv

from altitude_lqg.client import LoopClient
from altitude_lqg.procs import ProcessSet, ros_env
from altitude_lqg.px4 import ARMING_STATE_ARMED, ARMING_STATE_DISARMED, NAVIGATION_STATE_AUTO_LAND
from altitude_lqg.px4_env import px4_env, px4_msgs_built

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parent.parent
BRIDGE_MODULE = "altitude_lqg.nodes.px4_bridge_node"
FAKE = str(Path(__file__).parent / "fake_px4.py")
COL = {name: i for i, name in enumerate(STATE_LABELS)}
THRUST_TIMEOUT_S = 0.2
OFFBOARD_LOSS_S = 1.0
RATE_HZ = 100.0
STEP_S = 12.0  # take-off to 2 m at 3 s, 1 m step here
STOP_S = 20.0  # thrust_cmd stops here


@pytest.fixture(scope="module")
def px4_environment() -> dict[str, str]:
    """The environment of px4_msgs processes; builds the subset if scripts/test.sh has not (about 30-50 s)."""
    if not px4_msgs_built():
        r = subprocess.run([str(ROOT / "scripts" / "build_px4_msgs.sh")], capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, f"scripts/build_px4_msgs.sh failed:\n{r.stderr[-3000:]}"
    assert px4_msgs_built()
    return px4_env(ros_env())


class Px4Observer(LoopClient):
    """The package's loop client plus fake_px4/state and the bridge's services."""

    def __init__(self) -> None:
        super().__init__(name="px4_observer", clock_topic="/clock")  # fake_px4's pauses are on its clock
        from std_msgs.msg import Float64MultiArray

        from altitude_lqg.nodes.common import reliable_qos

        self.px4_rows: list[tuple[float, ...]] = []
        self._px4_lock = threading.Lock()

        def on_state(m: Float64MultiArray) -> None:
            with self._px4_lock:
                self.px4_rows.append(tuple(m.data))

        self.node.create_subscription(Float64MultiArray, "fake_px4/state", on_state, reliable_qos(1000))
        from geometry_msgs.msg import PoseWithCovarianceStamped

        from altitude_lqg.nodes.common import stamp_to_s

        self.altitude: list[tuple[float, float, float]] = []  # stamp, z, covariance[14] of px4/altitude

        def on_altitude(m: PoseWithCovarianceStamped) -> None:
            with self._px4_lock:
                self.altitude.append((stamp_to_s(m.header.stamp), m.pose.pose.position.z, m.pose.covariance[14]))

        self.node.create_subscription(PoseWithCovarianceStamped, "px4/altitude", on_altitude, reliable_qos(1000))

    def px4(self) -> np.ndarray:
        with self._px4_lock:
            return np.array(self.px4_rows)

    def last(self) -> dict[str, float]:
        with self._px4_lock:
            row = self.px4_rows[-1]
        return {name: row[i] for name, i in COL.items()}

    def trigger(self, service: str, timeout_s: float = 30.0) -> str:
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, service)
        try:
            assert client.wait_for_service(timeout_sec=timeout_s), f"no service {service}"
            fut = client.call_async(Trigger.Request())
            deadline = time.monotonic() + timeout_s
            while not fut.done():
                assert time.monotonic() < deadline, f"{service} timed out"
                time.sleep(0.01)
            res = fut.result()
            assert res.success, res.message
            return res.message
        finally:
            self.node.destroy_client(client)

    def run_px4_to(self, t_s: float, procs: ProcessSet) -> None:
        """Run the fake PX4 to t_s and wait until its state report of that time has arrived."""
        self.procs = procs
        if any(p.name == "ctl" for p in procs.procs):  # not once the test has stopped the controller
            self.sync()  # what the controller was sent is taken before the clock goes on
        res = self.set_params("fake_px4", {"pause_at_s": float(t_s)})
        assert res[0][0], res
        self.wait_until(lambda: self.paused_at(t_s), f"fake_px4 did not reach {t_s:g} s", 60.0 + 5.0 * t_s)
        deadline = time.monotonic() + 30.0
        while not self.px4_rows or self.px4_rows[-1][0] < t_s - 1e-6:
            assert time.monotonic() < deadline, f"no fake_px4/state at {t_s} s\n{logs(procs)}"
            time.sleep(0.02)


def start_flight(
    procs: ProcessSet,
    fake: dict[str, object] | None = None,
    bridge: dict[str, object] | None = None,
    ctl: dict[str, object] | None = None,
) -> None:
    # the motors' true curvature 0.3, PX4's THR_MDL_FAC set to match: its setpoint is linear in thrust
    fp: dict[str, object] = {"motor_curvature": 0.3, "thr_mdl_fac": 0.3, "seed": 3}
    fp.update(fake or {})
    bp: dict[str, object] = {
        "lockstep": True,
        "thrust_model_factor": 0.0,  # the residual curvature: none left
        "rate_hz": RATE_HZ,
        "thrust_timeout_s": THRUST_TIMEOUT_S,
        "service_wait_s": 0.0,  # the run is paused at the calls: reply at once
    }
    bp.update(bridge or {})
    cp: dict[str, object] = {
        "lockstep": True,
        "use_sim_time": True,
        "sensor_source": "px4",  # px4/altitude: PX4's estimate, its epv^2 and sample time, 50 Hz
        "source_priority": ["px4"],  # flying through PX4 there is no other source to fall back to
    }
    cp.update(ctl or {})
    procs.start("fake_px4", node_argv_path(FAKE, fp))
    procs.start("bridge", node_argv(BRIDGE_MODULE, bp))
    procs.start("ctl", node_argv(CTL_MODULE, cp, remap={"/clock": "/px4_bridge/clock"}))


def node_argv_path(script: str, params: dict[str, object]) -> list[str]:
    from altitude_lqg.procs import ros_args

    return [sys.executable, script, *ros_args(params=params)]


def test_bridge_without_px4_msgs_exits_2_with_one_line(tmp_path: Path) -> None:
    env = ros_env()
    env.pop("PYTHONPATH", None)
    env["ALQ_PX4_MSGS_PREFIX"] = str(tmp_path / "none")
    r = subprocess.run(
        [sys.executable, "-m", "altitude_lqg.cli", "px4_bridge"], env=env, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("px4_bridge: error: px4_msgs is not installed"), r.stderr
    h = subprocess.run(
        [sys.executable, "-m", "altitude_lqg.cli", "px4_bridge", "--help"], env=env, capture_output=True, text=True
    )
    assert h.returncode == 0 and "holds no horizontal position" in h.stdout


def test_bridge_rejects_a_bad_parameter_with_one_line(px4_environment: dict[str, str]) -> None:
    r = subprocess.run(
        [sys.executable, "-m", BRIDGE_MODULE, "--ros-args", "-p", "rate_hz:=5.0"],
        env=px4_environment,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "rate_hz" in r.stderr, r.stderr


@pytest.mark.slow
def test_handshake_takeoff_step_and_thrust_loss(tmp_path: Path, px4_environment: dict[str, str]) -> None:
    obs = Px4Observer()
    try:
        with ProcessSet(log_dir(tmp_path), env=px4_environment) as procs:
            # an EKF height reset of +0.8 m at 7 s, in hover: the bridge keeps the altitude continuous
            start_flight(procs, fake={"z_reset_at_s": 7.0, "z_reset_m": 0.8, "offboard_loss_action": "land"})
            # -- handshake: the stream runs, nothing is armed or switched without a request
            obs.run_px4_to(2.0, procs)
            s = obs.last()
            assert s["nav_state"] == NAVIGATION_STATE_POSCTL and s["arming_state"] == ARMING_STATE_DISARMED, s
            assert s["commands"] == 0, s
            assert s["setpoints"] >= 150 and s["control_modes"] == s["setpoints"], s  # 100 Hz since the first thrust
            assert s["z"] == 0.0
            print(f"\nbefore engage (2 s): {s['setpoints']:.0f} setpoints, {s['commands']:.0f} commands")
            obs.trigger("/px4_bridge/engage")
            obs.run_px4_to(3.0, procs)
            s = obs.last()
            assert s["nav_state"] == 14 and s["arming_state"] == ARMING_STATE_ARMED, s
            assert s["commands"] == 2 and s["rejected_mode_switches"] == 0, s  # one mode switch, one arm
            # switched at the first setpoint tick after the call (the run was paused at 2 s)
            assert 2.0 - 1e-9 <= s["offboard_since_t"] <= 2.0 + 1.0 / RATE_HZ, s
            # -- take-off to 2 m and hover, then the 1 m step, flown by the controller through the bridge
            obs.publish_setpoint(2.0)
            # the controller stalls for 1.5 s of wall time in the climb: lockstep waits for it, nothing changes
            obs.run_px4_to(5.0, procs)
            ctl = next(p for p in procs.procs if p.name == "ctl")
            os.kill(ctl.pid, signal.SIGSTOP)
            try:
                obs.set_params("fake_px4", {"pause_at_s": 5.5})
                time.sleep(1.5)
            finally:
                os.kill(ctl.pid, signal.SIGCONT)
            obs.run_px4_to(STEP_S, procs)
            obs.publish_setpoint(3.0)
            obs.run_px4_to(STOP_S, procs)
            a = obs.px4()
            t, z = a[:, COL["t"]], a[:, COL["z"]]
            hover = z[(t > STEP_S - 3.0) & (t <= STEP_S)]
            after = z[t > STEP_S]
            overshoot = (after.max() - 3.0) / 1.0
            late = np.abs(z[(t >= STEP_S + 5.0) & (t <= STOP_S)] - 3.0)
            print(
                f"\nPX4 bridge lockstep: hover 2 m mean {hover.mean():.3f} m, max |e| {np.abs(hover - 2).max():.3f} m; "
                f"1 m step overshoot {overshoot * 100:.1f} %, max |e| from 5 s after the step {late.max() * 100:.1f} cm"
            )
            assert np.abs(hover - 2.0).max() < 0.1
            assert overshoot <= 0.10
            # px4/altitude: PX4's sample time in ROS time (samples every 20 ms from 0, each 5 ms older than its
            # message; PX4's timesync leaves 300 us), epv^2, no step at the reset
            with obs._px4_lock:
                alt = np.array(obs.altitude)
            assert len(alt) > 0.9 * STOP_S * 50
            alt = alt[alt[:, 0] > 0.01]  # (the first sample, at 0, cannot be older than the clock)
            sample_t = alt[:, 0] + 0.005 - 300e-6  # UXRCE_DDS_SYNCT on: PX4's stamps as they are
            assert np.abs(sample_t - np.round(sample_t / 0.02) * 0.02).max() < 2e-6
            np.testing.assert_allclose(alt[:, 2], 0.01**2, rtol=1e-6)
            assert np.abs(np.diff(alt[:, 1])).max() < 0.08 and obs.last()["z_resets"] == 1
            assert late.max() <= 0.10
            bridge_log = next(p for p in procs.procs if p.name == "bridge").log_text()
            assert "no thrust_cmd within" not in bridge_log, bridge_log  # no tick went on without its command
            # -- thrust_cmd stops: the bridge stops its setpoints within the timeout, PX4 fails safe
            ctl.stop()
            procs.procs.remove(ctl)  # stopped on purpose: the harness treats a dead node as a failure
            n_before = obs.last()["setpoints"]
            obs.run_px4_to(STOP_S + THRUST_TIMEOUT_S + OFFBOARD_LOSS_S + 0.3, procs)
            a = obs.px4()
            t = a[:, COL["t"]]
            s = obs.last()
            last_sp = s["last_setpoint_t"]
            sent_after = s["setpoints"] - n_before
            print(f"thrust_cmd stopped at {STOP_S:.3f} s: last setpoint {last_sp:.3f} s, {sent_after:.0f} sent after")
            assert STOP_S - 1e-9 <= last_sp <= STOP_S + THRUST_TIMEOUT_S + 1.0 / RATE_HZ + 1e-6, s
            assert s["nav_state"] == NAVIGATION_STATE_AUTO_LAND, s
            switched = t[a[:, COL["nav_state"]] == NAVIGATION_STATE_AUTO_LAND].min()
            assert switched <= last_sp + OFFBOARD_LOSS_S + 0.02
            assert bridge_alive(procs)
    finally:
        obs.close()


@pytest.mark.realtime
def test_bridge_real_time_stops_streaming_without_thrust_cmd(tmp_path: Path, px4_environment: dict[str, str]) -> None:
    """The timer path (no lockstep): stream while thrust_cmd is fresh, stop after it goes quiet."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64

    from altitude_lqg.nodes.common import reliable_qos

    obs = LoopClient(name="px4_param_client")
    diags: list[dict[str, str]] = []
    obs.node.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diags.extend({kv.key: kv.value for kv in s.values} for s in m.status if "px4_bridge" in s.name),
        reliable_qos(100),
    )
    pub = obs.node.create_publisher(Float64, "thrust_cmd", reliable_qos())
    try:
        with ProcessSet(log_dir(tmp_path), env=px4_environment) as procs:
            bridge = procs.start("bridge", node_argv(BRIDGE_MODULE, {"diagnostics_rate_hz": 20.0}))
            assert bridge.wait_for_log("px4_bridge at 100 Hz", 60), bridge.log_text()

            def wait_for(pred, what: str, publish: bool, timeout_s: float = 30.0) -> dict[str, str]:
                deadline = time.monotonic() + timeout_s
                while time.monotonic() < deadline:
                    if diags and pred(diags[-1]):
                        return diags[-1]
                    if publish:
                        pub.publish(Float64(data=0.4))
                    time.sleep(0.01)
                raise AssertionError(f"{what}; last diagnostics {diags[-1] if diags else None}\n{logs(procs)}")

            # thrust_cmd without PX4's attitude: the yaw is unknown, so nothing goes to PX4
            wait_for(lambda d: int(d["altitude"]) == 0 and len(diags) > 10, "no diagnostics", True)
            assert diags[-1]["streaming"] == "False" and diags[-1]["setpoints"] == "0", diags[-1]
            procs.start("attitude", [sys.executable, "-c", ATTITUDE_PUBLISHER])
            wait_for(lambda d: d["streaming"] == "True" and int(d["setpoints"]) > 50, "never streamed", True)
            d = wait_for(lambda d: d["streaming"] == "False", "kept streaming without thrust_cmd", False)
            n = int(d["setpoints"])
            time.sleep(1.0)
            assert int(diags[-1]["setpoints"]) == n and diags[-1]["thrust_timeouts"] == "1"
            assert d["commands"] == "0" and d["engaged"] == "False"
            # parameters in flight: validated with a reason, topics and rates read-only
            res = obs.set_params("px4_bridge", {"thrust_model_factor": 1.5})
            assert not res[0][0] and "thrust_model_factor" in res[0][1], res
            assert not obs.set_params("px4_bridge", {"rate_hz": 50.0})[0][0]
            res = obs.set_params("px4_bridge", {"thrust_model_factor": 0.25, "thrust_timeout_s": 0.5})
            assert res == [(True, "")] * 2, res
            assert bridge.wait_for_log("parameters set: thrust_timeout_s", 10), bridge.log_text()
    finally:
        obs.close()


# PX4's vehicle_attitude at 50 Hz (yaw 0.3 rad), as a process of its own: it needs px4_msgs
ATTITUDE_PUBLISHER = """
import math, rclpy
from px4_msgs.msg import VehicleAttitude
from altitude_lqg.nodes.px4_bridge_node import px4_out_qos
rclpy.init()
node = rclpy.create_node("attitude_publisher")
pub = node.create_publisher(VehicleAttitude, "/fmu/out/vehicle_attitude", px4_out_qos())
q = [math.cos(0.15), 0.0, 0.0, math.sin(0.15)]
node.create_timer(0.02, lambda: pub.publish(VehicleAttitude(timestamp=1, q=q)))
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


def bridge_alive(procs: ProcessSet) -> bool:
    return all(p.alive() for p in procs.procs if p.name in ("bridge", "fake_px4"))


@pytest.mark.slow
def test_horizontal_hold_against_a_horizontal_force(tmp_path: Path, px4_environment: dict[str, str]) -> None:
    force = np.array([0.4, -0.3])  # N, from 4 s
    kp = 0.8
    obs = Px4Observer()
    try:
        with ProcessSet(log_dir(tmp_path), env=px4_environment) as procs:
            start_flight(
                procs,
                fake={"horizontal_force_n": force.tolist(), "disturbance_start_s": 4.0, "z_invalid_from_s": 20.0},
                bridge={"horizontal_hold": True, "hold_kp": kp, "hold_kd": 1.6, "engage_on_start": True},
            )
            obs.run_px4_to(1.0, procs)
            obs.publish_setpoint(2.0)
            obs.run_px4_to(20.0, procs)
            a = obs.px4()
            t = a[:, COL["t"]]
            xy = a[:, [COL["x"], COL["y"]]]
            z = a[:, COL["z"]]
            assert obs.last()["nav_state"] == 14
            before = np.abs(xy[t <= 4.0]).max()
            end = xy[t > 16.0].mean(axis=0)
            # a PD loop settles where kp * offset balances the force's acceleration
            expected = force / (1.7 * kp)
            drift = np.linalg.norm(xy[t > 16.0] - end, axis=1).max()
            print(f"\nhorizontal hold: offset {end.round(3)} m (PD balance {expected.round(3)}), spread {drift:.3f} m")
            assert before < 0.01
            np.testing.assert_allclose(end, expected, rtol=0.05, atol=0.005)
            assert drift < 0.01
            assert np.abs(z[t > 10.0] - 2.0).max() < 0.1  # the tilt keeps its vertical share
            # PX4's z turns invalid at 20 s: the bridge stops giving the controller an altitude
            obs.run_px4_to(20.5, procs)
            with obs._px4_lock:
                stamps = np.array([a[0] for a in obs.altitude])
            assert stamps.max() == pytest.approx(19.99, abs=1e-6) and len(stamps) >= 1999
    finally:
        obs.close()


# the bytes of one message of each type from the built px4_msgs (rclpy) and from rosbags reading the .msg text
SERIALIZER = """
import sys, math
from rclpy.serialization import serialize_message
from px4_msgs import msg as M
out = []
for name in sys.argv[1:]:
    cls = getattr(M, name)
    m = cls()
    for i, field in enumerate(cls.get_fields_and_field_types()):
        v = getattr(m, field)
        if isinstance(v, bool):
            setattr(m, field, i % 2 == 0)
        elif isinstance(v, int):
            setattr(m, field, (7 * i + 1) % 200)
        elif isinstance(v, float):
            setattr(m, field, 0.25 * i - 3.0)
        else:
            setattr(m, field, [0.5 * i + k for k in range(len(v))])
    out.append(serialize_message(m).hex())
print(" ".join(out))
"""


def test_built_px4_msgs_match_rosbags_reading_the_definitions(px4_environment: dict[str, str]) -> None:
    """What the bridge puts on the wire is what a bag reader derives from the .msg files (rosbags, no px4_msgs)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    msg_dir = ROOT / "test" / "px4_msgs" / "msg"
    names = sorted(p.stem for p in msg_dir.glob("*.msg"))
    r = subprocess.run(
        [sys.executable, "-c", SERIALIZER, *names], env=px4_environment, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    built = dict(zip(names, r.stdout.split(), strict=True))
    store = get_typestore(Stores.ROS2_JAZZY)
    for name in names:
        store.register(get_types_from_msg((msg_dir / f"{name}.msg").read_text(), f"px4_msgs/msg/{name}"))
    for name in names:
        msgtype = f"px4_msgs/msg/{name}"
        values: dict[str, object] = {}
        for i, (field, (kind, detail)) in enumerate(store.fielddefs[msgtype][1]):
            # the values the serializer above sets, by field index and type
            if kind.name == "ARRAY":
                (_, (base, _)), length = detail
                values[field] = np.array([0.5 * i + k for k in range(length)], dtype=base)
            elif detail[0] == "bool":
                values[field] = i % 2 == 0
            elif detail[0].startswith("float"):
                values[field] = 0.25 * i - 3.0
            else:
                values[field] = (7 * i + 1) % 200
        ours = bytes(store.serialize_cdr(store.types[msgtype](**values), msgtype))
        wire = bytes.fromhex(built[name])
        # same layout (Fast DDS pads the end to 4 bytes) and the same values; Fast DDS leaves alignment
        # padding unzeroed, so the bytes are compared through rosbags' reading of them
        assert len(wire) == len(ours) + (-len(ours) % 4), name
        decoded = store.deserialize_cdr(wire, msgtype)
        for field, value in values.items():
            np.testing.assert_array_equal(getattr(decoded, field), value, err_msg=f"{name}.{field}")
