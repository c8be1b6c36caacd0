"""Identification of the plant (section 4.1, eq. 10) from recorded thrust command and altitude.

Model (eqs 7-8 divided by m; only these three parameters follow from altitude and thrust, see
docs/derivation.md section 5, "Identification and identifiability")::

    z'' = a f - g - b z',   f' = (Tc - f) / tau,   a = Tmax / m,  b = zeta / m

Method
------
1. Altitude from the source exactly as the controller converts it (``sensors.altitude_series``: the
   node's validity rules; ISA altitude relative to the first valid pressure, GPS altitude relative to
   the mean of the first 10 fixes, pose z relative to the first pose), on the sensor's header
   stamps when they share the log clock (so a sensor's latency is not mistaken for thrust lag),
   else on the log times. The thrust command is held (ZOH)
   from each log time to the next.
2. Airborne part: smoothed altitude above the ground level (its 1st percentile) by a threshold set
   by the measured noise, minus a margin after each take-off and before each landing (ground
   contact is not in the model). It is cut into windows of equal length (a few seconds; longer for
   a slow, noisy source).
3. Simulation of the linear model from the recorded command, exactly (modal form, each first-order
   mode discretised exactly for a piecewise-constant input, ``scipy.signal.lfilter``), once over the
   whole record. Within each window the response is this particular solution plus a homogeneous one
   with two free coefficients (the window's initial z and z'; the thrust state needs none, it follows
   the known command); for fixed (tau, a, b) they are solved in closed form (variable projection), so
   the fit is driven by the dynamics and open-loop drift never accumulates.
4. Cost J of eq. (10): sum (z_sim - z)^2 + alpha1 (z'_sim - z')^2 + alpha2 (z''_sim - z'')^2, where the
   derivatives of BOTH the measurement and the simulation are taken with the same Savitzky-Golay
   filter (window from the source's noise and rate). Smoothing the measurement only would bias the
   fit (the smoothed z'' lags and is attenuated); applying the same linear filter to both keeps the
   cost unbiased while keeping the paper's weighting of derivatives. Each derivative term is divided
   by its filter's noise gain (so all three terms carry the same measurement noise and alpha1,
   alpha2 are relative weights): in the paper's raw units the z'' term (noise about 0.3 m/s^2)
   outweighs the z term (1-5 cm) by 20-500 times, and on simulated flights that made tau 1.5-3 times
   less precise and its intervals too narrow. Minimised with ``scipy.optimize.least_squares`` over
   (log tau, a, b) from the best of a coarse scan over tau.
   Closed-loop caveat: when the altitude source is the one the controller flew on, its noise drives
   the thrust command, and every derivative term (a filter over neighbouring samples, so over noise
   the command has already reacted to) correlates residual and model; the z term alone does not.
   Over 200 plants of the Table 1 box (60 s flights, flown and identified on the same source;
   ``benchmarks/bench_identify.py --plants 200``) the paper's alpha1 = 1, alpha2 = 0.5 biased tau
   (+1.8 % on average for pressure, errors up to +62 % for short lags) and its 95 % intervals held
   the truth in 91.5 % (pressure) and 92 % (SLAM) of the flights; with the z term alone the median
   error of tau fell (pressure 2.8 % -> 1.9 %, SLAM 0.58 % -> 0.42 %) and, with the intervals of
   step 5, the coverage is about 95 %. So the defaults are alpha1 = alpha2 = 0 (the z term of
   eq. 10); ``--alpha1 1 --alpha2 0.5`` gives the paper's weights, for flights where the identified
   source was not in the loop.
5. Uncertainty: from the Jacobian at the optimum, clustered by window (residuals within a window are
   strongly correlated by the smoothing and the closed loop, windows are nearly independent): the
   leave-one-window-out jackknife (each window's removal applied as one Gauss-Newton step from the
   optimum), which unlike the plain sandwich is not too small for 8-10 windows of unequal
   information; never smaller than the i.i.d. estimate; 95 % intervals with Student-t quantiles for
   (windows - 1) degrees of freedom. tau's interval is formed on log tau (positive, asymmetric). A
   short flight (one window) uses contiguous blocks of at least 1 s of its window as the clusters.

Gravity is known (plant file, 9.81) and no constant acceleration bias is fitted: with a bias, Tmax/m
would no longer be fixed by the hover trim (a u_trim = g), the strongest information in any flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.ndimage
import scipy.optimize
import scipy.signal
import scipy.special
from numpy.lib.stride_tricks import sliding_window_view

from altitude_lqg.core.errors import UserError
from altitude_lqg.identification.bags import TopicSeries, bag_topics, read_topics, resolve_topic
from altitude_lqg.plant.model import GRAVITY, PlantBox, PlantParams
from altitude_lqg.plant.sensors import SOURCES, altitude_series

THRUST_TOPIC = "thrust_cmd"
STAMPED_THRUST_TOPIC = "thrust_setpoint"  # the same command with the tick's stamp: preferred when recorded
SOURCE_TOPICS = {"pressure": "sensors/pressure", "gps": "sensors/gps", "slam": "slam/pose", "px4": "px4/altitude"}
SOURCE_TYPES = {
    "pressure": ("sensor_msgs/msg/FluidPressure",),
    "gps": ("sensor_msgs/msg/NavSatFix",),
    "slam": ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry"),
    "px4": ("geometry_msgs/msg/PoseWithCovarianceStamped",),  # the px4_bridge's px4/altitude
}
THRUST_TYPES = ("std_msgs/msg/Float64", "geometry_msgs/msg/Vector3Stamped")

ACC_NOISE_TARGET = 0.3  # [m/s^2] std of the smoothed z'' the Savitzky-Golay window is chosen for
SG_POLYORDER = 3
MIN_WINDOW_S = 6.0
MARGIN_S = 1.0  # excluded after take-off and before landing
IDLE_THRUST = 0.05  # a command below this on a flat record: motors at idle, on the ground
THRUST_GAP_S = 0.05  # a longer gap between thrust commands: the ZOH between them is not what was flown
GAP_MEMORY_S = 0.5  # a gap this long before a window still matters (thrust lag, velocity)
MIN_WINDOWS = 2
SHORT_MIN_S = 2.0  # a flight without MIN_WINDOWS windows: one airborne stretch this long is fitted alone
SHORT_BLOCKS_MAX = 8  # its covariance: blocks of the one window as clusters, at most this many,
SHORT_BLOCK_S = 1.0  # each at least this long
TAU_BOUNDS = (1e-3, 0.3)  # [s]; 1/tau must stay well above b (distinct modes)
B_BOUNDS = (1e-3, 2.0)  # [1/s]
TAU_REL_HALFWIDTH_MAX = 0.10  # tau "poorly determined" when its 95 % interval is wider than +-10 %
ZETA_REL_HALFWIDTH_MAX = 0.25
TAU_SCAN = (0.005, 0.01, 0.02, 0.035, 0.05, 0.08, 0.12, 0.2)  # [s] starting values tried
MIN_EXCITATION_M = 0.5  # peak-to-peak of the smoothed altitude below this: hover only


@dataclass
class FlightData:
    """One bag's flight. t_u (k,), u (k,): thrust command log times [s] and values (normalised Tc);
    t_y (n,), y (n,): altitude times [s] and altitude [m] above the source's origin. Times are
    seconds from the first thrust message."""

    bag: str
    source: str
    t_u: np.ndarray
    u: np.ndarray
    t_y: np.ndarray
    y: np.ndarray
    time_base: str  # "header" (sensor stamps) or "log" (receive times)
    rejected_samples: int = 0
    warnings: list[str] = field(default_factory=list)
    info: dict = field(default_factory=dict)  # what was read and how (PX4 logs: topics, thrust curve)
    # (n,) altitude samples the recorded command describes (None: all); a PX4 log: PX4 flew the logged
    # setpoints there (offboard, armed, not landed for a bridge bag; not landed for a ULog)
    valid_y: np.ndarray | None = None


def regularise_command_times(log_time_s: np.ndarray) -> tuple[np.ndarray, float]:
    """Command times [s] from receive times that come in bursts; returns (times, fraction repeated).

    thrust_cmd carries no stamp, so its log (receive) time is all there is. A recorder that drains
    queued messages in batches gives a batch one receive time (and, on sim time, a stale one), so
    log times repeat and then jump. The controller publishes once per tick, so the message order is
    reliable: such times are replaced by a uniform grid at the mean rate plus a slow offset (running
    median over about 2000 messages, which follows lost messages and rate changes, not the bursts).
    Regular log times (under 10 % repeats) are returned unchanged, with fraction 0.
    """
    n = log_time_s.shape[0]
    if n < 100:
        return log_time_s, 0.0
    repeated = float(np.mean(np.diff(log_time_s) <= 0))
    if repeated < 0.10:
        return log_time_s, 0.0
    dt = (log_time_s[-1] - log_time_s[0]) / (n - 1)
    grid = log_time_s[0] + dt * np.arange(n)
    offset = scipy.ndimage.median_filter(log_time_s - grid, size=min(2001, n - (1 - n % 2)), mode="nearest")
    return np.maximum.accumulate(grid + offset), repeated


def _altitude(series: TopicSeries, source: str) -> tuple[np.ndarray, int]:
    """Altitude [m] of each sample as the controller converts it (``sensors.altitude_series``: same
    validity rules, same frame origin); NaN for rejected samples."""
    try:
        z, valid, _ = altitude_series(source, series.values)
    except UserError:
        raise UserError(f"topic {series.topic} has no valid {source} sample") from None
    return z, int((~valid).sum())


def _source_of(msgtype: str) -> str | None:
    return next((s for s, types in SOURCE_TYPES.items() if msgtype in types), None)


def load_flight(
    bag: str | Path,
    source: str | None = None,
    thrust_topic: str | None = None,
    altitude_topic: str | None = None,
) -> FlightData:
    """Read thrust command and altitude of one bag; UserError on every bad input.

    Without ``thrust_topic`` the stamped command (thrust_setpoint) is read when the bag has it, else
    thrust_cmd: stamps are the ticks' times, where receive times are the recorder's (bursty under load).
    """
    if source is not None and source not in SOURCES:
        raise UserError(f"unknown altitude source '{source}' (one of: {', '.join(SOURCES)})")
    thrust_topic = thrust_topic or _default_thrust_topic(bag)
    topic = altitude_topic or SOURCE_TOPICS[source or "pressure"]
    allowed = SOURCE_TYPES[source] if source else tuple(t for ts in SOURCE_TYPES.values() for t in ts)
    # the types as a list per requested name: the same topic given for both must fail the thrust check
    series = read_topics(bag, [thrust_topic, topic], [THRUST_TYPES, allowed])
    thrust, alt = series
    source = source or _source_of(alt.msgtype) or "pressure"
    u = thrust.values
    bad = ~(np.isfinite(u) & (u >= -1e-9) & (u <= 1.0 + 1e-9))
    if bad.any():
        i = int(np.argmax(bad))
        raise UserError(
            f"bag {bag}: {bad.sum()} thrust commands on {thrust.topic} outside [0, 1] (first {float(u[i]):.6g} at "
            f"{thrust.log_time_s[i] - thrust.log_time_s[0]:.3f} s); expected the normalised command Tc"
        )
    u = np.clip(u, 0.0, 1.0)
    z, rejected = _altitude(alt, source)
    warnings: list[str] = []
    t_u, command_times, bursty = _command_times(thrust)
    if command_times == "rebuilt":
        warnings.append(
            f"log times of {thrust.topic} are bursty ({100 * bursty:.0f} % repeat the previous one, as a recorder "
            "that takes queued messages in batches writes them); command times rebuilt from the message order"
        )
    time_base = "log"
    t_alt = alt.log_time_s
    # a publisher that leaves the header empty stamps every message 0; sim-time stamps may start at 0
    if alt.stamp_s is not None and np.any(alt.stamp_s + alt.origin_ns / 1e9 != 0):
        lag = _stamp_lag_s(alt)
        if _on_log_clock(lag):
            t_alt, time_base = alt.stamp_s, "header"
        else:
            warnings.append(
                f"header stamps of {alt.topic} are {lag:.3g} s off the log clock (another clock); "
                "using log times, so the sensor latency adds to the identified thrust lag"
            )
    if rejected:
        warnings.append(f"{rejected} altitude samples of {alt.topic} rejected (no fix, not finite or out of range)")
    keep = np.isfinite(z)
    t0 = t_u[0]
    t_y, z = t_alt[keep] - t0, z[keep]
    order = np.argsort(t_y, kind="stable")
    t_y, z = t_y[order], z[order]
    uniq = np.concatenate([[True], np.diff(t_y) > 0])
    return FlightData(
        bag=str(bag),
        source=source,
        t_u=t_u - t0,
        u=u,
        t_y=t_y[uniq],
        y=z[uniq],
        time_base=time_base,
        rejected_samples=rejected,
        warnings=warnings,
        # command times: "header" (the ticks' stamps), "log" (receive times) or "rebuilt" (bursty log)
        info={"thrust_topic": thrust.topic, "command_times": command_times},
    )


def _default_thrust_topic(bag: str | Path) -> str:
    try:
        resolve_topic(STAMPED_THRUST_TOPIC, bag_topics(bag), Path(bag))
    except UserError:  # not recorded (or the bag is unreadable: read_topics says why)
        return THRUST_TOPIC
    return STAMPED_THRUST_TOPIC


def _stamp_lag_s(series: TopicSeries) -> float:
    """Median of log time minus header stamp [s] (a series with stamps)."""
    assert series.stamp_s is not None
    return float(np.median(series.log_time_s - series.stamp_s))


def _on_log_clock(lag_s: float) -> bool:
    """Header stamps this far behind the log times are on the recorder's clock (transport and latency)."""
    return -0.05 <= lag_s <= 1.0


