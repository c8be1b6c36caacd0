"""The px4_bridge over DDS with the fake PX4 (test/fake_px4.py) and the package's controller, in lockstep.

Processes: fake_px4 (owns /clock), px4_bridge (relays the clock to the controller, acknowledges each
tick) and the controller (sensor_source px4 on the bridge's px4/altitude and its px4/state, clock
remapped to the bridge's), or a stand-in controller that answers each clock with a constant thrust
until a given time (the loss and refusal tests, which need no flight). The fake PX4 is the test's eye on
the PX4 side: fake_px4/state (what it received, its mode, the vehicle's state). px4_msgs comes from
scripts/build_px4_msgs.sh (scripts/test.sh runs it).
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
from fake_px4 import NAVIGATION_STATE_AUTO_LOITER, NAVIGATION_STATE_POSCTL, STATE_LABELS
from nodes_harness import CTL_MODULE, log_dir, logs, node_argv

from altitude_lqg.core.procs import ProcessSet, ros_env
from altitude_lqg.demo.client import LoopClient
from altitude_lqg.px4.bridge import ARMING_STATE_ARMED, ARMING_STATE_DISARMED, NAVIGATION_STATE_AUTO_LAND
from altitude_lqg.px4.env import px4_env, px4_msgs_built

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parent.parent
BRIDGE_MODULE = "altitude_lqg.nodes.px4_bridge_node"
FAKE = str(Path(__file__).parent / "fake_px4.py")
COL = {name: i for i, name in enumerate(STATE_LABELS)}
THRUST_TIMEOUT_S = 0.2
OFFBOARD_LOSS_S = 1.0
RATE_HZ = 100.0
PILOT_S = (10.5, 13.0)  # a pilot in position mode climbs 0.5 m, then hands back
STEP_S = 17.0  # take-off to 2 m at 3 s, 1 m step here
STOP_S = 25.0  # thrust_cmd stops here
YAW_DRIFT = 0.05  # rad/s of yaw disturbance: the vehicle turns at that rate unless the setpoint holds


@pytest.fixture(scope="module")
def px4_environment() -> dict[str, str]:
    """The environment of px4_msgs processes; builds the subset if scripts/test.sh has not (about 30-50 s)."""
    if not px4_msgs_built():
        r = subprocess.run([str(ROOT / "scripts" / "build_px4_msgs.sh")], capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, f"scripts/build_px4_msgs.sh failed:\n{r.stderr[-3000:]}"
    assert px4_msgs_built()
    return px4_env(ros_env())


class Px4Observer(LoopClient):
    """The package's loop client (in namespace ``ns``) plus fake_px4/state, px4/altitude, px4/state, the
    bridge's diagnostics and its services."""

    def __init__(self, ns: str = "", clock_topic: str = "/clock") -> None:
        super().__init__(ns, name="px4_observer", clock_topic=clock_topic)  # fake_px4's pauses are on its clock
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from std_msgs.msg import Float64MultiArray

        from altitude_lqg.nodes.common import reliable_qos, stamp_to_s

        self.px4_rows: list[tuple[float, ...]] = []
        self.altitude: list[tuple[float, float, float]] = []  # stamp, z, covariance[14] of px4/altitude
        self.px4_state: list[tuple[float, tuple[float, ...]]] = []  # (clock at arrival, px4/state data)
        self.bridge_diag: list[tuple[int, str, dict[str, str]]] = []
        self._px4_lock = threading.Lock()
        p = self.ns + "/"

        def on_state(m: Float64MultiArray) -> None:
            with self._px4_lock:
                self.px4_rows.append(tuple(m.data))

        def on_altitude(m: PoseWithCovarianceStamped) -> None:
            with self._px4_lock:
                self.altitude.append((stamp_to_s(m.header.stamp), m.pose.pose.position.z, m.pose.covariance[14]))

        def on_px4_state(m: Float64MultiArray) -> None:
            with self._px4_lock:
                self.px4_state.append((self.clock_s, tuple(m.data)))

        def on_diag(m: DiagnosticArray) -> None:
            for st in m.status:
                if st.name.startswith(f"{self.ns}/px4_bridge"):
                    level = st.level if isinstance(st.level, int) else ord(st.level)
                    with self._px4_lock:
                        self.bridge_diag.append((level, st.message, {kv.key: kv.value for kv in st.values}))

        self.node.create_subscription(Float64MultiArray, p + "fake_px4/state", on_state, reliable_qos(1000))
        self.node.create_subscription(PoseWithCovarianceStamped, p + "px4/altitude", on_altitude, reliable_qos(1000))
        self.node.create_subscription(Float64MultiArray, p + "px4/state", on_px4_state, reliable_qos(1000))
        self.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)

    def px4(self) -> np.ndarray:
        with self._px4_lock:
            return np.array(self.px4_rows)

    def last(self) -> dict[str, float]:
        with self._px4_lock:
            row = self.px4_rows[-1]
        return {name: row[i] for name, i in COL.items()}

    def last_bridge_diag(self, timeout_s: float = 10.0) -> tuple[int, str, dict[str, str]]:
        deadline = time.monotonic() + timeout_s
        n = len(self.bridge_diag)
        while len(self.bridge_diag) <= n:  # one published after the call
            assert time.monotonic() < deadline, "no px4_bridge diagnostics"
            time.sleep(0.05)
        with self._px4_lock:
            return self.bridge_diag[-1]

    def trigger_async(self, service: str, timeout_s: float = 30.0):
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, service)
        assert client.wait_for_service(timeout_sec=timeout_s), f"no service {service}"
        return client.call_async(Trigger.Request())

    def result(self, fut, timeout_s: float = 60.0):
        deadline = time.monotonic() + timeout_s
        while not fut.done():
            assert time.monotonic() < deadline, "the service did not reply"
            time.sleep(0.01)
        return fut.result()

    def trigger(self, service: str, timeout_s: float = 30.0) -> str:
        res = self.result(self.trigger_async(service, timeout_s), timeout_s)
        assert res.success, res.message
        return res.message

    def run_px4_to(self, t_s: float, procs: ProcessSet) -> None:
        """Run the fake PX4 to t_s and wait until its state report of that time has arrived."""
        self.procs = procs
        if any(p.name.startswith("ctl") for p in procs.procs):  # not once the test has stopped the controller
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


