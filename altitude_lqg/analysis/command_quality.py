"""The thrust command's quality over a hover window (the command-quality issue's three figures).

    u_std          standard deviation of the command
    u_step_max     largest sample-to-sample step
    u_hf_fraction  fraction of the command's variance above ``HF_HZ`` (motor and ESC heating)

One definition for the offline evaluation (``fused_evaluation``) and the demo's flights over ROS.
"""

from __future__ import annotations

import numpy as np

HF_HZ = 10.0


def command_quality(u: np.ndarray, dt: float) -> dict[str, float]:
    """The three figures of the commands ``u`` sampled every ``dt`` seconds (at least two samples)."""
    return {k: float(v[0]) for k, v in command_quality_rows(np.asarray(u, dtype=float)[None, :], dt).items()}


def command_quality_rows(u: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """The same for each row of ``u`` (n, samples): a Monte Carlo batch's hover windows at once."""
    u = np.asarray(u, dtype=float)
    x = u - u.mean(axis=1, keepdims=True)
    power = np.abs(np.fft.rfft(x, axis=1)) ** 2
    f = np.fft.rfftfreq(u.shape[1], dt)
    total = power[:, 1:].sum(axis=1)
    high = power[:, f > HF_HZ].sum(axis=1)
    return {
        "u_std": u.std(axis=1),
        "u_step_max": np.abs(np.diff(u, axis=1)).max(axis=1),
        "u_hf_fraction": np.where(total > 0, high / np.where(total > 0, total, 1.0), 0.0),
    }
