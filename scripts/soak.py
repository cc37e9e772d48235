#!/usr/bin/env python3
"""The 1-hour soak of tests/test_soak.py, with its figures printed (docs/benchmarks.md).

The paper scenario for an hour of mission time at time scale 20 (~3 min wall): 3 stub
autopilots + one companion over real UDP, the companion's logs rotated at a small bound. Prints
per process the RSS at the end of the warm-up (mission 120 s), at the end and its maximum, with
the baseline comparison in the same run (growth in the first 10 minutes, 120-600 s, against
the rest, 600-3600 s); the log files left and their rotations; the companion's counters (its
final ``resources`` event); the guidance metrics from the stubs' ground truth.

Usage: .venv/bin/python scripts/soak.py [--duration 3600] [--time-scale 20] [--out DIR [--force]]
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from companion.exit_codes import ExitCode  # noqa: E402
from companion.logs import FolderInUseError, prepare_output_folder  # noqa: E402
from tests.test_soak import (  # noqa: E402
    DURATION_S,
    FILES_KEPT,
    MAX_FILE_MB,
    TIME_SCALE,
    soak,
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=DURATION_S, help="mission seconds")
    ap.add_argument("--time-scale", type=float, default=TIME_SCALE)
    ap.add_argument("--max-file-mb", type=float, default=MAX_FILE_MB)
    ap.add_argument("--files-kept", type=int, default=FILES_KEPT)
    ap.add_argument("--out", type=Path, default=None,
                    help="run folder, new or empty (default: a temp dir)")
    ap.add_argument("--force", action="store_true", help="clear --out of an earlier run first")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="soak-"))
    try:  # one run, one folder
        prepare_output_folder(out, force=args.force)
    except (FolderInUseError, OSError) as exc:
        print(f"soak: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    print(f"soak: {args.duration:g} mission s at time scale {args.time_scale:g}, logs rotated "
          f"at {args.max_file_mb:g} MB x {args.files_kept} files; {platform.python_version()}, "
          f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}; out {out}")
    load_start = os.getloadavg()
    result = asyncio.run(soak(out, duration_s=args.duration, time_scale=args.time_scale,
                              max_file_mb=args.max_file_mb, files_kept=args.files_kept))
    print(f"wall time {result['wall_s']:.0f} s (the mission at its time scale: "
          f"{args.duration / args.time_scale:.0f} s); load average (1, 5, 15 min) at the start "
          f"{load_start}, at the end {os.getloadavg()}")
    print(f"{'process':<18} {'RSS@120s':>9} {'RSS end':>9} {'max':>9} {'growth':>8} "
          f"{'120-600s':>9} {'600s-end':>9}  (kB)")
    for name, f in result["rss"].items():
        print(f"{name:<18} {f['rss_start_kb']:>9} {f['rss_end_kb']:>9} {f['rss_max_kb']:>9} "
              f"{f['growth_kb']:>8} {f['growth_first_10min_kb']:>9} {f['growth_rest_kb']:>9}")
    series = result["samples"].rss["companion"]
    marks = [next((kb for t, kb in series if t >= m), series[-1][1])
             for m in range(0, int(args.duration) + 1, 600)]
    print(f"companion RSS every 600 mission s (kB): {marks}")
    cpu = result["samples"].cpu["companion"]
    at = [next((x for x in cpu if x[0] >= m), cpu[-1])
          for m in range(0, int(args.duration) + 1, 600)]
    rates = [round((b[1] - a[1]) / (b[0] - a[0]), 4)
             for a, b in itertools.pairwise(at) if b[0] > a[0]]
    print(f"companion CPU s per mission s, each 600 s: {rates}")
    files = result["log_files"]
    print(f"log files left: {len(files)}, {sum(files.values()) / 1e6:.1f} MB in all, largest "
          f"{max(files.values()) / 1e6:.2f} MB; rotation events: {result['rotations']}")
    for name, size in files.items():
        print(f"  {name:<22} {size / 1e6:8.2f} MB")
    res = result["resources"] or {}
    for name, st in (res.get("logs") or {}).items():
        print(f"  {name:<22} written {st['bytes'] / 1e6:8.1f} MB, rotations {st['rotations']}")
    for name, st in (res.get("commands") or {}).items():
        print(f"  {name} commands: {json.dumps(st)}")
    print(f"companion loop: {result['loop']}")
    for name, f in result["rss"].items():
        first, last = f["cpu_per_mission_s_first_10min"], f["cpu_per_mission_s_last_10min"]
        print(f"  {name:<18} CPU s per mission s: 120-600 s {first:.4f}, last 600 s {last:.4f}")
    stale = [(e['vehicle'], e['t_s']) for e in result["stale_events"]]
    print(f"stale-data stops (vehicle, mission s): {stale}")
    for name, spans in result["excursions"].items():
        worst = max((w for _, _, w in spans), default=0.0)
        print(f"  {name}: {len(spans)} range excursions beyond 15 m after 300 s (worst "
              f"{worst:.1f} m), {100 * result['in_tolerance'][name]:.2f} % of the time within")
    for name, m in result["metrics"]["vehicles"].items():
        print(f"  {name}: settle {m['settle_time_s']} s, range error final "
              f"{m['range_error_final_m']:.1f} m, max over the last 100 s "
              f"{m['range_error_max_m']:.1f} m, min clearance {m['min_clearance_m']}")
    fleet = result["metrics"]["fleet"]
    print(f"metrics: {result['metrics']['verdict']} {result['failures'] or ''}; "
          f"phase gap {json.dumps(fleet.get('phase_gap_deg'))}")
    return ExitCode.OK if not result["failures"] else ExitCode.FAILED


if __name__ == "__main__":
    sys.exit(main())