def _command_times(thrust: TopicSeries) -> tuple[np.ndarray, str, float]:
    """Command times [s from the bag's origin], where they come from ("header": the ticks' stamps, "log":
    receive times, "rebuilt": from a bursty log) and the fraction of repeated log times."""
    stamp = thrust.stamp_s
    if stamp is not None and np.all(np.diff(stamp) > 0) and _on_log_clock(_stamp_lag_s(thrust)):
        return stamp, "header", 0.0
    t_u, bursty = regularise_command_times(thrust.log_time_s)
    return t_u, "rebuilt" if bursty else "log", bursty


@dataclass(frozen=True)
class Estimate:
    """A parameter estimate with its standard error and 95 % confidence interval (same units)."""

    value: float
    std: float
    ci95: tuple[float, float]


@dataclass
class FitTrace:
    """Measured vs simulated signals of the fit windows, for the Fig. 4 plot: arrays (windows, n)."""

    t: np.ndarray
    z_meas: np.ndarray
    z_sim: np.ndarray
    v_meas: np.ndarray  # Savitzky-Golay derivatives of the measurement (NaN at window edges)
    v_sim: np.ndarray  # exact derivatives of the simulation
    v_sim_smoothed: np.ndarray  # the simulation through the same filter: what the cost compares
    a_meas: np.ndarray
    a_sim: np.ndarray
    a_sim_smoothed: np.ndarray


