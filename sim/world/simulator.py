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

from companion import guidance_fast
from companion.analysis.trajectory import Trajectory
from companion.guidance import GuidanceInputs, GuidanceState, ObstacleSet
from companion.guidance import guidance_step as reference_step
from companion.guidance.safety import REASONS, reason_names
from companion.targets import ConstantVelocityTarget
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
    """Start headings: the configured ones, or along the combined guidance field at t = 0
    (with groups, each group's field about its own target)."""
    if scn.groups:
        out_groups = np.empty(len(scn.vehicles))
        for group, sub in scn.group_scenarios():
            out_groups[list(group.indices)] = initial_headings(sub, obstacles)
        return out_groups
    start = start_arrays(scn)
    n = len(scn.vehicles)
    wind = np.array(scn.wind_m_s)
    fleet = UnicycleFleet.at(start["x_m"], start["y_m"], start["h_m"], np.zeros(n),
                             np.full(n, scn.guidance.field_speed_m_s), wind)
    inputs = _inputs(scn, fleet, 0.0, np.zeros(n), np.ones(n, dtype=bool), start["altitude_m"],
                     wind)
    cmds, _ = guidance_fast.guidance_step(scn.guidance, obstacles,
                                          GuidanceState.initial(n, obstacles.count), inputs)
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


def simulate(scn: Scenario, progress: ProgressCallback | None = None, *,
             backend: str | None = None, record_period_s: float | None = None
             ) -> SimulationResult:
    """Run the scenario; the trajectory holds every step (decimate it for files), or every
    ``record_period_s`` (a whole multiple of dt_s; large fleets: memory).

    ``backend``: "numba" (the compiled loop of companion.guidance_fast: kinematics and
    guidance in one kernel), "numpy" (the reference loop below), or None: numba when
    ``guidance_fast.backend_for(scn.guidance)`` says it runs these parameters.
    """
    if (refusal := scn.kinematic_refusal()) is not None:  # (the suite; the CLIs refuse first)
        raise ValueError(f"{scn.source}: {refusal}")
    if backend is None:
        backend = guidance_fast.backend_for(scn.guidance)
    if backend == "numba" and guidance_fast.backend_for(scn.guidance) != "numba":
        raise ValueError(f"the numba backend cannot run this scenario "
                         f"({guidance_fast.unsupported_reason(scn.guidance) or 'numba missing'})")
    record_every = 1 if record_period_s is None else max(round(record_period_s / scn.dt_s), 1)
    if scn.groups:
        return _simulate_groups(scn, progress, backend, record_every)
    return _result(scn, _simulate_arrays(scn, progress, backend, record_every))


def _simulate_groups(scn: Scenario, progress: ProgressCallback | None, backend: str,
                     record_every: int) -> SimulationResult:
    """Several target groups: each flown as a scenario of its own (its target, guidance and
    phase keeping; the obstacles and wind shared), the arrays merged in the file's vehicle
    order. Vehicles of different groups do not see each other (groups far apart)."""
    parts = scn.group_scenarios()
    runs = []
    for k, (_, sub) in enumerate(parts):
        report: ProgressCallback | None = None
        if progress is not None:
            def report(f: float, k: int = k, outer: ProgressCallback = progress) -> None:
                outer((k + f) / len(parts))
        runs.append(_simulate_arrays(sub, report, backend, record_every))
    n = len(scn.vehicles)
    first = runs[0]
    merged: list[Any] = [np.zeros(n), first[1], first[2]]
    for column in range(3, len(first)):
        a = first[column]
        out = np.empty((a.shape[0], n), dtype=a.dtype)
        for (group, _), run in zip(parts, runs, strict=True):
            out[:, list(group.indices)] = run[column]
        merged.append(out)
    for (group, _), run in zip(parts, runs, strict=True):
        merged[0][list(group.indices)] = run[0]
    return _result(scn, tuple(merged))


_Arrays = tuple[Any, ...]
"""psi0, steps, record_every, then (rows, n): x, y, h, psi, airspeed, turn_rate, target_x,
target_y, reason, override, v0_flown."""


