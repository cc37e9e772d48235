"""Target groups: several targets in one config or scenario, phase keeping within each
group (companion.config.groups, companion.fleet.fleet_guidance.GroupedGuidance, the
simulator's scenario groups and their metrics), and the 200-vehicle swarm scenario."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from companion.analysis.companion_log import load_companion_log
from companion.analysis.metrics import compute_metrics
from companion.config import ConfigError, validate
from companion.config.companion import CompanionConfig
from companion.config.geo import GeoOrigin
from companion.fleet.fleet_guidance import FleetGuidance, GroupedGuidance, GuidanceGroup
from companion.fleet.service import FleetService
from companion.guidance import ObstacleSet
from companion.guidance.params import PHASE_PI
from companion.targets import TargetEstimate, TargetState
from companion.telemetry import PositionSample, TelemetryState
from sim.fleet.errors import LaunchError
from sim.fleet.plans import PortScheme, check_plans, plan_stubs
from sim.fleet.runs import fleet_with_companion, ground_truth_metrics, read_ticks
from sim.suite.measure import tight_measures
from sim.world.scenario import scenario_from_mapping
from sim.world.simulator import initial_headings, simulate

ROOT = Path(__file__).resolve().parents[1]
SWARM = ROOT / "configs" / "swarm-200.yaml"


def _companion(**changes: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "vehicles": [{"name": n, "link": f"udpin://127.0.0.1:{15000 + i}", "sysid": i + 1}
                     for i, n in enumerate(["a1", "b1", "a2", "b2", "b3"])],
        "groups": [
            {"name": "ga", "target": {"start_m": [0, 0]}, "vehicles": ["a1", "a2"]},
            {"name": "gb", "target": {"start_m": [3000, 0], "velocity_m_s": [4, 0]},
             "vehicles": ["b1", "b2", "b3"], "standoff_radius_m": 200, "orbit_sense": "cw",
             "guidance": {"phase_gain_1_s": 0.2}}]}
    data.update(changes)
    return data


def _problem(data: dict[str, Any]) -> str:
    with pytest.raises(ConfigError) as err:
        validate(CompanionConfig, data, "fleet.yaml")
    text = str(err.value)
    assert "\n" not in text
    assert text.startswith("fleet.yaml: ")
    return text


def test_a_grouped_config_resolves_each_groups_guidance_and_vehicles() -> None:
    cfg = validate(CompanionConfig, _companion(guidance={"standoff_radius_m": 350}), "x")
    plans = cfg.group_plans()
    assert [(p.name, p.indices) for p in plans] == [("ga", (0, 2)), ("gb", (1, 3, 4))]
    ga, gb = (p.guidance.to_params() for p in plans)
    assert (ga.standoff_radius_m, ga.orbit_sense) == (350.0, 1)  # the file's guidance
    assert (gb.standoff_radius_m, gb.orbit_sense, gb.phase_gain_1_s) == (200.0, -1, 0.2)
    service = FleetService(cfg, dry_run=True)
    assert [g.name for g in service.guidance.groups] == ["ga", "gb"]
    assert service.guidance.groups[1].guidance.params.standoff_radius_m == 200.0
    assert service.vehicle_params[1].orbit_sense == -1  # b1: preflight checks its group's
    assert service._group_names == ["ga", "gb", "ga", "gb", "gb"]
    states = service._target_estimates(10.0)
    assert [(s.state.x_m, s.state.y_m) for s in states] == [(0.0, 0.0), (3040.0, 0.0)]


def test_a_config_without_groups_is_one_group_of_every_vehicle() -> None:
    data = _companion(target={"start_m": [0, 0]})
    del data["groups"]
    cfg = validate(CompanionConfig, data, "x")
    (plan,) = cfg.group_plans()
    assert plan.indices == (0, 1, 2, 3, 4) and plan.target is cfg.target
    service = FleetService(cfg, dry_run=True)
    assert len(service.guidance.groups) == 1 and service._group_names == [None] * 5


@pytest.mark.parametrize(("edit", "expected"), [
    (lambda d: d["groups"][1]["vehicles"].append("a2"),
     "groups[1].vehicles: a2 is already in group ga (groups[0])"),
    (lambda d: d["groups"][0]["vehicles"].append("zz"),
     "groups[0].vehicles: unknown vehicle zz"),
    (lambda d: d["groups"][1]["vehicles"].remove("b3"),
     "groups: every vehicle must be in a group; in none: b3"),
    (lambda d: d["groups"][0].update(vehicles=[]),
     "groups[0].vehicles: List should have at least 1 item"),
    (lambda d: d["groups"][0].pop("target"), "groups[0].target: required"),
    (lambda d: d["groups"][1].update(name="ga"), "groups: names must be unique, repeated: ga"),
    (lambda d: d.update(target={"start_m": [0, 0]}), "target: with groups, each group"),
    (lambda d: d.update(bus={"url": "mqtt://127.0.0.1:1883", "fleet": "f"}),
     "groups: not supported in distributed mode"),
    (lambda d: d["groups"][0].update(standof_radius_m=3),
     "groups[0].standof_radius_m: unknown key"),
    (lambda d: d["groups"][1]["guidance"].update(phase_gain_1_s=-1),
     "groups[1].guidance.phase_gain_1_s:"),
])
def test_group_mistakes_are_one_line_naming_the_key(edit: Any, expected: str) -> None:
    data = _companion()
    edit(data)
    assert expected in _problem(data)


# -- the guidance tick per group -------------------------------------------------------------

def _vehicle(sysid: int, x: float, y: float, t: float) -> TelemetryState:
    tel = TelemetryState(sysid, GeoOrigin())
    tel.position = PositionSample(x, y, 100.0, 0.0, 20.0, 0.0, t, t)
    tel.heading_rad = math.pi / 2
    tel.heading_arrival_s = t
    return tel


def test_grouped_tick_is_each_groups_own_tick_in_the_fleet_order() -> None:
    """Vehicles 0, 2 about target A; 1, 3, 4 about target B: the merged result is what each
    group's own FleetGuidance computes, and phase spacing is within a group (2 -> 180 deg,
    3 -> 120 deg)."""
    def fleet(n: int) -> FleetGuidance:
        return FleetGuidance(PHASE_PI, ObstacleSet.empty(), [100.0] * n, 0.5, 2.0)

    grouped = GroupedGuidance([GuidanceGroup("a", (0, 2), fleet(2)),
                               GuidanceGroup("b", (1, 3, 4), fleet(3))])
    a_t = TargetEstimate(TargetState(0.0, 0.0, 0.0, 0.0), 10.0)
    b_t = TargetEstimate(TargetState(5000.0, 0.0, 3.0, 0.0), 10.0)
    tel = [_vehicle(1, 300, 0, 9.99), _vehicle(2, 5300, 0, 9.99), _vehicle(3, -250, 100, 9.99),
           _vehicle(4, 5000, 300, 9.99), _vehicle(5, 4700, 0, 9.99)]
    res = grouped.tick(10.0, 10.0, 1.0, tel, [a_t, b_t], [True] * 5)
    alone_a = fleet(2).tick(10.0, 10.0, 1.0, [tel[0], tel[2]], a_t, [True] * 2)
    alone_b = fleet(3).tick(10.0, 10.0, 1.0, [tel[1], tel[3], tel[4]], b_t, [True] * 3)
    for mine, alone, idx in ((res, alone_a, (0, 2)), (res, alone_b, (1, 3, 4))):
        for k, i in enumerate(idx):
            assert mine.setpoints[i] == alone.setpoints[k]
            assert mine.commands.phase_error_rad[i] == alone.commands.phase_error_rad[k]
            assert mine.commands.range_m[i] == alone.commands.range_m[k]
            assert mine.target_of(i) == alone.target
    # Vehicle 1 is 300 m from B (its group's target), not 5 km from A.
    assert res.commands.range_m[1] == pytest.approx(300.0, abs=1.0)
    assert res.target_of(1).x_m == pytest.approx(5000.0)
    with pytest.raises(ValueError, match="2 groups"):
        grouped.tick(10.0, 10.0, 1.0, tel, [a_t], [True] * 5)


# -- the simulator's groups ------------------------------------------------------------------

def _scenario(**changes: Any) -> dict[str, Any]:
    vehicles = []
    for g, (cx, bunched) in enumerate(((0.0, False), (3000.0, True))):
        for k in range(3):
            phase = math.radians(20 * k if bunched else 120 * k)
            vehicles.append({"name": f"g{g}v{k}", "start": {
                "x_m": cx + 300 * math.cos(phase), "y_m": 300 * math.sin(phase)}})
    data: dict[str, Any] = {
        "duration_s": 40, "dt_s": 0.05, "vehicles": vehicles,
        "groups": [{"name": "spaced", "target": {"start_m": [0, 0]},
                    "vehicles": ["g0v0", "g0v1", "g0v2"]},
                   {"name": "bunched", "target": {"start_m": [3000, 0]},
                    "vehicles": ["g1v0", "g1v1", "g1v2"], "standoff_radius_m": 300}]}
    data.update(changes)
    return data


def test_scenario_groups_fly_about_their_own_targets_and_are_judged_per_group() -> None:
    scn = scenario_from_mapping(_scenario())
    assert [g.name for g in scn.groups] == ["spaced", "bunched"]
    res = simulate(scn)
    traj = res.trajectory
    far = traj.for_vehicle("g1v0")
    assert np.allclose(far.target_x_m, 3000.0)  # each vehicle's target column is its group's
    resolved = scn.resolved(res.start_headings_rad)
    assert [g["vehicles"] for g in resolved["groups"]][1] == ["g1v0", "g1v1", "g1v2"]
    assert resolved["groups"][0]["phase_spacing_resolved_deg"] == pytest.approx(120.0)
    m = compute_metrics(traj, resolved, window_s=20.0)
    groups = m["fleet"]["groups"]
    assert groups["spaced"]["phase_gap_error_deg_max"] < 2.0
    # The bunched group (20-degree gaps at the start) has not spread out in 40 s: it alone
    # fails the phase criterion, named.
    assert groups["bunched"]["phase_gap_error_deg_max"] > 20.0
    assert m["criteria"]["phase"]["pass"] is False
    assert any(f.startswith("group bunched: phase gaps") for f in m["failures"])
    assert not any(f.startswith("group spaced") for f in m["failures"])
    # Standoff about each vehicle's own group's target: the spaced group holds its circle.
    assert max(m["vehicles"][f"g0v{k}"]["range_error_max_m"] for k in range(3)) < 5.0
    # The suite's tight measures take the gaps within each group too: the bunched group
    # never comes within 5 degrees in 40 s.
    assert tight_measures(scn, traj, resolved)["phase_ok"] is False
    alone = _scenario()
    alone["vehicles"] = alone["vehicles"][:3]
    alone["groups"] = alone["groups"][:1]
    scn1 = scenario_from_mapping(alone)
    res1 = simulate(scn1)
    assert tight_measures(scn1, res1.trajectory,
                          scn1.resolved(res1.start_headings_rad))["phase_ok"] is True


def test_one_group_flies_as_the_scenario_without_groups() -> None:
    grouped = _scenario()
    grouped["vehicles"] = grouped["vehicles"][:3]
    grouped["groups"] = grouped["groups"][:1]
    plain = {k: v for k, v in grouped.items() if k != "groups"}
    plain["target"] = {"start_m": [0, 0]}
    a = simulate(scenario_from_mapping(grouped)).trajectory
    b = simulate(scenario_from_mapping(plain)).trajectory
    assert np.array_equal(a.x_m, b.x_m) and np.array_equal(a.y_m, b.y_m)


@pytest.mark.parametrize(("edit", "expected"), [
    (lambda d: d.update(target={"start_m": [0, 0]}), "target: with groups"),
    (lambda d: d.pop("groups"), "target: required (or groups"),
    (lambda d: d["groups"][0]["vehicles"].append("g1v0"),
     "groups[1].vehicles: g1v0 is already in group spaced (groups[0])"),
    (lambda d: d["groups"][1].pop("target"), "groups[1].target: required"),
])
def test_scenario_group_mistakes_name_the_key(edit: Any, expected: str) -> None:
    data = _scenario()
    edit(data)
    with pytest.raises(ConfigError) as err:
        scenario_from_mapping(data, "s.yaml")
    assert expected in str(err.value) and "\n" not in str(err.value)


def test_swarm_200_holds_every_group_on_its_circle_and_spaced() -> None:
    """configs/swarm-200.yaml: 20 groups of 10, every vehicle starting on its circle at its
    spaced phase. Over the last 100 s of the 120 s run every vehicle stays within 5 m of its
    group's 300 m circle (the metrics' tolerance is 15 m) and every group's neighbour gaps
    within 2 degrees of 36 (tolerance 20); no two vehicles come closer than 100 m."""
    data = yaml.safe_load(SWARM.read_text(encoding="utf-8"))
    scn = scenario_from_mapping(data, str(SWARM))
    assert len(scn.vehicles) == 200 and len(scn.groups) == 20
    assert {len(g.indices) for g in scn.groups} == {10}
    centres = np.array([g.target.state_at(0.0).x_m + 1j * g.target.state_at(0.0).y_m
                        for g in scn.groups])
    gaps = np.abs(centres[:, None] - centres[None, :])
    assert gaps[~np.eye(20, dtype=bool)].min() >= 1500.0
    res = simulate(scn, record_period_s=0.5)
    m = compute_metrics(res.trajectory, scn.resolved(res.start_headings_rad))
    assert m["verdict"] == "PASS", m["failures"][:5]
    assert m["criteria"]["range"]["value"] < 5.0
    per_group = m["fleet"]["groups"]
    assert len(per_group) == 20
    assert max(g["phase_gap_error_deg_max"] for g in per_group.values()) < 2.0
    for g in per_group.values():
        assert g["phase_gap_desired_deg"] == pytest.approx([36.0] * 10)
    assert m["fleet"]["min_vehicle_separation_m"] > 100.0


def test_field_start_headings_are_along_each_groups_own_field() -> None:
    """A vehicle starting on its group's circle (far from the first group's target) heads
    along its own circle (ccw: phase + 90 degrees), not towards the first group's target."""
    scn = scenario_from_mapping(_scenario())
    psi = initial_headings(scn, ObstacleSet.compile(scn.obstacles))
    for i in (3, 4, 5):  # the second group's vehicles, at phases 0, 20, 40 degrees
        phase = math.atan2(scn.vehicles[i].start_y_m, scn.vehicles[i].start_x_m - 3000.0)
        assert abs(math.remainder(psi[i] - (phase + math.pi / 2), 2 * math.pi)) < 0.3