@dataclass
class FlightFit:
    """Result for one flight; ratio parameters [s, m/s^2 per unit Tc, 1/s] and physical ones [kg, N, kg/s]."""

    bag: str
    source: str
    tau: Estimate
    tmax_over_m: Estimate
    zeta_over_m: Estimate
    m: Estimate
    tmax: Estimate
    zeta: Estimate
    mass_from: str
    cost: float
    windows: int
    airborne_s: float
    samples: int
    noise_std_m: float
    sg_window_s: float
    window_s: float
    rms_z_m: float
    rms_v_mps: float  # RMS of (simulated - measured) climb rate, both through the same smoothing
    time_base: str
    excited: bool
    tau_poorly_determined: bool
    zeta_poorly_determined: bool
    warnings: list[str]
    alpha1: float = 0.0
    alpha2: float = 0.0
    short_flight: bool = False  # one window only: intervals from that window's covariance
    info: dict = field(default_factory=dict)
    trace: FitTrace | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        out: dict = {"bag": self.bag, "source": self.source}
        for name in ("tau", "tmax_over_m", "zeta_over_m", "m", "tmax", "zeta"):
            e: Estimate = getattr(self, name)
            out[name] = e.value
            out[f"{name}_std"] = e.std
            out[f"{name}_ci95"] = list(e.ci95)
        out.update(
            alpha1=self.alpha1,
            alpha2=self.alpha2,
            mass_from=self.mass_from,
            cost=self.cost,
            windows=self.windows,
            airborne_s=self.airborne_s,
            samples=self.samples,
            noise_std_m=self.noise_std_m,
            sg_window_s=self.sg_window_s,
            window_s=self.window_s,
            rms_z_m=self.rms_z_m,
            rms_v_mps=self.rms_v_mps,
            time_base=self.time_base,
            short_flight=self.short_flight,
            excited=self.excited,
            tau_poorly_determined=self.tau_poorly_determined,
            zeta_poorly_determined=self.zeta_poorly_determined,
            warnings=list(self.warnings),
        )
        if self.info:
            out["input"] = dict(self.info)
        return out


