"""The fleet time grid the fleet metrics are computed on, and the phase gaps on it.

Every stub samples on its own clock, so fleet metrics (which need all vehicles at one time)
use a common grid: each vehicle's x, y and target are interpolated onto it, and a vehicle
takes part at a grid time only if it has a sample within ``hold_s`` (HOLD_S) of it, so a
vehicle killed mid-run drops out and the others' gaps are judged alone (against 360/n_remaining
when spacing is "auto").
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.analysis.trajectory import Trajectory
from companion.guidance.arrays import BoolArray, FloatArray, IntArray
from companion.guidance.phase_keeping import neighbour_gaps_rad, sort_rows

HOLD_S = 1.0
"""A vehicle counts as present at a grid time within this long of one of its samples."""


def _median_period_s(t_s: FloatArray) -> float | None:
    dt = np.diff(t_s)
    dt = dt[dt > 0]
    return float(np.median(dt)) if dt.size else None


def _interp_linear(t_grid: FloatArray, t: FloatArray, v: FloatArray) -> FloatArray:
    """np.interp, but extrapolating linearly (not holding) beyond the ends."""
    out: FloatArray = np.interp(t_grid, t, v)
    if t.shape[0] >= 2:
        for sel, (i0, i1) in ((t_grid < t[0], (0, 1)), (t_grid > t[-1], (-2, -1))):
            if np.any(sel) and t[i1] > t[i0]:
                slope = (v[i1] - v[i0]) / (t[i1] - t[i0])
                ref_t, ref_v = (t[0], v[0]) if i0 == 0 else (t[-1], v[-1])
                out[sel] = ref_v + slope * (t_grid[sel] - ref_t)
    return out


@dataclass(frozen=True, eq=False)
class FleetGrid:
    """All vehicles on one time grid. 2-D arrays are (vehicles, grid times)."""

    t_s: FloatArray
    vehicles: tuple[str, ...]
    x_m: FloatArray
    y_m: FloatArray
    target_x_m: FloatArray
    target_y_m: FloatArray
    present: BoolArray
    """Vehicle has a sample within the hold time of the grid time (and is interpolated)."""

    @property
    def phase_rad(self) -> FloatArray:
        """Phase about the target, atan2(y - y_t, x - x_t); NaN where absent or no target."""
        out: FloatArray = np.arctan2(self.y_m - self.target_y_m, self.x_m - self.target_x_m)
        valid = self.present & np.isfinite(out)
        return np.where(valid, out, np.nan)


# One grid per (trajectory, period, hold) and one set of gaps per (grid, spacing): the run's
# metrics and the sweep's measures ask for the same ones (their arrays are read-only).
_grids: weakref.WeakKeyDictionary[Trajectory, dict[tuple[float | None, float], FleetGrid]] = (
    weakref.WeakKeyDictionary())
_gaps: weakref.WeakKeyDictionary[FleetGrid, dict[float | None, PhaseGaps]] = (
    weakref.WeakKeyDictionary())


def _read_only(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.setflags(write=False)


def fleet_grid(traj: Trajectory, period_s: float | None = None,
               hold_s: float = HOLD_S) -> FleetGrid:
    """Interpolate every vehicle onto a common grid (computed once per trajectory, period and
    hold: later calls return the same read-only grid).

    The grid spans the union of the vehicles' time spans at ``period_s`` (default: the median
    sample period). Angles are not interpolated: the phase comes from interpolated x, y.
    """
    cache = _grids.setdefault(traj, {})
    key = (period_s, hold_s)
    grid = cache.get(key)
    if grid is None:
        grid = cache[key] = _fleet_grid(traj, period_s, hold_s)
        _read_only(grid.t_s, grid.x_m, grid.y_m, grid.target_x_m, grid.target_y_m,
                   grid.present)
    return grid


def _fleet_grid(traj: Trajectory, period_s: float | None, hold_s: float) -> FleetGrid:
    names = traj.vehicles()
    per_vehicle = [traj.for_vehicle(name) for name in names]
    if len(traj) == 0:
        empty = np.zeros((0, 0))
        return FleetGrid(np.zeros(0), (), empty, empty, empty, empty,
                         np.zeros((0, 0), dtype=bool))
    own_periods = [_median_period_s(v.t_s) for v in per_vehicle]
    periods = [p for p in own_periods if p is not None]
    if period_s is None:
        period_s = float(np.median(periods)) if periods else 1.0
    if not period_s > 0:
        raise ValueError(f"grid period must be > 0, got {period_s}")
    t0, t1 = float(traj.t_s.min()), float(traj.t_s.max())
    count = math.floor((t1 - t0) / period_s + 1e-6) + 1
    t_grid: FloatArray = t0 + period_s * np.arange(count, dtype=np.float64)
    n = len(names)
    x = np.full((n, count), np.nan)
    y = np.full((n, count), np.nan)
    tx = np.full((n, count), np.nan)
    ty = np.full((n, count), np.nan)
    present = np.zeros((n, count), dtype=bool)
    last_t: FloatArray | None = None
    for i, v in enumerate(per_vehicle):
        t = v.t_s
        if last_t is not None and np.array_equal(t, last_t):
            # The same sample times as the vehicle before (the simulator's vehicles all
            # sample at every step): the same presence.
            present[i] = present[i - 1]
        else:
            # A vehicle sampled slower than the hold time must not look absent between
            # samples.
            own = own_periods[i]
            hold = max(hold_s, 1.5 * own) if own is not None else hold_s
            k = np.searchsorted(t, t_grid)
            before = np.abs(t_grid - t[np.clip(k - 1, 0, t.shape[0] - 1)])
            after = np.abs(t[np.clip(k, 0, t.shape[0] - 1)] - t_grid)
            present[i] = np.minimum(before, after) <= hold
        last_t = t
        x[i] = _interp_linear(t_grid, t, v.x_m)
        y[i] = _interp_linear(t_grid, t, v.y_m)
        has_target = np.isfinite(v.target_x_m) & np.isfinite(v.target_y_m)
        if has_target.all():  # (no copies)
            tx[i] = _interp_linear(t_grid, t, v.target_x_m)
            ty[i] = _interp_linear(t_grid, t, v.target_y_m)
        elif np.any(has_target):
            tt = t[has_target]
            tx[i] = _interp_linear(t_grid, tt, v.target_x_m[has_target])
            ty[i] = _interp_linear(t_grid, tt, v.target_y_m[has_target])
    x[~present] = np.nan
    y[~present] = np.nan
    return FleetGrid(t_grid, tuple(names), x, y, tx, ty, present)


def sub_grid(grid: FleetGrid, names: Sequence[str]) -> FleetGrid:
    """The rows of ``grid`` of these vehicles (a target group's), in the grid's order."""
    wanted = set(names)
    rows = [i for i, v in enumerate(grid.vehicles) if v in wanted]
    return FleetGrid(grid.t_s, tuple(grid.vehicles[i] for i in rows), grid.x_m[rows],
                     grid.y_m[rows], grid.target_x_m[rows], grid.target_y_m[rows],
                     grid.present[rows])


def phase_spacing_deg(resolved: Mapping[str, Any]) -> float | None:
    """The configured neighbour spacing (degrees), or None for "auto" (360 / n)."""
    spacing = resolved.get("phase_spacing_deg", "auto")
    if spacing is None or (isinstance(spacing, str) and spacing.strip().lower() == "auto"):
        return None
    return float(spacing)


def desired_gaps_deg(spacing_deg: float | None, count: int) -> FloatArray:
    """Desired neighbour gaps, sorted ascending, for ``count`` vehicles.

    Even spacing (auto, or spacing * n = 360) is n equal gaps; otherwise a chain formation:
    n - 1 gaps of ``spacing_deg`` and the rest of the circle.
    """
    if count < 2:
        return np.full(max(count, 0), 360.0)
    if spacing_deg is None or math.isclose(spacing_deg * count, 360.0, rel_tol=1e-9):
        return np.full(count, 360.0 / count)
    gaps = np.array([spacing_deg] * (count - 1) + [360.0 - (count - 1) * spacing_deg])
    return np.sort(gaps)


@dataclass(frozen=True, eq=False)
class PhaseGaps:
    """Neighbour phase gaps on the fleet grid. 2-D arrays are (grid times, max vehicles),
    sorted ascending per row and NaN-padded where fewer vehicles take part."""

    t_s: FloatArray
    count: IntArray
    """Vehicles with a phase at each grid time."""
    gaps_deg: FloatArray
    desired_deg: FloatArray
    error_deg: FloatArray
    """max |sorted gap - sorted desired gap| per grid time; NaN with fewer than 2 vehicles."""


def phase_gaps(grid: FleetGrid, spacing_deg: float | None) -> PhaseGaps:
    """Gaps between neighbouring phases sorted around the circle, at every grid time
    (computed once per grid and spacing: later calls return the same read-only arrays)."""
    cache = _gaps.setdefault(grid, {})
    gaps = cache.get(spacing_deg)
    if gaps is None:
        gaps = cache[spacing_deg] = _phase_gaps(grid, spacing_deg)
        _read_only(gaps.t_s, gaps.count, gaps.gaps_deg, gaps.desired_deg, gaps.error_deg)
    return gaps


def _phase_gaps(grid: FleetGrid, spacing_deg: float | None) -> PhaseGaps:
    phase = grid.phase_rad  # (n, m)
    n, m = phase.shape
    valid = np.isfinite(phase)
    count = valid.sum(axis=0).astype(np.intp)
    gaps = np.full((m, n), np.nan)
    desired = np.full((m, n), np.nan)
    error = np.full(m, np.nan)
    if m == 0 or n == 0:
        return PhaseGaps(grid.t_s, count, gaps, desired, error)
    # Grid times share few presence patterns: handle each pattern's times as one block.
    if valid.all():  # the usual case: one pattern (np.unique's sort costs more than the rest)
        patterns, which = np.ones((1, n), dtype=bool), np.zeros(m, dtype=np.intp)
    else:
        patterns, which = np.unique(valid.T, axis=0, return_inverse=True)
        which = which.reshape(-1)
    for p_idx, pattern in enumerate(patterns):
        k = int(pattern.sum())
        if k < 2:
            continue
        # (one pattern: every time, as a slice rather than an index array: no copies)
        cols = slice(None) if len(patterns) == 1 else np.flatnonzero(which == p_idx)
        block = phase[pattern][:, cols].T  # (times, k)
        # neighbour_gaps_rad works along the last axis: every time of the block in one call.
        g = np.degrees(sort_rows(neighbour_gaps_rad(block)))
        d = desired_gaps_deg(spacing_deg, k)
        gaps[cols, :k] = g
        desired[cols, :k] = d
        error[cols] = np.max(np.abs(g - d[None, :]), axis=1)
    return PhaseGaps(grid.t_s, count, gaps, desired, error)
