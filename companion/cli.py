"""`companion`: the companion computer's command line.

    companion run --config FILE [--dry-run] [--log DIR [--resume | --force]] [--engage ...]
    companion run --replay LOGDIR --out DIR [--config FILE] [--force]
    companion check-config FILE
    companion params [--preset NAME | --config FILE]

Exit codes of ``run``: 0 mission ended (also after SIGINT/SIGTERM: the end-of-mission action
is carried out and the logs flushed), 1 unexpected failure, 2 bad config, 3 a link could not
be opened (port in use, no such device), 4 a vehicle unreachable or with a wrong sysid,
5 refused by the pre-flight check, 6 another companion holds the log folder (LOGDIR/companion.lock).

One run, one folder: a ``--log`` folder that holds an earlier run's files is refused (exit 2)
unless ``--resume`` (a restart of that run: its logs are appended to, its state.json read; the
systemd unit passes it) or ``--force`` (cleared first). A replay reads the recording's own
config and writes to its own ``--out``; a ``--config`` may change only the guidance (a what-if).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING

from companion import lockstep
from companion.clock import wall_s
from companion.config import ConfigError, GuidanceConfig, load_yaml_mapping, validate
from companion.config.companion import CompanionConfig
from companion.exit_codes import ExitCode
from companion.guidance.params import PRESETS, GuidanceParams

if TYPE_CHECKING:
    from companion.fleet.service_restarts import ExistingLogs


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
        return ExitCode.USAGE
    print("\n".join(_describe(params)))
    return ExitCode.OK


def _load_config(path: Path) -> CompanionConfig:
    return validate(CompanionConfig, load_yaml_mapping(path), str(path))


def _check_config(args: argparse.Namespace) -> int:
    try:
        cfg = _load_config(args.file)
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return ExitCode.USAGE
    print(f"{args.file}: ok ({len(cfg.vehicles)} vehicles, guidance preset "
          f"{cfg.guidance.preset}, {cfg.rates.guidance_hz:g} Hz)")
    return ExitCode.OK


def _plot(args: argparse.Namespace) -> int:
    from companion.analysis.companion_log import load_companion_log  # noqa: PLC0415
    from companion.analysis.metrics import compute_metrics, metrics_pass, write_metrics_json  # noqa: PLC0415
    from companion.analysis.outputs import summary_lines  # noqa: PLC0415
    from companion.analysis.plots import write_figures  # noqa: PLC0415

    try:
        traj, resolved = load_companion_log(args.log_dir)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"companion plot: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    if len(traj) == 0:
        print(f"companion plot: {args.log_dir}: no ticks with vehicle state", file=sys.stderr)
        return ExitCode.USAGE
    out = args.out or args.log_dir
    out.mkdir(parents=True, exist_ok=True)
    metrics = compute_metrics(traj, resolved)
    write_metrics_json(metrics, out / "metrics.json")
    write_figures(traj, resolved, out)
    print(f"{args.log_dir}: metrics.json and figures in {out}/ (the companion's own view)")
    print("\n".join(summary_lines(metrics, metrics_pass(metrics))))
    return ExitCode.OK


def _usage(message: str) -> int:
    print(f"companion run: {message}", file=sys.stderr)
    return ExitCode.USAGE


def _replay(args: argparse.Namespace) -> int:
    """``--replay LOGDIR --out DIR [--config FILE] [--force]`` (companion.fleet.replay)."""
    from companion.fleet.replay import replay_logs  # noqa: PLC0415
    from companion.logs import setup_stderr_logging  # noqa: PLC0415

    for given, option in ((args.log, "--log"), (args.resume, "--resume"),
                          (args.engage, "--engage")):
        if given:
            return _usage(f"--replay takes no {option} (it writes to --out DIR and commands "
                          "nothing)")
    if args.out is None:
        return _usage("--replay LOGDIR needs --out DIR (a new folder for replay.jsonl and "
                      "replay.json; never the recording)")
    cfg = None
    if args.config is not None:
        try:
            cfg = _load_config(args.config)
        except ConfigError as exc:
            print(str(exc), file=sys.stderr)
            return ExitCode.USAGE
    setup_stderr_logging("info")
    return replay_logs(args.replay, args.out, config=cfg,
                       config_source=None if args.config is None else str(args.config),
                       force=args.force)


def _run(args: argparse.Namespace) -> int:
    from companion.fleet.daemon import run_daemon  # noqa: PLC0415 (keeps the light commands light)

    if args.replay is not None:
        return _replay(args)
    if args.config is None:
        return _usage("--config FILE is required (but with --replay)")
    if args.out is not None:
        return _usage("--out is the folder of a --replay; a run logs to --log DIR")
    if args.log is None and (args.resume or args.force):
        return _usage(f"{'--resume' if args.resume else '--force'} needs --log DIR")
    try:
        cfg = _load_config(args.config)
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return ExitCode.USAGE
    names = [v.name for v in cfg.vehicles]
    engage: list[str] = []
    for item in args.engage or []:
        wanted = names if item == "all" else [n for n in item.split(",") if n]
        unknown = [n for n in wanted if n not in names]
        if unknown:
            print(f"--engage: no vehicle {', '.join(unknown)} in {args.config} "
                  f"(vehicles: {', '.join(names)}, or all)", file=sys.stderr)
            return ExitCode.USAGE
        engage += wanted
    existing: ExistingLogs = "resume" if args.resume else "clear" if args.force else "refuse"
    return run_daemon(cfg, source=str(args.config), dry_run=args.dry_run, log_dir=args.log,
                      engage=engage, existing_logs=existing)


def _engage(args: argparse.Namespace) -> int:
    from companion.fleet.run_state import LOCK_FILE, write_engage_request  # noqa: PLC0415

    if not (args.log / LOCK_FILE).exists():
        print(f"{args.log}: no companion has run on this log folder", file=sys.stderr)
        return ExitCode.USAGE
    names = None if args.vehicles == ["all"] else args.vehicles
    path = write_engage_request(args.log, names, wall_s())
    print(f"{path}: written; the companion takes it within a second (see events.jsonl)")
    return ExitCode.OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("params", help="print resolved guidance parameters and their meaning")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--preset", choices=sorted(PRESETS), default="paper")
    group.add_argument("--config", type=Path, help="a YAML file with a guidance: section")
    p.set_defaults(run=_params)
    r = sub.add_parser("run", help="run the mission: telemetry -> guidance -> setpoints")
    r.add_argument("--config", type=Path, default=None,
                   help="the companion config (required, but with --replay: there a what-if "
                        "that may change only the guidance: section)")
    r.add_argument("--dry-run", action="store_true",
                   help="compute and log guidance, command nothing")
    r.add_argument("--log", type=Path, default=None, metavar="DIR",
                   help="JSONL, events and tlogs (with a JSON sidecar) in DIR; one run, one "
                        "folder: a DIR holding an earlier run's files is refused (exit 2) "
                        "without --resume or --force")
    folder = r.add_mutually_exclusive_group()
    folder.add_argument("--resume", action="store_true",
                        help="a restart of the run in --log DIR: append to its logs and read "
                             "its state.json (the systemd unit passes it; fine on an empty DIR)")
    folder.add_argument("--force", action="store_true",
                        help="clear the --log DIR (or the replay's --out DIR) of an earlier "
                             "run's files first (the signing-timestamp reservations are kept)")
    r.add_argument("--replay", type=Path, default=None, metavar="LOGDIR",
                   help="feed a recorded log folder's tlogs through the guidance instead, "
                        "with the recording's own config; needs --out")
    r.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="--replay: the folder for replay.jsonl and replay.json (new or empty, "
                        "never inside the recording)")
    r.add_argument("--engage", action="append", metavar="all|NAME[,NAME]",
                   help="an operator's engagement: the companion may take these vehicles "
                        "whatever LOGDIR/state.json says (without it, only vehicles with a "
                        "valid restart record, or already in the control mode); never put "
                        "it in a service unit")
    r.set_defaults(run=_run)
    e = sub.add_parser("engage", help="ask the companion running on LOGDIR to engage "
                                      "vehicles (lifts a takeover, hold or end)")
    e.add_argument("--log", type=Path, required=True, metavar="LOGDIR")
    e.add_argument("vehicles", nargs="+", metavar="all|NAME")
    e.set_defaults(run=_engage)
    pl = sub.add_parser("plot", help="metrics and the three figures from a companion log")
    pl.add_argument("log_dir", type=Path, metavar="LOGDIR")
    pl.add_argument("--out", type=Path, default=None, help="default: LOGDIR")
    pl.set_defaults(run=_plot)
    c = sub.add_parser("check-config", help="validate a companion config; name every bad key")
    c.add_argument("file", type=Path)
    c.set_defaults(run=_check_config)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    lockstep.join_from_env()  # before any clock is read (a lockstep run's virtual time)
    rc: int = args.run(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
