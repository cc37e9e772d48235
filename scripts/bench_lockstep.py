#!/usr/bin/env python3
"""Benchmark a whole run in lockstep against its CPU floor and a real-time run; prints figures,
asserts nothing.

The paper scenario (configs/paper.yaml), 3 stubs and one companion over real UDP, DURATION
mission seconds: (1) in lockstep (sim/fleet/lockstep.py), (2) the baseline, the same run on the
wall clock at time scale 10. For each: wall seconds, the CPU seconds of every process of the run
(the children's utime + stime, and the launcher's own), the CPU floor (CPU / cores: the
shortest a run could take if no process ever waited) and wall / floor, plus the number of
steps the time authority ran.

Usage: .venv/bin/python scripts/bench_lockstep.py [--duration S] [--no-baseline]
                                                  [--step S]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import resource
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from companion.exit_codes import ExitCode  # noqa: E402
from sim.fleet.lockstep import STEP_MISSION_S  # noqa: E402
from sim.fleet.runs import fleet_with_companion  # noqa: E402
from tests.scenarios import paper_mapping  # noqa: E402


def _cpu_s(who: int) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def one_run(out: Path, duration_s: float, lockstep: bool, step_s: float | None) -> dict[str, float]:
    children, own = _cpu_s(resource.RUSAGE_CHILDREN), _cpu_s(resource.RUSAGE_SELF)
    started = time.monotonic()

    async def go() -> int:
        run = await fleet_with_companion(paper_mapping(), out, time_scale=10.0,
                                         duration_s=duration_s, lockstep=lockstep,
                                         step_mission_s=step_s or STEP_MISSION_S)
        return 0 if run.authority is None else run.authority.steps_run

    steps = asyncio.run(go())
    wall = time.monotonic() - started
    cpu = (_cpu_s(resource.RUSAGE_CHILDREN) - children) + (_cpu_s(resource.RUSAGE_SELF) - own)
    cores = os.cpu_count() or 1
    return {"wall_s": wall, "cpu_s": cpu, "floor_s": cpu / cores, "steps": float(steps)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=600.0)
    parser.add_argument("--no-baseline", action="store_true")
    parser.add_argument("--step", type=float, default=None, help="lockstep step, mission s")
    args = parser.parse_args()
    print(f"paper scenario, 3 stubs + 1 companion, {args.duration:g} mission s, "
          f"{os.cpu_count()} cores")
    print(f"{'run':<26}{'wall s':>9}{'CPU s':>9}{'floor s':>9}{'wall/floor':>12}{'steps':>8}")
    rows = [("lockstep", True)] + ([] if args.no_baseline else [("real time, scale 10", False)])
    for label, lockstep in rows:
        with TemporaryDirectory(prefix="bench-lockstep-") as tmp:
            r = one_run(Path(tmp), args.duration, lockstep, args.step)
        print(f"{label:<26}{r['wall_s']:>9.1f}{r['cpu_s']:>9.1f}{r['floor_s']:>9.1f}"
              f"{r['wall_s'] / r['floor_s']:>12.2f}{int(r['steps']):>8}", flush=True)
    return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
