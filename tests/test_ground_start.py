"""Ground start (issue 12 defect 5): the stubs start on the ground, disarmed; the launcher,
as a ground operator over each stub's GCS link, arms and takes off every vehicle (sim.fleet.ground)
and only then starts the companion, which engages only armed, airborne vehicles and never
arms one itself. The run's epoch puts mission time 0 (the target starts) after the last
vehicle is airborne and engaged.

In lockstep (docs/lockstep.md): the ground operator is a participant of the run (a process of
its own, ``python -m sim.fleet.ground``), so the takeoffs too are on virtual time."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest

from companion.analysis.metrics import compute_metrics, metrics_pass
from sim.fleet.run import FleetRun
from sim.fleet.runs import fleet_with_companion, read_jsonl
from sim.world.scenario import load_scenario_mapping
from tests.scenarios import ROOT, paper_mapping

pytestmark = pytest.mark.process

TIME_SCALE = 10.0
PAPER_RUN_S = 600.0
"""As tests/test_autopilot_paths.py: over MAVLink phase keeping settles by 420-480 s."""


def _events(run: FleetRun) -> list[dict[str, Any]]:
    return read_jsonl(run.out_dir / "companion" / "events.jsonl")


def _truth_rows(log_dir: Path, until_s: float) -> list[str]:
    """A stub's truth.csv rows up to ``until_s`` (after the last step the stubs shut down on
    real time, docs/lockstep.md)."""
    lines = (log_dir / "truth.csv").read_text(encoding="utf-8").splitlines()
    return [lines[0], *(ln for ln in lines[1:] if float(ln.split(",", 1)[0]) <= until_s)]


def _check_ground_start(run: FleetRun) -> None:
    names = {p.vehicle for p in run.plans}
    assert set(run.airborne_t_s) == names and max(run.airborne_t_s.values()) < 0.0
    events = _events(run)
    engaged = {e["vehicle"]: e["t_s"] for e in reversed(events)
               if e["event"] == "offboard confirmed"}
    assert set(engaged) == names and max(engaged.values()) < 0.0, engaged
    for name in names:  # engaged after it was airborne, by the operator's arming
        assert engaged[name] > run.airborne_t_s[name], (name, engaged, run.airborne_t_s)
    assert not [e for e in events if e["event"] == "arm"]  # the companion armed nothing
    for p in run.plans:
        summary = json.loads((p.log_dir / "summary.json").read_text(encoding="utf-8"))
        first = summary["mode_transitions"][0]
        assert first["t_s"] < run.airborne_t_s[p.vehicle], (p.vehicle, first)
        assert p.start[2] == 0.0  # on the ground at its start


def test_ground_start_every_personality_takes_off_and_is_engaged(tmp_path: Path) -> None:
    """configs/mixed-fleet.yaml: PX4 NAV_TAKEOFF (the unicycle and the fixed-wing), ArduCopter
    GUIDED + NAV_TAKEOFF then LOITER, ArduPlane TAKEOFF mode with TKOFF_ALT. Flown twice: the
    takeoffs are on the run's virtual time, so both give the same bytes."""
    mapping = load_scenario_mapping(ROOT / "configs" / "mixed-fleet.yaml")
    runs = [asyncio.run(fleet_with_companion(mapping, tmp_path / name, lockstep=True,
                                             time_scale=TIME_SCALE, duration_s=20.0,
                                             ground_start=True))
            for name in ("a", "b")]
    run = runs[0]
    _check_ground_start(run)
    assert {p.adapter for p in run.plans} == {"px4-multicopter", "px4-fw-course",
                                              "ardupilot-copter", "ardupilot-plane"}
    assert runs[0].airborne_t_s == runs[1].airborne_t_s
    for a, b in zip(runs[0].plans, runs[1].plans, strict=True):
        assert _truth_rows(a.log_dir, 20.0) == _truth_rows(b.log_dir, 20.0)
    ticks = [(r.out_dir / "companion" / "ticks.jsonl").read_bytes() for r in runs]
    assert ticks[0] and ticks[0] == ticks[1]


@pytest.mark.realtime
def test_ground_start_on_the_wall_clock(tmp_path: Path) -> None:
    """The same takeoffs without lockstep (`sim fleet --ground-start`): the launcher is the
    ground operator itself, on real time."""
    mapping = load_scenario_mapping(ROOT / "configs" / "mixed-fleet.yaml")
    run = asyncio.run(fleet_with_companion(mapping, tmp_path, time_scale=TIME_SCALE,
                                           duration_s=20.0, ground_start=True, lockstep=False))
    assert run.authority is None
    _check_ground_start(run)


def test_ground_start_paper_scenario_meets_the_criteria(tmp_path: Path) -> None:
    """The paper scenario from the ground: the usual criteria (standoff, phase, clearance)
    from the stubs' ground truth over the mission (mission time >= 0; the climb-outs before
    it fly the operator's takeoff, not the guidance)."""
    run = asyncio.run(fleet_with_companion(paper_mapping(), tmp_path, lockstep=True,
                                           time_scale=TIME_SCALE, duration_s=PAPER_RUN_S,
                                           ground_start=True))
    _check_ground_start(run)
    traj = run.merged_trajectory(PAPER_RUN_S)
    traj = traj.take(traj.t_s >= 0.0)
    resolved = run.scenario.resolved([p.start[3] for p in run.plans])
    metrics = compute_metrics(traj, resolved)
    # In lockstep the run is the same every time: uav2 passes wall_a's west end with 68 m to
    # spare and phase settles at 468 s (gaps 110-136 deg). The real-time runs this replaced
    # grazed that wall end by under a metre about one run in three (the fleet reaches it at
    # 28-30 m/s, phase keeping catching up) and, on a machine too slow for time scale 10,
    # missed the phase criterion by 0.2 deg: the schedule, not the guidance.
    assert metrics_pass(metrics) == [], metrics
