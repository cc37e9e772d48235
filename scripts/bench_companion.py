#!/usr/bin/env python3
"""Benchmark of one companion process guiding n vehicles over real UDP against one stub host
process (``sim stub --vehicles``), both on this machine, at time scale 1 (prints figures).

Each size flies the swarm scenario of scripts/make_swarm_scenario.py cut to n vehicles (groups of
10, or of 5, or one group; every vehicle starting on its circle, spaced) for ``--seconds`` after
a settling time, and prints, against the targets and an idle asyncio 20 Hz loop measured in the
same run:

- CPU per vehicle of the companion (utime + stime from /proc over the window / window / n) and of
  the stub host; the companion's and host's resident memory (VmRSS) at the window's end;
- setpoint interval jitter (|interval between a vehicle's consecutive setpoints - 50 ms|, from the
  tlog stamps): p50 over all, p99 of the worst vehicle, against the idle loop's p99 + 5 ms;
- telemetry-to-setpoint latency: the age of the newest GLOBAL_POSITION_INT when each setpoint
  went out (tlog stamps), p50 against one tick (50 ms);
- the start-up (connect, rates, identification, parameter reads of every vehicle: the
  companion's "vehicles started" line) against 30 s;
- log bytes per minute (the companion's log folder's growth over the window).

Usage: .venv/bin/python scripts/bench_companion.py [--sizes 3,15,50,100,200] [--seconds 30]
       [--shared-link] [--repeat N]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import re
import struct
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from companion.exit_codes import ExitCode  # noqa: E402
from sim.fleet.companion_config import (  # noqa: E402
    companion_config_mapping,
    companion_process,
    process_log_dir,
)
from sim.fleet.plans import HOST_DIR, PortScheme, plan_stubs, share_links  # noqa: E402
from sim.fleet.ports import free_port_bases  # noqa: E402
from sim.fleet.run import FleetRun  # noqa: E402
from sim.world.scenario import scenario_from_mapping  # noqa: E402
from sim.world.swarm import swarm_mapping  # noqa: E402

PERIOD_S = 0.05
"""The companion's guidance period (20 Hz)."""
COMPANION_CPU_TARGET_PCT = 0.5
"""Per vehicle, at 200 vehicles (one core for 200)."""
HOST_CPU_TARGET_PCT = 0.25
JITTER_ALLOWANCE_MS = 5.0
"""Over the idle loop's p99."""
STARTUP_TARGET_S = 30.0
SETTLE_S = 5.0
"""Mission seconds after the last vehicle's start-up (and mission time 0) before the window."""
SETPOINT_MSG_ID = 84  # SET_POSITION_TARGET_LOCAL_NED
POSITION_MSG_ID = 33  # GLOBAL_POSITION_INT
COMPANION_COMPID = 191
_STAMP = struct.Struct(">Q")


