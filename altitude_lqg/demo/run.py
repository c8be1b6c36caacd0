"""`demo`: the closed loop over real ROS 2, for pip-only users: a flight, a rosbag2 bag, plots, a summary.

Starts the plant simulator, the altitude controller and the recorder as separate processes (DDS on
loopback, the caller's ROS domain), then flies a scenario from a small rclpy node of its own:

    take-off from the ground to the hover altitude, hover on the first source,
    a 5 m step as in the paper's Fig. 12, hover,
    source switches during hover (pressure -> slam -> gps with the defaults), each a real
    SetParameters service call on /altitude_controller, as `ros2 param set` makes it.

Default is lockstep (the simulator publishes /clock and advances one control period per thrust
command, the controller and the recorder on sim time): the flight does not depend on machine load,
only its wall duration does (the scenario's events take effect within a few ms of simulated time).
``--realtime`` runs everything on the wall clock instead, as a vehicle would fly.

Afterwards the bag is read back (rosbags) and DIR gets ``bag/`` (rosbag2, mcap unless
``--storage sqlite3``), ``flight.png`` (reference, estimate and true altitude; thrust; active source),
``step.png`` (the 5 m step), ``switches.png``, ``summary.md`` / ``summary.json`` (overshoot, settling,
hover RMS per source, switch shifts, achieved controller rate, messages lost) and ``logs/``.

    altitude-lqg demo [--out DIR] [--source pressure|gps|slam] [--lockstep|--realtime] [--short]
                      [--plant-draw nominal|random] [--seed N] [--storage mcap|sqlite3] [--domain-id N]

All processes keep DDS on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) in the ROS domain of
``--domain-id``, else of ROS_DOMAIN_ID, else 42; two demos at once need two domains.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.procs import OneLineArgumentParser, ProcessSet, command, ros_args, ros_env
from altitude_lqg.demo.client import CONTROLLER_NODE, SIMULATOR_NODE, LoopClient, LoopError
from altitude_lqg.demo.figures import plot, write_summary
from altitude_lqg.demo.flight_log import FlightLog, analyse, read_flight
from altitude_lqg.plant.sensors import ONBOARD_SOURCES

MARKER = ".altitude_lqg_demo"  # marks DIR as a demo output that a new run may overwrite
PRODUCTS = ("flight.png", "step.png", "switches.png", "summary.md", "summary.json")
FIRST_TICK_S = 0.001  # lockstep: the simulator holds here until the recorder is ready (pause_at_s)
BAG_TOPICS = (
    "thrust_cmd",
    "thrust_setpoint",  # the command with its tick's stamp: identify takes its times from it
    "altitude_setpoint",
    "ground_truth",
    "altitude_estimate",
    "controller_state",
    "/diagnostics",
    "sensors/pressure",
    "sensors/gps",
    "slam/pose",
)
SIMULATOR_TOPICS = ("ground_truth", "sensors/pressure", "sensors/gps", "slam/pose")
START_TIMEOUT_S = 60.0  # wall time for the nodes to come up and the first data to arrive
LOCKSTEP_NICE = 10  # CPU priority of the lockstep loop below the recorder's (see fly())
STALL_TIMEOUT_S = 30.0  # wall time without the (sim) clock advancing -> the run failed


class DemoFailed(Exception):
    """The flight could not be flown (a node died, no data); one line for the user, exit 1."""


@dataclass(frozen=True)
class Scenario:
    """Times [s after the start of the flight] and altitudes [m above the start point]."""

    takeoff_s: float
    hover_m: float
    step_s: float
    step_to_m: float
    switches: tuple[tuple[float, str], ...]  # (time, new source)
    end_s: float
    first_source: str
    settle_window_s: float  # time allowed to settle after the step before a hover window
    switch_settle_s: float  # the same after a source switch (bumpless: short)
    takeoff_settle_s: float  # the same after the take-off (its trajectory climbs at takeoff_accel_mps2)

    def setpoint(self, t: float) -> float:
        if t < self.takeoff_s:
            return 0.0
        return self.step_to_m if t >= self.step_s else self.hover_m

    def hover_windows(self) -> list[tuple[str, float, float, float]]:
        """(source, start, end, setpoint) of the steady hover segments the summary reports RMS on."""
        first_switch = self.switches[0][0] if self.switches else self.end_s
        out = [
            (self.first_source, self.takeoff_s + self.takeoff_settle_s, self.step_s, self.hover_m),
            (self.first_source, self.step_s + self.settle_window_s, first_switch, self.step_to_m),
        ]
        ends = [t for t, _ in self.switches[1:]] + [self.end_s]
        for (t0, src), t1 in zip(self.switches, ends, strict=True):
            out.append((src, t0 + self.switch_settle_s, t1, self.step_to_m))
        return [w for w in out if w[2] - w[1] > 0.5]

    def events(self) -> list[tuple[float, str, object]]:
        """(time, "setpoint" | "source", value), in time order."""
        out: list[tuple[float, str, object]] = [
            (self.takeoff_s, "setpoint", self.hover_m),
            (self.step_s, "setpoint", self.step_to_m),
        ]
        out += [(t, "source", src) for t, src in self.switches]
        return sorted(out, key=lambda e: e[0])

    @property
    def step_m(self) -> float:
        return self.step_to_m - self.hover_m


def make_scenario(first_source: str, short: bool) -> Scenario:
    """The full Fig. 12 flight (65 s), or a short one (17 s, a 1 m step) for tests."""
    others = [s for s in ("pressure", "slam", "gps") if s != first_source]
    if short:
        return Scenario(
            takeoff_s=0.5,
            hover_m=1.0,
            step_s=8.5,
            step_to_m=2.0,
            switches=((12.0, others[0]), (14.5, others[1])),
            end_s=17.0,
            first_source=first_source,
            settle_window_s=2.0,
            switch_settle_s=1.0,
            takeoff_settle_s=6.0,
        )
    return Scenario(
        takeoff_s=1.0,
        hover_m=2.0,
        step_s=15.0,
        step_to_m=7.0,
        switches=((30.0, others[0]), (45.0, others[1])),
        end_s=65.0,
        first_source=first_source,
        settle_window_s=7.0,  # the 5 m step's reference cruises at 1.2 m/s (rate_margin): arrives 5.2 s after
        switch_settle_s=2.0,
        takeoff_settle_s=10.0,
    )


# ----------------------------------------------------------------------------------------------
# The flight (processes + a small rclpy node for setpoints and parameter calls)


def fly(scenario: Scenario, out: Path, args) -> FlightLog:
    """Start the nodes, fly ``scenario``, stop everything; the bag is in ``out / 'bag'``."""
    lockstep = not args.realtime
    env = ros_env(domain_id=args.domain_id)
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID")})
    procs = ProcessSet(out / "logs", env=env)
    # the simulator owns the time in lockstep (it publishes /clock): it runs on the wall clock itself
    sim_params: dict[str, object] = {
        "lockstep": lockstep,
        "pause_at_s": FIRST_TICK_S if lockstep else 0.0,
        "plant_draw": args.plant_draw,
        "seed": args.seed,
    }
    ctl_params: dict[str, object] = {
        "sensor_source": scenario.first_source,
        "lockstep": lockstep,
        "use_sim_time": lockstep,
    }
    if getattr(args, "gains", None):
        ctl_params["gains_file"] = str(Path(args.gains).resolve())
    rec_argv = ["-o", str(out / "bag"), "--storage", args.storage, "--topics", *BAG_TOPICS]
    if lockstep:
        rec_argv.append("--use-sim-time")
    log = FlightLog()
    with procs:
        recorder = procs.start("recorder", command("record", *rec_argv))
        if not recorder.wait_for_log(r"writing \w+ bag", 30):
            raise DemoFailed(f"the recorder did not start: {recorder.last_line()}")
        # Lockstep results do not depend on how fast the loop runs, so the loop gets a lower CPU
        # priority: otherwise it takes both cores and the recorder falls behind and loses messages.
        nice = LOCKSTEP_NICE if lockstep else 0
        procs.start("plant_simulator", command("plant_simulator", *ros_args(sim_params)), nice=nice)
        pilot = _Pilot(scenario, procs, lockstep, log)
        try:
            # the controller last: in lockstep the simulator's clock starts once it is there, and by
            # then the recorder and the pilot must listen to the simulator (t = 0 is in the bag)
            pilot.wait_for_simulator()
            procs.start(CONTROLLER_NODE, command("controller", *ros_args(ctl_params)), nice=nice)
            pilot.fly()
        finally:
            pilot.close()
        # the loop's two nodes stop together, the recorder after them (it takes their last messages)
        for proc in procs.procs:
            if proc is not recorder:
                proc.interrupt()
        codes = procs.stop_all()
    if codes.get("recorder", 0) != 0:
        raise DemoFailed(f"the recorder exited with status {codes['recorder']}: see {out / 'logs' / 'recorder.log'}")
    return log


class _Pilot:
    """The demo's pilot: waits for the loop and the recorder, then flies the scenario's events
    through the package's :class:`~altitude_lqg.demo.client.LoopClient`.

    Lockstep: the simulator is paused (``pause_at_s``) at every event time t_e; while it waits, the
    setpoint is published and acknowledged by the controller and the source switch is made, then the
    simulator is released to the next event. So every event takes effect exactly at tick t_e and
    the flight is the same on every run, whatever the machine's load. Real time: each event is
    given when the ground truth's stamp passes its time.

    The flight's time is the ground truth's stamp (simulated time in lockstep): the pilot needs no
    /clock subscription, which at 1 kHz would take CPU from the loop and the recorder; a lockstep
    pause is seen in the simulator's diagnostics.
    """

    def __init__(self, scenario: Scenario, procs: ProcessSet, lockstep: bool, log: FlightLog) -> None:
        self.scenario, self.procs, self.lockstep, self.log = scenario, procs, lockstep, log
        # a latched setpoint: the recorder subscribes when it sees the publisher and still gets the first one
        self.client = LoopClient(
            name="demo_pilot", clock_topic=None, record=False, lockstep=lockstep, procs=procs, depth=10,
            latched_setpoint=True, signal_handlers=False,
        )
        self.node = self.client.node

    def wait_for(self, what: str, ready, timeout_s: float | None = None) -> None:
        try:
            self.client.wait_until(ready, what, START_TIMEOUT_S if timeout_s is None else timeout_s)
        except LoopError as exc:
            raise DemoFailed(f"{exc} (logs in {self.procs.log_dir})") from None

    def _recorder_listens(self, topics: set[str]) -> bool:
        """The recorder subscribes to every one of ``topics`` (resolved names) that has a publisher."""
        node = self.node
        published = {t for t, _ in node.get_topic_names_and_types() if t in topics and node.count_publishers(t)}
        try:
            subscribed = {t for t, _ in node.get_subscriber_names_and_types_by_node("recorder", "/")}
        except Exception:  # the recorder is not in the graph (yet)
            return False
        return published >= topics and published <= subscribed

    def wait_for_simulator(self) -> None:
        """The simulator's topics are up, and the recorder and the pilot subscribe to them."""
        node = self.node
        sim_topics = {node.resolve_topic_name(t) for t in SIMULATOR_TOPICS}
        self.wait_for("no topics from the simulator", lambda: all(node.count_publishers(t) for t in sim_topics))
        self.wait_for("the recorder did not subscribe to the simulator", lambda: self._recorder_listens(sim_topics))
        self.wait_for("no ground_truth subscription", lambda: self.client.truth_publishers() > 0)

    def wait_ready(self) -> None:
        """The loop runs (lockstep: held at its first tick), the services are up, the recorder listens."""
        if self.lockstep:  # the simulator holds at FIRST_TICK_S until released
            self.wait_for("the simulation did not start", lambda: self.client.paused_at(FIRST_TICK_S))
        else:
            self.wait_for("no ground_truth from the simulator", lambda: self.client.truth_s >= 0)
        try:
            self.client.wait_for_service(CONTROLLER_NODE, START_TIMEOUT_S)
            self.client.wait_for_service(SIMULATOR_NODE, START_TIMEOUT_S)
        except LoopError as exc:
            raise DemoFailed(str(exc)) from None
        wanted = {self.node.resolve_topic_name(t) for t in BAG_TOPICS} - {"/altitude_setpoint"}
        self.wait_for("the recorder did not subscribe to the flight's topics", lambda: self._recorder_listens(wanted))

    def fly(self) -> None:
        try:
            self.wait_ready()
            self.client.publish_setpoint(self.scenario.setpoint(0.0), STALL_TIMEOUT_S)
            # lockstep: simulated time from 0; real time: from the first ground truth seen
            t0_ns = 0 if self.lockstep else round(self.client.truth_s * 1e9)
            self.log.t0_ns = t0_ns
            wall0 = time.monotonic()
            self._fly_events(t0_ns / 1e9)
            self.log.sim_s = self.scenario.end_s if self.lockstep else self.client.truth_s - t0_ns / 1e9
            self.log.wall_s = time.monotonic() - wall0
        except LoopError as exc:
            raise DemoFailed(f"{exc} (logs in {self.procs.log_dir})") from None

    def _fly_events(self, t0_s: float) -> None:
        """Every event at its time (lockstep: the simulator paused there), then on to the end."""
        events = self.scenario.events()
        times = sorted({t for t, _, _ in events} | {self.scenario.end_s})
        previous = 0.0
        for t_e in times:
            # even at a tenth of real time; the simulator stays paused at end_s: the flight is over
            self.client.run_until(t0_s + t_e, STALL_TIMEOUT_S + 10.0 * (t_e - previous))
            previous = t_e
            for t, kind, value in events:
                if t != t_e:
                    continue
                if kind == "setpoint":
                    self.client.publish_setpoint(float(value), STALL_TIMEOUT_S)  # type: ignore[arg-type]
                    continue
                requested = self.client.truth_s - t0_s if not self.lockstep else t
                ((ok, reason),) = self.client.set_params(CONTROLLER_NODE, {"sensor_source": value}, STALL_TIMEOUT_S)
                done = self.client.truth_s - t0_s if not self.lockstep else t
                self.log.switches.append(
                    {"scheduled_s": t, "requested_s": requested, "done_s": done, "source": value,
                     "successful": ok, "reason": reason}
                )

    def close(self) -> None:
        self.client.close()


