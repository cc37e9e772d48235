"""`sim scenario CONFIG --out DIR`: run a scenario in the kinematic simulator and write its files.
`sim scenario CONFIG --check`: validate it (with its --set edits) and run nothing.

One run, one folder: an --out folder that holds an earlier run's files is refused unless
--force (which clears it first).

Exit codes: 0 run written (criteria printed, pass or fail) or the check passed, 2 bad config,
arguments or a used --out (one line each, every line starting with "sim scenario: ").
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from companion.analysis.figure_worker import FigureWorker
from companion.analysis.outputs import summary_lines, write_run_outputs
from companion.cli import RawHelpFormatter, add_out_arguments, plain
from companion.config import ConfigError
from companion.exit_codes import ExitCode
from companion.logs import out_folder_problem
from sim.world.paper_conditions import paper_preset_warning
from sim.world.scenario import apply_override, load_scenario_with_overrides
from sim.world.simulator import simulate

__all__ = ["apply_override", "register", "run"]


def register(sub: Any) -> None:
    p = sub.add_parser("scenario", help="run a scenario YAML in the kinematic simulator",
                       description=plain(__doc__), formatter_class=RawHelpFormatter)
    p.add_argument("config", type=Path, help="scenario YAML (e.g. configs/paper.yaml)")
    add_out_arguments(p, holds="output folder", required=False)
    p.add_argument("--check", action="store_true",
                   help="validate the scenario (and its --set edits) and exit: 0 valid, "
                        "2 not; nothing is run or written")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (dotted path, YAML value), e.g. "
                        "--set wind_m_s=[5,0] --set 'vehicles[0].start.x_m=900' "
                        "--set obstacles=[]; repeatable")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (shown on a terminal only) or summary")
    p.add_argument("--no-figures", action="store_true", help="skip the three PNG figures")
    p.set_defaults(run=run)


class ProgressBar:
    """A one-line progress bar on stderr, only when it is a terminal (its carriage returns
    would litter a log) or ``terminal`` says so."""

    def __init__(self, label: str, enabled: bool, *, terminal: bool | None = None) -> None:
        self.label, self.last = label, -1
        self.enabled = enabled and (sys.stderr.isatty() if terminal is None else terminal)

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


PREFIX = "sim scenario"


def run(args: argparse.Namespace) -> int:
    if args.out is None and not args.check:
        print(f"{PREFIX}: --out DIR is required (or --check to validate only)",
              file=sys.stderr)
        return ExitCode.USAGE
    try:
        _, scn = load_scenario_with_overrides(args.config, args.overrides)
    except ConfigError as exc:
        print(exc.report(PREFIX), file=sys.stderr)
        return ExitCode.USAGE
    if (refusal := scn.kinematic_refusal()) is not None:
        print(f"{PREFIX}: {args.config}: {refusal}", file=sys.stderr)
        return ExitCode.USAGE
    if (warning := paper_preset_warning(scn, PREFIX)) is not None:
        print(warning, file=sys.stderr)
    if args.check:
        print(f"{PREFIX}: {args.config}: ok ({len(scn.vehicles)} vehicles, "
              f"{scn.duration_s:g} s at dt {scn.dt_s:g} s, {len(scn.obstacles)} obstacles)")
        return ExitCode.OK
    if (problem := out_folder_problem(args.out, force=args.force)) is not None:
        print(f"{PREFIX}: {problem}", file=sys.stderr)
        return ExitCode.USAGE
    # The figures' child process imports matplotlib while this one simulates (about half of
    # the command's CPU is matplotlib's: companion/analysis/figure_worker.py).
    worker = None if args.no_figures else FigureWorker()
    try:
        progress = ProgressBar(f"{scn.name}: {scn.duration_s:.0f} s", not args.quiet)
        t0 = time.perf_counter()
        result = simulate(scn, progress)
        t_sim = time.perf_counter() - t0
        outputs = write_run_outputs(args.out, result.trajectory,
                                    scn.resolved(result.start_headings_rad),
                                    sample_period_s=scn.sample_period_s,
                                    figures=not args.no_figures,
                                    guidance=result.guidance_report(), figure_worker=worker)
    finally:
        if worker is not None:
            worker.close()
    if not args.quiet:
        print(f"{scn.name}: {result.steps} steps of {scn.dt_s} s simulated in {t_sim:.2f} s "
              f"({scn.duration_s / t_sim:.0f}x real time); files in {outputs.out_dir}/")
        print("\n".join(summary_lines(outputs.metrics)))
        report = outputs.metrics.get("guidance") or {}
        if report.get("infeasible"):
            print(f"guidance reported INFEASIBLE from {report['infeasible_first_s']:g} s "
                  f"(up to {report['infeasible_s_max']:g} s per vehicle): "
                  f"{', '.join(report['infeasible_reasons'])}")
    return ExitCode.OK
