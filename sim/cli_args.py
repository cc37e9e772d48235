"""Argument helpers shared by the `sim` subcommands."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any, NoReturn

from companion.cli import HelpFormatter, RawHelpFormatter, plain


def argtype(parse: Callable[[str], Any], name: str) -> Callable[[str], Any]:
    """Wrap a parser so argparse reports its ValueError as a usage error."""
    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from exc
    convert.__name__ = name
    return convert


def add_subcommand(subparsers: Any, name: str, *, help: str, description: str | None,
                   add_arguments: Callable[[argparse.ArgumentParser], None],
                   run: Callable[[argparse.Namespace], int], raw: bool = True) -> None:
    """Register one ``sim`` subcommand: its parser (the module docstring as its description,
    without reST backticks, kept as written when ``raw``; every option's default shown), its
    arguments and the function that runs it."""
    parser = subparsers.add_parser(name, help=help, description=plain(description),
                                   formatter_class=RawHelpFormatter if raw else HelpFormatter)
    add_arguments(parser)
    parser.set_defaults(run=run)


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line (``sim fleet: argument --duration:
    invalid float value: 'x' (see sim fleet --help)``) and exit 2, like every other bad
    argument of the ``sim`` commands; subparsers made from it are OneLineParsers too."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(message.split())
        self.exit(2, f"{self.prog}: {text} (see {self.prog} --help)\n")
