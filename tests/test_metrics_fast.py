"""The fast paths of a run's metrics give what the plain computations give, exactly.

compute_metrics and the sweep's measures take shortcuts: per-vehicle rows as strided slices
for the simulator's interleaved layout, the fleet grid and phase gaps computed once per
trajectory, clearance bounded by each obstacle's disc over runs of samples, a sorting network
for short rows. Each is compared here with a reference written the plain way (every sample's
exact distance, np.unique, np.sort), on layouts that take the fast path and on ones that do
not (rows shuffled).
"""

from __future__ import annotations

import math
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.analysis.clearance import (
    _wall_crossing_m,
    clearance_below,
    clearance_m,
    min_clearance_m,
    obstacle_resolved,
    obstacles_from_resolved,
)
from companion.analysis.fleet_grid import fleet_grid, phase_gaps
from companion.analysis.metrics import compute_metrics
from companion.analysis.trajectory import Trajectory
from companion.guidance.obstacles import Obstacle
from companion.guidance.phase_keeping import sort_rows

ROOT = Path(__file__).resolve().parents[1]


# -- the references ----------------------------------------------------------------------------

def reference_min_clearance_m(obstacles: list[Obstacle], x: np.ndarray, y: np.ndarray,
                              t: np.ndarray) -> float:
    """Every sample's exact distance, and every step of the path tested against each wall."""
    best = float(clearance_m(obstacles, x, y, t).min()) if x.size else math.inf
    p = x + 1j * y
    for ob in obstacles:
        if ob.kind == "wall" and p.size >= 2:
            q = p - ob.velocity * t if ob.velocity != 0 else p
            best = min(best, _wall_crossing_m(ob, q[:-1], q[1:]))
    return best


def reference_codes(traj: Trajectory) -> tuple[list[str], np.ndarray]:
    names, first, inverse = np.unique(traj.vehicle, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.shape[0])
    return [str(names[i]) for i in order], rank[inverse.reshape(-1)]


def reference_rows(traj: Trajectory, name: str) -> np.ndarray:
    idx = np.flatnonzero(traj.vehicle == name)
    return idx[np.argsort(traj.t_s[idx], kind="stable")]


# -- runs --------------------------------------------------------------------------------------

OBSTACLES = [
    Obstacle("wall", "wall", ((-150.0, 380.0), (40.0, 380.0)), 0.0, (0.0, 0.0)),
    Obstacle("square", "polygon", ((-20.0, 20.0), (60.0, 20.0), (60.0, 100.0), (-20.0, 100.0)),
             0.0, (0.0, 0.0)),
    Obstacle("mover", "polygon", ((300.0, -60.0), (380.0, -60.0), (380.0, 20.0),
                                  (300.0, 20.0)), 0.0, (0.0, 5.0)),
    Obstacle("disc", "circle", ((-300.0, 200.0),), 40.0, (0.0, 0.0)),
    Obstacle("drifting wall", "wall", ((200.0, 600.0), (200.0, 800.0)), 0.0, (-3.0, 0.0)),
]


