"""`sim suite DIR --out OUT`: fly every scenario of DIR (its *.yaml files) in the kinematic
simulator with each guidance preset, in parallel processes, and print one table row per
scenario and preset.

Each row is judged twice. "paper" is the run's metrics.json verdict, the paper's criteria:
range within 15 m by 300 s, phase gaps within 20 deg and range within 15 m over the last 100 s,
no obstacle touched, turn rate at most 0.2 rad/s. "tight" asks every neighbour gap within 5 deg
of its desired value within 300 s of the last disturbance (the last target leg change, or the
last time a vehicle was within an obstacle's source window; 0 when there is none), and range
error at most 2 m from the later of that phase settle time and the last disturbance + 150 s,
outside every source window.

Files: OUT/SCENARIO/PRESET/ (trajectory.csv at the scenario's sample period,
scenario.resolved.json, metrics.json, the figures with --figures) and OUT/suite.json (every
row). Exit codes: 0 every row meets --require (with none, the default: every row ran), 1 a row
failed it or could not run, 2 bad arguments or a bad scenario file (one line each, every line
starting with "sim suite: "), 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from companion.adapters import ADAPTER_NAMES
from companion.cli import add_out_arguments
from companion.config import ConfigError
from companion.exit_codes import ExitCode
from companion.guidance.params import PRESETS
from companion.logs import out_folder_problem
from sim.cli_args import add_subcommand
from sim.cli_args import argtype as _arg
from sim.fleet.adapters import DEFAULT_ADAPTER
from sim.fleet.broker import find_executable
from sim.suite.mavlink import run_mavlink_task
from sim.suite.measure import (
    PHASE_TOL_DEG,
    RANGE_TOL_M,
    RANGE_TRANSIENT_S,
    SETTLE_BUDGET_S,
    Task,
    run_task,
    scenario_for,
)

PREFIX = "sim suite"
DEFAULT_PRESETS = ("companion-20hz", "phase-pi")
MAVLINK_DEFAULT_PRESETS = ("phase-pi",)
"""Over MAVLink (a run costs 30-90 s of wall time, not 10-40): the PI law only, by default."""
REQUIRE = ("none", "paper", "tight")
COLUMNS = ("scenario", "preset", "settle s", "phase5 s", "dist s", "final gaps deg",
           "final range err m", "range err m", "min clear m", "min sep m", "max turn rad/s",
           "infeasible", "paper", "tight", "expect")
"""The printed table's columns, in order."""
MAVLINK_COLUMNS = (*COLUMNS[:2], "adapter", *COLUMNS[2:], "wall s")
"""The table's columns over MAVLink: the command path after the preset, the run's wall time
last."""


def _jobs(text: str) -> int:
    value = int(text)
    if value < 1:
        raise ValueError(f"must be at least 1, got {value}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, metavar="DIR",
                   help="folder of scenario YAML files (e.g. configs/suite)")
    add_out_arguments(p, holds="folder for the runs (OUT/SCENARIO/PRESET/) and suite.json")
    p.add_argument("--preset", action="append", choices=sorted(PRESETS), default=None,
                   help="guidance preset to fly every scenario with, repeatable (default: "
                        f"{' and '.join(DEFAULT_PRESETS)}); the scenario's other guidance keys "
                        "stay as overrides")
    p.add_argument("--jobs", type=_arg(_jobs, "jobs"), default=None, metavar="N",
                   help="runs at once, one process each (default: the CPU count, "
                        f"{os.cpu_count() or 1} here)")
    p.add_argument("--only", action="append", default=[], metavar="NAMES",
                   help="fly only the scenarios whose file name starts with one of these "
                        "comma-separated names, e.g. --only 05,12_chain; repeatable")
    p.add_argument("--require", choices=REQUIRE, default="none",
                   help="what exit 0 needs of every row: paper (the paper's criteria pass), "
                        "tight (the 5 deg / 2 m criteria pass) or none (every row ran)")
    p.add_argument("--figures", action="store_true",
                   help="also write each run's three PNG figures (slower)")
    p.add_argument("--mavlink", action="append", choices=ADAPTER_NAMES, default=None,
                   metavar="ADAPTER",
                   help="fly over MAVLink instead: the scenario's stubs, every vehicle on this "
                        "command path, and a companion, in lockstep, judged from the stubs' "
                        "ground truth; repeatable (a row per path). One of "
                        f"{', '.join(ADAPTER_NAMES)}. Default preset then: "
                        f"{' and '.join(MAVLINK_DEFAULT_PRESETS)}")
    p.add_argument("--distributed", action="store_true",
                   help="over MAVLink, one companion per vehicle over an MQTT bus (mosquitto) "
                        "with the target's track from the bus; without --mavlink: "
                        f"--mavlink {DEFAULT_ADAPTER}")
    p.add_argument("--scripted-target", action="store_true",
                   help="with --distributed: each companion flies the scenario's target script "
                        "instead of tracking sim target's noisy detections from the bus")


