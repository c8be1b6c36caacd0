"""The px4_bridge's lockstep handshake, free of ROS: when a simulator tick may finish.

In lockstep the bridge relays each /clock tick of the simulator to the controller and finishes the
tick (sends the setpoints that are due, acknowledges it) once the controller's thrust_cmd for it has
arrived. :class:`LockstepRelay` holds the counting; the node does the I/O. Times are wall-clock
seconds (``time.monotonic()``): the wait for a stalled controller is wall time, the simulated time
stands still meanwhile.

- A clock is relayed once the controller is there (subscribes the relayed clock and publishes
  thrust_cmd); before that the simulator waits, and the watchdog relays the last clock when it appears.
- One thrust_cmd answers each relayed clock. A live controller is waited for until it has answered
  every clock relayed so far (after a stall it catches up while the simulator waits), so that each
  tick flies the command computed for it.
- No thrust_cmd within ``wait_s``: the tick finishes without it, and the following ticks do not wait
  until a thrust_cmd arrives again (a stopped controller's clocks may be dropped: counting restarts).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

MAX_START_RESENDS = 10  # the first clock is sent at most this many more times before ticking on without


class Watchdog(Enum):
    """What the periodic watchdog asks the node to do."""

    NOTHING = 0
    RELAY = 1  # the controller appeared: relay the clock that waits
    TIMEOUT = 2  # no thrust_cmd in time: finish the tick without it
    RESEND = 3  # no answer yet since the start: send the same clock again (the controller answers a repeat)


@dataclass
class LockstepRelay:
    """Counting of the clocks relayed to the controller and of its answers (see the module docstring)."""

    wait_s: float
    awaiting_until_s: float | None = None  # wall deadline of the thrust_cmd of the open tick
    outstanding: int = 0  # relayed clocks the controller has not answered yet
    thrust_absent: bool = False  # a tick timed out: tick on without waiting until a thrust_cmd arrives
    started: bool = False  # a clock has been relayed
    clock_waiting: bool = False  # a clock has arrived (the watchdog may relay it before the start)
    answered: bool = False  # the controller has answered a clock at least once
    resends: int = 0  # clocks sent again before the first answer

    @property
    def tick_open(self) -> bool:
        return self.awaiting_until_s is not None

    def close(self) -> None:
        """The open tick is finished (the node sends and acknowledges it)."""
        self.awaiting_until_s = None

    def on_clock(self, controller_ready: Callable[[], bool]) -> bool:
        """A clock arrived (after the node finished any open tick): True if it is to be relayed now."""
        self.clock_waiting = True
        return self.started or controller_ready()

    def relayed(self, wall_s: float) -> bool:
        """The node relays the clock now; True if the tick is to finish at once (the controller is absent)."""
        self.started = True
        self.awaiting_until_s = wall_s + self.wait_s
        self.outstanding += 1
        return self.thrust_absent

    def on_thrust(self, wall_s: float) -> bool:
        """A thrust_cmd arrived: True if the open tick is to finish now."""
        self.outstanding = max(0, self.outstanding - 1)
        self.thrust_absent = False
        self.answered = True
        if self.awaiting_until_s is None:
            return False
        if self.outstanding == 0:
            return True
        self.awaiting_until_s = wall_s + self.wait_s  # the controller catches up: wait for the next answer
        return False

    def watchdog(self, wall_s: float, controller_ready: Callable[[], bool]) -> Watchdog:
        if not self.started:
            return Watchdog.RELAY if self.clock_waiting and controller_ready() else Watchdog.NOTHING
        if self.awaiting_until_s is not None and wall_s > self.awaiting_until_s:
            if not self.answered and self.resends < MAX_START_RESENDS:
                # discovery is not symmetric: the controller's thrust_cmd writer may not have matched the
                # bridge's reader when it answered the first clock, and that answer is lost for good
                self.resends += 1
                self.awaiting_until_s = wall_s + self.wait_s
                return Watchdog.RESEND
            self.thrust_absent = True
            self.outstanding = 0
            return Watchdog.TIMEOUT
        return Watchdog.NOTHING