# ----------------------------------------------------------------------------------------------
# Command line


def parse_args(argv: list[str]):
    parser = OneLineArgumentParser(prog="demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    parser.add_argument("--source", choices=ONBOARD_SOURCES, default="pressure", help="altitude source at take-off")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="simulated time, deterministic (default)")
    mode.add_argument("--realtime", action="store_true", help="wall-clock time")
    parser.add_argument("--short", action="store_true", help="a shortened scenario (12 s, a 1 m step) for tests")
    parser.add_argument("--plant-draw", choices=("nominal", "random"), default="nominal", help="simulated plant")
    parser.add_argument("--seed", type=int, default=0, help="seed of the plant draw and the sensor noise")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="bag storage (default mcap)")
    parser.add_argument("--domain-id", type=int, help="ROS domain of all processes (default: ROS_DOMAIN_ID or 42)")
    parser.add_argument("--gains", help="gains file for the controller (from `design`; default: design at start-up)")
    args = parser.parse_args(argv)
    if args.domain_id is not None and not 0 <= args.domain_id <= 101:
        parser.error(f"--domain-id must be in 0..101 (Fast DDS ports), got {args.domain_id}")
    return args


def _terminate(signum: int, frame: object) -> None:
    # SIGTERM (e.g. a CI timeout) takes the same path as Ctrl-C: the nodes are stopped, the bag closed
    raise KeyboardInterrupt


