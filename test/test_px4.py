"""altitude_lqg.px4.bridge and px4_lockstep without ROS: thrust curve, attitude, PX4 clock mapping, resets, local
position input, hold, offboard handshake, lockstep relay."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from altitude_lqg.core.errors import UserError
from altitude_lqg.px4.bridge import (
    ARMING_STATE_ARMED,
    ARMING_STATE_DISARMED,
    BRIDGE_PARAMETERS,
    NAVIGATION_STATE_OFFBOARD,
    VEHICLE_CMD_COMPONENT_ARM_DISARM,
    VEHICLE_CMD_DO_SET_MODE,
    AltitudeTracker,
    BridgeConfig,
    HorizontalHold,
    LocalPositionInput,
    attitude_setpoint,
    body_z_in_ned,
    check_thrust_model_factor,
    inverse_thrust_curve,
    level_quaternion,
    quaternion_from_euler,
    thrust_curve,
    tilt_cosine,
    yaw_of,
)
from altitude_lqg.px4.clock import Px4ClockMapper
from altitude_lqg.px4.link import LinkConfig, OffboardLink, YawLatch
from altitude_lqg.px4.lockstep import MAX_START_RESENDS, LockstepRelay, Watchdog


@pytest.mark.parametrize("f", [0.0, 1e-12, 0.3, 0.7, 1.0])
def test_inverse_thrust_curve_round_trips(f: float) -> None:
    u = np.linspace(0.0, 1.0, 101)
    c = np.array([inverse_thrust_curve(x, f) for x in u])
    back = np.array([thrust_curve(x, f) for x in c])
    np.testing.assert_allclose(back, u, atol=1e-12)
    assert np.all((c >= 0) & (c <= 1)) and np.all(np.diff(c) > 0)


def test_thrust_curve_bends_as_thr_mdl_fac_says() -> None:
    # f = 0.3 at hover thrust fraction 0.383 (the paper's trim): PX4 must be commanded more than 0.383
    c = inverse_thrust_curve(0.383, 0.3)
    assert c == pytest.approx((-0.7 + math.sqrt(0.49 + 4 * 0.3 * 0.383)) / 0.6, rel=1e-12)
    assert c > 0.383
    assert thrust_curve(0.5, 0.3) == pytest.approx(0.7 * 0.5 + 0.3 * 0.25)


def test_inverse_thrust_curve_limits_bad_commands() -> None:
    assert inverse_thrust_curve(math.nan, 0.3) == 0.0
    assert inverse_thrust_curve(-0.2, 0.3) == 0.0
    assert inverse_thrust_curve(1.7, 0.3) == pytest.approx(1.0)
    for bad in (-0.1, 1.5, math.nan, math.inf):
        with pytest.raises(UserError):
            check_thrust_model_factor(bad)


def test_quaternions_yaw_tilt_and_body_axis() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        roll, pitch, yaw = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-math.pi, math.pi)
        q = quaternion_from_euler(roll, pitch, yaw)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        assert yaw_of(q) == pytest.approx(yaw, abs=1e-12)
        assert tilt_cosine(q) == pytest.approx(math.cos(roll) * math.cos(pitch), abs=1e-12)
        # against the rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll), third column
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        col = (cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr)
        np.testing.assert_allclose(body_z_in_ned(q), col, atol=1e-12)
    q = level_quaternion(1.2)
    assert yaw_of(q) == pytest.approx(1.2) and tilt_cosine(q) == pytest.approx(1.0)
    assert q[1] == 0.0 and q[2] == 0.0


def test_clock_mapper_takes_the_smallest_delay_and_restarts_on_reboot() -> None:
    """UXRCE_DDS_SYNCT off: PX4's stamps count from its boot; mapped with the smallest reception offset."""
    rng = np.random.default_rng(1)
    offset = 1000.25  # ROS time - PX4 time [s]
    m = Px4ClockMapper(window=100)
    assert not m.ready and m.to_px4_us(5.0) == 0
    for k in range(300):
        px4_us = 5_000_000 + 10_000 * k
        delay = 0.0005 + rng.exponential(0.002)
        m.observe(px4_us, px4_us * 1e-6 + offset + delay)
    assert m.offset_s == pytest.approx(offset + 0.0005, abs=1e-4)
    # the constant part of the delay (0.5 ms) stays in the mapping: without PX4's timesync nothing tells it
    assert m.to_ros(7_000_000) == pytest.approx(7.0 + offset + 0.0005, abs=1e-4)
    assert m.to_px4_us(7.0 + offset + 0.0005) == pytest.approx(7_000_000, abs=100)
    assert not m.synced(8.0 + offset) and "no PX4 timesync_status" in m.describe(8.0 + offset)
    # PX4 reboots: its clock starts again near 0 and the offset is re-learnt at once
    m.observe(200_000, 2000.0)
    assert m.resets == 1 and m.offset_s == pytest.approx(2000.0 - 0.2)


