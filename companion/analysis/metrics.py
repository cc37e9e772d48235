"""Run metrics and their verdict (the ``metrics.json`` contract).

Per-vehicle figures (settle time, range errors, clearance, turn rate) from each vehicle's own
samples, fleet figures (phase gaps, separation) on the common grid of
companion.analysis.fleet_grid, each criterion's value and pass over the window (the last
``requested_s`` of the run, clipped to it), and the verdict: PASS, FAIL or TOO SHORT. The
layout and every key's meaning: docs/architecture.md, "Files a run writes"."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.analysis.clearance import min_clearance_m, obstacles_from_resolved
from companion.analysis.fleet_grid import (
    FleetGrid,
    fleet_grid,
    phase_gaps,
    phase_spacing_deg,
    sub_grid,
)
from companion.analysis.trajectory import Trajectory
from companion.guidance.arrays import BoolArray, FloatArray

RANGE_TOLERANCE_M = 15.0
PHASE_TOLERANCE_DEG = 20.0
WINDOW_S = 100.0
SETTLE_TIME_MAX_S = 300.0
TURN_RATE_MAX_RAD_S = 0.2
VERDICTS = ("PASS", "FAIL", "TOO SHORT")


def _settle_time_s(t_s: FloatArray, ok: BoolArray) -> float | None:
    """First time after which ``ok`` holds to the end; None if it does not hold at the end."""
    if t_s.shape[0] == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(t_s[0] if bad.size == 0 else t_s[bad[-1] + 1])


def _opt(value: float) -> float | None:
    """JSON-safe: NaN and infinities (no data) become None."""
    return float(value) if math.isfinite(value) else None


def _window(t_s: FloatArray, window_s: float) -> dict[str, float | None]:
    """The window the "last N s" figures and criteria use: the last ``window_s`` of the run,
    clipped to the run (``window_s`` is the length actually used)."""
    if t_s.shape[0] == 0:
        return {"window_s": 0.0, "requested_s": window_s, "start_s": None, "end_s": None,
                "run_start_s": None, "run_s": 0.0}
    t0, t1 = float(t_s.min()), float(t_s.max())
    start = max(t0, t1 - window_s)
    return {"window_s": t1 - start, "requested_s": window_s, "start_s": start, "end_s": t1,
            "run_start_s": t0, "run_s": t1 - t0}


def compute_metrics(traj: Trajectory, resolved: Mapping[str, Any], *,
                    range_tol_m: float = RANGE_TOLERANCE_M,
                    phase_tol_deg: float = PHASE_TOLERANCE_DEG,
                    window_s: float = WINDOW_S,
                    grid_period_s: float | None = None,
                    settle_time_max_s: float = SETTLE_TIME_MAX_S,
                    turn_rate_max: float = TURN_RATE_MAX_RAD_S) -> dict[str, Any]:
    """The metrics.json content for a run, judged (layout in the module docstring).

    ``range_tol_m`` defines the settle time and bounds the range error over the window;
    ``phase_tol_deg`` defines the phase settle time and bounds the phase gap error over the
    window; ``settle_time_max_s`` and ``turn_rate_max`` (rad/s) bound the settle time and the
    turn rate. ``judge_metrics`` judges the same figures again against other bounds.
    """
    if not window_s > 0:
        raise ValueError(f"window must be > 0 s, got {window_s}")
    standoff_m = float(resolved["standoff_radius_m"])
    spacing_deg = phase_spacing_deg(resolved)
    obstacles = obstacles_from_resolved(resolved)
    window = _window(traj.t_s, window_s)
    # Every sample is at or after the run's start: clipping changes no window's contents.
    window_start = window["start_s"] if window["start_s"] is not None else 0.0

    # Target groups (resolved "groups"): each vehicle's standoff is its group's, and the
    # phase gaps are taken within each group.
    groups: list[Mapping[str, Any]] = list(resolved.get("groups") or [])
    standoff_of = {str(v): float(g["standoff_radius_m"]) for g in groups
                   for v in g["vehicles"]}
    distance = np.hypot(traj.x_m - traj.target_x_m, traj.y_m - traj.target_y_m)
    vehicles: dict[str, dict[str, float | None]] = {}
    for i, name in enumerate(traj.vehicles()):
        idx = traj.vehicle_rows(i)  # sorted by time
        t = traj.t_s[idx]
        err = np.abs(distance[idx] - standoff_of.get(name, standoff_m))
        has_range = np.isfinite(err)
        in_window = has_range & (t >= window_start)
        vehicles[name] = {
            "settle_time_s": _settle_time_s(t[has_range], err[has_range] <= range_tol_m),
            "range_error_final_m": _opt(float(err[has_range][-1])) if has_range.any()
            else None,
            "range_error_max_m": _opt(float(np.max(err[in_window]))) if in_window.any()
            else None,
            "min_clearance_m": _opt(min_clearance_m(obstacles, traj.x_m[idx], traj.y_m[idx],
                                                    traj.t_s[idx])) if obstacles else None,
            "max_turn_rate_rad_s": _opt(float(np.nanmax(np.abs(traj.turn_rate_rad_s[idx]),
                                                        initial=-np.inf))),
        }

    grid = fleet_grid(traj, grid_period_s)
    if not groups:
        fleet: dict[str, Any] = _phase_fields(grid, spacing_deg, window_start, phase_tol_deg)
    else:
        per = {str(g["name"]): _phase_fields(
            sub_grid(grid, [str(v) for v in g["vehicles"]]),
            phase_spacing_deg(g), window_start, phase_tol_deg) for g in groups}
        fleet = {**_phase_aggregate(list(per.values())), "groups": per}
    fleet["min_vehicle_separation_m"] = _min_separation_m(grid)
    metrics: dict[str, Any] = {
        "vehicles": vehicles,
        "fleet": fleet,
        "window": window,
        "scenario": {"standoff_radius_m": standoff_m,
                     "phase_spacing_deg": "auto" if spacing_deg is None else spacing_deg},
    }
    return _judged(metrics, _Limits(range_tol_m=range_tol_m, phase_tol_deg=phase_tol_deg,
                                    settle_time_max_s=settle_time_max_s,
                                    turn_rate_max=turn_rate_max))


def _phase_fields(grid: FleetGrid, spacing_deg: float | None, window_start: float,
                  phase_tol_deg: float) -> dict[str, Any]:
    """The fleet's phase figures (metrics.json ``fleet``) from the gaps on ``grid``."""
    gaps = phase_gaps(grid, spacing_deg)
    spaced = gaps.count >= 2
    last = spaced & (gaps.t_s >= window_start)
    # With fewer than two vehicles there is nothing to space: such times do not unsettle.
    phase_ok = ~spaced | (gaps.error_deg <= phase_tol_deg)
    spaced_at_end = bool(spaced.any() and spaced[-1])
    end_desired = (gaps.desired_deg[-1][np.isfinite(gaps.desired_deg[-1])].tolist()
                   if spaced_at_end else None)
    return {
        "phase_gap_deg": {
            "min": float(np.nanmin(gaps.gaps_deg[last])) if last.any() else None,
            "max": float(np.nanmax(gaps.gaps_deg[last])) if last.any() else None,
        },
        "phase_gap_error_deg_max": float(np.max(gaps.error_deg[last])) if last.any()
        else None,
        "phase_gap_final_deg": (gaps.gaps_deg[-1][np.isfinite(gaps.gaps_deg[-1])].tolist()
                                if spaced_at_end else None),
        "phase_gap_error_deg_final": float(gaps.error_deg[-1]) if spaced_at_end else None,
        "phase_gap_desired_deg": end_desired,
        "phase_settle_time_s": _settle_time_s(gaps.t_s, phase_ok) if spaced.any() else None,
    }