# a controller that answers each relayed clock with a constant thrust until stop_at_s (sim time)
STAND_IN = """
import sys, rclpy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64
from altitude_lqg.nodes.common import reliable_qos, stamp_to_s, stream_qos
stop_at, thrust = float(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = rclpy.create_node("stand_in_controller")
pub = node.create_publisher(Float64, "thrust_cmd", stream_qos(True))
def on_clock(m):
    if stamp_to_s(m.clock) < stop_at:
        pub.publish(Float64(data=thrust))
node.create_subscription(Clock, "/px4_bridge/clock", on_clock, reliable_qos(10))
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


def start_stand_in(procs: ProcessSet, fake: dict[str, object], bridge: dict[str, object], stop_at_s: float) -> None:
    bp: dict[str, object] = {"lockstep": True, "thrust_timeout_s": THRUST_TIMEOUT_S, "lockstep_thrust_wait_s": 0.3}
    bp.update(bridge)
    procs.start("fake_px4", node_argv_path(FAKE, {"noise_std_m": 0.0, **fake}))
    procs.start("bridge", node_argv(BRIDGE_MODULE, bp))
    procs.start("stand_in", [sys.executable, "-c", STAND_IN, str(stop_at_s), "0.1"])


def node_argv_path(script: str, params: dict[str, object], ns: str | None = None) -> list[str]:
    from altitude_lqg.core.procs import ros_args

    return [sys.executable, script, *ros_args(params=params, remap={"__ns": ns} if ns else None)]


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


@pytest.mark.parametrize(
    ("arg", "reason"),
    [
        ("rate_hz:=5.0", "rate_hz"),
        ("on_thrust_loss:=crash", "on_thrust_loss"),
        ("px4_namespace:=px4-1", "px4_namespace"),
    ],
)
def test_bridge_rejects_a_bad_parameter_with_one_line(px4_environment: dict[str, str], arg: str, reason: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", BRIDGE_MODULE, "--ros-args", "-p", arg],
        env=px4_environment,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and reason in r.stderr, r.stderr


@pytest.mark.slow
def test_handshake_takeoff_pilot_step_and_thrust_loss(tmp_path: Path, px4_environment: dict[str, str]) -> None:
    """Issue 27 over DDS: held until engaged, a pilot's stretch in position mode (not integrated, a bumpless
    hand-back), the yaw held against a yaw disturbance, PX4's stamps (UXRCE_DDS_SYNCT on) and the thrust loss."""
    obs = Px4Observer()
    try:
        with ProcessSet(log_dir(tmp_path), env=px4_environment) as procs:
            # an EKF height reset of +0.8 m at 6.5 s, in hover: the bridge keeps the altitude continuous
            start_flight(
                procs,
                fake={
                    "z_reset_at_s": 6.5,
                    "z_reset_m": 0.8,
                    "offboard_loss_action": "land",
                    "yaw_drift_rad_s": YAW_DRIFT,
                    "pilot_switch_at_s": PILOT_S[0],
                    "pilot_climb_m": 0.5,
                    "pilot_return_at_s": PILOT_S[1],
                },
                bridge={"diagnostics_rate_hz": 10.0},
            )
            # -- handshake: the stream runs, nothing is armed or switched without a request
            obs.run_px4_to(2.0, procs)
            s = obs.last()
            assert s["nav_state"] == NAVIGATION_STATE_POSCTL and s["arming_state"] == ARMING_STATE_DISARMED, s
            assert s["commands"] == 0, s
            assert s["setpoints"] >= 150 and s["control_modes"] == s["setpoints"], s  # 100 Hz since the first thrust
            assert s["z"] == 0.0
            with obs._px4_lock:
                assert obs.px4_state and obs.px4_state[-1][1][0] == 0.0  # px4/state: not engaged
            print(f"\nbefore engage (2 s): {s['setpoints']:.0f} setpoints, {s['commands']:.0f} commands")
            obs.trigger("/px4_bridge/engage")
            obs.run_px4_to(3.0, procs)
            s = obs.last()
            assert s["nav_state"] == 14 and s["arming_state"] == ARMING_STATE_ARMED, s
            assert s["commands"] == 2 and s["rejected_mode_switches"] == 0 and s["acks"] == 2, s
            # switched at the first setpoint tick after the call (the run was paused at 2 s)
            assert 2.0 - 1e-9 <= s["offboard_since_t"] <= 2.0 + 1.0 / RATE_HZ, s
            engage_yaw = s["sp_yaw"]
            # -- take-off to 2 m and hover, flown by the controller through the bridge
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
            obs.run_px4_to(PILOT_S[0], procs)
            level, _, d = obs.last_bridge_diag()
            assert level == 0 and d["px4_timesync"] == "True" and d["engaged"] == "True", d
            # -- a pilot switches to position mode and climbs 0.5 m; then hands back
            obs.run_px4_to(STEP_S, procs)
            obs.publish_setpoint(3.0)
            obs.run_px4_to(STOP_S, procs)
            a = obs.px4()
            t, z = a[:, COL["t"]], a[:, COL["z"]]
            hover = z[(t > 8.0) & (t <= PILOT_S[0])]
            back = z[(t > PILOT_S[1] + 2.5) & (t <= STEP_S)]
            after = z[t > STEP_S]
            overshoot = (after.max() - 3.0) / 1.0
            late = np.abs(z[(t >= STEP_S + 5.0) & (t <= STOP_S)] - 3.0)
            print(
                f"PX4 bridge lockstep: hover 2 m mean {hover.mean():.3f} m, max |e| {np.abs(hover - 2).max():.3f} m; "
                f"1 m step overshoot {overshoot * 100:.1f} %, max |e| from 5 s after the step {late.max() * 100:.1f} cm"
            )
            # targets 10 cm, 10 %, 10 cm; measured 7.5 cm (mean 1.974 m: PX4's estimate, not the truth, is
            # what the loop holds), 0.2 %, 0.5 cm in each of 3 runs (lockstep: the same flight under any load)
            assert np.abs(hover - 2.0).max() < 0.08
            assert overshoot <= 0.005 and late.max() <= 0.008
            # the pilot's stretch: PX4 in POSCTL, px4/state not engaged, the controller's integrator still
            t_st, cs = obs.states()
            pilot = (t_st > PILOT_S[0] + 0.05) & (t_st < PILOT_S[1] - 0.01)
            x_i = cs[pilot, 3]
            nav = a[(t > PILOT_S[0] + 0.01) & (t < PILOT_S[1] - 0.01), COL["nav_state"]]
            assert np.all(nav == NAVIGATION_STATE_POSCTL) and np.ptp(x_i) < 1e-9, (nav, np.ptp(x_i))
            with obs._px4_lock:
                ps = np.array([(tt, *dd) for tt, dd in obs.px4_state])
            # PX4's land detector in px4/state: landed before the take-off, airborne in hover
            assert np.all(ps[(ps[:, 0] > 0.5) & (ps[:, 0] < 2.0), 3] == 1.0)
            assert np.all(ps[(ps[:, 0] > 8.0) & (ps[:, 0] < PILOT_S[0]), 3] == 0.0)
            in_pilot = (ps[:, 0] > PILOT_S[0] + 0.05) & (ps[:, 0] < PILOT_S[1] - 0.01)
            assert np.all(ps[in_pilot, 1] == 0.0) and np.all(np.isnan(ps[in_pilot, 5]))  # PX4's thrust unknown
            # the hand-back: PX4's last thrust of its own against the first the bridge's stream makes it fly
            tc = a[:, COL["tc"]]
            i = int(np.searchsorted(t, PILOT_S[1]))
            own, flown = tc[i - 2], tc[i + 1 : i + 201]
            first = float(abs(flown[0] - own))
            step = float(np.abs(flown - own).max())
            z_pilot = z[(t > PILOT_S[1] - 0.05) & (t <= PILOT_S[1])].mean()
            print(
                f"pilot's stretch: climbed to {z_pilot:.3f} m, integrator still (spread {np.ptp(x_i):.1e}), "
                f"hand-back thrust {own:.4f} -> first step {first:.4f}, largest change in 0.2 s {step:.4f} (the law "
                f"descending to 2 m), back at 2 m: mean "
                f"{back.mean():.3f} m"
            )
            assert z_pilot == pytest.approx(2.5, abs=0.08)
            # the law's descent to 2 m changes the thrust by 0.112 in its first 0.2 s (PX4's estimate is a
            # precise source: its schedule class flies the stiff position loop, q_z 30; 0.09 before)
            assert first < 0.02 and step < 0.12 and np.abs(back - 2.0).max() < 0.1
            # the yaw: latched when PX4 flies the setpoints, so the disturbance is held off; re-latched at the
            # hand-back (the vehicle's yaw then)
            yaw, sp_yaw = a[:, COL["yaw"]], a[:, COL["sp_yaw"]]
            first = (t > 3.0) & (t < PILOT_S[0])
            second = (t > PILOT_S[1] + 0.05) & (t <= STOP_S)
            assert np.ptp(sp_yaw[first]) < 1e-9 and np.ptp(sp_yaw[second]) < 1e-9
            assert sp_yaw[first][0] == pytest.approx(engage_yaw, abs=1e-9)
            yaw_err = max(np.abs(yaw[first] - sp_yaw[first]).max(), np.abs(yaw[second] - sp_yaw[second]).max())
            print(f"yaw: setpoint latched, vehicle within {yaw_err:.4f} rad of it (disturbance {YAW_DRIFT} rad/s)")
            assert yaw_err < 0.02  # the yaw loop's steady error 0.05 rad/s x 0.2 s = 0.01 rad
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
            bridge_log = next(p for p in procs.procs if p.name == "bridge").log_text()
            assert "no thrust_cmd within" not in bridge_log, bridge_log  # no tick went on without its command
            # -- thrust_cmd stops: the bridge stops its setpoints within the timeout, PX4 keeps flying the last
            # one until COM_OF_LOSS_T, then fails safe (COM_OBL_RC_ACT land here)
            ctl.stop()
            procs.procs.remove(ctl)  # stopped on purpose: the harness treats a dead node as a failure
            n_before = obs.last()["setpoints"]
            obs.run_px4_to(STOP_S + THRUST_TIMEOUT_S + OFFBOARD_LOSS_S + 0.3, procs)
            a = obs.px4()
            t = a[:, COL["t"]]
            s = obs.last()
            last_sp = s["last_setpoint_t"]
            sent_after = s["setpoints"] - n_before
            switched = t[a[:, COL["nav_state"]] == NAVIGATION_STATE_AUTO_LAND].min()
            flying = a[(t > STOP_S) & (t < switched - 0.01), COL["tc"]]
            print(
                f"thrust_cmd stopped at {STOP_S:.3f} s: last setpoint {last_sp:.3f} s, {sent_after:.0f} sent after; "
                f"PX4 flew the last setpoint ({flying.min():.3f}..{flying.max():.3f}) until its failsafe at "
                f"{switched:.3f} s: {switched - STOP_S:.3f} s after the controller's last command"
            )
            assert STOP_S - 1e-9 <= last_sp <= STOP_S + THRUST_TIMEOUT_S + 1.0 / RATE_HZ + 1e-6, s
            assert s["nav_state"] == NAVIGATION_STATE_AUTO_LAND, s
            assert switched <= last_sp + OFFBOARD_LOSS_S + 0.02
            assert flying.min() > 0.2  # not cut: PX4 keeps flying the last attitude setpoint
            assert bridge_alive(procs)
    finally:
        obs.close()