def test_clock_mapper_uses_synchronised_stamps_as_they_are() -> None:
    """Issue 27, item 9: UXRCE_DDS_SYNCT on: PX4's stamps are already the agent's clock (ROS time), with
    the transport delay removed by PX4's timesync; the minimum offset would add its constant part back."""
    rng = np.random.default_rng(2)
    synced, mapped = Px4ClockMapper(), Px4ClockMapper()
    errors = {"synced": [], "mapped": []}
    for k in range(400):
        t_sample = 100.0 + 0.02 * k  # ROS time of the sample
        stamp_us = round(t_sample * 1e6) + 150  # PX4's residual timesync error: 150 us
        received = t_sample + 0.003 + rng.exponential(0.001)  # 3 ms of transport (serial link), at least
        if k % 5 == 0:
            synced.on_timesync(received)  # timesync_status at 10 Hz
        for name, m in (("synced", synced), ("mapped", mapped)):
            m.observe(stamp_us, received)
            if k > 50:
                errors[name].append(m.to_ros(stamp_us) - t_sample)
    assert synced.synced(received) and "timesync on" in synced.describe(received)
    assert np.max(np.abs(errors["synced"])) < 2e-4  # PX4's own 150 us
    assert np.min(errors["mapped"]) > 2.5e-3  # the constant 3 ms of delay stays in
    # timesync_status stops (PX4 restarted without it): back to the mapping by reception
    assert not synced.synced(received + 2.0)
    # synchronised to another clock (the agent's system time, the bridge on use_sim_time): mapped
    sim = Px4ClockMapper()
    sim.on_timesync(5.0)
    sim.observe(1_765_000_000_000_000, 5.001)
    assert not sim.synced(5.001) and "another clock" in sim.describe(5.001)
    assert sim.to_ros(1_765_000_000_000_000) == pytest.approx(5.001)


def test_clock_mapper_follows_a_step_of_the_offset() -> None:
    """A clock that steps back by less than a reboot (PX4 re-synchronised, the agent restarted) is followed
    within step_samples messages, not after the window has emptied of the old offsets."""
    m = Px4ClockMapper(window=200, step_s=0.05, step_samples=10)
    for k in range(200):
        m.observe(1_000_000 + 20_000 * k, 50.0 + 0.02 * k)
    assert m.offset_s == pytest.approx(49.0)
    for k in range(200, 215):  # PX4's stamps are now 0.3 s behind
        m.observe(1_000_000 + 20_000 * k - 300_000, 50.0 + 0.02 * k)
    assert m.steps == 1 and m.offset_s == pytest.approx(49.3)


def test_altitude_tracker_undoes_vertical_resets() -> None:
    track = AltitudeTracker()
    assert track(-2.0, 0, 0.0) == pytest.approx(2.0)
    # EKF reset: z jumps by delta_z = +0.7, the counter moves on; the altitude stays continuous
    assert track(-2.0 + 0.7, 1, 0.7) == pytest.approx(2.0)
    assert track(-2.5 + 0.7, 1, 0.7) == pytest.approx(2.5)  # the same counter: no second shift
    assert track(-2.5 + 0.7 - 0.2, 2, -0.2) == pytest.approx(2.5)
    assert track.resets == 2


