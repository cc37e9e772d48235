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

from companion.guidance.arrays import FloatArray


@dataclass(frozen=True)
class AirframeLimits:
    """Physical limits of a fixed-wing kinematic airframe (SI); scalars or per-vehicle arrays."""

    airspeed_min_m_s: float | FloatArray = 10.0
    airspeed_max_m_s: float | FloatArray = 30.0
    turn_rate_max_rad_s: float | FloatArray = 0.2
    climb_rate_max_m_s: float | FloatArray = 5.0

    @classmethod
    def stacked(cls, limits: list[AirframeLimits]) -> AirframeLimits:
        """Per-vehicle limits as arrays, so one clip serves a mixed fleet."""
        return cls(*(np.array([getattr(lim, f) for lim in limits], dtype=float)
                     for f in ("airspeed_min_m_s", "airspeed_max_m_s",
                               "turn_rate_max_rad_s", "climb_rate_max_m_s")))


@dataclass
class UnicycleFleet:
    """Mutable state of n unicycles (ENU). ``position_m`` is (n, 2); the rest are (n,).

    ``x_m`` and ``y_m`` are views of ``position_m``'s columns, and ``ground_velocity_m_s`` is
    kept up to date by ``step``, so a caller can hand these arrays on without copying.
    """

    position_m: FloatArray
    h_m: FloatArray
    psi_rad: FloatArray
    airspeed_m_s: FloatArray
    turn_rate_rad_s: FloatArray
    climb_rate_m_s: FloatArray
    ground_velocity_m_s: FloatArray

    @property
    def x_m(self) -> FloatArray:
        return self.position_m[:, 0]

    @property
    def y_m(self) -> FloatArray:
        return self.position_m[:, 1]

    @classmethod
    def at(cls, x_m: FloatArray, y_m: FloatArray, h_m: FloatArray, psi_rad: FloatArray,
           airspeed_m_s: FloatArray, wind_m_s: FloatArray | None = None) -> UnicycleFleet:
        n = len(x_m)
        fleet = cls(np.column_stack([x_m, y_m]).astype(float), np.asarray(h_m, float).copy(),
                    np.asarray(psi_rad, float).copy(), np.asarray(airspeed_m_s, float).copy(),
                    np.zeros(n), np.zeros(n), np.zeros((n, 2)))
        fleet._update_ground_velocity(np.zeros(2) if wind_m_s is None else wind_m_s)
        return fleet

    def _update_ground_velocity(self, wind_m_s: FloatArray) -> None:
        self.ground_velocity_m_s[:, 0] = self.airspeed_m_s * np.cos(self.psi_rad) + wind_m_s[0]
        self.ground_velocity_m_s[:, 1] = self.airspeed_m_s * np.sin(self.psi_rad) + wind_m_s[1]

    def step(self, airspeed_cmd_m_s: FloatArray, turn_rate_cmd_rad_s: FloatArray,
             climb_rate_cmd_m_s: FloatArray, wind_m_s: FloatArray,
             limits: AirframeLimits, dt_s: float) -> None:
        """Advance every vehicle by dt with the commands clipped to the limits (Euler)."""
        # minimum/maximum rather than np.clip: this runs every step on tiny arrays.
        u1 = np.minimum(np.maximum(airspeed_cmd_m_s, limits.airspeed_min_m_s),
                        limits.airspeed_max_m_s)
        u2 = np.minimum(np.maximum(turn_rate_cmd_rad_s, -limits.turn_rate_max_rad_s),
                        limits.turn_rate_max_rad_s)
        u3 = np.minimum(np.maximum(climb_rate_cmd_m_s, -limits.climb_rate_max_m_s),
                        limits.climb_rate_max_m_s)
        self.airspeed_m_s = u1
        self._update_ground_velocity(wind_m_s)
        self.position_m += self.ground_velocity_m_s * dt_s
        self.h_m += u3 * dt_s
        # Wrap to (-pi, pi] only when needed (cheaper than atan2 every step).
        psi = self.psi_rad + u2 * dt_s
        if np.any(np.abs(psi) > np.pi):
            psi = np.arctan2(np.sin(psi), np.cos(psi))
        self.psi_rad = psi
        self.turn_rate_rad_s = u2
        self.climb_rate_m_s = u3
        self._update_ground_velocity(wind_m_s)
