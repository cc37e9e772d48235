"""Run metrics (the ``metrics.json`` contract).

Contract (docs/architecture.md, "Files a run writes"). Layout::

    {"vehicles": {name: {"settle_time_s", "final_range_error_m", "min_clearance_m",
                         "max_turn_rate_rad_s"}},
     "fleet": {"phase_gap_deg": {"min", "max"}, "phase_gap_error_deg_max",
               "phase_gap_desired_deg", "phase_settle_time_s", "min_vehicle_separation_m"},
     "criteria": {"range_tolerance_m", "phase_tolerance_deg", "window_s",
                  "standoff_radius_m", "phase_spacing_deg", "window_start_s", "window_end_s"}}

Values that do not exist (never settled, no obstacles, fewer than two vehicles) are ``None``.

Per-vehicle metrics use that vehicle's own samples; fleet metrics use the common time grid
of companion.analysis.fleet_grid.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.analysis.fleet_grid import (
    FleetGrid,
    fleet_grid,
    phase_gaps,
    phase_spacing_deg,
)
from companion.analysis.trajectory import Trajectory
from companion.guidance.arrays import BoolArray, FloatArray
from companion.guidance.geometry import circle_polygon
from companion.guidance.obstacles import Obstacle

RANGE_TOLERANCE_M = 15.0
PHASE_TOLERANCE_DEG = 20.0
WINDOW_S = 100.0
_CHUNK_POINTS = 16384
"""Points per signed-distance call: bounds the (points x vertices) temporaries."""


# -- obstacles -------------------------------------------------------------------------------

def obstacle_resolved(ob: Obstacle) -> dict[str, Any]:
    """An obstacle as the resolved-scenario contract gives it (polygon at t = 0)."""
    out: dict[str, Any] = {"id": ob.id, "kind": ob.kind,
                           "velocity_m_s": list(ob.velocity_m_s)}
    if ob.kind == "circle":
        c = complex(*ob.points_m[0])
        poly = circle_polygon(c, ob.radius_m, 64)
        out["polygon_m"] = [[float(p.real), float(p.imag)] for p in poly]
        out["center_m"] = [c.real, c.imag]
        out["radius_m"] = ob.radius_m
    else:
        out["polygon_m"] = [list(p) for p in ob.points_m]
    return out


def obstacles_from_resolved(resolved: Mapping[str, Any]) -> list[Obstacle]:
    """The obstacles of ``scenario.resolved.json`` as guidance ``Obstacle`` objects (t = 0)."""
    out: list[Obstacle] = []
    for k, spec in enumerate(resolved.get("obstacles") or []):
        ob_id = str(spec.get("id", f"obstacle{k}"))
        kind = spec.get("kind")
        velocity = tuple(float(v) for v in spec.get("velocity_m_s", (0.0, 0.0)))
        if len(velocity) != 2:
            raise ValueError(f"obstacle {ob_id!r}: velocity_m_s must be [vx, vy]")
        vel = (velocity[0], velocity[1])
        if kind == "circle":
            cx, cy = (float(c) for c in spec["center_m"])
            out.append(Obstacle(ob_id, "circle", ((cx, cy),), float(spec["radius_m"]), vel))
        elif kind in ("wall", "polygon"):
            pts = tuple((float(p[0]), float(p[1])) for p in spec["polygon_m"])
            out.append(Obstacle(ob_id, kind, pts, 0.0, vel))
        else:
            raise ValueError(f"obstacle {ob_id!r}: unknown kind {kind!r}")
    return out


def clearance_m(obstacles: list[Obstacle], x_m: FloatArray, y_m: FloatArray,
                t_s: FloatArray) -> FloatArray:
    """Per point, the smallest signed distance to any obstacle at that point's own time.

    Obstacles move rigidly, so the distance to obstacle j at time t equals the distance from
    p - v_j t to obstacle j at t = 0: one vectorised call per obstacle, whatever the times.
    Returns +inf everywhere when there are no obstacles.
    """
    p = x_m + 1j * y_m
    best = np.full(p.shape[0], np.inf)
    for ob in obstacles:
        q = p - ob.velocity * t_s if ob.velocity != 0 else p
        for start in range(0, q.shape[0], _CHUNK_POINTS):
            sl = slice(start, start + _CHUNK_POINTS)
            best[sl] = np.minimum(best[sl], ob.signed_distance_m(q[sl], 0.0))
    return best


def _bound_circle(ob: Obstacle) -> tuple[complex, float]:
    """A centre and radius whose disc contains the obstacle at t = 0."""
    v = ob.vertices(0.0)
    if ob.kind == "circle":
        return complex(v[0]), ob.radius_m
    center = complex(np.mean(v))
    return center, float(np.max(np.abs(v - center)))


def min_clearance_m(obstacles: list[Obstacle], x_m: FloatArray, y_m: FloatArray,
                    t_s: FloatArray) -> float:
    """min over points of ``clearance_m``, evaluating exact distances only where they matter.

    With c, R the obstacle's bounding disc and d = |p - c|, the signed distance lies in
    [d - R, d + R]; points whose lower bound exceeds a known exact value cannot hold the
    minimum, so most of an orbit is skipped for obstacles it never comes near.
    """
    best = math.inf
    if x_m.shape[0] == 0:
        return best
    p = x_m + 1j * y_m
    for ob in obstacles:
        q = p - ob.velocity * t_s if ob.velocity != 0 else p
        center, bound_m = _bound_circle(ob)
        lower = np.abs(q - center) - bound_m
        k = int(np.argmin(lower))
        cap = min(best, float(ob.signed_distance_m(q[k:k + 1], 0.0)[0]))
        candidates = q[lower <= cap]
        if candidates.size:
            cap = min(cap, float(clearance_m([ob], candidates.real, candidates.imag,
                                             np.zeros(candidates.shape[0])).min()))
        best = min(best, cap)
        if ob.kind == "wall":
            best = min(best, _wall_crossing_m(ob, q))
    return best


def _cross(a: NDArray[np.complex128], b: NDArray[np.complex128]) -> FloatArray:
    return (a.real * b.imag - a.imag * b.real).astype(np.float64)


def _wall_crossing_m(ob: Obstacle, q: NDArray[np.complex128]) -> float:
    """A wall has no inside: a path that goes through it between two samples never comes
    near it at a sample (at 10 Hz and 20 m/s the samples are 2 m apart). Such a crossing is a
    hit: minus the nearer sample's distance to the wall (inf when the path never crosses)."""
    if q.shape[0] < 2:
        return math.inf
    a, b = q[:-1], q[1:]
    v = ob.vertices(0.0)
    center, bound_m = _bound_circle(ob)
    near = np.minimum(np.abs(a - center), np.abs(b - center)) - bound_m <= np.abs(b - a)
    if not near.any():
        return math.inf
    a, b = a[near], b[near]
    hit = np.zeros(a.shape[0], dtype=bool)
    for c, d in itertools.pairwise(v):
        s1 = _cross(b - a, np.full_like(a, c) - a)
        s2 = _cross(b - a, np.full_like(a, d) - a)
        s3 = _cross(np.full_like(a, d - c), a - c)
        s4 = _cross(np.full_like(a, d - c), b - c)
        hit |= (s1 * s2 < 0) & (s3 * s4 < 0)
    if not hit.any():
        return math.inf
    dist = np.minimum(np.abs(ob.signed_distance_m(a[hit], 0.0)),
                      np.abs(ob.signed_distance_m(b[hit], 0.0)))
    return -float(dist.min())


