"""`sim impair`: a UDP link impairment proxy between a stub autopilot and a companion.

The stub's ``--api-remote`` points at ``--listen`` (vehicle side); the proxy forwards to the
companion's ``udpin://`` port (``--forward``) from its companion-side socket (``--bind``,
default any free port) and sends the companion's replies back to the stub (address learnt
from its datagrams, or ``--vehicle-peer``). Directions: ``down`` = vehicle -> companion
(telemetry), ``up`` = companion -> vehicle (commands, setpoints).

Every impairment option applies to both directions; its ``--down-...`` / ``--up-...`` form
sets one direction only and wins over the common one (``--loss 0.1 --up-loss 0.5``: 10 % down,
50 % up). ``--outage`` windows add up: common ones apply to both directions, ``--up-outage`` /
``--down-outage`` ones to that direction as well. All durations are mission seconds and rates
per mission second (mission time from --epoch and --time-scale, as in `sim stub`); more in
docs/simulation.md, "Link impairment".

Prints ``READY impair listen=HOST:PORT forward=HOST:PORT bind=HOST:PORT seed=N t_s=T`` once
bound; on SIGINT/SIGTERM prints ``DONE <counters as JSON>``, writes them to ``--stats FILE``
(``{"down": {...}, "up": {...}, ...}``) and exits 0. Exit 2: bad arguments or a port in use.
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
from pathlib import Path
from typing import Any

from companion import lockstep
from companion.clock import parse_epoch, wall_s
from companion.exit_codes import ExitCode
from sim.cli_args import add_subcommand
from sim.cli_args import argtype as _arg
from sim.impair.proxy import (
    DIRECTIONS,
    Impairment,
    ImpairmentProxy,
    parse_hostport,
    parse_outage,
)


def _probability(text: str) -> float:
    p = float(text)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"must be in [0, 1], got {text}")
    return p


def _non_negative(text: str) -> float:
    v = float(text)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"must be finite and >= 0, got {text}")
    return v


def _positive(text: str) -> float:
    v = float(text)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"must be finite and > 0, got {text}")
    return v


# option name -> (Impairment field, argparse type, metavar, help)
_IMPAIRMENTS: tuple[tuple[str, str, Any, str, str], ...] = (
    ("loss", "loss", _arg(_probability, "probability"), "P", "probability a datagram is lost"),
    ("delay", "delay_s", _arg(_non_negative, "seconds"), "S", "mean added delay, mission s"),
    ("jitter", "jitter_s", _arg(_non_negative, "seconds"), "S",
     "delay jitter, mission s: uniform half-width (or sigma with --jitter-dist normal)"),
    ("duplicate", "duplicate", _arg(_probability, "probability"), "P",
     "probability a datagram is sent twice"),
    ("reorder", "reorder", _arg(_probability, "probability"), "P",
     "probability a datagram is held back behind the next one"),
    ("rate", "rate_hz", _arg(_positive, "rate"), "HZ",
     "token-bucket limit, datagrams per mission s (excess dropped)"),
    ("burst", "burst", _arg(_positive, "burst"), "N",
     "token-bucket size in datagrams (default max(1, rate/10))"),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    addr = _arg(parse_hostport, "address")
    p.add_argument("--listen", type=addr, required=True, metavar="HOST:PORT",
                   help="vehicle side: the port the stub sends to (its --api-remote); 0 = any")
    p.add_argument("--forward", type=addr, required=True, metavar="HOST:PORT",
                   help="companion side: the companion's udpin:// port")
    p.add_argument("--bind", type=addr, default=("127.0.0.1", 0), metavar="HOST:PORT",
                   help="the companion-side socket (default 127.0.0.1:0)")
    p.add_argument("--vehicle-peer", type=addr, default=None, metavar="HOST:PORT",
                   help="the stub's address (default: learnt from its datagrams)")
    for prefix, scope in (("", "both directions"), ("down-", "vehicle -> companion only"),
                          ("up-", "companion -> vehicle only")):
        for opt, _field, kind, metavar, text in _IMPAIRMENTS:
            p.add_argument(f"--{prefix}{opt}", type=kind, default=None, metavar=metavar,
                           help=f"{text} ({scope})" if prefix else text)
        p.add_argument(f"--{prefix}outage", type=_arg(parse_outage, "outage"), action="append",
                       default=[], metavar="START_S,DURATION_S",
                       help=(f"drop everything in this mission-time window ({scope}); "
                             "repeatable"))
    p.add_argument("--jitter-dist", choices=("uniform", "normal"), default="uniform",
                   help="jitter distribution (default uniform)")
    p.add_argument("--epoch", type=_arg(parse_epoch, "epoch"), default=None,
                   help="mission epoch: 'now', unix seconds or ISO-8601 UTC (default now)")
    p.add_argument("--time-scale", type=_arg(_positive, "time scale"), default=1.0,
                   help="mission s per wall s")
    p.add_argument("--seed", type=int, default=None,
                   help="random seed (default random; printed on the READY line)")
    p.add_argument("--stats", type=Path, default=None, metavar="FILE",
                   help="write the counters as JSON here at exit")


def register(subparsers: Any) -> None:
    """Add the ``impair`` subcommand to ``sim``'s subparsers."""
    add_subcommand(subparsers, "impair",
                   help="UDP link impairment proxy (loss, delay, ...)",
                   description=__doc__, add_arguments=add_arguments, run=run)


