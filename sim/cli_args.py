"""Argument helpers shared by the `sim` subcommands."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any


def argtype(parse: Callable[[str], Any], name: str) -> Callable[[str], Any]:
    """Wrap a parser so argparse reports its ValueError as a usage error."""
    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from exc
    convert.__name__ = name
    return convert
