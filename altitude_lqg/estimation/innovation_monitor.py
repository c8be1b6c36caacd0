"""What a run of gated samples means: the fused estimator's innovation gate and fault decisions, per vehicle.

Every sample's innovation e (with its predicted std s) passes the gate ``|e| <= gate_sigma s`` or is gated.
One gated sample decides nothing (an outlier of any size is simply not fused). A *run* of gated samples of
one source (a streak) is judged:

* a source other than the height reference, or any source on the ground: ``gate_max_consecutive`` gated
  in a row fault it (it is re-anchored at its first sample after ``recovery_s``: harmless, the frame is
  the reference's);
* the height reference in flight, from ``min_samples`` gated samples of one sign on: either the reference
  is wrong (a step, a jump: a **sensor fault**) or the filter is (a vehicle heavier than the design, before d
  has learnt it: **model error**). Two kinds of evidence tell them apart.

  The streak's start: one that began with a *jump* (the innovation stepped by more than ``JUMP_SIGMAS`` of
  its std between two samples: at 50 Hz a vehicle would need tens of m/s to do that, no model error does it)
  is a sensor step; one that grew out of the gate (a *ramp*) is the model running away from the sensor or a
  drift of the sensor.

  The other sources: over the streak, the reference's mean innovation m_r (information weighted) against the
  mean innovation m_o of every other source's samples in the same time (its variance v_o from their predicted
  stds). Model error moves every source's innovation by m_r, a fault only the reference's:

      LLR = log p(m_o | fault) - log p(m_o | model) = m_r (m_r - 2 m_o) / (2 v_o)

  A jump faults the reference (the estimator falls back to another source, as the LTR estimator does) unless
  the others say model error (LLR < -``decision_llr``: every source jumped together); a ramp faults it when
  LLR > ``decision_llr``, and is model error otherwise: the filter's z, z' and d are opened by the error
  (:meth:`~altitude_lqg.estimation.fusion_filter.FusedFilter.open_motion_uncertainty`), at most once per
  ``model_reset_interval_s``. With no other source a ramp is model error, and a jump is waited out for
  ``height_reset_s`` (a burst of outliers ends within it), then the frame is re-anchored to the sensor: its
  bias takes the step estimated from the streak's first samples, no estimate moves (PX4's EKF2 resets its
  height to the sensor after a sustained failure and its position controller shifts the setpoint by the
  reset, so the vehicle holds the altitude it flies at; it never dives by the step).

Vectorised over the vehicles of a batch (arrays of shape (n,)); one vehicle is a batch of one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from altitude_lqg.core.errors import UserError
from altitude_lqg.plant.sensors import SOURCES

ACCEPT, GATED, FAULT, MODEL_ERROR, FRAME_RESET = range(5)
VERDICTS = ("accept", "gated", "fault", "model_error", "frame_reset")
JUMP_SIGMAS = 3.0  # a streak begins with a jump when the innovation stepped by this many of its std at once
MIN_WINDOW_S = 0.05  # the shortest time a model error is taken to have built over (its z' and d uncertainty)


@dataclass(frozen=True)
class MonitorSettings:
    """The gate and the streak rules (see the module docstring); the node's parameters of the same names."""

    gate_sigma: float = 6.0
    gate_max_consecutive: int = 10
    min_samples: int = 3
    decision_llr: float = 7.0  # about 1000 : 1
    height_reset_s: float = 0.5
    model_reset_interval_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("gate_sigma", "decision_llr", "height_reset_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise UserError(f"monitor {name} must be positive, got {v!r}")
        if self.gate_max_consecutive < 1 or self.min_samples < 1:
            raise UserError("monitor gate_max_consecutive and min_samples must be >= 1")
        if not (math.isfinite(self.model_reset_interval_s) and self.model_reset_interval_s >= 0):
            raise UserError(f"monitor model_reset_interval_s must be >= 0, got {self.model_reset_interval_s!r}")


@dataclass
class Verdict:
    """Per vehicle: the action (``ACCEPT`` ... ``FRAME_RESET``), the streak's mean innovation [m] and its
    duration [s] (what a model error opens, what a frame reset shifts)."""

    action: np.ndarray
    mean_m: np.ndarray
    window_s: np.ndarray


class InnovationMonitor:
    """Gate streaks of every source of ``n`` vehicles."""

    def __init__(self, settings: MonitorSettings, n: int) -> None:
        self.settings = settings
        self.n = n
        shape = (len(SOURCES), n)
        self.streak = np.zeros(shape, dtype=int)
        self.t0 = np.zeros(shape)
        self.sum_e = np.zeros(shape)  # sum of e / s^2 over the streak
        self.sum_i = np.zeros(shape)  # sum of 1 / s^2
        self.jump = np.zeros(shape, dtype=bool)
        self.sign = np.zeros(shape)  # the streak's sign
        self.first_e = np.zeros(shape)  # sum of its first min_samples innovations (the step's estimate)
        self.last_e = np.zeros(shape)  # the last accepted innovation
        # every other source's evidence while the reference is streaking (per vehicle)
        self.other_e = np.zeros(n)
        self.other_i = np.zeros(n)
        self.last_model_reset = np.full(n, -math.inf)
        self.counts = {v: np.zeros(shape, dtype=int) for v in VERDICTS}

    def reset(self, source: str, mask: np.ndarray) -> None:
        """Forget ``source``'s streak for the selected vehicles (a re-anchored or faulted source)."""
        k = SOURCES.index(source)
        self.streak[k, mask] = 0

    def judge(
        self,
        source: str,
        e: np.ndarray,
        std: np.ndarray,
        now_s: float,
        is_reference: np.ndarray,
        flying: np.ndarray,
        present: np.ndarray,
        reference_streaking: np.ndarray,
    ) -> Verdict:
        """One sample of ``source`` for the ``present`` vehicles; ``reference_streaking``: the vehicles whose
        reference is in a streak (this sample is evidence for it when ``source`` is not their reference)."""
        st = self.settings
        k = SOURCES.index(source)
        n = self.n
        action = np.full(n, ACCEPT)
        mean = np.zeros(n)
        window = np.zeros(n)
        beyond = present & (np.abs(e) > st.gate_sigma * std)
        inv = 1.0 / (std * std)
        evidence = present & ~is_reference & reference_streaking
        if evidence.any():
            self.other_e += np.where(evidence, e * inv, 0.0)
            self.other_i += np.where(evidence, inv, 0.0)
        ok = present & ~beyond
        if ok.any():
            self.streak[k, ok] = 0
            self.last_e[k, ok] = e[ok]
        if beyond.any():
            flipped = beyond & (self.streak[k] > 0) & (np.sign(e) != self.sign[k])
            if flipped.any():  # a run of one sign is a step; alternating outliers start over
                self.streak[k, flipped] = 0
            first = beyond & (self.streak[k] == 0)
            if first.any():
                self.sign[k, first] = np.sign(e[first])
                self.first_e[k, first] = 0.0
                self.t0[k, first] = now_s
                self.sum_e[k, first] = 0.0
                self.sum_i[k, first] = 0.0
                self.jump[k, first] = (np.abs(e - self.last_e[k]) > JUMP_SIGMAS * std)[first]
                ref_first = first & is_reference
                self.other_e[ref_first] = 0.0
                self.other_i[ref_first] = 0.0
            self.streak[k, beyond] += 1
            early = beyond & (self.streak[k] <= self.settings.min_samples)
            self.first_e[k, early] += e[early]
            self.sum_e[k, beyond] += (e * inv)[beyond]
            self.sum_i[k, beyond] += inv[beyond]
            action[beyond] = GATED
            judged = beyond & is_reference & flying
            plain = beyond & ~judged  # another source, or on the ground: a run of gated samples faults it
            action[plain & (self.streak[k] >= st.gate_max_consecutive)] = FAULT
            if judged.any():
                self._judge_reference(k, judged, now_s, action, mean, window)
        for v, name in enumerate(VERDICTS):
            hit = present & (action == v)
            if hit.any():
                self.counts[name][k] += hit
        done = (action == FAULT) | (action == MODEL_ERROR) | (action == FRAME_RESET)
        if done.any():
            self.streak[k, done] = 0
        return Verdict(action, mean, window)

    def _judge_reference(
        self, k: int, judged: np.ndarray, now_s: float, action: np.ndarray, mean: np.ndarray, window: np.ndarray
    ) -> None:
        st = self.settings
        ready = judged & (self.streak[k] >= st.min_samples)
        if not ready.any():
            return
        m_r = self.sum_e[k] / np.where(self.sum_i[k] > 0, self.sum_i[k], 1.0)
        dur = now_s - self.t0[k]
        others = self.other_i > 0
        v_o = 1.0 / np.where(others, self.other_i, 1.0)
        m_o = self.other_e * v_o
        llr = np.where(others, m_r * (m_r - 2.0 * m_o) / (2.0 * v_o), 0.0)
        jump = self.jump[k]
        says_model = others & (llr < -st.decision_llr)
        fault = ready & others & ~says_model & (jump | (llr > st.decision_llr))
        model = ready & ~fault & (says_model | ~jump)
        reset = ready & jump & ~others & (dur >= st.height_reset_s)
        may_reset = now_s - self.last_model_reset >= st.model_reset_interval_s
        model_now = model & may_reset
        self.last_model_reset[model_now] = now_s
        action[fault] = FAULT
        action[model_now] = MODEL_ERROR
        action[reset] = FRAME_RESET
        mean[ready] = m_r[ready]
        mean[reset] = self.first_e[k, reset] / st.min_samples  # the step, before the dead-reckoning drifted
        window[ready] = np.maximum(dur[ready], MIN_WINDOW_S)
