"""`sim stub`: run one stub autopilot process (also ``python -m sim.stub``).

Prints ``READY <sysid> api=<port> gcs=<port>`` once its links are bound (gcs=0 without a GCS
link), ends cleanly on SIGINT/SIGTERM (writing DIR/summary.json with ``--log DIR``).
``--signing-key FILE`` signs every frame sent (MAVLink 2 signing; FILE: 32 raw bytes or 64 hex
digits, chmod 600); with ``--require-signing`` unsigned or badly signed input is dropped and
counted, never answered.

``--count N`` runs N stubs in this process (``sim.stub.host``): one READY line per vehicle, then
``HOST READY N``. ``--vehicles FILE`` runs a host of the vehicles FILE lists, each with its own
stub options (what ``sim fleet --host-stubs`` gives it).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from companion import lockstep
from companion.clock import parse_epoch, wall_s
from companion.exit_codes import ExitCode
from sim.cli_args import add_subcommand
from sim.cli_args import argtype as _arg
from sim.errors import SimError
from sim.net import LOOPBACK
from sim.stub.config import (
    API_BIND_BASE,
    API_REMOTE_BASE,
    ARDUPILOT_AIRFRAMES,
    AUTOPILOTS,
    CLI_AIRFRAMES,
    DEFAULT_ORIGIN,
    GCS_BIND_BASE,
    GCS_REMOTE_PORT,
    JSBSIM,
    StartState,
    StubConfig,
    parse_address,
    parse_floats,
    parse_origin,
    parse_param,
    parse_rate,
    parse_start,
)
from sim.stub.jsbsim_airframe import DEFAULT_MODEL, check_jsbsim, parse_turbulence
from sim.stub.telemetry import STREAM_NAMES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--instance", type=int, default=0, help="SITL instance i (sysid i+1)")
    p.add_argument("--sysid", type=int, default=None,
                   help="override the system id (default: instance + 1)")
    p.add_argument("--autopilot", choices=AUTOPILOTS, default="px4",
                   help="personality: px4 (packed modes, offboard) or ardupilot (Copter / "
                        "Plane: plain mode numbers, GUIDED)")
    p.add_argument("--airframe", choices=CLI_AIRFRAMES, default="multicopter",
                   help="unicycle (paper model, PX4 velocity setpoints), multicopter, "
                        "fixed-wing (the unicycle model with the autopilot's real fixed-wing "
                        "command paths), or jsbsim (a fixed-wing flown by a JSBSim aircraft, "
                        "--model)")
    p.add_argument("--turbulence", type=_arg(parse_turbulence, "turbulence"), default=None,
                   metavar="SEVERITY[:SEED]",
                   help="with --airframe jsbsim: JSBSim's MIL-F-8785C turbulence, light, "
                        "moderate or severe, with a random seed (default 0)")
    p.add_argument("--model", default=None, metavar="NAME",
                   help="with --airframe jsbsim: the aircraft, by the name of one the jsbsim "
                        "package ships and the stub has airspeeds for (default and today: J3Cub)")
    p.add_argument("--firmware", default=None, metavar="X.Y.Z",
                   help="firmware release to model (AUTOPILOT_VERSION, parameter names, modes):"
                        " px4 1.15.4, 1.16.0 or 1.18.0 (default); ardupilot 4.4.4, 4.5.7, "
                        "4.6.3 or 4.7.0 (default)")
    p.add_argument("--name", default=None, help="vehicle name in truth.csv (default uav<sysid>)")
    p.add_argument("--api-bind", type=_arg(parse_address, "address"), default=None,
                   help=f"HOST:PORT (default {LOOPBACK}:{API_BIND_BASE}+i; port 0 = any)")
    p.add_argument("--api-remote", type=_arg(parse_address, "address"), default=None,
                   help=f"HOST:PORT (default {LOOPBACK}:{API_REMOTE_BASE}+i)")
    p.add_argument("--gcs-bind", type=_arg(parse_address, "address"), default=None,
                   help=f"HOST:PORT (default {LOOPBACK}:{GCS_BIND_BASE}+i)")
    p.add_argument("--gcs-remote", type=_arg(parse_address, "address"), default=None,
                   help=f"HOST:PORT (default {LOOPBACK}:{GCS_REMOTE_PORT})")
    p.add_argument("--no-gcs", action="store_true", help="no GCS link")
    p.add_argument("--start", type=_arg(parse_start, "start"), default=None,
                   help="X,Y,H,PSI start state (fleet ENU m, rad; default 0,0,0,0)")
    p.add_argument("--origin", type=_arg(parse_origin, "origin"), default=None,
                   help="LAT,LON,ALT fleet origin (deg, deg, m AMSL; default PX4 SITL's home, "
                        f"{DEFAULT_ORIGIN.lat_deg},{DEFAULT_ORIGIN.lon_deg},"
                        f"{DEFAULT_ORIGIN.alt_m:g})")
    p.add_argument("--epoch", type=_arg(parse_epoch, "epoch"), default=None,
                   help="mission epoch: 'now', unix seconds or ISO-8601 UTC (default now)")
    p.add_argument("--time-scale", type=float, default=1.0, help="mission s per wall s")
    p.add_argument("--wind", type=_arg(lambda t: parse_floats(t, 2, "--wind"), "wind"),
                   default=(0.0, 0.0), help="WX,WY wind (ENU m/s)")
    p.add_argument("--frozen-until-offboard", action="store_true",
                   help="hold the start state until first in OFFBOARD")
    p.add_argument("--refuse-offboard", type=int, default=0, metavar="N",
                   help="refuse the first N OFFBOARD requests (tests)")
    p.add_argument("--arm-delay", type=float, default=0.0, metavar="S",
                   help="not armable for the first S mission seconds")
    p.add_argument("--log", type=Path, default=None, metavar="DIR",
                   help="write DIR/truth.csv and DIR/summary.json")
    p.add_argument("--rate", type=_arg(parse_rate, "rate"), action="append", default=[],
                   metavar="STREAM=HZ", help=f"stream rate override on every link, by stream "
                   f"name (mission Hz, 0 turns it off; "
                   f"the defaults are the firmware's: PX4 its ONBOARD table on the API link and "
                   f"NORMAL on the GCS link, ArduCopter HEARTBEAT only, ArduPlane 1 Hz); "
                   f"streams: {', '.join(STREAM_NAMES)}")
    p.add_argument("--truth-rate", type=float, default=10.0, metavar="HZ",
                   help="truth.csv sample rate (mission Hz)")
    p.add_argument("--physics-step", type=float, default=0.02, metavar="S",
                   help="physics step (mission s)")
    p.add_argument("--telemetry-outage", type=_arg(lambda t: parse_floats(
                       t, 2, "--telemetry-outage START_S,DURATION_S"), "outage"),
                   action="append", default=[], metavar="START_S,DURATION_S",
                   help="mission-time window with no periodic output on the API link "
                        "(repeatable; tests of the companion's watchdogs)")
    p.add_argument("--param", type=_arg(parse_param, "param"), action="append", default=[],
                   metavar="NAME=VALUE", help="parameter default override")
    p.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                   help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits, mode "
                        "0600): sign every frame sent")
    p.add_argument("--resume-flight", action="store_true",
                   help="a restart mid-flight: pick the vehicle up where the previous process "
                        "left it (the last row of --log DIR/truth.csv), armed and airborne in "
                        "the hold mode, and append to that truth.csv (--start stays home)")
    p.add_argument("--count", type=int, default=1, metavar="N",
                   help="run N stub autopilots in this process (a host): vehicle i has "
                        "instance --instance+i and sysid --sysid+i (default instance+1+i), "
                        "the port plan of its instance (sim.stub.ports; --api-bind, "
                        "--api-remote and --gcs-bind PORTs become bases + i, 0 stays any), "
                        "truth.csv and summary.json in --log DIR/<name>/")
    p.add_argument("--starts", type=Path, default=None, metavar="FILE",
                   help="with --count: the start state of each vehicle, a YAML or JSON list "
                        "of N entries 'X,Y,H,PSI' or [X, Y, H, PSI] (default: --start, each "
                        f"vehicle {HOST_SPACING_M:g} m east of the one before)")
    p.add_argument("--vehicles", type=Path, default=None, metavar="FILE",
                   help="run a host of the vehicles FILE lists (YAML or JSON): a list of "
                        "mappings of this command's options without '--' (e.g. sysid: 2, "
                        "autopilot: ardupilot, api-bind: 127.0.0.1:14581, start: '1,2,0,0', "
                        "log: DIR (its own truth.csv), param: {NAME: VALUE}; true for a "
                        "flag, a list for a repeatable option); options not given come from "
                        "the command line; not with --count or --starts (with --shared-link: "
                        "every entry on the same ports)")
    p.add_argument("--shared-link", action="store_true",
                   help="with --count or --vehicles: all vehicles on one API (and one GCS) "
                        "socket, --api-bind"
                        " / --api-remote as given, input routed by target_system (0: all)")
    p.add_argument("--coalesce", action="store_true",
                   help="pack the streams due together into one datagram per link (fewer "
                        "datagrams for hosts of many vehicles; PX4's mavlink module sends a "
                        "datagram per message, the default) instead of a datagram per message")
    p.add_argument("--require-signing", action="store_true",
                   help="drop unsigned / badly signed input (RADIO_STATUS excepted), counted "
                        "in summary.json as <link>:unsigned and <link>:bad_signature")


def config_from_args(args: argparse.Namespace) -> StubConfig:
    i = int(args.instance)
    sysid = i + 1 if args.sysid is None else int(args.sysid)
    if not 1 <= sysid <= 254:
        raise ValueError(f"sysid must be 1..254, got {sysid}")
    jsbsim = args.airframe == JSBSIM
    airframe = "fixed-wing" if jsbsim else args.airframe
    if args.autopilot == "ardupilot" and airframe not in ARDUPILOT_AIRFRAMES:
        raise ValueError(f"--autopilot ardupilot needs --airframe "
                         f"{' or '.join(ARDUPILOT_AIRFRAMES)}, got {args.airframe!r}")
    if not (args.time_scale > 0 and args.physics_step > 0 and args.truth_rate > 0):
        raise ValueError("--time-scale, --physics-step and --truth-rate must be > 0")
    if args.require_signing and args.signing_key is None:
        raise ValueError("--require-signing needs --signing-key FILE")
    if args.resume_flight and (args.log is None or args.frozen_until_offboard):
        raise ValueError("--resume-flight needs --log DIR (its truth.csv) and no "
                         "--frozen-until-offboard")
    if jsbsim:
        check_jsbsim(args.model or DEFAULT_MODEL, (args.start or StartState()).h_m)
    elif args.turbulence is not None or args.model is not None:
        raise ValueError(f"{'--turbulence' if args.turbulence is not None else '--model'} "
                         "needs --airframe jsbsim (the kinematic models have no FDM)")
    rates = dict(args.rate)  # over the personality's defaults (``default_rates_hz``)
    no_gcs = bool(args.no_gcs)
    return StubConfig(
        instance=i, sysid=sysid, autopilot=args.autopilot, airframe=airframe,
        dynamics=JSBSIM if jsbsim else "kinematic", fdm_model=args.model or DEFAULT_MODEL,
        turbulence=args.turbulence,
        firmware=args.firmware,
        name=args.name or f"uav{sysid}",
        api_bind=args.api_bind or (LOOPBACK, API_BIND_BASE + i),
        api_remote=args.api_remote or (LOOPBACK, API_REMOTE_BASE + i),
        gcs_bind=None if no_gcs else (args.gcs_bind or (LOOPBACK, GCS_BIND_BASE + i)),
        gcs_remote=None if no_gcs else (args.gcs_remote or (LOOPBACK, GCS_REMOTE_PORT)),
        start=args.start or StartState(), origin=args.origin or DEFAULT_ORIGIN,
        epoch_utc=wall_s() if args.epoch is None else args.epoch,
        time_scale=float(args.time_scale), wind_m_s=(float(args.wind[0]), float(args.wind[1])),
        frozen_until_offboard=bool(args.frozen_until_offboard),
        refuse_offboard=max(0, int(args.refuse_offboard)), arm_delay_s=float(args.arm_delay),
        log_dir=args.log, rates_hz=rates, truth_rate_hz=float(args.truth_rate),
        physics_step_s=float(args.physics_step), param_overrides=dict(args.param),
        telemetry_outages=tuple((float(a), float(b)) for a, b in args.telemetry_outage),
        signing_key=args.signing_key, require_signing=bool(args.require_signing),
        resume_flight=bool(args.resume_flight),
        coalesce=bool(getattr(args, "coalesce", False)))


HOST_SPACING_M = 5.0
"""Default start spacing of a host's vehicles (east of --start)."""


