"""The paper's scenario in the kinematic simulator, and its variants (guidance issue's
acceptance): standoff within 15 m of 300 m by 300 s, neighbour phase gaps within spacing +- 20
degrees over the last 100 s, no sample inside an obstacle, turn rate <= 0.2 rad/s."""

from __future__ import annotations

import numpy as np
import pytest

from companion.guidance import Obstacle
from tests.scenarios import paper_mapping, run


def _assert_criteria(metrics: dict, failures: list[str], spacing_deg: float) -> None:
    assert failures == [], failures
    gaps = metrics["fleet"]["phase_gap_deg"]
    assert spacing_deg - 20 <= gaps["min"] <= gaps["max"] <= spacing_deg + 20
    for name, m in metrics["vehicles"].items():
        assert m["settle_time_s"] is not None and m["settle_time_s"] <= 300, name
        assert m["max_turn_rate_rad_s"] <= 0.2 + 1e-12, name


def test_paper_scenario_with_obstacles_meets_the_criteria() -> None:
    scn, _, metrics, failures = run(paper_mapping())
    assert len(scn.obstacles) == 5 and any(o.velocity_m_s != (0, 0) for o in scn.obstacles)
    _assert_criteria(metrics, failures, 120.0)
    for name, m in metrics["vehicles"].items():
        assert m["min_clearance_m"] > 0, f"{name} entered an obstacle"
        assert m["range_error_max_m"] < 2.0, name


def test_obstacles_lie_across_the_obstacle_free_paths() -> None:
    """Each obstacle of configs/paper.yaml blocks a path flown without obstacles: some
    vehicle's obstacle-free trajectory enters it (a wall: crosses it)."""
    mapping = paper_mapping()
    obstacles = [Obstacle(o["id"], o["kind"], tuple(map(tuple, o["points_m"])),
                          velocity_m_s=tuple(o.get("velocity_m_s", (0, 0))))
                 for o in mapping["obstacles"]]
    mapping["obstacles"] = []
    _, result, _, _ = run(mapping)
    traj = result.trajectory
    p = traj.x_m + 1j * traj.y_m
    blocked = {}
    for ob in obstacles:
        # Rigid motion: the distance at t equals the distance of p - v t at t = 0.
        d = ob.signed_distance_m(p - complex(*ob.velocity_m_s) * traj.t_s, 0.0)
        hit = d < (1.0 if ob.kind == "wall" else 0.0)
        blocked[ob.id] = sorted(set(traj.vehicle[hit]))
    assert all(blocked.values()), blocked
    lower = {"uav2", "uav3"}
    for ob_id in ("square_a", "wall_a", "square_b", "wall_b"):
        assert lower & set(blocked[ob_id]), (ob_id, blocked[ob_id])


def test_paper_scenario_without_obstacles_matches_reference_numbers() -> None:
    mapping = paper_mapping()
    mapping["obstacles"] = []
    _, _, metrics, failures = run(mapping)
    _assert_criteria(metrics, failures, 120.0)
    settle = {n: m["settle_time_s"] for n, m in metrics["vehicles"].items()}
    # guidance.md 5.3 (same settings, headings along the field here): UAV1 ~136 s, UAV2/3
    # well under 60 s; |r - r_d| < 2 m over 400-500 s.
    assert 120 <= settle["uav1"] <= 165
    assert settle["uav2"] <= 60 and settle["uav3"] <= 60
    assert all(m["range_error_max_m"] < 2.0 for m in metrics["vehicles"].values())
    gaps = metrics["fleet"]["phase_gap_deg"]
    assert gaps["min"] >= 105 and gaps["max"] <= 135


def test_paper_scenario_with_a_wind_towards_plus_x() -> None:
    mapping = paper_mapping()
    mapping["obstacles"] = []
    mapping["wind_m_s"] = [5.0, 0.0]
    _, _, metrics, failures = run(mapping)
    _assert_criteria(metrics, failures, 120.0)


