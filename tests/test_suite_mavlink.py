"""``sim suite --mavlink ADAPTER [--distributed]``: suite scenarios flown over MAVLink in lockstep
(stubs + companion on the row's preset), judged from the stubs' ground truth with the kinematic
rows' criteria.

Default tier: one short scenario (three vehicles on the orbit of a stationary target, 160 s) on
px4-fw-course: the table with its adapter and wall columns, suite.json, the run's files, the
companion's explicit preset. Slow tier: the acceptance set of issue 17 (docs/guidance.md section
12.4, "Over MAVLink"): 01_paper, 02_wind_north and 06_five_vehicles meet the tight criteria
(+-5 deg within 300 s of the last disturbance, 2 m) on px4-multicopter, px4-fw-course and
ardupilot-plane and in distributed mode (the target script in every companion); px4-fw-offboard
(formulation B, the rate-matched orbit of docs/guidance.md 8.4) keeps its gaps within 10 deg over
the last 100 s (3.2-4.7 deg measured) with a range error of about 125 m.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from sim.suite.cli import MAVLINK_COLUMNS
from tests.scenarios import ROOT

ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}
SUITE = ROOT / "configs" / "suite"
ACCEPTANCE = "01_paper,02_wind_north,06_five_vehicles"


def _on_orbit(duration_s: float) -> dict[str, Any]:
    """Three vehicles evenly spaced on the 300 m orbit of a stationary target."""
    vehicles = [{"name": f"uav{k + 1}",
                 "start": {"x_m": round(300 * math.cos(math.radians(120 * k)), 3),
                           "y_m": round(300 * math.sin(math.radians(120 * k)), 3),
                           "heading": "field"},
                 "altitude_m": 100 + 10 * k} for k in range(3)]
    return {"name": "orbit", "duration_s": duration_s, "dt_s": 0.025,
            "guidance_period_s": 0.05, "origin": ORIGIN, "wind_m_s": [0, 0],
            "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]}, "vehicles": vehicles,
            "guidance": {"phase_spacing_deg": "auto"}, "output": {"sample_period_s": 0.5}}


def _suite(*args: str, timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sim.cli", "suite", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout_s, check=False)


def _rows(stdout: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in stdout.splitlines()[2:]
            if line.startswith("| ")]


@pytest.mark.process
def test_a_short_scenario_over_mavlink(tmp_path: Path) -> None:
    folder = tmp_path / "suite"
    folder.mkdir()
    (folder / "a_orbit.yaml").write_text(yaml.safe_dump(_on_orbit(160)))
    out = tmp_path / "out"
    proc = _suite(str(folder), "--out", str(out), "--mavlink", "px4-fw-course",
                  timeout_s=180)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == "| " + " | ".join(MAVLINK_COLUMNS) + " |"
    assert MAVLINK_COLUMNS[2] == "adapter" and MAVLINK_COLUMNS[-1] == "wall s"
    rows = _rows(proc.stdout)
    assert [r[:3] for r in rows] == [["a_orbit", "phase-pi", "px4-fw-course"]]
    assert len(rows[0]) == len(MAVLINK_COLUMNS)
    assert rows[0][-3] == "PASS"  # paper: 160 s on the orbit
    assert "over MAVLink (px4-fw-course, lockstep)" in proc.stderr
    suite = json.loads((out / "suite.json").read_text())
    assert suite["mavlink"] == ["px4-fw-course"] and suite["lockstep"] is True
    assert suite["presets"] == ["phase-pi"]  # the MAVLink default
    row = suite["rows"][0]
    assert (row["adapter"], row["distributed"]) == ("px4-fw-course", False)
    assert row["wall_s"] > 0 and row["vehicles"] == 3
    # judged from the stubs' ground truth, as the kinematic rows are
    assert row["range_from_s"] == 150.0 and row["range_err_m"] is not None
    assert row["range_err_m"] < 5.0 and row["phase5_s"] is not None
    run = out / "a_orbit" / "phase-pi-px4-fw-course"
    assert row["out_dir"] == str(run)
    for name in ("trajectory.csv", "metrics.json", "scenario.resolved.json", "companion.yaml",
                 "stub-1/truth.csv", "companion/ticks.jsonl"):
        assert (run / name).exists(), name
    companion = yaml.safe_load((run / "companion.yaml").read_text())
    assert companion["guidance"]["preset"] == "phase-pi"  # explicit, not the launcher's
    assert {v["adapter"] for v in companion["vehicles"]} == {"px4-fw-course"}
    resolved = json.loads((run / "scenario.resolved.json").read_text())
    assert resolved["launch"]["adapter"] == "px4-fw-course"
    assert (run / "trajectory.csv").read_text().count("\n") - 1 == 3 * (160 / 0.5 + 1)


def _acceptance(out: Path, *args: str) -> dict[str, Any]:
    proc = _suite(str(SUITE), "--out", str(out), "--only", ACCEPTANCE, "--jobs", "2", *args,
                  timeout_s=3600)
    assert proc.returncode in (0, 1), proc.stderr
    suite: dict[str, Any] = json.loads((out / "suite.json").read_text())
    errors = [r for r in suite["rows"] if r.get("error")]
    assert not errors, errors
    return suite


def _failing(suite: dict[str, Any]) -> list[str]:
    return [f"{r['scenario']} {r['adapter']}: {r['tight_failing']} (phase5 {r['phase5_s']}, "
            f"dist {r['dist_s']}, range {r['range_err_m']})"
            for r in suite["rows"] if r["tight"] != "PASS"]


@pytest.mark.slow
@pytest.mark.process
def test_acceptance_over_mavlink(tmp_path: Path) -> None:
    suite = _acceptance(tmp_path / "central", "--mavlink", "px4-multicopter", "--mavlink",
                        "px4-fw-course", "--mavlink", "ardupilot-plane", "--require", "tight")
    assert len(suite["rows"]) == 9
    assert not _failing(suite), _failing(suite)


@pytest.mark.slow
@pytest.mark.process
def test_acceptance_distributed(tmp_path: Path) -> None:
    """Each companion flies the target script: the tracked target's noise (5 m at 5 Hz, 2 m
    of position error) alone exceeds the 2 m criterion (docs/guidance.md 12.4)."""
    suite = _acceptance(tmp_path / "distributed", "--distributed", "--scripted-target",
                        "--require", "tight")
    assert len(suite["rows"]) == 3
    assert all(r["distributed"] for r in suite["rows"])
    assert not _failing(suite), _failing(suite)


@pytest.mark.slow
@pytest.mark.process
def test_px4_fw_offboard_keeps_its_gaps_within_10_deg(tmp_path: Path) -> None:
    """No airspeed channel: formulation B for the fleet (docs/guidance.md 8.3), about the
    rate-matched orbit (8.4); the issue asks at least +-10 deg over the last 100 s."""
    suite = _acceptance(tmp_path / "offboard", "--mavlink", "px4-fw-offboard")
    assert len(suite["rows"]) == 3
    worst = {r["scenario"]: r["gap_error_last_deg"] for r in suite["rows"]}
    assert all(v is not None and v <= 10.0 for v in worst.values()), worst
    ranges = {r["scenario"]: r["range_err_m"] for r in suite["rows"]}
    assert all(v is not None and v < 140.0 for v in ranges.values()), ranges  # 127-129 m