@pytest.mark.process
def test_the_companion_guides_two_groups_of_stubs_about_their_own_targets(
        tmp_path: Path) -> None:
    """`sim fleet --companion` on a 2 x 3 grouped scenario (lockstep, 80 s): the companion
    config it writes has the groups; the companion's records name each vehicle's group and
    its group's target; every stub holds its own group's circle (the second group's is 250 m,
    clockwise) and each group its 120-degree gaps."""
    data = _scenario(duration_s=80, dt_s=0.02)
    for v in data["vehicles"]:
        v["start"]["heading"] = "field"
    data["groups"][1]["vehicles"] = ["g1v0", "g1v1", "g1v2"]
    data["groups"][1]["standoff_radius_m"] = 250
    data["groups"][1]["orbit_sense"] = "cw"
    for k, v in enumerate(data["vehicles"][3:]):  # the second group spaced on its 250 m circle
        phase = math.radians(120 * k)
        v["start"].update(x_m=3000 + 250 * math.cos(phase), y_m=250 * math.sin(phase))
    run = asyncio.run(fleet_with_companion(data, tmp_path, lockstep=True, time_scale=10.0,
                                           duration_s=80.0))
    config = yaml.safe_load((tmp_path / "companion.yaml").read_text(encoding="utf-8"))
    assert [g["name"] for g in config["groups"]] == ["spaced", "bunched"] and \
        "target" not in config
    ticks = read_ticks(tmp_path / "companion" / "ticks.jsonl")
    last = {r["vehicle"]: r for r in ticks}
    assert {n: r["group"] for n, r in last.items()} == {
        **{f"g0v{k}": "spaced" for k in range(3)}, **{f"g1v{k}": "bunched" for k in range(3)}}
    assert last["g1v0"]["target"]["x_m"] == pytest.approx(3000.0)
    assert last["g0v0"]["target"]["x_m"] == pytest.approx(0.0)
    metrics, _ = ground_truth_metrics(run, 80.0)
    for name, m in metrics["vehicles"].items():
        assert m["range_error_max_m"] < 15.0, (name, m)
    for name, g in metrics["fleet"]["groups"].items():
        assert g["phase_gap_error_deg_max"] < 20.0, (name, g)
    # The companion's own view (`companion plot`): each group judged about its own target.
    traj, resolved = load_companion_log(tmp_path / "companion")
    assert [g["standoff_radius_m"] for g in resolved["groups"]] == [300.0, 250.0]
    own = compute_metrics(traj, resolved, window_s=40.0)
    assert set(own["fleet"]["groups"]) == {"spaced", "bunched"}
    for name, m in own["vehicles"].items():
        assert m["range_error_max_m"] < 15.0, (name, m)


