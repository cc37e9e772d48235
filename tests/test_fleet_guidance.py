"""FleetGuidance: stale vehicles get no setpoint and leave the phase spacing; a stale target
is frozen where it was predicted to be."""

from __future__ import annotations

import math

import pytest

from companion.config.geo import GeoOrigin
from companion.fleet.fleet_guidance import FleetGuidance
from companion.guidance import COMPANION_20HZ, ObstacleSet
from companion.guidance.params import PHASE_PI
from companion.targets import TargetEstimate, TargetState
from companion.telemetry import PositionSample, TelemetryState


def _vehicle(sysid: int, x: float, y: float, arrival_s: float) -> TelemetryState:
    tel = TelemetryState(sysid, GeoOrigin())
    tel.position = PositionSample(x, y, 100.0, 0.0, 20.0, 0.0, arrival_s, arrival_s)
    tel.heading_rad = math.pi / 2
    tel.heading_arrival_s = arrival_s
    return tel


def _guidance(n: int) -> FleetGuidance:
    return FleetGuidance(COMPANION_20HZ, ObstacleSet.empty(), [100.0] * n, 0.5, 2.0)


def test_stale_vehicle_gets_nothing_and_the_others_re_space() -> None:
    target = TargetEstimate(TargetState(0.0, 0.0, 0.0, 0.0), 10.0)
    fresh = [_vehicle(1, 300, 0, 9.99), _vehicle(2, -300, 0, 9.99), _vehicle(3, 0, 300, 9.99)]
    res = _guidance(3).tick(10.0, 10.0, 1.0, fresh, target, [True] * 3)
    assert all(sp is not None for sp in res.setpoints)
    stale = [_vehicle(1, 300, 0, 9.99), _vehicle(2, -300, 0, 9.99), _vehicle(3, 0, 300, 9.0)]
    res = _guidance(3).tick(10.0, 10.0, 1.0, stale, target, [True] * 3)
    assert res.setpoints[2] is None and not res.fresh[2]
    # Two live vehicles (about) 180 degrees apart: (almost) no phase error any more, where
    # three would want 120-degree gaps (errors of about 30 degrees).
    assert abs(res.commands.phase_error_rad[0]) < 0.01
    with_three = _guidance(3).tick(10.0, 10.0, 1.0, fresh, target, [True] * 3)
    assert abs(with_three.commands.phase_error_rad[0]) > 0.3
    # At time scale 10 the same 1 s of wall time is 10 mission seconds: stale as well.
    res = _guidance(1).tick(10.0, 10.0, 10.0, [_vehicle(1, 300, 0, 9.9)], target, [True])
    assert res.setpoints[0] is None


def test_positions_are_extrapolated_to_the_tick() -> None:
    target = TargetEstimate(TargetState(0.0, 0.0, 0.0, 0.0), 10.0)
    res = _guidance(1).tick(10.0, 10.0, 1.0, [_vehicle(1, 300, 0, 9.9)], target, [True])
    assert res.positions_m[0, 1] == pytest.approx(20.0 * 0.1)  # 0.1 s at 20 m/s north


def test_stale_target_is_frozen_where_it_was_predicted() -> None:
    g = _guidance(1)
    estimate = TargetEstimate(TargetState(0.0, 0.0, 0.0, 10.0), 0.0)
    res = g.tick(1.0, 1.0, 1.0, [_vehicle(1, 300, 0, 1.0)], estimate, [True])
    assert not res.target_stale and res.target.y_m == 10.0
    res = g.tick(5.0, 5.0, 1.0, [_vehicle(1, 300, 0, 5.0)], estimate, [True])
    assert res.target_stale
    assert (res.target.y_m, res.target.vy_m_s) == (20.0, 0.0)  # at its timeout (2 s), at rest
    res = g.tick(9.0, 9.0, 1.0, [_vehicle(1, 300, 0, 9.0)], estimate, [True])
    assert res.target.y_m == 20.0  # loiters about that point, not a drifting prediction


def test_a_tick_without_a_new_sample_keeps_the_feed_forward() -> None:
    """A lossy link: one tick in three brings no new position. The state guided still moves
    (extrapolated to the tick), so (12.5)'s feed-forward stays at the orbit's turn rate
    v / r_d; taking dt between samples (0 on those ticks) zeroed it, and the fleet orbited
    13-15 m outside under 30 % loss."""
    g = FleetGuidance(PHASE_PI, ObstacleSet.empty(), [100.0], 0.5, 2.0)
    tel = TelemetryState(1, GeoOrigin())
    rate = 20.0 / 300.0
    for k in range(200):
        t = 0.05 * k
        if k % 3 != 2:  # a new sample, on the circle, counter-clockwise
            th = rate * t
            tel.position = PositionSample(300 * math.cos(th), 300 * math.sin(th), 100.0,
                                          -20 * math.sin(th), 20 * math.cos(th), 0.0, t, t)
            tel.heading_rad = th + math.pi / 2
            tel.heading_arrival_s = t
        g.tick(t, t, 1.0, [tel], TargetEstimate(TargetState(0.0, 0.0, 0.0, 0.0), t), [True])
    ff = g.state.feedforward_rad_s
    assert ff is not None and ff[0] == pytest.approx(rate, rel=0.05)
