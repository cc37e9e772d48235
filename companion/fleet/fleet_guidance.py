"""One guidance tick for the whole fleet, from telemetry to setpoints, without I/O.

The live service and the tlog replay both drive this, so a replay computes exactly what the
live run computed from the same telemetry. Per tick: which vehicles have fresh state (age of
position and heading within the telemetry timeout, mission time), their states extrapolated to
the tick with their own velocity, dt from each vehicle's own time_boot_ms, the target (stale
beyond its timeout: frozen where it was predicted to be, so the fleet loiters about it), one
batched guidance step, optionally the geofence clamp (``companion.geofence``), and per vehicle
the Setpoint or None.

With a geofence, the valid vehicles' ground velocity and climb rate demands are clamped to it
before the Setpoints are built: the Setpoint's east/north/up are the clamped values and its
heading is the ENU heading of the clamped velocity less the wind, atan2 of (v - W) (the guidance's
heading is air-relative: ground = airspeed * e^(i psi) + W; with no wind it is atan2(north,
east) of the clamped velocity). The turn rate is the guidance's
unless the clamp turned the heading by more than a degree; then it is recomputed as the
guidance's heading law without feed-forward, ``clip(K_psi wrap(psi_new - psi), +-omega_max)``.
The airspeed is left as is (the clamp keeps the ground speed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from companion import guidance_fast
from companion.adapters import Setpoint
from companion.geofence import FenceResult, Geofence
from companion.guidance import (
    GuidanceCommands,
    GuidanceInputs,
    GuidanceParams,
    GuidanceState,
    ObstacleSet,
    guidance_step,
)
from companion.guidance.safety import reason_names
from companion.targets import TargetEstimate, TargetState
from companion.telemetry import TelemetryState
from companion.tick_log import UNDER_NULL


@dataclass(frozen=True)
class TickResult:
    """What one tick computed."""

    t_s: float
    commands: GuidanceCommands
    setpoints: list[Setpoint | None]
    fresh: list[bool]
    state_age_s: list[float]
    target: TargetState
    target_stale: bool
    positions_m: np.ndarray
    headings_rad: np.ndarray
    altitudes_m: np.ndarray
    fence: FenceResult | None = None
    """The geofence clamp over all vehicles (None: no fence); meaningful where valid."""
    vehicle_targets: tuple[TargetState, ...] | None = None
    """Several groups: each vehicle's group target (``target`` is then the first group's)."""
    vehicle_target_stale: tuple[bool, ...] | None = None

    def target_of(self, i: int) -> TargetState:
        """The target vehicle ``i`` was guided about (its group's)."""
        return self.target if self.vehicle_targets is None else self.vehicle_targets[i]

    def target_stale_of(self, i: int) -> bool:
        return (self.target_stale if self.vehicle_target_stale is None
                else self.vehicle_target_stale[i])


@dataclass
class FleetGuidance:
    """The fleet's guidance memory between ticks (GuidanceState, last vehicle timestamps)."""

    params: GuidanceParams
    obstacles: ObstacleSet
    altitudes_m: list[float]
    telemetry_timeout_s: float
    target_timeout_s: float
    wind_m_s: tuple[float, float] = (0.0, 0.0)
    geofence: Geofence | None = None
    state: GuidanceState = field(init=False)
    _last_state_s: list[float | None] = field(init=False)
    backend: str = field(init=False)
    """"numba" or "numpy": the guidance step this fleet runs (guidance_fast.backend_for)."""
    _stale_target: TargetState | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        n = len(self.altitudes_m)
        self.state = GuidanceState.initial(n, self.obstacles.count)
        self._last_state_s = [None] * n
        # The compiled step where it runs these parameters (the same commands to 1e-9,
        # tests/test_guidance_backends.py; about a tenth of the numpy step's CPU for a few
        # vehicles), loaded from numba's cache here, before any control loop runs.
        self.backend = guidance_fast.backend_for(self.params)
        if self.backend == "numba":
            guidance_fast.warm_up()

    def set_obstacles(self, obstacles: ObstacleSet) -> None:
        """A new obstacle set (from the bus): per-obstacle memory starts afresh."""
        fresh = GuidanceState.initial(len(self.altitudes_m), obstacles.count)
        self.obstacles = obstacles
        self.state = replace(self.state, vortex_sense=fresh.vortex_sense) \
            if self.state.vortex_sense.shape != fresh.vortex_sense.shape else self.state

    def tick(self, t_s: float, now_s: float, time_scale: float,
             telemetry: list[TelemetryState], target: TargetEstimate,
             commandable: list[bool], wind_m_s: tuple[float, float] | None = None,
             timeouts_s: list[float] | None = None) -> TickResult:
        """One batched guidance step. ``commandable``: vehicles the companion may guide (not
        taken over, not ended); only fresh, commandable vehicles are live for phase spacing.
        ``timeouts_s``: per-vehicle staleness limits (default the telemetry timeout for all;
        distributed mode gives neighbours the bus's)."""
        n = len(telemetry)
        if n != len(self.altitudes_m) or len(commandable) != n:
            raise ValueError(f"tick for {n} vehicles, but the fleet has "
                             f"{len(self.altitudes_m)}")
        pos = np.zeros((n, 2))
        vel = np.zeros((n, 2))
        psi = np.zeros(n)
        h = np.zeros(n)
        dt = np.zeros(n)
        fresh: list[bool] = []
        ages: list[float] = []
        for i, tel in enumerate(telemetry):
            age = tel.state_age_s(now_s, time_scale)
            limit = self.telemetry_timeout_s if timeouts_s is None else timeouts_s[i]
            ok = age <= limit and tel.position is not None \
                and tel.heading_rad is not None
            fresh.append(ok)
            ages.append(age)
            if not ok or tel.position is None or tel.heading_rad is None:
                continue
            p = tel.position
            lead = max((now_s - p.arrival_s) * time_scale, 0.0)  # extrapolate to the tick
            pos[i] = (p.x_m + p.vx_m_s * lead, p.y_m + p.vy_m_s * lead)
            vel[i] = (p.vx_m_s, p.vy_m_s)
            psi[i] = tel.heading_rad
            h[i] = p.h_m + p.vz_m_s * lead
            # dt: between the vehicle times of the states guided (sample time + the lead it
            # was extrapolated by), not between samples: a tick without a new sample (loss,
            # jitter) still moves the state and the demand, and dt 0 there zeroed (12.5)'s
            # feed-forward, orbiting 13-17 m outside under 30 % loss or 100 ms delay.
            state_time = p.boot_s + lead
            last = self._last_state_s[i]
            dt[i] = 0.0 if last is None else max(state_time - last, 0.0)
            self._last_state_s[i] = state_time
        target_age = t_s - target.t_s
        target_stale = target_age > self.target_timeout_s
        if target_stale:
            # Loiter about where the target was predicted to be when it went stale.
            if self._stale_target is None:
                frozen = target.predicted(target.t_s + self.target_timeout_s)
                self._stale_target = TargetState(frozen.x_m, frozen.y_m, 0.0, 0.0)
            tgt = self._stale_target
        else:
            self._stale_target = None
            tgt = target.predicted(t_s)
        live = np.array([f and c for f, c in zip(fresh, commandable, strict=True)], dtype=bool)
        inputs = GuidanceInputs(
            t_s=t_s, position_m=pos, ground_velocity_m_s=vel, heading_rad=psi, altitude_m=h,
            altitude_target_m=np.array(self.altitudes_m, dtype=float), dt_s=dt, live=live,
            target_position_m=(tgt.x_m, tgt.y_m), target_velocity_m_s=(tgt.vx_m_s, tgt.vy_m_s),
            wind_m_s=self.wind_m_s if wind_m_s is None else wind_m_s)
        step = guidance_fast.guidance_step if self.backend == "numba" else guidance_step
        cmds, self.state = step(self.params, self.obstacles, self.state, inputs)
        ground_v = np.asarray(cmds.ground_velocity_m_s, dtype=float)
        climb = np.asarray(cmds.climb_rate_m_s, dtype=float)
        heading = np.asarray(cmds.heading_rad, dtype=float)
        turn = np.asarray(cmds.turn_rate_rad_s, dtype=float)
        fence: FenceResult | None = None
        if self.geofence is not None:
            # Placeholders of invalid vehicles are finite (the core guarantees it), so the
            # batch is clamped whole and only the valid rows are used.
            fence = self.geofence.clamp(pos, h, ground_v, climb)
            valid = np.asarray(cmds.valid, dtype=bool)
            ground_v = np.where(valid[:, None], fence.velocity_m_s, ground_v)
            climb = np.where(valid, fence.climb_rate_m_s, climb)
            changed = valid & (fence.clamped | fence.outside)
            wx, wy = inputs.wind_m_s
            new_heading = np.arctan2(ground_v[:, 1] - wy, ground_v[:, 0] - wx)
            turned = np.abs(np.angle(np.exp(1j * (new_heading - heading)))) > math.radians(1.0)
            heading = np.where(changed, new_heading, heading)
            law = np.clip(self.params.heading_gain_1_s * np.angle(np.exp(1j * (heading - psi))),
                          -self.params.turn_rate_max_rad_s, self.params.turn_rate_max_rad_s)
            turn = np.where(changed & turned, law, turn)
        setpoints: list[Setpoint | None] = []
        for i in range(n):
            if not cmds.valid[i]:
                setpoints.append(None)
                continue
            values = (float(ground_v[i, 0]), float(ground_v[i, 1]), float(climb[i]),
                      float(turn[i]), float(heading[i]), float(cmds.airspeed_m_s[i]))
            # The core guarantees finite outputs; never send anything else regardless.
            setpoints.append(Setpoint(*values, altitude_m=float(self.altitudes_m[i]))
                             if all(math.isfinite(v) for v in values) else None)
        return TickResult(t_s, cmds, setpoints, fresh, ages, tgt, target_stale, pos, psi, h,
                          fence)


@dataclass(frozen=True)
class GuidanceGroup:
    """One target group's guidance: its vehicles' indices in the fleet and its memory."""

    name: str
    indices: tuple[int, ...]
    guidance: FleetGuidance


class GroupedGuidance:
    """The fleet's guidance as several target groups, one FleetGuidance each (phase keeping
    within a group; obstacles shared). ``tick`` takes one target per group and merges the
    groups' results into one TickResult in the fleet's vehicle order. One group is the plain
    FleetGuidance tick (the vehicles after the group's, a bus's neighbours, pass through)."""

    def __init__(self, groups: list[GuidanceGroup]) -> None:
        if not groups:
            raise ValueError("no guidance groups")
        self.groups = groups
        self._n = sum(len(g.indices) for g in groups)
        self._index = [np.asarray(g.indices, dtype=np.intp) for g in groups]
        self._owner = np.empty(self._n, dtype=np.intp)
        for k, idx in enumerate(self._index):
            self._owner[idx] = k

    @property
    def params(self) -> GuidanceParams:
        return self.groups[0].guidance.params

    @params.setter
    def params(self, value: GuidanceParams) -> None:
        for g in self.groups:
            g.guidance.params = value

    @property
    def backend(self) -> str:
        return self.groups[0].guidance.backend

    @property
    def obstacles(self) -> ObstacleSet:
        """The obstacles every group shares."""
        return self.groups[0].guidance.obstacles

    def set_obstacles(self, obstacles: ObstacleSet) -> None:
        for g in self.groups:
            g.guidance.set_obstacles(obstacles)

    def group_of(self, i: int) -> str:
        return self.groups[int(self._owner[i])].name

    def tick(self, t_s: float, now_s: float, time_scale: float,
             telemetry: list[TelemetryState], targets: list[TargetEstimate],
             commandable: list[bool], wind_m_s: tuple[float, float] | None = None,
             timeouts_s: list[float] | None = None) -> TickResult:
        if len(targets) != len(self.groups):
            raise ValueError(f"{len(targets)} targets for {len(self.groups)} groups")
        if len(self.groups) == 1:
            return self.groups[0].guidance.tick(t_s, now_s, time_scale, telemetry, targets[0],
                                                commandable, wind_m_s, timeouts_s)
        n = len(telemetry)
        if n != self._n:
            raise ValueError(f"tick for {n} vehicles, but the groups have {self._n}")
        parts = []
        for g, idx, target in zip(self.groups, self._index, targets, strict=True):
            parts.append(g.guidance.tick(
                t_s, now_s, time_scale, [telemetry[i] for i in idx], target,
                [commandable[i] for i in idx], wind_m_s,
                None if timeouts_s is None else [timeouts_s[i] for i in idx]))
        return _merged(t_s, n, self._index, parts)


def _scatter(n: int, index: list[np.ndarray], arrays: list[np.ndarray]) -> np.ndarray:
    first = np.asarray(arrays[0])
    out = np.empty((n, *first.shape[1:]), dtype=first.dtype)
    for idx, a in zip(index, arrays, strict=True):
        out[idx] = a
    return out


def _merged(t_s: float, n: int, index: list[np.ndarray], parts: list[TickResult]
            ) -> TickResult:
    """The groups' results as one, in the fleet's vehicle order."""
    cmds = type(parts[0].commands)(**{
        f.name: _scatter(n, index, [getattr(p.commands, f.name) for p in parts])
        for f in fields(parts[0].commands)})

    order = [int(i) for idx in index for i in idx]

    def each(get: Any) -> list[Any]:
        """Per-vehicle lists of the groups, in the fleet's order."""
        out: list[Any] = [None] * n
        for i, v in zip(order, (v for p in parts for v in get(p)), strict=True):
            out[i] = v
        return out

    def per_group(get: Any) -> tuple[Any, ...]:
        """One value per group, repeated for each of its vehicles."""
        out: list[Any] = [None] * n
        for idx, p in zip(index, parts, strict=True):
            value = get(p)
            for i in idx:
                out[int(i)] = value
        return tuple(out)

    fence: FenceResult | None = None
    if parts[0].fence is not None:
        fence = type(parts[0].fence)(**{
            f.name: _scatter(n, index, [getattr(p.fence, f.name) for p in parts])
            for f in fields(parts[0].fence)})
    return TickResult(
        t_s, cmds, each(lambda p: p.setpoints), each(lambda p: p.fresh),
        each(lambda p: p.state_age_s), parts[0].target, any(p.target_stale for p in parts),
        _scatter(n, index, [p.positions_m for p in parts]),
        _scatter(n, index, [p.headings_rad for p in parts]),
        _scatter(n, index, [p.altitudes_m for p in parts]), fence,
        per_group(lambda p: p.target), per_group(lambda p: p.target_stale))


def tick_record(result: TickResult, i: int, name: str) -> dict[str, Any]:
    """The JSONL fields of one vehicle at one tick that the guidance determines."""
    c = result.commands
    tgt = result.target_of(i)
    r = 4

    def f(x: float) -> float | None:
        return round(float(x), r) if math.isfinite(float(x)) else None

    out: dict[str, Any] = {
        "state": None if not result.fresh[i] else {
            "x_m": f(result.positions_m[i, 0]), "y_m": f(result.positions_m[i, 1]),
            "h_m": f(result.altitudes_m[i]), "psi_rad": f(result.headings_rad[i])},
        "state_age_s": f(result.state_age_s[i]),
        "target": {"x_m": f(tgt.x_m), "y_m": f(tgt.y_m),
                   "vx_m_s": f(tgt.vx_m_s), "vy_m_s": f(tgt.vy_m_s)},
        "phase_rad": f(c.phase_rad[i]), "range_m": f(c.range_m[i]),
        "phase_error_rad": f(c.phase_error_rad[i]),
        "desired_heading_rad": f(c.heading_rad[i]), "airspeed_m_s": f(c.airspeed_m_s[i]),
        "turn_rate_rad_s": f(c.turn_rate_rad_s[i]), "climb_rate_m_s": f(c.climb_rate_m_s[i]),
        "flags": {"emergency": bool(c.emergency[i]), "stagnation": bool(c.stagnation[i]),
                  "target_guard": bool(c.target_guard[i]),
                  "obstacles_active": int(c.obstacles_active[i]),
                  "safety_override": bool(c.safety_override[i]),
                  "infeasible": bool(c.infeasible[i]),
                  "infeasible_reasons": reason_names(int(c.infeasible_reason[i]))},
        "field_speed_m_s": f(c.field_speed_m_s[i]),
        "vehicle": name,
    }
    fence = result.fence
    if fence is not None:
        out["fence"] = {"clamped": bool(fence.clamped[i]), "outside": bool(fence.outside[i]),
                        "alt_clamped": bool(fence.alt_clamped[i]),
                        "alt_outside": bool(fence.alt_outside[i]),
                        "distance_m": f(fence.distance_m[i])}
    return out


def _rounded(values: Any, n: int) -> list[float | None]:
    """tick_record's ``round(x, 4)`` (None if not finite) of the first n values, vectorised:
    Python's round costs ~1.5 us a value, 17 columns of them most of a v2 line's cost.

    rint(x 1e4) / 1e4 is Python's result wherever x 1e4 is not within rounding error of a
    half (the division is correctly rounded, as is Python's decimal round trip); those few
    values, and the non-finite ones, take Python's round itself, so the two are equal."""
    a = np.asarray(values, float)[:n]
    y = a * 1e4
    with np.errstate(invalid="ignore"):
        frac = y - np.floor(y)
        odd = ~np.isfinite(y) | (np.abs(frac - 0.5) <= 1e-9 * np.maximum(1.0, np.abs(y)))
    out: list[float | None] = (np.rint(y) / 1e4).tolist()
    for i in np.flatnonzero(odd).tolist():
        x = float(a[i])
        out[i] = round(x, 4) if math.isfinite(x) else None
    return out


def tick_columns(result: TickResult, n: int) -> tuple[dict[str, list[Any]], dict[str, list[int]]]:
    """:func:`tick_record`'s fields of the first ``n`` vehicles as columns (for
    ``companion.tick_log.columns_line``: what a v2 line holds, without a dict per vehicle)
    and the vehicles whose ``state`` is null. ``tests/test_tick_log.py`` holds them equal."""
    c = result.commands
    fresh = result.fresh[:n]
    stale = [i for i, ok in enumerate(fresh) if not ok]

    def state(values: Any) -> list[Any]:
        col: list[Any] = _rounded(values, n)
        for i in stale:
            col[i] = UNDER_NULL
        return col

    if result.vehicle_targets is None:
        targets = [result.target] * n
    else:
        targets = list(result.vehicle_targets[:n])
    reasons: dict[int, list[str]] = {}
    cols: dict[str, list[Any]] = {
        "state.x_m": state(result.positions_m[:n, 0]),
        "state.y_m": state(result.positions_m[:n, 1]),
        "state.h_m": state(result.altitudes_m), "state.psi_rad": state(result.headings_rad),
        "state_age_s": _rounded(result.state_age_s, n),
        "target.x_m": _rounded([t.x_m for t in targets], n),
        "target.y_m": _rounded([t.y_m for t in targets], n),
        "target.vx_m_s": _rounded([t.vx_m_s for t in targets], n),
        "target.vy_m_s": _rounded([t.vy_m_s for t in targets], n),
        "phase_rad": _rounded(c.phase_rad, n), "range_m": _rounded(c.range_m, n),
        "phase_error_rad": _rounded(c.phase_error_rad, n),
        "desired_heading_rad": _rounded(c.heading_rad, n),
        "airspeed_m_s": _rounded(c.airspeed_m_s, n),
        "turn_rate_rad_s": _rounded(c.turn_rate_rad_s, n),
        "climb_rate_m_s": _rounded(c.climb_rate_m_s, n),
        "flags.emergency": np.asarray(c.emergency[:n], bool).tolist(),
        "flags.stagnation": np.asarray(c.stagnation[:n], bool).tolist(),
        "flags.target_guard": np.asarray(c.target_guard[:n], bool).tolist(),
        "flags.obstacles_active": np.asarray(c.obstacles_active[:n], int).tolist(),
        "flags.safety_override": np.asarray(c.safety_override[:n], bool).tolist(),
        "flags.infeasible": np.asarray(c.infeasible[:n], bool).tolist(),
        "flags.infeasible_reasons": [
            reasons[code] if code in reasons else reasons.setdefault(code, reason_names(code))
            for code in np.asarray(c.infeasible_reason[:n], int).tolist()],
        "field_speed_m_s": _rounded(c.field_speed_m_s, n),
    }
    fence = result.fence
    if fence is not None:
        cols |= {"fence.clamped": np.asarray(fence.clamped[:n], bool).tolist(),
                 "fence.outside": np.asarray(fence.outside[:n], bool).tolist(),
                 "fence.alt_clamped": np.asarray(fence.alt_clamped[:n], bool).tolist(),
                 "fence.alt_outside": np.asarray(fence.alt_outside[:n], bool).tolist(),
                 "fence.distance_m": _rounded(fence.distance_m, n)}
    return cols, ({"state": stale} if stale else {})
