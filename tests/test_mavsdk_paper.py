"""Acceptance of the MAVSDK link (companion.vehicle.mavsdk_session, ``driver: mavsdk``): the
paper scenario with every vehicle on the MAVSDK link against multicopter stubs."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim.fleet.run import FleetRun
from sim.fleet.runs import (
    fleet_with_companion,
    ground_truth_metrics,
    read_jsonl,
    read_ticks,
    run_digest,
)
from tests.scenarios import paper_mapping

pytestmark = pytest.mark.process


# -- acceptance: the paper scenario on the MAVSDK link ---------------------------------------


@dataclass
class PaperRun:
    run: FleetRun
    wall_s: float


@pytest.fixture(scope="module")
def paper_mavsdk(tmp_path_factory: pytest.TempPathFactory) -> Iterator[PaperRun]:
    out = tmp_path_factory.mktemp("paper-mavsdk")
    t0 = time.monotonic()
    run = asyncio.run(_paper_on_mavsdk(out, time_scale=10.0, duration_s=600.0))
    yield PaperRun(run, time.monotonic() - t0)


async def _paper_on_mavsdk(out: Path, *, time_scale: float, duration_s: float) -> FleetRun:
    """The paper scenario with multicopter stubs and every vehicle on ``driver: mavsdk``."""
    def on_mavsdk(cfg: dict[str, Any]) -> None:
        for v in cfg["vehicles"]:
            v["driver"] = "mavsdk"

    return await fleet_with_companion(paper_mapping(), out, time_scale=time_scale,
                                      duration_s=duration_s, adapter="px4-multicopter",
                                      airframe="multicopter", edit_companion=on_mavsdk,
                                      lockstep=False)  # MAVSDK keeps its own clock


def test_paper_scenario_on_the_mavsdk_link_meets_the_criteria(paper_mavsdk: PaperRun) -> None:
    run = paper_mavsdk.run
    metrics, failures = ground_truth_metrics(run, 600.0)
    report = {"wall_s": round(paper_mavsdk.wall_s, 1), "fleet": metrics["fleet"],
              "vehicles": metrics["vehicles"],
              "max_course_rate_rad_s": _max_course_rate(run)}
    (run.out_dir / "report.json").write_text(json.dumps(report, indent=2, default=str))
    assert failures == [], f"{failures} {json.dumps(report, default=str)} {run_digest(run)}"
    gaps = metrics["fleet"]["phase_gap_deg"]
    assert 100 <= gaps["min"] <= gaps["max"] <= 140
    assert all(m["min_clearance_m"] > 0 for m in metrics["vehicles"].values())
    assert all(m["max_turn_rate_rad_s"] <= 0.2 + 1e-9 for m in metrics["vehicles"].values())
    assert run.process("companion").proc.returncode == 0  # type: ignore[union-attr]


def test_paper_run_on_mavsdk_streamed_and_ended_in_hold(paper_mavsdk: PaperRun) -> None:
    run = paper_mavsdk.run
    log_dir = run.out_dir / "companion"
    ticks = read_ticks(log_dir / "ticks.jsonl")
    sent = [r for r in ticks if r["setpoint"] is not None]
    assert len(sent) > 0.9 * len(ticks), run_digest(run)
    assert all(r["setpoint"]["call"] == "set_velocity_ned" for r in sent)
    events = read_jsonl(log_dir / "events.jsonl")
    for name in ("uav1", "uav2", "uav3"):
        mine = [e["event"] for e in events if e["vehicle"] == name]
        assert "offboard confirmed" in mine
        # A fault-free run: no takeover, no stale-data pause, no offboard loss at all.
        upsets = [e for e in events if e["vehicle"] == name and (
            "takeover" in e["event"] or "not resuming" in e["event"]
            or e["event"].startswith("stale data") or "offboard lost" in e["event"])]
        assert upsets == [], f"{name}: {upsets} {run_digest(run)}"
    ends = [e for e in events if e["event"] == "end of mission"]
    assert {e["vehicle"] for e in ends} == {"uav1", "uav2", "uav3"}
    assert all(e["action"] == "hold" and e["result"] == "SUCCESS" for e in ends)
    for p in run.plans:
        summary = json.loads((p.log_dir / "summary.json").read_text())
        assert summary["airframe"] == "multicopter"
        assert summary["offboard_loss_events"] == [], f"{p.vehicle} {run_digest(run)}"
        assert not [k for k in summary["rejected_by_reason"] if "setpoint" in k]
        last = summary["mode_transitions"][-1]
        assert (last["from_mode"], last["to_mode"], last["reason"]) == (
            "OFFBOARD", "LOITER", "command")


def _max_course_rate(run: FleetRun) -> dict[str, float]:
    """Max |d(course)/dt| of each vehicle's ground track (truth, 0.5 s differences, at ground
    speeds above 5 m/s): what a multicopter's turn rate is when its yaw follows an absolute
    setpoint (for the report, not a criterion)."""
    traj = run.merged_trajectory(600.0)
    out = {}
    for name in sorted(set(traj.vehicle)):
        sel = traj.vehicle == name
        t, x, y = traj.t_s[sel], traj.x_m[sel], traj.y_m[sel]
        step = max(1, round(0.5 / float(np.median(np.diff(t)))))
        tm, vx, vy = t[::step], np.diff(x[::step]), np.diff(y[::step])
        dt = np.diff(tm)
        speed = np.hypot(vx, vy) / dt
        course = np.unwrap(np.arctan2(vy, vx))
        rate = np.abs(np.diff(course)) / dt[1:]
        fast = (speed[1:] > 5.0) & (speed[:-1] > 5.0)
        out[str(name)] = round(float(np.max(rate[fast])), 4)
    return out