@pytest.mark.slow
@pytest.mark.parametrize(
    ("action", "nav_state"),
    [
        ("stop_stream", NAVIGATION_STATE_POSCTL),
        ("hold", NAVIGATION_STATE_AUTO_LOITER),
        ("land", NAVIGATION_STATE_AUTO_LAND),
    ],
)
def test_on_thrust_loss_time_to_px4s_failsafe(
    tmp_path: Path, px4_environment: dict[str, str], action: str, nav_state: int
) -> None:
    """Issue 27, item 4: from the controller's last command to PX4's failsafe mode, per on_thrust_loss
    (PX4's COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT position mode)."""
    stop_at = 1.5
    obs = Px4Observer()
    try:
        with ProcessSet(log_dir(tmp_path), env=px4_environment) as procs:
            start_stand_in(procs, {}, {"engage_on_start": True, "on_thrust_loss": action}, stop_at)
            obs.run_px4_to(stop_at, procs)
            assert obs.last()["nav_state"] == 14 and obs.last()["arming_state"] == ARMING_STATE_ARMED
            obs.run_px4_to(stop_at + 1.6, procs)
            a = obs.px4()
            t, nav = a[:, COL["t"]], a[:, COL["nav_state"]]
            switched = t[(t > stop_at) & (nav != 14)].min()
            delay = switched - (stop_at - 0.001)  # the stand-in answered every clock before stop_at
            print(f"\non_thrust_loss {action}: PX4 in nav_state {nav[-1]:.0f} {delay:.3f} s after the last command")
            assert nav[-1] == nav_state
            expected = THRUST_TIMEOUT_S + (OFFBOARD_LOSS_S if action == "stop_stream" else 0.0)
            assert expected <= delay <= expected + 0.03
    finally:
        obs.close()


