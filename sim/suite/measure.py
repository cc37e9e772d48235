"""One suite row: a scenario flown with one guidance preset, its run files and its measurements.

The tight criteria (docs/guidance.md section 12.4), besides the paper's (metrics.json's verdict):

- **last disturbance** ``dist_s``: the last target leg change (a ``legs`` target), or the last
  time any vehicle was within an obstacle's source window (its inflated edge plus
  ``window_off_m``: clearance < ``inflation_margin_m + window_off_m``); 0 when there is none
  (the start, with the vehicles off the orbit, is the disturbance);
- **phase**: ``phase5_s``, the first time from which every neighbour gap stays within
  +-5 deg of its desired value to the end, must be <= ``dist_s + 300 s``;
- **range**: the largest |r - r_d| (m) over the samples from ``max(phase5_s, dist_s +
  RANGE_TRANSIENT_S)`` on at which the vehicle is in no obstacle's source window, must be
  <= 2 m. A phase that never settles judges the range from ``max(end - 100 s, dist_s +
  RANGE_TRANSIENT_S)``, for the figure only (the phase criterion fails the row);
- ``range_last_out_s`` (a figure, not a criterion): the last time a vehicle outside every source
  window was more than 2 m off r_d (None: never), which shows the range transients.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.analysis.clearance import clearance_below, obstacles_from_resolved
from companion.analysis.fleet_grid import fleet_grid, phase_gaps, phase_spacing_deg, sub_grid
from companion.analysis.outputs import RunOutputs, write_run_outputs
from companion.analysis.trajectory import Trajectory
from companion.guidance.arrays import BoolArray, FloatArray
from companion.targets import ManeuverTarget
from sim.world.scenario import Scenario, load_scenario_mapping, scenario_from_mapping
from sim.world.simulator import simulate

PHASE_TOL_DEG = 5.0
"""Tight phase criterion: every gap within this of its desired value."""
RANGE_TOL_M = 2.0
"""Tight range criterion: |r - r_d| at most this once judged."""
SETTLE_BUDGET_S = 300.0
"""The phase must settle within this of the last disturbance."""
RANGE_TRANSIENT_S = 150.0
"""Range is judged no earlier than this after the last disturbance: the field's own transient
after a step in the target's motion or the end of an obstacle's push (docs/guidance.md 12.4)."""
NEVER_SETTLED_WINDOW_S = 100.0
"""With a phase that never settles, the range figure is over the run's last this many seconds."""


@dataclass(frozen=True)
class Task:
    """One row to fly (picklable: it crosses into a worker process)."""

    scenario: str
    """The scenario's file stem, the row's name and its folder under OUT."""
    path: str
    preset: str
    out_dir: str
    figures: bool = False
    adapter: str | None = None
    """None: the kinematic simulator; else over MAVLink, every vehicle on this command path
    (sim.suite.mavlink)."""
    distributed: bool = False
    """Over MAVLink: one companion per vehicle over the MQTT bus."""
    scripted_target: bool = False
    """Distributed: each companion flies the scenario's target script (else the track of
    ``sim target``'s detections from the bus)."""

    @property
    def label(self) -> str:
        """The row's name: scenario, preset and (over MAVLink) the path."""
        if self.adapter is None:
            return f"{self.scenario} {self.preset}"
        return f"{self.scenario} {self.preset} {self.adapter}" + \
            (" distributed" if self.distributed else "") + \
            (" (scripted target)" if self.distributed and self.scripted_target else "")


def scenario_for(path: str | Path, preset: str) -> Scenario:
    """The scenario file with its ``guidance.preset`` set to ``preset`` (its other guidance keys
    kept as overrides); raises ConfigError for a bad file."""
    data = load_scenario_mapping(path)
    guidance = dict(data.get("guidance") or {})
    guidance["preset"] = preset
    data["guidance"] = guidance
    return scenario_from_mapping(data, str(path))