def parse_starts(path: Path, count: int) -> list[StartState]:
    """``--starts FILE``: N start states; ValueError naming the file and the bad entry."""
    import yaml  # noqa: PLC0415

    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"--starts {path}: cannot read: {exc}".splitlines()[0]) from None
    if not isinstance(data, list):
        raise ValueError(f"--starts {path}: expected a list of {count} start states")
    if len(data) != count:
        raise ValueError(f"--starts {path}: {len(data)} entries for --count {count}")
    out = []
    for k, entry in enumerate(data):
        text = (",".join(str(v) for v in entry) if isinstance(entry, list)
                else str(entry))
        try:
            out.append(parse_start(text))
        except ValueError as exc:
            raise ValueError(f"--starts {path}: entry {k} ({entry!r}): {exc}") from None
    return out


def _shift(address: tuple[str, int], i: int) -> tuple[str, int]:
    if address[1] == 0:
        return address
    return (address[0], address[1] + i)


def host_configs_from_args(args: argparse.Namespace) -> list[StubConfig]:
    """``--count N``: the config of each vehicle of the host (see ``--count``)."""
    from sim.stub.ports import port_plan  # noqa: PLC0415

    n = int(args.count)
    if n < 1:
        raise ValueError(f"--count must be >= 1, got {n}")
    if args.name is not None:
        raise ValueError("--name names one vehicle: a host names vehicle i uav<sysid>")
    if args.shared_link and args.signing_key is not None:
        raise ValueError(SHARED_SIGNING_REFUSAL)
    base = replace_ns(args, count=1)
    first = config_from_args(base)
    if first.sysid + n - 1 > 254:
        raise ValueError(f"--count {n} from sysid {first.sysid}: sysids must be 1..254")
    start = first.start
    starts = (parse_starts(args.starts, n) if args.starts is not None else
              [replace(start, x_m=start.x_m + HOST_SPACING_M * i) for i in range(n)])
    configs = []
    for i in range(n):
        inst = first.instance + i
        plan = port_plan(inst)
        if args.shared_link:
            api_bind, api_remote = first.api_bind, first.api_remote
            gcs_bind, gcs_remote = first.gcs_bind, first.gcs_remote
        else:
            api_bind = (_shift(args.api_bind, i) if args.api_bind
                        else (LOOPBACK, plan.api_bind))
            api_remote = (_shift(args.api_remote, i) if args.api_remote
                          else (LOOPBACK, plan.api_remote))
            gcs_bind = None if args.no_gcs else (
                _shift(args.gcs_bind, i) if args.gcs_bind else (LOOPBACK, plan.gcs_bind))
            gcs_remote = first.gcs_remote
        sysid = first.sysid + i
        name = f"uav{sysid}"
        configs.append(replace(
            first, instance=inst, sysid=sysid, name=name, api_bind=api_bind,
            api_remote=api_remote, gcs_bind=gcs_bind, gcs_remote=gcs_remote, start=starts[i],
            log_dir=None if first.log_dir is None else first.log_dir / name))
    return configs