def test_a_launch_whose_api_port_is_the_gcs_port_is_refused(tmp_path: Path) -> None:
    """PX4's port scheme puts the 11th vehicle's API remote port (14540 + 10) on the GCS port
    14550: that link would take every stub's ground-station traffic (a 24-vehicle swarm run
    lost g01u2 to it). The plan check refuses it, naming the vehicle and the ways out."""
    data = yaml.safe_load(SWARM.read_text(encoding="utf-8"))
    data["vehicles"] = data["vehicles"][:20]
    data["groups"] = data["groups"][:2]
    scn = scenario_from_mapping(data)
    with pytest.raises(LaunchError, match=r"g01u0 API link: remote port 14550 is also the "
                                          r"stubs' GCS remote port: use --no-gcs"):
        check_plans(plan_stubs(scn, tmp_path), companion_binds=True)
    check_plans(plan_stubs(scn, tmp_path, PortScheme(api_bind_base=30000, api_remote_base=31000,
                                                     gcs=False)), companion_binds=True)


def test_a_groups_guidance_must_go_with_the_files() -> None:
    """Each section alone is valid; the group's airspeed floor above the file's ceiling is
    not, and is refused when the file is checked (not when the companion starts)."""
    data = _companion(guidance={"airspeed_max_m_s": 22})
    data["groups"][1]["guidance"] = {"airspeed_min_m_s": 25}
    assert "groups[1]: its guidance over the file's guidance section:" in _problem(data)