def obstacle_active(scn: Scenario, traj: Trajectory, resolved: Mapping[str, Any]) -> BoolArray:
    """Per trajectory sample: its vehicle is within an obstacle's source window (clearance
    below ``inflation_margin_m + window_off_m``)."""
    obstacles = obstacles_from_resolved(resolved)
    if not obstacles:
        return np.zeros(len(traj), dtype=bool)
    reach = scn.guidance.inflation_margin_m + scn.guidance.window_off_m
    active = np.zeros(len(traj), dtype=bool)
    for i in range(len(traj.vehicles())):
        # One vehicle's path at a time, in time order: clearance_below skips whole runs of a
        # path far from every obstacle (the rows of a run are one vehicle's, close together).
        rows = traj.vehicle_rows(i)
        active[rows] = clearance_below(obstacles, traj.x_m[rows], traj.y_m[rows],
                                       traj.t_s[rows], reach)
    return active


def last_disturbance_s(scn: Scenario, traj: Trajectory, active: BoolArray) -> float:
    """The last target leg change or the last time a vehicle was in an obstacle's source
    window; 0 when there is neither."""
    dist = 0.0
    if isinstance(scn.target, ManeuverTarget) and scn.target.change_times_s:
        dist = max(scn.target.change_times_s)
    if active.any():
        dist = max(dist, float(traj.t_s[active].max()))
    return dist


def _settle_s(t_s: FloatArray, ok: BoolArray) -> float | None:
    """First time from which ``ok`` holds to the end; None if it does not hold at the end."""
    if t_s.shape[0] == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(t_s[0] if bad.size == 0 else t_s[bad[-1] + 1])


def _ms(t_s: float) -> float:
    """A mission time to the millisecond (the trajectory's times are multiples of dt)."""
    return round(t_s, 3)


def tight_measures(scn: Scenario, traj: Trajectory, resolved: Mapping[str, Any]
                   ) -> dict[str, Any]:
    """The tight criteria's figures and verdict for a run (module docstring)."""
    active = obstacle_active(scn, traj, resolved)
    dist = last_disturbance_s(scn, traj, active)
    # Target groups: phase gaps within each group, the latest group's settle time.
    groups: list[Mapping[str, Any]] = list(resolved.get("groups") or [])
    grid = fleet_grid(traj)
    parts = ([phase_gaps(sub_grid(grid, [str(v) for v in g["vehicles"]]),
                         phase_spacing_deg(g)) for g in groups] if groups
             else [phase_gaps(grid, phase_spacing_deg(resolved))])
    settles: list[float | None] = []
    for gaps in parts:
        spaced = gaps.count >= 2
        if spaced.any():
            settles.append(_settle_s(gaps.t_s, ~spaced | (gaps.error_deg <= PHASE_TOL_DEG)))
    if settles:
        phase5 = None if None in settles else max(s for s in settles if s is not None)
        phase_ok: bool | None = phase5 is not None and phase5 <= dist + SETTLE_BUDGET_S
    else:  # fewer than two vehicles: no phase to keep
        phase5, phase_ok = None, None
    t_end = float(traj.t_s.max())
    if phase5 is not None:
        since = max(phase5, dist + RANGE_TRANSIENT_S)
    elif phase_ok is None:
        since = dist + RANGE_TRANSIENT_S
    else:
        since = max(t_end - NEVER_SETTLED_WINDOW_S, dist + RANGE_TRANSIENT_S)
    standoff = np.full(len(traj), scn.guidance.standoff_radius_m)
    if groups:
        names, codes = traj.vehicle_codes()
        radius = {str(v): float(g["standoff_radius_m"]) for g in groups for v in g["vehicles"]}
        standoff = np.array([radius.get(n, scn.guidance.standoff_radius_m)
                             for n in names])[codes]
    err = np.abs(np.hypot(traj.x_m - traj.target_x_m, traj.y_m - traj.target_y_m) - standoff)
    judged = (traj.t_s >= since) & ~active & np.isfinite(err)
    range_err = float(err[judged].max()) if judged.any() else None
    range_ok = range_err is not None and range_err <= RANGE_TOL_M
    outside = ~active & np.isfinite(err) & (err > RANGE_TOL_M)
    range2 = float(traj.t_s[outside].max()) if outside.any() else None
    failing = []
    if phase_ok is False:
        failing.append("phase" if phase5 is not None else "phase (never within 5 deg)")
    if not range_ok:
        failing.append("range" if range_err is not None else "range (no sample to judge)")
    return {"dist_s": _ms(dist), "phase5_s": None if phase5 is None else _ms(phase5),
            "phase_ok": phase_ok, "range_from_s": _ms(since), "range_err_m": range_err,
            "range_ok": range_ok,
            "range_last_out_s": None if range2 is None else _ms(range2),
            "tight": "FAIL" if failing else "PASS", "tight_failing": failing}