def interleaved_run(seed: int, vehicles: int = 3, steps: int = 6000,
                    dt_s: float = 0.02) -> Trajectory:
    """Vehicles wandering through the obstacles (through the walls, into the square), rows
    interleaved in time order like the simulator's."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * dt_s
    heading = np.cumsum(rng.normal(0.0, 0.05, (steps, vehicles)), axis=0) + \
        rng.uniform(0, 2 * np.pi, vehicles)
    x = np.cumsum(20.0 * dt_s * np.cos(heading), axis=0) + rng.uniform(-200, 200, vehicles)
    y = np.cumsum(20.0 * dt_s * np.sin(heading), axis=0) + rng.uniform(-100, 500, vehicles)
    tx, ty = -100.0 + 0.0 * t, 10.0 * t
    names = np.array([f"uav{i + 1}" for i in range(vehicles)], dtype=object)
    return Trajectory.from_columns(
        t_s=np.repeat(t, vehicles), vehicle=np.tile(names, steps), x_m=x.ravel(),
        y_m=y.ravel(), h_m=np.full(x.size, 100.0), psi_rad=heading.ravel(),
        airspeed_m_s=np.full(x.size, 20.0),
        turn_rate_rad_s=rng.normal(0.0, 0.1, x.size),
        target_x_m=np.repeat(tx, vehicles), target_y_m=np.repeat(ty, vehicles))


def shuffled(traj: Trajectory, seed: int) -> Trajectory:
    order = np.random.default_rng(seed).permutation(len(traj))
    return traj.take(order)


def grouped(traj: Trajectory) -> Trajectory:
    """All rows of the first vehicle, then the second's, ...: not interleaved (the general
    path), the vehicles in the same first-seen order (the same order of the figures)."""
    _, code = reference_codes(traj)
    return traj.take(np.argsort(code, kind="stable"))


def fresh(traj: Trajectory) -> Trajectory:
    """The same columns without the cached per-vehicle views, grid and gaps."""
    return Trajectory(**{f.name: getattr(traj, f.name) for f in fields(Trajectory)})


def resolved_for(obstacles: list[Obstacle]) -> dict[str, Any]:
    return {"standoff_radius_m": 300.0, "phase_spacing_deg": "auto",
            "obstacles": [obstacle_resolved(ob) for ob in obstacles]}


# -- the checks --------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [1, 2, 3])
def test_clearance_matches_every_sample_exactly(seed: int) -> None:
    traj = interleaved_run(seed)
    obstacles = obstacles_from_resolved(resolved_for(OBSTACLES))
    for name in traj.vehicles():
        idx = reference_rows(traj, name)
        x, y, t = traj.x_m[idx], traj.y_m[idx], traj.t_s[idx]
        assert min_clearance_m(obstacles, x, y, t) == reference_min_clearance_m(
            obstacles, x, y, t)
        for threshold in (-5.0, 0.0, 3.0, 60.0, 650.0):
            assert np.array_equal(clearance_below(obstacles, x, y, t, threshold),
                                  clearance_m(obstacles, x, y, t) < threshold)
        for ob in obstacles:  # one at a time: a wall's crossing is not hidden by another
            assert min_clearance_m([ob], x, y, t) == reference_min_clearance_m([ob], x, y, t)


def test_a_path_through_a_wall_is_a_hit() -> None:
    wall = OBSTACLES[0]
    t = np.arange(0.0, 40.0, 0.1)
    x, y = np.full(t.size, -50.0), 300.7 + 20.0 * t  # north through y = 380 between samples
    clearance = min_clearance_m([wall], x, y, t)
    assert clearance < 0
    assert clearance == reference_min_clearance_m([wall], x, y, t)


@pytest.mark.parametrize("seed", [4, 5])
def test_vehicle_views_match_the_plain_split(seed: int) -> None:
    traj = interleaved_run(seed, vehicles=4, steps=500)
    for layout in (traj, shuffled(traj, seed), traj.take(np.arange(len(traj) - 1))):
        names, code = reference_codes(layout)
        assert layout.vehicles() == names
        got_names, got_code = layout.vehicle_codes()
        assert got_names == names
        assert np.array_equal(got_code, code)
        for i, name in enumerate(names):
            rows = reference_rows(layout, name)
            assert np.array_equal(np.arange(len(layout))[layout.vehicle_rows(i)], rows)
            assert np.array_equal(layout.for_vehicle(name).x_m, layout.x_m[rows])
    assert len(traj.for_vehicle("nobody")) == 0


@pytest.mark.parametrize("seed", [6, 7])
def test_metrics_on_the_fast_path_equal_the_grouped_rows(seed: int) -> None:
    """Rows grouped by vehicle take the general path (np.unique, one sort); the interleaved
    ones the strided slices. Every figure is the same."""
    traj = interleaved_run(seed)
    resolved = resolved_for(OBSTACLES)
    fast = compute_metrics(fresh(traj), resolved)
    assert fast == compute_metrics(grouped(traj), resolved)
    assert fast == compute_metrics(fresh(traj), resolved)  # (no state left behind)


def test_grid_and_gaps_are_computed_once_and_read_only() -> None:
    traj = interleaved_run(8, steps=500)
    grid = fleet_grid(traj)
    assert fleet_grid(traj) is grid
    assert fleet_grid(traj, 0.5) is not grid
    gaps = phase_gaps(grid, None)
    assert phase_gaps(grid, None) is gaps
    assert not grid.x_m.flags.writeable and not gaps.gaps_deg.flags.writeable


@pytest.mark.parametrize("n", range(1, 11))
def test_sort_rows_is_np_sort(n: int) -> None:
    rng = np.random.default_rng(n)
    a = rng.normal(size=(500, n))
    a[::5, 0] = a[::5, -1]  # ties
    assert np.array_equal(sort_rows(a), np.sort(a, axis=-1))
    a[7, 0] = np.nan
    assert np.array_equal(sort_rows(a), np.sort(a, axis=-1), equal_nan=True)


def test_paper_scenario_measures_equal_the_grouped_rows() -> None:
    """The sweep's per-run figures (run_measures) on a short paper run, fast path against
    the general one."""
    from sim.suite.measure import run_measures  # noqa: PLC0415
    from sim.world.scenario import load_scenario_with_overrides  # noqa: PLC0415
    from sim.world.simulator import simulate  # noqa: PLC0415

    _, scn = load_scenario_with_overrides(ROOT / "configs" / "paper.yaml",
                                          ["duration_s=120"])
    result = simulate(scn)
    resolved = scn.resolved(result.start_headings_rad)
    report = result.guidance_report()
    rows = []
    for traj in (fresh(result.trajectory), grouped(result.trajectory)):
        metrics = compute_metrics(traj, resolved)
        rows.append((metrics, run_measures(scn, traj, resolved, metrics, report)))
    assert rows[0] == rows[1]


@pytest.mark.parametrize("length", [1, 2, 63, 64, 65, 129])
def test_clearance_of_short_paths(length: int) -> None:
    """Paths shorter than a run, exactly one, one and a sample: the runs' edges."""
    traj = interleaved_run(10, vehicles=1, steps=length, dt_s=0.5)
    obstacles = obstacles_from_resolved(resolved_for(OBSTACLES))
    x, y, t = traj.x_m, traj.y_m, traj.t_s
    assert min_clearance_m(obstacles, x, y, t) == reference_min_clearance_m(obstacles, x, y, t)
    for threshold in (0.0, 100.0, 650.0):
        assert np.array_equal(clearance_below(obstacles, x, y, t, threshold),
                              clearance_m(obstacles, x, y, t) < threshold)
