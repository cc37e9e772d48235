"""The safety filter, separation and feasibility (docs/guidance.md section 13).

The property: from random starts, in winds up to 8 m/s, among moving obstacles up to 15 m/s,
generated so that avoidance is feasible by a criterion that does not use the guidance, the
kinematic simulator's vehicle never has a sample inside an inflated obstacle and the guidance
never reports infeasible. The criterion (13.2): obstacle speed <= v_max - |W| - 5 m/s; gaps
between inflated obstacles (at every time of the run) wider than two turn diameters at v_max
(600 m); a start outside every inflated obstacle by at least a turn diameter at v_max plus
the distance the obstacle moves in a half turn plus 100 m.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from companion.analysis.clearance import min_clearance_m
from companion.fleet.fleet_guidance import TickResult, tick_record
from companion.guidance import (
    PRESETS,
    GuidanceInputs,
    GuidanceState,
    Obstacle,
    ObstacleSet,
    guidance_step,
)
from companion.guidance import safety as sf
from companion.targets import TargetState
from sim.world.scenario import scenario_from_mapping
from sim.world.simulator import SimulationResult, simulate

V_MAX, OMEGA = 30.0, 0.2
TURN_DIAMETER_M = 2 * V_MAX / OMEGA
MARGIN_M = PRESETS["phase-pi"].inflation_margin_m


def _mapping(obstacles: list[dict[str, Any]], start: tuple[float, float], heading_deg: float,
             wind: tuple[float, float], duration_s: float, guidance: dict[str, Any]
             ) -> dict[str, Any]:
    return {"name": "safety", "duration_s": duration_s, "dt_s": 0.1, "guidance_period_s": 0.1,
            "wind_m_s": list(wind), "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]},
            "vehicles": [{"name": "uav1", "start": {"x_m": start[0], "y_m": start[1],
                                                    "heading": heading_deg}}],
            "obstacles": obstacles, "guidance": guidance}


def _fly(mapping: dict[str, Any]) -> tuple[float, SimulationResult]:
    scn = scenario_from_mapping(mapping)
    result = simulate(scn)
    tr = result.trajectory
    return min_clearance_m(list(scn.obstacles), tr.x_m, tr.y_m, tr.t_s), result


@st.composite
def feasible_scenes(draw: st.DrawFn) -> dict[str, Any]:
    wind_speed = draw(st.floats(0.0, 8.0))
    wind_dir = draw(st.floats(0.0, 2 * math.pi))
    wind = (wind_speed * math.cos(wind_dir), wind_speed * math.sin(wind_dir))
    start_dir = draw(st.floats(0.0, 2 * math.pi))
    start_range = draw(st.floats(600.0, 1000.0))
    start = (start_range * math.cos(start_dir), start_range * math.sin(start_dir))
    heading = draw(st.floats(0.0, 360.0))
    count = draw(st.integers(1, 2))
    obstacles: list[dict[str, Any]] = []
    meets: list[float] = []
    for j in range(count):
        radius = draw(st.floats(30.0, 80.0))
        speed = draw(st.floats(0.0, min(15.0, V_MAX - wind_speed - 5.0)))
        direction = draw(st.floats(0.0, 2 * math.pi))
        # Where and when it crosses the vehicle's region: on or about the orbit.
        q_dir = draw(st.floats(0.0, 2 * math.pi))
        q_range = draw(st.floats(0.0, 900.0))
        t_meet = draw(st.floats(30.0, 100.0))
        vel = (speed * math.cos(direction), speed * math.sin(direction))
        centre = (q_range * math.cos(q_dir) - vel[0] * t_meet,
                  q_range * math.sin(q_dir) - vel[1] * t_meet)
        room = TURN_DIAMETER_M + speed * math.pi / OMEGA + 100.0
        start_clear = math.dist(start, centre) - radius - MARGIN_M
        assume(start_clear >= room)  # room to turn at the start
        obstacles.append({"id": f"o{j}", "kind": "circle", "center_m": list(centre),
                          "radius_m": radius, "velocity_m_s": list(vel)})
        meets.append(t_meet)
    duration = max(meets) + 60.0
    if count == 2:
        a, b = obstacles
        t = np.linspace(0.0, duration, 400)
        ca = np.array(a["center_m"])[:, None] + np.array(a["velocity_m_s"])[:, None] * t
        cb = np.array(b["center_m"])[:, None] + np.array(b["velocity_m_s"])[:, None] * t
        gap = (np.hypot(*(ca - cb)).min() - a["radius_m"] - b["radius_m"] - 2 * MARGIN_M)
        assume(gap >= 2 * TURN_DIAMETER_M)  # a gap wider than two turn diameters
    return {"obstacles": obstacles, "start": start, "heading": heading, "wind": wind,
            "duration": duration}


def _check_scene(scene: dict[str, Any], guidance: dict[str, Any]) -> None:
    clearance, result = _fly(_mapping(scene["obstacles"], scene["start"], scene["heading"],
                                      scene["wind"], scene["duration"], guidance))
    assert clearance >= MARGIN_M, f"entered an inflated obstacle: clearance {clearance:.1f} m"
    assert result.infeasible_reason is not None
    assert not result.infeasible_reason.any(), result.guidance_report()["infeasible_reasons"]


_FAST = settings(max_examples=3, derandomize=True, database=None, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
_SLOW = settings(max_examples=60, derandomize=True, database=None, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@_FAST
@given(feasible_scenes())
def test_feasible_scenes_keep_out_of_inflated_obstacles(scene: dict[str, Any]) -> None:
    _check_scene(scene, {"preset": "phase-pi"})


@pytest.mark.slow
@_SLOW
@given(feasible_scenes(), st.sampled_from(["phase-pi", "companion-20hz"]), st.booleans())
def test_feasible_scenes_keep_out_many(scene: dict[str, Any], preset: str,
                                       sources: bool) -> None:
    guidance: dict[str, Any] = {"preset": preset}
    if not sources:  # the filter alone
        guidance.update(source_mode="paper", source_strength_m_s=0.0)
    _check_scene(scene, guidance)


NO_SOURCES = {"preset": "phase-pi", "source_mode": "paper", "source_strength_m_s": 0.0}


@pytest.mark.parametrize(("obstacle", "start", "wind", "duration"), [
    ({"id": "fast", "kind": "circle", "center_m": [1500, 0], "radius_m": 60,
      "velocity_m_s": [-15, 0]}, (-800, 0), (5, 3), 100.0),
    ({"id": "wall", "kind": "wall", "points_m": [[-500, -400], [-500, 400]]},
     (-900, 0), (8, 0), 60.0),
], ids=["head-on-15-m-s", "wall-downwind"])
def test_the_filter_alone_keeps_out(obstacle: dict[str, Any], start: tuple[float, float],
                                    wind: tuple[float, float], duration: float) -> None:
    """With the sources off, the filter is what turns the vehicle away, in time."""
    clearance, result = _fly(_mapping([obstacle], start, 0.0, wind, duration, NO_SOURCES))
    report = result.guidance_report()
    assert report["safety_override_s_max"] > 0
    assert clearance >= MARGIN_M
    assert not report["infeasible"]
    # ... and without the filter the same vehicle goes in (the case is not trivial).
    off, _ = _fly(_mapping([obstacle], start, 0.0, wind, duration,
                           {**NO_SOURCES, "safety_filter": False}))
    assert off < MARGIN_M


def test_no_escape_is_reported_as_avoidance_infeasible() -> None:
    """A wide obstacle faster than the vehicle can fly, closing from near (150 m from its
    inflated edge at 60 m/s, 450 m to dodge sideways): reported, not silent."""
    obstacle = {"id": "fast", "kind": "circle", "center_m": [-300, 0], "radius_m": 400,
                "velocity_m_s": [-40, 0]}
    _, result = _fly(_mapping([obstacle], (-900, 0), 0.0, (0, 0), 20.0, NO_SOURCES))
    report = result.guidance_report()
    assert report["infeasible"]
    assert "avoidance" in report["infeasible_reasons"]


@pytest.mark.parametrize(("v0", "c_abs", "expected"), [
    (20.0, 10.0, (20.0, 0)),  # the paper's |v_t - W| = 10: exactly feasible
    (20.0, 0.0, (20.0, 0)),
    (20.0, 10.5, (20.0, sf.ORBIT_NONE)),  # [20.5, 19.5] is empty: the envelope's middle
    (25.0, 13.0, (20.0, sf.ORBIT_NONE)),
    (25.0, 8.0, (22.0, sf.ORBIT_SPEED)),  # v_max - |c| = 22 < v0: a slower orbit
    (12.0, 5.0, (15.0, sf.ORBIT_SPEED)),  # v0 - |c| < v_min: a faster one
])
def test_orbit_field_speed(v0: float, c_abs: float, expected: tuple[float, int]) -> None:
    flown, code = sf.orbit_field_speed(v0, c_abs, 10.0, 30.0, "A")
    assert flown == pytest.approx(expected[0])
    assert code == expected[1]


def test_orbit_field_speed_raises_v0_when_the_envelope_needs_it() -> None:
    # v_min 15: v0 - |c| >= 15 needs v0 >= 21 with |c| = 6; v_max - |c| = 24.
    assert sf.orbit_field_speed(20.0, 6.0, 15.0, 30.0, "A") == (pytest.approx(21.0),
                                                                sf.ORBIT_SPEED)
    assert sf.orbit_field_speed(20.0, 20.0, 10.0, 30.0, "B")[1] == sf.ORBIT_NONE
    assert sf.orbit_field_speed(20.0, 15.0, 10.0, 30.0, "B")[1] == 0


def test_clearance_at_follows_moving_obstacles_in_time() -> None:

    obs = ObstacleSet.compile([
        Obstacle("c", "circle", ((0.0, 0.0),), radius_m=10.0, velocity_m_s=(10.0, 0.0)),
        Obstacle("sq", "polygon", ((500.0, -10.0), (520.0, -10.0), (520.0, 10.0),
                                   (500.0, 10.0))),
    ])
    pts = np.array([100 + 0j, 100 + 0j, 510 + 0j, 530 + 0j])
    times = np.array([0.0, 10.0, 0.0, 0.0])
    got = sf.clearance_at(obs, pts, times, 5.0)
    assert got == pytest.approx([85.0, -15.0, -15.0, 5.0])


def test_paper_preset_has_everything_off() -> None:
    paper = PRESETS["paper"]
    assert not paper.safety_filter and not paper.orbit_speed_adapt
    assert not paper.separation.enabled
    for name in ("companion-20hz", "phase-pi"):
        p = PRESETS[name]
        assert p.safety_filter and p.orbit_speed_adapt and p.separation.enabled
        assert p.separation.radius_m == p.separation_min_m == 50.0


def _one_step(params: Any, wind: tuple[float, float], target_v: tuple[float, float]) -> Any:
    n = 2
    inputs = GuidanceInputs(
        t_s=0.0, position_m=np.array([[400.0, 0.0], [-400.0, 50.0]]),
        ground_velocity_m_s=np.array([[0.0, 20.0], [0.0, -20.0]]),
        heading_rad=np.array([math.pi / 2, -math.pi / 2]), altitude_m=np.full(n, 100.0),
        altitude_target_m=np.full(n, 100.0), dt_s=np.zeros(n), live=np.ones(n, dtype=bool),
        target_position_m=(0.0, 0.0), target_velocity_m_s=target_v, wind_m_s=wind)
    cmds, _ = guidance_step(params, ObstacleSet.empty(), GuidanceState.initial(n, 0), inputs)
    return cmds


def test_the_step_reports_an_infeasible_orbit_and_flies_the_feasible_speed() -> None:
    pi = PRESETS["phase-pi"]
    ok = _one_step(pi, (0.0, -8.0), (0.0, 2.0))  # |c| = 10: exactly feasible
    assert not ok.infeasible.any() and np.all(ok.field_speed_m_s == 20.0)
    none = _one_step(pi, (0.0, -8.0), (0.0, 10.0))  # |c| = 18
    assert none.infeasible.all() and np.all(none.infeasible_reason == sf.ORBIT_NONE)
    # A faster configured v0 (25 m/s) with |c| = 8: v0' = v_max - |c| = 22 m/s is flown.
    fast = pi.with_changes(field_speed_m_s=25.0)
    slow = _one_step(fast, (0.0, -4.0), (0.0, 4.0))
    assert np.all(slow.infeasible_reason == sf.ORBIT_SPEED)
    assert slow.field_speed_m_s == pytest.approx([22.0, 22.0])
    kept = _one_step(fast.with_changes(orbit_speed_adapt=False), (0.0, -4.0), (0.0, 4.0))
    assert np.all(kept.infeasible_reason == sf.ORBIT_SPEED)  # reported, but v0 flown
    assert kept.field_speed_m_s == pytest.approx([25.0, 25.0])
    assert not np.allclose(kept.airspeed_m_s, slow.airspeed_m_s)


def test_the_paper_preset_reports_but_does_not_change_its_commands() -> None:
    paper = PRESETS["paper"]
    reported = _one_step(paper, (0.0, -8.0), (0.0, 10.0))
    assert reported.infeasible.all() and np.all(reported.field_speed_m_s == 20.0)
    assert not reported.safety_override.any()


def test_the_tick_log_record_carries_the_flags() -> None:
    cmds = _one_step(PRESETS["phase-pi"], (0.0, -8.0), (0.0, 10.0))
    result = TickResult(0.0, cmds, [None, None], [True, True], [0.0, 0.0],
                        TargetState(0.0, 0.0, 0.0, 10.0), False, np.zeros((2, 2)),
                        np.zeros(2), np.full(2, 100.0))
    record = tick_record(result, 0, "uav1")
    assert record["flags"]["infeasible"] is True
    assert record["flags"]["infeasible_reasons"] == ["orbit-none"]
    assert record["flags"]["safety_override"] is False
    assert record["field_speed_m_s"] == 20.0
