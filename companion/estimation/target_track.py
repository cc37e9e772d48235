"""Target tracking: a 2-D constant-velocity Kalman filter over noisy position detections.

Turns detections of the target (position only, or position and velocity when an upstream
tracker sends it) that arrive at a few Hz into the position and velocity the guidance needs,
predicts through gaps, gates outliers (a chi-square test of the normalised innovation), and
reports the track's age and uncertainty. Pure numpy: no I/O, no clock; every time is mission
seconds (companion/clock.py) passed in by the caller.

Reference: Y. Bar-Shalom, X. R. Li, T. Kirubarajan, *Estimation with Applications to Tracking
and Navigation*, Wiley 2001 (5.2, 5.4, 6.2.2). The equation numbers (1)-(6) cited below, the
model and the reasons for the defaults are in docs/guidance.md 11.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from companion.guidance.arrays import FloatArray
from companion.targets import TargetEstimate, TargetState

MAX_ABS_POSITION_M = 1.0e7
"""Detections farther than this from the fleet origin are invalid (a local ENU frame)."""
MAX_ABS_VELOCITY_M_S = 1.0e4
MAX_ABS_TIME_S = 1.0e9
SIGMA_LIMITS_M = (0.01, 1.0e3)
"""A detection's sigma is clamped into this range (m): keeps S well conditioned."""
VELOCITY_SIGMA_LIMITS_M_S = (0.01, 1.0e3)