@pytest.mark.slow
def test_a_refused_arm_is_reported_with_px4s_result(tmp_path: Path, px4_environment: dict[str, str]) -> None:
    """Issue 27, item 7: ~/engage replies with PX4's refusal (vehicle_command_ack: TEMPORARILY_REJECTED);
    a target_system PX4 does not answer to is an error of the diagnostics (issue 27, item 10)."""
    obs = Px4Observer()
    try:
        with ProcessSet(log_dir(tmp_path), env=px4_environment) as procs:
            start_stand_in(procs, {"refuse_arming": True}, {"service_wait_s": 30.0, "diagnostics_rate_hz": 10.0}, 1e9)
            obs.run_px4_to(1.5, procs)
            fut = obs.trigger_async("/px4_bridge/engage")
            time.sleep(0.2)  # the request is in before the clock goes on
            obs.run_px4_to(2.5, procs)
            res = obs.result(fut)
            print(f"\n~/engage replied: success {res.success}, {res.message!r}")
            assert not res.success and res.message == (
                "PX4 refused COMPONENT_ARM_DISARM: TEMPORARILY_REJECTED (result 1)"
            )
            s = obs.last()
            assert s["arming_state"] == ARMING_STATE_DISARMED and s["acks"] == 2
            level, text, d = obs.last_bridge_diag()
            assert d["refusals"] == "1" and "TEMPORARILY_REJECTED" in d["last_refusal"], d
            assert "last refusal" in text
            # a bridge addressing another system: PX4 ignores its commands; the diagnostics say why
            assert obs.set_params("px4_bridge", {"target_system": 7})[0][0]
            obs.run_px4_to(3.0, procs)
            level, text, d = obs.last_bridge_diag()
            assert level == 2 and "system id 1, target_system is 7" in text, (level, text)
    finally:
        obs.close()


