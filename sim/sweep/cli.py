"""`sim sweep SWEEP.yaml --out DIR`: a Monte Carlo sweep of one scenario (docs/sweeps.md).

The runs (the grid axes' product times repeats; random axes drawn per run from the sweep's
seed) are flown in chunks, each chunk one batched simulation (runs x vehicles as one fleet),
and measured with the suite's metrics. DIR/runs.parquet has one row per run (its index, seed,
axis values, the --set edits that make it with sim scenario, the code version, the metrics);
DIR/figures/ the success rate and phase-settle time against each axis and the worst runs.

Resumable: a rerun into the same DIR skips the chunks already written and refuses when
SWEEP.yaml, its base scenario or the code changed (--force starts over).
--dask flies the chunks on a Dask cluster: --scheduler tcp://HOST:PORT, or a LocalCluster of
--workers processes. Exit codes: 0 written, 2 a bad SWEEP.yaml, arguments or DIR (one line
each, starting with "sim sweep: "), 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from companion.cli import RawHelpFormatter, plain
from companion.config import ConfigError
from companion.exit_codes import ExitCode
from sim.sweep.runner import BACKENDS, SweepRefusedError, load_backend, run_dask, run_local
from sim.sweep.spec import load_sweep
from sim.world.scenario_cli import ProgressBar

PREFIX = "sim sweep"


def register(sub: Any) -> None:
    p = sub.add_parser("sweep", help="a Monte Carlo sweep of a scenario (batched runs, Parquet)",
                       description=plain(__doc__), formatter_class=RawHelpFormatter)
    p.add_argument("sweep", type=Path, metavar="SWEEP.yaml",
                   help="sweep file (e.g. configs/sweeps/paper-gains.yaml)")
    p.add_argument("--out", type=Path, required=True,
                   help="output folder: new, or an earlier run of the same sweep to resume")
    p.add_argument("--force", action="store_true",
                   help="clear --out first (start over)")
    p.add_argument("--backend", default="auto",
                   help=f"batch backend: auto, {', '.join(BACKENDS)} or module:function "
                        "(default: auto, numba where it is installed)")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes without --dask (default: one per core)")
    p.add_argument("--chunk-runs", type=int, default=None, metavar="N",
                   help="runs per batched chunk (default: the file's chunk_runs)")
    p.add_argument("--dask", action="store_true", help="fly the chunks on a Dask cluster")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="Dask scheduler to use (implies --dask; default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=2,
                   help="LocalCluster worker processes (default: 2)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    try:
        sweep = load_sweep(args.sweep)
    except ConfigError as exc:
        print(exc.report(PREFIX), file=sys.stderr)
        return ExitCode.USAGE
    if args.chunk_runs is not None and args.chunk_runs < 1:
        print(f"{PREFIX}: --chunk-runs must be at least 1", file=sys.stderr)
        return ExitCode.USAGE
    if args.jobs is not None and args.jobs < 1:
        print(f"{PREFIX}: --jobs must be at least 1", file=sys.stderr)
        return ExitCode.USAGE
    try:
        load_backend(args.backend)
    except (ValueError, ImportError, AttributeError) as exc:
        print(f"{PREFIX}: --backend {args.backend}: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    progress = ProgressBar(f"{sweep.name}", not args.quiet)
    try:
        if args.dask or args.scheduler is not None:
            summary = run_dask(sweep, args.out, scheduler=args.scheduler,
                               workers=args.workers, backend=args.backend, force=args.force,
                               progress=progress, chunk_runs=args.chunk_runs)
        else:
            summary = run_local(sweep, args.out, backend=args.backend, force=args.force,
                                progress=progress, chunk_runs=args.chunk_runs, jobs=args.jobs)
    except SweepRefusedError as exc:
        print(f"{PREFIX}: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    except KeyboardInterrupt:
        print(f"{PREFIX}: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    rows = summary["rows"]
    if not args.no_figures:
        from sim.sweep.figures import write_figures  # noqa: PLC0415 (matplotlib)
        duration = float(sweep.scenario(sweep.runs()[0]).duration_s) if rows else 0.0
        write_figures(rows, args.out / "figures", duration)
    if not args.quiet:
        ok = sum(1 for r in rows if r["success"])
        print(f"{sweep.name}: {summary['runs']} runs in {summary['chunks']} chunks "
              f"({summary['flown_chunks']} flown now) in {summary['wall_s']:.1f} s; "
              f"{ok} pass the paper criteria; code {summary['code']}; "
              f"table {summary['table']}")
    return ExitCode.OK