def _local_position(**kw: object) -> SimpleNamespace:
    fields = dict(x=1.0, y=2.0, vx=0.1, vy=0.2, z=-3.0, xy_valid=True, v_xy_valid=True, z_valid=True,
                  timestamp=2_000_000, timestamp_sample=1_990_000, z_reset_counter=0, delta_z=0.0, epv=0.2)
    return SimpleNamespace(**{**fields, **kw})


def test_local_position_gives_altitude_up_stamped_at_the_sample_in_ros_time() -> None:
    pos = LocalPositionInput()
    assert pos.horizontal(_local_position()) == (1.0, 2.0, 0.1, 0.2)
    assert pos.horizontal(_local_position(v_xy_valid=False)) is None
    s = pos.sample(_local_position(), now_s=100.005)  # received 5 ms after PX4's timestamp 2.0 s
    assert s is not None and s.altitude_m == 3.0 and math.isclose(s.variance_m2, 0.04)
    assert math.isclose(s.stamp_s, 100.005 - 0.01, abs_tol=1e-9)  # the sample is 10 ms older than the stamp
    # a height reset of +0.5 m: the altitude stays continuous
    s = pos.sample(_local_position(z=-3.5, z_reset_counter=1, delta_z=-0.5, epv=math.nan), now_s=100.015)
    assert s is not None and s.altitude_m == 3.0 and s.variance_m2 == 0.0 and pos.altitude.resets == 1
    assert pos.sample(_local_position(z_valid=False), now_s=100.02) is None
    assert pos.sample(_local_position(z=math.nan), now_s=100.02) is None


def test_attitude_setpoint_is_level_without_hold_and_keeps_the_vertical_thrust_with_it() -> None:
    q, c = attitude_setpoint(0.5, 0.3, (1.0, 0.0, 0.0, 0.0), None, 0.3)
    assert q == level_quaternion(0.3) and math.isclose(thrust_curve(c, 0.3), 0.5)
    hold = HorizontalHold(kp=0.5, kd=1.2)
    hold.ref = (0.0, 0.0)
    q, c = attitude_setpoint(0.5, 0.3, (1.0, 0.0, 0.0, 0.0), hold, 0.3)
    assert tilt_cosine(q) < 1.0 and math.isclose(yaw_of(q), 0.3, abs_tol=1e-9)
    np.testing.assert_allclose(thrust_curve(c, 0.3) * tilt_cosine(q), 0.5, rtol=1e-12)
    assert attitude_setpoint(0.5, 0.3, None, hold, 0.3)[0] == level_quaternion(0.3)  # no position: level


def test_lockstep_relay_waits_for_the_controller_and_for_each_answer() -> None:
    relay = LockstepRelay(wait_s=3.0)
    ready = [False]
    assert not relay.on_clock(lambda: ready[0])  # no controller: the clock waits
    assert relay.watchdog(0.0, lambda: ready[0]) is Watchdog.NOTHING
    ready[0] = True
    assert relay.watchdog(0.1, lambda: ready[0]) is Watchdog.RELAY
    assert not relay.relayed(0.1) and relay.tick_open
    assert relay.on_thrust(0.2)  # its answer finishes the tick
    relay.close()
    # after a stall two clocks are unanswered: the tick waits for both answers, with a fresh deadline
    relay.relayed(1.0)
    relay.close()  # the simulator's next clock finished the tick early
    assert relay.on_clock(lambda: False)  # started: no longer asks for the controller
    relay.relayed(1.1)
    assert relay.outstanding == 2
    assert not relay.on_thrust(1.5) and relay.awaiting_until_s == 4.5
    assert relay.on_thrust(1.6)


