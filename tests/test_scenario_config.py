"""Scenario files: validation errors name the file, key and reason; the CLI writes the run's
files and exits non-zero on bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.config import ConfigError
from sim.world.scenario import load_scenario, scenario_from_mapping
from tests.scenarios import PAPER_YAML, ROOT, paper_mapping


def _errors(mapping: dict) -> list[str]:  # type: ignore[type-arg]
    with pytest.raises(ConfigError) as info:
        scenario_from_mapping(mapping, "cfg.yaml")
    return str(info.value).splitlines()


def test_paper_config_loads_with_the_papers_numbers() -> None:
    scn = load_scenario(PAPER_YAML)
    g = scn.guidance
    assert (g.standoff_radius_m, g.field_speed_m_s, g.turn_rate_max_rad_s) == (300, 20, 0.2)
    assert (g.heading_gain_1_s, g.phase_gain_1_s, g.source_strength_m_s) == (20, 0.005, 20.4)
    assert g.phase_spacing_rad is None  # auto: 120 degrees for three
    assert [(v.start_x_m, v.start_y_m) for v in scn.vehicles] == [(1400, 1000), (30, -200),
                                                                   (30, -300)]
    t5 = scn.target.state_at(5.0)
    assert (t5.x_m, t5.y_m, t5.vx_m_s, t5.vy_m_s) == (-400, 50, 0, 10)
    assert scn.duration_s == 500 and scn.dt_s == 0.02 and scn.wind_m_s == (0, 0)
    kinds = sorted(o.kind for o in scn.obstacles)
    assert kinds.count("wall") == 2 and kinds.count("polygon") == 3


@pytest.mark.parametrize(("edit", "expected"), [
    (lambda m: m["vehicles"][1]["start"].update(x_m="far"),
     "cfg.yaml: vehicles[1].start.x_m: Input should be a valid number"),
    (lambda m: m.update(duraton_s=10),
     "cfg.yaml: duraton_s: unknown key (did you mean duration_s?)"),
    (lambda m: m["guidance"].update(airspeed_min_m_s=40),
     "cfg.yaml: guidance: need 0 <= airspeed_min_m_s <= airspeed_max_m_s"),
    (lambda m: m["obstacles"][1].update(points_m=[[0, 0]]),
     "cfg.yaml: obstacles[1]: a wall needs at least 2 points"),
    (lambda m: m["obstacles"].append({"id": "square_a", "kind": "circle", "center_m": [0, 0],
                                      "radius_m": 5}),
     "cfg.yaml: (top level): obstacles: duplicate names ['square_a']"),
    (lambda m: m.update(dt_s=-1), "cfg.yaml: dt_s: Input should be greater than 0"),
    (lambda m: m["guidance"].update(preset="fast"),
     "cfg.yaml: guidance.preset: Input should be 'paper', 'companion-20hz' or 'phase-pi'"),
])
def test_bad_keys_are_named_with_their_reason(edit, expected: str) -> None:  # type: ignore[no-untyped-def]
    mapping = paper_mapping()
    edit(mapping)
    errors = _errors(mapping)
    assert any(line.startswith(expected) for line in errors), errors


def test_every_bad_key_is_reported_at_once() -> None:
    mapping = paper_mapping()
    mapping["dt_s"] = "x"
    mapping["vehicles"][0]["altitude_m"] = "high"
    assert len(_errors(mapping)) == 2


def test_lat_lon_coordinates_are_placed_in_the_fleet_frame() -> None:
    mapping = paper_mapping()
    origin = mapping["origin"]
    mapping["vehicles"][0]["start"] = {"lat_deg": origin["lat_deg"] + 0.001,
                                       "lon_deg": origin["lon_deg"]}
    mapping["obstacles"] = [{"id": "c", "kind": "circle", "radius_m": 20,
                             "center_deg": [origin["lat_deg"], origin["lon_deg"] + 0.001]}]
    scn = scenario_from_mapping(mapping)
    assert scn.vehicles[0].start_y_m == pytest.approx(111.2, abs=0.5)  # 0.001 deg of latitude
    assert abs(scn.vehicles[0].start_x_m) < 0.01
    assert scn.obstacles[0].points_m[0][0] == pytest.approx(75.3, abs=0.5)  # at 47.4 deg N


def test_yaml_syntax_error_names_the_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nvehicles: [\n  {name: a\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(bad)
    assert str(bad) in str(info.value) and "line" in str(info.value)


def _sim(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sim.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, check=False)


@pytest.mark.process
def test_cli_writes_the_run_files(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _sim("scenario", str(PAPER_YAML), "--out", str(out), "--set", "duration_s=60",
                "--set", "obstacles=[]")
    assert proc.returncode == 0, proc.stderr
    for name in ("trajectory.csv", "scenario.resolved.json", "metrics.json",
                 "fig_trajectories.png", "fig_range.png", "fig_phase.png"):
        assert (out / name).stat().st_size > 0, name
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header == ("t_s,vehicle,x_m,y_m,h_m,psi_rad,airspeed_m_s,turn_rate_rad_s,"
                      "target_x_m,target_y_m")
    resolved = json.loads((out / "scenario.resolved.json").read_text())
    assert resolved["standoff_radius_m"] == 300 and resolved["phase_spacing_deg"] == "auto"
    assert [v["name"] for v in resolved["vehicles"]] == ["uav1", "uav2", "uav3"]
    assert "uav1:" in proc.stdout and "criteria:" in proc.stdout
    rows = (out / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * (600 + 1)  # 0.1 s samples over 60 s, three vehicles


@pytest.mark.process
def test_cli_resolved_obstacles_follow_the_contract(tmp_path: Path) -> None:
    out = tmp_path / "run"
    mapping = paper_mapping()
    mapping["duration_s"] = 5
    mapping["obstacles"].append({"id": "disc", "kind": "circle", "center_m": [900, 900],
                                 "radius_m": 30})
    cfg = tmp_path / "s.yaml"
    cfg.write_text(yaml.safe_dump(mapping))
    assert _sim("scenario", str(cfg), "--out", str(out), "--quiet",
                "--no-figures").returncode == 0
    obstacles = json.loads((out / "scenario.resolved.json").read_text())["obstacles"]
    disc = next(o for o in obstacles if o["id"] == "disc")
    assert len(disc["polygon_m"]) >= 32 and disc["radius_m"] == 30
    mover = next(o for o in obstacles if o["id"] == "mover")
    assert mover["velocity_m_s"] == [0, 5] and mover["kind"] == "polygon"


@pytest.mark.process
def test_cli_bad_config_is_one_clear_line_and_exit_2(tmp_path: Path) -> None:
    mapping = paper_mapping()
    mapping["vehicles"][0]["start"]["x_m"] = "east"
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(yaml.safe_dump(mapping))
    proc = _sim("scenario", str(cfg), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"sim scenario: {cfg}: vehicles[0].start.x_m: Input should be a valid number, "
        "unable to parse string as a number"]
    assert not (tmp_path / "o").exists()
    missing = _sim("scenario", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "o"))
    assert missing.returncode == 2 and "cannot read" in missing.stderr
    bad_set = _sim("scenario", str(PAPER_YAML), "--out", str(tmp_path / "o"), "--set", "nokey")
    assert bad_set.returncode == 2 and "KEY=VALUE" in bad_set.stderr
