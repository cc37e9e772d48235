#!/usr/bin/env python3
"""Benchmark of the companion's tick log (``ticks.jsonl``): CPU per vehicle and MB per minute.

The records come from a real run's tick log (``--ticks``, default: a short lockstep paper run
made here with ``sim fleet``): each recorded tick's vehicles are cycled to N vehicles, and
each tick is built exactly as FleetService._tick builds it (``tick_record`` from a TickResult
of those values, then the service's own fields), then written through a JsonlLog to a
temporary file: v1 one line per vehicle, v2 (``companion.tick_log``) one columnar line per
tick. Reported per vehicle-tick (µs: ``build`` the records or columns, ``total`` with
serialising and writing) and as a share of a core per vehicle at 20 Hz, with the bytes per
minute at 20 Hz.
Formats: ``v1`` a line per vehicle; ``v2r`` v2 made from v1 records (``tick_line``); ``v2`` as
the service writes it (``tick_columns`` from the tick's arrays, ``columns_line``).

Usage: .venv/bin/python scripts/bench_ticklog.py [--sizes 3,50,200] [--ticks PATH] [--seconds 5]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from companion.fleet.fleet_guidance import tick_columns, tick_record  # noqa: E402
from companion.guidance.safety import REASONS  # noqa: E402
from companion.logs import JsonlLog  # noqa: E402
from companion.targets import TargetState  # noqa: E402
from companion.tick_log import columns_line, read_ticks, tick_line  # noqa: E402

RATE_HZ = 20.0
SERVICE_FIELDS = ("t_s", "wall_s", "sysid", "setpoint", "lifecycle", "mode", "armed",
                  "commandable", "blocked", "watchdog", "wind")


def recorded_ticks(path: Path) -> list[list[dict[str, Any]]]:
    """The log's records grouped by tick (v1 or v2 alike)."""
    return [list(g) for _, g in itertools.groupby(read_ticks(path), key=lambda r: r["t_s"])]


def _nan(x: Any) -> float:
    return float("nan") if x is None else float(x)


def tick_input(records: list[dict[str, Any]], n: int) -> tuple[Any, list[dict[str, Any]]]:
    """A TickResult stand-in for n vehicles (the recorded ones cycled) and each vehicle's
    service fields: what FleetService._tick has in hand before it builds the records."""
    rows = [records[i % len(records)] for i in range(n)]
    states = [r.get("state") or {} for r in rows]
    bits = {name: bit for bit, name in REASONS.items()}

    def col(key: str, src: list[dict[str, Any]] | None = None) -> np.ndarray:
        return np.array([_nan(s.get(key)) for s in (src or rows)])

    flags = [r["flags"] for r in rows]
    commands = SimpleNamespace(
        phase_rad=col("phase_rad"), range_m=col("range_m"),
        phase_error_rad=col("phase_error_rad"), heading_rad=col("desired_heading_rad"),
        airspeed_m_s=col("airspeed_m_s"), turn_rate_rad_s=col("turn_rate_rad_s"),
        climb_rate_m_s=col("climb_rate_m_s"), field_speed_m_s=col("field_speed_m_s"),
        **{k: np.array([f[k] for f in flags]) for k in (
            "emergency", "stagnation", "target_guard", "obstacles_active", "safety_override",
            "infeasible")},
        infeasible_reason=np.array([sum(bits[x] for x in f["infeasible_reasons"])
                                    for f in flags]))
    t = rows[0]["target"]
    result = SimpleNamespace(
        commands=commands, fresh=[r.get("state") is not None for r in rows],
        state_age_s=col("state_age_s"),
        positions_m=np.array([[_nan(s.get("x_m")), _nan(s.get("y_m"))] for s in states]),
        altitudes_m=col("h_m", states), headings_rad=col("psi_rad", states),
        fence=None, vehicle_targets=None,
        target=TargetState(t["x_m"], t["y_m"], t["vx_m_s"], t["vy_m_s"]))
    result.target_of = lambda i: result.target
    result.target_stale_of = lambda i: False
    service = [{k: r.get(k) for k in SERVICE_FIELDS} | {"sysid": i + 1}
               for i, r in enumerate(rows)]
    return result, service


