"""ENU (guidance) <-> NED (MAVLink) conversions: the one place where frames change.

Guidance works in the paper's local ENU plane: x east, y north, heading psi from +x,
counter-clockwise positive, altitude h up. MAVLink speaks NED: x north, y east, z down, yaw
from north, clockwise positive. So::

    north = y,  east = x,  down = -h,  yaw_ned = wrap(pi/2 - psi),  yaw_rate_ned = -psi_dot

All functions work on floats and numpy arrays alike.
"""

from __future__ import annotations

import math
from typing import TypeVar, cast

import numpy as np
from numpy.typing import NDArray

GRAVITY_M_S2 = 9.80665
"""Standard gravity (m/s^2)."""
Scalar = TypeVar("Scalar", float, NDArray[np.float64])


def wrap_pi(angle_rad: Scalar) -> Scalar:
    """Wrap an angle to [-pi, pi] (atan2 of sin and cos; -pi stays -pi)."""
    if isinstance(angle_rad, np.ndarray):
        return cast(Scalar, np.arctan2(np.sin(angle_rad), np.cos(angle_rad)))
    # plain floats: math is ~20x cheaper than numpy on scalars
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


def enu_to_ned(east_m: Scalar, north_m: Scalar, up_m: Scalar) -> tuple[Scalar, Scalar, Scalar]:
    """ENU (x east, y north, h up) -> NED (north, east, down)."""
    return north_m, east_m, -up_m


def ned_to_enu(north_m: Scalar, east_m: Scalar, down_m: Scalar) -> tuple[Scalar, Scalar, Scalar]:
    """NED (north, east, down) -> ENU (x east, y north, h up)."""
    return east_m, north_m, -down_m


def heading_enu_to_yaw_ned(psi_rad: Scalar) -> Scalar:
    """ENU heading (from +x/east, CCW) -> NED yaw (from north, CW), wrapped to [-pi, pi]."""
    return wrap_pi(np.pi / 2 - psi_rad)


def yaw_ned_to_heading_enu(yaw_rad: Scalar) -> Scalar:
    """NED yaw (from north, CW) -> ENU heading (from +x/east, CCW), wrapped to [-pi, pi]."""
    return wrap_pi(np.pi / 2 - yaw_rad)


def turn_rate_enu_to_yaw_rate_ned(psi_dot_rad_s: Scalar) -> Scalar:
    """ENU heading rate (CCW positive) -> NED yaw rate (CW positive)."""
    return -psi_dot_rad_s


def yaw_rate_ned_to_turn_rate_enu(yaw_rate_rad_s: Scalar) -> Scalar:
    """NED yaw rate (CW positive) -> ENU heading rate (CCW positive)."""
    return -yaw_rate_rad_s