def chi2_sf_even(x: float, dof: int) -> float:
    """Survival function of the chi-square distribution for an even ``dof`` (closed form)."""
    if dof <= 0 or dof % 2:
        raise ValueError(f"dof must be a positive even number, got {dof}")
    if x <= 0.0:
        return 1.0
    if math.isinf(x):
        return 0.0
    # exp(-x/2) sum_{i < dof/2} (x/2)^i / i!, each term in log space (no overflow at large dof)
    half = x / 2.0
    log_half = math.log(half)
    return min(1.0, math.fsum(math.exp(-half + i * log_half - math.lgamma(i + 1.0))
                              for i in range(dof // 2)))


def chi2_quantile_even(p_exceed: float, dof: int) -> float:
    """The x with P(chi2_dof > x) = ``p_exceed`` (bisection on the closed form)."""
    if not 0.0 < p_exceed < 1.0:
        raise ValueError(f"p_exceed must be in (0, 1), got {p_exceed}")
    lo, hi = 0.0, 1.0
    while chi2_sf_even(hi, dof) > p_exceed:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_sf_even(mid, dof) > p_exceed:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class TrackerParams:
    """Filter parameters; units in the names, times in mission seconds."""

    accel_noise_m_s2: float = 0.5
    """sigma_a = sqrt(q): square root of the target acceleration's power spectral density,
    q = sigma_a^2 (m^2/s^3); the velocity random-walks by sigma_a m/s per sqrt(s)."""
    default_sigma_m: float = 5.0
    """Detection position 1-sigma per axis (m) when a detection carries none."""
    default_velocity_sigma_m_s: float = 2.0
    """Velocity 1-sigma per axis (m/s) of a detection that carries velocity but no sigma."""
    init_velocity_sigma_m_s: float = 20.0
    """Prior velocity 1-sigma per axis (m/s) of a track started from a position."""
    gate_false_reject_p: float = 1.0e-6
    """Probability that the gate rejects a correct detection (chi-square tail)."""
    reinit_after_rejections: int = 5
    """Consecutive gated detections after which the track restarts from the latest."""
    confirm_updates: int = 2
    """Detections (since the last start) before the track is valid."""
    max_age_s: float = 5.0
    """Beyond this time since the last detection (s) the estimate is not valid (the
    companion's target watchdog takes over)."""
    reinit_age_s: float = 30.0
    """A detection this long after the previous one (s) restarts the track: the prediction
    is no longer worth gating against."""

    def __post_init__(self) -> None:
        positive = {"accel_noise_m_s2": self.accel_noise_m_s2,
                    "default_sigma_m": self.default_sigma_m,
                    "default_velocity_sigma_m_s": self.default_velocity_sigma_m_s,
                    "init_velocity_sigma_m_s": self.init_velocity_sigma_m_s,
                    "max_age_s": self.max_age_s, "reinit_age_s": self.reinit_age_s}
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if not 0.0 < self.gate_false_reject_p < 1.0:
            raise ValueError("gate_false_reject_p must be in (0, 1)")
        if self.reinit_after_rejections < 1 or self.confirm_updates < 1:
            raise ValueError("reinit_after_rejections and confirm_updates must be >= 1")

    @property
    def q_m2_s3(self) -> float:
        """Acceleration power spectral density q (m^2/s^3)."""
        return self.accel_noise_m_s2 ** 2


class UpdateOutcome(enum.Enum):
    """What ``TargetTracker.update`` did with a detection."""

    INITIALISED = "initialised"
    ACCEPTED = "accepted"
    REJECTED = "rejected"
    """Outside the gate: counted, not used."""
    REINITIALISED = "reinitialised"
    """The ``reinit_after_rejections``-th outlier in a row, or a detection after
    ``reinit_age_s``: the track restarted from it."""
    OUT_OF_ORDER = "out_of_order"
    """Older than the last update: dropped."""
    INVALID = "invalid"
    """Non-finite or out-of-range numbers: dropped."""


class DetectionLike(Protocol):
    """Anything with a detection's fields, e.g. companion.bus.messages.TargetTrack."""

    @property
    def t_s(self) -> float: ...
    @property
    def x_m(self) -> float: ...
    @property
    def y_m(self) -> float: ...
    @property
    def vx_m_s(self) -> float | None: ...
    @property
    def vy_m_s(self) -> float | None: ...
    @property
    def sigma_m(self) -> float | None: ...


@dataclass(frozen=True)
class TargetEstimateOut:
    """The track predicted to mission time ``t_s`` (fleet ENU m, m/s; 1-sigma per axis)."""

    t_s: float
    x_m: float
    y_m: float
    vx_m_s: float
    vy_m_s: float
    sigma_x_m: float
    sigma_y_m: float
    sigma_vx_m_s: float
    sigma_vy_m_s: float
    sigma_pos_m: float
    """Semi-major axis of the 1-sigma position ellipse (m)."""
    sigma_vel_m_s: float
    """Semi-major axis of the 1-sigma velocity ellipse (m/s)."""
    age_s: float
    """t_s - time of the last accepted detection (s; 0 if t_s is earlier; inf before the
    first)."""
    valid: bool
    """Confirmed and age_s <= max_age_s."""


def _transition(dt_s: float) -> FloatArray:
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt_s
    return f


def _process_noise(dt_s: float, q_m2_s3: float) -> FloatArray:
    q = np.zeros((4, 4))
    a, b, c = dt_s ** 3 / 3.0, dt_s ** 2 / 2.0, dt_s
    q[0, 0] = q[1, 1] = a
    q[0, 2] = q[2, 0] = q[1, 3] = q[3, 1] = b
    q[2, 2] = q[3, 3] = c
    out: FloatArray = q * q_m2_s3
    return out


def _major_sigma(block: FloatArray) -> float:
    """sqrt of the largest eigenvalue of a symmetric 2x2 block."""
    a, b, d = float(block[0, 0]), float(block[0, 1]), float(block[1, 1])
    mean = 0.5 * (a + d)
    radius = math.hypot(0.5 * (a - d), b)
    return math.sqrt(max(mean + radius, 0.0))


def steady_state_sigmas(params: TrackerParams, sigma_m: float, period_s: float,
                        iterations: int = 100000) -> tuple[float, float]:
    """Per-axis steady-state 1-sigma (position m, velocity m/s) just after an update, for
    position detections of noise ``sigma_m`` every ``period_s``: the discrete Riccati
    recursion (2)-(4) iterated to convergence."""
    q = params.q_m2_s3
    f = np.array([[1.0, period_s], [0.0, 1.0]])
    qd = q * np.array([[period_s ** 3 / 3.0, period_s ** 2 / 2.0],
                       [period_s ** 2 / 2.0, period_s]])
    p = np.diag([sigma_m ** 2, params.init_velocity_sigma_m_s ** 2])
    r = sigma_m ** 2
    for _ in range(iterations):
        m = f @ p @ f.T + qd
        k = m[:, 0] / (m[0, 0] + r)
        new = m - np.outer(k, m[0, :])
        if np.allclose(new, p, rtol=1e-13, atol=0.0):
            p = new
            break
        p = new
    return math.sqrt(float(p[0, 0])), math.sqrt(float(p[1, 1]))


class TargetTracker:
    """A constant-velocity Kalman filter over target detections (see the module docstring).

    ``update`` feeds one detection (mission time ``t_s``); ``predict`` gives the estimate at
    any mission time; ``record`` the fields for the companion's tick log;
    ``guidance_estimate`` the ``TargetEstimate`` the fleet guidance takes.
    """

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params or TrackerParams()
        self._gate = {m: chi2_quantile_even(self.params.gate_false_reject_p, m) for m in (2, 4)}
        self.x: FloatArray = np.zeros(4)
        """State [x, y, vx, vy] at ``t_update_s`` (m, m/s)."""
        self.P: FloatArray = np.eye(4)
        """State covariance at ``t_update_s``."""
        self.t_update_s: float | None = None
        """Mission time of the last accepted detection (None: no track)."""
        self.updates = 0
        """Detections used (including those that started a track). Every detection is
        counted once: updates + rejected + out_of_order + invalid = detections fed."""
        self.rejected = 0
        """Detections outside the gate and discarded (the one that restarts a track after
        ``reinit_after_rejections`` - 1 of them counts as an update instead)."""
        self.out_of_order = 0
        self.invalid = 0
        self.reinitialisations = 0
        self.consecutive_rejections = 0
        self.updates_since_init = 0
        self.velocity_measured = False
        """The current track has had a detection with velocity."""
        self.last_d2: float | None = None
        """Normalised innovation squared of the last gated detection."""

    # -- input ------------------------------------------------------------------------------

    @property
    def initialised(self) -> bool:
        return self.t_update_s is not None

    @property
    def confirmed(self) -> bool:
        return self.initialised and (self.velocity_measured
                                     or self.updates_since_init >= self.params.confirm_updates)

    def update(self, t_s: float, x_m: float, y_m: float, sigma_m: float | None = None,
               vx_m_s: float | None = None, vy_m_s: float | None = None,
               sigma_v_m_s: float | None = None) -> UpdateOutcome:
        """Feed one detection at mission time ``t_s`` (s): position (m), its 1-sigma per axis
        ``sigma_m`` (m; None = default), optionally velocity (m/s; both components or none)
        and its 1-sigma ``sigma_v_m_s`` (m/s; None = default)."""
        p = self.params
        if (vx_m_s is None) != (vy_m_s is None):
            self.invalid += 1
            return UpdateOutcome.INVALID
        try:
            t, x, y = float(t_s), float(x_m), float(y_m)
            vel = None if vx_m_s is None or vy_m_s is None else (float(vx_m_s), float(vy_m_s))
            sig = p.default_sigma_m if sigma_m is None else float(sigma_m)
            sig_v = p.default_velocity_sigma_m_s if sigma_v_m_s is None else float(sigma_v_m_s)
        except (TypeError, ValueError):
            self.invalid += 1
            return UpdateOutcome.INVALID
        # abs(nan) <= c is False: these also reject NaN
        checks = [abs(t) <= MAX_ABS_TIME_S, abs(x) <= MAX_ABS_POSITION_M,
                  abs(y) <= MAX_ABS_POSITION_M, 0.0 < sig < math.inf, 0.0 < sig_v < math.inf]
        if vel is not None:
            checks += [abs(vel[0]) <= MAX_ABS_VELOCITY_M_S, abs(vel[1]) <= MAX_ABS_VELOCITY_M_S]
        if not all(checks):
            self.invalid += 1
            return UpdateOutcome.INVALID
        sig = min(max(sig, SIGMA_LIMITS_M[0]), SIGMA_LIMITS_M[1])
        sig_v = min(max(sig_v, VELOCITY_SIGMA_LIMITS_M_S[0]), VELOCITY_SIGMA_LIMITS_M_S[1])
        if self.t_update_s is not None and t < self.t_update_s:
            self.out_of_order += 1
            return UpdateOutcome.OUT_OF_ORDER
        if vel is not None:
            z = np.array([x, y, vel[0], vel[1]])
            r_diag = np.array([sig * sig, sig * sig, sig_v * sig_v, sig_v * sig_v])
        else:
            z = np.array([x, y])
            r_diag = np.array([sig * sig, sig * sig])
        if self.t_update_s is None:
            self._start(t, z, r_diag)
            return UpdateOutcome.INITIALISED
        if t - self.t_update_s > p.reinit_age_s:
            self._start(t, z, r_diag)
            self.reinitialisations += 1
            return UpdateOutcome.REINITIALISED
        dt = t - self.t_update_s
        f = _transition(dt)
        x_pred = f @ self.x
        p_pred = f @ self.P @ f.T + _process_noise(dt, p.q_m2_s3)
        m = z.size
        h = np.eye(m, 4)
        nu = z - h @ x_pred
        s = h @ p_pred @ h.T + np.diag(r_diag)
        d2 = float(nu @ np.linalg.solve(s, nu))
        self.last_d2 = d2
        if not d2 <= self._gate[m]:
            if self.consecutive_rejections + 1 >= p.reinit_after_rejections:
                self._start(t, z, r_diag)  # counted as an update, not a rejection
                self.reinitialisations += 1
                return UpdateOutcome.REINITIALISED
            self.rejected += 1
            self.consecutive_rejections += 1
            return UpdateOutcome.REJECTED
        k = np.linalg.solve(s, h @ p_pred).T  # P H^T S^-1 (S, P symmetric)
        i_kh = np.eye(4) - k @ h
        self.x = x_pred + k @ nu
        joseph = i_kh @ p_pred @ i_kh.T + (k * r_diag) @ k.T
        self.P = 0.5 * (joseph + joseph.T)
        self.t_update_s = t
        self.updates += 1
        self.updates_since_init += 1
        self.consecutive_rejections = 0
        self.velocity_measured = self.velocity_measured or vel is not None
        return UpdateOutcome.ACCEPTED

    def update_from(self, detection: DetectionLike) -> UpdateOutcome:
        """``update`` from a message with the detection's fields (e.g. a bus TargetTrack)."""
        return self.update(detection.t_s, detection.x_m, detection.y_m, detection.sigma_m,
                           detection.vx_m_s, detection.vy_m_s)

    def _start(self, t_s: float, z: FloatArray, r_diag: FloatArray) -> None:
        v0 = self.params.init_velocity_sigma_m_s ** 2
        self.x = np.zeros(4)
        self.x[: z.size] = z
        diag = np.full(4, v0)
        diag[: z.size] = r_diag
        self.P = np.diag(diag)
        self.t_update_s = t_s
        self.updates += 1
        self.updates_since_init = 1
        self.consecutive_rejections = 0
        self.velocity_measured = z.size == 4
        self.last_d2 = None

    # -- output -----------------------------------------------------------------------------

    def predicted_state(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """(state, covariance) at mission time ``t_s``; before the last update the mean is
        extrapolated back but the covariance is not reduced (that of the last update)."""
        if self.t_update_s is None:
            raise ValueError("no track yet")
        dt = float(t_s) - self.t_update_s
        if not math.isfinite(dt):
            dt = 0.0
        x = _transition(dt) @ self.x
        if dt <= 0.0:
            return x, self.P.copy()
        f = _transition(dt)
        cov = f @ self.P @ f.T + _process_noise(dt, self.params.q_m2_s3)
        return x, 0.5 * (cov + cov.T)

    def predict(self, t_s: float) -> TargetEstimateOut:
        """The estimate at mission time ``t_s`` (s). Never raises; before the first detection
        everything is 0 / inf and ``valid`` is False."""
        if self.t_update_s is None:
            inf = math.inf
            return TargetEstimateOut(float(t_s), 0.0, 0.0, 0.0, 0.0, inf, inf, inf, inf, inf,
                                     inf, inf, False)
        x, cov = self.predicted_state(t_s)
        age = max(float(t_s) - self.t_update_s, 0.0) if math.isfinite(t_s) else math.inf
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        valid = self.confirmed and age <= self.params.max_age_s
        return TargetEstimateOut(
            float(t_s), float(x[0]), float(x[1]), float(x[2]), float(x[3]),
            float(sd[0]), float(sd[1]), float(sd[2]), float(sd[3]),
            _major_sigma(cov[:2, :2]), _major_sigma(cov[2:, 2:]), age, valid)

    def record(self, t_s: float) -> dict[str, Any]:
        """The tracker's fields for the tick log at mission time ``t_s`` (JSON-ready)."""
        est = self.predict(t_s)

        def f(v: float) -> float | None:
            return round(v, 4) if math.isfinite(v) else None

        return {"valid": est.valid, "age_s": f(est.age_s), "sigma_pos_m": f(est.sigma_pos_m),
                "sigma_vel_m_s": f(est.sigma_vel_m_s), "updates": self.updates,
                "rejected": self.rejected, "out_of_order": self.out_of_order,
                "invalid": self.invalid, "reinitialisations": self.reinitialisations}

    def guidance_estimate(self) -> TargetEstimate | None:
        """The track for ``FleetGuidance.tick``: the filtered state at the last detection and
        its time (None before the track is confirmed). The guidance extrapolates it at
        constant velocity, which is exactly the filter's prediction (1), and its target
        watchdog (``target_timeout_s``) sees the real age of the track."""
        if self.t_update_s is None or not self.confirmed:
            return None
        x = self.x
        return TargetEstimate(TargetState(float(x[0]), float(x[1]), float(x[2]), float(x[3])),
                              self.t_update_s)