@pytest.mark.realtime
def test_bridge_real_time_stops_streaming_without_thrust_cmd(tmp_path: Path, px4_environment: dict[str, str]) -> None:
    """The timer path (no lockstep): stream while thrust_cmd and PX4's attitude and local position are
    fresh, stop after thrust_cmd goes quiet, and report PX4's topics going stale as an error."""
    from std_msgs.msg import Float64

    from altitude_lqg.nodes.common import reliable_qos

    obs = Px4Observer()
    pub = obs.node.create_publisher(Float64, "thrust_cmd", reliable_qos())
    try:
        with ProcessSet(log_dir(tmp_path), env=px4_environment) as procs:
            bridge = procs.start("bridge", node_argv(BRIDGE_MODULE, {"diagnostics_rate_hz": 20.0}))
            assert bridge.wait_for_log("px4_bridge at 100 Hz", 60), bridge.log_text()

            def wait_for(pred, what: str, publish: bool, timeout_s: float = 30.0) -> tuple[int, str, dict[str, str]]:
                deadline = time.monotonic() + timeout_s
                while time.monotonic() < deadline:
                    if obs.bridge_diag and pred(*obs.bridge_diag[-1]):
                        return obs.bridge_diag[-1]
                    if publish:
                        pub.publish(Float64(data=0.4))
                    time.sleep(0.01)
                raise AssertionError(f"{what}; last diagnostics {obs.bridge_diag[-1:]}\n{logs(procs)}")

            # thrust_cmd without PX4's attitude: the yaw is unknown, so nothing goes to PX4
            wait_for(lambda lv, m, d: int(d["altitude"]) == 0 and len(obs.bridge_diag) > 10, "no diagnostics", True)
            assert obs.bridge_diag[-1][2]["streaming"] == "False" and obs.bridge_diag[-1][2]["setpoints"] == "0"
            px4 = procs.start("px4_stand_in", [sys.executable, "-c", PX4_PUBLISHER])
            wait_for(lambda lv, m, d: d["streaming"] == "True" and int(d["setpoints"]) > 50, "never streamed", True)
            _, _, d = wait_for(lambda lv, m, d: d["streaming"] == "False", "kept streaming without thrust_cmd", False)
            n = int(d["setpoints"])
            time.sleep(1.0)
            assert int(obs.bridge_diag[-1][2]["setpoints"]) == n and obs.bridge_diag[-1][2]["thrust_timeouts"] == "1"
            assert d["commands"] == "0" and d["engaged"] == "False"
            # parameters in flight: validated with a reason, topics and rates read-only
            res = obs.set_params("px4_bridge", {"thrust_model_factor": 1.5})
            assert not res[0][0] and "thrust_model_factor" in res[0][1], res
            assert not obs.set_params("px4_bridge", {"rate_hz": 50.0})[0][0]
            res = obs.set_params("px4_bridge", {"thrust_model_factor": 0.25, "thrust_timeout_s": 0.5})
            assert res == [(True, "")] * 2, res
            assert bridge.wait_for_log("parameters set: thrust_timeout_s", 10), bridge.log_text()
            # PX4 goes quiet: its local position and attitude stale, an error (no vehicle_status yet: not one)
            px4.stop()
            procs.procs.remove(px4)
            _level, text, d = wait_for(lambda lv, m, d: lv == 2, "stale PX4 topics not reported", False)
            assert "vehicle_attitude" in text and "vehicle_local_position" in text, text
            assert d["vehicle_local_position.stale_events"] == "1", d
    finally:
        obs.close()