# -- metrics ---------------------------------------------------------------------------------

def _settle_time_s(t_s: FloatArray, ok: BoolArray) -> float | None:
    """First time after which ``ok`` holds to the end; None if it does not hold at the end."""
    if t_s.shape[0] == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(t_s[0] if bad.size == 0 else t_s[bad[-1] + 1])


def _opt(value: float) -> float | None:
    """JSON-safe: NaN and infinities (no data) become None."""
    return float(value) if math.isfinite(value) else None


def compute_metrics(traj: Trajectory, resolved: Mapping[str, Any], *,
                    range_tol_m: float = RANGE_TOLERANCE_M,
                    phase_tol_deg: float = PHASE_TOLERANCE_DEG,
                    window_s: float = WINDOW_S,
                    grid_period_s: float | None = None) -> dict[str, Any]:
    """The metrics.json content for a run (layout in the module docstring)."""
    standoff_m = float(resolved["standoff_radius_m"])
    spacing_deg = phase_spacing_deg(resolved)
    obstacles = obstacles_from_resolved(resolved)
    t_end = float(traj.t_s.max()) if len(traj) else 0.0
    window_start = t_end - window_s

    names, code = traj.vehicle_codes()
    range_err = np.abs(np.hypot(traj.x_m - traj.target_x_m, traj.y_m - traj.target_y_m)
                       - standoff_m)
    vehicles: dict[str, dict[str, float | None]] = {}
    for i, name in enumerate(names):
        idx = np.flatnonzero(code == i)
        idx = idx[np.argsort(traj.t_s[idx], kind="stable")]
        t = traj.t_s[idx]
        err = range_err[idx]
        has_range = np.isfinite(err)
        in_window = has_range & (t >= window_start)
        vehicles[name] = {
            "settle_time_s": _settle_time_s(t[has_range], err[has_range] <= range_tol_m),
            "final_range_error_m": _opt(float(np.max(err[in_window]))) if in_window.any()
            else None,
            "min_clearance_m": _opt(min_clearance_m(obstacles, traj.x_m[idx], traj.y_m[idx],
                                                    traj.t_s[idx])) if obstacles else None,
            "max_turn_rate_rad_s": _opt(float(np.nanmax(np.abs(traj.turn_rate_rad_s[idx]),
                                                        initial=-np.inf))),
        }

    grid = fleet_grid(traj, grid_period_s)
    gaps = phase_gaps(grid, spacing_deg)
    spaced = gaps.count >= 2
    last = spaced & (gaps.t_s >= window_start)
    # With fewer than two vehicles there is nothing to space: such times do not unsettle.
    phase_ok = ~spaced | (gaps.error_deg <= phase_tol_deg)
    end_desired = (gaps.desired_deg[-1][np.isfinite(gaps.desired_deg[-1])].tolist()
                   if spaced.any() and spaced[-1] else None)
    fleet: dict[str, Any] = {
        "phase_gap_deg": {
            "min": float(np.nanmin(gaps.gaps_deg[last])) if last.any() else None,
            "max": float(np.nanmax(gaps.gaps_deg[last])) if last.any() else None,
        },
        "phase_gap_error_deg_max": float(np.max(gaps.error_deg[last])) if last.any()
        else None,
        "phase_gap_desired_deg": end_desired,
        "phase_settle_time_s": _settle_time_s(gaps.t_s, phase_ok) if spaced.any() else None,
        "min_vehicle_separation_m": _min_separation_m(grid),
    }
    criteria = {
        "range_tolerance_m": range_tol_m,
        "phase_tolerance_deg": phase_tol_deg,
        "window_s": window_s,
        "window_start_s": window_start,
        "window_end_s": t_end,
        "standoff_radius_m": standoff_m,
        "phase_spacing_deg": "auto" if spacing_deg is None else spacing_deg,
    }
    return {"vehicles": vehicles, "fleet": fleet, "criteria": criteria}


