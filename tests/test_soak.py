"""The 1-hour soak (issue 7, bounded resources; slow tier): the paper scenario for 3600 mission
seconds at time scale 20 (~3 min wall) with 3 stubs and one companion over real UDP, the
companion's logs rotated at a small bound. RSS of every process is sampled from
/proc/<pid>/status; after the warm-up (mission 120 s) it must not grow beyond the bounds below,
the logs must stay within their rotation bound and the guidance must still meet the paper's
criteria at the end of the hour (from the stubs' ground truth; a miss while the VM made the
loop skip over 25 % of its ticks is an xfail naming the cause). ``scripts/soak.py`` runs the
same soak and prints it.
"""

from __future__ import annotations

import asyncio
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.analysis.metrics import RANGE_TOLERANCE_M
from companion.analysis.trajectory import Trajectory
from companion.logs import rotated_set
from sim.fleet.run import FleetRun
from sim.fleet.runs import fleet_with_companion, ground_truth_metrics, read_jsonl
from tests.scenarios import paper_mapping

pytestmark = pytest.mark.process

DURATION_S = 3600.0
TIME_SCALE = 20.0
SETTLE_TIME_MAX_S = 300.0
"""metrics_pass's settle bound: range excursions are looked for after it."""
WARM_UP_S = 120.0
"""RSS before this is start-up (imports, first allocations, the stubs' first log pages)."""
BASELINE_END_S = 600.0
"""The 'first 10 minutes' of the baseline comparison: growth in 120-600 s vs 600-3600 s."""
SAMPLE_EVERY_S = 30.0
MAX_FILE_MB = 2.0
FILES_KEPT = 3
"""A small rotation bound, so that the hour rotates every log (ticks ~140 MB, each tlog ~11 MB)
and the bound itself is checked."""

COMPANION_GROWTH_MAX_KB = 4 * 1024
STUB_GROWTH_MAX_KB = 4 * 1024
"""RSS growth allowed from the warm-up to the end. Measured (docs/benchmarks.md): 0-64 kB for
every process over the hour, RSS ~60 MB. 4 MB still catches a leak of ~60 bytes per guidance
tick (~58 000 ticks) or ~7 bytes per MAVLink frame the companion handles (~650 000)."""
LOOP_SKIPPED_MAX = 0.25
"""Beyond this share of skipped guidance ticks a guidance miss is the machine's, not the hour's
(measured at time scale 20: met at 19, 26 and 31 % skipped, missed at 35 and 36 %)."""
CPU_GROWTH_MAX = 2.0
"""The companion's CPU per mission second in the last 10 minutes against the 120-600 s
baseline: a loop whose work grows with time (a table scanned every tick) shows here even when
RSS does not. Loose, because on this VM the same work costs more CPU when other runs contend
for the cores (measured ratios 1.0-1.34 under load averages 3-6, per-tick CPU flat)."""


def cpu_s(pid: int) -> float | None:
    """utime + stime of a live process (s), None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def rss_kb(pid: int) -> int | None:
    """VmRSS of a live process (kB), None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


