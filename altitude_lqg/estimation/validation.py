"""Sample validation at arrival: one small unit per source, shared by both estimators.

A converted altitude sample (or a converter's rejection reason) is accepted or rejected with one of
``REASONS``, counted per reason:

    non_finite / out_of_range   the value (or the stamp) is NaN/Inf, or absurd (|altitude| > 10 km)
    future_stamp / stale        the stamp lies ahead of the clock, or is older than the age limit
    out_of_order / duplicate    the stamp went back, or repeated
    frozen                      the same value bit for bit ``freeze_samples`` times in a row (a noisy
                                sensor never repeats itself): a stuck sensor
    gated                       counted by the estimator, when the innovation gate rejects it

A stamp of 0 means "not stamped": the stamp checks are skipped. The unit also keeps the source's
freshness (``fresh(now)``: an accepted sample within ``timeout_s``) and when it became fresh.
"""

from __future__ import annotations

import math

from altitude_lqg.plant.sensors import MAX_ABS_ALTITUDE_M

REASONS = (
    "non_finite",
    "out_of_range",
    "no_fix",
    "future_stamp",
    "stale",
    "out_of_order",
    "duplicate",
    "frozen",
    "gated",
)


class SampleValidator:
    """Arrival checks and freshness of one source."""

    def __init__(self, timeout_s: float, freeze_samples: int = 0) -> None:
        self.timeout_s = float(timeout_s)
        self.freeze_samples = int(freeze_samples)
        self.last_stamp = -math.inf
        self.last_arrival = -math.inf
        self.fresh_since = -math.inf
        self.last_value_m = math.nan
        self.repeats = 0
        self.accepted = 0
        self.rejected = dict.fromkeys(REASONS, 0)

    def fresh(self, now_s: float) -> bool:
        return now_s - self.last_arrival <= self.timeout_s

    def reject(self, reason: str) -> str:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return reason

    def check(
        self, value: float | str, stamp_s: float, now_s: float, max_age_s: float, future_tolerance_s: float
    ) -> str | None:
        """None if the sample is accepted (freshness updated), else the (counted) rejection reason.

        The converter's 'initialising' (GPS home not yet averaged) is returned uncounted."""
        if isinstance(value, str):
            return value if value == "initialising" else self.reject(value)
        if not math.isfinite(value):
            return self.reject("non_finite")
        if abs(value) > MAX_ABS_ALTITUDE_M:
            return self.reject("out_of_range")
        if stamp_s != 0.0:
            if not math.isfinite(stamp_s):
                return self.reject("non_finite")
            if stamp_s > now_s + future_tolerance_s:
                return self.reject("future_stamp")
            if now_s - stamp_s > max_age_s:
                return self.reject("stale")
            if stamp_s < self.last_stamp:
                return self.reject("out_of_order")
            if stamp_s == self.last_stamp:
                return self.reject("duplicate")
            self.last_stamp = stamp_s
        if self.freeze_samples:
            self.repeats = self.repeats + 1 if value == self.last_value_m else 0
            if self.repeats >= self.freeze_samples - 1:
                return self.reject("frozen")
        if not self.fresh(now_s):
            self.fresh_since = now_s
        self.last_arrival = now_s
        self.accepted += 1
        self.last_value_m = float(value)
        return None