def _min_separation_m(grid: FleetGrid) -> float | None:
    """Smallest horizontal distance between two vehicles present at the same grid time."""
    best = math.inf
    n = len(grid.vehicles)
    for i in range(n):
        for j in range(i + 1, n):
            both = grid.present[i] & grid.present[j]
            if both.any():
                d = np.hypot(grid.x_m[i, both] - grid.x_m[j, both],
                             grid.y_m[i, both] - grid.y_m[j, both])
                best = min(best, float(d.min()))
    return _opt(best)


def metrics_pass(metrics: Mapping[str, Any], *, settle_time_max_s: float = 300.0,
                 phase_tol_deg: float = PHASE_TOLERANCE_DEG,
                 turn_rate_max: float = 0.2) -> list[str]:
    """Failures of the acceptance criteria, human-readable; empty when the run passes.

    Every vehicle settles within ``settle_time_max_s``, neighbour gaps stay within the desired
    spacing +- ``phase_tol_deg`` over the metrics window, clearance stays > 0 and the turn rate
    within ``turn_rate_max`` (rad/s). A fleet of two or more with fewer than two vehicles
    left in the window fails: it no longer shows phase keeping.
    """
    failures: list[str] = []
    vehicles: Mapping[str, Mapping[str, Any]] = metrics["vehicles"]
    if not vehicles:
        failures.append("run: no vehicle samples")
    for name, m in vehicles.items():
        settle = m.get("settle_time_s")
        if settle is None:
            failures.append(f"{name}: range never settled within tolerance")
        elif settle > settle_time_max_s:
            failures.append(f"{name}: settle time {settle:.1f} s > {settle_time_max_s:g} s")
        clearance = m.get("min_clearance_m")
        if clearance is not None and not clearance > 0:
            failures.append(f"{name}: min clearance {clearance:.2f} m <= 0 (hit an obstacle)")
        turn = m.get("max_turn_rate_rad_s")
        if turn is not None and turn > turn_rate_max + 1e-9:
            failures.append(f"{name}: max turn rate {turn:.4f} rad/s > {turn_rate_max:g}")
    fleet: Mapping[str, Any] = metrics["fleet"]
    error = fleet.get("phase_gap_error_deg_max")
    if len(vehicles) >= 2:
        gap = fleet.get("phase_gap_deg") or {}
        if error is None:
            failures.append("fleet: no phase gaps in the final window")
        elif error > phase_tol_deg:
            failures.append(
                f"fleet: phase gaps {gap.get('min', float('nan')):.1f}-"
                f"{gap.get('max', float('nan')):.1f} deg, up to {error:.1f} deg from the "
                f"desired {fleet.get('phase_gap_desired_deg')} (tolerance {phase_tol_deg:g})")
    return failures


def write_metrics_json(metrics: Mapping[str, Any], path: str | Path) -> Path:
    """Write metrics.json (strict JSON: no NaN)."""
    path = Path(path)
    path.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path
