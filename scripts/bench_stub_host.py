"""CPU of a multi-vehicle stub host (``sim stub --count N``) per vehicle.

Starts a host of each N (default 50 and 200) with its API links sending to this process,
which asks every vehicle for the companion's telemetry rates (``telemetry_hz``, the
SET_MESSAGE_INTERVALs a companion sends at connect: as the host's ``--rate`` overrides, or sent
by this listener with ``--rates request``; ``--rates default``: the stub's, PX4's ONBOARD
table) and counts the datagrams and MAVLink frames that come back without decoding them.
After a warm-up it reads the host's CPU time (/proc/PID/stat) over ``--seconds`` of wall
time and prints CPU / wall / N against the target of 0.25 % of a core per vehicle.

    python scripts/bench_stub_host.py [--counts 50 200] [--seconds 20] [--shared-link]
                                      [--profile OUT.prof]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import cast

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from companion.config.companion import RatesConfig  # noqa: E402
from companion.mavlink.dialect import mavlink2  # noqa: E402
from sim.fleet.ports import free_port_bases  # noqa: E402

TARGET_PCT = 0.25
"""Per vehicle, % of one core."""
WARMUP_S = 4.0


def companion_rates() -> dict[int, float]:
    """msg id -> Hz the companion requests (its default ``telemetry_hz``)."""
    rates = RatesConfig().telemetry_hz
    return {int(getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")): float(hz)
            for name, hz in rates.items()}


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Counter(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.datagrams = 0
        self.frames = 0
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        self.datagrams += 1
        i = 0
        while i + 2 <= len(data):  # MAVLink 2 frames: 12 + payload (+ 13 when signed)
            if data[i] != 0xFD:
                break
            self.frames += 1
            i += 12 + data[i + 1] + (13 if i + 2 < len(data) and data[i + 2] & 1 else 0)


async def bench(n: int, seconds: float, shared: bool, mode: str,
                profile: Path | None, coalesce: bool) -> dict[str, float]:
    loop = asyncio.get_running_loop()
    sockets = 1 if shared else n
    base = free_port_bases(sockets, bases=1)[0]
    counters = []
    for i in range(sockets):
        counter = Counter()
        await loop.create_datagram_endpoint(lambda c=counter: c,  # type: ignore[misc]
                                            local_addr=("127.0.0.1", base + i))
        counters.append(counter)
    argv = [sys.executable]
    if profile is not None:
        argv += ["-m", "cProfile", "-o", str(profile.with_suffix(f".{n}.prof"))]
    argv += ["-m", "sim.stub", "--count", str(n), "--no-gcs", "--api-bind", "127.0.0.1:0",
             "--api-remote", f"127.0.0.1:{base}"]
    if shared:
        argv.append("--shared-link")
    if coalesce:
        argv.append("--coalesce")
    if mode == "flags":
        for msg_id, hz in companion_rates().items():
            argv += ["--rate", f"{msg_id}={hz:g}"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        ready = []
        while True:
            line = await loop.run_in_executor(None, proc.stdout.readline)
            if not line:
                raise RuntimeError("the host ended before HOST READY")
            if line.startswith("HOST READY"):
                break
            if line.startswith("READY"):
                ready.append((int(line.split()[1]), int(line.split()[2].removeprefix("api="))))
        if mode == "request":
            enc = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            for i, (sysid, port) in enumerate(ready):
                counter = counters[0 if shared else i]
                assert counter.transport is not None
                for msg_id, hz in companion_rates().items():
                    interval = -1.0 if hz <= 0 else 1e6 / hz
                    msg = enc.command_long_encode(sysid, 1, 511, 0, float(msg_id), interval,
                                                  0, 0, 0, 0, 0)
                    counter.transport.sendto(msg.pack(enc), ("127.0.0.1", port))
                await asyncio.sleep(0.01)  # a shared socket's buffer holds a burst, not all
        await asyncio.sleep(WARMUP_S)
        c0, w0 = cpu_s(proc.pid), time.monotonic()
        d0, f0 = sum(c.datagrams for c in counters), sum(c.frames for c in counters)
        await asyncio.sleep(seconds)
        c1, w1 = cpu_s(proc.pid), time.monotonic()
        d1, f1 = sum(c.datagrams for c in counters), sum(c.frames for c in counters)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        for c in counters:
            if c.transport is not None:
                c.transport.close()
    wall = w1 - w0
    return {"n": n, "cpu_pct_per_vehicle": 100.0 * (c1 - c0) / wall / n,
            "cpu_pct": 100.0 * (c1 - c0) / wall,
            "datagrams_per_s_per_vehicle": (d1 - d0) / wall / n,
            "msgs_per_s_per_vehicle": (f1 - f0) / wall / n}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", type=int, nargs="+", default=[50, 200])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--shared-link", action="store_true")
    ap.add_argument("--coalesce", action="store_true",
                    help="the host packs each pass's frames per link into one datagram")
    ap.add_argument("--rates", choices=("flags", "request", "default"), default="flags",
                    help="flags: the companion's rates as the host's --rate overrides (what "
                         "its SET_MESSAGE_INTERVALs leave on the wire); request: this listener "
                         "sends them (unchecked: a saturated host may miss some); default: the "
                         "stub's own (PX4 ONBOARD)")
    ap.add_argument("--profile", type=Path, default=None, metavar="OUT.prof",
                    help="run the host under cProfile (OUT.<N>.prof; slower)")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores; target <= {TARGET_PCT} % of a core per vehicle; "
          f"{'shared link' if args.shared_link else 'a port pair per vehicle'}, "
          f"{'coalesced datagrams, ' if args.coalesce else ''}"
          f"rates: {args.rates}")
    worst = 0.0
    for n in args.counts:
        r = asyncio.run(bench(n, args.seconds, args.shared_link, args.rates,
                              args.profile, args.coalesce))
        worst = max(worst, r["cpu_pct_per_vehicle"])
        print(f"N={n:4d}: {r['cpu_pct']:6.1f} % of a core, {r['cpu_pct_per_vehicle']:.3f} % "
              f"per vehicle; per vehicle {r['msgs_per_s_per_vehicle']:.1f} messages/s in "
              f"{r['datagrams_per_s_per_vehicle']:.1f} datagrams/s "
              f"({'ok' if r['cpu_pct_per_vehicle'] <= TARGET_PCT else 'over'})", flush=True)
    return 0 if worst <= TARGET_PCT else 1


if __name__ == "__main__":
    sys.exit(main())
