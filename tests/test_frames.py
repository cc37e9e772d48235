"""The ENU (guidance) <-> NED (MAVLink) conversion, pinned with numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import frames


def test_position_enu_to_ned_numbers() -> None:
    assert frames.enu_to_ned(100.0, 200.0, 50.0) == (200.0, 100.0, -50.0)
    assert frames.ned_to_enu(200.0, 100.0, -50.0) == (100.0, 200.0, 50.0)


@pytest.mark.parametrize(("psi_enu_deg", "yaw_ned_deg"), [
    (0, 90),      # east
    (90, 0),      # north
    (180, -90),   # west
    (-90, 180),   # south (wrapped to +-180)
    (30, 60),
    (135, -45),   # north-west
])
def test_heading_enu_to_yaw_ned_numbers(psi_enu_deg: float, yaw_ned_deg: float) -> None:
    yaw = frames.heading_enu_to_yaw_ned(math.radians(psi_enu_deg))
    assert math.degrees(yaw) % 360 == pytest.approx(yaw_ned_deg % 360)
    back = frames.yaw_ned_to_heading_enu(math.radians(yaw_ned_deg))
    assert math.degrees(back) % 360 == pytest.approx(psi_enu_deg % 360)


def test_rates_flip_sign_and_arrays_work() -> None:
    assert frames.turn_rate_enu_to_yaw_rate_ned(0.1) == -0.1  # CCW in ENU is CW-negative in NED
    assert frames.yaw_rate_ned_to_turn_rate_enu(-0.1) == 0.1
    psi = np.array([0.0, math.pi / 2])
    assert np.allclose(frames.heading_enu_to_yaw_ned(psi), [math.pi / 2, 0.0])