SHARED_SIGNING_REFUSAL = "--shared-link: signing is per vehicle link (not on a shared one)"
"""The host decodes a shared socket's input with one codec, before it knows the vehicle."""
HOST_ONLY_OPTIONS = ("count", "starts", "vehicles", "shared_link")
"""Options of the whole host, never of one vehicle of a ``--vehicles`` file."""


class _EntryError(SimError, ValueError):
    pass


class _EntryParser(argparse.ArgumentParser):
    """Parses one ``--vehicles`` entry's options: an error is a ValueError, not an exit."""

    def error(self, message: str) -> Any:
        raise _EntryError(message)


def entry_argv(entry: dict[str, Any]) -> list[str]:
    """A ``--vehicles`` entry as stub options ("--key=value" each: a value may start with
    "-"); ValueError for an option of the whole host (the parser judges the rest)."""
    argv: list[str] = []
    for key, value in entry.items():
        dest = str(key).replace("-", "_")
        if dest in HOST_ONLY_OPTIONS:
            raise ValueError(f"{key}: an option of the whole host, not of one vehicle")
        opt = "--" + dest.replace("_", "-")
        if value is True:
            argv.append(opt)
        elif value is False or value is None:
            continue
        elif isinstance(value, dict):
            argv += [f"{opt}={k}={v!r}" if isinstance(v, float) else f"{opt}={k}={v}"
                     for k, v in value.items()]
        elif isinstance(value, list) and dest != "start":
            argv += [f"{opt}={_scalar(v)}" for v in value]
        else:
            argv.append(f"{opt}={_scalar(value)}")
    return argv