def register(subparsers: Any) -> None:
    """Add the ``suite`` subcommand to ``sim``'s subparsers."""
    add_subcommand(subparsers, "suite",
                   help="the scenario suite: every scenario of a folder with each preset",
                   description=__doc__, add_arguments=add_arguments, run=run)


def _usage(message: str) -> int:
    print(f"{PREFIX}: {message}", file=sys.stderr)
    return ExitCode.USAGE


def scenario_paths(folder: Path, only: Sequence[str]) -> list[Path]:
    """DIR's *.yaml files, sorted by name, those that --only names (file name prefixes)."""
    names = [n for item in only for n in item.split(",") if n]
    paths = sorted(folder.glob("*.yaml"))
    if names:
        paths = [p for p in paths if any(p.stem.startswith(n) for n in names)]
    return paths


def _f(value: float | None, spec: str) -> str:
    return "-" if value is None else f"{value:{spec}}"


def adapter_cell(row: dict[str, Any]) -> str:
    """The adapter column: the path, ``+ bus`` for a distributed run."""
    if not row.get("distributed"):
        return str(row["adapter"])
    return f"{row['adapter']} + bus" + (" (scripted target)" if row.get("scripted_target")
                                        else "")


def table_row(row: dict[str, Any]) -> str:
    """One printed row (COLUMNS; MAVLINK_COLUMNS for a row with an adapter) as a Markdown
    table row."""
    mavlink = row.get("adapter") is not None
    head = [row["scenario"], row["preset"], *([adapter_cell(row)] if mavlink else [])]
    if row.get("error"):
        cells = [*head, *["-"] * (len(COLUMNS) - 5), "ERROR", "ERROR", "-",
                 *([_f(row.get("wall_s"), ".0f")] if mavlink else [])]
        return "| " + " | ".join(cells) + " |"
    gaps = row["final_gaps_deg"]
    tight = row["tight"] if row["tight"] == "PASS" else \
        f"FAIL ({', '.join(row['tight_failing'])})"
    paper = row["paper"] if row["paper"] != "FAIL" else \
        f"FAIL ({', '.join(row['paper_failing'])})"
    expect = row.get("expect")
    expect_cell = "-" if expect is None else expect if expect == "PASS" else \
        f"FAIL ({', '.join(row['expect_failing'])})"
    infeasible = "-" if not row.get("infeasible") else \
        f"from {row['infeasible_first_s']:.0f} s ({', '.join(row['infeasible_reasons'])})"
    cells = [
        *head, _f(row["settle_s"], ".0f"),
        _f(row["phase5_s"], ".0f"), _f(row["dist_s"], ".0f"),
        "-" if not gaps else "/".join(f"{g:.0f}" for g in gaps),
        _f(row["final_range_err_m"], ".2f"), _f(row["range_err_m"], ".2f"),
        _f(row["min_clearance_m"], ".0f"), _f(row["min_separation_m"], ".0f"),
        _f(row["max_turn_rate_rad_s"], ".3f"), infeasible, paper, tight, expect_cell,
        *([_f(row["wall_s"], ".0f")] if mavlink else []),
    ]
    return "| " + " | ".join(cells) + " |"


def meets(row: dict[str, Any], require: str) -> bool:
    """Whether a row meets ``--require``: it ran, and passed what is required. A scenario
    with an ``expect:`` mapping (a degraded case) passes paper and tight when its expected
    figures are met and its infeasibility reported as expected ("expect" PASS)."""
    if row.get("error"):
        return False
    if require == "none":
        return True
    if row.get("expect") is not None:
        return bool(row["expect"] == "PASS")
    return bool(row[require] == "PASS")


def _error_row(task: Task, exc: BaseException) -> dict[str, Any]:
    why = " ".join(f"{type(exc).__name__}: {exc}".split())
    where = {} if task.adapter is None else {"adapter": task.adapter,
                                             "distributed": task.distributed}
    return {"scenario": task.scenario, "preset": task.preset, **where, "source": task.path,
            "out_dir": task.out_dir, "error": why, "paper": "ERROR", "tight": "ERROR"}


def row_folder(out: Path, scenario: str, preset: str, adapter: str | None,
               distributed: bool) -> Path:
    """A row's folder: OUT/SCENARIO/PRESET, over MAVLink OUT/SCENARIO/PRESET-ADAPTER (with
    -distributed)."""
    if adapter is None:
        return out / scenario / preset
    return out / scenario / (f"{preset}-{adapter}" + ("-distributed" if distributed else ""))


def _cost(path: Path) -> float:
    """A run's relative cost (steps x vehicles), to start the longest first."""
    try:
        scn = scenario_for(path, "paper")
    except ConfigError:
        return 0.0
    return scn.duration_s / scn.dt_s * len(scn.vehicles)


