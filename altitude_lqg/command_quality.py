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
    u = np.asarray(u, dtype=float)
    x = u - u.mean()
    power = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(x.size, dt)
    total = power[1:].sum()
    return {
        "u_std": float(u.std()),
        "u_step_max": float(np.abs(np.diff(u)).max()),
        "u_hf_fraction": float(power[f > HF_HZ].sum() / total) if total > 0 else 0.0,
    }
