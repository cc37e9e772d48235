"""sim's command line: the table of subcommands that lets a command import only its module."""

from __future__ import annotations

import argparse

from sim.cli import SUBCOMMANDS, build_parser


def _choices(parser: argparse.ArgumentParser) -> set[str]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return set(action.choices)


def test_the_table_names_what_each_module_registers() -> None:
    assert _choices(build_parser()) == set(SUBCOMMANDS)
    for command in SUBCOMMANDS:
        assert _choices(build_parser(command)) == {command}
