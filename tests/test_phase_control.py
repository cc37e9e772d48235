"""The "pi" phase controller (guidance.md 12): anti-windup, resets, feasible speed, radius
assist, the target legs the suite uses, and that the paper preset is untouched."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.guidance import PAPER, PRESETS, GuidanceInputs, GuidanceState, ObstacleSet
from companion.guidance import phase_control as pic
from companion.guidance.step import _pi_gains, guidance_step
from companion.targets import ManeuverTarget, TargetLeg

PI = PRESETS["phase-pi"]
GAINS = _pi_gains(PI)


def test_ring_gain_normalises_the_slowest_mode() -> None:
    # lambda_2 of e' = -(1/2) L e on a ring of n: 1 - cos(2 pi / n); k_n lambda_2 = 1.
    for n in (3, 5, 8):
        lam2 = 1 - math.cos(2 * math.pi / n)
        assert pic.ring_gain(n, True) * lam2 == pytest.approx(1.0)
    assert pic.ring_gain(2, True) == 0.5
    assert pic.ring_gain(5, False) == 1.0


def test_rate_demand_saturates() -> None:
    u, raw = pic.rate_demand(GAINS, 1.0, np.array([0.0, 0.1, 10.0, -10.0]), np.zeros(4))
    assert u[0] == 0.0 and u[1] == pytest.approx(GAINS.proportional_1_s * 0.1)
    assert u[2] == GAINS.rate_max_rad_s and u[3] == -GAINS.rate_max_rad_s
    assert raw[2] > GAINS.rate_max_rad_s


def test_integral_does_not_wind_up_while_saturated_outward() -> None:
    xi = np.zeros(3)
    e = np.array([0.05, 0.05, -0.05])  # within e_int
    raw = np.array([1.0, -1.0, 1.0])  # saturated: outward, inward, inward
    no = np.zeros(3, dtype=bool)
    out = pic.integral_update(GAINS, xi, e, raw, np.full(3, 0.05), no, no)
    assert out[0] == 0.0  # pushing further into saturation: held
    assert out[1] > 0 and out[2] < 0  # the error drives it back out: integrates


def test_integral_clamp_zone_and_freeze() -> None:
    no = np.zeros(2, dtype=bool)
    xi = np.zeros(2)
    e = np.array([math.radians(3.0), math.radians(40.0)])  # inside / outside e_int
    for _ in range(100):
        xi = pic.integral_update(GAINS, xi, e, np.zeros(2), np.full(2, 100.0), no, no)
    assert xi[0] == pytest.approx(GAINS.integral_max_rad_s)  # clamped, never beyond
    assert xi[1] == 0.0  # large errors are the proportional term's job
    frozen = pic.integral_update(GAINS, np.array([0.001, 0.001]), e, np.zeros(2),
                                 np.full(2, 0.05), np.ones(2, dtype=bool), no)
    assert np.array_equal(frozen, [0.001, 0.001])


def test_reset_on_live_set_change_gap_and_first_step() -> None:
    valid = np.array([True, True, True])
    hist = np.ones(3, dtype=bool)
    dt = np.full(3, 0.05)
    assert not pic.reset_mask(GAINS, valid, valid.copy(), hist, dt).any()
    assert pic.reset_mask(GAINS, valid, None, hist, dt).all()  # restart of the step
    dropped = np.array([True, False, True])  # a vehicle held or taken over
    assert pic.reset_mask(GAINS, dropped, valid, hist, dt).all()
    assert pic.reset_mask(GAINS, valid, dropped, hist, dt).all()  # ... and it comes back
    gap = pic.reset_mask(GAINS, valid, valid, hist, np.array([0.05, 5.0, 0.0]))
    assert gap.tolist() == [False, True, True]
    first = pic.reset_mask(GAINS, valid, valid, np.array([True, True, False]), dt)
    assert first.tolist() == [False, False, True]


def test_speed_bounds_keep_the_airspeed_inside_the_envelope() -> None:
    rng = np.random.default_rng(1)
    f = np.exp(1j * rng.uniform(-math.pi, math.pi, 200))
    c = 6.0 - 7.0j
    lo, hi = pic.speed_bounds(f, c, 10.0, 30.0, 0.5)
    assert np.all(lo <= hi)
    for v in (lo, hi, 0.5 * (lo + hi)):
        air = np.abs(v * f + c)
        assert np.all(air >= 10.5 - 1e-9) and np.all(air <= 29.5 + 1e-9)


def test_radius_assist_only_while_phase_is_off_and_slew_limited() -> None:
    rd, w0 = 300.0, 20.0 / 300.0
    rate = np.array([0.02, 0.02, 0.02])
    v = np.array([20.0, 20.0, 20.0])  # the speed channel gave nothing
    e = np.radians([1.0, 20.0, 20.0])
    prev = np.array([rd, rd, rd - 29.95])
    r = pic.radius_demand(GAINS, rd, w0, rate, v, e, prev, np.full(3, 0.05))
    assert r[0] == rd  # phase within e_off: the standoff radius
    assert r[1] == pytest.approx(rd - GAINS.radius_rate_max_m_s * 0.05)  # slewing in
    assert r[2] == pytest.approx(rd - GAINS.radius_max_m)  # at the bound


def _inputs(theta_deg: list[float], live: list[bool], dt: float) -> GuidanceInputs:
    n = len(theta_deg)
    th = np.radians(theta_deg)
    pos = 300.0 * np.column_stack([np.cos(th), np.sin(th)])
    vel = 20.0 * np.column_stack([-np.sin(th), np.cos(th)])
    return GuidanceInputs(
        t_s=0.0, position_m=pos, ground_velocity_m_s=vel, heading_rad=th + math.pi / 2,
        altitude_m=np.full(n, 100.0), altitude_target_m=np.full(n, 100.0),
        dt_s=np.full(n, dt), live=np.array(live), target_position_m=(0.0, 0.0),
        target_velocity_m_s=(0.0, 0.0), wind_m_s=(0.0, 0.0))


def test_step_resets_the_integrals_when_the_live_set_changes() -> None:
    obstacles = ObstacleSet.compile(())
    state = GuidanceState.initial(3, 0)
    theta = [0.0, 115.0, 240.0]
    for _ in range(40):
        _, state = guidance_step(PI, obstacles, state, _inputs(theta, [True] * 3, 0.05))
    assert state.phase_integral_rad_s is not None
    assert np.count_nonzero(state.phase_integral_rad_s) >= 2
    theta = [0.0, 115.0, 175.0]  # the two live ones 5 deg off 180 apart
    _, state = guidance_step(PI, obstacles, state, _inputs(theta, [True, False, True], 0.05))
    assert np.array_equal(state.phase_integral_rad_s, np.zeros(3))
    _, state = guidance_step(PI, obstacles, state, _inputs(theta, [True, False, True], 0.05))
    assert np.count_nonzero(state.phase_integral_rad_s) >= 1  # integrates again, two live
    assert state.phase_integral_rad_s[1] == 0.0  # not the held one


def test_pi_feedforward_is_low_passed() -> None:
    """(12.5): a target estimate whose velocity jumps +-1 m/s every tick swings psi_d by about
    0.1 rad a tick, +-2 rad/s differenced at 20 Hz; the 0.5 s low-pass keeps the feed-forward
    within about +-0.1 rad/s (clipped at omega_max, the raw one biased the mean turn rate)."""
    obstacles = ObstacleSet.compile(())
    state = GuidanceState.initial(3, 0)
    for k in range(60):
        inputs = dataclasses.replace(_inputs([0.0, 120.0, 240.0], [True] * 3, 0.05),
                                     target_velocity_m_s=(0.0, 1.0 if k % 2 else -1.0))
        _, state = guidance_step(PI, obstacles, state, inputs)
    assert state.feedforward_rad_s is not None
    assert np.all(np.abs(state.feedforward_rad_s) < 0.15)
    assert np.any(np.abs(state.feedforward_rad_s) > 0.02)  # (it does see the swings)


def test_paper_preset_keeps_the_p_law_and_no_extra_state() -> None:
    assert PAPER.phase_controller == "p"
    cmds, state = guidance_step(PAPER, ObstacleSet.compile(()), GuidanceState.initial(3, 0),
                                _inputs([0.0, 100.0, 220.0], [True] * 3, 0.02))
    e = cmds.phase_error_rad
    assert np.allclose(cmds.speed_demand_m_s, 20.0 + 0.005 * 300.0 * e)
    assert state.phase_integral_rad_s is None and state.radius_m is None
    assert state.feedforward_rad_s is None


def test_formulation_b_keeps_its_own_radius_gain_under_phase_pi() -> None:
    """A path without an airspeed channel turns the fleet to formulation B, whose radius law
    has its own gain, not phase-pi's K_p: 0.02 in companion-20hz and phase-pi (about the
    rate-matched orbit, guidance.md 8.4), 0.005 in paper (about the circle)."""
    inputs = _inputs([0.0, 100.0, 220.0], [True] * 3, 0.05)
    obstacles = ObstacleSet.compile(())
    pi_b, _ = guidance_step(PI.with_changes(formulation="B"), obstacles,
                            GuidanceState.initial(3, 0), inputs)
    p_b, _ = guidance_step(PRESETS["companion-20hz"].with_changes(formulation="B"), obstacles,
                           GuidanceState.initial(3, 0), inputs)
    assert PI.phase_gain_1_s == 0.02 and PI.radius_phase_gain_1_s == 0.02
    assert PAPER.radius_phase_gain_1_s == 0.005
    for name in ("heading_rad", "turn_rate_rad_s", "ground_velocity_m_s"):
        assert np.array_equal(getattr(pi_b, name), getattr(p_b, name)), name
    steeper, _ = guidance_step(PI.with_changes(formulation="B", radius_phase_gain_1_s=0.005),
                               obstacles, GuidanceState.initial(3, 0), inputs)
    assert not np.array_equal(steeper.heading_rad, pi_b.heading_rad)  # the key is the gain


def test_maneuver_target_turns_stops_and_restarts() -> None:
    tgt = ManeuverTarget((0.0, 0.0), (0.0, 10.0),
                         (TargetLeg(100.0), TargetLeg(50.0, 0.0),
                          TargetLeg(100.0, 10.0, math.radians(0.3))))
    s = tgt.state_at(100.0)
    assert (s.x_m, s.y_m) == pytest.approx((0.0, 1000.0))
    held = tgt.state_at(149.0)
    assert (held.x_m, held.y_m, held.vx_m_s, held.vy_m_s) == pytest.approx((0, 1000, 0, 0))
    # Turning leg: constant speed, course rate 0.3 deg/s, continuous position.
    a, b = tgt.state_at(150.0 + 1e-6), tgt.state_at(250.0)
    assert a.y_m == pytest.approx(1000.0, abs=1e-3)
    assert math.hypot(b.vx_m_s, b.vy_m_s) == pytest.approx(10.0)
    assert math.atan2(b.vy_m_s, b.vx_m_s) == pytest.approx(math.pi / 2 + math.radians(30))
    # ... then the last leg continues past its duration.
    c = tgt.state_at(350.0)
    assert math.atan2(c.vy_m_s, c.vx_m_s) == pytest.approx(math.pi / 2 + math.radians(60))
    assert tgt.change_times_s == (100.0, 150.0)
    with pytest.raises(ValueError):
        ManeuverTarget((0.0, 0.0), (1.0, 0.0), (TargetLeg(0.0),))
