"""`sim scenario CONFIG --out DIR`: run a scenario in the kinematic simulator and write its files.

One run, one folder: an --out folder that holds an earlier run's files is refused unless
--force (which clears it first).

Exit codes: 0 run written (criteria printed, pass or fail), 2 bad config or arguments (or a
used --out).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from companion.analysis.outputs import summary_lines, write_run_outputs
from companion.config import ConfigError
from companion.exit_codes import ExitCode
from companion.logs import prepare_output_folder
from sim.world.scenario import load_scenario_mapping, scenario_from_mapping
from sim.world.simulator import simulate


def register(sub: Any) -> None:
    p = sub.add_parser("scenario", help="run a scenario YAML in the kinematic simulator",
                       description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", type=Path, help="scenario YAML (e.g. configs/paper.yaml)")
    p.add_argument("--out", type=Path, required=True,
                   help="output folder: new or empty (one run, one folder)")
    p.add_argument("--force", action="store_true",
                   help="clear the --out folder of an earlier run's files first")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (dotted path, YAML value), e.g. "
                        "--set wind_m_s=[5,0] --set 'vehicles[0].start.x_m=900' "
                        "--set obstacles=[]; repeatable")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.add_argument("--no-figures", action="store_true", help="skip the three PNG figures")
    p.set_defaults(run=run)


def apply_override(data: dict[str, Any], assignment: str) -> None:
    """Set ``a.b[2].c=VALUE`` (VALUE parsed as YAML) in a nested mapping."""
    key, sep, raw = assignment.partition("=")
    if not sep or not key:
        raise ValueError(f"--set {assignment!r}: expected KEY=VALUE")
    value = yaml.safe_load(raw)
    parts: list[str | int] = []
    for token in key.replace("]", "").split("."):
        name, *indices = token.split("[")
        if name:
            parts.append(name)
        parts += [int(i) for i in indices]
    node: Any = data
    for part in parts[:-1]:
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            raise ValueError(f"--set {key}: no such key {part!r}") from None
    try:
        if isinstance(node, list) and parts[-1] == len(node):
            node.append(value)  # vehicles[3]=... adds a fourth vehicle
        else:
            node[parts[-1]] = value
    except (IndexError, TypeError):
        raise ValueError(f"--set {key}: cannot set {parts[-1]!r}") from None


class ProgressBar:
    """A one-line progress bar on stderr (only when it is a terminal or forced)."""

    def __init__(self, label: str, enabled: bool) -> None:
        self.label, self.enabled, self.last = label, enabled, -1

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        pct = int(fraction * 100)
        if pct == self.last:
            return
        self.last = pct
        bar = "#" * (pct // 4)
        sys.stderr.write(f"\r{self.label} [{bar:<25}] {pct:3d}%")
        if pct >= 100:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run(args: argparse.Namespace) -> int:
    source = str(args.config)
    try:
        data = load_scenario_mapping(args.config)
        for assignment in args.overrides:
            apply_override(data, assignment)
        scn = scenario_from_mapping(data, source)
        prepare_output_folder(args.out, force=args.force)
    except (ConfigError, ValueError) as exc:  # (a FolderInUseError is a ValueError)
        print(f"sim scenario: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    except OSError as exc:
        print(f"sim scenario: --out {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return ExitCode.USAGE
    progress = ProgressBar(f"{scn.name}: {scn.duration_s:.0f} s", not args.quiet)
    t0 = time.perf_counter()
    result = simulate(scn, progress)
    t_sim = time.perf_counter() - t0
    outputs = write_run_outputs(args.out, result.trajectory,
                                scn.resolved(result.start_headings_rad),
                                sample_period_s=scn.sample_period_s,
                                figures=not args.no_figures)
    if not args.quiet:
        print(f"{scn.name}: {result.steps} steps of {scn.dt_s} s simulated in {t_sim:.2f} s "
              f"({scn.duration_s / t_sim:.0f}x real time); files in {outputs.out_dir}/")
        print("\n".join(summary_lines(outputs.metrics, outputs.failures)))
    return ExitCode.OK
