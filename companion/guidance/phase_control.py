"""Saturated PI phase control with a feasible speed channel and radius assist (guidance.md 12).

The ``pi`` phase controller of formulation A (the ``phase-pi`` preset); the paper's
proportional law (1.10) stays in step.py untouched. Per live vehicle i, with the phase error
e_i of phase_keeping (ring or chain), n live vehicles, the nominal orbit rate w0 = v0 / r_d
and c = v_t - W:

Rate demand (saturated PI, the ring gain normalised so that its slowest mode decays at K_p)::

    k_n = 1                          chain, or n < 2
    k_n = 1 / (1 - cos(2 pi / n))    ring, n >= 3   (1/2 for n = 2: lambda_2 of e = -1/2 L)
    u_i = sat_U( k_n (K_p e_i + xi_i) )                                              (12.1)
    xi_i' = K_I e_i   only while not saturated outward, |e_i| <= e_int, on the orbit
                      (|r_i - r_i*| <= dr_int), with no obstacle active and no guard;
    |xi_i| <= xi_max; xi = 0 on a change of the live set, a vehicle's first step or a step
    gap dt > reset_gap (hold, takeover, restart)                                      (12.2)

Speed channel: the relative speed v with |v f_hat + c| inside the airspeed envelope shrunk by
a margin m (so that u1 is never clipped and the relative velocity is exactly v f_hat)::

    q = |c|^2 - (f_hat . c)^2
    v_lo = -(f_hat . c) + sqrt(max((v_min + m)^2 - q, 0))
    v_hi = -(f_hat . c) + sqrt(max((v_max - m)^2 - q, 0))
    v_i  = clip(r_d (w0 + u_i), v_lo, v_hi)                                           (12.3)

Radius channel (assist): the part of the rate the speed channel could not give, taken from
the orbit radius while the phase is off (sigma = 0 within e_off, 1 beyond e_on)::

    r_i* = v_i / (w0 + u_i),   r_i = r_d + sigma(|e_i|) clip(r_i* - r_d, -dr, dr)      (12.4)

slew-limited at rdot_max so that the field's circle moves slower than the vehicle converges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.guidance.arrays import BoolArray, ComplexArray, FloatArray

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class PhaseControlGains:
    """The numbers of (12.1)-(12.4); built from GuidanceParams by step.py."""

    proportional_1_s: float
    """K_p: decay rate of the slowest phase mode (1/s)."""
    integral_1_s2: float
    """K_I (1/s^2)."""
    integral_max_rad_s: float
    """xi_max (rad/s)."""
    rate_max_rad_s: float
    """U: saturation of the rate correction u_i (rad/s)."""
    integral_zone_rad: float
    """e_int: integrate only while |e_i| is within this (rad): the transient is P's job."""
    integral_range_zone_m: float
    """dr_int: integrate only while the range is within this of the vehicle's orbit (m)."""
    reset_gap_s: float
    """A vehicle step longer than this resets the integrals (hold, takeover, restart)."""
    speed_margin_m_s: float
    """m of (12.3) (m/s)."""
    radius_max_m: float
    """dr of (12.4) (m); 0 = speed channel only."""
    radius_phase_off_rad: float
    """|e| below which the radius assist is off (rad)."""
    radius_phase_on_rad: float
    """|e| above which the radius assist is fully on (rad)."""
    radius_rate_max_m_s: float
    """Slew limit of r_i (m/s)."""


def ring_gain(n_live: int, ring: bool) -> float:
    """k_n of (12.1): 1 / lambda_2 of the linearised ring dynamics e' = -(1/2) L e."""
    if not ring or n_live < 2:
        return 1.0
    if n_live == 2:
        return 0.5
    return 1.0 / (1.0 - math.cos(TWO_PI / n_live))


