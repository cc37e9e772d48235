"""`sim faults`: the fault matrix (docs/simulation.md, "The fault matrix"): the paper scenario end
to end under each fault, one table row per fault with the guidance metrics, the recovery times
and PASS/FAIL.

Runs one fault at a time (each starts its own stubs, proxies, companion or broker on free
loopback ports and ends them by pid), writes every run under --out DIR/<fault>/ and the rows to
DIR/faults.json (DIR new or empty; --force clears it first). Exit 0 when every row passes,
1 when one fails, 2 for bad arguments (or a used --out), 130 when interrupted (SIGINT or
SIGTERM: the running row's processes are ended by pid first).
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from collections.abc import Coroutine, Sequence
from pathlib import Path
from typing import Any

from companion.cli import add_out_arguments
from companion.config import ConfigError
from companion.exit_codes import ExitCode
from companion.logs import out_folder_problem
from sim.cli_args import add_subcommand
from sim.errors import SimError
from sim.faults.catalog import FAULT_NAMES, FAULTS, fault_by_name
from sim.faults.matrix import run_fault
from sim.faults.results import TABLE_HEADER, table_row
from sim.faults.results import write_results as write_fault_results
from sim.fleet.processes import ProcessFailedError
from sim.world.scenario import load_scenario_mapping

DEFAULT_SCENARIO = Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"


class RowInterruptedError(SimError):
    """SIGINT or SIGTERM during a row: its processes were ended by pid."""


async def _until_signalled(row: Coroutine[Any, Any, Any]) -> Any:
    """``row``, cancelled by SIGINT or SIGTERM, so that its run ends every process it started
    (by pid, as at its end) before ``sim faults`` exits."""
    task = asyncio.ensure_future(row)
    loop = asyncio.get_running_loop()
    signalled: list[int] = []

    def cancel(sig: int) -> None:
        signalled.append(sig)
        task.cancel()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, cancel, sig)
    try:
        return await task
    except asyncio.CancelledError:
        if signalled:
            raise RowInterruptedError from None
        raise
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("faults", nargs="*", metavar="FAULT",
                   help=f"faults to run (default all): {', '.join(FAULT_NAMES)}")
    add_out_arguments(p, holds="folder for the runs and faults.json")
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO,
                   help="scenario YAML (default configs/paper.yaml)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="mission seconds per run (default: the fault's own, 600 or 900)")
    p.add_argument("--time-scale", type=float, default=None,
                   help="override every fault's time scale (default: its own, 10 or 5)")
    p.add_argument("--real-time", action="store_true",
                   help="run on the wall clock at the time scale, not in lockstep (the default: "
                        "every process advances one step at a time, as fast as the CPU allows, "
                        "and a stall of the machine cannot fail a row)")
    p.add_argument("--list", action="store_true", help="list the faults and exit")


def register(subparsers: Any) -> None:
    """Add the ``faults`` subcommand to ``sim``'s subparsers."""
    add_subcommand(subparsers, "faults",
                   help="the fault matrix (paper scenario under faults)",
                   description=__doc__, add_arguments=add_arguments, run=run)


def run(args: argparse.Namespace) -> int:
    if args.list:
        for f in FAULTS:
            rec = f.recovery_bound_s if not args.real_time else f.real_time_bounds_s[0]
            bound = "" if rec is None else f", recovery <= {rec:g} s"
            print(f"{f.name}: {f.what} ({f.run_s:g} s at time scale {f.time_scale:g}{bound})")
        return ExitCode.OK
    try:
        faults = [fault_by_name(n) for n in args.faults] or list(FAULTS)
        mapping = load_scenario_mapping(args.scenario)
    except KeyError as exc:
        print(f"sim faults: {exc.args[0]}", file=sys.stderr)
        return ExitCode.USAGE
    except ConfigError as exc:
        print(f"sim faults: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    if not ((args.duration is None or args.duration > 0)
            and (args.time_scale is None or args.time_scale > 0)):
        print("sim faults: --duration and --time-scale must be > 0", file=sys.stderr)
        return ExitCode.USAGE
    if (problem := out_folder_problem(args.out, force=args.force)) is not None:
        print(f"sim faults: {problem}", file=sys.stderr)
        return ExitCode.USAGE
    print(TABLE_HEADER)
    print("|" + "---|" * (TABLE_HEADER.count("|") - 1), flush=True)
    results = []
    for fault in faults:
        try:
            result = asyncio.run(_until_signalled(run_fault(
                fault, mapping, args.out / fault.name, duration_s=args.duration,
                time_scale=args.time_scale, lockstep=not args.real_time)))
        except RowInterruptedError:
            print(f"sim faults: interrupted during {fault.name}; its processes were ended",
                  file=sys.stderr)
            return ExitCode.INTERRUPTED
        except ProcessFailedError as exc:
            why = "; ".join(line.strip() for line in str(exc).splitlines())  # one table row
            print(f"| {fault.name} | FAIL | {why} |", flush=True)
            continue
        results.append(result)
        print(table_row(result), flush=True)
        write_fault_results(results, args.out / "faults.json")
    failed = [r for r in results if not r.passed]
    ran = len(results)
    for r in failed:
        print(f"{r.fault}: " + "; ".join(r.failures), file=sys.stderr)
    print(f"{ran - len(failed)}/{len(faults)} faults passed; rows in {args.out / 'faults.json'}")
    return ExitCode.OK if ran == len(faults) and not failed else ExitCode.FAILED


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sim faults", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
