"""Lyapunov guidance vector field for standoff tracking (Frew, Lawrence & Morris 2008).

Reference: E. W. Frew, D. A. Lawrence, S. Morris, "Coordinated standoff tracking of moving
targets using Lyapunov guidance vector fields", JGCD 31(2), 2008; docs/guidance.md 1.1-1.4.

Vectors in the plane are complex numbers here (x + i y, ENU metres): one numpy call handles
both components. With z_r = p - p_t the position relative to the target, r = |z_r|, the
standoff radius r_d and the orbit sense lambda (+1 counter-clockwise)::

    f/v0 = -(z_r / r) (r - i lambda r_d)^2 / (r^2 + r_d^2)             (1.1, unit magnitude)
    psi_f = theta + lambda 2 atan(r / r_d)                             (1.2)
    along the field: psi_f_dot = lambda 4 v0 r_d^3 / (r^2 + r_d^2)^2   (1.4)
    any motion:      psi_f_dot = theta_dot + lambda 2 r_d r_dot / (r^2 + r_d^2)      (1.5)

V = (r^2 - r_d^2)^2 decreases along the field, so the relative motion converges to r = r_d.
"""

from __future__ import annotations

import numpy as np

from companion.guidance.arrays import ComplexArray, FloatArray

_TINY = 1e-300  # keeps 0/0 at the field's centre finite without a branch


def unit_field(rel_m: ComplexArray, standoff_radius_m: float | FloatArray,
               orbit_sense: int) -> ComplexArray:
    """Unit field direction f/v0 at target-relative positions ``rel_m`` (eq. 1.1).

    Undefined at r = 0; there it returns 0 (callers hold their previous heading).
    """
    r = np.abs(rel_m)
    q: ComplexArray = r - 1j * (orbit_sense * np.asarray(standoff_radius_m, dtype=np.float64))
    # -(z/r) q^2 / |q|^2 = -z q / (r conj(q)); the tiny term makes it 0 (not NaN) at z = 0.
    out: ComplexArray = (rel_m * q) / ((r + _TINY) * -np.conj(q))
    return out


def field_direction_rad(rel_m: ComplexArray, standoff_radius_m: float,
                        orbit_sense: int) -> FloatArray:
    """Closed-form field direction psi_f = theta + lambda 2 atan(r / r_d) (eq. 1.2), unwrapped."""
    r = np.abs(rel_m)
    out: FloatArray = np.angle(rel_m) + orbit_sense * 2.0 * np.arctan(r / standoff_radius_m)
    return out


def turn_rate_along_field_rad_s(range_m: FloatArray | float, standoff_radius_m: float,
                                field_speed_m_s: float, orbit_sense: int) -> FloatArray:
    """Turn rate of a vehicle that moves exactly along the field at v0 (eq. 1.4)."""
    r2 = np.asarray(range_m, dtype=np.float64) ** 2
    rd = standoff_radius_m
    out: FloatArray = orbit_sense * 4.0 * field_speed_m_s * rd**3 / (r2 + rd * rd) ** 2
    return out


def field_direction_rate_rad_s(rel_m: ComplexArray, rel_velocity_m_s: ComplexArray,
                               standoff_radius_m: float | FloatArray,
                               orbit_sense: int) -> FloatArray:
    """Rate of change of psi_f for an arbitrary relative velocity (eq. 1.5, chain rule on 1.2).

    theta_dot = Im(conj(z_r) z_r_dot) / r^2,  r_dot = Re(conj(z_r) z_r_dot) / r.
    Returns 0 where r = 0.
    """
    r2 = (rel_m * np.conj(rel_m)).real + _TINY
    cross = np.conj(rel_m) * rel_velocity_m_s
    theta_dot = cross.imag / r2
    r_dot = cross.real / np.sqrt(r2)
    out: FloatArray = theta_dot + orbit_sense * 2.0 * standoff_radius_m * r_dot / (
        r2 + standoff_radius_m**2)
    return out


def demand_heading_rate_rad_s(speed_demand_m_s: FloatArray, field_rate_rad_s: FloatArray,
                              air_demand_m_s: ComplexArray,
                              unit_field_dir: ComplexArray) -> FloatArray:
    """Rate of the desired air-velocity direction under velocity addition (eq. 1.7).

    With a = v_t + v_i f_hat - W and v_i, v_t, W constant:
    psi_d_dot = v_i psi_f_dot (a . f_hat) / |a|^2.  Returns 0 where |a| = 0.
    """
    a2 = (air_demand_m_s * np.conj(air_demand_m_s)).real + _TINY
    dot = (air_demand_m_s * np.conj(unit_field_dir)).real
    out: FloatArray = speed_demand_m_s * field_rate_rad_s * dot / a2
    return out


def convergence_time_s(start_range_m: float, tolerance_m: float, standoff_radius_m: float,
                       field_speed_m_s: float) -> float:
    """Ideal time from r0 > r_d to r_d + eps along the field (eq. 1.3), for tests and docs."""
    r0, eps, rd = start_range_m, tolerance_m, standoff_radius_m
    return float(((r0 - rd - eps)
                  + rd * np.log((r0 - rd) * (2 * rd + eps) / ((r0 + rd) * eps))) / field_speed_m_s)