def _robust_std(x: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def estimate_noise_std(y: np.ndarray, window: int = 11) -> float:
    """White-noise std [m] of a sampled altitude: robust spread of the residual from a local cubic
    (which follows the flight's accelerations), corrected for the part the local fit absorbs."""
    window = min(window, y.shape[0] - (1 - y.shape[0] % 2))
    if window < 7:
        return _robust_std(np.diff(y)) / math.sqrt(2.0)
    c = scipy.signal.savgol_coeffs(window, SG_POLYORDER, use="dot")
    resid = y[window // 2 : y.shape[0] - window // 2] - sliding_window_view(y, window) @ c
    return _robust_std(resid) / math.sqrt(1.0 - c[window // 2])


def sg_window(noise_std_m: float, period_s: float, max_len: int) -> int:
    """Smallest odd Savitzky-Golay length whose z'' noise is at most ACC_NOISE_TARGET."""
    length = SG_POLYORDER + 2 + (SG_POLYORDER + 1) % 2  # 5
    while length < max_len:
        c = scipy.signal.savgol_coeffs(length, SG_POLYORDER, deriv=2, delta=period_s, use="dot")
        if noise_std_m * float(np.linalg.norm(c)) <= ACC_NOISE_TARGET:
            break
        length += 2
    return min(length, max_len if max_len % 2 else max_len - 1)


def airborne_mask(t: np.ndarray, z_smooth: np.ndarray, threshold_m: float, margin_s: float = MARGIN_S) -> np.ndarray:
    """True where airborne: above ``threshold_m`` and at least ``margin_s`` from every crossing."""
    above = z_smooth > threshold_m
    edges = np.flatnonzero(np.diff(above.astype(np.int8)) != 0)
    keep = above.copy()
    for i in edges:
        tc = 0.5 * (t[i] + t[i + 1])
        keep &= np.abs(t - tc) >= margin_s
    return keep


class _Problem:
    """The vectorised cost of one flight: residual(theta) for theta = (log tau, a, b)."""

    def __init__(
        self,
        data: FlightData,
        windows: np.ndarray,
        period_s: float,
        sg_len: int,
        alpha1: float,
        alpha2: float,
        g: float,
        normalise: bool = True,
    ) -> None:
        self.g = g
        self.idx = windows  # (G, N) sample indices
        self.t = data.t_y[windows]
        self.s = self.t - self.t[:, :1]
        self.y = data.y[windows]
        self.sg_len = sg_len
        self.c1 = scipy.signal.savgol_coeffs(sg_len, SG_POLYORDER, deriv=1, delta=period_s, use="dot")
        self.c2 = scipy.signal.savgol_coeffs(sg_len, SG_POLYORDER, deriv=2, delta=period_s, use="dot")
        self.w1, self.w2 = math.sqrt(alpha1), math.sqrt(alpha2)
        if normalise:
            self.w1 /= float(np.linalg.norm(self.c1))
            self.w2 /= float(np.linalg.norm(self.c2))
        # fine grid for the exact simulation: the thrust log period, ZOH of the command at log times
        dtu = np.diff(data.t_u)
        h = float(np.median(dtu)) if dtu.size else 0.0
        if not h > 0:
            raise UserError(f"bag {data.bag}: thrust command log times do not advance")
        h = min(max(h, 2e-4), 0.02)
        t_end = float(self.t.max()) + 2 * h
        self.h = h
        self.t_grid = np.arange(data.t_u[0], t_end, h)
        # the command in force over [t_k, t_k + h): the last one logged by t_k, with half a step of
        # tolerance so that rounding or jitter of the log times cannot delay the command a whole step
        j = np.searchsorted(data.t_u, self.t_grid + 0.5 * h, side="right") - 1
        self.u_grid = data.u[np.clip(j, 0, None)]
        self.ry = self._op(self.y)

    def _op(self, x: np.ndarray) -> np.ndarray:
        """Residual operator [x; sqrt(a1) SG'(x); sqrt(a2) SG''(x)] per window: (..., N) -> (..., Nr)."""
        win = sliding_window_view(x, self.sg_len, axis=-1)
        return np.concatenate([x, self.w1 * (win @ self.c1), self.w2 * (win @ self.c2)], axis=-1)

    def _modes(self, tau: float, a: float, b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Modal states of the particular solution on the grid: poles, residues, states (3, M)."""
        w = self.u_grid - self.g / a
        poles = np.array([0.0, -b, -1.0 / tau])
        gain = a / tau
        res = np.array(
            [
                gain / ((poles[0] - poles[1]) * (poles[0] - poles[2])),
                gain / ((poles[1] - poles[0]) * (poles[1] - poles[2])),
                gain / ((poles[2] - poles[0]) * (poles[2] - poles[1])),
            ]
        )
        x = np.empty((3, w.shape[0]))
        x[0, 0] = 0.0
        x[0, 1:] = np.cumsum(w[:-1]) * self.h
        for i in (1, 2):
            lam = math.exp(poles[i] * self.h)
            x[i] = scipy.signal.lfilter([0.0, (lam - 1.0) / poles[i]], [1.0, -lam], w)
        return poles, res, x

    def _particular(self, tau: float, a: float, b: float, derivs: int = 0) -> list[np.ndarray]:
        poles, res, x = self._modes(tau, a, b)
        out = []
        for d in range(derivs + 1):
            sig = (res * poles**d) @ x
            out.append(np.interp(self.t, self.t_grid, sig))
        return out

    def _basis(self, b: float, deriv: int = 0) -> np.ndarray:
        """Homogeneous responses (G, N, 2): constant z and the velocity mode, from each window start.

        The thrust-lag state is not free: f follows the recorded command from the start of the record
        and forgets its initial value within a few tau, long before the first window (take-off margin).
        """
        s = self.s
        eb = np.exp(-b * s)
        if deriv == 0:
            cols = (np.ones_like(s), (1.0 - eb) / b)
        elif deriv == 1:
            cols = (np.zeros_like(s), eb)
        else:
            cols = (np.zeros_like(s), -b * eb)
        return np.stack(cols, axis=-1)

    def solve(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Projected residuals (G, Nr) and the optimal window coefficients (G, 2) for theta."""
        tau, a, b = math.exp(theta[0]), float(theta[1]), float(theta[2])
        (zp,) = self._particular(tau, a, b)
        target = self.ry - self._op(zp)
        basis = self._basis(b)
        rb = np.moveaxis(self._op(np.moveaxis(basis, -1, 1)), 1, -1)  # (G, Nr, 2)
        scale = np.linalg.norm(rb, axis=1, keepdims=True)
        scale[scale == 0] = 1.0
        rbs = rb / scale
        normal = np.einsum("gik,gil->gkl", rbs, rbs) + 1e-12 * np.eye(rbs.shape[-1])
        rhs = np.einsum("gik,gi->gk", rbs, target)
        coef = np.linalg.solve(normal, rhs[..., None])[..., 0]
        resid = target - np.einsum("gik,gk->gi", rbs, coef)
        return resid, coef / scale[:, 0, :]

    def residual(self, theta: np.ndarray) -> np.ndarray:
        return self.solve(theta)[0].ravel()

    def trace(self, theta: np.ndarray) -> FitTrace:
        tau, a, b = math.exp(theta[0]), float(theta[1]), float(theta[2])
        _, coef = self.solve(theta)
        parts = self._particular(tau, a, b, derivs=2)
        sims = [p + np.einsum("gnk,gk->gn", self._basis(b, d), coef) for d, p in enumerate(parts)]
        half = self.sg_len // 2

        def smoothed(x: np.ndarray, c: np.ndarray) -> np.ndarray:
            out = np.full_like(x, np.nan)
            out[:, half : x.shape[1] - half] = sliding_window_view(x, self.sg_len, axis=-1) @ c
            return out

        return FitTrace(
            self.t,
            self.y,
            sims[0],
            smoothed(self.y, self.c1),
            sims[1],
            smoothed(sims[0], self.c1),
            smoothed(self.y, self.c2),
            sims[2],
            smoothed(sims[0], self.c2),
        )


def _windows(mask: np.ndarray, t: np.ndarray, period_s: float, n: int) -> np.ndarray:
    """Index arrays (G, n) of consecutive samples inside ``mask`` runs without gaps."""
    gap = np.concatenate([[True], np.diff(t) > 2.5 * period_s])
    out = []
    i, size = 0, mask.shape[0]
    while i < size:
        if not mask[i]:
            i += 1
            continue
        j = i + 1
        while j < size and mask[j] and not gap[j]:
            j += 1
        count = (j - i) // n
        start = i + ((j - i) - count * n) // 2
        out.extend(np.arange(start + k * n, start + (k + 1) * n) for k in range(count))
        i = j
    return np.array(out, dtype=int).reshape(len(out), n)


def _drop_thrust_gaps(windows: np.ndarray, data: FlightData) -> tuple[np.ndarray, int]:
    """Windows without a thrust-command gap over THRUST_GAP_S in them or in the lag memory before."""
    dt = np.diff(data.t_u)
    big = np.flatnonzero(dt > max(THRUST_GAP_S, 5.0 * float(np.median(dt))))
    if not big.size or not windows.size:
        return windows, 0
    gap_start, gap_end = data.t_u[big], data.t_u[big + 1]
    w_start = data.t_y[windows[:, 0]] - GAP_MEMORY_S
    w_end = data.t_y[windows[:, -1]]
    hit = ((gap_start[None, :] < w_end[:, None]) & (gap_end[None, :] > w_start[:, None])).any(axis=1)
    return windows[~hit], int(hit.sum())


def _estimate(value: float, std: float, lo: float, hi: float) -> Estimate:
    return Estimate(float(value), float(std), (float(lo), float(hi)))


@dataclass
class Airborne:
    """Step 2's result: the airborne samples of a flight and the smoothing chosen for its noise."""

    period_s: float  # median altitude sample period
    noise_std_m: float  # white-noise std of the altitude
    sg_len: int  # Savitzky-Golay length (samples) for the derivatives of the cost
    z_smooth: np.ndarray  # (n,) smoothed altitude
    mask: np.ndarray  # (n,) True where airborne (with the take-off/landing margins)
    warning: str | None = None  # why the airborne part may be wrong


def airborne_part(data: FlightData) -> Airborne:
    """Step 2: noise, smoothing and the airborne samples of ``data``; UserError if never airborne."""
    bag = data.bag
    if data.t_y.shape[0] < 20 or data.t_u.shape[0] < 20:
        raise UserError(
            f"bag {bag}: flight too short ({data.t_u.shape[0]} thrust commands, {data.t_y.shape[0]} altitude samples)"
        )
    period = float(np.median(np.diff(data.t_y)))
    noise = max(estimate_noise_std(data.y), 1e-4)
    smooth_len = sg_window(noise, period, max_len=max(5, min(data.y.shape[0] // 4, 401)))
    if data.y.shape[0] > smooth_len:
        z_smooth = scipy.signal.savgol_filter(data.y, smooth_len, SG_POLYORDER, mode="interp")
    else:
        z_smooth = data.y
    c0 = scipy.signal.savgol_coeffs(smooth_len, SG_POLYORDER, use="dot")[smooth_len // 2]
    height = max(0.1, 4.0 * noise * math.sqrt(c0))
    # only where the thrust command is known: not before the first or after the last command
    known = (data.t_y >= data.t_u[0]) & (data.t_y <= data.t_u[-1])
    u_at_y = data.u[np.clip(np.searchsorted(data.t_u, data.t_y, side="right") - 1, 0, None)]
    if not known.any():
        raise UserError(f"bag {bag}: the altitude samples and the thrust commands do not overlap in time")
    if np.ptp(z_smooth[known]) < 2.0 * height:
        # one level all through: no take-off or landing in the record. Airborne (a recording started
        # in hover) if the motors run, on the ground if the command is at idle.
        mask = known & (float(np.median(u_at_y)) > IDLE_THRUST)
        if data.valid_y is not None:
            mask &= data.valid_y
        if not mask.any():
            raise UserError(
                f"bag {bag}: never airborne (altitude flat within {np.ptp(z_smooth):.2f} m, thrust command at idle)"
            )
        warning = (
            f"no take-off or landing found (smoothed altitude within {np.ptp(z_smooth):.2f} m, noise "
            f"{noise:.2f} m): the whole record is taken as airborne; any time on the ground in it biases Tmax/m"
        )
        return Airborne(period, noise, smooth_len, z_smooth, mask, warning)
    else:
        # ground level: a low percentile of the smoothed altitude, not 0, since the reference sample
        # itself is noisy (a GPS home fix is off by about a metre); a bag that never lands loses its
        # lowest level this way, which costs data but no accuracy
        ground = float(np.percentile(z_smooth[known], 1.0))
        mask = airborne_mask(data.t_y, z_smooth, ground + height) & known
        if data.valid_y is not None:
            mask &= data.valid_y  # where PX4 flew the logged command (px4_logs)
        if not mask.any():
            raise UserError(
                f"bag {bag}: never airborne (smoothed altitude never more than {height:.2f} m above the "
                f"ground level for over {2 * MARGIN_S:.0f} s)"
            )
    return Airborne(period, noise, smooth_len, z_smooth, mask)


def _longest_run(mask: np.ndarray, t: np.ndarray, period_s: float) -> int:
    """Samples in the longest gap-free run of ``mask``."""
    gap = np.concatenate([[True], np.diff(t) > 2.5 * period_s])
    best = run = 0
    for inside, new in zip(mask, gap, strict=True):
        run = (run + 1 if not new else 1) if inside else 0
        best = max(best, run)
    return best


def fit_windows(
    data: FlightData, air: Airborne, window_s: float | None, warnings: list[str]
) -> tuple[np.ndarray, int, bool]:
    """Step 2, continued: the airborne samples cut into gap-free windows (G, n) of equal length n;
    a warning appended for windows dropped over thrust-command gaps. A flight too short for
    MIN_WINDOWS windows is fitted on its longest airborne stretch if that is SHORT_MIN_S long
    (returned flag True); UserError if not even that."""
    period = air.period_s
    if window_s is None:
        window_s = max(MIN_WINDOW_S, 2.0 * air.sg_len * period)
    n_win = max(round(window_s / period), 2 * air.sg_len)
    windows = _windows(air.mask, data.t_y, period, n_win)
    windows, lost = _drop_thrust_gaps(windows, data)
    short = False
    if windows.shape[0] < MIN_WINDOWS:
        n_short = _longest_run(air.mask, data.t_y, period)
        if n_short * period >= SHORT_MIN_S and n_short >= 4 * air.sg_len:
            short_windows, lost = _drop_thrust_gaps(_windows(air.mask, data.t_y, period, n_short), data)
            if short_windows.shape[0]:
                windows, n_win, short = short_windows[:1], n_short, True
    if lost:
        warnings.append(
            f"{lost} fit windows dropped: the thrust command has gaps over {THRUST_GAP_S * 1000:.0f} ms there "
            "(messages lost by the recorder?)"
        )
    if not short and windows.shape[0] < MIN_WINDOWS:
        raise UserError(
            f"bag {data.bag}: flight too short: {float(air.mask.sum() * period):.1f} s airborne in gap-free "
            f"stretches, need at least {MIN_WINDOWS} windows of {n_win * period:.1f} s or one stretch of "
            f"{max(SHORT_MIN_S, 4 * air.sg_len * period):.1f} s"
        )
    if short:
        warnings.append(
            f"short flight: fitted on one airborne stretch of {n_win * period:.1f} s; its intervals come from "
            "that window alone (blocks of it as clusters) and are less reliable than over several windows"
        )
    return windows, n_win, short


@dataclass(frozen=True)
class StartPoint:
    """Step 3: where the least squares starts, its bounds and scales, for theta = (log tau, a, b)."""

    theta0: np.ndarray
    lower: list[float]
    upper: list[float]
    x_scale: list[float]


def initial_guess(
    problem: _Problem, data: FlightData, air: Airborne, g: float, prior: PlantParams, a_start: float | None = None
) -> StartPoint:
    """Step 3: a from the hover trim (a u_trim = g) unless ``a_start`` gives it (a PX4 log's hover thrust
    estimate), b from the prior, tau from a coarse scan."""
    u_air = np.interp(data.t_y[air.mask], problem.t_grid, problem.u_grid)
    a0 = g / max(float(np.median(u_air)), 1e-3) if a_start is None or not math.isfinite(a_start) else a_start
    a0 = min(max(a0, g * 1.05), g * 50)
    b0 = min(max(prior.zeta / prior.m, B_BOUNDS[0] * 2), B_BOUNDS[1] / 2)
    lower = [math.log(TAU_BOUNDS[0]), g * 1.0001, B_BOUNDS[0]]
    upper = [math.log(TAU_BOUNDS[1]), g * 100.0, B_BOUNDS[1]]
    # coarse scan over tau at the starting (a, b); the bounded fit starts from the best point
    scan = [(float(np.sum(problem.residual(np.array([math.log(t0), a0, b0])) ** 2)), t0) for t0 in TAU_SCAN]
    tau0 = min((c, t0) for c, t0 in scan if np.isfinite(c))[1] if any(np.isfinite(c) for c, _ in scan) else 0.05
    return StartPoint(np.array([math.log(tau0), a0, b0]), lower, upper, [0.5, 0.05 * a0, 0.05])


def least_squares_fit(problem: _Problem, start: StartPoint, bag: str) -> scipy.optimize.OptimizeResult:
    """Step 4: the bounded least squares of cost (10) from ``start``; UserError if it fails."""
    try:
        best = scipy.optimize.least_squares(
            problem.residual,
            start.theta0,
            bounds=(start.lower, start.upper),
            x_scale=start.x_scale,
            method="trf",
        )
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise UserError(f"bag {bag}: fit failed: {exc}") from None
    if not np.isfinite(best.cost):
        raise UserError(f"bag {bag}: fit failed (non-finite cost)")
    return best


@dataclass(frozen=True)
class Intervals:
    """Step 5: standard errors of theta = (log tau, a, b) and the 95 % intervals of (tau, a, b)."""

    se: np.ndarray  # (3,)
    quantile: float  # the Student-t quantile the intervals use
    half_log_tau: float  # half-width of tau's interval on log tau, before clipping
    tau_ci: tuple[float, float]
    a_ci: tuple[float, float]
    b_ci: tuple[float, float]


def cluster_labels(problem: _Problem, short: bool) -> np.ndarray:
    """Cluster of each residual row: its window; for a single short window, contiguous time blocks
    of it (each at least 4 smoothing lengths long), the derivative rows by their centre sample."""
    groups, n = problem.idx.shape
    rows = problem.ry.shape[1]
    if not short:
        return np.repeat(np.arange(groups), rows)
    span_s = float(problem.t[0, -1] - problem.t[0, 0])
    blocks = int(min(SHORT_BLOCKS_MAX, max(2, span_s // SHORT_BLOCK_S)))
    half = problem.sg_len // 2
    centres = np.arange(half, n - half)
    sample = np.concatenate([np.arange(n), centres, centres])
    return np.minimum(sample * blocks // n, blocks - 1)


def _jackknife_cov(jac: np.ndarray, labels: np.ndarray, scores: np.ndarray, groups: int) -> np.ndarray:
    """Leave-one-cluster-out covariance, each refit by one Gauss-Newton step from the optimum."""
    info = jac.T @ jac
    per = np.zeros((groups, 3, 3))
    np.add.at(per, labels, jac[:, :, None] * jac[:, None, :])
    deltas = np.stack([np.linalg.lstsq(info - per[k], scores[k], rcond=None)[0] for k in range(groups)])
    centred = deltas - deltas.mean(axis=0)
    return centred.T @ centred * (groups - 1) / groups


def cluster_robust_intervals(
    best: scipy.optimize.OptimizeResult, labels: np.ndarray, windows: int, g: float
) -> Intervals:
    """Step 5: jackknife covariance over the clusters ``labels`` (one per residual row), never below
    the i.i.d. one; Student-t quantiles for (clusters - 1) degrees of freedom."""
    resid, jac = best.fun, best.jac
    groups = int(labels.max()) + 1
    try:
        bread = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        bread = np.linalg.pinv(jac.T @ jac)
    scores = np.zeros((groups, 3))
    np.add.at(scores, labels, jac * resid[:, None])
    cov_cluster = _jackknife_cov(jac, labels, scores, groups)
    dof = max(resid.shape[0] - 3 - 2 * windows, 1)
    cov_iid = bread * float(resid @ resid) / dof
    se = np.sqrt(np.maximum(np.diag(cov_cluster), np.diag(cov_iid)))
    tq = float(scipy.special.stdtrit(max(groups - 1, 1), 0.975))  # Student-t quantile
    log_tau, a, b = best.x
    # intervals clipped to what the model admits: the search range of tau, a > g, b >= 0
    half_log = min(tq * se[0], 50.0) if math.isfinite(se[0]) else 50.0
    tau_ci = (max(math.exp(log_tau - half_log), TAU_BOUNDS[0]), min(math.exp(log_tau + half_log), TAU_BOUNDS[1]))
    a_ci = (max(a - tq * se[1], g), a + tq * se[1])
    b_ci = (max(b - tq * se[2], 0.0), b + tq * se[2])
    return Intervals(se, tq, half_log, tau_ci, a_ci, b_ci)


@dataclass(frozen=True)
class Flags:
    """Step 6: what the data could not determine."""

    excited: bool
    tau_poor: bool
    zeta_poor: bool


def quality_flags(
    theta: np.ndarray, start: StartPoint, ci: Intervals, air: Airborne, source: str, warnings: list[str]
) -> Flags:
    """Step 6: hover-only flights, poorly determined tau or zeta/m, estimates at a search bound;
    each with a warning appended to ``warnings``."""
    log_tau, _, b = theta
    tau = math.exp(log_tau)
    lower, upper = start.lower, start.upper
    at_bound = any(abs(theta[i] - lim[i]) < 1e-3 * max(1.0, abs(lim[i])) for i in range(3) for lim in (lower, upper))
    tau_rel = math.sinh(ci.half_log_tau)  # relative half-width of the interval before clipping
    tau_poor = tau_rel > TAU_REL_HALFWIDTH_MAX or abs(log_tau - lower[0]) < 1e-3 or abs(log_tau - upper[0]) < 1e-3
    zeta_poor = ci.quantile * ci.se[2] / b > ZETA_REL_HALFWIDTH_MAX
    ptp = float(np.ptp(air.z_smooth[air.mask]))
    excited = ptp >= MIN_EXCITATION_M
    if not excited:
        warnings.append(
            f"the flight does not excite the dynamics (hover only: altitude varies {ptp:.2f} m); "
            "only Tmax/m (from the hover trim) is determined, tau and zeta/m are not"
        )
    if tau_poor:
        warnings.append(
            f"tau is poorly determined: 95 % interval [{ci.tau_ci[0]:.4g}, {ci.tau_ci[1]:.4g}] s around {tau:.4g} s "
            f"({'+-' + format(100 * tau_rel, '.0f') + ' %' if tau_rel < 10 else 'the whole search range'}); "
            f"the {source} altitude cannot resolve the thrust lag"
        )
    if zeta_poor:
        warnings.append(f"zeta/m is poorly determined: 95 % interval [{ci.b_ci[0]:.4g}, {ci.b_ci[1]:.4g}] 1/s")
    if at_bound and not tau_poor:
        warnings.append("a parameter ended at its search bound; the estimate is unreliable")
    return Flags(excited, bool(tau_poor), bool(zeta_poor))


def fit_flight(
    data: FlightData,
    mass_kg: float,
    mass_from: str = "--mass",
    g: float = GRAVITY,
    alpha1: float = 0.0,
    alpha2: float = 0.0,
    prior: PlantParams | None = None,
    window_s: float | None = None,
    keep_trace: bool = False,
    normalise: bool = True,
    tmax_over_m_start: float | None = None,
) -> FlightFit:
    """Fit (tau, Tmax/m, zeta/m) to one flight; mass_kg scales them to (m, Tmax, zeta).

    ``tmax_over_m_start``: where the fit of Tmax/m starts (default: g over the median airborne command).

    ``normalise``: divide the z' and z'' terms of J by the noise gain of their smoothing filter, so
    alpha1 and alpha2 weigh terms of equal measurement noise (False: the paper's raw units).
    """
    for name, v in (("alpha1", alpha1), ("alpha2", alpha2)):
        if not (math.isfinite(v) and v >= 0):
            raise UserError(f"{name} must be a finite number >= 0, got {float(v):g}")
    if not (math.isfinite(mass_kg) and mass_kg > 0):
        raise UserError(f"mass must be a positive number of kg, got {float(mass_kg):g}")
    prior = prior or PlantParams()
    warnings = list(data.warnings)
    air = airborne_part(data)
    if air.warning:
        warnings.append(air.warning)
    windows, n_win, short = fit_windows(data, air, window_s, warnings)
    problem = _Problem(data, windows, air.period_s, air.sg_len, alpha1, alpha2, g, normalise)
    start = initial_guess(problem, data, air, g, prior, tmax_over_m_start)
    best = least_squares_fit(problem, start, data.bag)
    groups = windows.shape[0]
    ci = cluster_robust_intervals(best, cluster_labels(problem, short), groups, g)
    flags = quality_flags(best.x, start, ci, air, data.source, warnings)
    tau, a, b = math.exp(best.x[0]), float(best.x[1]), float(best.x[2])
    se, m = ci.se, mass_kg
    rms_z = float(np.sqrt(np.mean(best.fun.reshape(groups, -1)[:, : windows.shape[1]] ** 2)))
    trace = problem.trace(best.x)
    dv = trace.v_sim_smoothed - trace.v_meas  # same filter on both: the model's climb rate error
    rms_v = float(np.sqrt(np.nanmean(dv**2)))
    return FlightFit(
        bag=data.bag,
        source=data.source,
        tau=_estimate(tau, tau * se[0], *ci.tau_ci),
        tmax_over_m=_estimate(a, se[1], *ci.a_ci),
        zeta_over_m=_estimate(b, se[2], *ci.b_ci),
        m=_estimate(m, 0.0, m, m),
        tmax=_estimate(a * m, se[1] * m, ci.a_ci[0] * m, ci.a_ci[1] * m),
        zeta=_estimate(b * m, se[2] * m, ci.b_ci[0] * m, ci.b_ci[1] * m),
        mass_from=mass_from,
        cost=float(best.cost),
        windows=int(groups),
        airborne_s=float(air.mask.sum() * air.period_s),
        samples=int(windows.size),
        noise_std_m=float(air.noise_std_m),
        sg_window_s=float(air.sg_len * air.period_s),
        window_s=float(n_win * air.period_s),
        rms_z_m=rms_z,
        rms_v_mps=rms_v,
        time_base=data.time_base,
        short_flight=short,
        info=dict(data.info),
        excited=flags.excited,
        tau_poorly_determined=flags.tau_poor,
        zeta_poorly_determined=flags.zeta_poor,
        warnings=warnings,
        alpha1=float(alpha1),
        alpha2=float(alpha2),
        trace=trace if keep_trace else None,
    )


TABLE_PARAMS = ("m", "tau", "zeta", "tmax")
RATIO_PARAMS = ("tau", "tmax_over_m", "zeta_over_m")


def summarize(fits: list[FlightFit]) -> dict:
    """Table 1 style summary: nominal = median over flights, min and max of the per-flight estimates.

    With a single flight the min/max are its 95 % interval (there is no spread to take them from).
    """
    if not fits:
        raise UserError("no flights to summarise")
    out: dict = {"flights": len(fits), "nominal": {}, "min": {}, "max": {}}
    for name in (*TABLE_PARAMS, "tmax_over_m", "zeta_over_m"):
        est = [getattr(f, name) for f in fits]
        vals = np.array([e.value for e in est])
        out["nominal"][name] = float(np.median(vals))
        if len(fits) == 1:
            lo, hi = est[0].ci95
        else:
            lo, hi = float(vals.min()), float(vals.max())
        out["min"][name] = float(lo)
        out["max"][name] = float(hi)
    out["box_from"] = "95 % interval of the single flight" if len(fits) == 1 else "spread of the per-flight estimates"
    out["tau_poorly_determined"] = any(f.tau_poorly_determined for f in fits)
    return out


def plant_box(summary: dict, g: float = GRAVITY) -> PlantBox:
    """The summary as a :class:`PlantBox` (config/plant.yaml layout); bounds kept positive."""

    def params(key: str) -> PlantParams:
        sec = summary[key]
        return PlantParams(g=g, **{k: max(float(sec[k]), 1e-6) for k in TABLE_PARAMS})

    return PlantBox(nominal=params("nominal"), low=params("min"), high=params("max"))


def plot_fit(fit: FlightFit, path: str | Path) -> Path:
    """Fig. 4 style figure: measured vs simulated z, z', z'' over the fit windows, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = fit.trace
    if tr is None:
        raise ValueError("fit has no trace; call fit_flight(..., keep_trace=True)")
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    rows: list[tuple[str, np.ndarray, np.ndarray, np.ndarray | None]] = [
        ("z [m]", tr.z_meas, tr.z_sim, None),
        ("z' [m/s]", tr.v_meas, tr.v_sim, tr.v_sim_smoothed),
        ("z'' [m/s²]", tr.a_meas, tr.a_sim, tr.a_sim_smoothed),
    ]
    for ax, (label, meas, sim, sim_s) in zip(axes, rows, strict=True):
        for g in range(tr.t.shape[0]):
            first = g == 0
            ax.plot(tr.t[g], meas[g], color="tab:gray", lw=0.8, label="measured (smoothed)" if first else None)
            ax.plot(tr.t[g], sim[g], color="tab:red", lw=0.8, alpha=0.5, label="simulated" if first else None)
            if sim_s is not None:
                ax.plot(
                    tr.t[g],
                    sim_s[g],
                    color="tab:red",
                    lw=1.2,
                    ls="--",
                    label="simulated, same smoothing" if first else None,
                )
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(
        f"{Path(fit.bag).name} ({fit.source}): tau = {fit.tau.value:.4f} s, Tmax/m = {fit.tmax_over_m.value:.3f}, "
        f"zeta/m = {fit.zeta_over_m.value:.4f}; RMS residual {100 * fit.rms_v_mps:.1f} cm/s in z'"
    )
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
