"""The px4_bridge's offboard link, free of ROS: streaming, engagement, PX4's state, its answers, losses.

:class:`OffboardLink` is driven by the node with PX4's messages (``on_status``, ``on_attitude``,
``on_position``, ``on_land_detected``, ``on_ack``), the controller's ``thrust_cmd`` (``on_thrust``) and
``step(now)`` at the setpoint rate, which says whether to stream setpoints and which VehicleCommands to
send. Its conditions, named:

- *fresh*: a topic delivered within its timeout (``status_timeout_s``, ``attitude_timeout_s``,
  ``local_position_timeout_s``; PX4 publishes vehicle_status at 5 Hz, attitude and local position at
  50 Hz); a stale topic is an error of the diagnostics.
- *engaged*: vehicle_status fresh, nav_state offboard, armed: PX4 flies the bridge's setpoints.
- *stream*: thrust_cmd fresh and PX4's attitude (the yaw) and local position (the controller's altitude)
  fresh. Engagement (offboard, then arm) only on request and after the stream has run ``warmup_s``.
- *loss*: the stream stops while engaged. ``on_thrust_loss``: ``stop_stream`` leaves it to PX4, which
  keeps flying the last setpoint until COM_OF_LOSS_T after the last OffboardControlMode and then runs
  COM_OBL_RC_ACT; ``hold`` / ``land`` also command AUTO_LOITER / AUTO_LAND at once.
- PX4's answer to each command (vehicle_command_ack): a refusal ends the request with PX4's result
  code (events, counters, :attr:`OffboardLink.outcomes` for the service reply).

:class:`YawLatch` gives the setpoint's yaw: the vehicle's, latched when PX4 enters offboard (not re-read
every tick, which would let a yaw disturbance turn the vehicle unopposed), or a fixed yaw setpoint.
:meth:`OffboardLink.vehicle_state` is what the bridge tells the controller: engaged, armed, landed, and
the thrust PX4 flies when it is known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# PX4 constants used on the wire (px4_msgs VehicleCommand / VehicleStatus / VehicleCommandAck)
VEHICLE_CMD_DO_SET_MODE = 176
VEHICLE_CMD_COMPONENT_ARM_DISARM = 400
PX4_CUSTOM_MAIN_MODE_POSCTL = 3.0
PX4_CUSTOM_MAIN_MODE_AUTO = 4.0
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6.0
PX4_CUSTOM_SUB_MODE_AUTO_LOITER = 3.0
PX4_CUSTOM_SUB_MODE_AUTO_LAND = 6.0
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1.0
NAVIGATION_STATE_AUTO_LOITER = 4
NAVIGATION_STATE_OFFBOARD = 14
NAVIGATION_STATE_AUTO_LAND = 18
ARMING_STATE_DISARMED = 1
ARMING_STATE_ARMED = 2
RESULT_ACCEPTED = 0
RESULT_IN_PROGRESS = 5
RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
    9: "UNSUPPORTED_MAV_FRAME",
}
COMMAND_NAMES = {VEHICLE_CMD_DO_SET_MODE: "DO_SET_MODE", VEHICLE_CMD_COMPONENT_ARM_DISARM: "COMPONENT_ARM_DISARM"}
ON_THRUST_LOSS = ("stop_stream", "hold", "land")
YAW_MODES = ("latch", "fixed")


def result_text(result: int) -> str:
    return f"{RESULT_NAMES.get(int(result), 'UNKNOWN')} (result {int(result)})"


@dataclass(frozen=True)
class LinkConfig:
    thrust_timeout_s: float = 0.2
    warmup_s: float = 1.0
    retry_s: float = 0.5
    max_retries: int = 10
    on_thrust_loss: str = "stop_stream"
    status_timeout_s: float = 1.0
    attitude_timeout_s: float = 0.1
    local_position_timeout_s: float = 0.1


@dataclass
class Command:
    """A VehicleCommand to send: command id and param1..param3."""

    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0

    @property
    def name(self) -> str:
        return COMMAND_NAMES.get(self.command, str(self.command))


# MAV_CMD_DO_SET_MODE with the custom-mode flag and a PX4 main / sub mode
_MODE = (VEHICLE_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
OFFBOARD_MODE_COMMAND = Command(*_MODE, PX4_CUSTOM_MAIN_MODE_OFFBOARD)
LOSS_COMMANDS = {
    "hold": Command(*_MODE, PX4_CUSTOM_MAIN_MODE_AUTO, PX4_CUSTOM_SUB_MODE_AUTO_LOITER),
    "land": Command(*_MODE, PX4_CUSTOM_MAIN_MODE_AUTO, PX4_CUSTOM_SUB_MODE_AUTO_LAND),
}
LOSS_NAV_STATES = {"hold": NAVIGATION_STATE_AUTO_LOITER, "land": NAVIGATION_STATE_AUTO_LAND}


@dataclass(frozen=True)
class VehicleState:
    """What the bridge tells the controller: PX4 flies its setpoints (engaged), armed, landed, and the
    thrust fraction PX4 flies when known (the bridge's own while engaged, 0 disarmed, else NaN)."""

    engaged: bool
    armed: bool
    landed: bool
    nav_state: int
    thrust_flown: float


@dataclass
class _Topic:
    """Reception times of one PX4 topic and its staleness transitions."""

    timeout_s: float
    last_s: float = -math.inf
    stale_events: int = 0
    was_fresh: bool = False

    def fresh(self, now: float) -> bool:
        return now - self.last_s <= self.timeout_s


@dataclass
class YawLatch:
    """The setpoint's yaw [rad]: ``latch`` follows the vehicle until PX4 flies the setpoints, then holds
    the yaw it had (until PX4 leaves offboard); ``fixed`` is ``setpoint_rad`` always."""

    mode: str = "latch"
    setpoint_rad: float = 0.0
    latched: float | None = None

    def yaw(self, measured: float, engaged: bool) -> float:
        if self.mode == "fixed":
            return self.setpoint_rad
        if not engaged:
            self.latched = None
            return measured
        if self.latched is None:
            self.latched = measured
        return self.latched


@dataclass
class OffboardLink:
    """Streaming, engagement, staleness, PX4's answers and the loss action, as named conditions (module doc).

    ``step(now)`` returns whether to send setpoints this tick and the commands to send. Times in
    seconds on one clock (the node's).
    """

    config: LinkConfig = field(default_factory=LinkConfig)
    last_thrust_s: float = -math.inf
    stream_since_s: float | None = None
    nav_state: int | None = None
    arming_state: int | None = None
    system_id: int | None = None
    landed: bool | None = None
    engage_requested: bool = False
    disarm_requested: bool = False
    loss_pending: str | None = None  # a loss mode command being sent ('hold' or 'land')
    _next_try_s: float = -math.inf
    _tries: int = 0
    _loss_tries: int = 0
    _next_loss_s: float = -math.inf
    events: list[str] = field(default_factory=list)
    timeouts: int = 0
    losses: int = 0
    refusals: int = 0
    last_refusal: str = ""
    request_id: int = 0
    outcomes: dict[int, tuple[bool, str]] = field(default_factory=dict)  # request id -> (success, text)
    _request_kind: str = ""
    _sent: dict[int, float] = field(default_factory=dict)  # command -> time sent (answers are matched to it)
    thrust_flown: float = math.nan  # the thrust fraction streamed while engaged
    topics: dict[str, _Topic] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._make_topics()

    def _make_topics(self) -> None:
        c = self.config
        old = self.topics
        self.topics = {
            "vehicle_status": _Topic(c.status_timeout_s),
            "vehicle_attitude": _Topic(c.attitude_timeout_s),
            "vehicle_local_position": _Topic(c.local_position_timeout_s),
        }
        for name, t in old.items():  # a new configuration keeps what was received
            new = self.topics[name]
            new.last_s, new.stale_events, new.was_fresh = t.last_s, t.stale_events, t.was_fresh

    def set_config(self, config: LinkConfig) -> None:
        self.config = config
        self._make_topics()

    # -- inputs ------------------------------------------------------------------------------------

    def on_thrust(self, now: float) -> None:
        self.last_thrust_s = now

    def on_status(self, nav_state: int, arming_state: int, now: float, system_id: int | None = None) -> None:
        if (nav_state, arming_state) != (self.nav_state, self.arming_state):
            self.events.append(f"PX4 status: nav_state {nav_state}, arming_state {arming_state}")
        self.nav_state, self.arming_state = int(nav_state), int(arming_state)
        self.system_id = None if system_id is None else int(system_id)
        self.topics["vehicle_status"].last_s = now

    def on_attitude(self, now: float) -> None:
        self.topics["vehicle_attitude"].last_s = now

    def on_position(self, now: float) -> None:
        self.topics["vehicle_local_position"].last_s = now

    def on_land_detected(self, landed: bool) -> None:
        if self.landed is not None and bool(landed) != self.landed:
            self.events.append(f"PX4 land detector: {'landed' if landed else 'airborne'}")
        self.landed = bool(landed)

    def on_ack(self, command: int, result: int, now: float) -> None:
        """PX4's answer to a command (already filtered to the ones addressed to this bridge)."""
        if int(command) not in self._sent or result in (RESULT_ACCEPTED, RESULT_IN_PROGRESS):
            return
        name = COMMAND_NAMES.get(int(command), str(command))
        text = f"PX4 refused {name}: {result_text(result)}"
        self.refusals += 1
        self.last_refusal = text
        self.events.append(text)
        if int(command) == VEHICLE_CMD_DO_SET_MODE and self.loss_pending is not None:
            self.events.append(f"the {self.loss_pending} command was refused: PX4's offboard-loss failsafe takes over")
            self.loss_pending = None
        elif self.engage_requested:
            self._finish(False, text)
            self.engage_requested = False
        elif self.disarm_requested and int(command) == VEHICLE_CMD_COMPONENT_ARM_DISARM:
            self._finish(False, text)
            self.disarm_requested = False

    # -- conditions ---------------------------------------------------------------------------------

    def fresh(self, topic: str, now: float) -> bool:
        return self.topics[topic].fresh(now)

    def status_fresh(self, now: float) -> bool:
        return self.fresh("vehicle_status", now)

    def is_engaged(self, now: float) -> bool:
        return (
            self.status_fresh(now)
            and self.nav_state == NAVIGATION_STATE_OFFBOARD
            and self.arming_state == ARMING_STATE_ARMED
        )

    @property
    def engaged(self) -> bool:
        """Engaged by the last status, freshness aside (see :meth:`is_engaged`)."""
        return self.nav_state == NAVIGATION_STATE_OFFBOARD and self.arming_state == ARMING_STATE_ARMED

    def stale(self, now: float) -> list[str]:
        """PX4 topics that delivered once and are now older than their timeout."""
        return [name for name, t in self.topics.items() if t.last_s > -math.inf and not t.fresh(now)]

    def vehicle_state(self, now: float) -> VehicleState:
        engaged = self.is_engaged(now) and self.stream_since_s is not None
        armed = self.status_fresh(now) and self.arming_state == ARMING_STATE_ARMED
        if engaged:
            flown = self.thrust_flown
        elif self.status_fresh(now) and self.arming_state == ARMING_STATE_DISARMED:
            flown = 0.0  # motors off
        else:
            flown = math.nan  # PX4's own controller flies: its thrust is not published (dds_topics.yaml)
        return VehicleState(engaged, armed, bool(self.landed), -1 if self.nav_state is None else self.nav_state, flown)

    def status(self, now: float) -> tuple[int, str]:
        """(level 0 OK / 1 WARN / 2 ERROR, one line) for the diagnostics."""
        stale = self.stale(now)
        if stale:
            return 2, f"PX4 {', '.join(stale)} stale: not engaged, no setpoints"
        if self.stream_since_s is None:
            return 1, "no fresh thrust_cmd or PX4 data: not streaming setpoints"
        if self.is_engaged(now):
            return 0, "offboard, armed: flying thrust_cmd"
        if self.last_refusal and not self.engage_requested:
            return 1, f"streaming setpoints, not engaged; last refusal: {self.last_refusal}"
        return 0, "streaming setpoints, not engaged"

    # -- requests (the services) --------------------------------------------------------------------

    def _new_request(self, kind: str) -> int:
        if self._request_kind and self.request_id not in self.outcomes:
            self._finish(False, f"superseded by a {kind} request")
        self.request_id += 1
        self._request_kind = kind
        self._tries = 0
        self._next_try_s = -math.inf
        return self.request_id

    def _finish(self, success: bool, text: str) -> None:
        if self._request_kind and self.request_id not in self.outcomes:
            self.outcomes[self.request_id] = (success, text)
            if len(self.outcomes) > 100:
                del self.outcomes[min(self.outcomes)]

    def request_engage(self) -> str:
        self._new_request("engage")
        self.engage_requested = True
        self.disarm_requested = False
        return "offboard and arm requested; sent once the setpoint stream has warmed up"

    def request_disarm(self) -> str:
        self._new_request("disarm")
        self.disarm_requested = True
        self.engage_requested = False
        return "disarm requested"

    # -- the tick ------------------------------------------------------------------------------------

    def _stream_conditions(self, now: float) -> list[str]:
        missing = []
        if now - self.last_thrust_s > self.config.thrust_timeout_s:
            missing.append("thrust_cmd")
        for name in ("vehicle_attitude", "vehicle_local_position"):
            if not self.fresh(name, now):
                missing.append(name)
        return missing

    def _note_staleness(self, now: float) -> None:
        for name, t in self.topics.items():
            fresh = t.fresh(now)
            if t.was_fresh and not fresh:
                t.stale_events += 1
                self.events.append(f"PX4 {name} older than {t.timeout_s:g} s: stale")
            elif fresh and not t.was_fresh and t.stale_events:
                self.events.append(f"PX4 {name} fresh again")
            t.was_fresh = fresh

    def step(self, now: float) -> tuple[bool, list[Command]]:
        self._note_staleness(now)
        engaged = self.is_engaged(now)
        missing = self._stream_conditions(now)
        commands = self._disarm_commands(now) + self._loss_commands(now)
        if missing:
            if self.stream_since_s is not None:
                if "thrust_cmd" in missing:
                    self.timeouts += 1
                why = " and ".join(
                    f"thrust_cmd silent for more than {self.config.thrust_timeout_s:g} s" if m == "thrust_cmd" else
                    f"PX4 {m} stale" for m in missing
                )
                self.events.append(f"{why}: offboard setpoints stopped")
                if engaged:
                    commands += self._start_loss(now)
                if self.engage_requested and not engaged:
                    self.events.append("pending offboard/arm request cancelled")
                    self._finish(False, f"cancelled: {why}")
                self.engage_requested = False
            self.stream_since_s = None
            return False, commands
        if self.stream_since_s is None:
            self.stream_since_s = now
            self.events.append("thrust_cmd and PX4 data fresh: streaming offboard setpoints")
        stream_warm = now - self.stream_since_s >= self.config.warmup_s
        if self.engage_requested and stream_warm and now >= self._next_try_s:
            if engaged:
                self.engage_requested = False
                self.events.append("PX4 in offboard and armed")
                self._finish(True, "PX4 in offboard and armed")
            elif self._tries >= self.config.max_retries:
                self.engage_requested = False
                text = f"PX4 did not enter offboard/armed after {self._tries} tries; giving up"
                self.events.append(text)
                self._finish(False, text)
            else:
                self._tries += 1
                self._next_try_s = now + self.config.retry_s
                if self.nav_state != NAVIGATION_STATE_OFFBOARD:
                    commands.append(OFFBOARD_MODE_COMMAND)
                if self.arming_state != ARMING_STATE_ARMED:
                    commands.append(Command(VEHICLE_CMD_COMPONENT_ARM_DISARM, 1.0))
        for cmd in commands:
            self._sent[cmd.command] = now
        return True, commands

    def _start_loss(self, now: float) -> list[Command]:
        self.losses += 1
        action = self.config.on_thrust_loss
        if action not in LOSS_COMMANDS:
            self.events.append("PX4 keeps flying the last setpoint until COM_OF_LOSS_T, then runs COM_OBL_RC_ACT")
            return []
        self.loss_pending = action
        self._loss_tries = 0
        self._next_loss_s = -math.inf
        self.events.append(f"on_thrust_loss {action}: commanding PX4 to {action} now")
        return self._loss_commands(now)

    def _loss_commands(self, now: float) -> list[Command]:
        action = self.loss_pending
        if action is None or now < self._next_loss_s:
            return []
        if self.nav_state == LOSS_NAV_STATES[action] or self.arming_state == ARMING_STATE_DISARMED:
            self.loss_pending = None
            return []
        if self._loss_tries >= self.config.max_retries:
            self.events.append(f"PX4 did not {action} after {self._loss_tries} tries")
            self.loss_pending = None
            return []
        self._loss_tries += 1
        self._next_loss_s = now + self.config.retry_s
        cmd = LOSS_COMMANDS[action]
        self._sent[cmd.command] = now
        return [cmd]

    def _disarm_commands(self, now: float) -> list[Command]:
        if not self.disarm_requested or now < self._next_try_s:
            return []
        if self.arming_state == ARMING_STATE_DISARMED:
            self.disarm_requested = False
            self._finish(True, "PX4 disarmed")
            return []
        if self._tries >= self.config.max_retries:
            self.disarm_requested = False
            self._finish(False, f"PX4 did not disarm after {self._tries} tries")
            return []
        self._tries += 1
        self._next_try_s = now + self.config.retry_s
        cmd = Command(VEHICLE_CMD_COMPONENT_ARM_DISARM, 0.0)
        self._sent[cmd.command] = now
        return [cmd]
