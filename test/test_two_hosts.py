"""Two hosts: ROS 2 over Fast DDS/UDP across a veth link between two network namespaces, with loss.

The test makes the namespaces itself (test/netns.py) and always removes them, also on
failure. It is skipped, with the reason, only where namespaces cannot be made (not root, no ``ip``) or,
for the loss cases, without ``iptables``; with ``CI=true`` (CI runs as root with iptables) a missing
prerequisite is a failure, not a skip.
Figures (round trip, drops, flight quality) are printed: run with ``-s`` to see them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
from netns import NetnsPair, NetnsUnavailable, loss_unavailable, why_unavailable
from two_hosts_flight import (
    DOMAIN_ID,
    PHASES,
    clean_latency_ms,
    fly,
    frame_offset_m,
    non_log_lines,
    phase_figures,
)

pytestmark = [pytest.mark.ros, pytest.mark.realtime]


PINGPONG = textwrap.dedent(
    '''
    """ping: publish (seq, send time) at 100 Hz and time the echoes; pong: echo everything back."""
    import sys, time
    import rclpy
    import rclpy.executors
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    role, duration = sys.argv[1], float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("two_hosts_" + role)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    rtts, seq = [], [0]
    if role == "pong":
        pub = node.create_publisher(Float64MultiArray, "ping_back", qos)
        node.create_subscription(Float64MultiArray, "ping", pub.publish, qos)
        end = time.monotonic() + duration
    else:
        pub = node.create_publisher(Float64MultiArray, "ping", qos)

        warm = [False]

        def echo(m):
            if m.data[0] < 0:
                warm[0] = True  # the warm-up ping came back
            else:
                rtts.append(time.monotonic() - m.data[1])

        node.create_subscription(Float64MultiArray, "ping_back", echo, qos)
        # discovery first (slow on a lossy link), so that the figures are the link's, not discovery's
        give_up = time.monotonic() + 90.0
        while not (pub.get_subscription_count() and node.count_publishers("ping_back")):
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.monotonic() > give_up:
                print("sent=0 echoes=0 p50_ms=nan p99_ms=nan discovered=0", flush=True)
                sys.exit(0)
        # matching is not symmetric in time: the pong's publisher may not know this subscriber yet, and
        # a reliable writer delivers only to matched readers; warm-up pings until one is echoed
        while not warm[0]:
            pub.publish(Float64MultiArray(data=[-1.0, time.monotonic()]))
            rclpy.spin_once(node, timeout_sec=0.02)
            if time.monotonic() > give_up:
                print("sent=0 echoes=0 p50_ms=nan p99_ms=nan discovered=0", flush=True)
                sys.exit(0)
        print("DISCOVERED", flush=True)
        sys.stdin.readline()  # the test sets the link's loss now
        stop_sending = time.monotonic() + duration

        def tick():
            if time.monotonic() < stop_sending:
                seq[0] += 1
                pub.publish(Float64MultiArray(data=[float(seq[0]), time.monotonic()]))

        node.create_timer(0.01, tick)
        end = stop_sending + 5.0  # late echoes (retransmissions) still count, up to 5 s after the last ping

    def all_echoed():  # the ping side is done when every ping sent has come back (end - 5 s: sending stopped)
        return role == "ping" and time.monotonic() >= end - 5.0 and len(rtts) >= seq[0] > 0

    try:
        # until every ping is echoed (an event), or the cap for what a lossy link never delivers
        while time.monotonic() < end and not all_echoed():
            rclpy.spin_once(node, timeout_sec=0.05)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass  # terminated by the test: the pong side is not needed any more
    if role == "ping":
        rtts.sort()
        p50 = 1e3 * rtts[len(rtts) // 2] if rtts else float("nan")
        p99 = 1e3 * rtts[int(0.99 * (len(rtts) - 1))] if rtts else float("nan")
        print(f"sent={seq[0]} echoes={len(rtts)} p50_ms={p50:.3f} p99_ms={p99:.3f} discovered=1", flush=True)
    '''
)


def skip_unless(reason: str | None, what: str) -> None:
    """Skip when a prerequisite is missing (``reason``), but fail under CI (``CI=true``): CI runs as root with
    iptables, so there a missing one means the two-host tests silently stopped running."""
    if reason is None:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"{what}: {reason} (CI=true: the two-host tests must run in CI)")
    pytest.skip(f"{what}: {reason}")


def test_a_missing_prerequisite_skips_but_fails_under_ci(monkeypatch):
    """Locally a missing prerequisite is a skip with its reason; with CI=true it is a failure."""
    skip_unless(None, "anything")  # present: nothing happens
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="no iptables"):
        skip_unless("no iptables", "packet loss needs iptables")
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="no iptables"):
        skip_unless("no iptables", "packet loss needs iptables")


@pytest.fixture
def link():
    skip_unless(why_unavailable(), "cannot create network namespaces here")
    try:
        pair = NetnsPair.create()
    except NetnsUnavailable as exc:  # pragma: no cover - raced with the probe
        skip_unless(str(exc), "cannot create network namespaces here")
    try:
        yield pair
    finally:
        pair.remove()
        assert not pair.exists(), "namespaces left behind"


def _pingpong(link: NetnsPair, script, seconds: float, loss: float = 0.0) -> dict[str, float]:
    """Ping/pong across the link; the loss (both directions) is set once discovery is done, so the
    figures are the link's, not discovery's."""
    pong = link.popen("b", [sys.executable, str(script), "pong", "300"], env=link.ros_env("b", DOMAIN_ID))
    try:
        ping = link.popen(
            "a",
            [sys.executable, str(script), "ping", str(seconds)],
            env=link.ros_env("a", DOMAIN_ID),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        first = ping.stdout.readline()
        if first.startswith("DISCOVERED"):
            link.set_loss("a", loss)
            link.set_loss("b", loss)
        out, err = ping.communicate("go\n", timeout=seconds + 60)
        out = first + out
        assert ping.returncode == 0, err[-2000:]
    finally:
        pong.terminate()
        pong.wait(timeout=10)
    line = out.strip().splitlines()[-1]
    return {k: float(v) for k, v in (kv.split("=") for kv in line.split())}


def _only_lo_and_veth(link: NetnsPair) -> None:
    for side in ("a", "b"):
        assert set(link.interfaces(side)) == {"lo", link.veth[side]}, link.interfaces(side)


def test_ros_messages_cross_the_veth_link_over_udp(link, tmp_path):
    """A reliable ping/pong between processes in the two namespaces, carried by the veth (UDPv4)."""
    script = tmp_path / "pingpong.py"
    script.write_text(PINGPONG)
    _only_lo_and_veth(link)
    before = link.interfaces("a")[link.veth["a"]]
    fig = _pingpong(link, script, 2.0)
    after = link.interfaces("a")[link.veth["a"]]
    _only_lo_and_veth(link)  # nothing was added: the namespaces never had another way out
    print(f"\nclean link: {fig}")
    assert fig["discovered"] == 1
    assert fig["echoes"] == fig["sent"] > 0  # reliable QoS on a clean link: every ping comes back
    # every echo crossed the veth twice (ping out, pong in): shared memory did not carry it
    assert after["tx_packets"] - before["tx_packets"] >= fig["echoes"]
    assert after["rx_packets"] - before["rx_packets"] >= fig["echoes"]


def test_ros_reliable_messages_survive_20_percent_loss(link, tmp_path):
    """20 % random drop in both directions (iptables statistic): reliable QoS still delivers, later."""
    skip_unless(loss_unavailable(), "packet loss needs iptables")
    script = tmp_path / "pingpong.py"
    script.write_text(PINGPONG)
    fig = _pingpong(link, script, 2.0, loss=0.2)
    dropped = link.dropped_packets("a") + link.dropped_packets("b")
    print(f"\n20 % loss: {fig}, dropped packets {dropped}")
    assert fig["discovered"] == 1, "discovery did not complete across the link in 90 s"
    assert dropped > 0
    # KEEP_LAST(10) at 100 Hz: a sample still being retransmitted can be overwritten, so not all arrive
    assert fig["echoes"] > 0.3 * fig["sent"] > 0


# --- closed loop across the link: controller in namespace a, simulator (and the driver) in b --------


@pytest.mark.slow
@pytest.mark.realtime  # a 1 kHz flight: beside another worker's flight the default ticked at 109-724 Hz and missed
def test_closed_loop_across_the_link_clean_10_and_30_percent_loss(link, tmp_path):
    """Controller (ns a) and plant simulator (ns b) in real time at 1 kHz across the veth link.

    One flight (two_hosts_flight.PHASES): hover at 2 m, then a 1 m step per phase, the link clean, then
    10 %, 30 % and 50 % random loss in both directions. Asserted, issue 14's targets: clean and 10 %:
    overshoot <= 10 %, error 5-10 s after the step <= 0.15 m; 30 %: <= 20 %, <= 0.30 m; no failsafe
    entry at 10 % and 30 %; 50 %: no flyaway (within 1 m of the setpoint, or a failsafe descent);
    the clean link holds the setpoint (issue 12, defect 1) within 5 cm; figures relative to the controller's
    frame zero (its first barometer sample, within 0.15 m of the truth); thrust always finite; both
    nodes exit 0 after SIGINT with only log lines on stderr. Real time, so the figures vary with the
    machine's load: benchmarks/bench_two_hosts.py repeats the flight and prints the spread."""
    skip_unless(loss_unavailable(), "packet loss needs iptables")
    rec = fly(link, tmp_path)
    assert "error" not in rec, (rec["error"], rec["stderr"]["ctl"][-2000:])
    frame = frame_offset_m(rec)
    figs = {name: phase_figures(rec, name, frame) for name, *_ in PHASES[1:]}
    print(f"\nclosed loop across the veth link (real time, 1 kHz), dropped packets {rec['dropped_packets']}:")
    for name, f in figs.items():
        print(f"  {name:<7} {f}")
    print("  clean-link latency [ms]:", clean_latency_ms(rec))
    sim_end = rec["sim_diag"][-1][1] if rec["sim_diag"] else {}
    print("  simulator:", {k: sim_end.get(k) for k in ("stamped_commands", "stale_commands", "command_timeouts")})
    print("  controller events:", [e for _, e in rec["ctl_events"] if "source" in e or "failsafe" in e][:12])
    print("  exit codes:", rec["exit_codes"])
    assert rec["alive_at_end"] == {"ctl": True, "sim": True}, rec["stderr"]
    assert rec["dropped_packets"] > 0
    for name, f in figs.items():
        assert f["samples"] > 500, (name, f)  # ground truth kept flowing (100 Hz)
    assert all(int(d.get("nonfinite_commands", 0)) == 0 for _, d in rec["sim_diag"])
    assert all(int(d.get("command_timeouts", 0)) == 0 for _, d in rec["sim_diag"])
    for name, over, err in (("clean", 10.0, 0.15), ("loss10", 10.0, 0.15), ("loss30", 20.0, 0.30)):
        assert figs[name]["overshoot_pct"] <= over and figs[name]["late_max_err_m"] <= err, (name, figs[name])
    assert figs["loss10"]["failsafe_entries"] == 0 and figs["loss30"]["failsafe_entries"] == 0, figs
    f50 = figs["loss50"]
    assert f50["max_dev_m"] <= 1.0 + 1.0 or f50["failsafe_entries"] > 0, f50  # the 1 m step itself + 1 m
    assert abs(f50["late_mean_err_m"]) <= 1.0 or f50["failsafe_entries"] > 0, f50
    # the controller's frame zero is its first barometer sample (5 cm noise; measured 0.7 and 11 cm in two
    # runs): within 3 sigma; the phase figures above are relative to it
    print(f"  frame offset {frame:+.3f} m")
    assert abs(frame) <= 0.15
    # the clean link holds the setpoint in that frame (measured: 0.7-2 cm mean error 5-10 s after the step)
    assert abs(figs["clean"]["late_mean_err_m"]) <= 0.05, figs["clean"]
    # clean shutdown: exit 0 after SIGINT, nothing on stderr but log lines
    assert rec["exit_codes"] == {"driver": 0, "ctl": 0, "sim": 0}, rec["exit_codes"]
    for side in ("ctl", "sim"):
        assert non_log_lines(rec["stderr"][side]) == [], (side, non_log_lines(rec["stderr"][side])[:10])