def rate_demand(gains: PhaseControlGains, k_n: float, error_rad: FloatArray,
                integral_rad_s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """u_i of (12.1), and the unsaturated value (for the anti-windup test)."""
    raw: FloatArray = k_n * (gains.proportional_1_s * error_rad + integral_rad_s)
    u_max = gains.rate_max_rad_s
    out: FloatArray = np.minimum(np.maximum(raw, -u_max), u_max)
    return out, raw


def integral_update(gains: PhaseControlGains, integral_rad_s: FloatArray,
                    error_rad: FloatArray, raw_rate_rad_s: FloatArray, dt_s: FloatArray,
                    freeze: BoolArray, reset: BoolArray) -> FloatArray:
    """xi after one step of (12.2): conditional integration, clamp, reset.

    Integrates only where the demand is not saturated in the direction the error pushes it
    (|raw| < U, or sign(e) != sign(raw)), |e| <= e_int, ``freeze`` is False (the caller
    freezes off the orbit and near obstacles) and dt > 0; clamps to
    +- xi_max; sets xi = 0 where ``reset``.
    """
    saturated_outward = ((np.abs(raw_rate_rad_s) >= gains.rate_max_rad_s)
                         & (np.sign(error_rad) == np.sign(raw_rate_rad_s)))
    grow = (~saturated_outward & ~freeze & (dt_s > 0)
            & (np.abs(error_rad) <= gains.integral_zone_rad))
    step = np.where(grow, gains.integral_1_s2 * error_rad * np.maximum(dt_s, 0.0), 0.0)
    lim = gains.integral_max_rad_s
    out: FloatArray = np.where(reset, 0.0,
                               np.minimum(np.maximum(integral_rad_s + step, -lim), lim))
    return out


def reset_mask(gains: PhaseControlGains, valid: BoolArray, valid_prev: BoolArray | None,
               has_history: BoolArray, dt_s: FloatArray) -> BoolArray:
    """Where (12.2) resets xi: everyone on a change of the live set; a vehicle on its first
    step, a step with dt <= 0 or a gap longer than ``reset_gap_s``; and every vehicle not
    valid (held, taken over, stale)."""
    live_changed = valid_prev is None or bool(np.any(valid != valid_prev))
    gap = (dt_s <= 0) | (dt_s > gains.reset_gap_s) | ~has_history
    out: BoolArray = (np.full(valid.shape, live_changed) | gap | ~valid)
    return out


def speed_bounds(f_hat: ComplexArray, c: complex, v_min: float, v_max: float,
                 margin: float) -> tuple[FloatArray, FloatArray]:
    """[v_lo, v_hi] of (12.3): relative speeds along f_hat with |v f_hat + c| in the
    envelope [v_min + m, v_max - m]. Where none exists v_lo > v_hi (clip gives v_hi)."""
    fc = (f_hat * np.conj(c)).real
    q = np.maximum(abs(c) ** 2 - fc * fc, 0.0)
    lo: FloatArray = -fc + np.sqrt(np.maximum((v_min + margin) ** 2 - q, 0.0))
    hi: FloatArray = -fc + np.sqrt(np.maximum((v_max - margin) ** 2 - q, 0.0))
    return lo, np.maximum(hi, 0.0)


def speed_demand(rd: float, w0: float, rate_rad_s: FloatArray, lo: FloatArray,
                 hi: FloatArray) -> FloatArray:
    """v_i of (12.3)."""
    out: FloatArray = np.minimum(np.maximum(rd * (w0 + rate_rad_s), lo), hi)
    return out


def radius_demand(gains: PhaseControlGains, rd: float, w0: float, rate_rad_s: FloatArray,
                  speed_m_s: FloatArray, error_rad: FloatArray, radius_prev_m: FloatArray,
                  dt_s: FloatArray) -> FloatArray:
    """r_i of (12.4), slew-limited from the previous radius over dt."""
    if gains.radius_max_m <= 0:
        return np.full(rate_rad_s.shape, rd)
    want = speed_m_s / np.maximum(w0 + rate_rad_s, 1e-6 * w0)
    span = max(gains.radius_phase_on_rad - gains.radius_phase_off_rad, 1e-9)
    sigma = np.minimum(np.maximum((np.abs(error_rad) - gains.radius_phase_off_rad) / span,
                                  0.0), 1.0)
    target = rd + sigma * np.minimum(np.maximum(want - rd, -gains.radius_max_m),
                                     gains.radius_max_m)
    step = gains.radius_rate_max_m_s * np.maximum(dt_s, 0.0)
    out: FloatArray = np.minimum(np.maximum(target, radius_prev_m - step), radius_prev_m + step)
    return out