def _phase_aggregate(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The groups' phase figures as the fleet's: the worst group (None when any group has
    none: a group without gaps is not judged as spaced)."""
    def worst(key: str, pick: Callable[[list[float]], float]) -> float | None:
        values = [p[key] for p in parts]
        return None if any(v is None for v in values) else pick(values)

    def joined(key: str) -> list[float] | None:
        values = [p[key] for p in parts]
        return None if any(v is None for v in values) else [x for v in values for x in v]

    mins = [p["phase_gap_deg"]["min"] for p in parts]
    maxs = [p["phase_gap_deg"]["max"] for p in parts]
    return {
        "phase_gap_deg": {"min": None if None in mins else min(mins),
                          "max": None if None in maxs else max(maxs)},
        "phase_gap_error_deg_max": worst("phase_gap_error_deg_max", max),
        "phase_gap_final_deg": joined("phase_gap_final_deg"),
        "phase_gap_error_deg_final": worst("phase_gap_error_deg_final", max),
        "phase_gap_desired_deg": joined("phase_gap_desired_deg"),
        "phase_settle_time_s": worst("phase_settle_time_s", max),
    }


def _min_separation_m(grid: FleetGrid) -> float | None:
    """Smallest horizontal distance between two vehicles present at the same grid time."""
    best = math.inf
    n = len(grid.vehicles)
    for i in range(n):
        for j in range(i + 1, n):
            both = grid.present[i] & grid.present[j]
            if both.all():  # (no copies)
                d = np.hypot(grid.x_m[i] - grid.x_m[j], grid.y_m[i] - grid.y_m[j])
                best = min(best, float(d.min()))
            elif both.any():
                d = np.hypot(grid.x_m[i, both] - grid.x_m[j, both],
                             grid.y_m[i, both] - grid.y_m[j, both])
                best = min(best, float(d.min()))
    return _opt(best)


# -- the verdict -----------------------------------------------------------------------------

@dataclass(frozen=True)
class _Limits:
    range_tol_m: float
    phase_tol_deg: float
    settle_time_max_s: float
    turn_rate_max: float


def _recorded_limit(metrics: Mapping[str, Any], criterion: str, default: float,
                    none_means: float | None = None) -> float:
    record = (metrics.get("criteria") or {}).get(criterion)
    if not isinstance(record, Mapping) or "limit" not in record:
        return default
    limit = record["limit"]
    if limit is None:
        return default if none_means is None else none_means
    return float(limit)


def _aggregate(passes: list[bool | None]) -> bool | None:
    """False if any failed, True if any passed (and none failed), None if none was judged."""
    if any(p is False for p in passes):
        return False
    return True if any(p is True for p in passes) else None


def _vehicle_record(what: str, limit: float | None, values: Mapping[str, float | None],
                    judge: Callable[[float | None], bool | None], worse: Callable[[float], float],
                    note: str) -> dict[str, Any]:
    """A per-vehicle criterion: each vehicle's value and pass, the worst vehicle's value.

    ``worse`` orders values (larger is worse); a failing None (never settled) is the worst.
    ``note`` says why a vehicle with a None value that is not failed was not judged."""
    per: dict[str, dict[str, Any]] = {}
    for name, value in values.items():
        ok = judge(value)
        per[name] = {"value": value, "pass": ok}
        if ok is None:
            per[name]["note"] = note
    judged = [n for n, r in per.items() if r["pass"] is not None]
    worst: str | None = None
    if judged:
        worst = max(judged, key=lambda n: (per[n]["value"] is None and per[n]["pass"] is False,
                                           -math.inf if per[n]["value"] is None
                                           else worse(per[n]["value"])))
    record: dict[str, Any] = {
        "what": what, "limit": limit,
        "value": None if worst is None else per[worst]["value"], "worst": worst,
        "pass": _aggregate([r["pass"] for r in per.values()]), "vehicles": per}
    if record["pass"] is None:
        record["note"] = note
    return record


def _judged(metrics: Mapping[str, Any], limits: _Limits) -> dict[str, Any]:
    """``metrics`` with its ``criteria``, ``verdict``, ``failing`` and ``failures`` (re)set."""
    vehicles: Mapping[str, Mapping[str, Any]] = metrics["vehicles"]
    fleet: Mapping[str, Any] = metrics["fleet"]
    window: Mapping[str, Any] = metrics["window"]
    used, requested = float(window["window_s"]), float(window["requested_s"])
    run_s = float(window["run_s"])
    last = f"over the last {used:g} s"
    settle_limit = limits.settle_time_max_s
    turn_limit, range_limit = limits.turn_rate_max, limits.range_tol_m
    phase_limit = limits.phase_tol_deg

    criteria: dict[str, dict[str, Any]] = {}
    criteria["length"] = {
        "what": f"run length, first to last sample (s): at least the {requested:g} s window",
        "limit": requested, "value": run_s if vehicles else None,
        "pass": bool(vehicles) and run_s >= requested - 1e-6}
    criteria["settle"] = _vehicle_record(
        f"time from which |r - r_d| stays within {range_limit:g} m to the end of the run (s)",
        _opt(settle_limit), {n: m.get("settle_time_s") for n, m in vehicles.items()},
        lambda v: False if v is None else v <= settle_limit, lambda v: v, "no samples")
    criteria["range"] = _vehicle_record(
        f"max |r - r_d| {last} (m)", range_limit,
        {n: m.get("range_error_max_m") for n, m in vehicles.items()},
        lambda v: None if v is None else v <= range_limit, lambda v: v,
        "no samples in the window (the vehicle left the run before it)")
    criteria["clearance"] = _vehicle_record(
        "min signed distance to any obstacle over the run (m): must exceed the limit", 0.0,
        {n: m.get("min_clearance_m") for n, m in vehicles.items()},
        lambda v: None if v is None else v > 0.0, lambda v: -v, "no obstacles")
    criteria["turn_rate"] = _vehicle_record(
        "max |turn rate| over the run (rad/s)", turn_limit,
        {n: m.get("max_turn_rate_rad_s") for n, m in vehicles.items()},
        lambda v: None if v is None else v <= turn_limit + 1e-9, lambda v: v, "no turn rate")
    phase_error = fleet.get("phase_gap_error_deg_max")
    phase: dict[str, Any] = {
        "what": f"max |neighbour phase gap - desired gap| {last} (deg)",
        "limit": phase_limit, "value": phase_error}
    if len(vehicles) >= 2:
        phase["pass"] = phase_error is not None and phase_error <= phase_limit
    else:
        phase["pass"] = None
        phase["note"] = "fewer than two vehicles: nothing to space"
    criteria["phase"] = phase

    failures: list[str] = []
    if not vehicles:
        failures.append("run: no vehicle samples")
    elif criteria["length"]["pass"] is False:
        failures.append(f"run: {run_s:.1f} s long, shorter than the {requested:g} s window: "
                        "too short to judge")
    for name, m in vehicles.items():
        settle = m.get("settle_time_s")
        if settle is None:
            failures.append(f"{name}: range never settled within tolerance")
        elif settle > settle_limit:
            failures.append(f"{name}: settle time {settle:.1f} s > {settle_limit:g} s")
        err = criteria["range"]["vehicles"][name]
        if err["pass"] is False:
            failures.append(f"{name}: max |r - r_d| {last} {err['value']:.2f} m > "
                            f"{range_limit:g} m")
        clearance = m.get("min_clearance_m")
        if clearance is not None and not clearance > 0:
            failures.append(f"{name}: min clearance {clearance:.2f} m <= 0 (hit an obstacle)")
        turn = m.get("max_turn_rate_rad_s")
        if turn is not None and turn > turn_limit + 1e-9:
            failures.append(f"{name}: max turn rate {turn:.4f} rad/s > {turn_limit:g}")
    group_phase: Mapping[str, Mapping[str, Any]] = fleet.get("groups") or {}
    if group_phase:
        phase["groups"] = {name: g.get("phase_gap_error_deg_max")
                           for name, g in group_phase.items()}
    if phase["pass"] is False and group_phase:
        for name, g in group_phase.items():
            error = g.get("phase_gap_error_deg_max")
            if error is None:
                failures.append(f"group {name}: no phase gaps in the final window")
            elif error > phase_limit:
                failures.append(f"group {name}: phase gaps up to {error:.1f} deg {last} from "
                                f"the desired {g.get('phase_gap_desired_deg')} "
                                f"(tolerance {phase_limit:g})")
    elif phase["pass"] is False:
        gap = fleet.get("phase_gap_deg") or {}
        if phase_error is None:
            failures.append("fleet: no phase gaps in the final window")
        else:
            failures.append(
                f"fleet: phase gaps {gap.get('min', float('nan')):.1f}-"
                f"{gap.get('max', float('nan')):.1f} deg {last}, up to {phase_error:.1f} deg "
                f"from the desired {fleet.get('phase_gap_desired_deg')} "
                f"(tolerance {phase_limit:g})")

    failing = [k for k, c in criteria.items() if c["pass"] is False]
    if not vehicles:
        verdict = "FAIL"
    elif criteria["length"]["pass"] is False:
        verdict = "TOO SHORT"
    else:
        verdict = "FAIL" if failing else "PASS"
    return {**metrics, "criteria": criteria, "verdict": verdict, "failing": failing,
            "failures": failures}


def judge_metrics(metrics: Mapping[str, Any], *, settle_time_max_s: float | None = None,
                  phase_tol_deg: float | None = None,
                  turn_rate_max: float | None = None) -> dict[str, Any]:
    """``metrics`` judged again: the bounds given replace those it was judged against (the
    range tolerance stays: it defines the settle time). Returns a new mapping."""
    limits = _Limits(
        range_tol_m=_recorded_limit(metrics, "range", RANGE_TOLERANCE_M),
        phase_tol_deg=(phase_tol_deg if phase_tol_deg is not None
                       else _recorded_limit(metrics, "phase", PHASE_TOLERANCE_DEG)),
        settle_time_max_s=(settle_time_max_s if settle_time_max_s is not None
                           else _recorded_limit(metrics, "settle", SETTLE_TIME_MAX_S,
                                                none_means=math.inf)),
        turn_rate_max=(turn_rate_max if turn_rate_max is not None
                       else _recorded_limit(metrics, "turn_rate", TURN_RATE_MAX_RAD_S)))
    return _judged(metrics, limits)


def metrics_pass(metrics: Mapping[str, Any], *, settle_time_max_s: float | None = None,
                 phase_tol_deg: float | None = None,
                 turn_rate_max: float | None = None) -> list[str]:
    """Failures of the acceptance criteria, human-readable; empty only when the run passes.

    The bounds default to those ``metrics`` was judged against (compute_metrics: every
    vehicle settles within 300 s and stays within 15 m of the standoff over the window,
    neighbour gaps within the desired spacing +- 20 deg over the window, clearance > 0, turn
    rate within 0.2 rad/s, the run at least as long as the window). A fleet of two or more
    with fewer than two vehicles left in the window fails: it no longer shows phase keeping.
    A run shorter than the window is never empty: its first failure says it is too short.
    """
    return list(judge_metrics(metrics, settle_time_max_s=settle_time_max_s,
                              phase_tol_deg=phase_tol_deg,
                              turn_rate_max=turn_rate_max)["failures"])


def write_metrics_json(metrics: Mapping[str, Any], path: str | Path) -> Path:
    """Write metrics.json (strict JSON: no NaN)."""
    path = Path(path)
    path.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path
