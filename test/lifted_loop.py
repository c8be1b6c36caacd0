"""DigitalController flying the linear ZOH plant tick by tick over one lifted period: the independent
check of the lifted (monodromy) analysis in test_robustness.py and test_command_rate.py."""

from __future__ import annotations

import numpy as np

from altitude_lqg.analysis.robustness import zoh_plant_ss
from altitude_lqg.estimation.digital_controller import DigitalController


def fly_lifted_period(
    gains, obs, period: int, samples, lat: int, integrate: bool, commands=None, k: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """(state at the start, state after ``period`` ticks) in the lifted analysis' order.

    Sensor samples at ``samples`` (ticks in the period), corrected ``lat`` ticks later; ``integrate``:
    the integrator holds z_hat after each correction (integrate_estimate). ``commands``: the ticks at
    which a bridge passes k (u - u_trim) on and holds it in between (its register ends the state);
    None: the plant gets k (u - u_trim) every tick.
    """
    gd = zoh_plant_ss(gains.plant, gains.dt)
    xg = np.random.default_rng(3).normal(0, 1e-3, 3) * [1, 1, 1e2]
    ctl = DigitalController(gains)
    ctl.reset(z=1e-3, v=-2e-3, thrust_n=gains.hover_thrust_n + 0.05, x_i=1e-3)
    ctl.y_last = 4e-4
    sample, u_held = 2e-4, 3e-3  # a sample taken before the period; the bridge's last command (deviation)

    def state() -> np.ndarray:
        x = [*xg, ctl.z, ctl.v, ctl.dt_n, ctl.x_i, sample if lat else 0.0, ctl.y_last]
        return np.array(x if commands is None else [*x, u_held])

    state0 = state()
    released = {(j + lat) % period for j in samples}
    for j in range(period):
        if lat and j in released:
            ctl.correct(sample, obs)
        if lat and j in samples:
            sample = float(xg[0])
        if not lat and j in samples:
            ctl.correct(float(xg[0]), obs)
        if integrate and j in released:
            ctl.y_last = ctl.z  # as the estimator does for a source with integrate_estimate
        u = ctl.update(0.0)
        assert 0.0 < u < 1.0
        if commands is None or j in commands:
            u_held = k * (u - gains.u_trim)
        xg = gd.A @ xg + gd.B[:, 0] * u_held
    return state0, state()