# PX4's vehicle_attitude (yaw 0.3 rad) and vehicle_local_position at 50 Hz, as a process of its own (px4_msgs)
PX4_PUBLISHER = """
import math, rclpy
from px4_msgs.msg import VehicleAttitude, VehicleLocalPosition
from altitude_lqg.nodes.px4_bridge_node import px4_out_qos
rclpy.init()
node = rclpy.create_node("px4_stand_in")
att = node.create_publisher(VehicleAttitude, "/fmu/out/vehicle_attitude", px4_out_qos())
pos = node.create_publisher(VehicleLocalPosition, "/fmu/out/vehicle_local_position_v1", px4_out_qos())
q = [math.cos(0.15), 0.0, 0.0, math.sin(0.15)]
def tick():
    att.publish(VehicleAttitude(timestamp=1, q=q))
    pos.publish(VehicleLocalPosition(timestamp=1, timestamp_sample=1, z_valid=True, z=0.0, epv=0.01))
node.create_timer(0.02, tick)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


def bridge_alive(procs: ProcessSet) -> bool:
    return all(p.alive() for p in procs.procs if p.name in ("bridge", "fake_px4"))


@pytest.mark.slow
def test_horizontal_hold_against_a_horizontal_force(tmp_path: Path, px4_environment: dict[str, str]) -> None:
    """The horizontal hold; with UXRCE_DDS_SYNCT off (PX4's stamps since its boot, mapped by reception
    time: issue 27, item 9), PX4's THR_MDL_FAC wrong (0 on motors of curvature 0.3) and not corrected
    (thrust_model_factor 0: the controller's learnt trim absorbs it, issue 27, item 1), and PX4's z
    turning invalid (the altitude stale: the stream stops)."""
    force = np.array([0.4, -0.3])  # N, from 4 s
    kp = 0.8
    obs = Px4Observer()
    try:
        with ProcessSet(log_dir(tmp_path), env=px4_environment) as procs:
            start_flight(
                procs,
                fake={
                    "horizontal_force_n": force.tolist(),
                    "disturbance_start_s": 4.0,
                    "z_invalid_from_s": 20.0,
                    "timesync": False,
                    "thr_mdl_fac": 0.0,
                },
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
            hover = z[t > 10.0]
            print(f"THR_MDL_FAC wrong, not corrected: hover mean {hover.mean():.3f} m, max |e| "
                  f"{np.abs(hover - 2.0).max():.3f} m")
            assert np.abs(hover - 2.0).max() < 0.1  # the tilt keeps its vertical share
            _, _, d = obs.last_bridge_diag()
            assert d["px4_timesync"] == "False" and "no PX4 timesync_status" in d["px4_clock"], d
            # boot-time stamps mapped exactly (no transport delay in lockstep): the sample grid, 5 ms old
            with obs._px4_lock:
                alt = np.array(obs.altitude)
            sample_t = alt[alt[:, 0] > 0.01, 0] + 0.005
            assert np.abs(sample_t - np.round(sample_t / 0.02) * 0.02).max() < 2e-6
            # PX4's z turns invalid at 20 s: no altitude for the controller, the stream stops
            obs.run_px4_to(20.5, procs)
            with obs._px4_lock:
                stamps = np.array([a[0] for a in obs.altitude])
            assert stamps.max() == pytest.approx(19.975, abs=1e-6) and len(stamps) >= 995
            last_sp = obs.last()["last_setpoint_t"]
            assert 20.0 < last_sp <= 19.98 + 0.1 + 0.011, last_sp  # local_position_timeout_s after the last sample
            level, text, _ = obs.last_bridge_diag()
            assert level == 2 and "vehicle_local_position" in text, text
    finally:
        obs.close()


@pytest.mark.slow
def test_two_vehicles_side_by_side(tmp_path: Path, px4_environment: dict[str, str]) -> None:
    """Issue 27, item 10: two fake PX4s (px4_1 and px4_2, system ids 2 and 3, each its own lockstep clock),
    two bridges and two controllers in namespaces uav1 and uav2; each flies its own vehicle. uav1 has
    THR_MDL_FAC right (0.3 on motors of curvature 0.3), uav2 wrong (0) with the bridge's
    thrust_model_factor at the residual 0.3 that identify finds (issue 27, item 1)."""
    vehicles = {"uav1": ("px4_1", 2, 2.0, 0.3, 0.0), "uav2": ("px4_2", 3, 1.5, 0.0, 0.3)}
    observers = {ns: Px4Observer(f"/{ns}", clock_topic=f"/{ns}/clock") for ns in vehicles}
    try:
        with ProcessSet(log_dir(tmp_path), env=px4_environment) as procs:
            for ns, (px4_ns, sys_id, _, thr_mdl_fac, residual) in vehicles.items():
                ack = f"/{ns}/px4_bridge/lockstep_ack"
                fake = {"px4_namespace": px4_ns, "system_id": sys_id, "clock_topic": f"/{ns}/clock",
                        "lockstep_ack_topic": ack, "seed": sys_id, "thr_mdl_fac": thr_mdl_fac}
                procs.start(f"fake_{ns}", node_argv_path(FAKE, fake, ns=f"/{ns}"))
                bridge = {"lockstep": True, "px4_namespace": px4_ns, "target_system": sys_id,
                          "clock_topic": f"/{ns}/clock", "engage_on_start": True, "thrust_model_factor": residual}
                procs.start(f"bridge_{ns}", node_argv(BRIDGE_MODULE, bridge, ns=f"/{ns}"))
                ctl = {"lockstep": True, "use_sim_time": True, "sensor_source": "px4", "source_priority": ["px4"]}
                procs.start(f"ctl_{ns}", node_argv(CTL_MODULE, ctl, ns=f"/{ns}",
                                                   remap={"/clock": f"/{ns}/px4_bridge/clock"}))
            for ns, obs in observers.items():
                obs.run_px4_to(1.5, procs)
                obs.publish_setpoint(vehicles[ns][2])
            for obs in observers.values():  # each lockstep runs on its own; both are released at once
                obs.set_params("fake_px4", {"pause_at_s": 9.0})
            for ns, obs in observers.items():
                obs.wait_until(lambda obs=obs: obs.paused_at(9.0), f"{ns} did not reach 9 s", 300.0)
            for ns, obs in observers.items():
                time.sleep(0.2)
                a = obs.px4()
                t, z = a[:, COL["t"]], a[:, COL["z"]]
                s = obs.last()
                hover = z[t > 7.0]
                print(f"\n{ns}: nav_state {s['nav_state']:.0f}, hover {hover.mean():.3f} m (setpoint "
                      f"{vehicles[ns][2]}, THR_MDL_FAC {vehicles[ns][3]}, thrust_model_factor {vehicles[ns][4]}), "
                      f"{s['commands']:.0f} commands, {s['ignored_commands']:.0f} ignored")
                assert s["nav_state"] == 14 and s["arming_state"] == ARMING_STATE_ARMED
                assert s["ignored_commands"] == 0 and s["commands"] == 2
                assert np.abs(hover - vehicles[ns][2]).max() < 0.1
    finally:
        for obs in observers.values():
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
