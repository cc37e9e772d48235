"""`sim`: the simulator's command line. Each subcommand lives in its own module and registers
itself here (``register(subparsers)``), so this file only lists them."""

from __future__ import annotations

import argparse
import gc
import sys
from collections.abc import Sequence
from importlib import import_module

from companion import lockstep
from companion.cli import HelpFormatter
from sim.cli_args import OneLineParser

# command -> the module that registers it; imported lazily so that one broken optional part
# does not take the others down, and so that a command imports only its own module: each pulls
# in heavy dependencies (asyncio, MAVLink, Dask, ...) that the others do not need
# (tests/test_sim_cli.py checks that the names match what the modules register).
SUBCOMMANDS = {
    "scenario": "sim.world.scenario_cli",
    "suite": "sim.suite.cli",
    "sweep": "sim.sweep.cli",
    "stub": "sim.stub.cli",
    "fleet": "sim.fleet.launch_cli",
    "target": "sim.tools.target_cli",
    "operator": "sim.tools.operator_cli",
    "impair": "sim.impair.cli",
    "faults": "sim.faults.cli",
}
SUBCOMMAND_MODULES = tuple(SUBCOMMANDS.values())

DESCRIPTION = ("sim: the stand-ins for the world around the companion: the paper's kinematic "
               "simulator, the scenario suite, Monte Carlo sweeps, stub autopilots, the fleet "
               "launcher, a target publisher, an operator, a link impairment proxy and the "
               "fault matrix. "
               "sim COMMAND --help describes each command.")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``sim`` parser with every subcommand, or only ``command``'s (a known name)."""
    parser = OneLineParser(prog="sim", description=DESCRIPTION, formatter_class=HelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = SUBCOMMAND_MODULES if command is None else (SUBCOMMANDS[command],)
    for name in modules:
        try:
            module = import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # not written yet
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else list(argv)
    # The top-level parser has no options but --help: a known first word is the command, and
    # only its module is imported. Anything else (--help, a typo) gets the full parser, so
    # that the listing and "invalid choice" name every command.
    first = words[0] if words else None
    parser = build_parser(first if first in SUBCOMMANDS else None)
    args = parser.parse_args(words)
    lockstep.join_from_env()  # before any clock is read (a lockstep run's virtual time)
    as_program = argv is None  # (the `sim` command itself, not a caller in-process)
    if as_program:
        # Everything imported lives to the end: the collector need not walk it again.
        gc.freeze()
    rc: int = args.run(args)
    if as_program:
        # The process ends next: the interpreter's last collection would walk every object
        # numba's compiler made (0.3 s after `sim scenario` on the 2-core VM), to free memory
        # the exit frees anyway. Frozen objects are skipped; files are closed by then.
        gc.freeze()
    return rc


if __name__ == "__main__":
    sys.exit(main())
