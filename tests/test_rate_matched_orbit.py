"""Formulation B's rate-matched orbit (docs/guidance.md 8.4): at constant airspeed with
|v_t - W| = v0 / 2 the fleet keeps even gaps by flying a shifted, shaped orbit whose range is
short where the relative speed is slow and long where it is fast.

The geometry is checked directly; the kinematic runs (three vehicles with a 10 m/s target, both
orbit senses; five with 8 m/s of wind) must hold every neighbour gap within 10 deg of the
spacing over the last 100 s, which the circle about the target (the law of 8.3, the shift off)
misses by far."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from companion.guidance import PRESETS
from companion.guidance.step import rate_matched_orbit
from tests.scenarios import run

RD, V0 = 300.0, 20.0


def _mapping(n: int, target_m_s: tuple[float, float], wind_m_s: tuple[float, float],
             sense: str, duration_s: float, **guidance: Any) -> dict[str, Any]:
    """n vehicles evenly spaced 300 m from a moving target, formulation B on phase-pi."""
    vehicles = [{"name": f"uav{k + 1}",
                 "start": {"x_m": round(RD * math.cos(2 * math.pi * k / n), 3),
                           "y_m": round(RD * math.sin(2 * math.pi * k / n), 3),
                           "heading": "field"},
                 "altitude_m": 100 + 10 * k} for k in range(n)]
    return {"name": "rate-matched", "duration_s": duration_s, "dt_s": 0.025,
            "guidance_period_s": 0.05, "wind_m_s": list(wind_m_s),
            "target": {"start_m": [0, 0], "velocity_m_s": list(target_m_s)},
            "vehicles": vehicles,
            "guidance": {"preset": "phase-pi", "formulation": "B", "orbit_sense": sense,
                         "phase_spacing_deg": "auto", **guidance},
            "output": {"sample_period_s": 0.5}}


def test_presets_fly_the_rate_matched_orbit_and_paper_keeps_the_circle() -> None:
    assert PRESETS["paper"].orbit_shift_gain == 0.0
    assert PRESETS["phase-pi"].orbit_shift_gain == 1.0
    assert PRESETS["companion-20hz"].orbit_shift_gain == 1.0


@pytest.mark.parametrize("sense", [1, -1])
def test_the_orbit_is_symmetric_about_the_standoff_and_short_on_the_slow_side(sense: int) -> None:
    params = PRESETS["phase-pi"].with_changes(formulation="B", orbit_sense=sense)
    c = 10j  # v_t - W: the slow side is where the orbit runs with c
    # points on the shaped orbit: centre + R(alpha') e^{i alpha}
    alpha = np.linspace(0, 2 * np.pi, 721)[:-1]
    z_f, _, _ = rate_matched_orbit(params, c, V0, np.zeros(1, dtype=complex), RD)
    centre = -z_f[0]
    probe = centre + RD * np.exp(1j * alpha)  # any point: only its angle about the centre counts
    _, r_shape, tilt = rate_matched_orbit(params, c, V0, probe, RD)
    orbit = centre + r_shape * np.exp(1j * alpha)
    r = np.abs(orbit)
    assert np.all(np.abs(tilt) == pytest.approx(1.0))
    assert r.min() + r.max() == pytest.approx(2 * RD, rel=1e-3)  # extremes equally far from r_d
    assert 100.0 < RD - r.min() < 150.0  # q = 0.5: about r_d q
    # the near point is where the orbit's direction of travel is along c (the slow side)
    near = orbit[np.argmin(r)]
    e_theta = 1j * sense * near / abs(near)
    assert (e_theta * np.conj(c)).real > 9.0
    # no relative wind, no shift
    z0, r0, t0 = rate_matched_orbit(params, 0j, V0, probe, RD)
    assert np.array_equal(z0, probe) and np.allclose(r0, RD) and np.allclose(t0, 1.0)


@pytest.mark.parametrize("sense", ["ccw", "cw"])
def test_three_vehicles_keep_their_gaps_at_constant_airspeed(sense: str) -> None:
    _, result, metrics, _ = run(_mapping(3, (0.0, 10.0), (0.0, 0.0), sense, 400.0))
    assert np.ptp(result.trajectory.airspeed_m_s) < 1e-9  # constant airspeed throughout
    gap = metrics["fleet"]["phase_gap_error_deg_max"]  # over the last 100 s
    assert gap is not None and gap <= 10.0, gap
    worst = max(m["range_error_max_m"] for m in metrics["vehicles"].values())
    assert worst < 140.0, worst  # the orbit's own +-125 m, and no more


def test_five_vehicles_in_wind_keep_their_gaps() -> None:
    _, _, metrics, _ = run(_mapping(5, (0.0, 2.0), (0.0, -8.0), "ccw", 400.0))
    gap = metrics["fleet"]["phase_gap_error_deg_max"]
    assert gap is not None and gap <= 10.0, gap


def test_the_circle_about_the_target_cannot_keep_them() -> None:
    """The same run with the shift off (the law of 8.3): the gaps swing far beyond 10 deg."""
    _, _, metrics, _ = run(_mapping(3, (0.0, 10.0), (0.0, 0.0), "ccw", 400.0,
                                    orbit_shift_gain=0.0))
    assert metrics["fleet"]["phase_gap_error_deg_max"] > 30.0
