"""The fault matrix: the paper scenario end to end (stubs, companion, real UDP) under one fault
at a time, judged from the stubs' ground truth.

Faults (``FAULTS``; durations and times are mission seconds, the proxy and the stubs run on
mission time):

* ``loss-10``, ``loss-30``: 10 % / 30 % of datagrams lost, both directions, every vehicle;
* ``delay-100ms``: 100 ms +- 50 ms (uniform) one-way delay, both directions, every vehicle;
* ``dup-reorder``: 20 % duplicated and 20 % reordered, both directions, every vehicle;
* ``outage-3s``: nothing passes uav2's link for 3 s from t = 300 s;
* ``stub-restart``: uav2's stub ended (SIGTERM) at 300 s and a new process started with the
  same sysid and ports, picking the vehicle up where the old one left it (``--resume-flight``);
* ``companion-restart``: the companion killed (SIGKILL: a crash) at 300 s and started again on
  the same config and log folder: it rebuilds its state from telemetry (companion/run_state.py)
  and must not repeat an arm or a mode request already in effect;
* ``broker-restart``: distributed mode (a companion per vehicle, the target from the bus); the
  broker ended at 300 s and started again 5 s later on the same port;
* ``vehicle-lost``: uav2's stub ended for good at 250 s; the other two re-space to 180 deg.

Every run has ``offboard.resume: after-own-loss`` (the launcher's companion config): losses
the companion caused itself are resumed; a takeover never is.

Per fault a row: the guidance metrics (settle time, final range error, phase gaps, minimum
obstacle clearance) from ground truth, the recovery (mission seconds from the end of the fault
until the affected vehicles are commanded in OFFBOARD again, and until they are back within
the range tolerance for good; for a lost vehicle, until the others' phase gaps settle), and
pass/fail: the guidance criteria (``metrics_pass``), recovery within the fault's stated bound,
and the fault's own checks (it happened; no duplicate commands after a companion restart).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.analysis.metrics import RANGE_TOLERANCE_M, metrics_pass
from companion.analysis.trajectory import Trajectory
from sim.fleet.run import FleetRun
from sim.fleet.runs import distributed_fleet, fleet_with_companion, ground_truth_metrics, read_jsonl

Action = Callable[[FleetRun], Awaitable[None]]

ARM_COMMAND = "400"        # MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE_COMMAND = "176"   # MAV_CMD_DO_SET_MODE


@dataclass(frozen=True)
class Fault:
    """One row of the matrix."""

    name: str
    what: str
    impair: dict[str, list[str]] = field(default_factory=dict)
    """Vehicle name ("*": every vehicle) -> ``sim impair`` options."""
    at_s: float | None = None
    """When the fault strikes (mission s); None: for the whole run."""
    lasts_s: float = 0.0
    """How long it lasts (mission s) where it is a window (an outage)."""
    action: str | None = None
    """"restart <process>", "crash-restart <process>", "end <process>" at ``at_s``."""
    down_s: float = 0.0
    """How long a restarted process stays down (mission s)."""
    affected: tuple[str, ...] = ()
    """Vehicles whose recovery is measured (empty: every vehicle)."""
    recovery_bound_s: float | None = None
    """The stated time (mission s, README) until the affected vehicles are commanded in
    OFFBOARD again (a lost vehicle: until the others' phase gaps settle); slower fails. In
    lockstep, where a row gives the same figures every time: 2-3x the measured figure."""
    range_bound_s: float | None = None
    """The stated time until they are back within the range tolerance for good (lockstep)."""
    real_time_bounds_s: tuple[float | None, float | None] = (None, None)
    """``recovery_bound_s`` and ``range_bound_s`` for a run on the wall clock (--real-time):
    wider, since there a restarted process's start (1-2 wall s of Python imports) costs
    mission time and the machine's stalls shift every figure."""

    def bounds_s(self, lockstep: bool) -> tuple[float | None, float | None]:
        return ((self.recovery_bound_s, self.range_bound_s) if lockstep
                else self.real_time_bounds_s)
    distributed: bool = False
    time_scale: float = 10.0
    duration_s: float | None = None
    """Mission seconds of the run (None: 600 for faults that last the whole run, 900 for
    one-off faults: the paper's phase keeping takes 300-400 s to re-space a scrambled fleet)."""

    @property
    def run_s(self) -> float:
        if self.duration_s is not None:
            return self.duration_s
        return 600.0 if self.at_s is None else 900.0


def _all(*options: str) -> dict[str, list[str]]:
    return {"*": list(options)}


FAULTS: tuple[Fault, ...] = (
    Fault("loss-10", "10 % loss, both directions", _all("--loss", "0.1")),
    Fault("loss-30", "30 % loss, both directions", _all("--loss", "0.3")),
    Fault("delay-100ms", "100 +- 50 ms delay, both directions",
          _all("--delay", "0.1", "--jitter", "0.05")),
    Fault("dup-reorder", "20 % duplicated, 20 % reordered",
          _all("--duplicate", "0.2", "--reorder", "0.2")),
    # At time scale 5 the run's widened watchdogs (telemetry 1.5 s, COM_OF_LOSS_T 1.8 s) are
    # shorter than the outage, so it does stop the stream and trip the failsafe.
    Fault("outage-3s", "3 s outage on uav2's link", {"uav2": ["--outage", "300,3"]},
          at_s=300.0, lasts_s=3.0, affected=("uav2",), recovery_bound_s=5.5, range_bound_s=45.0,
          real_time_bounds_s=(10.0, 60.0), time_scale=5.0),
    # Down for 5 s: a PX4 SITL reboot takes longer than that, and a real-time run's process
    # start alone takes 1-2 wall s (10-20 mission s at time scale 10); a lockstep start takes
    # no mission time, so the down time is stated.
    Fault("stub-restart", "uav2's stub restarted (new process, same sysid)", at_s=300.0,
          action="restart stub-2", down_s=5.0, affected=("uav2",), recovery_bound_s=3.0,
          range_bound_s=5.0, real_time_bounds_s=(30.0, 120.0)),
    # Down for 5 s: systemd's RestartSec (scripts/companion.service) after the crash.
    Fault("companion-restart", "companion killed and restarted", at_s=300.0,
          action="crash-restart companion", down_s=5.0, recovery_bound_s=15.0,
          range_bound_s=135.0, real_time_bounds_s=(45.0, 180.0)),
    # (back in range 15.1 s after the broker's return with 25 ms steps, 47.1 s with 50 ms)
    Fault("broker-restart", "broker down 5 s and restarted (distributed)", at_s=300.0,
          action="restart broker", down_s=5.0, recovery_bound_s=2.0, range_bound_s=45.0,
          real_time_bounds_s=(30.0, 120.0), distributed=True, time_scale=5.0),
    # (1.6x the measured 160 s: 2x would pass a run that never re-spaced before its end)
    Fault("vehicle-lost", "uav2 lost for good", at_s=250.0, action="end stub-2",
          affected=("uav2",), recovery_bound_s=250.0, real_time_bounds_s=(250.0, None),
          duration_s=600.0),
)
FAULT_NAMES = tuple(f.name for f in FAULTS)


@dataclass
class FaultResult:
    """One printed row, also written to DIR/faults.json."""

    fault: str
    what: str
    passed: bool
    failures: list[str]
    settle_s: dict[str, float | None]
    final_range_error_m: dict[str, float | None]
    phase_gap_deg: tuple[float | None, float | None]
    phase_gap_desired_deg: list[float] | None
    min_clearance_m: float | None
    recovery_commanded_s: float | None = None
    recovery_range_s: float | None = None
    recovery_phase_s: float | None = None
    """Vehicle lost for good: from the loss until the others' phase gaps settle."""
    phase_settle_s: float | None = None
    """Mission time from which the fleet's phase gaps stay within tolerance."""
    checks: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    out_dir: str = ""


def fault_by_name(name: str) -> Fault:
    for f in FAULTS:
        if f.name == name:
            return f
    raise KeyError(f"no fault {name!r} (faults: {', '.join(FAULT_NAMES)})")


def _impair_for(fault: Fault, vehicles: Sequence[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for name in vehicles:
        opts = fault.impair.get(name, fault.impair.get("*"))
        if opts is not None:
            out[name] = list(opts)
    return out


def _action(fault: Fault) -> Action | None:
    if fault.action is None or fault.at_s is None:
        return None
    verb, target = fault.action.split()
    at_s = fault.at_s

    async def act(run: FleetRun) -> None:
        await run.at_mission_s(at_s)  # (lockstep: held there, so it strikes at at_s exactly)
        if verb == "end":
            await run.end_process(target)
        else:
            await run.restart_process(target, crash=verb == "crash-restart",
                                      down_s=fault.down_s, ready_timeout_s=60.0)
    return act


async def run_fault(fault: Fault, mapping: dict[str, Any], out: Path, *,
                    duration_s: float | None = None, time_scale: float | None = None,
                    lockstep: bool = True) -> FaultResult:
    """Fly ``mapping`` (the paper scenario) under ``fault`` (its own duration and time scale
    unless given; in lockstep unless ``lockstep`` is False); the row, from ground truth."""
    ts = fault.time_scale if time_scale is None else time_scale
    duration_s = fault.run_s if duration_s is None else duration_s
    names = [str(v["name"]) for v in mapping["vehicles"]]
    impair = _impair_for(fault, names)
    started = time.monotonic()
    if fault.distributed:
        run = await distributed_fleet(mapping, out, time_scale=ts, duration_s=duration_s,
                                      during=_action(fault), impair=impair, lockstep=lockstep)
        logs = {n: out / f"companion-{n}" for n in names}
    else:
        run = await fleet_with_companion(mapping, out, time_scale=ts, duration_s=duration_s,
                                         during=_action(fault), impair=impair,
                                         lockstep=lockstep)
        logs = {n: out / "companion" for n in names}
    wall_s = time.monotonic() - started
    return judge(fault, run, logs, duration_s, wall_s)


# -- judging ---------------------------------------------------------------------------------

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
    return [r for r in read_jsonl(path) if r.get("vehicle") == vehicle]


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
    failures = metrics_pass(metrics, settle_time_max_s=300.0 if fault.at_s is None
                            else math.inf)
    vehicles = metrics["vehicles"]
    gaps = metrics["fleet"]["phase_gap_deg"]
    clearances = [m["min_clearance_m"] for m in vehicles.values()
                  if m.get("min_clearance_m") is not None]
    result = FaultResult(
        fault=fault.name, what=fault.what, passed=False, failures=failures,
        settle_s={n: _opt_round(m["settle_time_s"]) for n, m in vehicles.items()},
        final_range_error_m={n: _opt_round(m["final_range_error_m"])
                             for n, m in vehicles.items()},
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
        if len(stats) != len(_impair_for(fault, [p.vehicle for p in run.plans])):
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


# -- printing --------------------------------------------------------------------------------

def _fmt(value: float | None, unit: str = "") -> str:
    return "-" if value is None else f"{value:g}{unit}"


def _span(values: Sequence[float | None]) -> str:
    known = [v for v in values if v is not None]
    if not known:
        return "-"
    lo, hi = min(known), max(known)
    return f"{lo:g}" if lo == hi else f"{lo:g}-{hi:g}"


TABLE_HEADER = ("| fault | result | settle (s) | final range error (m) | final phase gaps (deg) "
                "| phase settled at (s) | min clearance (m) | recovery: commanded / in range / "
                "re-spaced (s) | wall (s) |")


def table_row(r: FaultResult) -> str:
    gaps = r.phase_gap_deg
    recovery = " / ".join(_fmt(v) for v in (r.recovery_commanded_s, r.recovery_range_s,
                                            r.recovery_phase_s))
    return (f"| {r.fault} | {'PASS' if r.passed else 'FAIL'} | {_span(list(r.settle_s.values()))}"
            f" | {_span(list(r.final_range_error_m.values()))} | {_fmt(gaps[0])}-{_fmt(gaps[1])}"
            f" | {_fmt(r.phase_settle_s)} | {_fmt(r.min_clearance_m)} | {recovery}"
            f" | {r.wall_s:g} |")


def write_results(results: Sequence[FaultResult], path: Path) -> None:
    path.write_text(json.dumps([asdict(r) for r in results], indent=2) + "\n",
                    encoding="utf-8")


__all__ = ["FAULTS", "FAULT_NAMES", "TABLE_HEADER", "Fault", "FaultResult", "fault_by_name",
           "judge", "run_fault", "table_row", "write_results"]
