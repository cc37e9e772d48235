"""`sim operator`: send one signed operator command or obstacle set on the fleet's bus.

``sim operator cmd hold --to 2`` (a vehicle's sysid, or ``--to fleet``), ``resume``,
``engage``, ``set_standoff_radius --value 400`` and ``set_orbit_sense --value -1`` (both
``--to fleet`` only); ``sim operator obstacles FILE`` publishes the YAML or JSON list of
obstacles in FILE (companion config schema) as the retained bus set, added to each
companion's configured obstacles (``[]`` clears the bus's). Every message is signed with the
operator key of --key-file (companion.bus.auth) and stamped with the mission time (--epoch,
--time-scale as the companions') and a sequence number (wall milliseconds, so that successive
runs always increase). A retained obstacle set is refused by companions once it is older than
their bus.obstacles_max_age_s: run it again before then. Exit codes: 0 published, 2 bad
arguments or files, 3 not published (no connection, or the broker refused it).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from companion.cli import HelpFormatter
from companion.clock import MissionClock, parse_epoch
from companion.exit_codes import ExitCode
from sim.cli_args import add_subcommand
from sim.cli_args import argtype as _arg
from sim.tools.target_cli import BrokerAddress, check_plaintext, parse_broker, read_password

DEFAULT_USERNAME = "operator"


def _address(text: str) -> int | str:
    if text == "fleet":
        return text
    sysid = int(text)
    if not 1 <= sysid <= 254:
        raise ValueError(f"--to must be 'fleet' or a sysid 1..254, got {text!r}")
    return sysid


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    c = sub.add_parser("cmd", help="one operator command", formatter_class=HelpFormatter,
                       description="Send one signed operator command to a vehicle or the "
                                   "fleet.")
    c.add_argument("cmd", choices=("hold", "resume", "engage", "set_standoff_radius",
                                   "set_orbit_sense"),
                   help="hold, resume or engage (a vehicle or the fleet); set_standoff_radius "
                        "or set_orbit_sense with --value (the fleet only)")
    c.add_argument("--to", type=_arg(_address, "address"), required=True,
                   help="the vehicle's sysid, or 'fleet' (required: no command is unaddressed)")
    c.add_argument("--value", type=float, default=None, help="radius (m) or sense (+1/-1)")
    o = sub.add_parser("obstacles", help="the retained obstacle set (added to the configured)",
                       formatter_class=HelpFormatter,
                       description="Publish the retained obstacle set of the bus, added to "
                                   "each companion's configured obstacles ([] clears it).")
    o.add_argument("file", type=Path, help="YAML or JSON list of obstacles")
    for q in (c, o):
        q.add_argument("--broker", type=_arg(parse_broker, "broker"), required=True,
                       metavar="mqtt://HOST:PORT",
                       help="the fleet's broker (mqtts:// for TLS)")
        q.add_argument("--fleet", default="fleet", help="the fleet's name in the bus topics")
        q.add_argument("--prefix", default=None, help="topic prefix (default uavc/v1)")
        q.add_argument("--username", default=DEFAULT_USERNAME, help="the broker user")
        q.add_argument("--password-file", type=Path, required=True, metavar="FILE",
                       help="the user's password: first line, or the broker's credentials.json")
        q.add_argument("--key-file", type=Path, required=True, metavar="FILE",
                       help="the operator key (32 raw bytes or 64 hex digits, mode 0600)")
        q.add_argument("--tls-ca", type=Path, default=None, metavar="FILE",
                       help="CA certificate of an mqtts:// broker (default: the system's)")
        q.add_argument("--insecure", action="store_true",
                       help="allow mqtt:// (plain text) to a non-loopback broker")
        q.add_argument("--epoch", type=_arg(parse_epoch, "epoch"), required=True,
                       help="the mission epoch (the companions' mission.epoch as UTC)")
        q.add_argument("--time-scale", type=float, default=1.0,
                       help="mission s per wall s (the companions' mission.time_scale)")
        q.add_argument("--connect-timeout", type=float, default=10.0, metavar="WALL_S",
                       help="give up (exit 3) without a broker connection after WALL_S")


def register(subparsers: Any) -> None:
    """Add the ``operator`` subcommand to ``sim``'s subparsers."""
    add_subcommand(subparsers, "operator",
                   help="send a signed operator command or obstacle set",
                   description=__doc__, add_arguments=add_arguments, run=run)


def run(args: argparse.Namespace) -> int:
    from companion.bus.auth import read_operator_key  # noqa: PLC0415
    from companion.bus.messages import ObstacleList, OperatorCommand  # noqa: PLC0415
    from companion.bus.topics import DEFAULT_PREFIX, Topics  # noqa: PLC0415

    clock = MissionClock(float(args.epoch), float(args.time_scale))
    try:
        topics = Topics(fleet=args.fleet, prefix=args.prefix or DEFAULT_PREFIX)
        key = read_operator_key(args.key_file)
        check_plaintext(args.broker, args.insecure)
        password = read_password(args.password_file, args.username)
        stamp = {"fleet": args.fleet, "seq": time.time_ns() // 1_000_000,
                 "t_s": clock.mission_time_s()}
        msg: OperatorCommand | ObstacleList
        if args.what == "cmd":
            value: float | int | None = args.value
            if args.cmd == "set_orbit_sense" and value is not None:
                value = int(value)
            msg = OperatorCommand(**stamp, to=args.to, cmd=args.cmd, value=value)
        else:
            obstacles = yaml.safe_load(args.file.read_text(encoding="utf-8"))
            msg = ObstacleList(**stamp, obstacles=obstacles or [])
    except (ValueError, OSError, yaml.YAMLError) as exc:
        print(f"sim operator: {' '.join(str(exc).split())[:300]}", file=sys.stderr)
        return ExitCode.USAGE
    return asyncio.run(_publish(args.broker, args, topics, password, key, msg, clock))


async def _publish(b: BrokerAddress, args: argparse.Namespace, topics: Any, password: str,
                   key: bytes, msg: Any, clock: MissionClock) -> int:
    from companion.bus.client import BusClient  # noqa: PLC0415
    from companion.bus.messages import ObstacleList  # noqa: PLC0415

    client = BusClient(topics, host=b.host, port=b.port, username=args.username,
                       password=password, tls=b.tls, tls_ca_file=args.tls_ca if b.tls else None,
                       time_scale=float(args.time_scale), operator_key=key,
                       mission_time_s=clock.mission_time_s)
    await client.start()
    try:
        if not await client.wait_connected(float(args.connect_timeout)):
            print(f"sim operator: cannot connect to {b.host}:{b.port}: "
                  f"{client.stats.last_error}", file=sys.stderr)
            return ExitCode.LINK
        ok = await (client.publish_obstacles(msg) if isinstance(msg, ObstacleList)
                    else client.publish_cmd(msg))
    finally:
        await client.close()
    if not ok:
        why = client.stats.last_refusal or client.stats.last_error
        print(f"sim operator: not published: {why}", file=sys.stderr)
        return ExitCode.LINK
    print(f"published {args.what} seq={msg.seq} t_s={msg.t_s:.3f}", flush=True)
    return ExitCode.OK
