"""Reading a companion's log folder (``companion run --log DIR``) for analysis.

``ticks.jsonl`` (with its rotated older files ``ticks.1.jsonl`` ..., read oldest first) holds
a record per vehicle per guidance tick (``companion.tick_log``: either format, read in the
per-vehicle shape): the companion's own view (its
telemetry, extrapolated to the tick, and its target estimate), dry-run or live. This turns it
into the trajectory table and a resolved scenario, so that the same metrics and figures as for
simulated and stub runs can be drawn from it (``companion plot``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.analysis.clearance import obstacle_resolved
from companion.analysis.trajectory import Trajectory
from companion.config import ConfigError, validate
from companion.config.companion import CompanionConfig
from companion.config.groups import GroupPlan
from companion.tick_log import read_ticks

SIDECAR = "companion.json"
TICKS = "ticks.jsonl"


def read_sidecar(log_dir: Path) -> dict[str, Any]:
    path = log_dir / SIDECAR
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(str(path), [f"cannot read the log's sidecar: {exc}"]) from None
    return data


def trajectory_from_ticks(path: Path) -> Trajectory:
    """The companion's belief as a trajectory (ticks with fresh state only)."""
    cols: dict[str, list[Any]] = {k: [] for k in (
        "t_s", "vehicle", "x_m", "y_m", "h_m", "psi_rad", "airspeed_m_s", "turn_rate_rad_s",
        "target_x_m", "target_y_m")}
    # a rotated log: ticks.N.jsonl ... ticks.jsonl, oldest first (none: open fails as before);
    # a line that is not JSON is a ValueError naming the file and the line; either format
    for rec in read_ticks(path):
        state = rec.get("state")
        if not state:
            continue
        target = rec.get("target") or {}
        cols["t_s"].append(rec["t_s"])
        cols["vehicle"].append(rec["vehicle"])
        cols["x_m"].append(state["x_m"])
        cols["y_m"].append(state["y_m"])
        cols["h_m"].append(math.nan if state.get("h_m") is None else state["h_m"])
        cols["psi_rad"].append(state["psi_rad"])
        cols["airspeed_m_s"].append(rec.get("airspeed_m_s") or 0.0)
        cols["turn_rate_rad_s"].append(rec.get("turn_rate_rad_s") or 0.0)
        cols["target_x_m"].append(target.get("x_m", math.nan))
        cols["target_y_m"].append(target.get("y_m", math.nan))
    h = np.array(cols.pop("h_m"), dtype=float)
    return Trajectory.from_columns(h_m=np.nan_to_num(h, nan=0.0), **cols)


def resolved_from_config(config: CompanionConfig) -> dict[str, Any]:
    """The parts of the resolved-scenario contract that metrics and figures need."""
    params = config.guidance.to_params()
    spacing = params.phase_spacing_rad
    scripted = None if config.target is None else config.target.to_motion(config.origin)
    target = None if scripted is None else scripted.start_state
    return {
        "name": "companion",
        "vehicles": [{"name": v.name, "sysid": v.sysid} for v in config.vehicles],
        # a target tracked from the bus has no script: the ticks carry its estimate
        "target": None if target is None else {
            "start_m": [target.x_m, target.y_m],
            "velocity_m_s": [target.vx_m_s, target.vy_m_s]},
        "obstacles": [obstacle_resolved(o.to_obstacle(config.origin))
                      for o in config.obstacles],
        "standoff_radius_m": params.standoff_radius_m,
        "orbit_sense": params.orbit_sense,
        "phase_spacing_deg": "auto" if spacing is None else math.degrees(spacing),
        **({"groups": [_group_resolved(config, plan) for plan in config.group_plans()]}
           if config.groups else {}),
    }


def _group_resolved(config: CompanionConfig, plan: GroupPlan) -> dict[str, Any]:
    """A target group as scenario.resolved.json lists it (what the metrics judge per group)."""
    params = plan.guidance.to_params()
    spacing = params.phase_spacing_rad
    return {"name": plan.name, "vehicles": [config.vehicles[i].name for i in plan.indices],
            "standoff_radius_m": params.standoff_radius_m, "orbit_sense": params.orbit_sense,
            "phase_spacing_deg": "auto" if spacing is None else math.degrees(spacing)}


def load_companion_log(log_dir: Path) -> tuple[Trajectory, dict[str, Any]]:
    sidecar = read_sidecar(log_dir)
    config = validate(CompanionConfig, sidecar.get("config"), str(log_dir / SIDECAR))
    return trajectory_from_ticks(log_dir / TICKS), resolved_from_config(config)
