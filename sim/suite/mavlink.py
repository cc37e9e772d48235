"""One suite row flown over MAVLink: the scenario's stubs (every vehicle on one command path)
and the companion (or, distributed, one companion per vehicle over the MQTT bus) in lockstep,
judged from the stubs' ground truth (truth.csv) with the kinematic rows' criteria
(``sim.suite.measure``).

The companion flies the row's preset explicitly (``guidance.preset`` in its generated config),
not the launcher's default; the scenario's other guidance keys stay as overrides. Files: the
run's own (stub-N/, companion/ or companion-NAME/, broker/, ...) in OUT/SCENARIO/PRESET-ADAPTER/
(a distributed run: PRESET-ADAPTER-distributed), with trajectory.csv at the scenario's sample
period, scenario.resolved.json and metrics.json beside them.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any

from companion.analysis.outputs import write_run_outputs
from sim.fleet.runs import distributed_fleet, fleet_with_companion
from sim.suite.measure import Task, row_from, scenario_for
from sim.world.scenario import load_scenario_mapping

MAVLINK_TIME_SCALE = 1.0
"""Lockstep: the time scale only maps mission to virtual seconds (docs/lockstep.md)."""
MAVLINK_LEAD_S = 8.0
"""Virtual seconds from the start to mission time 0: enough for the companion's pre-flight
(parameter reads, arming, PX4 offboard's 1 s pre-stream: 2.75 s after the start on
px4-multicopter), so that every path starts at mission time 0 from the scenario's initial
conditions, as the kinematic rows do (the stubs hold their start states until then). With the
launcher's 2 s the px4-multicopter fleet set off 2.75 s late, and 06_five_vehicles' approach
then ended 1.2 s after its phase settled (range 2.11 m at 163.7 s, 0.4 m from 200 s on)."""


def scenario_mapping_for(path: str | Path, preset: str) -> dict[str, Any]:
    """The scenario file as a mapping with ``guidance.preset`` set (as ``scenario_for``)."""
    data = load_scenario_mapping(path)
    guidance = dict(data.get("guidance") or {})
    guidance["preset"] = preset
    data["guidance"] = guidance
    return data


def _set_preset(preset: str) -> Any:
    def edit(cfg: dict[str, Any]) -> None:
        cfg["guidance"] = {**cfg.get("guidance", {}), "preset": preset}
    return edit


async def fly_mavlink(task: Task) -> dict[str, Any]:
    """Fly one MAVLink row in lockstep and write its outputs; returns the row."""
    assert task.adapter is not None
    scn = scenario_for(task.path, task.preset)
    mapping = scenario_mapping_for(task.path, task.preset)
    out = Path(task.out_dir)
    every = {v.name: task.adapter for v in scn.vehicles}  # (over a vehicle's own adapter key)
    t0 = time.perf_counter()
    if task.distributed:
        run = await distributed_fleet(
            mapping, out, time_scale=MAVLINK_TIME_SCALE, duration_s=scn.duration_s,
            lead_s=MAVLINK_LEAD_S, adapter=every, lockstep=True,
            edit_companion=_set_preset(task.preset),
            target=None if task.scripted_target else "default")
    else:
        run = await fleet_with_companion(
            mapping, out, time_scale=MAVLINK_TIME_SCALE, duration_s=scn.duration_s,
            lead_s=MAVLINK_LEAD_S, adapter=every, lockstep=True,
            edit_companion=_set_preset(task.preset))
    wall = time.perf_counter() - t0
    traj = run.merged_trajectory(scn.duration_s)
    resolved = run.scenario.resolved([p.start[3] for p in run.plans])
    resolved["launch"] = {"lockstep": True, "adapter": task.adapter,
                          "distributed": task.distributed, "preset": task.preset,
                          "target_from_bus": task.distributed and not task.scripted_target}
    outputs = write_run_outputs(out, traj, resolved, sample_period_s=scn.sample_period_s,
                                figures=task.figures)
    return row_from(task, scn, traj, resolved, outputs, wall)


def run_mavlink_task(task: Task) -> dict[str, Any]:
    """``fly_mavlink`` in a fresh event loop (a worker process's entry point)."""
    return asyncio.run(fly_mavlink(task))