def test_lockstep_relay_resends_the_first_clock_until_the_controller_answers() -> None:
    relay = LockstepRelay(wait_s=3.0)
    relay.on_clock(lambda: True)
    relay.relayed(0.0)
    assert relay.watchdog(3.1, lambda: True) is Watchdog.RESEND
    assert relay.on_thrust(3.2)  # the answer to the repeated clock finishes the tick
    relay.close()
    relay.relayed(4.0)
    assert relay.watchdog(7.1, lambda: True) is Watchdog.TIMEOUT  # answered once: a later silence ticks on


def test_lockstep_relay_ticks_on_without_an_absent_controller_until_it_answers() -> None:
    relay = LockstepRelay(wait_s=3.0)
    relay.on_clock(lambda: True)
    relay.relayed(0.0)
    assert relay.watchdog(2.9, lambda: True) is Watchdog.NOTHING
    # never answered yet: the first clock is sent again (an answer lost to a half-matched writer)
    t = 3.1
    for _ in range(MAX_START_RESENDS):
        assert relay.watchdog(t, lambda: True) is Watchdog.RESEND and relay.outstanding == 1
        t += 3.1
    assert relay.watchdog(t, lambda: True) is Watchdog.TIMEOUT and relay.outstanding == 0
    relay.close()
    assert relay.relayed(t + 0.1)  # the controller is absent: the next tick finishes at once
    relay.close()
    assert not relay.on_thrust(4.0) and not relay.thrust_absent  # it is back: ticks wait for it again
    assert not relay.relayed(4.1)


def test_horizontal_hold_tilts_against_the_offset_at_any_yaw() -> None:
    for yaw in (0.0, 0.6, -2.5):
        hold = HorizontalHold(kp=1.0, kd=0.0, max_tilt_rad=math.radians(30))
        hold.attitude(0.0, 0.0, 0.0, 0.0, yaw)  # holds the origin
        roll, pitch = hold.attitude(1.0, 0.0, 0.0, 0.0, yaw)  # 1 m north of it: accelerate south
        q = quaternion_from_euler(roll, pitch, yaw)
        thrust_dir = -np.array(body_z_in_ned(q))
        # thrust T along thrust_dir with its vertical share balancing g: a = g thrust_dir / -thrust_dir[2]
        assert 9.81 * thrust_dir[0] / -thrust_dir[2] == pytest.approx(-1.0, rel=1e-9)  # a_north = -kp * 1 m
        assert abs(thrust_dir[1]) < 1e-9
    hold = HorizontalHold(kp=10.0, kd=0.0, max_tilt_rad=math.radians(5))
    hold.attitude(0.0, 0.0, 0.0, 0.0, 0.0)
    roll, pitch = hold.attitude(0.0, 50.0, 0.0, 0.0, 0.0)
    assert roll == pytest.approx(-math.radians(5)) and pitch == 0.0


def link_at(warmup_s: float = 1.0, **kw: object) -> OffboardLink:
    return OffboardLink(LinkConfig(thrust_timeout_s=0.2, warmup_s=warmup_s, retry_s=0.5, max_retries=3, **kw))


def run(
    link: OffboardLink,
    t0: float,
    t1: float,
    dt: float = 0.01,
    thrust: bool = True,
    px4: bool = True,
    status: tuple[int, int] | None = None,
) -> list[tuple[float, int]]:
    """Step the link from t0 to t1; ``px4``: PX4's attitude and local position arrive every step;
    ``status``: PX4's (nav_state, arming_state) arrives every step too."""
    sent = []
    for k in range(round((t1 - t0) / dt)):
        t = t0 + k * dt
        if thrust:
            link.on_thrust(t)
        if px4:
            link.on_attitude(t)
            link.on_position(t)
        if status is not None:
            link.on_status(*status, t)
        stream, cmds = link.step(t)
        fresh_px4 = px4 or (link.fresh("vehicle_attitude", t) and link.fresh("vehicle_local_position", t))
        assert stream == ((thrust or t - link.last_thrust_s <= 0.2) and fresh_px4)
        sent += [(t, c.command) for c in cmds]
    return sent