def _simulate_arrays(scn: Scenario, progress: ProgressCallback | None, backend: str,
                     record_every: int) -> _Arrays:
    if backend == "numba":
        return _simulate_compiled(scn, progress, record_every)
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
    out_rows = (rows - 1) // record_every + 1
    x = np.empty((out_rows, n))
    y = np.empty((out_rows, n))
    h = np.empty((out_rows, n))
    psi = np.empty((out_rows, n))
    airspeed = np.empty((out_rows, n))
    turn_rate = np.empty((out_rows, n))
    target_xy = np.empty((out_rows, 2))
    reason = np.empty((out_rows, n), dtype=np.int8)
    override = np.empty((out_rows, n), dtype=bool)
    v0_flown = np.empty((out_rows, n))
    report_every = max(rows // 50, 1)
    for k in range(rows):
        t = k * dt
        inputs = _inputs(scn, fleet, t, dt_first if k == 0 else dt_next, live, h_target, wind)
        if k % every == 0:
            cmds, state = reference_step(scn.guidance, obstacles, state, inputs)
        row = k // record_every
        rec = k % record_every == 0
        if rec:
            x[row] = fleet.position_m[:, 0]
            y[row] = fleet.position_m[:, 1]
            h[row] = fleet.h_m
            psi[row] = fleet.psi_rad
            target_xy[row] = inputs.target_position_m
            reason[row] = cmds.infeasible_reason
            override[row] = cmds.safety_override
            v0_flown[row] = cmds.field_speed_m_s
        if k < steps:
            fleet.step(cmds.airspeed_m_s, cmds.turn_rate_rad_s, cmds.climb_rate_m_s, wind,
                       limits, dt)
            if progress is not None and k % report_every == 0:
                progress(k / steps)
        # What was flown over [t, t + dt): the clipped commands (the last row repeats them).
        if rec:
            airspeed[row] = fleet.airspeed_m_s
            turn_rate[row] = fleet.turn_rate_rad_s
    if progress is not None:
        progress(1.0)
    return _arrays(psi0, steps, record_every, x, y, h, psi, airspeed, turn_rate,
                   target_xy, reason, override, v0_flown)


def _arrays(psi0: np.ndarray, steps: int, record_every: int, x: np.ndarray,
            y: np.ndarray, h: np.ndarray, psi: np.ndarray, airspeed: np.ndarray,
            turn_rate: np.ndarray, target_xy: np.ndarray, reason: np.ndarray,
            override: np.ndarray, v0_flown: np.ndarray) -> _Arrays:
    n = x.shape[1]
    target_x = np.repeat(target_xy[:, :1], n, axis=1)
    target_y = np.repeat(target_xy[:, 1:2], n, axis=1)
    return (psi0, steps, record_every, x, y, h, psi, airspeed, turn_rate, target_x, target_y,
            reason, override, v0_flown)


def _result(scn: Scenario, arrays: _Arrays) -> SimulationResult:
    (psi0, steps, record_every, x, y, h, psi, airspeed, turn_rate, target_x, target_y,
     reason, override, v0_flown) = arrays
    n = len(scn.vehicles)
    rows = x.shape[0]
    dt = scn.dt_s * record_every
    t_s = np.arange(rows) * dt
    names = np.array([v.name for v in scn.vehicles], dtype=np.str_)  # as Trajectory keeps them
    traj = Trajectory.from_columns(
        t_s=np.repeat(t_s, n), vehicle=np.tile(names, rows),
        x_m=x.ravel(), y_m=y.ravel(), h_m=h.ravel(), psi_rad=psi.ravel(),
        airspeed_m_s=airspeed.ravel(), turn_rate_rad_s=turn_rate.ravel(),
        target_x_m=target_x.ravel(), target_y_m=target_y.ravel())
    return SimulationResult(traj, [float(math.remainder(p, 2 * math.pi)) for p in psi0], steps,
                            reason, override, v0_flown, tuple(str(v.name) for v in scn.vehicles),
                            dt)


def _target_rows(scn: Scenario, rows: int) -> np.ndarray:
    """(rows, 4) the true target state (x, y, vx, vy) at every step."""
    t = np.arange(rows) * scn.dt_s
    tgt = scn.target
    out = np.empty((rows, 4))
    if isinstance(tgt, ConstantVelocityTarget):
        vx, vy = tgt.velocity_m_s
        tc = np.maximum(t, 0.0)
        out[:, 0] = tgt.start_m[0] + vx * tc
        out[:, 1] = tgt.start_m[1] + vy * tc
        out[:, 2] = vx
        out[:, 3] = vy
        return out
    for k in range(rows):
        s = tgt.state_at(float(t[k]))
        out[k] = (s.x_m, s.y_m, s.vx_m_s, s.vy_m_s)
    return out


def _simulate_compiled(scn: Scenario, progress: ProgressCallback | None,
                       record_every: int) -> _Arrays:
    """simulate() with the loop in companion.guidance_fast's kernel (same results)."""
    from companion.guidance_fast import _kernels  # noqa: PLC0415 (numba is optional)

    n = len(scn.vehicles)
    obstacles = ObstacleSet.compile(scn.obstacles)
    start = start_arrays(scn)
    psi0 = initial_headings(scn, obstacles)
    limits = AirframeLimits.stacked([v.limits for v in scn.vehicles])
    steps = round(scn.duration_s / scn.dt_s)
    every = max(round(scn.guidance_period_s / scn.dt_s), 1)
    rows = steps + 1
    out_rows = (rows - 1) // record_every + 1
    targets = _target_rows(scn, rows)
    prm, iprm = guidance_fast.pack_params(scn.guidance)
    packed = guidance_fast.pack_obstacles(obstacles, scn.guidance.inflation_margin_m)
    pos = np.column_stack([start["x_m"], start["y_m"]]).astype(np.float64)
    psi_state = np.asarray(psi0, dtype=np.float64).copy()
    h_state = np.asarray(start["h_m"], dtype=np.float64).copy()
    airspeed_state = np.full(n, scn.guidance.field_speed_m_s)
    x, y, h, psi = (np.empty((out_rows, n)) for _ in range(4))
    airspeed, turn_rate, v0_flown = (np.empty((out_rows, n)) for _ in range(3))
    reason = np.empty((out_rows, n), dtype=np.int8)
    override = np.empty((out_rows, n), dtype=np.bool_)

    def lim(a: object) -> np.ndarray:
        return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=np.float64), (n,)))

    if progress is not None:
        progress(0.0)
    _kernels.simulate_kernel(  # type: ignore[call-arg]
        prm, iprm, every, float(scn.dt_s), steps, targets,
        np.asarray(scn.wind_m_s, dtype=np.float64), pos, psi_state, h_state, airspeed_state,
        np.asarray(start["altitude_m"], dtype=np.float64), lim(limits.airspeed_min_m_s),
        lim(limits.airspeed_max_m_s), lim(limits.turn_rate_max_rad_s),
        lim(limits.climb_rate_max_m_s), *packed, record_every,
        x, y, h, psi, airspeed, turn_rate, reason, override, v0_flown)
    if progress is not None:
        progress(1.0)
    target_xy = np.ascontiguousarray(targets[::record_every, :2])
    return _arrays(psi0, steps, record_every, x, y, h, psi, airspeed, turn_rate,
                   target_xy, reason, override, v0_flown)