def _max(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return max(known) if known else None


def run_task(task: Task) -> dict[str, Any]:
    """Fly one row and write its files (OUT/<scenario>/<preset>/: trajectory.csv at the
    scenario's sample period, scenario.resolved.json, metrics.json, the figures when asked);
    returns the row (what suite.json holds)."""
    scn = scenario_for(task.path, task.preset)
    t0 = time.perf_counter()
    result = simulate(scn)
    resolved = scn.resolved(result.start_headings_rad)
    report = result.guidance_report()
    outputs = write_run_outputs(task.out_dir, result.trajectory, resolved,
                                sample_period_s=scn.sample_period_s, figures=task.figures,
                                guidance=report)
    return row_from(task, scn, result.trajectory, resolved, outputs,
                    time.perf_counter() - t0, report)


def row_from(task: Task, scn: Scenario, traj: Trajectory, resolved: Mapping[str, Any],
             outputs: RunOutputs, wall_s: float,
             report: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """A flown row's figures: metrics.json's, the tight criteria's, and what ran where.
    ``report`` is the simulator's guidance report (infeasibility, overrides); over MAVLink
    there is none (the companion's tick log carries those flags)."""
    where = {} if task.adapter is None else {"adapter": task.adapter,
                                             "distributed": task.distributed,
                                             "scripted_target": task.scripted_target}
    return {
        "scenario": task.scenario, "preset": task.preset, **where, "source": task.path,
        "out_dir": task.out_dir, "duration_s": scn.duration_s, "dt_s": scn.dt_s,
        "vehicles": len(scn.vehicles), "wall_s": round(wall_s, 2),
        **run_measures(scn, traj, resolved, outputs.metrics, report,
                       load_scenario_mapping(task.path).get("expect")),
    }


def run_measures(scn: Scenario, traj: Trajectory, resolved: Mapping[str, Any],
                 metrics: Mapping[str, Any], report: Mapping[str, Any] | None = None,
                 expect: object = None) -> dict[str, Any]:
    """The measured columns of a row (the suite's and ``sim sweep``'s): from the run's
    metrics.json content (``compute_metrics``), the tight criteria and the guidance report;
    ``expect`` is the scenario file's ``expect:`` mapping (None: none)."""
    report = report or {}
    tight = tight_measures(scn, traj, resolved)
    tight = separation_verdict(tight, metrics["fleet"]["min_vehicle_separation_m"],
                               scn.guidance.separation_min_m, len(scn.vehicles))
    expected = expectations_verdict(expect, metrics, report, tight)
    vehicles = metrics["vehicles"].values()
    settles = [v["settle_time_s"] for v in vehicles]
    fleet = metrics["fleet"]
    clear = [v["min_clearance_m"] for v in vehicles if v["min_clearance_m"] is not None]
    return {
        "settle_s": None if None in settles else _max(settles),
        "final_gaps_deg": fleet["phase_gap_final_deg"],
        "gap_error_last_deg": fleet["phase_gap_error_deg_max"],
        "final_range_err_m": _max([v["range_error_final_m"] for v in vehicles]),
        "min_clearance_m": min(clear) if clear else None,
        "min_separation_m": fleet["min_vehicle_separation_m"],
        "max_turn_rate_rad_s": _max([v["max_turn_rate_rad_s"] for v in vehicles]),
        "separation_min_m": scn.guidance.separation_min_m,
        "infeasible": bool(report.get("infeasible")),
        "infeasible_first_s": report.get("infeasible_first_s"),
        "infeasible_s": report.get("infeasible_s_max"),
        "infeasible_reasons": list(report.get("infeasible_reasons", [])),
        "safety_override_s": report.get("safety_override_s_max"),
        "field_speed_m_s": _field_speed_range(report),
        "paper": str(metrics["verdict"]), "paper_failing": list(metrics["failing"]),
        **tight, **expected,
    }


def _field_speed_range(report: Mapping[str, Any]) -> list[float] | None:
    """The smallest and largest field speed any vehicle flew (m/s)."""
    speeds = [v["field_speed_m_s"] for v in report.get("vehicles", {}).values()]
    if not speeds:
        return None
    return [min(s["min"] for s in speeds), max(s["max"] for s in speeds)]


def separation_verdict(tight: dict[str, Any], min_separation_m: float | None,
                       required_m: float, vehicles: int) -> dict[str, Any]:
    """The tight verdict with the separation criterion: with two or more vehicles the
    smallest distance between two of them must be at least ``required_m``
    (``guidance.separation_min_m``)."""
    if vehicles < 2:
        return {**tight, "separation_ok": None}
    ok = min_separation_m is not None and min_separation_m >= required_m
    failing = list(tight["tight_failing"]) + ([] if ok else ["separation"])
    return {**tight, "separation_ok": ok, "tight_failing": failing,
            "tight": "FAIL" if failing else "PASS"}


EXPECT_KEYS = ("infeasible", "infeasible_reasons", "infeasible_first_s_max",
               "field_speed_m_s", "range_err_m_max", "min_separation_m_min",
               "min_clearance_m_min", "tight")
"""What a scenario file's ``expect:`` mapping may state (sim suite checks each):
``infeasible`` (bool: reported or not), ``infeasible_reasons`` (the list, exactly),
``infeasible_first_s_max`` (reported by then, s), ``field_speed_m_s`` ([value, tolerance]:
every field speed flown within it), ``range_err_m_max`` (the largest |r - r_d| over the
tight range window, m), ``min_separation_m_min``, ``min_clearance_m_min`` (m) and ``tight``
(PASS or FAIL: the tight verdict expected)."""


def expectations_verdict(expect: object, metrics: Mapping[str, Any],
                         report: Mapping[str, Any], tight: Mapping[str, Any]
                         ) -> dict[str, Any]:
    """The ``expect`` column: PASS when every figure that the scenario's ``expect:`` states is
    as stated, FAIL with the ones that are not; None (no column entry) without ``expect:``."""
    if not isinstance(expect, Mapping) or not expect:
        return {"expect": None, "expect_failing": []}
    failing: list[str] = []
    unknown = sorted(set(map(str, expect)) - set(EXPECT_KEYS))
    failing += [f"unknown expect key {k}" for k in unknown]
    if "infeasible" in expect and bool(report.get("infeasible")) != bool(expect["infeasible"]):
        failing.append("infeasible")
    if "infeasible_reasons" in expect and \
            list(report.get("infeasible_reasons", [])) != list(expect["infeasible_reasons"]):
        failing.append("infeasible_reasons")
    if "infeasible_first_s_max" in expect:
        first = report.get("infeasible_first_s")
        if first is None or first > float(expect["infeasible_first_s_max"]):
            failing.append("infeasible_first_s")
    if "field_speed_m_s" in expect:
        want, tol = (float(x) for x in expect["field_speed_m_s"])
        flown = _field_speed_range(report)
        if flown is None or not all(abs(v - want) <= tol for v in flown):
            failing.append("field_speed")
    bounds = (("range_err_m_max", tight.get("range_err_m"), "max"),
              ("min_separation_m_min", metrics["fleet"]["min_vehicle_separation_m"], "min"),
              ("min_clearance_m_min", _min_clearance(metrics), "min"))
    for key, value, kind in bounds:
        if key in expect:
            limit = float(expect[key])
            if value is None or (value > limit if kind == "max" else value < limit):
                failing.append(key.rsplit("_", 1)[0])
    if "tight" in expect and tight.get("tight") != expect["tight"]:
        failing.append("tight")
    return {"expect": "FAIL" if failing else "PASS", "expect_failing": failing}


def _min_clearance(metrics: Mapping[str, Any]) -> float | None:
    clear = [v["min_clearance_m"] for v in metrics["vehicles"].values()
             if v["min_clearance_m"] is not None]
    return min(clear) if clear else None

