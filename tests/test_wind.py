"""Wind from telemetry: ground velocity - airspeed along the heading, filtered."""

from __future__ import annotations

import math

import numpy as np

from companion.config.geo import GeoOrigin
from companion.estimation.wind import WindEstimator
from companion.telemetry import PositionSample, TelemetryState


def _sample(tel: TelemetryState, t_s: float, psi: float, airspeed: float,
            wind: tuple[float, float], rng: np.random.Generator) -> None:
    vx = airspeed * math.cos(psi) + wind[0] + rng.normal(0, 0.3)
    vy = airspeed * math.sin(psi) + wind[1] + rng.normal(0, 0.3)
    tel.position = PositionSample(0.0, 0.0, 100.0, vx, vy, 0.0, t_s, t_s)
    tel.heading_rad = psi
    tel.airspeed_m_s = airspeed + rng.normal(0, 0.2)


def _orbit(est: WindEstimator, i: int, seconds: float, wind: tuple[float, float],
           fixed_wing: bool = True) -> None:
    rng = np.random.default_rng(i)
    tel = TelemetryState(i + 1, GeoOrigin())
    tel.vehicle_type = 1 if fixed_wing else 2
    for k in range(int(seconds * 25)):  # 25 Hz, flying a 0.07 rad/s orbit
        t = k / 25
        _sample(tel, t, 0.07 * t + i, 20.0, wind, rng)
        est.update(i, tel)


def test_estimate_within_1_m_s_after_60_s_of_orbiting() -> None:
    est = WindEstimator()
    wind = (-5.0, 0.0)
    for i in range(3):
        _orbit(est, i, 60.0, wind)
    w = est.estimate()
    assert w is not None
    assert math.dist(w, wind) < 1.0
    assert est.samples > 3 * 60 * 25 * 0.9


def test_no_estimate_before_convergence_and_none_from_multicopters() -> None:
    est = WindEstimator(tau_s=10.0)
    _orbit(est, 0, 5.0, (3.0, 3.0))
    assert est.estimate() is None  # 5 s of a 10 s filter is not converged
    mc = WindEstimator()
    _orbit(mc, 0, 60.0, (3.0, 3.0), fixed_wing=False)
    assert mc.estimate() is None and mc.samples == 0


def test_outliers_are_rejected() -> None:
    est = WindEstimator()
    tel = TelemetryState(1, GeoOrigin())
    tel.vehicle_type = 1
    tel.heading_rad, tel.airspeed_m_s = 0.0, 20.0
    for k, vx in enumerate([20.0, 20.0, 200.0, float("nan"), 20.0]):
        tel.position = PositionSample(0, 0, 100, vx, 0.0, 0.0, k * 0.04, k * 0.04)
        est.update(0, tel)
    assert est.rejected == 2
