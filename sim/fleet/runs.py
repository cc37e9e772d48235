"""Whole runs in process: a scenario's stubs on free loopback ports, with one companion guiding
them all or (distributed) a broker, a companion per vehicle and the target publisher, each
vehicle optionally behind an impairment proxy. Used by the fault matrix (sim/faults/matrix.py) and
the tests; every process is ended by its pid."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from companion import logs as companion_logs
from companion import tick_log
from companion.analysis.metrics import compute_metrics
from sim.fleet.companion_config import companion_config_mapping, companion_process
from sim.fleet.ground import ground_start_lead_s
from sim.fleet.ground_start import for_ground_start, vehicle_altitudes
from sim.fleet.lockstep import LOCKSTEP_EPOCH_UTC, STEP_MISSION_S
from sim.fleet.plans import (
    HOST_DIR,
    PortScheme,
    plan_stubs,
    share_links,
    widen_for_time_scale,
)
from sim.fleet.ports import free_port_bases
from sim.fleet.run import FleetRun
from sim.world.scenario import scenario_from_mapping


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Every record of one JSONL file (companion.logs.read_jsonl, this file only): a line that
    is not JSON (blank, or torn by a killed process, possibly mid-file after a restart) is
    skipped, as the fault matrix's killed companions and stubs leave them."""
    return list(companion_logs.read_jsonl(path, rotated=False, skip_bad=True))


def read_ticks(path: Path) -> list[dict[str, Any]]:
    """Every per-vehicle record of one ``ticks.jsonl`` file, whichever its format
    (companion.tick_log.read_ticks, this file only, bad lines skipped as by read_jsonl)."""
    return list(tick_log.read_ticks(path, rotated=False, skip_bad=True))


ROUTINE_EVENTS = frozenset({
    "connected", "message rates requested", "preflight", "streaming setpoints", "arm",
    "offboard confirmed", "OFFBOARD requested", "end of mission", "resources"})
"""Events every run has: left out of ``run_digest``."""


def run_digest(run: FleetRun, *, events_kept: int = 30) -> str:
    """What a failed run's assertion should show (one JSON line): per vehicle the ticks that
    sent nothing by lifecycle phase, the companion's other events (the first
    ``events_kept``), each process's exit code and the last line of each stub's stderr."""
    log_dir = run.out_dir / "companion"
    unsent: dict[str, dict[str, int]] = {}
    ticks = log_dir / "ticks.jsonl"
    for r in read_ticks(ticks) if ticks.exists() else []:
        if r.get("setpoint") is None:
            per = unsent.setdefault(str(r.get("vehicle")), {})
            per[str(r.get("lifecycle"))] = per.get(str(r.get("lifecycle")), 0) + 1
    events_path = log_dir / "events.jsonl"
    events = [e for e in (read_jsonl(events_path) if events_path.exists() else [])
              if e.get("event") not in ROUTINE_EVENTS]
    stderr = {}
    logs = [(p.vehicle, p.log_dir) for p in run.plans]
    if run.host_stubs:  # (the host's stderr is every hosted stub's)
        logs.append((HOST_DIR, run.out_dir / HOST_DIR))
    for who, folder in logs:
        err = folder / "err.log"
        lines = err.read_text(encoding="utf-8", errors="replace").splitlines() \
            if err.exists() else []
        if lines:
            stderr[who] = lines[-1][:300]
    codes = {p.name: (None if p.proc is None else p.proc.returncode) for p in run.processes}
    return json.dumps({"unsent_ticks": unsent, "events": events[:events_kept],
                       "events_total": len(events), "exit_codes": codes, "stub_stderr": stderr},
                      default=str)


def planned_run(mapping: dict[str, Any], out: Path, *, time_scale: float, lead_s: float,
                adapter: str | dict[str, str] | None = None, gcs: bool = False,
                stub_extra_by_vehicle: dict[str, list[str]] | None = None,
                airframe: str | None = None,
                impair: dict[str, list[str]] | None = None,
                firmwares: dict[str, str] | None = None,
                duration_s: float | None = None, ground_start: bool = False,
                lockstep: bool = False, step_mission_s: float = STEP_MISSION_S,
                host_stubs: bool = False, shared_link: bool = False) -> FleetRun:
    """The scenario's stubs planned on free ports (not started); ``host_stubs``: all in one
    host process (``FleetRun.host_stubs``), with ``shared_link`` on one socket (``share_links``).

    ``adapter``: the vehicles' setpoint adapters, and so their stubs' personalities, as
    ``plan_stubs`` takes them: a name is the default (a vehicle's own ``adapter`` key in the
    scenario wins over it), a dict maps vehicle names to adapters (wins over the scenario);
    None: the scenario's keys, else px4-multicopter. ``impair``: vehicle name -> ``sim impair``
    options (an impairment proxy between that stub and the companion). ``firmwares``:
    autopilot -> the release its stubs model (None: the stubs' defaults). ``duration_s``: the
    run's length, when longer than the scenario's (the stubs' fences cover the target's track
    that long: ``sim.fleet.stub_params.fence_params``). ``ground_start``: the stubs start on
    the ground and the launcher takes them off before the companion starts (sim.fleet.ground;
    GCS links on, the epoch far enough ahead for the takeoffs: ``lead_s`` is raised to it)."""
    scn = scenario_from_mapping(mapping, "test")
    bases = free_port_bases(len(scn.vehicles))
    default, per_vehicle = (adapter, None) if not isinstance(adapter, dict) else (None, adapter)
    plans = widen_for_time_scale(
        plan_stubs(scn, out, PortScheme(bases[0], bases[1], bases[2], bases[3],
                                        gcs=gcs or ground_start),
                   adapter=default, adapters=per_vehicle, airframe=airframe,
                   firmwares=firmwares, mission_s=duration_s),
        1.0 if lockstep else time_scale)  # (lockstep: no wall-clock jitter to cover)
    if shared_link:
        plans = share_links(plans)
    if ground_start:
        plans = for_ground_start(plans, scn, duration_s)
        lead_s = max(lead_s, ground_start_lead_s(plans, vehicle_altitudes(scn), time_scale))
    out.mkdir(parents=True, exist_ok=True)
    epoch = LOCKSTEP_EPOCH_UTC if lockstep else time.time() + lead_s
    return FleetRun(scn, out, plans, epoch_utc=epoch, time_scale=time_scale, lead_wall_s=lead_s,
                    frozen=not ground_start, ground_start=ground_start,
                    stub_extra_by_vehicle=stub_extra_by_vehicle or {}, impair=impair or {},
                    lockstep=lockstep, step_mission_s=step_mission_s, host_stubs=host_stubs)


