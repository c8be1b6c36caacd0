"""Two "hosts" on one machine: network namespaces joined by a veth pair, with packet loss on demand.

ROS-free helper for the two-host tests (test/test_two_hosts.py). Needs root and the ``ip`` command
(iproute2); packet loss needs ``iptables`` (the kernel here has no netem qdisc, but iptables'
``statistic`` match drops packets at random inside a namespace).

Each namespace has only ``lo`` and its end of the veth pair; the two addresses form a private /30
that exists only inside the two namespaces, so nothing can be routed anywhere else (no default
route, no other interface). Names carry the process id and a counter, so parallel runs do not
collide, and :meth:`NetnsPair.remove` (also called by ``with`` on any exit) deletes everything it
created: deleting a namespace deletes its veth end, which deletes the peer end.

    with NetnsPair.create() as link:
        link.set_loss("b", 0.1)                    # 10 % of packets into B are dropped
        p = link.popen("a", ["python", "x.py"], env=link.ros_env("a", domain_id=61))
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

_counter = itertools.count()

# 10.254.61.0/30: .1 in namespace a, .2 in namespace b. Only ever configured inside the two
# namespaces, so it cannot clash with (or reach) any address of the machine's own network.
DEFAULT_SUBNET = "10.254.61"


class NetnsUnavailable(RuntimeError):
    """Namespaces cannot be made here (not root, no ``ip``, no permission): the reason in one line."""


def _run(argv: Sequence[str], check: bool = True, timeout: float = 10.0) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout, check=False)
    if check and proc.returncode != 0:
        msg = (proc.stderr or proc.stdout).strip().splitlines()
        raise RuntimeError(f"{' '.join(argv)}: {msg[0] if msg else f'exit {proc.returncode}'}")
    return proc


def why_unavailable() -> str | None:
    """None if namespaces can be created here, else the reason (tries it: creates and deletes one)."""
    if shutil.which("ip") is None:
        return "no 'ip' command (iproute2) installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    name = f"alqgprobe{os.getpid()}"
    proc = _run(["ip", "netns", "add", name], check=False)
    if proc.returncode != 0:
        return f"'ip netns add' failed: {proc.stderr.strip()}"
    _run(["ip", "netns", "del", name], check=False)
    return None


def loss_unavailable() -> str | None:
    """None if iptables can drop packets at random here, else the reason."""
    if shutil.which("iptables") is None:
        return "no 'iptables' command installed (apt-get install iptables)"
    return None


@dataclass
class NetnsPair:
    """Namespaces ``ns["a"]``, ``ns["b"]`` with veth ends ``veth[...]`` and addresses ``addr[...]`` (/30)."""

    ns: dict[str, str]
    veth: dict[str, str]
    addr: dict[str, str]
    prefix_len: int = 30
    created: list[str] = field(default_factory=list)

    @classmethod
    def create(cls, subnet: str = DEFAULT_SUBNET) -> NetnsPair:
        """Make both namespaces, the veth pair, addresses; bring everything up. Raises NetnsUnavailable."""
        reason = why_unavailable()
        if reason:
            raise NetnsUnavailable(reason)
        tag = f"{os.getpid() % 100000}{next(_counter)}"
        pair = cls(
            ns={"a": f"alqgn{tag}a", "b": f"alqgn{tag}b"},
            veth={"a": f"va{tag}"[:15], "b": f"vb{tag}"[:15]},
            addr={"a": f"{subnet}.1", "b": f"{subnet}.2"},
        )
        try:
            for side in ("a", "b"):
                _run(["ip", "netns", "add", pair.ns[side]])
                pair.created.append(pair.ns[side])
            # Create the pair directly inside namespace a and move b's end: it never exists in the
            # machine's own namespace, so no host interface is touched even for an instant.
            _run(
                [
                    *("ip", "-n", pair.ns["a"], "link", "add", pair.veth["a"], "type", "veth"),
                    *("peer", "name", pair.veth["b"], "netns", pair.ns["b"]),
                ]
            )
            for side in ("a", "b"):
                n = pair.ns[side]
                _run(["ip", "-n", n, "addr", "add", f"{pair.addr[side]}/{pair.prefix_len}", "dev", pair.veth[side]])
                _run(["ip", "-n", n, "link", "set", pair.veth[side], "up"])
                _run(["ip", "-n", n, "link", "set", "lo", "up"])
                # Fast DDS discovery multicasts; a multicast route on the veth keeps it on the link.
                _run(["ip", "-n", n, "route", "add", "224.0.0.0/4", "dev", pair.veth[side]])
        except Exception:
            pair.remove()
            raise
        return pair

    def __enter__(self) -> NetnsPair:
        return self

    def __exit__(self, *exc: object) -> None:
        self.remove()

    def remove(self) -> None:
        """Delete both namespaces (and so the veth pair and any iptables rules in them). Idempotent."""
        for name in reversed(self.created):
            _run(["ip", "netns", "del", name], check=False)
        self.created.clear()

    def exists(self) -> bool:
        listed = _run(["ip", "netns", "list"], check=False).stdout
        names = {line.split()[0] for line in listed.splitlines() if line.strip()}
        return any(n in names for n in self.ns.values())

    def other(self, side: str) -> str:
        return "b" if side == "a" else "a"

    # --- running commands ------------------------------------------------------------------------

    def command(self, side: str, argv: Sequence[str]) -> list[str]:
        """argv wrapped to run inside namespace ``side``."""
        return ["ip", "netns", "exec", self.ns[side], *argv]

    def ros_env(self, side: str, domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
        """Environment for a ROS 2 process in namespace ``side`` that talks to the other side only.

        Fast DDS: UDPv4 only (its shared-memory transport would bypass the link, since /dev/shm is
        shared by the namespaces), discovery to localhost plus the other address as a static peer.
        """
        env = dict(os.environ if base is None else base)
        env.update(
            ROS_DOMAIN_ID=str(domain_id),
            ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
            ROS_STATIC_PEERS=self.addr[self.other(side)],
            FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
            RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
        )
        env.pop("ROS_LOCALHOST_ONLY", None)
        env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
        env.pop("FASTDDS_DEFAULT_PROFILES_FILE", None)
        return env

    def popen(self, side: str, argv: Sequence[str], env: Mapping[str, str], **kwargs) -> subprocess.Popen:
        """Start argv inside namespace ``side`` (``kwargs`` go to subprocess.Popen)."""
        return subprocess.Popen(self.command(side, argv), env=dict(env), **kwargs)

    def run(self, side: str, argv: Sequence[str], check: bool = True, timeout: float = 10.0):
        return _run(self.command(side, argv), check=check, timeout=timeout)

    # --- packet loss -----------------------------------------------------------------------------

    def set_loss(self, side: str, probability: float) -> None:
        """Drop incoming packets on ``side``'s veth end at random with ``probability`` (0 clears)."""
        if not 0.0 <= probability < 1.0:
            raise ValueError(f"loss probability must be in [0, 1), got {probability}")
        reason = loss_unavailable()
        if reason and probability > 0:
            raise NetnsUnavailable(reason)
        n = self.ns[side]
        if shutil.which("iptables"):
            _run(["ip", "netns", "exec", n, "iptables", "-F", "INPUT"])
        if probability > 0:
            _run(
                [
                    *("ip", "netns", "exec", n, "iptables", "-A", "INPUT", "-i", self.veth[side]),
                    *("-m", "statistic", "--mode", "random", "--probability", f"{probability:.4f}", "-j", "DROP"),
                ]
            )

    def dropped_packets(self, side: str) -> int:
        """Packets the loss rule on ``side`` has dropped so far (0 without a rule)."""
        if not shutil.which("iptables"):
            return 0
        out = self.run(side, ["iptables", "-L", "INPUT", "-v", "-n", "-x"], check=False).stdout
        total = 0
        for line in out.splitlines():
            cols = line.split()
            if len(cols) > 2 and cols[2] == "DROP" and cols[0].isdigit():
                total += int(cols[0])
        return total

    # --- what went where -------------------------------------------------------------------------

    def interfaces(self, side: str) -> dict[str, dict[str, int]]:
        """Interfaces in namespace ``side`` with their packet counters: {name: {tx_packets, rx_packets}}."""
        out = self.run(side, ["ip", "-s", "-j", "link", "show"]).stdout
        result = {}
        for link in json.loads(out):
            stats = link.get("stats64") or link.get("stats") or {}
            result[link["ifname"]] = {
                "tx_packets": int(stats.get("tx", {}).get("packets", 0)),
                "rx_packets": int(stats.get("rx", {}).get("packets", 0)),
            }
        return result
