"""The target tracker (companion/estimation/target_track.py): a constant-velocity Kalman filter.

Bounds come from the filter's steady-state covariance (its discrete Riccati recursion, checked
against the closed form (5) of the module docstring) and chi-square / Rayleigh tails, not from
the runs: a run misses a bound with probability about ALPHA (then only if the filter is wrong
would it miss it reproducibly; the seeds are fixed).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.estimation.target_track import (
    TargetTracker,
    TrackerParams,
    UpdateOutcome,
    chi2_quantile_even,
    chi2_sf_even,
    steady_state_sigmas,
)
from companion.targets import ConstantVelocityTarget, TargetEstimate, TargetState, WaypointTarget

SIGMA_M = 5.0
RATE_HZ = 5.0
PERIOD_S = 1.0 / RATE_HZ
ALPHA = 1e-3
"""Chance that a correct filter misses one of these bounds."""
PARAMS = TrackerParams()
SS_POS_M, SS_VEL_M_S = steady_state_sigmas(PARAMS, SIGMA_M, PERIOD_S)
PAPER_TARGET = ConstantVelocityTarget((-400.0, 0.0), (0.0, 10.0))


def rayleigh_k(n_samples: int, alpha: float = ALPHA) -> float:
    """k with P(max of n 2-D errors > k sigma) <= alpha (union bound; exp(-k^2/2) each)."""
    return math.sqrt(2.0 * math.log(n_samples / alpha))


def track(motion: ConstantVelocityTarget | WaypointTarget, seconds: float, seed: int,
          tracker: TargetTracker | None = None, gap: tuple[float, float] | None = None,
          ) -> tuple[TargetTracker, list[tuple[float, TargetState]]]:
    """Feed 5 Hz detections with 5 m noise for ``seconds``; returns the tracker and the truth
    at each detection."""
    rng = np.random.default_rng(seed)
    tr = tracker or TargetTracker(PARAMS)
    truth = []
    for k in range(round(seconds * RATE_HZ) + 1):
        t = k * PERIOD_S
        if gap is not None and gap[0] < t < gap[0] + gap[1] - 1e-9:
            continue
        s = motion.state_at(t)
        noise = rng.normal(0.0, SIGMA_M, 2)
        tr.update(t, s.x_m + noise[0], s.y_m + noise[1])
        truth.append((t, s))
    return tr, truth


def errors(tr: TargetTracker, t_s: float, s: TargetState) -> tuple[float, float]:
    e = tr.predict(t_s)
    return (math.hypot(e.x_m - s.x_m, e.y_m - s.y_m),
            math.hypot(e.vx_m_s - s.vx_m_s, e.vy_m_s - s.vy_m_s))


def test_steady_state_matches_the_closed_form() -> None:
    # The continuous-time solution (5) is the T -> 0 limit of the discrete recursion.
    q, r = PARAMS.q_m2_s3, SIGMA_M ** 2 * PERIOD_S
    p_pp = math.sqrt(2.0) * q ** 0.25 * r ** 0.75
    p_vv = math.sqrt(2.0) * q ** 0.75 * r ** 0.25
    assert math.sqrt(p_pp) == pytest.approx(SS_POS_M, rel=0.05)
    assert math.sqrt(p_vv) == pytest.approx(SS_VEL_M_S, rel=0.05)
    fine_pos, fine_vel = steady_state_sigmas(PARAMS, SIGMA_M * math.sqrt(10), PERIOD_S / 10)
    assert fine_pos == pytest.approx(math.sqrt(p_pp), rel=0.01)
    assert fine_vel == pytest.approx(math.sqrt(p_vv), rel=0.01)
    # the numbers the module docstring quotes for the defaults
    assert (round(SS_POS_M, 2), round(SS_VEL_M_S, 2)) == (1.77, 0.85)


def test_chi2_helpers() -> None:
    assert chi2_sf_even(2 * math.log(100), 2) == pytest.approx(0.01)
    assert chi2_quantile_even(1e-6, 2) == pytest.approx(-2 * math.log(1e-6))
    assert chi2_quantile_even(0.05, 4) == pytest.approx(9.4877, abs=1e-3)
    assert chi2_quantile_even(0.05, 100) == pytest.approx(124.342, abs=1e-2)


def test_converges_on_a_10_m_s_straight_target() -> None:
    """50 seeded runs of the paper's target: after 20 s the filter has reached its steady
    state, each run's errors are within the Bonferroni Rayleigh bound and the ensemble RMS
    within the chi-square(2M) bound of the steady-state sigma. (A constant-velocity target has
    less process noise than the model's q, so the filter's covariance bounds its error from
    above: only upper bounds hold here; the two-sided consistency test is the next one.)"""
    runs = 50
    k_each = rayleigh_k(runs)
    hi_rms = math.sqrt(chi2_quantile_even(ALPHA / 2, 2 * runs) / runs)
    pos_sq, vel_sq, nees = [], [], []
    for seed in range(runs):
        tr, truth = track(PAPER_TARGET, 20.0, seed)
        t, s = truth[-1]
        assert t == pytest.approx(20.0)
        est = tr.predict(t)
        assert est.valid and est.age_s == 0.0
        # the filter's own sigma has converged to the steady state
        assert est.sigma_x_m == pytest.approx(SS_POS_M, rel=0.02)
        assert est.sigma_vx_m_s == pytest.approx(SS_VEL_M_S, rel=0.05)
        e_pos, e_vel = errors(tr, t, s)
        assert e_pos <= k_each * SS_POS_M, seed   # 4.65 sigma: 8.2 m
        assert e_vel <= k_each * SS_VEL_M_S, seed  # 4.0 m/s
        pos_sq.append(e_pos ** 2)
        vel_sq.append(e_vel ** 2)
        x, cov = tr.predicted_state(t)
        d = x[:2] - (s.x_m, s.y_m)
        nees.append(float(d @ np.linalg.solve(cov[:2, :2], d)))
    assert math.sqrt(np.mean(pos_sq) / 2) <= hi_rms * SS_POS_M   # per axis, 1.73 sigma
    assert math.sqrt(np.mean(vel_sq) / 2) <= hi_rms * SS_VEL_M_S
    assert np.mean(nees) <= hi_rms ** 2  # not over-confident
    assert tr.rejected == 0 and tr.out_of_order == 0


def test_covariance_is_consistent_when_the_target_follows_the_model() -> None:
    """Bar-Shalom 5.4: truth drawn from the filter's own model (white-noise acceleration of
    density q), 50 runs; the mean normalised estimation error squared of the full state at
    20 s must lie in the two-sided chi-square(4M)/M interval around 4."""
    runs = 50
    q = PARAMS.q_m2_s3
    f = np.array([[1, 0, PERIOD_S, 0], [0, 1, 0, PERIOD_S], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    qd = q * np.kron(np.array([[PERIOD_S ** 3 / 3, PERIOD_S ** 2 / 2],
                               [PERIOD_S ** 2 / 2, PERIOD_S]]), np.eye(2))
    chol = np.linalg.cholesky(qd)
    nees = []
    for seed in range(runs):
        rng = np.random.default_rng(1000 + seed)
        x = np.array([-400.0, 0.0, 0.0, 10.0])
        tr = TargetTracker(PARAMS)
        for k in range(101):
            if k:
                x = f @ x + chol @ rng.normal(size=4)
            tr.update(k * PERIOD_S, x[0] + rng.normal(0, SIGMA_M), x[1] + rng.normal(0, SIGMA_M))
        est, cov = tr.predicted_state(20.0)
        d = est - x
        nees.append(float(d @ np.linalg.solve(cov, d)))
    lo = chi2_quantile_even(1 - ALPHA / 2, 4 * runs) / runs
    hi = chi2_quantile_even(ALPHA / 2, 4 * runs) / runs
    assert lo <= float(np.mean(nees)) <= hi  # [2.8, 5.4]


def test_stays_converged_on_the_paper_target() -> None:
    """One 200 s run: every error after 20 s within the Rayleigh bound for its 900 samples."""
    rng = np.random.default_rng(7)
    tr = TargetTracker()
    n = 0
    k = rayleigh_k(901)
    for i in range(1001):
        t = i * PERIOD_S
        s = PAPER_TARGET.state_at(t)
        tr.update(t, s.x_m + rng.normal(0, SIGMA_M), s.y_m + rng.normal(0, SIGMA_M))
        if t >= 20.0:
            e_pos, e_vel = errors(tr, t, s)
            assert e_pos <= k * SS_POS_M and e_vel <= k * SS_VEL_M_S, t
            n += 1
    assert n == 901
    assert tr.rejected == 0 and tr.reinitialisations == 0


def test_predicts_through_a_5_s_gap() -> None:
    """No detections for 5 s: at the gap's end the error is within the bound of the filter's
    own predicted covariance, which is the steady state propagated by (1)-(2)."""
    runs = 50
    k_each = rayleigh_k(runs)
    gap = (30.0, 5.0)
    t_end = gap[0] + gap[1] - PERIOD_S  # the last instant without a detection
    for seed in range(runs):
        tr, truth = track(PAPER_TARGET, gap[0], seed)
        assert truth[-1][0] == pytest.approx(gap[0])
        est = tr.predict(t_end + PERIOD_S)
        assert est.age_s == pytest.approx(5.0) and est.valid
        s = PAPER_TARGET.state_at(t_end + PERIOD_S)
        e_pos, _ = errors(tr, t_end + PERIOD_S, s)
        assert e_pos <= k_each * est.sigma_pos_m, seed
        assert not tr.predict(gap[0] + PARAMS.max_age_s + 0.01).valid  # the watchdog's turn
    # the predicted sigma: steady-state P propagated over 5 s, analytically
    dt = 5.0
    q = PARAMS.q_m2_s3
    _, cov = tr.predicted_state(gap[0])
    p_pp, p_pv, p_vv = cov[0, 0], cov[0, 2], cov[2, 2]
    expected = p_pp + 2 * dt * p_pv + dt * dt * p_vv + q * dt ** 3 / 3
    assert tr.predict(gap[0] + dt).sigma_x_m == pytest.approx(math.sqrt(expected))
    assert math.sqrt(expected) < 3 * SS_POS_M + SS_VEL_M_S * dt  # bounded: ~6 m, not 50 m
    # detections resume: accepted, not gated
    tr2, _ = track(PAPER_TARGET, 60.0, 3, gap=gap)
    assert tr2.rejected == 0 and tr2.reinitialisations == 0
    assert errors(tr2, 60.0, PAPER_TARGET.state_at(60.0))[0] <= rayleigh_k(1) * SS_POS_M


def test_gates_a_200_m_outlier() -> None:
    tr, _ = track(PAPER_TARGET, 30.0, 1)
    reference, _ = track(PAPER_TARGET, 30.0, 1)
    s = PAPER_TARGET.state_at(30.1)
    assert tr.update(30.1, s.x_m + 200.0, s.y_m) is UpdateOutcome.REJECTED
    assert tr.last_d2 is not None and tr.last_d2 > 1000
    assert tr.rejected == 1 and tr.record(30.1)["rejected"] == 1
    before = reference.predict(30.2)
    after = tr.predict(30.2)
    assert (after.x_m, after.y_m, after.vx_m_s) == (before.x_m, before.y_m, before.vx_m_s)
    assert after.age_s == pytest.approx(0.2)  # the outlier did not refresh the track
    assert tr.update(30.2, s.x_m, s.y_m + 1.0) is UpdateOutcome.ACCEPTED
    assert tr.consecutive_rejections == 0


def test_reinitialises_after_consecutive_rejections() -> None:
    """The target 'jumps' 300 m (a new detection source): N rejections, then a new track."""
    tr, _ = track(PAPER_TARGET, 30.0, 2)
    n = PARAMS.reinit_after_rejections
    outcomes = [tr.update(30.0 + 0.2 * (i + 1), 0.0, 300.0 + 2.0 * i) for i in range(n)]
    assert outcomes == [UpdateOutcome.REJECTED] * (n - 1) + [UpdateOutcome.REINITIALISED]
    assert tr.reinitialisations == 1 and tr.rejected == n - 1
    est = tr.predict(tr.t_update_s or 0.0)
    assert (est.x_m, est.y_m) == (0.0, 300.0 + 2.0 * (n - 1))
    assert not est.valid  # velocity unknown until a second detection confirms it
    assert est.sigma_vel_m_s == pytest.approx(PARAMS.init_velocity_sigma_m_s)
    t = tr.t_update_s or 0.0
    assert tr.update(t + 0.2, 0.0, 302.0 + 2.0 * (n - 1)) is UpdateOutcome.ACCEPTED
    assert tr.predict(t + 0.2).valid


def test_out_of_order_detections_are_dropped() -> None:
    tr, _ = track(PAPER_TARGET, 10.0, 4)
    x_before, p_before = tr.x.copy(), tr.P.copy()
    assert tr.update(9.9, -400.0, 99.0) is UpdateOutcome.OUT_OF_ORDER
    assert tr.update(-5.0, -400.0, 99.0) is UpdateOutcome.OUT_OF_ORDER
    assert tr.out_of_order == 2 and tr.record(10.0)["out_of_order"] == 2
    assert np.array_equal(tr.x, x_before) and np.array_equal(tr.P, p_before)
    assert tr.t_update_s == pytest.approx(10.0)
    # the same instant again is not out of order (two sensors): a normal update
    assert tr.update(10.0, -400.0, 100.0) is UpdateOutcome.ACCEPTED


def test_waypoint_turn_is_tracked_within_the_lag_bound() -> None:
    """A 90 degree turn at 10 m/s (companion/targets.py WaypointTarget). Error <= the lag
    peak of the steady-state loop, exp(-pi/4) dv/omega (docstring (6)), plus the Rayleigh
    bound of the noise over the samples; 15 s after the turn back within the noise bound
    plus the lag's envelope sqrt(2) dv/omega exp(-omega t/sqrt(2))."""
    motion = WaypointTarget(((0.0, 0.0), (0.0, 500.0), (500.0, 500.0)), 10.0)
    t_turn = 50.0
    dv = math.hypot(10.0, 10.0)
    omega = (PARAMS.q_m2_s3 / (SIGMA_M ** 2 * PERIOD_S)) ** 0.25
    lag_peak = math.exp(-math.pi / 4) * dv / omega
    truth = [(k * PERIOD_S, motion.state_at(k * PERIOD_S)) for k in range(451)]
    k = rayleigh_k(sum(1 for t, _ in truth if t >= t_turn - 5.0) * 5)  # 5 seeds
    for seed in range(5):
        worst = 0.0
        replay = TargetTracker(PARAMS)
        rng = np.random.default_rng(seed)
        for t, s in truth:
            noise = rng.normal(0.0, SIGMA_M, 2)
            replay.update(t, s.x_m + noise[0], s.y_m + noise[1])
            if t < t_turn - 5.0:
                continue
            e_pos, _ = errors(replay, t, s)
            worst = max(worst, e_pos)
            assert e_pos <= lag_peak + k * SS_POS_M, (seed, t)  # 13.6 + 4.9 x 1.77 m
            if t >= t_turn + 15.0:
                envelope = math.sqrt(2) * dv / omega * math.exp(-omega * (t - t_turn)
                                                                 / math.sqrt(2))
                assert e_pos <= envelope + k * SS_POS_M, (seed, t)
        assert worst > 0.5 * lag_peak  # the lag is real: the bound is not vacuous
        assert replay.reinitialisations == 0