def _scalar(value: Any) -> str:
    if isinstance(value, list):  # [X, Y, H, PSI] for start
        return ",".join(_scalar(v) for v in value)
    return repr(value) if isinstance(value, float) else str(value)


def vehicle_configs_from_file(args: argparse.Namespace) -> list[StubConfig]:
    """``--vehicles FILE``: one config per entry, its options over the command line's;
    ValueError naming the file and the entry."""
    import yaml  # noqa: PLC0415

    path = args.vehicles
    if int(args.count) != 1 or args.starts is not None:
        raise ValueError("--vehicles lists every vehicle: not with --count or --starts")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"--vehicles {path}: cannot read: {exc}".splitlines()[0]) from None
    if not isinstance(data, list) or not data:
        raise ValueError(f"--vehicles {path}: expected a list of vehicles (mappings of stub "
                         "options)")
    parser = _EntryParser(prog="sim stub", add_help=False)
    add_arguments(parser)
    # One epoch for all when none is given (each config would otherwise read the clock).
    common = replace_ns(args, epoch=wall_s() if args.epoch is None else args.epoch)
    configs = []
    for k, entry in enumerate(data):
        label = f"entry {k}"
        try:
            if not isinstance(entry, dict):
                raise ValueError("expected a mapping of stub options")
            label += (f" ({entry['name']})" if entry.get("name")
                      else f" (sysid {entry['sysid']})" if entry.get("sysid") else "")
            ns = parser.parse_args(entry_argv(entry), namespace=replace_ns(common))
            config = config_from_args(ns)
            if "log" not in entry and args.log is not None:  # as --count: DIR/<name>/
                config = replace(config, log_dir=args.log / config.name)
            configs.append(config)
        except ValueError as exc:
            raise ValueError(f"--vehicles {path}: {label}: {exc}") from None
    try:
        if args.shared_link:
            _check_shared(configs)
        _check_distinct(configs, binds=not args.shared_link)
    except ValueError as exc:
        raise ValueError(f"--vehicles {path}: {exc}") from None
    return configs