def test_link_streams_but_never_engages_unasked() -> None:
    link = link_at()
    assert run(link, 0.0, 5.0) == []
    assert link.stream_since_s == 0.0


def test_link_engages_after_the_warmup_and_stops_retrying_once_engaged() -> None:
    link = link_at(warmup_s=1.0)
    run(link, 0.0, 0.3)
    link.request_engage()  # before the stream has warmed up: deferred
    sent = run(link, 0.3, 1.2)
    assert [c for _, c in sent] == [VEHICLE_CMD_DO_SET_MODE, VEHICLE_CMD_COMPONENT_ARM_DISARM]
    assert sent[0][0] == pytest.approx(1.0)
    # PX4 switched but did not arm yet: the retry sends the arm command only
    sent = run(link, 1.2, 1.6, status=(NAVIGATION_STATE_OFFBOARD, ARMING_STATE_DISARMED))
    assert [c for _, c in sent] == [VEHICLE_CMD_COMPONENT_ARM_DISARM]
    assert run(link, 1.6, 4.0, status=(NAVIGATION_STATE_OFFBOARD, ARMING_STATE_ARMED)) == []
    assert link.is_engaged(4.0) and not link.engage_requested
    assert link.outcomes[link.request_id] == (True, "PX4 in offboard and armed")


def test_link_gives_up_after_the_retries() -> None:
    link = link_at(warmup_s=0.1)
    link.request_engage()
    sent = run(link, 0.0, 5.0)
    assert len(sent) == 2 * 3 and not link.engage_requested
    assert any("giving up" in e for e in link.events)
    assert link.outcomes[1][0] is False and "after 3 tries" in link.outcomes[1][1]


def test_link_stops_streaming_on_thrust_timeout_and_cancels_a_pending_request() -> None:
    link = link_at(warmup_s=2.0)
    run(link, 0.0, 1.0)
    link.request_engage()
    last = link.last_thrust_s
    streaming = []
    for k in range(100):
        t = 1.0 + k * 0.01
        link.on_attitude(t)
        link.on_position(t)
        stream, cmds = link.step(t)
        assert cmds == []
        streaming.append((t, stream))
    stops = [t for t, s in streaming if not s]
    assert stops[0] == pytest.approx(last + 0.2, abs=0.011) and all(not s for t, s in streaming if t >= stops[0])
    assert not link.engage_requested and link.timeouts == 1
    assert link.outcomes[1][0] is False and "cancelled" in link.outcomes[1][1]
    # thrust_cmd returns: streaming again, but no engagement without a new request
    assert run(link, 3.0, 6.0) == [] and link.stream_since_s == 3.0


def test_link_disarms_on_request() -> None:
    link = link_at()
    link.on_status(NAVIGATION_STATE_OFFBOARD, ARMING_STATE_ARMED, 0.0)
    link.request_disarm()
    sent = run(link, 0.0, 0.3)
    assert [c for _, c in sent] == [VEHICLE_CMD_COMPONENT_ARM_DISARM]
    assert run(link, 0.3, 2.0, status=(NAVIGATION_STATE_OFFBOARD, ARMING_STATE_DISARMED)) == []
    assert link.outcomes[link.request_id] == (True, "PX4 disarmed")


def test_link_stale_px4_topics_stop_the_stream_and_are_errors() -> None:
    """Issue 27, item 5: stale attitude or local position stop the stream, stale status is not engaged."""
    link = link_at(status_timeout_s=1.0, attitude_timeout_s=0.1, local_position_timeout_s=0.1)
    run(link, 0.0, 2.0, status=(NAVIGATION_STATE_OFFBOARD, ARMING_STATE_ARMED))
    assert link.is_engaged(2.0) and link.status(2.0)[0] == 0
    # local position stops (PX4's estimator, or the link): the stream stops 0.1 s later, an error
    streams = []
    for k in range(30):
        t = 2.0 + k * 0.01
        link.on_thrust(t)
        link.on_attitude(t)
        link.on_status(NAVIGATION_STATE_OFFBOARD, ARMING_STATE_ARMED, t)
        streams.append((t, link.step(t)[0]))
    stopped = min(t for t, s in streams if not s)
    assert stopped == pytest.approx(2.0 + 0.1, abs=0.011)
    level, text = link.status(2.3)
    assert level == 2 and "vehicle_local_position" in text
    assert link.topics["vehicle_local_position"].stale_events == 1
    # PX4's status stops: not engaged after status_timeout_s, whatever its last message said
    assert link.is_engaged(2.9) and not link.is_engaged(3.31)
    assert not link.vehicle_state(3.31).engaged