def test_position_and_velocity_measurements() -> None:
    """A track message with velocity: valid after one detection, velocity from the message."""
    tr = TargetTracker()
    assert tr.update(0.0, 10.0, 20.0, sigma_m=3.0, vx_m_s=1.0, vy_m_s=9.0,
                     sigma_v_m_s=0.5) is UpdateOutcome.INITIALISED
    est = tr.predict(0.0)
    assert est.valid and (est.vx_m_s, est.vy_m_s) == (1.0, 9.0)
    assert est.sigma_x_m == pytest.approx(3.0) and est.sigma_vx_m_s == pytest.approx(0.5)
    assert tr.update(1.0, 11.0, 29.0, vx_m_s=1.0, vy_m_s=9.0) is UpdateOutcome.ACCEPTED
    assert tr.update(2.0, 12.0, 38.0, vx_m_s=1.0, vy_m_s=None) is UpdateOutcome.INVALID
    # a position-only detection after one with velocity is fine
    assert tr.update(3.0, 13.0, 47.0, sigma_m=None) is UpdateOutcome.ACCEPTED


def test_update_from_a_message_and_the_guidance_estimate() -> None:
    class Msg:
        def __init__(self, t_s: float, y_m: float) -> None:
            self.t_s, self.x_m, self.y_m = t_s, -400.0, y_m
            self.vx_m_s = self.vy_m_s = self.sigma_m = None

    tr = TargetTracker()
    assert tr.guidance_estimate() is None
    assert tr.update_from(Msg(0.0, 0.0)) is UpdateOutcome.INITIALISED
    assert tr.guidance_estimate() is None  # not confirmed yet
    for k in range(1, 101):
        tr.update_from(Msg(k * 0.2, k * 2.0))
    est = tr.guidance_estimate()
    assert isinstance(est, TargetEstimate)
    assert est.t_s == pytest.approx(20.0)
    # the guidance's own extrapolation equals the filter's prediction
    for t in (20.0, 21.3, 24.9):
        p = tr.predict(t)
        g = est.predicted(t)
        assert (g.x_m, g.y_m, g.vx_m_s, g.vy_m_s) == pytest.approx(
            (p.x_m, p.y_m, p.vx_m_s, p.vy_m_s))
    assert g.vy_m_s == pytest.approx(10.0, abs=0.01)


