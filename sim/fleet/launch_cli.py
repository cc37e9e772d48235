"""`sim fleet` / scripts/launch_fleet.py: start a scenario's vehicles as stub autopilots on
PX4 SITL's ports and run them until --duration mission seconds (the scenario's duration_s
unless given; none: until Ctrl-C). While it flies it shows the mission time, the vehicles a
companion has engaged and the worst range and phase error (one line rewritten on a terminal,
plain lines in a log); at the end the criteria, the output folders and the next commands.

Each vehicle's stub gets the autopilot personality of its setpoint adapter:
px4-multicopter -> px4 unicycle (--airframe multicopter: px4 multicopter), px4-fw-course and
px4-fw-offboard -> px4 fixed-wing, ardupilot-copter -> ardupilot multicopter, ardupilot-plane
-> ardupilot fixed-wing. --adapter NAME sets the default, --adapter VEHICLE=NAME one vehicle
(repeatable); a vehicle's own `adapter` key in the scenario comes between the two.

The whole plan is checked before the first process starts: the scenario, the numbers
(--duration, --time-scale, --lead), the ports, the stubs' parameters and the companion config(s)
the run will write (validated by the companion's own loader). --check does only that.

One run, one folder: an --out folder that holds an earlier run's files is refused unless
--force (which clears it first).

Exit codes: 0 done (or --check passed), 2 bad config, a used --out or a plan that cannot start
(nothing was started; one line per problem), 1 a process failed (with the last lines of its
err.log), 130 interrupted before the duration.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import shlex
import sys
from pathlib import Path
from typing import Any, NoReturn

from companion.cli import RawHelpFormatter, add_out_arguments, plain
from companion.config import ConfigError
from companion.exit_codes import ExitCode
from sim.cli_args import OneLineParser, add_subcommand, argtype
from sim.errors import SimError
from sim.fleet.adapters import ADAPTER_STUBS
from sim.fleet.errors import LaunchError
from sim.fleet.launch import launch, plan_launch
from sim.fleet.plans import PortScheme
from sim.fleet.processes import ProcessFailedError
from sim.stub.config import CLI_AIRFRAMES
from sim.stub.jsbsim_airframe import DEFAULT_MODEL
from sim.world.scenario import load_scenario_mapping, scenario_from_mapping


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=Path, help="scenario YAML (e.g. configs/paper.yaml)")
    add_out_arguments(p, holds="run folder (stub logs, outputs)", required=False)
    p.add_argument("--check", action="store_true",
                   help="check the whole plan (scenario, numbers, ports, the companion "
                        "config it would write) and exit: 0 ok, 2 not; nothing is started "
                        "or written")
    p.add_argument("--duration", type=argtype(_duration, "duration"), default=None,
                   metavar="S|none",
                   help="end after S mission seconds and write the merged outputs (default: "
                        "the scenario's duration_s; none: run until Ctrl-C)")
    p.add_argument("--time-scale", type=float, default=1.0, help="mission s per wall s")
    p.add_argument("--adapter", action="append", default=[], metavar="[VEHICLE=]NAME",
                   help="setpoint adapter (and so stub personality) of every vehicle, or with "
                        f"VEHICLE= of one (repeatable): {', '.join(ADAPTER_STUBS)}; default "
                        "the scenario vehicle's adapter key, else px4-multicopter")
    p.add_argument("--airframe", default=None, choices=CLI_AIRFRAMES,
                   help="stub airframe of the px4-multicopter vehicles: unicycle or "
                        "multicopter (default unicycle, the paper's model; the other adapters' "
                        "stubs fly the airframe of their adapter, fixed-wing for px4-fw-* and "
                        "ardupilot-plane); jsbsim: every vehicle (all fixed-wing adapters) "
                        "flies a JSBSim aircraft, --model")
    p.add_argument("--model", default=DEFAULT_MODEL, metavar="NAME",
                   help="with --airframe jsbsim: the aircraft the jsbsim package ships "
                        f"(default {DEFAULT_MODEL})")
    p.add_argument("--no-freeze", action="store_true",
                   help="do not hold stubs at their start state until first in OFFBOARD")
    p.add_argument("--lead", type=float, default=3.0, metavar="WALL_S",
                   help="mission time 0 this many wall seconds after launch")
    p.add_argument("--api-bind-base", type=int, default=14580, metavar="PORT",
                   help="vehicle i's stub binds its API link (to the companion) on PORT+i")
    p.add_argument("--api-remote-base", type=int, default=14540, metavar="PORT",
                   help="vehicle i's stub sends its API link to PORT+i (the companion's)")
    p.add_argument("--gcs-bind-base", type=int, default=18570, metavar="PORT",
                   help="vehicle i's stub binds its GCS link on PORT+i")
    p.add_argument("--gcs-remote-port", type=int, default=14550, metavar="PORT",
                   help="every stub sends its GCS link to PORT (the ground station's)")
    p.add_argument("--no-gcs", action="store_true", help="no GCS links")
    p.add_argument("--ground-start", action="store_true",
                   help="stubs start on the ground, disarmed; the launcher arms and takes off "
                        "each over its GCS link (as a ground operator), then starts the "
                        "companion; mission time 0 is chosen after the last takeoff")
    p.add_argument("--companion", action="store_true",
                   help="also run one companion guiding the whole fleet (the demo)")
    p.add_argument("--distributed", action="store_true",
                   help="instead: a mosquitto broker, one companion per vehicle sharing "
                        "states over it, and sim target publishing the target's track")
    p.add_argument("--impair", action="append", default=[], metavar="[VEHICLE=]OPTIONS",
                   help="put an impairment proxy (sim impair) between a vehicle's stub and the "
                        "companion, e.g. --impair 'uav2=--loss 0.3 --outage 300,3' (all "
                        "vehicles without VEHICLE=; mission-time durations; repeatable)")
    p.add_argument("--lockstep", action="store_true",
                   help="run on virtual time: every process advances one step at a time with "
                        "the others, as fast as the CPU allows, the same every time (needs "
                        "--duration and --companion or --distributed)")
    p.add_argument("--host-stubs", action="store_true",
                   help="run every stub in one process (sim stub --vehicles, logs in "
                        "DIR/stub-host/) with the same ports, sysids, parameters, start states "
                        "and truth files as one process each; in real time and in lockstep")
    p.add_argument("--shared-link", action="store_true",
                   help="with --host-stubs: every vehicle on one API socket (and one GCS "
                        "socket) of the host, as a radio mesh or a MAVLink router gives it, and "
                        "the companion's vehicles on one udpin link, routed by sysid")
    p.add_argument("--no-figures", action="store_true",
                   help="write no PNG figures (the metrics and CSV files still)")
    p.add_argument("--quiet", action="store_true",
                   help="print nothing but errors: no plan, progress or summary")


def _duration(text: str) -> float:
    """``--duration``: mission seconds > 0, or none (infinity: until Ctrl-C)."""
    if text.strip().lower() == "none":
        return math.inf
    value = float(text)
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"must be > 0 mission seconds or none, got {text!r}")
    return value


def parse_adapter_args(values: list[str]) -> tuple[str | None, dict[str, str]]:
    """``--adapter`` values -> (default, {vehicle: adapter}); a name given twice with two
    different adapters is a LaunchError (names themselves are checked by the launcher)."""
    default: str | None = None
    per_vehicle: dict[str, str] = {}
    for text in values:
        vehicle, sep, name = (t.strip() for t in text.partition("="))
        if not sep:
            vehicle, name = "", vehicle
        if not name or (sep and not vehicle):
            raise LaunchError(f"--adapter {text!r}: expected NAME or VEHICLE=NAME")
        if not sep:
            if default not in (None, name):
                raise LaunchError(f"--adapter given twice for all vehicles ({default}, {name})")
            default = name
        else:
            if per_vehicle.get(vehicle, name) != name:
                raise LaunchError(f"--adapter given twice for {vehicle} "
                                  f"({per_vehicle[vehicle]}, {name})")
            per_vehicle[vehicle] = name
    return default, per_vehicle


def parse_impair_args(values: list[str], vehicles: list[str]) -> dict[str, list[str]]:
    """``--impair`` values -> {vehicle: sim impair options}; a vehicle's own entry wins over
    the one for all. Bad options or unknown vehicles are LaunchErrors naming them."""
    from sim.impair.cli import add_arguments as impair_arguments  # noqa: PLC0415
    from sim.impair.cli import impairments  # noqa: PLC0415

    common: list[str] | None = None
    own: dict[str, list[str]] = {}
    for text in values:
        head, sep, rest = text.partition("=")
        if sep and not head.startswith("-"):
            vehicle, options = head.strip(), shlex.split(rest)
            if vehicle not in vehicles:
                raise LaunchError(f"--impair {text!r}: no vehicle {vehicle!r} in the scenario "
                                  f"(vehicles: {', '.join(vehicles)})")
        else:
            vehicle, options = "", shlex.split(text)
        checker = _QuietParser(prog="--impair", add_help=False)
        impair_arguments(checker)
        try:
            impairments(checker.parse_args(["--listen", "127.0.0.1:0", "--forward",
                                            "127.0.0.1:1", *options]))
        except (_BadOptionsError, ValueError) as exc:
            raise LaunchError(f"--impair {text!r}: {exc}") from None
        if vehicle:
            own[vehicle] = options
        else:
            common = options
    return {v: own.get(v, common or []) for v in vehicles if v in own or common is not None}


class _BadOptionsError(SimError):
    pass


class _QuietParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise _BadOptionsError(message)


PREFIX = "sim fleet"


def _fail(exc: BaseException | str) -> None:
    """Every line of the error, with the command's prefix."""
    lines = exc.lines() if isinstance(exc, ConfigError) else str(exc).splitlines()
    print("\n".join(f"{PREFIX}: {line}" for line in lines or ["failed"]), file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    if args.out is None and not args.check:
        _fail("--out DIR is required (or --check to validate only)")
        return ExitCode.USAGE
    try:
        source = load_scenario_mapping(args.config)
        scn = scenario_from_mapping(source, str(args.config))
    except ConfigError as exc:
        _fail(exc)
        return ExitCode.USAGE
    out = args.out if args.out is not None else Path("out") / "fleet"
    ports = PortScheme(args.api_bind_base, args.api_remote_base, args.gcs_bind_base,
                       args.gcs_remote_port, gcs=not args.no_gcs)
    # (--duration: None = the scenario's duration_s, infinity = until Ctrl-C)
    duration_s = (scn.duration_s if args.duration is None
                  else None if math.isinf(args.duration) else args.duration)
    common: dict[str, Any] = {
        "ports": ports, "time_scale": args.time_scale, "duration_s": duration_s,
        "airframe": args.airframe, "jsbsim_model": args.model, "lead_s": args.lead,
        "companion": args.companion,
        "scenario_source": source, "distributed": args.distributed,
        "ground_start": args.ground_start, "lockstep": args.lockstep}
    try:
        adapter, adapters = parse_adapter_args(args.adapter)
        impair = parse_impair_args(args.impair, [v.name for v in scn.vehicles])
        if args.check:
            plans = plan_launch(scn, out, adapter=adapter, adapters=adapters,
                                shared_link=args.shared_link, host_stubs=args.host_stubs,
                                impair=bool(impair), **common)
            what = ("one companion per vehicle and a broker" if args.distributed
                    else "a companion" if args.companion else "no companion")
            print(f"{PREFIX}: {args.config}: ok ({len(plans)} stubs, sysids "
                  f"{', '.join(str(p.sysid) for p in plans)}, API ports "
                  f"{', '.join(str(p.api_bind) for p in plans)} free, {what}"
                  + (", its config valid" if args.companion else "")
                  + (", their configs valid" if args.distributed else "")
                  + "); nothing started")
            return ExitCode.OK
        return asyncio.run(launch(scn, out, frozen=not args.no_freeze,
                                  figures=not args.no_figures, quiet=args.quiet,
                                  adapter=adapter, adapters=adapters, impair=impair,
                                  force=args.force, host_stubs=args.host_stubs,
                                  shared_link=args.shared_link,
                                  **common))
    except LaunchError as exc:
        _fail(exc)
        return ExitCode.USAGE
    except ProcessFailedError as exc:
        _fail(exc)
        return ExitCode.FAILED


def register(sub: Any) -> None:
    """Add the ``fleet`` subcommand to ``sim``'s subparsers."""
    add_subcommand(sub, "fleet",
                   help="start a scenario's vehicles as stubs on SITL ports",
                   description=__doc__, add_arguments=add_arguments, run=run)


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="launch_fleet.py", description=plain(__doc__),
                           formatter_class=RawHelpFormatter)
    add_arguments(parser)
    return run(parser.parse_args(argv))
