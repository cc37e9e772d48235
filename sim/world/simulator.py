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

import numpy as np

from companion.analysis.trajectory import Trajectory
from companion.guidance import GuidanceInputs, GuidanceState, ObstacleSet, guidance_step
from sim.world.kinematics import AirframeLimits, UnicycleFleet
from sim.world.scenario import Scenario, start_arrays

ProgressCallback = Callable[[float], None]


@dataclass(frozen=True)
class SimulationResult:
    """Full-rate trajectory plus what the run resolved (start headings)."""

    trajectory: Trajectory
    start_headings_rad: list[float]
    steps: int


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
    return SimulationResult(traj, [float(math.remainder(p, 2 * math.pi)) for p in psi0], steps)
