"""Behaviour of the combined guidance step: convergence, guards, obstacles, orbit sense."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.guidance import (
    COMPANION_20HZ,
    PAPER,
    GuidanceInputs,
    GuidanceState,
    Obstacle,
    ObstacleSet,
    guidance_step,
)
from companion.guidance.lyapunov_field import convergence_time_s
from sim.world.kinematics import AirframeLimits, UnicycleFleet


def _inputs(pos: list[tuple[float, float]], psi: list[float], *, target=(0.0, 0.0),
            target_v=(0.0, 0.0), t_s: float = 0.0, airspeed: float = 20.0,
            dt: float = 0.02) -> GuidanceInputs:  # type: ignore[no-untyped-def]
    n = len(pos)
    p = np.array(pos, dtype=float)
    psi_a = np.array(psi, dtype=float)
    v = airspeed * np.column_stack([np.cos(psi_a), np.sin(psi_a)])
    return GuidanceInputs(t_s=t_s, position_m=p, ground_velocity_m_s=v, heading_rad=psi_a,
                          altitude_m=np.full(n, 100.0), altitude_target_m=np.full(n, 100.0),
                          dt_s=np.full(n, dt), live=np.ones(n, dtype=bool),
                          target_position_m=np.array(target),
                          target_velocity_m_s=np.array(target_v), wind_m_s=np.zeros(2))


def _fly(params, obstacles: list[Obstacle], start: list[tuple[float, float]],
         seconds: float, dt: float = 0.02, target_v=(0.0, 0.0)):  # type: ignore[no-untyped-def]
    obs = ObstacleSet.compile(obstacles)
    n = len(start)
    fleet = UnicycleFleet.at(np.array([s[0] for s in start]), np.array([s[1] for s in start]),
                             np.full(n, 100.0), np.zeros(n), np.full(n, 20.0))
    state = GuidanceState.initial(n, obs.count)
    limits = AirframeLimits()
    ranges, positions, flags = [], [], []
    for k in range(round(seconds / dt)):
        t = k * dt
        tgt = np.array(target_v) * t
        inputs = GuidanceInputs(
            t_s=t, position_m=fleet.position_m, ground_velocity_m_s=fleet.ground_velocity_m_s,
            heading_rad=fleet.psi_rad, altitude_m=fleet.h_m,
            altitude_target_m=np.full(n, 100.0), dt_s=np.full(n, dt if k else 0.0),
            live=np.ones(n, dtype=bool), target_position_m=tgt,
            target_velocity_m_s=np.array(target_v), wind_m_s=np.zeros(2))
        cmds, state = guidance_step(params, obs, state, inputs)
        ranges.append(cmds.range_m.copy())
        positions.append(fleet.position_m.copy())
        flags.append(cmds.emergency.copy())
        fleet.step(cmds.airspeed_m_s, cmds.turn_rate_rad_s, cmds.climb_rate_m_s, np.zeros(2),
                   limits, dt)
    return np.array(ranges), np.array(positions), np.array(flags)


def test_single_vehicle_converges_as_the_ideal_field_predicts() -> None:
    """guidance.md 6, acceptance 2: |r - r_d| <= 15 m within eq. 1.3 + 10 s, and < 0.5 m after
    5 r_d / v0 more (stationary target, heading initially along the field)."""
    params = PAPER.with_changes(phase_gain_1_s=0.0)
    r0 = 1500.0
    ranges, _, _ = _fly(params, [], [(r0, 0.0)], 250.0)
    err = np.abs(ranges[:, 0] - 300.0)
    t = np.arange(err.shape[0]) * 0.02
    late = t[err > 15.0].max()
    assert late <= convergence_time_s(r0, 15.0, 300.0, 20.0) + 10.0 + 15.0  # + the initial turn
    t_settle = convergence_time_s(r0, 15.0, 300.0, 20.0) + 10.0 + 5 * 300 / 20
    assert err[t > t_settle + 15].max() < 0.5


def test_companion_rate_preset_converges_at_20_hz() -> None:
    """K_psi = 1/s with feed-forward at 20 Hz tracks the circle within a metre or so."""
    ranges, _, _ = _fly(COMPANION_20HZ.with_changes(phase_gain_1_s=0.0), [], [(900.0, 300.0)],
                        300.0, dt=0.05, target_v=(0.0, 10.0))
    assert np.abs(ranges[-2000:, 0] - 300.0).max() < 2.0


def test_clockwise_orbit_sense() -> None:
    params = PAPER.with_changes(orbit_sense=-1, phase_gain_1_s=0.0)
    _, pos, _ = _fly(params, [], [(300.0, 0.0)], 30.0)
    theta = np.unwrap(np.angle(pos[:, 0, 0] + 1j * pos[:, 0, 1]))
    assert theta[-1] - theta[0] < -1.0  # clockwise: phase decreasing


def test_vehicle_at_the_target_holds_its_heading() -> None:
    state = GuidanceState.initial(1, 0)
    cmds, state = guidance_step(PAPER, ObstacleSet.empty(), state, _inputs([(500.0, 0.0)], [0.0]))
    held = cmds.heading_rad[0]
    cmds, _ = guidance_step(PAPER, ObstacleSet.empty(), state, _inputs([(0.0, 0.0)], [1.0]))
    assert cmds.target_guard[0]
    assert cmds.heading_rad[0] == pytest.approx(held)
    assert math.isfinite(cmds.turn_rate_rad_s[0])


def test_inside_an_inflated_obstacle_steers_out_along_the_normal() -> None:
    square = Obstacle("s", "polygon", ((0, 0), (100, 0), (100, 100), (0, 100)))
    obs = ObstacleSet.compile([square])
    # 10 m east of the east face: inside the 50 m margin; the escape is east (psi = 0).
    cmds, _ = guidance_step(PAPER, obs, GuidanceState.initial(1, 1),
                            _inputs([(110.0, 50.0)], [math.pi], target=(2000.0, 0.0)))
    assert cmds.emergency[0]
    assert cmds.heading_rad[0] == pytest.approx(0.0, abs=1e-9)
    # Inside the square itself, near its north face: escape north.
    cmds, _ = guidance_step(PAPER, obs, GuidanceState.initial(1, 1),
                            _inputs([(50.0, 90.0)], [0.0], target=(2000.0, 0.0)))
    assert cmds.emergency[0]
    assert cmds.heading_rad[0] == pytest.approx(math.pi / 2, abs=1e-9)


@pytest.mark.parametrize("kind", ["circle", "polygon", "wall"])
def test_head_on_approach_does_not_enter_the_obstacle(kind: str) -> None:
    """A stationary target 1.2 km behind an obstacle, the vehicle flying straight at it: with the
    anti-stagnation vortex the flow goes around (guidance.md 2.6)."""
    if kind == "circle":
        ob = Obstacle("o", "circle", ((0.0, 0.0),), radius_m=60.0)
    elif kind == "polygon":
        ob = Obstacle("o", "polygon", ((-50, -50), (50, -50), (50, 50), (-50, 50)))
    else:
        ob = Obstacle("o", "wall", ((0.0, -150.0), (0.0, 150.0)))
    params = PAPER.with_changes(vortex_gain=0.3, phase_gain_1_s=0.0)
    obs = ObstacleSet.compile([ob])
    n_steps = round(100 / 0.02)
    fleet = UnicycleFleet.at(np.array([-1200.0]), np.array([0.0]), np.array([100.0]),
                             np.array([0.0]), np.array([20.0]))
    state = GuidanceState.initial(1, 1)
    clearance = []
    for k in range(n_steps):
        inputs = GuidanceInputs(
            t_s=k * 0.02, position_m=fleet.position_m,
            ground_velocity_m_s=fleet.ground_velocity_m_s, heading_rad=fleet.psi_rad,
            altitude_m=fleet.h_m, altitude_target_m=np.array([100.0]),
            dt_s=np.array([0.02 if k else 0.0]), live=np.array([True]),
            target_position_m=np.array([1200.0, 0.0]), target_velocity_m_s=np.zeros(2),
            wind_m_s=np.zeros(2))
        cmds, state = guidance_step(params, obs, state, inputs)
        fleet.step(cmds.airspeed_m_s, cmds.turn_rate_rad_s, cmds.climb_rate_m_s, np.zeros(2),
                   AirframeLimits(), 0.02)
        clearance.append(ob.signed_distance_m(fleet.position_m[:, 0] + 1j * fleet.position_m[:, 1],
                                              0.0)[0])
    assert min(clearance) > 5.0


def test_far_obstacles_do_not_change_the_command() -> None:
    far = Obstacle("far", "circle", ((10000.0, 10000.0),), radius_m=100.0)
    inputs = _inputs([(500.0, 0.0), (-300.0, 200.0)], [0.5, 2.0], target_v=(0.0, 10.0))
    with_far, _ = guidance_step(PAPER, ObstacleSet.compile([far]), GuidanceState.initial(2, 1),
                                inputs)
    without, _ = guidance_step(PAPER, ObstacleSet.empty(), GuidanceState.initial(2, 0), inputs)
    assert np.array_equal(with_far.heading_rad, without.heading_rad)
    assert np.array_equal(with_far.obstacles_active, [0, 0])


def test_batched_step_equals_one_vehicle_at_a_time_without_phase_coupling() -> None:
    params = PAPER.with_changes(phase_gain_1_s=0.0)
    obs = ObstacleSet.compile([Obstacle("c", "circle", ((200.0, 100.0),), radius_m=40.0)])
    pos = [(500.0, 0.0), (-300.0, 200.0), (260.0, 80.0)]
    psi = [0.5, 2.0, -1.0]
    batch, _ = guidance_step(params, obs, GuidanceState.initial(3, 1), _inputs(pos, psi))
    for i in range(3):
        single, _ = guidance_step(params, obs, GuidanceState.initial(1, 1),
                                  _inputs([pos[i]], [psi[i]]))
        assert single.turn_rate_rad_s[0] == pytest.approx(batch.turn_rate_rad_s[i], abs=1e-12)
        assert single.heading_rad[0] == pytest.approx(batch.heading_rad[i], abs=1e-12)


def test_separation_pushes_close_members_apart() -> None:
    params = PAPER.with_changes(separation=PAPER.separation.__class__(enabled=True))
    inputs = _inputs([(1000.0, 0.0), (1000.0, 30.0)], [math.pi, math.pi])
    off, _ = guidance_step(PAPER, ObstacleSet.empty(), GuidanceState.initial(2, 0), inputs)
    on, _ = guidance_step(params, ObstacleSet.empty(), GuidanceState.initial(2, 0), inputs)
    # The northern one turns further north, the southern one further south.
    assert on.heading_rad[1] != pytest.approx(off.heading_rad[1])
    assert math.sin(on.heading_rad[1] - off.heading_rad[1]) < 0  # heading pi: north is CW
    assert math.sin(on.heading_rad[0] - off.heading_rad[0]) > 0
