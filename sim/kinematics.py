"""The paper's kinematic UAV model (eq. 1-2), batched over vehicles, fixed-step Euler.

Reference: the paper, section 2; Frew, Lawrence & Morris 2008::

    x' = u1 cos psi + W_x,   y' = u1 sin psi + W_y,   psi' = u2,   h' = u3
    v_min <= u1 <= v_max,    |u2| <= omega_max,       |u3| <= hdot_max

u1 is the airspeed, psi the air-relative heading (ENU, from +x, CCW), W a constant wind.
The limits are the airframe's own (they clip whatever the guidance or a setpoint asks for).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class AirframeLimits:
    """Physical limits of a fixed-wing kinematic airframe (SI)."""

    airspeed_min_m_s: float = 10.0
    airspeed_max_m_s: float = 30.0
    turn_rate_max_rad_s: float = 0.2
    climb_rate_max_m_s: float = 5.0


@dataclass
class UnicycleFleet:
    """Mutable state of n unicycles (ENU). Arrays of shape (n,)."""

    x_m: FloatArray
    y_m: FloatArray
    h_m: FloatArray
    psi_rad: FloatArray
    airspeed_m_s: FloatArray
    turn_rate_rad_s: FloatArray
    climb_rate_m_s: FloatArray

    @classmethod
    def at(cls, x_m: FloatArray, y_m: FloatArray, h_m: FloatArray, psi_rad: FloatArray,
           airspeed_m_s: FloatArray) -> UnicycleFleet:
        n = len(x_m)
        return cls(np.asarray(x_m, float).copy(), np.asarray(y_m, float).copy(),
                   np.asarray(h_m, float).copy(), np.asarray(psi_rad, float).copy(),
                   np.asarray(airspeed_m_s, float).copy(), np.zeros(n), np.zeros(n))

    def ground_velocity(self, wind_m_s: FloatArray) -> FloatArray:
        """(n, 2) ground velocity = air velocity + wind."""
        return np.column_stack([self.airspeed_m_s * np.cos(self.psi_rad) + wind_m_s[0],
                                self.airspeed_m_s * np.sin(self.psi_rad) + wind_m_s[1]])

    def step(self, airspeed_cmd_m_s: FloatArray, turn_rate_cmd_rad_s: FloatArray,
             climb_rate_cmd_m_s: FloatArray, wind_m_s: FloatArray,
             limits: AirframeLimits, dt_s: float) -> None:
        """Advance every vehicle by dt with the commands clipped to the limits (Euler)."""
        u1 = np.clip(airspeed_cmd_m_s, limits.airspeed_min_m_s, limits.airspeed_max_m_s)
        u2 = np.clip(turn_rate_cmd_rad_s, -limits.turn_rate_max_rad_s, limits.turn_rate_max_rad_s)
        u3 = np.clip(climb_rate_cmd_m_s, -limits.climb_rate_max_m_s, limits.climb_rate_max_m_s)
        self.x_m += (u1 * np.cos(self.psi_rad) + wind_m_s[0]) * dt_s
        self.y_m += (u1 * np.sin(self.psi_rad) + wind_m_s[1]) * dt_s
        self.h_m += u3 * dt_s
        psi = self.psi_rad + u2 * dt_s
        self.psi_rad = np.arctan2(np.sin(psi), np.cos(psi))
        self.airspeed_m_s = u1
        self.turn_rate_rad_s = u2
        self.climb_rate_m_s = u3