def run(args: argparse.Namespace) -> int:
    folder: Path = args.dir
    if not folder.is_dir():
        return _usage(f"{folder}: not a folder")
    paths = scenario_paths(folder, args.only)
    if not paths:
        what = f" matching --only {','.join(args.only)}" if args.only else ""
        return _usage(f"{folder}: no scenario (*.yaml){what}")
    adapters: list[str | None] = list(dict.fromkeys(args.mavlink or []))
    if args.distributed and not adapters:
        adapters = [DEFAULT_ADAPTER]
    if not adapters:
        adapters = [None]
    mavlink = adapters != [None]
    if args.scripted_target and not args.distributed:
        return _usage("--scripted-target needs --distributed")
    if args.distributed and find_executable("mosquitto") is None:
        return _usage("--distributed needs mosquitto, which is not installed (Debian: "
                      "apt-get install mosquitto)")
    presets = list(dict.fromkeys(args.preset or (MAVLINK_DEFAULT_PRESETS if mavlink
                                                 else DEFAULT_PRESETS)))
    problems = []
    for path in paths:  # every file valid with every preset before any run starts
        for preset in presets:
            try:
                scenario_for(path, preset)
            except ConfigError as exc:
                problems.append(exc.report(PREFIX))
                break
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return ExitCode.USAGE
    jobs = args.jobs or os.cpu_count() or 1
    out: Path = args.out
    if (problem := out_folder_problem(out, force=args.force)) is not None:
        return _usage(problem)
    order = {p.stem: i for i, p in enumerate(paths)}
    tasks = [Task(p.stem, str(p), preset,
                  str(row_folder(out, p.stem, preset, adapter, args.distributed)),
                  args.figures, adapter, args.distributed and mavlink,
                  args.scripted_target)
             for p in sorted(paths, key=_cost, reverse=True) for preset in presets
             for adapter in adapters]
    where = "" if not mavlink else \
        f" x {len(adapters)} paths over MAVLink ({', '.join(map(str, adapters))}" + \
        (", distributed" if args.distributed else "") + \
        (", scripted target" if args.scripted_target else "") + ", lockstep)"
    print(f"{PREFIX}: {len(paths)} scenarios x {len(presets)} presets "
          f"({', '.join(presets)}){where}, {min(jobs, len(tasks))} at a time", file=sys.stderr)
    t0 = time.perf_counter()
    rows = []
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(tasks)))
    try:
        futures: dict[Future[dict[str, Any]], Task] = {
            pool.submit(run_task if t.adapter is None else run_mavlink_task, t): t
            for t in tasks}
        for done, future in enumerate(as_completed(futures), 1):
            task = futures[future]
            try:
                row = future.result()
            except Exception as exc:  # a broken run is a row that says so
                row = _error_row(task, exc)
            rows.append(row)
            state = row.get("error") or f"paper {row['paper']}, tight {row['tight']}, " \
                f"{row['wall_s']:.0f} s"
            print(f"{PREFIX}: [{done}/{len(tasks)}] {task.label}: {state}",
                  file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        pool.shutdown(wait=False, cancel_futures=True)
        print(f"{PREFIX}: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    pool.shutdown()
    wall = time.perf_counter() - t0
    rows.sort(key=lambda r: (order[r["scenario"]], presets.index(r["preset"]),
                             adapters.index(r.get("adapter"))))
    passed = all(meets(r, args.require) for r in rows)
    summary = {
        "dir": str(folder), "presets": presets, "jobs": min(jobs, len(tasks)),
        **({} if not mavlink else {"mavlink": adapters, "distributed": args.distributed,
                                   "scripted_target": args.scripted_target,
                                   "lockstep": True}),
        "wall_s": round(wall, 1), "require": args.require, "passed": passed,
        "criteria": {"phase_tol_deg": PHASE_TOL_DEG, "range_tol_m": RANGE_TOL_M,
                     "settle_budget_s": SETTLE_BUDGET_S,
                     "range_transient_s": RANGE_TRANSIENT_S},
        "columns": list(MAVLINK_COLUMNS if mavlink else COLUMNS), "rows": rows,
    }
    (out / "suite.json").write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n",
                                    encoding="utf-8")
    columns = MAVLINK_COLUMNS if mavlink else COLUMNS
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for row in rows:
        print(table_row(row))
    for row in rows:
        if row.get("error"):
            label = " ".join([row["scenario"], row["preset"],
                              *([adapter_cell(row)] if row.get("adapter") else [])])
            print(f"{PREFIX}: {label}: {row['error']}", file=sys.stderr)
    print(f"{PREFIX}: {len(rows)} rows in {wall:.0f} s with {summary['jobs']} processes; "
          f"paper PASS {sum(r['paper'] == 'PASS' for r in rows)}/{len(rows)}, tight PASS "
          f"{sum(r['tight'] == 'PASS' for r in rows)}/{len(rows)}, expected figures PASS "
          f"{sum(r.get('expect') == 'PASS' for r in rows)}/"
          f"{sum(r.get('expect') is not None for r in rows)}; files in {out}/")
    return ExitCode.OK if passed else ExitCode.FAILED