def scan_tlog(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps s, message ids, component ids) of a tlog's frames, read from the headers only
    (a full decode of 200 vehicles' tlogs would take longer than the run)."""
    data = path.read_bytes()
    stamps: list[float] = []
    ids: list[int] = []
    comps: list[int] = []
    i, n = 0, len(data)
    while i + 8 + 8 <= n:
        (us,) = _STAMP.unpack_from(data, i)
        j = i + 8
        marker = data[j]
        if marker == 0xFD:
            size = 12 + data[j + 1] + (13 if data[j + 2] & 1 else 0)
            msg_id = data[j + 7] | (data[j + 8] << 8) | (data[j + 9] << 16)
            comp = data[j + 6]
        elif marker == 0xFE:
            size = 8 + data[j + 1]
            msg_id, comp = data[j + 5], data[j + 4]
        else:
            break
        stamps.append(us / 1e6)
        ids.append(msg_id)
        comps.append(comp)
        i = j + size
    return np.array(stamps), np.array(ids), np.array(comps)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _tree_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


@dataclass
class Row:
    n: int
    companion_cpu_pct: float
    host_cpu_pct: float
    jitter_p50_ms: float
    jitter_p99_worst_ms: float
    jitter_p99_all_ms: float
    latency_p50_ms: float
    latency_p99_ms: float
    startup_s: float
    log_mb_min: float
    companion_rss_mib: float
    host_rss_mib: float
    setpoint_share: float
    """Setpoints sent in the window / the 20 Hz schedule's count (1.0: none skipped)."""


def _startup_s(err_log: Path) -> float:
    for line in err_log.read_text(encoding="utf-8", errors="replace").splitlines():
        if "vehicles started" in line:
            m = re.search(r"wall_s[=\": ]+([0-9.]+)", line)
            if m:
                return float(m.group(1))
    return float("nan")


async def run_fleet(n: int, seconds: float, out: Path, shared: bool, coalesce: bool) -> Row:
    lead_s = 4.0 + 0.03 * n
    total_s = SETTLE_S + seconds + STARTUP_TARGET_S  # (the mission outlasts the window)
    mapping = swarm_mapping(n, total_s)
    scn = scenario_from_mapping(mapping, "bench")
    bases = free_port_bases(n)
    plans = plan_stubs(scn, out, PortScheme(bases[0], bases[1], bases[2], bases[3], gcs=False),
                       mission_s=total_s + 5.0)
    if shared:
        plans = share_links(plans)
    run = FleetRun(scn, out, plans, epoch_utc=time.time() + lead_s, time_scale=1.0,
                   lead_wall_s=lead_s, host_stubs=True,
                   stub_extra=["--coalesce"] if coalesce else [])
    cfg = companion_config_mapping(scn, plans, epoch_utc=run.epoch_utc, time_scale=1.0,
                                   duration_s=total_s + 1.0, scenario_source=mapping)
    out.mkdir(parents=True, exist_ok=True)
    (out / "c.yaml").write_text(yaml.safe_dump(cfg), encoding="utf-8")
    log_dir = out / "companion"
    companion = companion_process(out / "c.yaml", log_dir)
    run.add_process(companion)
    await run.start(ready_timeout_s=180)
    host = run.process(HOST_DIR)
    err_log = process_log_dir(log_dir) / "err.log"
    try:
        # the window opens SETTLE_S after the last vehicle's start-up (and mission time 0)
        while math.isnan(_startup_s(err_log)) and companion.running:
            await asyncio.sleep(0.2)
        await run.run_until(max(run.mission_time_s(), 0.0) + SETTLE_S)
        assert companion.pid is not None and host.pid is not None
        t0_mission = run.mission_time_s()
        c0, h0, w0 = _cpu_s(companion.pid), _cpu_s(host.pid), time.monotonic()
        b0 = _tree_bytes(log_dir)
        await run.run_until(t0_mission + seconds)
        c1, h1, w1 = _cpu_s(companion.pid), _cpu_s(host.pid), time.monotonic()
        b1 = _tree_bytes(log_dir)
        t1_mission = run.mission_time_s()
        rss_c, rss_h = _rss_mib(companion.pid), _rss_mib(host.pid)
    finally:
        await run.stop()
    wall_s = w1 - w0
    a_utc, b_utc = run.epoch_utc + t0_mission, run.epoch_utc + t1_mission
    jitter_all: list[np.ndarray] = []
    worst_p99 = 0.0
    latency: list[np.ndarray] = []
    sent = 0
    for p in plans:
        stamps, ids, comps = scan_tlog(log_dir / f"{p.vehicle}.tlog")
        inside = (stamps >= a_utc) & (stamps <= b_utc)
        sends = stamps[inside & (ids == SETPOINT_MSG_ID) & (comps == COMPANION_COMPID)]
        sent += len(sends)
        if len(sends) > 2:
            jitter = np.abs(np.diff(sends) - PERIOD_S) * 1e3
            jitter_all.append(jitter)
            worst_p99 = max(worst_p99, float(np.percentile(jitter, 99)))
        samples = stamps[(ids == POSITION_MSG_ID) & (comps != COMPANION_COMPID)]
        k = np.searchsorted(samples, sends) - 1
        ok = k >= 0
        latency.append((sends[ok] - samples[k[ok]]) * 1e3)
    jit = np.concatenate(jitter_all) if jitter_all else np.array([np.nan])
    lat = np.concatenate(latency) if latency else np.array([np.nan])
    return Row(
        n=n, companion_cpu_pct=100.0 * (c1 - c0) / wall_s / n,
        host_cpu_pct=100.0 * (h1 - h0) / wall_s / n,
        jitter_p50_ms=float(np.percentile(jit, 50)), jitter_p99_worst_ms=worst_p99,
        jitter_p99_all_ms=float(np.percentile(jit, 99)),
        latency_p50_ms=float(np.percentile(lat, 50)),
        latency_p99_ms=float(np.percentile(lat, 99)),
        startup_s=_startup_s(err_log),
        log_mb_min=(b1 - b0) / 1e6 / (wall_s / 60.0),
        companion_rss_mib=rss_c, host_rss_mib=rss_h,
        setpoint_share=sent / (n * (t1_mission - t0_mission) / PERIOD_S))


async def idle_loop_jitter(seconds: float) -> tuple[float, float]:
    """p50/p99 jitter (ms) of a bare asyncio 20 Hz loop doing nothing: the machine's floor."""
    stamps = []
    t_next = time.monotonic()
    end = t_next + seconds
    while t_next < end:
        t_next += PERIOD_S
        await asyncio.sleep(max(t_next - time.monotonic(), 0.0))
        stamps.append(time.time())
    jitter = np.abs(np.diff(stamps) - PERIOD_S) * 1e3
    return float(np.percentile(jitter, 50)), float(np.percentile(jitter, 99))


def verdicts(r: Row, idle_p99_ms: float) -> list[tuple[str, bool]]:
    """(what, passed) of every target for one row (the CPU targets are the 200-vehicle
    ones: a smaller fleet's fixed costs weigh more per vehicle, shown but not judged)."""
    out = [(f"jitter p99 worst vehicle {r.jitter_p99_worst_ms:.1f} <= idle {idle_p99_ms:.1f} "
            f"+ {JITTER_ALLOWANCE_MS:g} ms", r.jitter_p99_worst_ms <= idle_p99_ms
            + JITTER_ALLOWANCE_MS),
           (f"latency p50 {r.latency_p50_ms:.1f} <= {PERIOD_S * 1e3:g} ms",
            r.latency_p50_ms <= PERIOD_S * 1e3),
           (f"start-up {r.startup_s:.1f} <= {STARTUP_TARGET_S:g} s",
            r.startup_s <= STARTUP_TARGET_S)]
    if r.n >= 200:
        out += [(f"companion {r.companion_cpu_pct:.3f} <= {COMPANION_CPU_TARGET_PCT} %/vehicle",
                 r.companion_cpu_pct <= COMPANION_CPU_TARGET_PCT),
                (f"host {r.host_cpu_pct:.3f} <= {HOST_CPU_TARGET_PCT} %/vehicle",
                 r.host_cpu_pct <= HOST_CPU_TARGET_PCT)]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="3,15,50,100,200")
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--shared-link", action="store_true",
                        help="every vehicle on one socket of the host and one companion link")
    parser.add_argument("--coalesce", action="store_true",
                        help="the host packs the frames due in one pass per link into one "
                             "datagram (default: a datagram per frame, as PX4's mavlink module "
                             "and sim fleet's stubs send them)")
    parser.add_argument("--repeat", type=int, default=1, help="runs of each size")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args()
    load = os.getloadavg()[0]
    links = ("one shared link" if args.shared_link else "a port pair per vehicle") + (
        ", frames of a pass coalesced" if args.coalesce else ", a datagram per frame")
    print(f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}, load {load:.2f}; one stub host + one companion at time "
          f"scale 1, 20 Hz guidance, {links}, {args.seconds:g} s windows")
    idle50, idle99 = asyncio.run(idle_loop_jitter(min(args.seconds, 30.0)))
    print(f"idle asyncio 20 Hz loop: jitter p50 {idle50:.2f} ms, p99 {idle99:.2f} ms")
    head = (f"{'n':>4} {'comp %/veh':>10} {'host %/veh':>10} {'jit p50':>7} {'p99 worst':>9} "
            f"{'p99 all':>7} {'lat p50':>7} {'p99':>6} {'start s':>7} {'MB/min':>7} "
            f"{'RSS comp':>8} {'host':>6} {'sent':>6}  verdict")
    print(head)
    rows: list[dict[str, Any]] = []
    failed = False
    for n in (int(s) for s in args.sizes.split(",")):
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as tmp:
                r = asyncio.run(run_fleet(n, args.seconds, Path(tmp), args.shared_link,
                                          args.coalesce))
            checks = verdicts(r, idle99)
            bad = [what for what, ok in checks if not ok]
            failed = failed or bool(bad)
            print(f"{r.n:>4} {r.companion_cpu_pct:>10.3f} {r.host_cpu_pct:>10.3f} "
                  f"{r.jitter_p50_ms:>7.2f} {r.jitter_p99_worst_ms:>9.2f} "
                  f"{r.jitter_p99_all_ms:>7.2f} {r.latency_p50_ms:>7.1f} "
                  f"{r.latency_p99_ms:>6.1f} {r.startup_s:>7.1f} {r.log_mb_min:>7.2f} "
                  f"{r.companion_rss_mib:>8.0f} {r.host_rss_mib:>6.0f} "
                  f"{r.setpoint_share:>6.1%}  {'PASS' if not bad else 'FAIL: ' + '; '.join(bad)}",
                  flush=True)
            rows.append({**r.__dict__, "idle_p99_ms": idle99, "pass": not bad})
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
    print("every row PASS" if not failed else "some rows FAIL (see above)")
    return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