def test_record_and_validity() -> None:
    tr = TargetTracker()
    rec = tr.record(0.0)
    assert rec["valid"] is False and rec["age_s"] is None and rec["updates"] == 0
    assert not tr.predict(0.0).valid
    tr.update(0.0, 0.0, 0.0)
    assert not tr.predict(0.0).valid  # one position: velocity unknown
    tr.update(0.2, 0.0, 2.0)
    assert tr.predict(0.2).valid
    assert tr.predict(0.1).age_s == 0.0  # before the last update: clamped
    assert tr.predict(5.2).valid and not tr.predict(5.21).valid
    rec = tr.record(1.2)
    assert set(rec) >= {"age_s", "sigma_pos_m", "sigma_vel_m_s", "updates", "rejected"}
    assert rec["age_s"] == pytest.approx(1.0) and rec["updates"] == 2
    assert rec["sigma_pos_m"] > 0 and rec["sigma_vel_m_s"] > 0


def test_invalid_numbers_are_dropped() -> None:
    tr = TargetTracker()
    for bad in [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, 1e12)]:
        assert tr.update(*bad) is UpdateOutcome.INVALID
    assert tr.update(0.0, 0.0, 0.0, sigma_m=-1.0) is UpdateOutcome.INVALID
    assert tr.update(0.0, 0.0, 0.0, sigma_m=math.nan) is UpdateOutcome.INVALID
    assert tr.invalid == 5 and not tr.initialised
    with pytest.raises(ValueError):
        TrackerParams(accel_noise_m_s2=0.0)


