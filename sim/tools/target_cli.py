"""`sim target CONFIG`: publish noisy detections of a scenario's target on the fleet's bus.

The scenario's ``target`` section gives the true motion (its ``origin`` the frame for
geodetic waypoints). Sample k is taken at mission time k / --rate (mission time from the
shared --epoch and --time-scale, as in `sim stub`), with Gaussian noise of --noise-m per axis;
--dropout windows publish nothing, --loss P loses a message at random (its seq is used, so a
receiver sees the gap). Messages are ``TargetTrack`` (position only, ``sigma_m`` = --noise-m)
on ``<prefix>/<fleet>/target/track`` as user --username; without --broker they are printed as
JSON lines instead. --truth FILE writes every sample (t_s, seq, true and measured x/y, dropped,
reason).

Prints ``READY target seed=<seed> ...`` once connected (or at once without a broker), and at
the end ``DONE samples=... published=...``. Runs until mission time --duration (from the
epoch, as the companion's mission.duration_s) or until SIGINT/SIGTERM. Exit codes: 0 done
or interrupted, 2 bad config or arguments, 3 no broker connection within --connect-timeout.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import secrets
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from companion import lockstep
from companion.clock import MissionClock, parse_epoch, wall_s
from companion.config import ConfigError
from companion.exit_codes import ExitCode
from sim.cli_args import add_subcommand
from sim.cli_args import argtype as _arg
from sim.tools.target_publisher import DetectionGenerator, parse_dropout

DEFAULT_RATE_HZ = 5.0
DEFAULT_NOISE_M = 5.0
DEFAULT_USERNAME = "target"


@dataclass(frozen=True)
class BrokerAddress:
    host: str
    port: int
    tls: bool


def parse_broker(text: str) -> BrokerAddress:
    """``mqtt://HOST:PORT`` (default port 1883) or ``mqtts://HOST:PORT`` (TLS, 8883)."""
    url = urlsplit(text)
    if url.scheme not in ("mqtt", "mqtts") or not url.hostname:
        raise ValueError(f"broker must be mqtt://HOST:PORT or mqtts://HOST:PORT, got "
                         f"{url.scheme or 'no scheme'}://{url.hostname or 'no host'}")
    if url.username is not None or url.password is not None:  # never echoed: a password
        raise ValueError("broker URL takes no credentials (use --username / --password-file)")
    if url.path not in ("", "/") or url.query:
        raise ValueError(f"broker URL {url.scheme}://{url.hostname} takes no path or query "
                         "(not shown: it may hold a secret)")
    try:
        port = url.port
    except ValueError:
        raise ValueError(f"bad port in the broker URL {url.scheme}://{url.hostname}") from None
    tls = url.scheme == "mqtts"
    return BrokerAddress(url.hostname, port or (8883 if tls else 1883), tls)


def check_plaintext(b: BrokerAddress, insecure: bool) -> None:
    """The companion's rule (bus.insecure): mqtt:// sends the password in clear, so only to a
    loopback host unless the operator says ``--insecure``."""
    from companion.config.companion import is_loopback  # noqa: PLC0415

    if not b.tls and not insecure and not is_loopback(b.host):
        raise ValueError(f"--broker mqtt://{b.host} is plain text to a non-loopback host (the "
                         "password would cross the network in clear): use mqtts:// or "
                         "--insecure")


def read_password(path: Path, username: str) -> str:
    """A password file: its first line, or a JSON object with ``users`` (the broker's
    credentials.json, sim/fleet/broker.py): that user's entry."""
    text = path.read_text(encoding="utf-8")
    try:
        data = json.loads(text)
    except ValueError:
        data = None
    if isinstance(data, dict) and isinstance(data.get("users"), dict):
        users = data["users"]
        if username not in users:
            raise ValueError(f"{path}: no password for user {username!r}")
        return str(users[username])
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise ValueError(f"{path}: empty password file")
    return lines[0].strip()


def _probability(text: str) -> float:
    p = float(text)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"must be in [0, 1], got {text}")
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=Path, help="scenario YAML (its target section is published)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key as in sim scenario (e.g. "
                        "--set target.velocity_m_s=[0,5]); repeatable")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ",
                   help=f"detections per mission second (default {DEFAULT_RATE_HZ:g})")
    p.add_argument("--noise-m", type=float, default=DEFAULT_NOISE_M, metavar="M",
                   help=f"position noise, 1-sigma per axis (default {DEFAULT_NOISE_M:g} m)")
    p.add_argument("--seed", type=int, default=None,
                   help="noise and loss seed (default random; printed on the READY line)")
    p.add_argument("--dropout", type=_arg(parse_dropout, "dropout"), action="append",
                   default=[], metavar="START_S,DURATION_S",
                   help="mission-time window without detections (repeatable)")
    p.add_argument("--loss", type=_arg(_probability, "probability"), default=0.0, metavar="P",
                   help="probability that a message is lost (its seq is skipped)")
    p.add_argument("--epoch", type=_arg(parse_epoch, "epoch"), default=None,
                   help="mission epoch: 'now', unix seconds or ISO-8601 UTC (default now)")
    p.add_argument("--time-scale", type=float, default=1.0, help="mission s per wall s")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="end at mission time S, the mission's length from its epoch (as the "
                        "companion's mission.duration_s; with --epoch now: S mission seconds "
                        "from the start); default until a signal")
    p.add_argument("--truth", type=Path, default=None, metavar="FILE",
                   help="write a CSV of every sample (what was published, what was not)")
    p.add_argument("--broker", type=_arg(parse_broker, "broker"), default=None,
                   metavar="mqtt://HOST:PORT",
                   help="the fleet's broker (default: print the messages as JSON lines)")
    p.add_argument("--fleet", default="fleet", help="fleet name in the topics")
    p.add_argument("--prefix", default=None, help="topic layout prefix (default uavc/v1)")
    p.add_argument("--username", default=DEFAULT_USERNAME,
                   help=f"broker user (default {DEFAULT_USERNAME!r})")
    p.add_argument("--password-file", type=Path, default=None, metavar="FILE",
                   help="the user's password: first line, or the broker's credentials.json")
    p.add_argument("--tls-ca", type=Path, default=None, metavar="FILE",
                   help="CA certificate for mqtts://")
    p.add_argument("--insecure", action="store_true",
                   help="allow mqtt:// (plain text) to a non-loopback broker")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="WALL_S",
                   help="give up (exit 3) if the broker is not reachable this long at start")


