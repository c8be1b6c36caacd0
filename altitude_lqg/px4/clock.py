"""PX4's clocks against ROS time, free of ROS: the bridge's live mapping and a bag's alignment.

PX4 stamps its messages (``timestamp``, ``timestamp_sample``) in microseconds. What clock that is depends
on ``UXRCE_DDS_SYNCT`` (PX4's default: on):

- on: PX4's uXRCE-DDS client measures the offset between PX4's clock and the agent's and shifts every
  ``/fmu/out`` stamp into the agent's clock (and ``/fmu/in`` stamps back, clamped to PX4's now), so the
  stamps are the agent host's system time: ROS time when the bridge runs on that clock, with the
  transport delay already removed. PX4 then publishes ``/fmu/out/timesync_status`` (10 Hz).
- off: the stamps count from PX4's boot, and no timesync_status is published.

:class:`Px4ClockMapper` serves both: it learns the offset ``received - stamp`` (its minimum over a
window: the transport only adds delay) and uses it, except while PX4 says it synchronises
(:meth:`Px4ClockMapper.on_timesync`) and the stamps are that close to the reception time: then they
are ROS time as they are (the minimum would add the constant part of the delay back). A step of the
offset (a reboot, a re-synchronisation, an agent restart) restarts the estimate.

:func:`clock_offset_us` is the same minimum for a recorded bag (stamps against the recorder's log times).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

SYNCED_MAX_OFFSET_S = 0.5  # PX4 syncs and its stamps are this close to reception: they are this clock
TIMESYNC_FRESH_S = 1.0  # timesync_status (10 Hz) older than this: PX4 is not known to synchronise


class Px4ClockMapper:
    """PX4 stamps [us] -> ROS time [s]: ros = px4_us * 1e-6 + offset (see the module docstring).

    ``observe(px4_us, received_s)`` feeds a message's PX4 ``timestamp`` and its reception time. The
    offset is the smallest (received - stamp) over the last ``window`` observations. A stamp that jumps
    back by more than ``reboot_s`` restarts the estimate at once (PX4 rebooted); ``step_samples``
    observations in a row all more than ``step_s`` above the minimum restart it from them (the clock
    stepped back by less: PX4 re-synchronised, or the agent restarted).
    """

    def __init__(self, window: int = 200, reboot_s: float = 1.0, step_s: float = 0.05, step_samples: int = 10) -> None:
        self.window = int(window)
        self.reboot_s = float(reboot_s)
        self.step_s = float(step_s)
        self.step_samples = int(step_samples)
        self._offsets: deque[float] = deque(maxlen=self.window)
        self._last_px4_s = -math.inf
        self._above = 0  # observations in a row above the minimum by more than step_s
        self.resets = 0
        self.steps = 0
        self._timesync_s = -math.inf  # reception time of PX4's last timesync_status
        self._last_received_s = -math.inf

    @property
    def ready(self) -> bool:
        return bool(self._offsets)

    @property
    def min_offset_s(self) -> float:
        """The learnt offset: smallest (received - stamp) in the window [s]; NaN before any observation."""
        return min(self._offsets) if self._offsets else math.nan

    def synced(self, now_s: float) -> bool:
        """PX4 synchronises its stamps to this clock (timesync_status fresh, stamps within SYNCED_MAX_OFFSET_S)."""
        return now_s - self._timesync_s <= TIMESYNC_FRESH_S and abs(self.min_offset_s) <= SYNCED_MAX_OFFSET_S

    @property
    def offset_s(self) -> float:
        """The offset in use [s]: 0 while PX4's stamps are already this clock, else the learnt one."""
        if not self._offsets:
            return math.nan
        return 0.0 if self.synced(self._last_received_s) else self.min_offset_s

    def on_timesync(self, received_s: float) -> None:
        """PX4's timesync_status arrived: it shifts its stamps into the agent's clock (UXRCE_DDS_SYNCT on)."""
        self._timesync_s = received_s

    def observe(self, px4_us: int, received_s: float) -> None:
        px4_s = px4_us * 1e-6
        self._last_received_s = received_s
        if px4_s < self._last_px4_s - self.reboot_s:
            self._restart()
            self.resets += 1
        self._last_px4_s = px4_s
        offset = received_s - px4_s
        if self._offsets and offset > min(self._offsets) + self.step_s:
            self._above += 1
            if self._above >= self.step_samples:
                recent = list(self._offsets)[-(self.step_samples - 1):] if self.step_samples > 1 else []
                self._restart()
                self._offsets.extend(recent)
                self.steps += 1
        else:
            self._above = 0
        self._offsets.append(offset)

    def _restart(self) -> None:
        self._offsets.clear()
        self._above = 0

    def to_ros(self, px4_us: int) -> float:
        return px4_us * 1e-6 + self.offset_s

    def to_px4_us(self, ros_s: float) -> int:
        """A ROS time as a PX4 stamp; 0 before the first observation."""
        return max(0, round((ros_s - self.offset_s) * 1e6)) if self._offsets else 0

    def describe(self, now_s: float) -> str:
        """One line for diagnostics: which clock PX4's stamps are on."""
        if not self._offsets:
            return "no PX4 stamps yet"
        if self.synced(now_s):
            return "PX4 timesync on (UXRCE_DDS_SYNCT): stamps used as they are"
        if now_s - self._timesync_s <= TIMESYNC_FRESH_S:
            return (
                f"PX4 timesync on but its stamps are {self.min_offset_s:+.3f} s from this clock "
                "(another clock, e.g. use_sim_time): mapped by reception time"
            )
        return f"no PX4 timesync_status: stamps mapped by reception time (offset {self.min_offset_s:+.6f} s)"


def clock_offset_us(stamp_us: np.ndarray, log_ns: np.ndarray) -> float:
    """The offset [us] from a PX4 clock to a recorder's: min(log time - stamp) over the messages.

    Both UXRCE_DDS_SYNCT settings give a constant offset (near 0 when PX4 synchronises to the recorder's
    clock, the time since PX4's boot when not); the transport only adds delay, so the minimum is the
    closest to the offset itself. Messages with a stamp of 0 (not set) are left out.
    """
    stamp = np.asarray(stamp_us, dtype=np.int64)
    log_us = np.asarray(log_ns, dtype=np.int64) // 1000
    ok = stamp > 0
    if not ok.any():
        return math.nan
    return float(np.min(log_us[ok] - stamp[ok]))


def clock_kind(offset_s: float) -> str:
    """How a bag's PX4 stamps relate to its log times, for the report."""
    if abs(offset_s) <= SYNCED_MAX_OFFSET_S:
        return f"PX4 stamps on the recorder's clock (UXRCE_DDS_SYNCT on; offset {offset_s * 1e3:+.1f} ms)"
    return f"PX4 stamps {offset_s:+.3f} s from the recorder's clock (UXRCE_DDS_SYNCT off: time since PX4's boot)"
