"""Analytic checks of the Lyapunov field and the line source (guidance.md 5.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.guidance import Obstacle, ObstacleSet
from companion.guidance import lyapunov_field as lgvf
from companion.guidance.obstacles import evaluate

RD = 300.0
V0 = 20.0


def _points(count: int = 500, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = rng.uniform(1.0, 3000.0, count)
    th = rng.uniform(-math.pi, math.pi, count)
    return r * np.exp(1j * th)


@pytest.mark.parametrize("sense", [1, -1])
def test_unit_field_has_unit_magnitude(sense: int) -> None:
    f = lgvf.unit_field(_points(), RD, sense)
    assert np.allclose(np.abs(f), 1.0, atol=1e-12)


@pytest.mark.parametrize("sense", [1, -1])
def test_field_direction_closed_form(sense: int) -> None:
    """psi_f = theta + lambda 2 atan(r / r_d) (eq. 1.2)."""
    z = _points()
    f = lgvf.unit_field(z, RD, sense)
    expected = np.angle(z) + sense * 2 * np.arctan(np.abs(z) / RD)
    diff = np.angle(f) - expected
    assert np.allclose(np.arctan2(np.sin(diff), np.cos(diff)), 0.0, atol=1e-9)
    # On the circle the field is tangential, in the orbit sense.
    on_circle = RD * np.exp(1j * np.linspace(-3, 3, 13))
    tangential = lgvf.unit_field(on_circle, RD, sense) / (1j * sense * on_circle / RD)
    assert np.allclose(tangential, 1.0, atol=1e-12)
    # Far away it points at the target; at the centre it is 0 (callers hold their heading).
    far = np.array([1e7 + 0j])
    assert np.allclose(lgvf.unit_field(far, RD, sense), -1.0, atol=1e-4)
    assert lgvf.unit_field(np.array([0j]), RD, sense)[0] == 0


def test_turn_rate_along_the_field_table() -> None:
    """guidance.md 5.2: psi_f_dot = 4 v0 r_d^3 / (r^2 + r_d^2)^2 at v0 = 20, r_d = 300."""
    table = {30: 0.2614, 120: 0.1982, 200: 0.1278, 300: 0.0667, 600: 0.01067, 1000: 0.00182}
    r = np.array(list(table), dtype=float)
    got = lgvf.turn_rate_along_field_rad_s(r, RD, V0, 1)
    # The table is rounded to its last digit.
    for (radius, ref), value in zip(table.items(), got, strict=True):
        assert value == pytest.approx(ref, abs=0.5 * 10 ** math.floor(math.log10(ref) - 2)), radius
    assert lgvf.turn_rate_along_field_rad_s(RD, RD, V0, 1) == pytest.approx(V0 / RD, rel=1e-12)


@pytest.mark.parametrize("sense", [1, -1])
def test_field_rate_formulas_match_finite_differences(sense: int) -> None:
    """Eq. 1.4/1.5 along the field, and eq. 1.7 for the velocity-addition demand, against
    finite differences of the directions along the actual motion."""
    z0 = _points(60, seed=5)
    z0 = z0[np.abs(z0) > 50]
    v_t = 10j
    wind = 3 + 1j
    v_i = np.full(z0.shape, 22.0)
    h = 1e-4
    f0 = lgvf.unit_field(z0, RD, sense)
    rel_v = v_i * f0  # relative velocity of a vehicle that flies the field exactly
    rate = lgvf.field_direction_rate_rad_s(z0, rel_v, RD, sense)
    f1 = lgvf.unit_field(z0 + rel_v * h, RD, sense)
    fd = np.angle(f1 / f0) / h
    assert np.allclose(rate, fd, atol=1e-5)
    # Along the field at speed v0 it is eq. 1.4.
    along = lgvf.field_direction_rate_rad_s(z0, V0 * f0, RD, sense)
    assert np.allclose(along, lgvf.turn_rate_along_field_rad_s(np.abs(z0), RD, V0, sense))
    # Eq. 1.7: rate of a = v_t + v_i f - W.
    a0 = v_t + v_i * f0 - wind
    a1 = v_t + v_i * f1 - wind
    demand = lgvf.demand_heading_rate_rad_s(v_i, rate, a0, f0)
    assert np.allclose(demand, np.angle(a1 / a0) / h, atol=1e-5)


def test_convergence_time_reference_numbers() -> None:
    """guidance.md 5.2 ideal convergence times (eq. 1.3)."""
    for r0, t15, t3 in ((2059, 138.5, 163.0), (474, 41.3, 65.7), (524, 46.6, 71.1)):
        assert lgvf.convergence_time_s(r0, 15, RD, V0) == pytest.approx(t15, abs=0.06)
        assert lgvf.convergence_time_s(r0, 3, RD, V0) == pytest.approx(t3, abs=0.06)


def test_line_source_mid_face_normal_speed_is_half_sigma() -> None:
    """Just off the middle of a wall the normal speed is sigma / 2 (= Q for walls, sigma = 2Q),
    on both sides, pointing away."""
    wall = ObstacleSet.compile([Obstacle("w", "wall", ((0.0, 0.0), (2000.0, 0.0)))])
    p = np.array([1000 + 0.01j, 1000 - 0.01j, 1000 + 5j])
    infl = evaluate(wall, p, np.ones(3, dtype=bool), 0.0, 0.0, 1e6)
    v = infl.source_per_q[:, 0]
    sigma_per_q = 2.0
    assert v[0].imag == pytest.approx(sigma_per_q / 2, abs=1e-4)
    assert v[1].imag == pytest.approx(-sigma_per_q / 2, abs=1e-4)
    assert abs(v[0].real) < 1e-6
    # A little further off it is the subtended angle over pi.
    assert v[2].imag == pytest.approx(2 * math.atan(1000 / 5) / math.pi, rel=1e-9)


def test_polygon_source_matches_a_circle_far_away() -> None:
    """A polygon's edge sources have sigma = 2 pi a_circ Q / perimeter: far away it acts like a
    point source of flux 2 pi a_circ Q, as a circle of that radius does."""
    square = Obstacle("s", "polygon", ((-40, -40), (40, -40), (40, 40), (-40, 40)))
    a_circ = 40 * math.sqrt(2)
    circle = Obstacle("c", "circle", ((0.0, 0.0),), radius_m=a_circ)
    obs = ObstacleSet.compile([square, circle])
    p = np.array([5000 + 3000j, -7000 + 100j])
    infl = evaluate(obs, p, np.ones(2, dtype=bool), 0.0, 0.0, 1e6)
    assert np.allclose(infl.source_per_q[:, 0], infl.source_per_q[:, 1], rtol=1e-3)
    # At mid-edge the normal speed is about Q (guidance.md 2.3: ~1.0 Q with the scaled sigma).
    mid = evaluate(obs, np.array([40.01 + 0j]), np.ones(1, dtype=bool), 0.0, 0.0, 1e6)
    assert mid.source_per_q[0, 0].real == pytest.approx(1.0, abs=0.15)


def test_moving_obstacle_geometry_advances_with_time() -> None:
    ob = Obstacle("m", "polygon", ((0, 0), (10, 0), (10, 10), (0, 10)), velocity_m_s=(0, 5))
    obs = ObstacleSet.compile([ob])
    p = np.array([5 + 105j])
    at_0 = evaluate(obs, p, np.ones(1, dtype=bool), 0.0, 0.0, 1e6).clearance_m[0, 0]
    at_20 = evaluate(obs, p, np.ones(1, dtype=bool), 20.0, 0.0, 1e6).clearance_m[0, 0]
    assert at_0 == pytest.approx(95.0)
    assert at_20 == pytest.approx(-5.0)  # inside: the square now spans y 100..110