def test_link_loss_actions_command_hold_or_land_at_once() -> None:
    """Issue 27, item 4: hold / land command that mode in the tick the stream stops; stop_stream sends nothing."""
    for action, sub_mode in (("stop_stream", None), ("hold", 3.0), ("land", 6.0)):
        link = link_at(on_thrust_loss=action)
        run(link, 0.0, 2.0, status=(NAVIGATION_STATE_OFFBOARD, ARMING_STATE_ARMED))
        sent: list[tuple[float, object]] = []
        for k in range(100):
            t = 2.0 + k * 0.01
            link.on_attitude(t)
            link.on_position(t)
            link.on_status(NAVIGATION_STATE_OFFBOARD, ARMING_STATE_ARMED, t)
            sent += [(t, c) for c in link.step(t)[1]]
        if sub_mode is None:
            assert sent == [] and link.losses == 1
            continue
        t_first, cmd = sent[0]
        assert t_first == pytest.approx(link.last_thrust_s + 0.2, abs=0.011)
        assert (cmd.command, cmd.param2, cmd.param3) == (VEHICLE_CMD_DO_SET_MODE, 4.0, sub_mode)
        assert len(sent) == 2  # retried after retry_s while PX4 has not switched
        link.on_status(4 if action == "hold" else 18, ARMING_STATE_ARMED, 3.1)
        assert link.step(3.6)[1] == [] and link.loss_pending is None


def test_link_reports_refusals_with_the_result_code() -> None:
    """Issue 27, item 7: a refused arm ends the engage request with PX4's result code."""
    link = link_at(warmup_s=0.1)
    link.request_engage()
    sent = run(link, 0.0, 0.2)
    assert VEHICLE_CMD_COMPONENT_ARM_DISARM in [c for _, c in sent]
    link.on_ack(VEHICLE_CMD_DO_SET_MODE, 0, 0.15)  # accepted: nothing to report
    assert link.refusals == 0
    link.on_ack(VEHICLE_CMD_COMPONENT_ARM_DISARM, 1, 0.15)
    assert link.refusals == 1 and not link.engage_requested
    assert link.outcomes[1] == (False, "PX4 refused COMPONENT_ARM_DISARM: TEMPORARILY_REJECTED (result 1)")
    assert "last refusal" in link.status(0.2)[1]
    link.on_ack(VEHICLE_CMD_COMPONENT_ARM_DISARM, 5, 0.2)  # in progress: not a refusal
    link.on_ack(511, 2, 0.2)  # a command this bridge never sent: not its answer
    assert link.refusals == 1


def test_yaw_latch_holds_the_yaw_it_had_when_px4_took_the_setpoints() -> None:
    """Issue 27, item 6: while engaged the setpoint's yaw is not re-read from the attitude."""
    latch = YawLatch("latch")
    assert latch.yaw(0.3, engaged=False) == 0.3 and latch.yaw(0.5, engaged=False) == 0.5  # follows before
    assert latch.yaw(0.5, engaged=True) == 0.5
    assert latch.yaw(0.9, engaged=True) == 0.5  # a yaw disturbance does not move the setpoint
    assert latch.yaw(1.1, engaged=False) == 1.1 and latch.yaw(1.2, engaged=True) == 1.2  # re-latched at re-entry
    fixed = YawLatch("fixed", math.radians(-90.0))
    assert fixed.yaw(0.4, engaged=True) == pytest.approx(-math.pi / 2) and fixed.yaw(2.0, engaged=False) < 0


