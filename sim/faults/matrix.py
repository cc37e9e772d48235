"""The fault matrix: the paper scenario end to end (stubs, companion, real UDP) under one fault
at a time (``sim.faults.catalog``), judged from the stubs' ground truth (``sim.faults.judge``)
into one row per fault (``sim.faults.results``): pass/fail is the guidance criteria
(``metrics_pass``), recovery within the fault's stated bound, and the fault's own checks.

Every run has ``offboard.resume: after-own-loss`` (the launcher's companion config): losses
the companion caused itself are resumed; a takeover never is.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from sim.faults.catalog import Fault, impair_for
from sim.faults.judge import judge
from sim.faults.results import FaultResult
from sim.fleet.run import FleetRun
from sim.fleet.runs import distributed_fleet, fleet_with_companion

Action = Callable[[FleetRun], Awaitable[None]]


def _action(fault: Fault) -> Action | None:
    if fault.action is None or fault.at_s is None:
        return None
    verb, target = fault.action.split()
    at_s = fault.at_s

    async def act(run: FleetRun) -> None:
        await run.at_mission_s(at_s)  # (lockstep: held there, so it strikes at at_s exactly)
        if verb == "end":
            await run.end_process(target)
        else:
            await run.restart_process(target, crash=verb == "crash-restart",
                                      down_s=fault.down_s, ready_timeout_s=60.0)
    return act


async def run_fault(fault: Fault, mapping: dict[str, Any], out: Path, *,
                    duration_s: float | None = None, time_scale: float | None = None,
                    lockstep: bool = True) -> FaultResult:
    """Fly ``mapping`` (the paper scenario) under ``fault`` (its own duration and time scale
    unless given; in lockstep unless ``lockstep`` is False); the row, from ground truth."""
    ts = fault.time_scale if time_scale is None else time_scale
    duration_s = fault.run_s if duration_s is None else duration_s
    names = [str(v["name"]) for v in mapping["vehicles"]]
    impair = impair_for(fault, names)
    started = time.monotonic()
    if fault.distributed:
        run = await distributed_fleet(mapping, out, time_scale=ts, duration_s=duration_s,
                                      during=_action(fault), impair=impair, lockstep=lockstep)
        logs = {n: out / f"companion-{n}" for n in names}
    else:
        run = await fleet_with_companion(mapping, out, time_scale=ts, duration_s=duration_s,
                                         during=_action(fault), impair=impair,
                                         lockstep=lockstep)
        logs = {n: out / "companion" for n in names}
    wall_s = time.monotonic() - started
    return judge(fault, run, logs, duration_s, wall_s)
