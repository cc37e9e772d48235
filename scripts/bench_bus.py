#!/usr/bin/env python3
"""Benchmark of the MQTT bus through a real mosquitto (prints figures).

One Python process simulates a fleet of n companions: n ``BusClient``s (users uav1..uavn, one
TCP connection each) that each publish their ``VehicleState`` at 10 Hz (QoS 0, on a 10 Hz
schedule with a random phase, as n independent companions would) and subscribe to every
vehicle's state (MQTT v5 *no local*: n - 1 neighbours each). Every received message goes
through that client's ``Inbox`` (validation, order, staleness), as a companion's would.

Figures over a measured window (after a warm-up), for each fleet size:

- state messages published per second, deliveries expected (published x (n - 1)) and
  delivered per second, delivered/expected;
- the delay from a state publish to its use: mission time (time scale 1, one clock in this
  process) when the message has been accepted by the receiving companion's Inbox minus the
  message's own ``t_s``, stamped just before it was serialised and published. "Use in a
  neighbour's guidance" is measured as this delivery into the subscriber's Inbox (the guidance
  tick that reads it next adds up to one tick period on top). p50, p99, max;
- CPU of this process and of mosquitto over the window (/proc), and this process's CPU per
  message handled (publishes + deliveries, over the window and the drain that follows it).

The baseline in the same run is a small fleet (5 vehicles by default) through the same broker
setup: its delay is the bus's floor on this machine when nothing queues.

Usage: .venv/bin/python scripts/bench_bus.py [--sizes 5,50] [--seconds 20] [--warmup 3]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import platform
import random
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, cast

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from companion.bus.client import BusClient  # noqa: E402
from companion.bus.inbox import Inbox  # noqa: E402
from companion.bus.messages import VehicleState  # noqa: E402
from companion.bus.topics import Topics  # noqa: E402
from companion.clock import MissionClock  # noqa: E402
from companion.exit_codes import ExitCode  # noqa: E402
from sim.fleet.broker import Mosquitto, find_executable, vehicle_user  # noqa: E402

RATE_HZ = 10.0
DRAIN_MAX_S = 30.0


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass
class Window:
    start_s: float = math.inf   # mission time
    end_s: float = -math.inf

    def __contains__(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


@dataclass
class Result:
    n: int
    subscribers: int
    protocol: str
    seconds: float
    published: int = 0
    published_by: Counter[int] = field(default_factory=Counter)
    delivered: int = 0
    skipped_ticks: int = 0
    publish_failures: int = 0
    delays_s: list[float] = field(default_factory=list)
    drops: int = 0
    drain_s: float = 0.0
    proc_cpu: float = 0.0
    cpu_per_msg_s: float = 0.0
    broker_cpu: float = 0.0


async def run_fleet(n: int, seconds: float, warmup_s: float, workdir: Path,
                    protocol: Literal["5", "3.1.1"] = "5", subscribers: int | None = None
                    ) -> Result:
    """n companions publishing; the first ``subscribers`` of them (all by default) also
    subscribed to every state."""
    subs = n if subscribers is None else subscribers
    topics = Topics(fleet="bench")
    broker = Mosquitto(workdir / f"fleet{n}-{subs}-v{protocol}", topics=topics,
                       sysids=range(1, n + 1))
    broker.start()
    result = Result(n, subs, protocol, seconds)
    clock = MissionClock.starting_now()
    window = Window()
    stop = asyncio.Event()
    last_arrival = [0.0]
    clients = [BusClient(topics, host=broker.host, port=broker.port,
                         username=vehicle_user(i), password=broker.password(vehicle_user(i)),
                         sysid=i, subscriptions=[topics.all_states()] if i <= subs else [],
                         mission_time_s=clock.mission_time_s, queue_size=10_000_000,
                         protocol=protocol)
               for i in range(1, n + 1)]
    try:
        for c in clients:
            await c.start()
        for c in clients:
            if not await c.wait_connected(20.0):
                raise RuntimeError(f"{c.client_id} did not connect: {c.stats.last_error}")
        # No age limit here, so that late messages are measured too; "fresh" is judged
        # against the companion's default (2 s) when the figures are printed.
        inboxes = [Inbox(topics, max_age_s={"state": 1e9}, drift_warn_s=1e9)
                   for _ in clients[:subs]]

        async def consume(client: BusClient, inbox: Inbox) -> None:
            async for m in client.messages():
                accepted = inbox.accept(m.topic, m.payload, m.arrival_s, clock.mission_time_s())
                if accepted is None:
                    continue
                msg = accepted.message
                assert isinstance(msg, VehicleState)
                if msg.t_s in window:
                    now = clock.mission_time_s()
                    result.delivered += 1
                    result.delays_s.append(now - msg.t_s)
                    last_arrival[0] = now

        async def fly(client: BusClient, sysid: int) -> None:
            period = 1.0 / RATE_HZ
            next_s = clock.mission_time_s() + random.uniform(0.0, period)
            seq = 0
            while not stop.is_set():
                delay = next_s - clock.mission_time_s()
                if delay > 0:
                    await asyncio.sleep(delay)
                now = clock.mission_time_s()
                if now > next_s + period:  # a real 10 Hz loop skips ticks it missed
                    missed = int((now - next_s) / period)
                    next_s += missed * period
                    if now in window:
                        result.skipped_ticks += missed
                seq += 1
                t_s = clock.mission_time_s()
                a = t_s / 15.0
                msg = VehicleState(sysid=sysid, name=f"uav{sysid}", seq=seq, t_s=t_s,
                                   x_m=300.0 * math.cos(a), y_m=300.0 * math.sin(a), h_m=100.0,
                                   vx_m_s=-20.0 * math.sin(a), vy_m_s=20.0 * math.cos(a),
                                   psi_rad=a % 6.283, phase_rad=a % 6.283, range_m=300.0,
                                   lifecycle="offboard", fresh=True)
                ok = await client.publish_state(msg)
                if t_s in window:
                    if ok:
                        result.published += 1
                        result.published_by[sysid] += 1
                    else:
                        result.publish_failures += 1
                next_s += period

        consumers = [asyncio.create_task(consume(c, ib))
                     for c, ib in zip(clients[:subs], inboxes, strict=True)]
        flyers = [asyncio.create_task(fly(c, i + 1)) for i, c in enumerate(clients)]
        await asyncio.sleep(warmup_s)
        assert broker.pid is not None
        cpu0, bcpu0, wall0 = time.process_time(), _cpu_s(broker.pid), time.monotonic()
        window.start_s = clock.mission_time_s()
        window.end_s = window.start_s + seconds
        await asyncio.sleep(seconds)
        cpu1, bcpu1, wall1 = time.process_time(), _cpu_s(broker.pid), time.monotonic()
        stop.set()
        await asyncio.gather(*flyers)
        # Let the window's deliveries arrive: until none came for 1 s (a backlog drains),
        # at most DRAIN_MAX_S.
        while (clock.mission_time_s() - max(last_arrival[0], window.end_s) < 1.0
               and clock.mission_time_s() - window.end_s < DRAIN_MAX_S):
            await asyncio.sleep(0.2)
        result.drain_s = max(0.0, last_arrival[0] - window.end_s)
        # CPU per message handled: window and drain (a backlog is handled after the window),
        # less the idle second that ends the drain; publishes and deliveries both count.
        result.cpu_per_msg_s = (time.process_time() - cpu0) / max(
            1, result.delivered + result.published)
        result.proc_cpu = (cpu1 - cpu0) / (wall1 - wall0)
        result.broker_cpu = (bcpu1 - bcpu0) / (wall1 - wall0)
        result.drops = sum(ib.dropped_total for ib in inboxes)
        for c in clients:
            await c.close()
        await asyncio.gather(*consumers)
    finally:
        for c in clients:
            await c.close()
        broker.stop()
    return result


def _mosquitto_version() -> str:
    exe = find_executable("mosquitto")
    if exe is None:
        return "mosquitto (missing)"
    out = subprocess.run([str(exe), "-h"], check=False, capture_output=True, text=True)
    first = (out.stdout or out.stderr).splitlines()
    return first[0] if first else "mosquitto"


def _runs(text: str) -> list[tuple[int, int | None]]:
    """``5,50,50x1``: fleet sizes, ``NxS`` = N publishing with only S of them subscribed."""
    out: list[tuple[int, int | None]] = []
    for item in text.split(","):
        n, _, subs = item.partition("x")
        out.append((int(n), int(subs) if subs else None))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="5,10,20,30,50,50x1",
                    help="fleet sizes (the first is the baseline); NxS: only S subscribed")
    ap.add_argument("--seconds", type=float, default=20.0, help="measured window (wall s)")
    ap.add_argument("--warmup", type=float, default=3.0)
    ap.add_argument("--protocols", default="5,3.1.1", help="MQTT versions to run (5, 3.1.1)")
    args = ap.parse_args()
    runs = _runs(args.sizes)
    protocols = [cast(Literal["5", "3.1.1"], p) for p in args.protocols.split(",")]
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, {_mosquitto_version()}, load average {load}")
    print(f"State at {RATE_HZ:g} Hz per vehicle, QoS 0; subscribers take every state; one "
          f"process for all clients; {args.seconds:g} s window after {args.warmup:g} s "
          "warm-up; delay = publish -> accepted by the receiver's Inbox; fresh = delay <= 2 s")
    print("(MQTT v5 subscriptions use no local; v3.1.1 clients drop their own echoes)")
    print(f"{'MQTT':>5} {'vehicles':>8} {'subs':>4} {'pub/s':>7} {'expected/s':>10} "
          f"{'delivered/s':>11} {'fresh':>6} {'p50 ms':>8} {'p99 ms':>8} {'drain s':>7} "
          f"{'skipped':>7} {'proc CPU':>8} {'us/msg':>6} {'broker CPU':>10}")
    with tempfile.TemporaryDirectory(prefix="bench-bus-") as tmp:
        for protocol in protocols:
            for k, (n, subs) in enumerate(runs):
                r = asyncio.run(run_fleet(n, args.seconds, args.warmup, Path(tmp), protocol,
                                          subs))
                _row(k == 0 and len(runs) > 1, r)
    return ExitCode.OK


def _row(baseline: bool, r: Result) -> None:
    # a state of vehicle i reaches every subscriber but itself
    expected = sum(count * (r.subscribers - (1 if sysid <= r.subscribers else 0))
                   for sysid, count in r.published_by.items())
    d = np.asarray(r.delays_s)
    fresh = float(np.count_nonzero(d <= 2.0)) / expected if expected else math.nan
    p50, p99 = ((float(np.percentile(d, 50)) * 1e3, float(np.percentile(d, 99)) * 1e3)
                if d.size else (math.nan, math.nan))
    us_per = 1e6 * r.cpu_per_msg_s
    tag = "  (baseline)" if baseline else ""
    print(f"{r.protocol:>5} {r.n:>8} {r.subscribers:>4} {r.published / r.seconds:>7.1f} "
          f"{expected / r.seconds:>10.1f} {r.delivered / r.seconds:>11.1f} {fresh:>6.3f} "
          f"{p50:>8.2f} {p99:>8.2f} {r.drain_s:>7.2f} {r.skipped_ticks:>7d} "
          f"{100 * r.proc_cpu:>7.1f}% {us_per:>6.0f} {100 * r.broker_cpu:>9.1f}%{tag}",
          flush=True)
    if r.publish_failures or r.drops:
        print(f"         ({r.publish_failures} publishes failed, {r.drops} Inbox drops)")


if __name__ == "__main__":
    sys.exit(main())
