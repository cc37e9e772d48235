"""Running stubs and a companion together in a test: sim.fleet.runs (shared with the fault matrix).

The run helpers here default to lockstep (docs/lockstep.md): a test's run is on virtual time,
the same every time and independent of the machine's load. ``lockstep=False`` runs on the wall
clock (the real-time set: watchdogs on wall time, MAVSDK, ground start)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sim.fleet import runs
from sim.fleet.run import FleetRun
from sim.fleet.runs import fly, ground_truth_metrics, read_jsonl, run_digest


async def fleet_with_companion(mapping: dict[str, Any], out: Path, *, lockstep: bool = True,
                               **kwargs: Any) -> FleetRun:
    """``sim.fleet.runs.fleet_with_companion``, in lockstep unless ``lockstep=False``."""
    return await runs.fleet_with_companion(mapping, out, lockstep=lockstep, **kwargs)


async def distributed_fleet(mapping: dict[str, Any], out: Path, *, lockstep: bool = True,
                            **kwargs: Any) -> FleetRun:
    """``sim.fleet.runs.distributed_fleet``, in lockstep unless ``lockstep=False``."""
    return await runs.distributed_fleet(mapping, out, lockstep=lockstep, **kwargs)


def planned_run(mapping: dict[str, Any], out: Path, *, lockstep: bool = True,
                **kwargs: Any) -> FleetRun:
    """``sim.fleet.runs.planned_run``, in lockstep unless ``lockstep=False``."""
    return runs.planned_run(mapping, out, lockstep=lockstep, **kwargs)


__all__ = ["distributed_fleet", "fleet_with_companion", "fly", "ground_truth_metrics",
           "planned_run", "read_jsonl", "run_digest"]