def impairments(args: argparse.Namespace) -> dict[str, Impairment]:
    """Each direction's Impairment from the common and per-direction options."""
    out: dict[str, Impairment] = {}
    for name in DIRECTIONS:
        kwargs: dict[str, Any] = {}
        for opt, fld, _kind, _metavar, _text in _IMPAIRMENTS:
            attr = opt.replace("-", "_")
            specific = getattr(args, f"{name}_{attr}")
            common = getattr(args, attr)
            value = specific if specific is not None else common
            if value is not None:
                kwargs[fld] = float(value)
        outages = tuple(args.outage) + tuple(getattr(args, f"{name}_outage"))
        out[name] = Impairment(jitter=args.jitter_dist, outages=outages, **kwargs)
    return out


def run(args: argparse.Namespace) -> int:
    seed = secrets.randbits(32) if args.seed is None else int(args.seed)
    try:
        imps = impairments(args)
    except ValueError as exc:
        print(f"sim impair: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    epoch = wall_s() if args.epoch is None else float(args.epoch)
    proxy = ImpairmentProxy(args.listen, args.forward, down=imps["down"], up=imps["up"],
                            epoch_utc=epoch, time_scale=float(args.time_scale), seed=seed,
                            companion_bind=args.bind, vehicle_peer=args.vehicle_peer)
    try:
        return lockstep.run(_main(args, proxy))
    except KeyboardInterrupt:
        return ExitCode.OK


def _host_port(a: tuple[str, int]) -> str:
    return f"{a[0]}:{a[1]}"


async def _main(args: argparse.Namespace, proxy: ImpairmentProxy) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await proxy.start()
    except OSError as exc:
        print(f"sim impair: cannot bind: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    try:
        print(f"READY impair listen={_host_port(proxy.listen_address)} "
              f"forward={_host_port(proxy.forward)} "
              f"bind={_host_port(proxy.companion_side_address)} seed={proxy.seed} "
              f"t_s={proxy.clock.mission_time_s():.3f}", flush=True)
        await stop.wait()
    finally:
        proxy.close()
    report = {**proxy.stats(), "seed": proxy.seed, "time_scale": proxy.clock.time_scale,
              "impairments": {k: repr(v) for k, v in proxy.impairments.items()}}
    if args.stats is not None:
        args.stats.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    print(f"DONE {json.dumps(proxy.stats(), separators=(',', ':'))}", flush=True)
    return ExitCode.OK


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sim impair", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
