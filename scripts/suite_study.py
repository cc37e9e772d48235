"""Fly the scenario suite (configs/suite/*.yaml) in the kinematic simulator with guidance presets.

Usage::

    PYTHONPATH=. python scripts/suite_study.py [--preset companion-20hz --preset phase-pi]
        [--only 05,12] [--json out.json]

One simulation at a time (no process pool). Per scenario and preset it prints:

- ``dist``: the last disturbance (s): the last target leg change, or the last time a vehicle
  was within an obstacle's source window (inflated edge + window_off_m);
- ``settle``: the first time after which every neighbour gap stays within +-5 deg of its
  desired value to the end (``-`` if never), and ``ok`` if settle <= dist + 300 s;
- ``gaps``: the neighbour gaps at the end (deg, sorted);
- ``err5``: the largest gap error (deg) over the last 100 s;
- ``rng``: the largest range error (m) from the phase settle time (or the last 100 s if it
  never settles) on, at samples with no obstacle in any window (``ok`` if <= 2 m);
- ``clear``: the minimum obstacle clearance (m); ``sep``: the minimum inter-vehicle distance
  (m); ``turn``: the maximum turn rate (rad/s).

The same measurements are in docs/guidance.md section 12.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.analysis.fleet_grid import fleet_grid, phase_gaps, phase_spacing_deg
from companion.analysis.metrics import clearance_m, compute_metrics, obstacles_from_resolved
from companion.targets import ManeuverTarget
from sim.world.scenario import load_scenario_mapping, scenario_from_mapping
from sim.world.simulator import simulate

SUITE = Path(__file__).resolve().parents[1] / "configs" / "suite"
PHASE_TOL_DEG = 5.0
RANGE_TOL_M = 2.0
SETTLE_BUDGET_S = 300.0


def run_one(path: str, preset: str) -> dict[str, Any]:
    data = load_scenario_mapping(path)
    guidance = dict(data.get("guidance") or {})
    guidance["preset"] = preset
    data["guidance"] = guidance
    scn = scenario_from_mapping(data, path)
    t0 = time.perf_counter()
    result = simulate(scn)
    wall = time.perf_counter() - t0
    traj = result.trajectory
    # Decimate to 0.1 s for the metrics (the trajectory holds every 0.02 s step).
    traj = traj.decimate(0.1)
    resolved = scn.resolved(result.start_headings_rad)
    metrics = compute_metrics(traj, resolved, phase_tol_deg=PHASE_TOL_DEG,
                              range_tol_m=RANGE_TOL_M, grid_period_s=0.1)

    # Disturbances: target leg changes and obstacle windows.
    dist = 0.0
    if isinstance(scn.target, ManeuverTarget) and scn.target.change_times_s:
        dist = max(scn.target.change_times_s)
    obstacles = obstacles_from_resolved(resolved)
    g = scn.guidance
    reach = g.inflation_margin_m + g.window_off_m
    active = np.zeros(len(traj), dtype=bool)
    if obstacles:
        for ob in obstacles:
            active |= clearance_m([ob], traj.x_m, traj.y_m, traj.t_s) < reach
        if active.any():
            dist = max(dist, float(traj.t_s[active].max()))

    grid = fleet_grid(traj, 0.1)
    gaps = phase_gaps(grid, phase_spacing_deg(resolved))
    settle = metrics["fleet"]["phase_settle_time_s"]
    t_end = float(traj.t_s.max())
    rng_err = np.abs(np.hypot(traj.x_m - traj.target_x_m, traj.y_m - traj.target_y_m)
                     - g.standoff_radius_m)
    since = settle if settle is not None else t_end - 100.0
    judged = (traj.t_s >= since) & ~active
    rng = float(rng_err[judged].max()) if judged.any() else math.nan
    last = gaps.t_s >= t_end - 100.0
    veh = metrics["vehicles"].values()
    clear = [v["min_clearance_m"] for v in veh if v["min_clearance_m"] is not None]
    return {
        "scenario": Path(path).stem, "preset": preset, "wall_s": wall,
        "dist_s": dist, "settle_s": settle,
        "settle_ok": settle is not None and settle <= dist + SETTLE_BUDGET_S,
        "final_gaps_deg": [round(float(x), 1) for x in gaps.gaps_deg[-1]
                           if math.isfinite(x)],
        "err_last100_deg": float(np.nanmax(gaps.error_deg[last])),
        "range_err_m": rng, "range_ok": rng <= RANGE_TOL_M,
        "min_clearance_m": min(clear) if clear else None,
        "min_separation_m": metrics["fleet"]["min_vehicle_separation_m"],
        "max_turn_rate_rad_s": max(v["max_turn_rate_rad_s"] for v in veh),
    }


def fmt(row: dict[str, Any]) -> str:
    settle = "-" if row["settle_s"] is None else f"{row['settle_s']:.0f}"
    ok = "ok" if row["settle_ok"] else "NO"
    rok = "ok" if row["range_ok"] else "NO"
    clear = "-" if row["min_clearance_m"] is None else f"{row['min_clearance_m']:.0f}"
    sep = "-" if row["min_separation_m"] is None else f"{row['min_separation_m']:.0f}"
    gaps = "/".join(f"{x:.0f}" for x in row["final_gaps_deg"])
    return (f"{row['preset']:>15} dist {row['dist_s']:4.0f} settle {settle:>4} {ok} "
            f"err5 {row['err_last100_deg']:5.1f} rng {row['range_err_m']:6.2f} {rok} "
            f"clear {clear:>4} sep {sep:>4} turn {row['max_turn_rate_rad_s']:.3f} "
            f"gaps {gaps}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", action="append", help="preset(s) to fly (repeatable)")
    ap.add_argument("--only", default="", help="comma-separated scenario prefixes, e.g. 05,12")
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args(argv)
    presets = args.preset or ["companion-20hz", "phase-pi"]
    only = [s for s in args.only.split(",") if s]
    paths = sorted(glob.glob(str(SUITE / "*.yaml")))
    if only:
        paths = [p for p in paths if any(Path(p).stem.startswith(o) for o in only)]
    rows = []
    for path in paths:
        print(Path(path).stem, flush=True)
        for preset in presets:
            row = run_one(path, preset)
            rows.append(row)
            print("  " + fmt(row), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
