"""Judging a fault's run: the guidance metrics from the stubs' ground truth, the recovery
(mission seconds from the end of the fault until the affected vehicles are commanded in
OFFBOARD again, and until they are back within the range tolerance for good; for a lost
vehicle, until the others' phase gaps settle), and the fault's own checks (it happened; no
duplicate commands after a companion restart)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.analysis.metrics import RANGE_TOLERANCE_M, judge_metrics
from companion.analysis.trajectory import Trajectory
from sim.faults.catalog import Fault, impair_for
from sim.faults.results import FaultResult
from sim.fleet.run import FleetRun
from sim.fleet.runs import ground_truth_metrics, read_jsonl, read_ticks

ARM_COMMAND = "400"        # MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE_COMMAND = "176"   # MAV_CMD_DO_SET_MODE



def _fault_end_s(fault: Fault, run: FleetRun) -> float | None:
    if fault.at_s is None:
        return None
    if fault.action is not None and fault.action.split()[0] != "end":
        ups = [up for _, _, up in run.restarts]
        return max(ups) if ups else None
    return fault.at_s + fault.lasts_s


def _ticks(logs: dict[str, Path], vehicle: str) -> list[dict[str, Any]]:
    path = logs[vehicle] / "ticks.jsonl"
    if not path.exists():
        return []
    return [r for r in read_ticks(path) if r.get("vehicle") == vehicle]


def _events(logs: dict[str, Path]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for folder in sorted(set(logs.values())):
        path = folder / "events.jsonl"
        if path.exists():
            out += read_jsonl(path)
    return out


def _commanded_again_s(ticks: list[dict[str, Any]], after_s: float) -> float | None:
    """First tick at or after ``after_s`` that sent a setpoint with the vehicle in OFFBOARD."""
    for r in ticks:
        if (r["t_s"] >= after_s and r.get("setpoint") is not None
                and r.get("lifecycle") == "offboard"):
            return float(r["t_s"])
    return None


def _in_offboard_again_s(run: FleetRun, vehicle: str, after_s: float) -> float | None:
    """When the stub (the truth, not the companion's view) is in OFFBOARD again at or after
    ``after_s``: ``after_s`` itself if it never left, else its next entry. A restarted stub
    starts in its hold mode."""
    changes: list[tuple[float, str]] = []
    for summary in _stub_summaries(run, vehicle):
        changes += [(float(t["t_s"]), str(t["to_mode"]))
                    for t in summary.get("mode_transitions", [])]
    plan = next(p for p in run.plans if p.vehicle == vehicle)
    changes += [(down, "RESTARTED") for name, down, _ in run.restarts
                if name.startswith(f"stub-{plan.sysid} ")]
    changes.sort()
    before = [m for t, m in changes if t <= after_s]
    if before and before[-1] == "OFFBOARD":
        return after_s
    return next((t for t, m in changes if t > after_s and m == "OFFBOARD"), None)


def _in_range_for_good_s(run: FleetRun, traj: Trajectory, vehicle: str, after_s: float
                         ) -> float | None:
    """From when on (>= ``after_s``) the vehicle stays within the range tolerance."""
    sel = (traj.vehicle == vehicle) & (traj.t_s >= after_s)
    t = traj.t_s[sel]
    if len(t) == 0:
        return None
    order = np.argsort(t, kind="stable")
    t = t[order]
    err = np.abs(np.hypot(traj.x_m[sel] - traj.target_x_m[sel],
                          traj.y_m[sel] - traj.target_y_m[sel])[order]
                 - float(run.scenario.guidance.standoff_radius_m))
    bad = np.flatnonzero(~(err <= RANGE_TOLERANCE_M))
    if len(bad) == 0:
        return float(t[0])
    if bad[-1] == len(t) - 1:
        return None
    return float(t[bad[-1] + 1])


def _stub_summaries(run: FleetRun, vehicle: str) -> list[dict[str, Any]]:
    plan = next(p for p in run.plans if p.vehicle == vehicle)
    paths = [*sorted(plan.log_dir.glob("summary-*.json")), plan.log_dir / "summary.json"]
    return [json.loads(p.read_text(encoding="utf-8")) for p in paths if p.exists()]


def _opt_round(value: float | None, digits: int = 1) -> float | None:
    return None if value is None or not math.isfinite(value) else round(value, digits)


def judge(fault: Fault, run: FleetRun, logs: dict[str, Path], duration_s: float,
          wall_s: float) -> FaultResult:
    metrics, _ = ground_truth_metrics(run, duration_s)
    recovery_bound, range_bound = fault.bounds_s(run.lockstep)
    # A one-off fault knocks vehicles off the circle after they settled: the time to settle
    # again is its recovery (bounded below), not the guidance issue's first settle time.
    metrics = judge_metrics(metrics, settle_time_max_s=300.0 if fault.at_s is None
                            else math.inf)
    failures = list(metrics["failures"])
    vehicles = metrics["vehicles"]
    gaps = metrics["fleet"]["phase_gap_deg"]
    clearances = [m["min_clearance_m"] for m in vehicles.values()
                  if m.get("min_clearance_m") is not None]
    result = FaultResult(
        fault=fault.name, what=fault.what, passed=False, failures=failures,
        settle_s={n: _opt_round(m["settle_time_s"]) for n, m in vehicles.items()},
        range_error_max_m={n: _opt_round(m["range_error_max_m"]) for n, m in vehicles.items()},
        range_error_final_m={n: _opt_round(m["range_error_final_m"])
                             for n, m in vehicles.items()},
        metrics_verdict=metrics["verdict"],
        phase_gap_deg=(_opt_round(gaps["min"]), _opt_round(gaps["max"])),
        phase_gap_desired_deg=metrics["fleet"]["phase_gap_desired_deg"],
        min_clearance_m=_opt_round(min(clearances)) if clearances else None,
        phase_settle_s=_opt_round(metrics["fleet"]["phase_settle_time_s"]),
        wall_s=round(wall_s, 1), out_dir=str(run.out_dir))
    end_s = _fault_end_s(fault, run)
    affected = list(fault.affected) or [p.vehicle for p in run.plans]
    checks = result.checks
    if fault.impair:
        stats = {}
        for p in run.plans:
            path = p.log_dir.parent / f"impair-{p.sysid}" / "stats.json"
            if path.exists():
                s = json.loads(path.read_text(encoding="utf-8"))
                stats[p.vehicle] = {d: {k: v for k, v in s[d].items() if v}
                                    for d in ("down", "up")}
        checks["proxy"] = stats
        if len(stats) != len(impair_for(fault, [p.vehicle for p in run.plans])):
            failures.append("proxy: counters missing (a proxy did not end cleanly)")
    if fault.action is not None and fault.action.startswith("end"):
        # Lost for good: the others' phase gaps must settle to the new spacing.
        settle = metrics["fleet"]["phase_settle_time_s"]
        assert fault.at_s is not None
        result.recovery_phase_s = (None if settle is None
                                   else _opt_round(max(0.0, settle - fault.at_s)))
        if result.recovery_phase_s is None:
            failures.append("recovery: the remaining vehicles' phase never settled")
        elif (recovery_bound is not None and result.recovery_phase_s > recovery_bound):
            failures.append(f"recovery: phase settled {result.recovery_phase_s:.0f} s after "
                            f"the loss > {recovery_bound:g} s")
    elif end_s is not None:
        if fault.action is not None and not run.restarts:
            failures.append(f"{fault.action}: did not happen")
        commanded: list[float | None] = []
        in_range: list[float | None] = []
        traj = run.merged_trajectory(duration_s)  # read once, not per vehicle
        for v in affected:
            sent = _commanded_again_s(_ticks(logs, v), end_s)
            entered = _in_offboard_again_s(run, v, end_s)
            again = None if sent is None or entered is None else max(sent, entered)
            commanded.append(None if again is None else again - end_s)
            good = _in_range_for_good_s(run, traj, v, end_s)
            in_range.append(None if good is None else good - end_s)
        result.recovery_commanded_s = (None if None in commanded
                                       else _opt_round(max(c for c in commanded if c is not None)))
        result.recovery_range_s = (None if None in in_range
                                   else _opt_round(max(r for r in in_range if r is not None)))
        for label, value, bound in (
                ("commanded in OFFBOARD", result.recovery_commanded_s, recovery_bound),
                ("back within the range tolerance", result.recovery_range_s, range_bound)):
            if value is None:
                failures.append(f"recovery: never {label} after the fault")
            elif bound is not None and value > bound:
                failures.append(f"recovery: {label} {value:.0f} s after the fault > {bound:g} s")
        events = _events(logs)
        checks["stale_events"] = sum(1 for e in events if e.get("event", "").startswith(
            "stale data") and e.get("t_s", 0) >= (fault.at_s or 0))
        if fault.name.startswith("outage") and checks["stale_events"] == 0:
            failures.append("outage: the companion never saw its data go stale")
    if fault.action == "crash-restart companion":
        _check_no_duplicate_commands(run, logs, result)
    result.passed = not failures
    return result


def _check_no_duplicate_commands(run: FleetRun, logs: dict[str, Path],
                                 result: FaultResult) -> None:
    """After the restart: no arm command (the stub's command times); a mode
    request only for a vehicle that left OFFBOARD while the companion was down, and then one
    accepted request (companion's events) and one commanded entry into OFFBOARD (the stub's
    mode transitions)."""
    _, down_at, up_at = run.restarts[-1]
    events = _events(logs)
    restarted = [e for e in events if str(e.get("event", "")).startswith("restarted:")]
    result.checks["restart_events"] = sorted({str(e["event"]) for e in restarted})
    if not restarted:
        result.failures.append("companion restart: the new process restored no vehicle")
    for p in run.plans:
        arms = 0  # arm commands the stub received after the old companion went down
        entries = 0
        for summary in _stub_summaries(run, p.vehicle):
            arms += sum(1 for t in summary.get("command_times_s", {}).get(ARM_COMMAND, [])
                        if t >= down_at)
            entries += sum(1 for t in summary.get("mode_transitions", [])
                           if t["to_mode"] == "OFFBOARD" and t["reason"] == "command"
                           and down_at <= t["t_s"])
        mine = [e for e in events if e.get("vehicle") == p.vehicle and e["t_s"] >= up_at]
        requests = sum(1 for e in mine if str(e.get("event", "")).endswith(" requested")
                       and e.get("result") == "ACCEPTED")
        re_arms = sum(1 for e in mine if e.get("event") == "arm")
        left = any(str(e.get("event", "")).startswith("restarted: offboard lost")
                   for e in mine)
        want = 1 if left else 0
        result.checks[f"{p.vehicle}_after_restart"] = {
            "arm_commands": arms, "re_arms": re_arms, "mode_requests_accepted": requests,
            "offboard_entries": entries, "left_offboard": left}
        if arms or re_arms:
            result.failures.append(f"{p.vehicle}: {arms} arm commands reached the stub after "
                                   f"the restart, {re_arms} logged (expected none: it was "
                                   "armed)")
        if requests != want or entries != want:
            result.failures.append(
                f"{p.vehicle}: {requests} accepted mode requests and {entries} entries into "
                f"OFFBOARD after the restart, expected {want} (it "
                f"{'left' if left else 'stayed in'} OFFBOARD)")