def test_vehicle_state_tells_the_controller_what_px4_flies() -> None:
    link = link_at()
    run(link, 0.0, 1.0, status=(2, ARMING_STATE_DISARMED))
    s = link.vehicle_state(1.0)
    assert not s.engaged and s.thrust_flown == 0.0  # disarmed: the motors are off
    run(link, 1.0, 2.0, status=(2, ARMING_STATE_ARMED))
    s = link.vehicle_state(2.0)
    assert not s.engaged and s.armed and math.isnan(s.thrust_flown)  # PX4's own mode: its thrust is not known
    link.thrust_flown = 0.42
    run(link, 2.0, 2.5, status=(NAVIGATION_STATE_OFFBOARD, ARMING_STATE_ARMED))
    s = link.vehicle_state(2.5)
    assert s.engaged and s.thrust_flown == 0.42 and s.nav_state == NAVIGATION_STATE_OFFBOARD
    link.on_land_detected(True)
    assert link.vehicle_state(2.5).landed


def test_bridge_config_validates_every_parameter() -> None:
    defaults = {p.name: p.default for p in BRIDGE_PARAMETERS}
    cfg = BridgeConfig.from_values(defaults)
    assert cfg["rate_hz"] == 100.0 and cfg.link.thrust_timeout_s == 0.2
    assert cfg["attitude_setpoint_topic"] == "/fmu/in/vehicle_attitude_setpoint_v1"
    assert cfg["status_topic"] == "/fmu/out/vehicle_status_v4"
    assert not cfg["engage_on_start"] and not cfg["horizontal_hold"]  # nothing is armed or tilted by default
    for name, bad in [
        ("rate_hz", 5.0),
        ("thrust_model_factor", 1.5),
        ("thrust_timeout_s", math.nan),
        ("command_retries", 2.5),
        ("horizontal_hold", 1),
        ("status_topic", ""),
        ("hold_max_tilt_deg", 90.0),
    ]:
        with pytest.raises(UserError, match=name):
            BridgeConfig.from_values({**defaults, name: bad})
    with pytest.raises(UserError, match="unknown"):
        BridgeConfig.from_values({**defaults, "rate": 50.0})
    assert BridgeConfig.from_values({**defaults, "altitude_pose_topic": ""})["altitude_pose_topic"] == ""


def test_docs_list_every_bridge_parameter_with_its_default() -> None:
    from pathlib import Path

    doc = (Path(__file__).resolve().parent.parent / "docs" / "px4.md").read_text()
    for name, default in ((p.name, p.default) for p in BRIDGE_PARAMETERS):
        if isinstance(default, str):
            text = repr(default)
        else:
            text = str(default).lower() if isinstance(default, bool) else str(default)
        assert f"| `{name}` | `{text}` |" in doc, name


def test_px4_env_puts_the_built_subset_first_on_every_path(tmp_path) -> None:
    import os
    import sys

    from altitude_lqg.px4.env import px4_env, px4_msgs_built

    base = {"PYTHONPATH": "/x", "LD_LIBRARY_PATH": "/y", "AMENT_PREFIX_PATH": "/z", "OTHER": "1"}
    env = px4_env(base, prefix=tmp_path)
    py = f"python{sys.version_info.major}.{sys.version_info.minor}"
    assert env["PYTHONPATH"] == f"{tmp_path}/lib/{py}/site-packages{os.pathsep}/x"
    assert env["LD_LIBRARY_PATH"] == f"{tmp_path}/lib{os.pathsep}/y"
    assert env["AMENT_PREFIX_PATH"] == f"{tmp_path}{os.pathsep}/z" and env["OTHER"] == "1"
    assert px4_env({}, prefix=tmp_path)["AMENT_PREFIX_PATH"] == f"{tmp_path}{os.pathsep}{sys.prefix}"
    assert not px4_msgs_built(tmp_path)