@dataclass
class Samples:
    """(mission s, RSS kB) and (mission s, CPU s) per process name."""

    duration_s: float = DURATION_S
    rss: dict[str, list[tuple[float, int]]] = field(default_factory=dict)
    cpu: dict[str, list[tuple[float, float]]] = field(default_factory=dict)

    def _take(self, run: FleetRun, t_s: float) -> None:
        for p in run.processes:
            kb = None if p.pid is None else rss_kb(p.pid)
            cpu = None if p.pid is None else cpu_s(p.pid)
            if kb is not None and cpu is not None:
                self.rss.setdefault(p.name, []).append((t_s, kb))
                self.cpu.setdefault(p.name, []).append((t_s, cpu))

    async def sample(self, run: FleetRun) -> None:
        """Every SAMPLE_EVERY_S mission seconds until the end (the ``during`` callback)."""
        next_s = 0.0
        while (t_s := run.mission_time_s()) < self.duration_s - 1.0:
            if t_s >= next_s:
                self._take(run, t_s)
                next_s = t_s + SAMPLE_EVERY_S
            await asyncio.sleep(0.2)
        self._take(run, run.mission_time_s())  # the last, just before the run ends everything

    def cpu_rate(self, name: str, from_s: float, to_s: float) -> float:
        """CPU seconds per mission second between the samples nearest two times."""
        series = self.cpu[name]
        a = next((x for x in series if x[0] >= from_s), series[-1])
        b = next((x for x in series if x[0] >= to_s), series[-1])
        return (b[1] - a[1]) / (b[0] - a[0]) if b[0] > a[0] else 0.0

    def at(self, name: str, t_s: float) -> int:
        """The first sample at or after ``t_s`` (the last one if none)."""
        series = self.rss[name]
        return next((kb for ts, kb in series if ts >= t_s), series[-1][1])

    def figures(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for name, series in self.rss.items():
            start, base_end, end = (self.at(name, WARM_UP_S), self.at(name, BASELINE_END_S),
                                    series[-1][1])
            out[name] = {"rss_start_kb": start, "rss_end_kb": end,
                         "rss_max_kb": max(kb for _, kb in series),
                         "growth_kb": end - start,
                         "growth_first_10min_kb": base_end - start,
                         "growth_rest_kb": end - base_end,
                         "cpu_per_mission_s_first_10min": self.cpu_rate(
                             name, WARM_UP_S, BASELINE_END_S),
                         "cpu_per_mission_s_last_10min": self.cpu_rate(
                             name, self.duration_s - 600.0, self.duration_s),
                         "samples": len(series)}
        return out


def _range_errors(run: FleetRun, until_s: float) -> tuple[Trajectory, np.ndarray]:
    """The merged ground truth and each sample's |r - r_d| (m)."""
    traj = run.merged_trajectory(until_s)
    standoff_m = float(run.scenario.resolved([p.start[3] for p in run.plans])
                       ["standoff_radius_m"])
    return traj, np.abs(np.hypot(traj.x_m - traj.target_x_m, traj.y_m - traj.target_y_m)
                        - standoff_m)


def range_excursions(run: FleetRun, until_s: float, after_s: float
                     ) -> dict[str, list[tuple[float, float, float]]]:
    """Per vehicle, the stretches after ``after_s`` where the ground-truth range error is
    beyond the metrics' tolerance: (start s, end s, largest error m)."""
    traj, err = _range_errors(run, until_s)
    names, code = traj.vehicle_codes()
    out: dict[str, list[tuple[float, float, float]]] = {}
    for i, name in enumerate(names):
        idx = np.flatnonzero((code == i) & (traj.t_s > after_s) & (err > RANGE_TOLERANCE_M))
        idx = idx[np.argsort(traj.t_s[idx], kind="stable")]
        spans: list[tuple[float, float, float]] = []
        for j in idx:
            t, e = float(traj.t_s[j]), float(err[j])
            if spans and t - spans[-1][1] <= 5.0:
                spans[-1] = (spans[-1][0], t, max(spans[-1][2], e))
            else:
                spans.append((t, t, e))
        out[name] = spans
    return out


def in_tolerance_share(run: FleetRun, until_s: float, after_s: float) -> dict[str, float]:
    """Per vehicle, the share of ground-truth samples after ``after_s`` within the range
    tolerance (the whole-hour picture behind the settle time)."""
    traj, err = _range_errors(run, until_s)
    names, code = traj.vehicle_codes()
    out: dict[str, float] = {}
    for i, name in enumerate(names):
        m = (code == i) & (traj.t_s > after_s)
        out[name] = float(np.mean(err[m] <= RANGE_TOLERANCE_M)) if m.any() else 0.0
    return out


def loop_skipped_share(loop: str | None) -> float:
    """Skipped ticks / all ticks from the companion's "mission ended ticks=.. overruns=..
    skipped_ticks=.." line (1 when there is none)."""
    if loop is None:
        return 1.0
    fields = dict(kv.split("=") for kv in loop.split())
    ticks, skipped = int(fields["ticks"]), int(fields["skipped_ticks"])
    return skipped / max(ticks + skipped, 1)


def log_files(log_dir: Path) -> dict[str, int]:
    return {p.name: p.stat().st_size for p in sorted(log_dir.iterdir())
            if p.suffix in (".jsonl", ".tlog")}


async def soak(out: Path, *, duration_s: float = DURATION_S, time_scale: float = TIME_SCALE,
               max_file_mb: float = MAX_FILE_MB, files_kept: int = FILES_KEPT
               ) -> dict[str, Any]:
    """Fly the soak; the figures as plain data (``run`` holds the FleetRun)."""
    mapping = paper_mapping()
    mapping["duration_s"] = duration_s

    def small_logs(cfg: dict[str, Any]) -> None:
        cfg.setdefault("logging", {}).update(max_file_mb=max_file_mb, files_kept=files_kept)

    samples = Samples(duration_s)
    t0 = time.monotonic()
    run = await fleet_with_companion(mapping, out, time_scale=time_scale,
                                     duration_s=duration_s, edit_companion=small_logs,
                                     during=samples.sample, lockstep=False)
    wall_s = time.monotonic() - t0
    metrics, failures = ground_truth_metrics(run, duration_s)
    log_dir = out / "companion"
    events = [e for part in rotated_set(log_dir / "events.jsonl") for e in read_jsonl(part)]
    resources = next((e for e in reversed(events) if e["event"] == "resources"), None)
    excursions = range_excursions(run, duration_s, SETTLE_TIME_MAX_S)
    stderr = (run.process("companion").log_dir / "err.log").read_text()
    ended = [line for line in stderr.splitlines() if " mission ended " in line]
    return {"run": run, "wall_s": wall_s, "rss": samples.figures(), "metrics": metrics,
            "failures": failures, "log_files": log_files(log_dir),
            "excursions": excursions,
            "in_tolerance": in_tolerance_share(run, duration_s, SETTLE_TIME_MAX_S),
            "stale_events": [e for e in events if e["event"].startswith("stale data")],
            "loop": ended[-1].split(" mission ended ")[1] if ended else None,
            "rotations": sum(e["event"] == "log rotated" for e in events),
            "resources": resources, "samples": samples}


@pytest.mark.slow
def test_one_hour_mission_at_time_scale_20_stays_bounded(tmp_path: Path) -> None:
    result = asyncio.run(soak(tmp_path))
    figures = result["rss"]
    print(json.dumps({k: result[k] for k in ("wall_s", "rss", "log_files", "rotations",
                                             "failures", "in_tolerance", "loop")}, indent=1))
    # Memory: no growth after the warm-up, in the companion and in the stubs.
    companion = figures["companion"]
    assert companion["samples"] >= 0.8 * DURATION_S / SAMPLE_EVERY_S
    assert companion["growth_kb"] <= COMPANION_GROWTH_MAX_KB, companion
    for name, fig in figures.items():
        if name.startswith("stub-"):
            assert fig["growth_kb"] <= STUB_GROWTH_MAX_KB, (name, fig)
    assert (companion["cpu_per_mission_s_last_10min"]
            <= CPU_GROWTH_MAX * companion["cpu_per_mission_s_first_10min"]), companion
    # Logs: rotated, no set beyond files_kept files, no file beyond the bound (a rotation
    # happens before the record that would overflow), the rotations logged as events.
    files = result["log_files"]
    assert all(size <= MAX_FILE_MB * 1e6 for size in files.values()), files
    for stem in ("ticks", "events", "uav1", "uav2", "uav3"):
        suffix = ".tlog" if stem.startswith("uav") else ".jsonl"
        in_set = [n for n in files if n.split(".")[0] == stem and n.endswith(suffix)]
        assert 1 <= len(in_set) <= FILES_KEPT, (stem, in_set)
    resources = result["resources"]
    assert resources is not None
    assert result["rotations"] == sum(st["rotations"] for st in resources["logs"].values()) > 0
    assert resources["logs"]["ticks.jsonl"]["rotations"] > 0
    assert all(c["acks_dropped"] == 0 for c in resources["commands"].values())
    # The guidance at the end of the hour, from the ground truth: the paper's criteria over
    # the final window (range error, phase gaps) and the whole hour (clearance, turn rate).
    # The whole-hour settle time is reported, not asserted: one CPU stall of this shared VM
    # (at time scale 20 a 0.3 s stall is 6 mission s without guidance) moves it to the end.
    problems = [f for f in result["failures"] if "settle time" not in f] + [
        f"{name}: max range error over the last 100 s {m['range_error_max_m']:.1f} m"
        for name, m in result["metrics"]["vehicles"].items()
        if not m["range_error_max_m"] <= RANGE_TOLERANCE_M]
    if not problems:
        return
    # A miss while the loop could not keep up is the VM's, not the hour's: with other runs
    # saturating this 2-core VM the companion skips a third of its ticks at time scale 20. The
    # bounds above are asserted either way.
    skipped = loop_skipped_share(result["loop"])
    why = (problems, result["metrics"]["vehicles"], result["loop"], os.getloadavg())
    if skipped > LOOP_SKIPPED_MAX:
        pytest.xfail(f"guidance missed while the loop skipped {100 * skipped:.0f} % of its "
                     f"ticks: {why}")
    raise AssertionError(why)