def _check_shared(configs: list[StubConfig]) -> None:
    """--shared-link: one socket of each kind, so every entry names the same binds and
    remotes (the first entry's); sysids distinct."""
    first = configs[0]
    links = ("api_bind", "api_remote", "gcs_bind", "gcs_remote")
    for k, c in enumerate(configs[1:], 1):
        differ = [name for name in links if getattr(c, name) != getattr(first, name)]
        if differ:
            raise ValueError(f"entry {k} ({c.name}): --shared-link puts every vehicle on one "
                             f"socket, but its {', '.join(d.replace('_', '-') for d in differ)}"
                             f" differ from entry 0's")
    if any(c.signing_key is not None for c in configs):
        raise ValueError(SHARED_SIGNING_REFUSAL)


def replace_ns(args: argparse.Namespace, **changes: Any) -> argparse.Namespace:
    return argparse.Namespace(**{**vars(args), **changes})


def run(args: argparse.Namespace) -> int:
    # (lazy: keeps `sim --help` light)
    from sim.stub.build import make_params, make_signing  # noqa: PLC0415
    from sim.stub.groundtruth import TRUTH_FILE, last_truth_row  # noqa: PLC0415
    from sim.stub.process import serve, serve_host  # noqa: PLC0415

    vehicles = getattr(args, "vehicles", None) is not None
    host = vehicles or int(getattr(args, "count", 1)) != 1 \
        or getattr(args, "starts", None) is not None or bool(getattr(args, "shared_link", False))
    try:
        configs = (vehicle_configs_from_file(args) if vehicles
                   else host_configs_from_args(args) if host else [config_from_args(args)])
        for k, config in enumerate(configs):
            try:
                make_params(config)  # an unknown or out-of-range --param: one line, exit 2
                make_signing(config)  # a bad key file: one line naming it, exit 2
                start_h_m = config.start.h_m
                if config.resume_flight and config.log_dir is not None:
                    start_h_m = last_truth_row(config.log_dir / TRUTH_FILE).h_m  # none: exit 2
                if config.dynamics == JSBSIM:  # every vehicle's start (--starts, a resume)
                    check_jsbsim(config.fdm_model, start_h_m)
            except ValueError as exc:
                if not vehicles:
                    raise
                raise ValueError(f"--vehicles {args.vehicles}: entry {k} ({config.name}): "
                                 f"{exc}") from None
    except ValueError as exc:
        print(f"sim stub: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    if host:
        return serve_host(configs, shared=bool(args.shared_link))
    return serve(configs[0])


def _check_distinct(configs: list[StubConfig], *, binds: bool = True) -> None:
    """The vehicles of a ``--vehicles`` host: distinct sysids, bind ports (unless shared:
    ``binds`` False) and log folders."""
    seen: dict[object, str] = {}
    for c in configs:
        owned = [(("sysid", c.sysid), f"sysid {c.sysid}"),
                 *((("bind", a), f"bind address {a[0]}:{a[1]}")
                   for a in (c.api_bind, c.gcs_bind) if binds and a is not None and a[1] != 0),
                 *([(("log", c.log_dir), f"log folder {c.log_dir}")] if c.log_dir else [])]
        for key, what in owned:
            if key in seen:
                raise ValueError(f"{c.name}: {what} is also {seen[key]}'s (one host, "
                                 "distinct vehicles)")
            seen[key] = c.name
    if len({(c.physics_step_s, c.epoch_utc, c.time_scale) for c in configs}) != 1:
        raise ValueError("the vehicles of a host share --epoch, --time-scale and "
                         "--physics-step (one clock, one physics grid)")


def register(subparsers: Any) -> None:
    """Add the ``stub`` subcommand to ``sim``'s subparsers."""
    add_subcommand(subparsers, "stub",
                   help="PX4-like MAVLink stub autopilot (one vehicle)",
                   description=__doc__, add_arguments=add_arguments, run=run, raw=False)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.stub", description=__doc__)
    add_arguments(parser)
    args = parser.parse_args(argv)
    lockstep.join_from_env()  # before any clock is read (a lockstep run's virtual time)
    return run(args)
