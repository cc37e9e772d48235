"""Fixed-step simulation of a scenario: the paper's kinematics driven by the guidance core.

Each step of ``dt_s`` (default 0.02 s): the true target state at t, one batched guidance step
for the whole fleet, then one Euler step of the kinematics (sim.world.kinematics) with the airframe
limits and the constant wind. The guidance sees the true states (no sensor model here; the
MAVLink stubs and the companion add the real links).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.analysis.trajectory import Trajectory
from companion.guidance import GuidanceInputs, GuidanceState, ObstacleSet, guidance_step
from companion.guidance.safety import REASONS, reason_names
from sim.world.kinematics import AirframeLimits, UnicycleFleet
from sim.world.scenario import Scenario, start_arrays

ProgressCallback = Callable[[float], None]


@dataclass(frozen=True)
class SimulationResult:
    """Full-rate trajectory plus what the run resolved (start headings) and what the guidance
    reported at each row (the commands in force over [t, t + dt))."""

    trajectory: Trajectory
    start_headings_rad: list[float]
    steps: int
    infeasible_reason: np.ndarray | None = None
    """(rows, n) int8: GuidanceCommands.infeasible_reason in force at each row."""
    safety_override: np.ndarray | None = None
    """(rows, n) bool: the safety filter overrode the heading demand."""
    field_speed_m_s: np.ndarray | None = None
    """(rows, n): the field speed flown (v0, or v0' on an infeasible orbit)."""
    vehicle_names: tuple[str, ...] = ()
    dt_s: float = 0.0

    def guidance_report(self) -> dict[str, Any]:
        """metrics.json's ``guidance`` block (docs/simulation.md): per vehicle the time the
        guidance reported infeasible, the first such time, the reasons, the time under the
        safety filter's override and the field speeds flown; and the fleet's totals."""
        if self.infeasible_reason is None or self.safety_override is None \
                or self.field_speed_m_s is None:
            return {}
        rows = self.infeasible_reason.shape[0]
        dt = self.dt_s
        t = np.arange(rows) * dt
        vehicles: dict[str, Any] = {}
        for i, name in enumerate(self.vehicle_names):
            code = self.infeasible_reason[:, i]
            bad = code != 0
            seen = int(np.bitwise_or.reduce(code.astype(np.int64))) if rows else 0
            speeds = self.field_speed_m_s[:, i]
            vehicles[name] = {
                "infeasible_s": round(float(np.count_nonzero(bad[:-1]) * dt), 3),
                "infeasible_first_s": round(float(t[bad][0]), 3) if bad.any() else None,
                "infeasible_reasons": reason_names(seen),
                "safety_override_s": round(float(np.count_nonzero(
                    self.safety_override[:-1, i]) * dt), 3),
                "field_speed_m_s": {"min": float(speeds.min()), "max": float(speeds.max())},
            }
        firsts = [v["infeasible_first_s"] for v in vehicles.values()
                  if v["infeasible_first_s"] is not None]
        reasons = sorted({r for v in vehicles.values() for r in v["infeasible_reasons"]},
                         key=list(REASONS.values()).index)
        return {"infeasible": bool(firsts), "infeasible_first_s": min(firsts) if firsts else None,
                "infeasible_s_max": max((v["infeasible_s"] for v in vehicles.values()),
                                        default=0.0),
                "infeasible_reasons": reasons,
                "safety_override_s_max": max((v["safety_override_s"]
                                              for v in vehicles.values()), default=0.0),
                "vehicles": vehicles}


def initial_headings(scn: Scenario, obstacles: ObstacleSet) -> np.ndarray:
    """Start headings: the configured ones, or along the combined guidance field at t = 0."""
    start = start_arrays(scn)
    n = len(scn.vehicles)
    wind = np.array(scn.wind_m_s)
    fleet = UnicycleFleet.at(start["x_m"], start["y_m"], start["h_m"], np.zeros(n),
                             np.full(n, scn.guidance.field_speed_m_s), wind)
    inputs = _inputs(scn, fleet, 0.0, np.zeros(n), np.ones(n, dtype=bool), start["altitude_m"],
                     wind)
    cmds, _ = guidance_step(scn.guidance, obstacles, GuidanceState.initial(n, obstacles.count),
                            inputs)
    configured = start["heading_rad"]
    out: np.ndarray = np.where(np.isnan(configured), cmds.heading_rad, configured)
    return out


def _inputs(scn: Scenario, fleet: UnicycleFleet, t_s: float, dt_s: np.ndarray,
            live: np.ndarray, altitude_target_m: np.ndarray, wind_m_s: np.ndarray
            ) -> GuidanceInputs:
    # The fleet's own arrays are handed over without copies: the step does not keep them.
    tgt = scn.target.state_at(t_s)
    return GuidanceInputs(
        t_s=t_s,
        position_m=fleet.position_m,
        ground_velocity_m_s=fleet.ground_velocity_m_s,
        heading_rad=fleet.psi_rad,
        altitude_m=fleet.h_m,
        altitude_target_m=altitude_target_m,
        dt_s=dt_s,
        live=live,
        target_position_m=(tgt.x_m, tgt.y_m),
        target_velocity_m_s=(tgt.vx_m_s, tgt.vy_m_s),
        wind_m_s=wind_m_s,
    )


def simulate(scn: Scenario, progress: ProgressCallback | None = None) -> SimulationResult:
    """Run the scenario; the trajectory holds every step (decimate it for files)."""
    n = len(scn.vehicles)
    obstacles = ObstacleSet.compile(scn.obstacles)
    start = start_arrays(scn)
    psi0 = initial_headings(scn, obstacles)
    limits = AirframeLimits.stacked([v.limits for v in scn.vehicles])
    wind = np.array(scn.wind_m_s)
    fleet = UnicycleFleet.at(start["x_m"], start["y_m"], start["h_m"], psi0,
                             np.full(n, scn.guidance.field_speed_m_s), wind)
    steps = round(scn.duration_s / scn.dt_s)
    dt = scn.dt_s
    every = max(round(scn.guidance_period_s / dt), 1)  # guidance steps hold in between
    live = np.ones(n, dtype=bool)
    dt_first = np.zeros(n)
    dt_next = np.full(n, dt * every)
    h_target = start["altitude_m"]
    state = GuidanceState.initial(n, obstacles.count)

    rows = steps + 1
    x = np.empty((rows, n))
    y = np.empty((rows, n))
    h = np.empty((rows, n))
    psi = np.empty((rows, n))
    airspeed = np.empty((rows, n))
    turn_rate = np.empty((rows, n))
    target_xy = np.empty((rows, 2))
    reason = np.empty((rows, n), dtype=np.int8)
    override = np.empty((rows, n), dtype=bool)
    v0_flown = np.empty((rows, n))
    report_every = max(rows // 50, 1)
    for k in range(rows):
        t = k * dt
        inputs = _inputs(scn, fleet, t, dt_first if k == 0 else dt_next, live, h_target, wind)
        if k % every == 0:
            cmds, state = guidance_step(scn.guidance, obstacles, state, inputs)
        x[k] = fleet.position_m[:, 0]
        y[k] = fleet.position_m[:, 1]
        h[k] = fleet.h_m
        psi[k] = fleet.psi_rad
        target_xy[k] = inputs.target_position_m
        reason[k] = cmds.infeasible_reason
        override[k] = cmds.safety_override
        v0_flown[k] = cmds.field_speed_m_s
        if k < steps:
            fleet.step(cmds.airspeed_m_s, cmds.turn_rate_rad_s, cmds.climb_rate_m_s, wind,
                       limits, dt)
            if progress is not None and k % report_every == 0:
                progress(k / steps)
        # What was flown over [t, t + dt): the clipped commands (the last row repeats them).
        airspeed[k] = fleet.airspeed_m_s
        turn_rate[k] = fleet.turn_rate_rad_s
    if progress is not None:
        progress(1.0)
    t_s = np.arange(rows) * dt
    names = np.array([v.name for v in scn.vehicles], dtype=object)
    traj = Trajectory.from_columns(
        t_s=np.repeat(t_s, n), vehicle=np.tile(names, rows),
        x_m=x.ravel(), y_m=y.ravel(), h_m=h.ravel(), psi_rad=psi.ravel(),
        airspeed_m_s=airspeed.ravel(), turn_rate_rad_s=turn_rate.ravel(),
        target_x_m=np.repeat(target_xy[:, 0], n), target_y_m=np.repeat(target_xy[:, 1], n))
    return SimulationResult(traj, [float(math.remainder(p, 2 * math.pi)) for p in psi0], steps,
                            reason, override, v0_flown, tuple(str(v.name) for v in scn.vehicles),
                            dt)