finite = st.floats(-1e6, 1e6, allow_nan=False)
detection = st.tuples(
    st.floats(0.0, 40.0),                                   # time step (s)
    finite, finite,                                         # position
    st.none() | st.floats(1e-6, 1e6),                       # sigma (clamped)
    st.none() | st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
    st.none() | st.floats(1e-6, 1e6))
anything = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=300, deadline=None)
@given(st.lists(detection, min_size=1, max_size=40), st.floats(0.0, 1e4),
       st.floats(0.05, 20.0))
def test_property_finite_outputs_and_spd_covariance(dets: list[tuple[Any, ...]], query_s: float,
                                                   accel: float) -> None:
    tr = TargetTracker(TrackerParams(accel_noise_m_s2=accel))
    t = 0.0
    for dt, x, y, sigma, vel, sigma_v in dets:
        t += dt
        vx, vy = vel if vel is not None else (None, None)
        tr.update(t, x, y, sigma, vx, vy, sigma_v)
        p = tr.P
        assert np.all(np.isfinite(tr.x)) and np.all(np.isfinite(p))
        assert np.allclose(p, p.T, rtol=0, atol=1e-9 * float(np.max(np.abs(p))))
        np.linalg.cholesky(p)  # raises unless positive definite
        assert float(np.min(np.linalg.eigvalsh(p))) > 0.0
    est = tr.predict(t + query_s)
    values = [est.x_m, est.y_m, est.vx_m_s, est.vy_m_s, est.sigma_x_m, est.sigma_y_m,
              est.sigma_vx_m_s, est.sigma_vy_m_s, est.sigma_pos_m, est.sigma_vel_m_s, est.age_s]
    assert all(math.isfinite(v) for v in values)
    assert est.sigma_pos_m >= max(est.sigma_x_m, est.sigma_y_m) - 1e-9
    assert tr.updates + tr.rejected + tr.out_of_order + tr.invalid == len(dets)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(anything, anything, anything, st.none() | anything), max_size=20))
def test_property_never_raises_on_any_input(dets: list[tuple[Any, ...]]) -> None:
    tr = TargetTracker()
    for t, x, y, sigma in dets:
        tr.update(t, x, y, sigma)
        assert np.all(np.isfinite(tr.x)) and np.all(np.isfinite(tr.P))
    tr.predict(0.0)
    tr.record(1.0)
