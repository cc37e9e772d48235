"""`companion`: the companion computer's command line.

    companion run --config FILE [--dry-run] [--log DIR [--resume | --force]] [--engage ...]
    companion run --replay LOGDIR --out DIR [--config FILE] [--force]
    companion engage --log LOGDIR all|NAME...
    companion plot LOGDIR [--out DIR]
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
from companion.config.companion import CompanionConfig, scenario_file_hint
from companion.exit_codes import ExitCode
from companion.guidance.params import (
    DEFAULT_PRESET,
    PRESETS,
    GuidanceParams,
    SeparationParams,
)

if TYPE_CHECKING:
    from companion.fleet.service_restarts import ExistingLogs


def add_out_arguments(p: argparse.ArgumentParser, *, holds: str, required: bool = True) -> None:
    """``--out DIR`` (what it ``holds``; one run, one folder) and ``--force`` (clear it), as
    the sim commands that write a run take them."""
    p.add_argument("--out", type=Path, required=required, default=None,
                   help=f"{holds}: new or empty (one run, one folder)"
                        + ("" if required else "; required unless --check"))
    p.add_argument("--force", action="store_true",
                   help="clear the --out folder of an earlier run's files first")


class HelpFormatter(argparse.HelpFormatter):
    """``--help`` of every ``companion`` and ``sim`` command: an option's default appended as
    ``(default: X)`` unless its help already names its default (or it has none worth showing:
    None, False, an empty list)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if ("default" in text.lower() or default is None or default is False
                or default is argparse.SUPPRESS or default == []
                or not (action.option_strings or action.nargs in ("?", "*"))):
            return text
        return text + " (default: %(default)s)"


class RawHelpFormatter(HelpFormatter, argparse.RawDescriptionHelpFormatter):
    """``HelpFormatter`` with the description kept as written (a module docstring's lines)."""


def plain(doc: str | None) -> str | None:
    """A module docstring as a ``--help`` description: no reST backticks."""
    return None if doc is None else doc.replace("``", "").replace("`", "")


def _unit(key: str) -> str:
    """A config key's unit, read from its name (SI names: ``_m_s``, ``_rad_s``, ...)."""
    for suffix, unit in (("_m_s", "m/s"), ("_rad_s", "rad/s"), ("_1_s", "1/s"), ("_deg", "deg"),
                         ("_m", "m"), ("_s", "s")):
        if key.endswith(suffix):
            return unit
    return ""


def _attribute_docs(cls: type) -> dict[str, str]:
    """A dataclass's attribute docstrings (the string under each field), whitespace folded."""
    import ast  # noqa: PLC0415 (only for reading the attribute docstrings)
    import inspect  # noqa: PLC0415

    body = ast.parse(inspect.getsource(cls)).body[0]
    assert isinstance(body, ast.ClassDef)
    docs: dict[str, str] = {}
    for node, nxt in zip(body.body, body.body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)):
            docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


