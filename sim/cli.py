"""`sim`: the simulator's command line. Each subcommand lives in its own module and registers
itself here (``register(subparsers)``), so this file only lists them."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib import import_module

from companion import lockstep
from companion.cli import HelpFormatter
from sim.cli_args import OneLineParser

# module path -> registers one or more subcommands; imported lazily so that one broken optional
# part does not take the others down.
SUBCOMMAND_MODULES = (
    "sim.world.scenario_cli",
    "sim.suite.cli",
    "sim.sweep.cli",
    "sim.stub.cli",
    "sim.fleet.launch_cli",
    "sim.tools.target_cli",
    "sim.tools.operator_cli",
    "sim.impair.cli",
    "sim.faults.cli",
)

DESCRIPTION = ("sim: the stand-ins for the world around the companion: the paper's kinematic "
               "simulator, the scenario suite, Monte Carlo sweeps, stub autopilots, the fleet "
               "launcher, a target publisher, an operator, a link impairment proxy and the "
               "fault matrix. "
               "sim COMMAND --help describes each command.")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="sim", description=DESCRIPTION, formatter_class=HelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        try:
            module = import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # not written yet
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    lockstep.join_from_env()  # before any clock is read (a lockstep run's virtual time)
    rc: int = args.run(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
