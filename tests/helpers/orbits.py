"""Synthetic ground truth for the metrics tests: one vehicle's samples on an orbit about a
moving target, heading along the circle (counter-clockwise), at a fixed airspeed and turn rate."""

from __future__ import annotations

import math

import numpy as np

from companion.analysis.trajectory import Trajectory

AIRSPEED_M_S = 20.0
ALTITUDE_M = 100.0


def orbit_samples(name: str, t_s: np.ndarray, target_x_m: np.ndarray, target_y_m: np.ndarray,
                  phase_rad: np.ndarray, radius_m: np.ndarray, turn_rate_rad_s: float
                  ) -> Trajectory:
    """``name`` at ``radius_m`` from the target, at ``phase_rad`` about it, at times ``t_s``."""
    return Trajectory.from_columns(
        t_s=t_s, vehicle=[name] * t_s.size, x_m=target_x_m + radius_m * np.cos(phase_rad),
        y_m=target_y_m + radius_m * np.sin(phase_rad), h_m=np.full(t_s.size, ALTITUDE_M),
        psi_rad=np.mod(phase_rad + math.pi / 2, 2 * math.pi),
        airspeed_m_s=np.full(t_s.size, AIRSPEED_M_S),
        turn_rate_rad_s=np.full(t_s.size, turn_rate_rad_s),
        target_x_m=target_x_m, target_y_m=target_y_m)