def build(result: Any, service: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The records as FleetService._tick builds them for format 1."""
    out = []
    for i, fields in enumerate(service):
        record = tick_record(result, i, f"uav{i + 1}")
        record.update(fields)
        out.append(record)
    return out


def build_columns(result: Any, service: list[dict[str, Any]]) -> dict[str, Any]:
    """The line as FleetService._log_tick builds it for format 2."""
    n = len(service)
    columns, none = tick_columns(result, n)
    first = service[0]
    columns |= {
        "sysid": [f["sysid"] for f in service], "setpoint": [f["setpoint"] for f in service],
        "lifecycle": [f["lifecycle"] for f in service], "mode": [f["mode"] for f in service],
        "armed": [f["armed"] for f in service],
        "commandable": [f["commandable"] for f in service],
        "blocked": [f["blocked"] for f in service],
        "watchdog.telemetry_stale": [not x for x in result.fresh[:n]],
        "watchdog.target_stale": [result.target_stale_of(i) for i in range(n)]}
    return columns_line([f"uav{i + 1}" for i in range(n)], columns, none,
                        {k: first[k] for k in ("t_s", "wall_s", "wind")})


def measure(ticks: list[list[dict[str, Any]]], n: int, version: int, seconds: float,
            folder: Path) -> dict[str, float]:
    inputs = [tick_input(g, n) for g in ticks]
    path = folder / f"ticks-{n}-{version}.jsonl"
    log = JsonlLog(path)
    built = 0
    t_build = t_all = 0.0
    deadline = time.perf_counter() + seconds
    for result, service in itertools.cycle(inputs):
        t0 = time.perf_counter()
        if version == 1:
            records = build(result, service)
            t1 = time.perf_counter()
            for r in records:
                log.write(r)
        elif version == 0:  # v2 from v1 records (tick_line): the records' cost stays
            records = build(result, service)
            t1 = time.perf_counter()
            log.write(tick_line(records))
        else:
            line = build_columns(result, service)
            t1 = time.perf_counter()
            log.write(line)
        t2 = time.perf_counter()
        t_build += t1 - t0
        t_all += t2 - t0
        built += 1
        if t2 > deadline and built >= len(inputs):
            break
    log.close()
    vt = built * n
    per_tick_bytes = path.stat().st_size / built
    path.unlink()
    return {"build_us": 1e6 * t_build / vt, "total_us": 1e6 * t_all / vt,
            "core_pct_per_vehicle": 100 * RATE_HZ * t_all / vt,
            "mb_per_min": per_tick_bytes * RATE_HZ * 60 / 1e6}


def make_run(folder: Path) -> Path:
    out = folder / "run"
    subprocess.run([sys.executable, "-m", "sim.cli", "fleet", str(ROOT / "configs/paper.yaml"),
                    "--out", str(out), "--companion", "--lockstep", "--duration", "30"],
                   check=True, cwd=ROOT, stdout=subprocess.DEVNULL,
                   env=os.environ | {"PYTHONPATH": str(ROOT)})
    return out / "companion" / "ticks.jsonl"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="3,50,200")
    ap.add_argument("--ticks", type=Path, help="a run's ticks.jsonl (default: make a run)")
    ap.add_argument("--seconds", type=float, default=5.0, help="per size and version")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        ticks = recorded_ticks(args.ticks or make_run(folder))
        print(f"python {platform.python_version()}, {platform.processor() or platform.machine()}"
              f", load average {os.getloadavg()[0]:.2f}, {len(ticks)} recorded ticks")
        print(f"{'N':>4} {'fmt':>3} {'build us':>9} {'total us':>9} {'core %/veh':>10} "
              f"{'MB/min':>8}")
        results = {}
        for n in (int(s) for s in args.sizes.split(",")):
            for version in (1, 0, 2):
                r = measure(ticks, n, version, args.seconds, folder)
                label = {1: "v1", 0: "v2r", 2: "v2"}[version]
                results[f"{n}/{label}"] = r
                print(f"{n:>4} {label:>3} {r['build_us']:>9.1f} {r['total_us']:>9.1f} "
                      f"{r['core_pct_per_vehicle']:>10.3f} {r['mb_per_min']:>8.2f}")
        print(json.dumps(results))


if __name__ == "__main__":
    main()