def register(subparsers: Any) -> None:
    """Add the ``target`` subcommand to ``sim``'s subparsers."""
    add_subcommand(subparsers, "target",
                   help="publish noisy detections of a scenario's target",
                   description=__doc__, add_arguments=add_arguments, run=run)


def _generator(args: argparse.Namespace, seed: int) -> DetectionGenerator:
    from sim.world.scenario import load_scenario_with_overrides  # noqa: PLC0415

    _, scn = load_scenario_with_overrides(args.config, args.overrides)
    return DetectionGenerator(scn.target, rate_hz=float(args.rate), noise_m=float(args.noise_m),
                              seed=seed, dropouts=tuple(args.dropout), loss_p=float(args.loss))


def run(args: argparse.Namespace) -> int:
    seed = secrets.randbits(32) if args.seed is None else int(args.seed)
    try:
        if not (math.isfinite(args.time_scale) and args.time_scale > 0):
            raise ValueError("--time-scale must be finite and > 0")
        if args.duration is not None and not (math.isfinite(args.duration)
                                              and args.duration > 0):
            raise ValueError("--duration must be finite and > 0")
        if not args.connect_timeout > 0:
            raise ValueError("--connect-timeout must be > 0")
        generator = _generator(args, seed)
        password = None
        if args.broker is not None:
            if args.password_file is None:
                raise ValueError("--broker needs --password-file")
            check_plaintext(args.broker, args.insecure)
            password = read_password(args.password_file, args.username)
        from companion.bus.topics import DEFAULT_PREFIX, Topics  # noqa: PLC0415

        topics = Topics(fleet=args.fleet, prefix=args.prefix or DEFAULT_PREFIX)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"sim target: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    epoch = wall_s() if args.epoch is None else float(args.epoch)
    clock = MissionClock(epoch, float(args.time_scale))
    try:
        return lockstep.run(_main(args, generator, clock, topics, password))
    except KeyboardInterrupt:
        return ExitCode.OK


async def _main(args: argparse.Namespace, generator: DetectionGenerator, clock: MissionClock,
                topics: Any, password: str | None) -> int:
    from companion.bus.client import BusClient  # noqa: PLC0415 (lazy: keeps `sim --help` light)
    from companion.bus.messages import TargetTrack  # noqa: PLC0415
    from sim.tools.target_publisher import TargetPublisher, TruthWriter  # noqa: PLC0415

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    client: BusClient | None = None
    sink_name = "stdout"
    if args.broker is not None:
        b = args.broker
        assert password is not None
        client = BusClient(topics, host=b.host, port=b.port, username=args.username,
                           password=password, client_id=f"{args.username}-{secrets.token_hex(3)}",
                           tls=b.tls, tls_ca_file=args.tls_ca if b.tls else None,
                           time_scale=float(args.time_scale),
                           mission_time_s=clock.mission_time_s, lockstep_member=True)
        await client.start()
        waiter = asyncio.create_task(client.wait_connected(float(args.connect_timeout)))
        stopper = asyncio.create_task(stop.wait())
        await asyncio.wait({waiter, stopper}, return_when=asyncio.FIRST_COMPLETED)
        stopper.cancel()
        if stop.is_set():
            waiter.cancel()
            await client.close()
            return ExitCode.OK
        if not waiter.result():
            print(f"sim target: cannot connect to {b.host}:{b.port} within "
                  f"{args.connect_timeout:g} s: {client.stats.last_error}", file=sys.stderr)
            await client.close()
            return ExitCode.LINK
        sink_name = f"{'mqtts' if b.tls else 'mqtt'}://{b.host}:{b.port}/{topics.target_track()}"
        sink = client.publish_target
    else:
        async def sink(msg: TargetTrack) -> bool:
            sys.stdout.write(msg.to_payload().decode() + "\n")
            sys.stdout.flush()
            return True

    truth = TruthWriter(args.truth) if args.truth is not None else None
    publisher = TargetPublisher(generator, clock, sink, truth, end_s=args.duration)
    print(f"READY target seed={generator.seed} rate={generator.rate_hz:g} "
          f"noise_m={generator.noise_m:g} t_s={clock.mission_time_s():.3f} sink={sink_name}",
          flush=True)
    rc = ExitCode.OK
    try:
        await publisher.run(stop)
    except Exception as exc:  # a bug: still close cleanly, but say so
        print(f"sim target: {type(exc).__name__}: {exc}", file=sys.stderr)
        rc = ExitCode.FAILED
    finally:
        if truth is not None:
            truth.close()
        if client is not None:
            await client.close()
    print(f"DONE {publisher.stats.line()}", flush=True)
    return rc


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sim target", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return run(parser.parse_args(argv))
