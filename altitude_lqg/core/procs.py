"""Start and stop node processes with DDS kept on loopback; no rclpy here.

Used by the ``demo`` command and by the multi-process tests: every child runs in a process group of
its own (so a node's own children die with it), with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and
the ROS domain of the caller, and its stdout/stderr captured in a log file that a failure message can
quote.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from altitude_lqg.core.cli_common import OneLineArgumentParser as OneLineArgumentParser  # re-exported for the nodes
from altitude_lqg.core.errors import UserError

DEFAULT_DOMAIN_ID = 42  # the same default as scripts/env.sh


def ros_env(domain_id: int | None = None, extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The caller's environment with DDS confined to loopback and an explicit ROS domain.

    ``domain_id`` None keeps the caller's ``ROS_DOMAIN_ID`` (or :data:`DEFAULT_DOMAIN_ID`).
    Python output is unbuffered so that logs are complete even if a child is killed.
    """
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)  # static peers could name a non-loopback address
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    else:
        env.setdefault("ROS_DOMAIN_ID", str(DEFAULT_DOMAIN_ID))
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("MPLBACKEND", "Agg")
    if extra:
        env.update(extra)
    return env


def command(name: str, *args: str) -> list[str]:
    """argv that runs ``altitude-lqg <name> args...`` with this interpreter (no PATH lookup needed)."""
    return [sys.executable, "-m", "altitude_lqg.cli", name, *args]


def ros_args(
    params: Mapping[str, object] | None = None,
    params_file: str | Path | None = None,
    remap: Mapping[str, str] | None = None,
    node_name: str | None = None,
) -> list[str]:
    """``--ros-args`` for a node: ``-p name:=value``, ``--params-file``, ``-r from:=to``."""
    out: list[str] = ["--ros-args"]
    if node_name:
        out += ["-r", f"__node:={node_name}"]
    for src, dst in (remap or {}).items():
        out += ["-r", f"{src}:={dst}"]
    if params_file is not None:
        out += ["--params-file", str(params_file)]
    for key, value in (params or {}).items():
        out += ["-p", f"{key}:={_param_text(value)}"]
    return out if len(out) > 1 else []


def _param_text(value: object) -> str:
    """A value as ROS parses it on the command line (YAML): bools lower case, lists in brackets."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_param_text(v) for v in value) + "]"
    if isinstance(value, str):
        return value if value and re.fullmatch(r"[A-Za-z_/][\w/.\-]*", value) else repr(value)
    return str(value)


class NodeProcess:
    """One child process (usually a ROS node) in its own process group, with a log file.

    ``stop()`` sends SIGINT (a node's clean shutdown path), then SIGTERM, then SIGKILL, each to the
    whole process group and each after a grace period; it is idempotent and also runs on ``with`` exit.
    """

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        log_path: str | Path,
        env: Mapping[str, str] | None = None,
        cwd: str | Path | None = None,
        nice: int = 0,
    ) -> None:
        """``nice`` > 0 lowers the child's CPU priority (e.g. the lockstep loop, so a recorder keeps up)."""
        self.name = name
        self.argv = list(argv)
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            self.argv,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=dict(env) if env is not None else ros_env(),
            cwd=str(cwd) if cwd is not None else None,
            start_new_session=True,  # own process group: signals reach the node and its children only
        )
        self.started_at = time.monotonic()
        if nice:
            try:
                os.setpriority(os.PRIO_PROCESS, self.proc.pid, os.getpriority(os.PRIO_PROCESS, 0) + nice)
            except OSError:
                pass  # the child exited already, or the priority is not ours to change: keep the default

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_text(self) -> str:
        """Everything the process has written so far (stdout and stderr interleaved)."""
        if not self._log.closed:
            self._log.flush()
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def last_line(self) -> str:
        """The last non-empty log line, for a one-line failure message."""
        lines = [ln.strip() for ln in self.log_text().splitlines() if ln.strip()]
        return lines[-1] if lines else "(no output)"

    def wait_for_log(self, pattern: str, timeout_s: float) -> bool:
        """Wait until the log matches the regex ``pattern``; False on timeout or if the process exits."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if regex.search(self.log_text()):
                return True
            if not self.alive():
                return bool(regex.search(self.log_text()))
            time.sleep(0.05)
        return False

    def wait(self, timeout_s: float) -> int | None:
        """Wait for exit up to ``timeout_s``; the return code, or None if still running."""
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def _signal_group(self, sig: int) -> None:
        try:
            os.killpg(self.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def interrupt(self) -> None:
        """Send SIGINT (a node's clean shutdown) without waiting; ``stop()`` waits and escalates."""
        if self.proc.poll() is None:
            self._signal_group(signal.SIGINT)

    def stop(self, grace_s: float = 10.0) -> int:
        """Stop the process group (SIGINT, SIGTERM, SIGKILL); the exit code (negative: killed by signal)."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if self.proc.poll() is not None:
                break
            self._signal_group(sig)
            if self.wait(wait_s) is not None:
                break
        # the leader may have exited while children of its group still run
        self._signal_group(signal.SIGKILL)
        code = self.proc.wait()
        if not self._log.closed:
            self._log.close()
        return code

    def __enter__(self) -> NodeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class ProcessSet:
    """Several :class:`NodeProcess`, stopped in reverse start order (e.g. recorder first, so it flushes)."""

    def __init__(self, log_dir: str | Path, env: Mapping[str, str] | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.env = dict(env) if env is not None else ros_env()
        self.procs: list[NodeProcess] = []

    def start(self, name: str, argv: Sequence[str], nice: int = 0) -> NodeProcess:
        proc = NodeProcess(name, argv, self.log_dir / f"{name}.log", env=self.env, nice=nice)
        self.procs.append(proc)
        return proc

    def dead(self) -> list[NodeProcess]:
        """The processes that have exited (a node should run until stopped)."""
        return [p for p in self.procs if not p.alive()]

    def stop_all(self, grace_s: float = 10.0) -> dict[str, int]:
        codes: dict[str, int] = {}
        for proc in reversed(self.procs):
            codes[proc.name] = proc.stop(grace_s)
        return codes

    def __enter__(self) -> ProcessSet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()


def strip_ros_args(argv: Sequence[str]) -> list[str]:
    """A command's own arguments: ``argv`` without its ``--ros-args ... [--]`` sections (as rclpy removes them)."""
    out: list[str] = []
    in_ros = False
    for arg in argv:
        if arg == "--ros-args":
            in_ros = True
        elif in_ros and arg == "--":
            in_ros = False
        elif not in_ros:
            out.append(arg)
    return out


def run_command(prog: str, run: Callable[[list[str]], int], argv: Sequence[str] | None) -> int:
    """A command's main(): ``run(argv)``, a UserError becoming one line on stderr and exit status 2."""
    args = sys.argv[1:] if argv is None else list(argv)
    try:
        return run(args)
    except UserError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
