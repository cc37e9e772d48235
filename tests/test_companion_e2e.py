"""The companion end to end over real UDP: stubs as autopilots, one companion guiding the
fleet, criteria measured from the stubs' ground truth (issue 4's acceptance)."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.mavlink.enums import MavCmd, MavResult
from companion.mavlink.px4_modes import Px4AutoSubMode, Px4MainMode
from sim.fleet.run import FleetRun
from sim.fleet.runs import fleet_with_companion, ground_truth_metrics, read_jsonl, read_ticks
from tests.helpers.mav_client import MavClient
from tests.scenarios import ROOT, paper_mapping

pytestmark = pytest.mark.process

# The replay of the lockstep paper run (time scale 10): largest differences 8.6e-5 m/s and
# 2.8e-5 rad/s (the logs' rounding; one clock, read once), every sent setpoint compared. The
# bounds are ~3x those (docs/benchmarks.md; real-time runs reached 0.0017-0.056 m/s, the
# difference being preemption between two clock reads).
REPLAY_VELOCITY_DIFF_MAX_M_S = 2.5e-4
REPLAY_YAW_RATE_DIFF_MAX_RAD_S = 8e-5
UNSENT_TICKS_MAX_FRACTION = 0.0005
"""Lockstep paper run: the ticks that sent no setpoint (6 of 36,993, the first two ticks of
each vehicle, before its first setpoint went out), about 3x."""


# ``paper_run``: the session's lockstep paper run (tests/conftest.py).


def test_paper_scenario_over_udp_meets_the_criteria(paper_run: FleetRun) -> None:
    _assert_paper_criteria(paper_run)
    ticks = read_ticks(paper_run.out_dir / "companion" / "ticks.jsonl")
    unsent = [r for r in ticks if r["setpoint"] is None]
    assert len(unsent) <= UNSENT_TICKS_MAX_FRACTION * len(ticks), unsent[:10]


@pytest.mark.slow
@pytest.mark.realtime
def test_paper_scenario_in_real_time_meets_the_criteria(tmp_path: Path) -> None:
    """The real-time loop over UDP at time scale 10, with the timeouts widened for wall-clock
    jitter: the same criteria. (slow: the default tier keeps the real-time paper run that
    cannot be lockstep, the MAVSDK link's, and the watchdog runs at time scale 1.)"""
    run = asyncio.run(fleet_with_companion(paper_mapping(), tmp_path, time_scale=10.0,
                                           duration_s=600.0, lockstep=False))
    assert run.authority is None
    _assert_paper_criteria(run)


def _assert_paper_criteria(paper_run: FleetRun) -> None:
    metrics, failures = ground_truth_metrics(paper_run, 600.0)
    assert failures == [], (failures, json.dumps(metrics["fleet"]))
    gaps = metrics["fleet"]["phase_gap_deg"]
    assert 100 <= gaps["min"] <= gaps["max"] <= 140
    assert all(m["min_clearance_m"] > 0 for m in metrics["vehicles"].values())
    ticks = read_ticks(paper_run.out_dir / "companion" / "ticks.jsonl")
    sent = [r for r in ticks if r["setpoint"] is not None]
    assert len(sent) > 0.9 * len(ticks)  # (real time: a stalled machine pauses the stream)
    # The launcher ended the companion with SIGTERM: end-of-mission Hold, logs flushed, exit 0.
    assert paper_run.process("companion").proc.returncode == 0  # type: ignore[union-attr]
    ends = [e for e in _events(paper_run) if e["event"] == "end of mission"]
    assert {e["vehicle"] for e in ends} == {"uav1", "uav2", "uav3"}
    assert all(e["action"] == "hold" and e["result"] == "ACCEPTED" for e in ends)
    for p in paper_run.plans:
        last = json.loads((p.log_dir / "summary.json").read_text())["mode_transitions"][-1]
        assert (last["from_mode"], last["to_mode"]) == ("OFFBOARD", "LOITER")


def test_replay_reproduces_the_setpoints_that_were_sent(paper_run: FleetRun,
                                                        tmp_path: Path) -> None:
    log_dir = paper_run.out_dir / "companion"
    recording = sorted(p.name for p in log_dir.iterdir())
    # (the config the run had: no what-if; the replay writes to its own --out)
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli", "run", "--config",
         str(paper_run.out_dir / "companion.yaml"), "--replay", str(log_dir),
         "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=300,
        check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    # every tick's setpoint of every vehicle, but the first ticks before one was sent
    assert report["compared"] >= (1 - UNSENT_TICKS_MAX_FRACTION) * report["ticks"] * 3, report
    # ~3x the largest differences measured on this run (docs/benchmarks.md, "Replay")
    assert report["max_velocity_diff_m_s"] < REPLAY_VELOCITY_DIFF_MAX_M_S, report
    assert report["max_yaw_rate_diff_rad_s"] < REPLAY_YAW_RATE_DIFF_MAX_RAD_S, report
    assert (tmp_path / "replay.jsonl").stat().st_size > 0
    assert json.loads((tmp_path / "replay.json").read_text())["what_if"] == {}
    assert sorted(p.name for p in log_dir.iterdir()) == recording  # nothing written into it


def test_companion_plot_draws_from_its_own_log(paper_run: FleetRun, tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli", "plot", str(paper_run.out_dir / "companion"),
         "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=120,
        check=False)
    assert proc.returncode == 0, proc.stderr
    for name in ("metrics.json", "fig_trajectories.png", "fig_range.png", "fig_phase.png"):
        assert (tmp_path / name).stat().st_size > 0
    belief = json.loads((tmp_path / "metrics.json").read_text())
    assert all(m["settle_time_s"] is not None for m in belief["vehicles"].values())


def test_dry_run_commands_nothing_and_logs_a_setpoint_every_tick(tmp_path: Path) -> None:
    mapping = paper_mapping()
    run = asyncio.run(fleet_with_companion(mapping, tmp_path, lockstep=True, time_scale=10.0,
                                           duration_s=30.0, dry_run=True))
    for p in run.plans:
        summary = json.loads((p.log_dir / "summary.json").read_text())
        received = summary["received_by_type"]
        assert not any(k.startswith("SET_POSITION_TARGET") for k in received), received
        assert "COMMAND_LONG" not in received and "COMMAND_INT" not in received, received
        assert not summary["commands_by_id"]
        assert "SET_MODE" not in received
        assert received.get("HEARTBEAT", 0) > 0  # the companion was there, read-only
    ticks = read_ticks(tmp_path / "companion" / "ticks.jsonl")
    by_vehicle: dict[str, list[dict[str, Any]]] = {}
    for r in ticks:
        by_vehicle.setdefault(r["vehicle"], []).append(r)
    assert set(by_vehicle) == {"uav1", "uav2", "uav3"}
    for recs in by_vehicle.values():
        # lockstep: every tick of the 20 Hz loop over the 30 s, none skipped
        assert len([r for r in recs if 0.0 <= r["t_s"] < 30.0]) == 30 * 20
        live = [r for r in recs if r["state"] is not None]
        assert live and all(r["setpoint"] and r["setpoint"]["dry_run"] for r in live)


def _events(run: FleetRun) -> list[dict[str, Any]]:
    return read_jsonl(run.out_dir / "companion" / "events.jsonl")


def _transitions(run: FleetRun, vehicle: str) -> list[dict[str, Any]]:
    plan = next(p for p in run.plans if p.vehicle == vehicle)
    summary = json.loads((plan.log_dir / "summary.json").read_text())
    return summary["mode_transitions"]


@pytest.mark.realtime
@pytest.mark.parametrize("resume", ["after-own-loss", "never"])
def test_telemetry_watchdog_stops_setpoints_and_the_resume_policy(tmp_path: Path,
                                                                  resume: str) -> None:
    """On the wall clock at time scale 1 (the real-time set: the watchdogs on wall time), with
    the default timeouts (0.5 s telemetry, COM_OF_LOSS_T 1 s): accelerated real-time runs
    widen them for wall-clock jitter, which would blur what is measured."""
    mapping = paper_mapping()
    mapping["vehicles"] = mapping["vehicles"][:2]

    def edit(cfg: dict[str, Any]) -> None:
        cfg["offboard"]["resume"] = resume
        assert cfg["watchdogs"]["telemetry_timeout_s"] == 0.5

    run = asyncio.run(fleet_with_companion(
        mapping, tmp_path, time_scale=1.0, duration_s=36.0, lead_s=4.0, edit_companion=edit,
        stub_extra_by_vehicle={"uav2": ["--telemetry-outage", "30,2"]}, lockstep=False))
    ticks = [r for r in read_ticks(tmp_path / "companion" / "ticks.jsonl")
             if r["vehicle"] == "uav2"]
    sent_times = [r["t_s"] for r in ticks if r["setpoint"] is not None]
    before = [t for t in sent_times if t < 32.0]
    assert 30.0 <= max(before) <= 30.0 + 0.5 + 0.05 + 1e-6  # stopped within 0.5 s + a tick
    stale = [r for r in ticks if 30.6 <= r["t_s"] < 32.0]
    assert stale and all(r["watchdog"]["telemetry_stale"] for r in stale)
    holds = [tr for tr in _transitions(run, "uav2")
             if tr["from_mode"] == "OFFBOARD" and 30.0 < tr["t_s"] < 33.0]
    assert holds and holds[0]["to_mode"] == "LOITER"
    assert holds[0]["t_s"] >= max(before) + 0.9  # COM_OF_LOSS_T after the last setpoint
    events = [e["event"] for e in _events(run) if e["vehicle"] == "uav2"]
    assert any("stale data" in e for e in events)
    resumed = [t for t in sent_times if t > 33.0]
    if resume == "after-own-loss":
        assert resumed, "no setpoints after telemetry came back"
        back = [tr for tr in _transitions(run, "uav2") if tr["t_s"] > 32 and
                tr["to_mode"] == "OFFBOARD"]
        assert back
    else:
        assert not resumed
        assert ticks[-1]["lifecycle"] == "held"


def test_offboard_refusals_are_retried_and_a_takeover_is_final(tmp_path: Path) -> None:
    mapping = paper_mapping()
    mapping["vehicles"] = mapping["vehicles"][:2]

    async def take_over(run: FleetRun) -> None:
        plan = next(p for p in run.plans if p.vehicle == "uav1")
        # A ground station on the stub's GCS link switches uav1 to Hold at mission 40 s.
        client = await MavClient.open(remote=("127.0.0.1", plan.gcs_bind or 0),
                                      local_port=plan.gcs_remote or 0)
        try:
            await run.at_mission_s(40.0)
            task = asyncio.create_task(client.command(
                plan.sysid, MavCmd.DO_SET_MODE, 1, Px4MainMode.AUTO, Px4AutoSubMode.LOITER))
            await asyncio.sleep(0)  # (sent while the run is held at 40 s)
            run.release()
            ack = await task
            assert ack.result == MavResult.ACCEPTED
        finally:
            client.close()

    run = asyncio.run(fleet_with_companion(
        mapping, tmp_path, lockstep=True, time_scale=10.0, duration_s=60.0, gcs=True,
        during=take_over,
        stub_extra_by_vehicle={"uav2": ["--refuse-offboard", "2"]}))
    events = _events(run)
    uav2 = [e for e in events if e["vehicle"] == "uav2"]
    requests = [e for e in uav2 if e["event"] == "OFFBOARD requested"]
    assert len(requests) >= 3
    assert [r["result"] for r in requests[:2]] == ["TEMPORARILY_REJECTED"] * 2
    assert any(e["event"] == "offboard confirmed" for e in uav2)
    uav1 = [r for r in read_ticks(tmp_path / "companion" / "ticks.jsonl")
            if r["vehicle"] == "uav1"]
    # Lockstep: the last setpoint at 40.01 s, "taken-over" from the tick at 40.06 s (the Hold
    # at 40.0 s reaches the stub at the next step); 0.2 s is ~3x that.
    after = [r for r in uav1 if r["t_s"] > 40.2]
    assert after and all(r["setpoint"] is None for r in after)
    assert after[-1]["lifecycle"] == "taken-over"
    assert any("takeover" in e["event"] for e in events if e["vehicle"] == "uav1")


# A lost vehicle dropping out and the others re-spacing: the fault matrix's vehicle-lost row
# (tests/test_faults.py), the same lockstep run, flown once.


def test_wind_unknown_to_the_companion_is_estimated_from_telemetry(tmp_path: Path) -> None:
    """A 5 m/s wind towards -x that the companion is not told about: its estimate (from
    ground velocity, VFR_HUD airspeed and heading) is within 1 m/s of the truth after 60 s,
    and the vehicles still settle on the circle."""
    mapping = paper_mapping()
    mapping["obstacles"] = []
    mapping["wind_m_s"] = [-5.0, 0.0]
    mapping["vehicles"] = mapping["vehicles"][1:]

    def edit(cfg: dict[str, Any]) -> None:
        del cfg["wind_m_s"]

    run = asyncio.run(fleet_with_companion(mapping, tmp_path, lockstep=True, time_scale=10.0,
                                           duration_s=150.0, edit_companion=edit))
    ticks = read_ticks(tmp_path / "companion" / "ticks.jsonl")
    late = [r["wind"] for r in ticks if r["t_s"] >= 60.0]
    assert late and all(w["source"] == "estimate" for w in late)
    assert all(math.dist((w["x_m_s"], w["y_m_s"]), (-5.0, 0.0)) < 1.0 for w in late)
    metrics, _ = ground_truth_metrics(run, 150.0)
    for name, m in metrics["vehicles"].items():
        assert m["settle_time_s"] is not None and m["settle_time_s"] < 120, name


def test_geofence_brings_an_outside_vehicle_in_and_logs_it(tmp_path: Path) -> None:
    """A fleet geofence whose east edge (x = 1000 m) leaves uav1's start (x = 1400 m) outside:
    the companion commands uav1 back in (logged "outside", then "clamped" or "inside" once
    back), and no vehicle that was inside ever leaves it."""
    fence = [[-1500.0, -1500.0], [1000.0, -1500.0], [1000.0, 3000.0], [-1500.0, 3000.0]]

    def edit(cfg: dict[str, Any]) -> None:
        cfg["geofence"] = {"polygon_m": fence, "alt_min_m": 50.0, "alt_max_m": 200.0}

    run = asyncio.run(fleet_with_companion(paper_mapping(), tmp_path, lockstep=True,
                                           time_scale=10.0, duration_s=60.0,
                                           edit_companion=edit))
    states = [e["state"] for e in _events(run) if e["event"] == "geofence"
              and e["vehicle"] == "uav1"]
    assert states and states[0] == "outside" and states[-1] in ("inside", "clamped"), states
    traj = run.merged_trajectory(60.0)
    for name in ("uav2", "uav3"):
        v = traj.for_vehicle(name)
        assert float(v.x_m.max()) < 1000.0 and float(v.y_m.max()) < 3000.0, name
    uav1 = traj.for_vehicle("uav1")
    inside_from = np.flatnonzero(uav1.x_m < 1000.0)
    assert inside_from.size and float(uav1.x_m[inside_from[0]:].max()) < 1000.0
