"""A crashed companion restarted as systemd restarts it (same command line, no --engage, same
config with ``epoch: now``) never commands a vehicle a pilot took over: with its state file
kept, deleted or corrupted (issue 13, defect 1). Real processes in lockstep: two stubs, a ground
station on uav1's GCS link, the companion SIGKILLed and started again by the launcher."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from companion.mavlink.enums import MavCmd, MavResult
from companion.mavlink.px4_modes import Px4AutoSubMode, Px4MainMode
from sim.fleet.run import FleetRun
from sim.fleet.runs import fleet_with_companion, read_jsonl, read_ticks
from tests.helpers.mav_client import MavClient
from tests.scenarios import ROOT, paper_mapping

pytestmark = pytest.mark.process

TAKEOVER_S = 30.0
CRASH_S = 36.0
ENGAGE_S = 42.0
END_S = 55.0
"""The run is held while `companion engage` runs (lockstep), so it takes no mission time."""


def _summary(run: FleetRun, vehicle: str) -> dict[str, Any]:
    plan = next(p for p in run.plans if p.vehicle == vehicle)
    return json.loads((plan.log_dir / "summary.json").read_text(encoding="utf-8"))


def _offboard_entries(run: FleetRun, vehicle: str, after_s: float) -> list[float]:
    return [t["t_s"] for t in _summary(run, vehicle)["mode_transitions"]
            if t["to_mode"] == "OFFBOARD" and t["reason"] == "command" and t["t_s"] >= after_s]


# what a companion asks of any vehicle it connects to (message rates, its version and modes)
ASKING = {str(int(c)) for c in (MavCmd.SET_MESSAGE_INTERVAL, MavCmd.REQUEST_MESSAGE,
                                MavCmd.REQUEST_AUTOPILOT_CAPABILITIES)}


def _commands_after(run: FleetRun, vehicle: str, after_s: float) -> dict[str, list[float]]:
    """Commands other than asking (mode changes, arming, repositions) from ``after_s`` on."""
    times = _summary(run, vehicle)["command_times_s"]
    return {cmd: late for cmd, ts in times.items()
            if cmd not in ASKING and (late := [t for t in ts if t >= after_s])}


@pytest.mark.parametrize("state_file", ["kept", "deleted", "corrupted"])
def test_a_restart_never_retakes_a_vehicle_a_pilot_took(tmp_path: Path, state_file: str) -> None:
    """Old code: with ``epoch: now`` the restart ignored state.json (another mission), so it
    streamed to uav1 again and asked for OFFBOARD: a pilot's vehicle taken back."""
    mapping = paper_mapping()
    mapping["vehicles"] = mapping["vehicles"][:2]
    marks: dict[str, float] = {}
    log_dir = tmp_path / "companion"

    def systemd_like(cfg: dict[str, Any]) -> None:
        cfg["mission"]["epoch"] = "now"  # the example config's and the default
        cfg["mission"].pop("duration_s", None)

    def while_down() -> None:
        state = log_dir / "state.json"
        assert state.exists()
        if state_file == "deleted":
            state.unlink()
        elif state_file == "corrupted":
            state.write_text('{"v": 2, "saved_utc": 1.0, "vehicles": {"uav1": {"sys',
                             encoding="utf-8")

    async def during(run: FleetRun) -> None:
        plan = next(p for p in run.plans if p.vehicle == "uav1")
        client = await MavClient.open(remote=("127.0.0.1", plan.gcs_bind or 0),
                                      local_port=plan.gcs_remote or 0)
        try:
            await run.at_mission_s(TAKEOVER_S)
            task = asyncio.create_task(client.command(  # the pilot's ground station
                plan.sysid, MavCmd.DO_SET_MODE, 1, Px4MainMode.AUTO, Px4AutoSubMode.LOITER))
            await asyncio.sleep(0)  # (sent while the run is held)
            run.release()
            ack = await task
            assert ack.result == MavResult.ACCEPTED
        finally:
            client.close()
        await run.at_mission_s(CRASH_S)
        await run.restart_process("companion", crash=True, down_s=2.0, while_down=while_down)
        if state_file != "kept":  # an operator engages uav2 on the running companion
            # from ENGAGE_S, once the restarted companion awaits the operator (its pre-flight
            # ends ~4.5 mission s after its start), held there
            t_s = ENGAGE_S
            await run.at_mission_s(t_s)
            while not any(e["event"].startswith("awaiting") and e["vehicle"] == "uav2"
                          for e in read_jsonl(log_dir / "events.jsonl")):
                t_s += 0.5
                assert t_s < ENGAGE_S + 10.0, "the restarted companion never awaited uav2"
                await run.at_mission_s(t_s)
            marks["engage_s"] = run.mission_time_s()
            proc = await asyncio.create_subprocess_exec(  # (the run held meanwhile)
                sys.executable, "-m", "companion.cli", "engage", "--log", str(log_dir),
                "uav2", cwd=ROOT, stdout=subprocess.DEVNULL, env=run.child_env("engage-cli"))
            assert await proc.wait() == 0

    run = asyncio.run(fleet_with_companion(mapping, tmp_path, lockstep=True, time_scale=10.0,
                                           duration_s=END_S, gcs=True, during=during,
                                           edit_companion=systemd_like))
    _, down_at, up_s = run.restarts[-1]
    ticks = read_ticks(log_dir / "ticks.jsonl")
    events = read_jsonl(log_dir / "events.jsonl")
    # The restarted companion's ticks: by wall time (each companion's mission starts at its
    # own start, ``epoch: now``), in lockstep the run's virtual wall time.
    up_wall_s = run.epoch_utc + up_s / run.time_scale
    after = [r for r in ticks if r["wall_s"] >= up_wall_s]
    assert after, "the restarted companion logged no tick"

    # uav1: never commanded again, whatever the state file
    uav1 = [r for r in after if r["vehicle"] == "uav1"]
    assert uav1 and all(r["setpoint"] is None for r in uav1)
    assert _offboard_entries(run, "uav1", down_at) == []
    assert _commands_after(run, "uav1", down_at) == {}
    assert uav1[-1]["mode"] == [Px4MainMode.AUTO, Px4AutoSubMode.LOITER]

    uav2 = [r for r in after if r["vehicle"] == "uav2"]
    restart_events = [e for e in events if e["t_s"] >= 0 and e["vehicle"] == "uav2"
                      and e.get("event", "").startswith(("restarted", "awaiting", "engaged"))]
    if state_file == "kept":
        # a valid record: uav2 is picked up (the crash lost OFFBOARD: resumed once)
        assert any(e["event"].startswith("restarted:") for e in restart_events)
        assert len(_offboard_entries(run, "uav2", down_at)) == 1
        assert sum(r["setpoint"] is not None for r in uav2) > 0.8 * len(uav2)
    else:
        # no valid record: uav2 waits for the operator, then is engaged by `companion engage`
        assert any(e["event"].startswith("awaiting an operator's engagement")
                   for e in restart_events)
        assert any(e["event"] == "engaged by an operator" for e in restart_events)
        entries = _offboard_entries(run, "uav2", down_at)
        assert len(entries) == 1 and entries[0] >= marks["engage_s"]
        commands = _commands_after(run, "uav2", down_at)
        assert commands and min(min(ts) for ts in commands.values()) >= marks["engage_s"]
    if state_file == "corrupted":
        assert (log_dir / "state.json.unreadable").exists()
