"""`companion`: the companion computer's command line.

Today: ``companion params`` prints the guidance parameters a preset (plus overrides from a
config's ``guidance:`` section) resolves to, with what each one means. The daemon
(``companion run``), ``check-config`` and ``plot`` arrive with the companion issue.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path

from companion.config import ConfigError, GuidanceConfig, load_yaml_mapping, validate
from companion.guidance.params import PRESETS, GuidanceParams


def _describe(params: GuidanceParams) -> list[str]:
    """One line per field: name, value, and the first sentence of its documentation."""
    import ast  # noqa: PLC0415 (only for reading the attribute docstrings)
    import inspect  # noqa: PLC0415

    source = inspect.getsource(GuidanceParams)
    docs: dict[str, str] = {}
    body = ast.parse(source).body[0]
    assert isinstance(body, ast.ClassDef)
    for node, nxt in zip(body.body, body.body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)):
            docs[node.target.id] = " ".join(str(nxt.value.value).split()).split(". ")[0]
    lines = []
    for f in fields(params):
        value = getattr(params, f.name)
        if f.name == "phase_spacing_rad":
            shown = "auto" if value is None else f"{value:.6g} ({math.degrees(value):g} deg)"
        else:
            shown = str(value)
        lines.append(f"{f.name:24s} {shown:28s} {docs.get(f.name, '')}")
    return lines


def _params(args: argparse.Namespace) -> int:
    try:
        if args.config is not None:
            section = load_yaml_mapping(args.config).get("guidance", {})
            params = validate(GuidanceConfig, section, f"{args.config}: guidance").to_params()
        else:
            params = PRESETS[args.preset]
    except ConfigError as exc:
        print(f"companion params: {exc}", file=sys.stderr)
        return 2
    print("\n".join(_describe(params)))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("params", help="print resolved guidance parameters and their meaning")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--preset", choices=sorted(PRESETS), default="paper")
    group.add_argument("--config", type=Path, help="a YAML file with a guidance: section")
    p.set_defaults(run=_params)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    rc: int = args.run(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
