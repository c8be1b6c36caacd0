"""Two hosts: ROS 2 over Fast DDS/UDP across a veth link between two network namespaces, with loss.

The test makes the namespaces itself (altitude_lqg/netns.py) and always removes them, also on
failure. It is skipped, with the reason, only where namespaces cannot be made (not root, no ``ip``).
Figures (round trip, drops, flight quality) are printed: run with ``-s`` to see them.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from altitude_lqg.netns import NetnsPair, NetnsUnavailable, loss_unavailable, why_unavailable

pytestmark = pytest.mark.ros

DOMAIN_ID = 63  # the namespaces have their own network stacks; a fixed id cannot meet other runs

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

        def echo(m):
            rtts.append(time.monotonic() - m.data[1])

        node.create_subscription(Float64MultiArray, "ping_back", echo, qos)
        # discovery first (slow on a lossy link), so that the figures are the link's, not discovery's
        give_up = time.monotonic() + 30.0
        while not (pub.get_subscription_count() and node.count_publishers("ping_back")):
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.monotonic() > give_up:
                print("sent=0 echoes=0 p50_ms=nan p99_ms=nan discovered=0", flush=True)
                sys.exit(0)
        stop_sending = time.monotonic() + duration

        def tick():
            if time.monotonic() < stop_sending:
                seq[0] += 1
                pub.publish(Float64MultiArray(data=[float(seq[0]), time.monotonic()]))

        node.create_timer(0.01, tick)
        end = stop_sending + 2.0  # late echoes (retransmissions) still count
    try:
        while time.monotonic() < end:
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


@pytest.fixture
def link():
    reason = why_unavailable()
    if reason:
        pytest.skip(f"cannot create network namespaces here: {reason}")
    try:
        pair = NetnsPair.create()
    except NetnsUnavailable as exc:  # pragma: no cover - raced with the probe
        pytest.skip(f"cannot create network namespaces here: {exc}")
    try:
        yield pair
    finally:
        pair.remove()
        assert not pair.exists(), "namespaces left behind"


def _pingpong(link: NetnsPair, script, seconds: float) -> dict[str, float]:
    pong = link.popen("b", [sys.executable, str(script), "pong", "120"], env=link.ros_env("b", DOMAIN_ID))
    try:
        ping = link.popen(
            "a",
            [sys.executable, str(script), "ping", str(seconds)],
            env=link.ros_env("a", DOMAIN_ID),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        out, err = ping.communicate(timeout=seconds + 60)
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
    fig = _pingpong(link, script, 3.0)
    after = link.interfaces("a")[link.veth["a"]]
    _only_lo_and_veth(link)  # nothing was added: the namespaces never had another way out
    print(f"\nclean link: {fig}")
    assert fig["discovered"] == 1
    assert fig["echoes"] >= 0.8 * fig["sent"] > 0
    # every echo crossed the veth twice (ping out, pong in): shared memory did not carry it
    assert after["tx_packets"] - before["tx_packets"] >= fig["echoes"]
    assert after["rx_packets"] - before["rx_packets"] >= fig["echoes"]


@pytest.mark.skipif(loss_unavailable() is not None, reason=f"packet loss needs iptables: {loss_unavailable()}")
def test_ros_reliable_messages_survive_20_percent_loss(link, tmp_path):
    """20 % random drop in both directions (iptables statistic): reliable QoS still delivers, later."""
    script = tmp_path / "pingpong.py"
    script.write_text(PINGPONG)
    link.set_loss("a", 0.2)
    link.set_loss("b", 0.2)
    fig = _pingpong(link, script, 3.0)
    dropped = link.dropped_packets("a") + link.dropped_packets("b")
    print(f"\n20 % loss: {fig}, dropped packets {dropped}")
    assert fig["discovered"] == 1, "discovery did not complete across the lossy link in 30 s"
    assert dropped > 0
    # KEEP_LAST(10) at 100 Hz: a sample still being retransmitted can be overwritten, so not all arrive
    assert fig["echoes"] > 0.3 * fig["sent"] > 0