async def fly(run: FleetRun, duration_s: float,
              during: Callable[[FleetRun], Any] | None = None) -> FleetRun:
    """Start every process of ``run``, run ``duration_s`` mission seconds (with
    ``during(run)`` awaited concurrently), end everything by pid."""
    await run.start(ready_timeout_s=60)
    try:
        await _fly_for(run, duration_s, during)
        if run.authority is not None and any(
                p.running and p.name.startswith("companion") for p in run.processes):
            # Lockstep: let the companions end their missions (1 s after the run's) on virtual
            # time too, so that their logs are whole and the same in every run.
            await run.run_until(duration_s + COMPANION_TAIL_S)
    finally:
        await run.stop()
    return run


COMPANION_TAIL_S = 1.5
"""Lockstep: mission seconds run past the end for the companions' own end (theirs is 1 s on)."""


async def _fly_for(run: FleetRun, duration_s: float,
                   during: Callable[[FleetRun], Any] | None) -> None:
    if during is None:
        await run.run_until(duration_s)
        return

    async def hook() -> None:
        try:
            await during(run)
        finally:
            run.release()  # (a hook's hold ends with it)
    await asyncio.gather(run.run_until(duration_s), hook())


async def fleet_with_companion(
        mapping: dict[str, Any], out: Path, *, time_scale: float, duration_s: float,
        lead_s: float = 2.0, dry_run: bool = False, companion: bool = True,
        edit_companion: Callable[[dict[str, Any]], None] | None = None,
        stub_extra_by_vehicle: dict[str, list[str]] | None = None,
        during: Callable[[FleetRun], Any] | None = None, gcs: bool = False,
        adapter: str | dict[str, str] | None = None, airframe: str | None = None,
        impair: dict[str, list[str]] | None = None,
        firmwares: dict[str, str] | None = None, ground_start: bool = False,
        lockstep: bool = False, step_mission_s: float = STEP_MISSION_S,
        host_stubs: bool = False, shared_link: bool = False) -> FleetRun:
    """The scenario's stubs (+ one companion guiding them all) for ``duration_s`` mission
    seconds; see ``planned_run`` for ``adapter``, ``airframe``, ``impair``, ``firmwares``,
    ``ground_start`` and ``host_stubs``. Returns the finished run."""
    run = planned_run(mapping, out, time_scale=time_scale, lead_s=lead_s, adapter=adapter,
                      gcs=gcs, stub_extra_by_vehicle=stub_extra_by_vehicle, airframe=airframe,
                      impair=impair, firmwares=firmwares, duration_s=duration_s,
                      ground_start=ground_start, lockstep=lockstep,
                      step_mission_s=step_mission_s, host_stubs=host_stubs,
                      shared_link=shared_link)
    if companion:
        cfg = companion_config_mapping(run.scenario, run.plans, epoch_utc=run.epoch_utc,
                                       time_scale=time_scale, duration_s=duration_s + 1.0,
                                       scenario_source=mapping, jitter_scale=run.jitter_scale)
        if edit_companion is not None:
            edit_companion(cfg)
        (out / "companion.yaml").write_text(yaml.safe_dump(cfg), encoding="utf-8")
        run.add_process(companion_process(out / "companion.yaml", out / "companion",
                                          dry_run=dry_run))
    return await fly(run, duration_s, during)


def ground_truth_metrics(run: FleetRun, until_s: float) -> tuple[dict[str, Any], list[str]]:
    resolved = run.scenario.resolved([p.start[3] for p in run.plans])
    metrics = compute_metrics(run.merged_trajectory(until_s), resolved)
    return metrics, list(metrics["failures"])


async def distributed_fleet(
        mapping: dict[str, Any], out: Path, *, time_scale: float, duration_s: float,
        lead_s: float = 3.0, target: Any = "default",
        edit_companion: Callable[[dict[str, Any]], None] | None = None,
        during: Callable[[FleetRun], Any] | None = None,
        adapter: str | dict[str, str] | None = None,
        impair: dict[str, list[str]] | None = None, lockstep: bool = False) -> FleetRun:
    """The scenario in distributed mode: stubs, a mosquitto broker (``run.broker``), one
    companion per vehicle and (``target``: a sim.fleet.distributed.TargetPublisher, "default", or
    None for the scripted target) the target publisher."""
    from sim.fleet.distributed import TargetPublisher, add_distributed  # noqa: PLC0415

    run = planned_run(mapping, out, time_scale=time_scale, lead_s=lead_s, adapter=adapter,
                      impair=impair, duration_s=duration_s, lockstep=lockstep)
    publisher = TargetPublisher() if target == "default" else target
    run.broker = add_distributed(
        run, run.plans, scenario_source=mapping, duration_s=duration_s, target=publisher,
        edit_companion=edit_companion)
    return await fly(run, duration_s, during)