def test_four_vehicles_space_at_90_degrees() -> None:
    mapping = paper_mapping()
    mapping["duration_s"] = 800
    mapping["vehicles"].append({"name": "uav4", "start": {"x_m": -1500, "y_m": -900},
                                "altitude_m": 130})
    _, _, metrics, failures = run(mapping)
    _assert_criteria(metrics, failures, 90.0)


def test_two_vehicles_space_at_180_degrees() -> None:
    mapping = paper_mapping()
    mapping["vehicles"] = mapping["vehicles"][:2]
    _, _, metrics, failures = run(mapping)
    _assert_criteria(metrics, failures, 180.0)


def test_two_vehicles_at_90_degrees_use_the_leader_follower_law() -> None:
    mapping = paper_mapping()
    mapping["obstacles"] = []
    mapping["vehicles"] = mapping["vehicles"][:2]
    mapping["guidance"]["phase_spacing_deg"] = 90
    _, _, metrics, failures = run(mapping)
    assert failures == [], failures
    assert sorted(metrics["fleet"]["phase_gap_desired_deg"]) == [90.0, 270.0]


@pytest.mark.parametrize("bounds", [(15.0, 25.0)])
def test_narrow_airspeed_envelope_degrades_standoff(bounds: tuple[float, float]) -> None:
    """Negative test (guidance.md 5.3): formulation A needs 10-30 m/s with a 10 m/s target;
    with 15-25 m/s the orbit ripples by several metres."""
    mapping = paper_mapping()
    mapping["obstacles"] = []
    mapping["guidance"]["airspeed_min_m_s"], mapping["guidance"]["airspeed_max_m_s"] = bounds
    _, result, metrics, _ = run(mapping)
    worst = max(m["range_error_max_m"] for m in metrics["vehicles"].values())
    assert worst >= 5.0
    assert np.all(result.trajectory.airspeed_m_s <= bounds[1] + 1e-9)


def test_companion_rate_guidance_meets_the_criteria() -> None:
    """The companion's loop: guidance at 20 Hz (commands held in between, dt 0.01 s) with the
    companion-20hz preset (K_psi = 1/s with feed-forward; guidance.md 1.5)."""
    mapping = paper_mapping()
    mapping.update(dt_s=0.01, guidance_period_s=0.05)
    mapping["guidance"]["preset"] = "companion-20hz"
    scn, _, metrics, failures = run(mapping)
    assert scn.guidance.heading_gain_1_s == 1.0
    _assert_criteria(metrics, failures, 120.0)


def test_constant_airspeed_formulation_with_a_slow_target_keeps_phase() -> None:
    """Formulation B (constant airspeed, phase by orbit radius; for command paths without an
    airspeed channel): with the target at 3 m/s the fleet meets the 120 +- 20 criterion."""
    mapping = paper_mapping()
    mapping["obstacles"] = []
    mapping["target"]["velocity_m_s"] = [0, 3]
    mapping["guidance"]["formulation"] = "B"
    _, result, metrics, failures = run(mapping)
    _assert_criteria(metrics, failures, 120.0)
    assert np.ptp(result.trajectory.airspeed_m_s) < 1e-9  # constant airspeed throughout


def test_constant_airspeed_formulation_with_the_papers_target_speed() -> None:
    """Formulation B with the paper's 10 m/s target: the standoff holds (radius authority
    limited to 10 m) but phase cannot be kept within +- 20 degrees: the relative speed swings
    10-30 m/s around the orbit (guidance.md 1.4 B). Documents why formulation A is the
    default."""
    mapping = paper_mapping()
    mapping["obstacles"] = []
    mapping["guidance"].update(formulation="B", radius_phase_max_m=10)
    _, _, metrics, _ = run(mapping)
    for name, m in metrics["vehicles"].items():
        assert m["settle_time_s"] is not None and m["settle_time_s"] <= 300, name
        assert m["range_error_max_m"] < 15.0, name
    gaps = metrics["fleet"]["phase_gap_deg"]
    assert gaps["min"] < 100 or gaps["max"] > 140  # the spread B reaches (56-244 deg)