def prepare_out(out: Path) -> None:
    """Create ``out``; clear the products of an earlier demo there, refuse to touch anything else."""
    bag = out / "bag"
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a directory")
    if bag.exists():
        if not (out / MARKER).exists():
            raise UserError(f"{bag} exists and is not from an earlier demo; choose another --out")
        shutil.rmtree(bag)
        for name in PRODUCTS:
            (out / name).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by `altitude-lqg demo`; a new demo run may replace bag/, plots, summary\n")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    out = Path(args.out)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        prepare_out(out)
        scenario = make_scenario(args.source, args.short)
        wall0 = time.monotonic()
        log = fly(scenario, out, args)
        data = read_flight(out / "bag", log.t0_ns)
        if data.truth.t.size == 0 or data.thrust.t.size == 0:
            raise DemoFailed(f"no flight data in {out / 'bag'}")
        figures = analyse(data, scenario, log)
        plots = plot(data, scenario, out)
    except UserError as err:
        print(f"demo: error: {err}", file=sys.stderr)
        return 2
    except DemoFailed as err:
        print(f"demo: failed: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("demo: interrupted", file=sys.stderr)
        return 130
    summary = {
        "run": {
            "mode": "realtime" if args.realtime else "lockstep",
            "clock": "wall" if args.realtime else "simulated",
            "plant_draw": args.plant_draw,
            "seed": args.seed,
            "first_source": args.source,
            "short": args.short,
            "t0_ns": log.t0_ns,  # bag time of the flight's t = 0
            "sim_s": log.sim_s,
            "wall_s": log.wall_s,
            "real_time_factor": log.sim_s / log.wall_s if log.wall_s > 0 else None,
            "total_wall_s": time.monotonic() - wall0,
            "bag": str(out / "bag"),
            "plots": [p.name for p in plots],
        },
        "scenario": asdict(scenario),
        "figures": figures,
    }
    js, md = write_summary(summary, out)
    print(md.read_text())
    print(f"demo: wrote {out / 'bag'}, {', '.join(p.name for p in plots)}, {md.name}, {js.name} in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