def _shown(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"  # as written in YAML
    return str(value)


def _describe(params: GuidanceParams, preset: str) -> list[str]:
    """One entry per key of a config's ``guidance:`` section (its own names: the preset's
    ``phase_spacing_rad`` is ``phase_spacing_deg``, ``orbit_sense`` 1 is ``ccw``; the
    ``separation`` section key by key): key, value, unit and the whole description, wrapped."""
    import textwrap  # noqa: PLC0415

    docs = _attribute_docs(GuidanceParams)
    config_docs = {name: f.description for name, f in GuidanceConfig.model_fields.items()
                   if f.description}
    rows: list[tuple[str, str, str, str]] = [("preset", preset, "", config_docs["preset"])]
    for f in fields(params):
        value = getattr(params, f.name)
        if f.name == "separation":
            sep_docs = _attribute_docs(SeparationParams)
            rows += [(f"separation.{s.name}", _shown(getattr(value, s.name)), _unit(s.name),
                      sep_docs.get(s.name, config_docs["separation"] if s.name == "enabled"
                                   else ""))
                     for s in fields(value)]
            continue
        if f.name == "phase_spacing_rad":
            key, shown = "phase_spacing_deg", ("auto" if value is None
                                               else f"{math.degrees(value):g}")
        elif f.name == "orbit_sense":
            key, shown = "orbit_sense", "ccw" if value == 1 else "cw"
        else:
            key, shown = f.name, _shown(value)
        rows.append((key, shown, _unit(key), config_docs.get(key) or docs.get(f.name, "")))
    width = max(len(r[0]) for r in rows)
    lines = []
    for key, shown, unit, doc in rows:
        numeric = shown[:1].isdigit() or shown[:1] == "-"
        head = f"{key:{width}s}  {shown:>8s} {unit if numeric else '':5s}  "
        lines += textwrap.wrap(plain(doc) or "", 100, initial_indent=head,
                               subsequent_indent=" " * len(head),
                               break_on_hyphens=False) or [head.rstrip()]
    return lines


def _params(args: argparse.Namespace) -> int:
    try:
        if args.config is not None:
            section = load_yaml_mapping(args.config).get("guidance", {})
            guidance = validate(GuidanceConfig, section, f"{args.config}: guidance")
            params, preset = guidance.to_params(), guidance.preset
        else:
            params, preset = PRESETS[args.preset], args.preset
    except ConfigError as exc:
        print(f"companion params: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    print("\n".join(_describe(params, preset)))
    return ExitCode.OK


def _load_config(path: Path) -> CompanionConfig:
    """The validated config, or a ConfigError naming the file (a simulator scenario given by
    mistake is said to be one, in one line)."""
    data = load_yaml_mapping(path)
    try:
        return validate(CompanionConfig, data, str(path))
    except ConfigError:
        hint = scenario_file_hint(data)
        if hint is None:
            raise
        raise ConfigError(str(path), [hint]) from None


def _check_config(args: argparse.Namespace) -> int:
    try:
        cfg = _load_config(args.file)
    except ConfigError as exc:
        print(exc.report("companion check-config"), file=sys.stderr)
        return ExitCode.USAGE
    groups = f" in {len(cfg.groups)} target groups" if cfg.groups else ""
    print(f"{args.file}: ok ({len(cfg.vehicles)} vehicles{groups}, guidance preset "
          f"{cfg.guidance.preset}, {cfg.rates.guidance_hz:g} Hz)")
    return ExitCode.OK


def _plot(args: argparse.Namespace) -> int:
    from companion.analysis.companion_log import load_companion_log  # noqa: PLC0415
    from companion.analysis.metrics import compute_metrics, write_metrics_json  # noqa: PLC0415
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
    print("\n".join(summary_lines(metrics)))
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
            print(exc.report("companion run"), file=sys.stderr)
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
        print(exc.report("companion run"), file=sys.stderr)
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
    parser = argparse.ArgumentParser(prog="companion", description=plain(__doc__),
                                     formatter_class=RawHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help: str, description: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help, description=description,
                              formatter_class=HelpFormatter)

    p = command("params", "print resolved guidance parameters and their meaning",
                "Print the guidance parameters a config's guidance: section resolves to, one "
                "key per line under the config's own names, with its value, unit and meaning.")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET,
                       help="a named preset as it is")
    group.add_argument("--config", type=Path, metavar="FILE",
                       help="a YAML file with a guidance: section (its preset and overrides)")
    p.set_defaults(run=_params)
    r = command("run", "run the mission: telemetry -> guidance -> setpoints",
                "Run the mission: read every vehicle's MAVLink telemetry, compute the fleet's "
                "guidance and send the setpoints, until the mission ends or SIGINT/SIGTERM. "
                "Exit codes as listed by companion --help.")
    r.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="the companion config (YAML; see companion check-config); required, "
                        "but with --replay: there a what-if that may change only the guidance: "
                        "section")
    r.add_argument("--dry-run", action="store_true",
                   help="compute and log guidance, command nothing")
    r.add_argument("--log", type=Path, default=None, metavar="DIR",
                   help="JSONL, events and tlogs (with a JSON sidecar) in DIR (default: no "
                        "logs); one run, one folder: a DIR holding an earlier run's files is "
                        "refused (exit 2) without --resume or --force")
    folder = r.add_mutually_exclusive_group()
    folder.add_argument("--resume", action="store_true",
                        help="a restart of the run in --log DIR: append to its logs and read "
                             "its state.json (the systemd unit passes it; fine on an empty DIR)")
    folder.add_argument("--force", action="store_true",
                        help="clear the --log DIR (or the replay's --out DIR) of an earlier "
                             "run's files first (the signing-timestamp reservations are kept)")
    r.add_argument("--replay", type=Path, default=None, metavar="LOGDIR",
                   help="feed a recorded log folder's tlogs through the guidance instead, "
                        "with the recording's own config, and report how its setpoints compare "
                        "with those sent; needs --out")
    r.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="--replay: the folder for replay.jsonl and replay.json (new or empty, "
                        "never inside the recording)")
    r.add_argument("--engage", action="append", metavar="all|NAME[,NAME]",
                   help="an operator's engagement: the companion may take these vehicles "
                        "whatever LOGDIR/state.json says (without it, only vehicles with a "
                        "valid restart record, or already in the control mode); never put "
                        "it in a service unit")
    r.set_defaults(run=_run)
    e = command("engage", "ask the companion running on LOGDIR to engage vehicles (lifts a "
                          "takeover, hold or end)",
                "Ask the companion running on LOGDIR to engage vehicles: it takes the request "
                "within a second (see LOGDIR/events.jsonl).")
    e.add_argument("--log", type=Path, required=True, metavar="LOGDIR",
                   help="the running companion's log folder (its --log DIR)")
    e.add_argument("vehicles", nargs="+", metavar="all|NAME",
                   help="the vehicles to engage, by name, or all")
    e.set_defaults(run=_engage)
    pl = command("plot", "metrics and the three figures from a companion log",
                 "Compute metrics.json and draw the three figures from a companion log folder "
                 "(the companion's own view of the run), and print the summary.")
    pl.add_argument("log_dir", type=Path, metavar="LOGDIR", help="a companion run's --log DIR")
    pl.add_argument("--out", type=Path, default=None, metavar="DIR",
                    help="where to write them (default: LOGDIR)")
    pl.set_defaults(run=_plot)
    c = command("check-config", "validate a companion config; name every bad key",
                "Validate a companion config and name every bad key (exit 2), or print a "
                "one-line summary of it (exit 0).")
    c.add_argument("file", type=Path, metavar="FILE", help="the companion config (YAML)")
    c.set_defaults(run=_check_config)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    lockstep.join_from_env()  # before any clock is read (a lockstep run's virtual time)
    rc: int = args.run(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
