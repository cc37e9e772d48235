"""The link impairment proxy (sim/impair/proxy.py) over real loopback UDP sockets.

Timing assertions use medians and tens of milliseconds at time scale 1: this 2-core VM stalls
processes for 30-190 ms now and then, which moves maxima, not medians.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import os
import signal
import socket
import statistics
import struct
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import cast

import pytest

from sim.impair.proxy import Impairment, ImpairmentProxy, parse_hostport, parse_outage
from tests.helpers.mav_client import MavClient
from tests.helpers.processes import ChildProcess, python_module
from tests.helpers.stub import StubFactory

LOOP = "127.0.0.1"
STAMP = struct.Struct("!Id")  # seq, monotonic send time


class Sink(asyncio.DatagramProtocol):
    """Receives datagrams: (payload, monotonic arrival, sender)."""

    def __init__(self) -> None:
        self.got: list[tuple[bytes, float, tuple[str, int]]] = []
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        self.got.append((data, time.monotonic(), (str(addr[0]), int(cast(int, addr[1])))))

    @property
    def port(self) -> int:
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])

    def seqs(self) -> list[int]:
        return [STAMP.unpack(d[: STAMP.size])[0] for d, _, _ in self.got]

    def latencies_s(self) -> list[float]:
        return [t - STAMP.unpack(d[: STAMP.size])[1] for d, t, _ in self.got]


async def open_sink() -> Sink:
    loop = asyncio.get_running_loop()
    _, proto = await loop.create_datagram_endpoint(Sink, local_addr=(LOOP, 0))
    return proto


@pytest.fixture
async def sink() -> AsyncIterator[Sink]:
    s = await open_sink()
    yield s
    assert s.transport is not None
    s.transport.close()


@pytest.fixture
async def vehicle() -> AsyncIterator[Sink]:
    """The 'stub' end: sends to the proxy's listen port, receives the up direction."""
    s = await open_sink()
    yield s
    assert s.transport is not None
    s.transport.close()


async def send_stamped(src: Sink, port: int, n: int, *, every: int = 25,
                       pause_s: float = 0.002, extra: bytes = b"") -> None:
    """``n`` datagrams (seq, monotonic stamp), paced so no socket buffer overflows."""
    assert src.transport is not None
    for i in range(n):
        src.transport.sendto(STAMP.pack(i, time.monotonic()) + extra, (LOOP, port))
        if (i + 1) % every == 0:
            await asyncio.sleep(pause_s)


async def settle(*, sink: Sink, timeout_s: float = 3.0, quiet_s: float = 0.15) -> None:
    """Wait until ``sink`` has received nothing for ``quiet_s`` (or the timeout)."""
    deadline = time.monotonic() + timeout_s
    last = -1
    while time.monotonic() < deadline:
        if len(sink.got) == last:
            return
        last = len(sink.got)
        await asyncio.sleep(quiet_s)


def binomial_ok(k: int, n: int, p: float, sigmas: float = 5.0) -> bool:
    return abs(k - n * p) <= sigmas * math.sqrt(n * p * (1 - p)) + 1


# -- unit-level ----------------------------------------------------------------------------


def test_parsers_and_validation() -> None:
    assert parse_outage("2.5,1") == (2.5, 1.0)
    assert parse_hostport("127.0.0.1:0") == ("127.0.0.1", 0)
    for bad in ("1", "1,2,3", "1,-1"):
        with pytest.raises(ValueError):
            parse_outage(bad)
    with pytest.raises(ValueError):
        parse_hostport("nohost")
    for kwargs in ({"loss": 1.5}, {"delay_s": -1.0}, {"rate_hz": 0.0}, {"burst": 0.5}):
        with pytest.raises(ValueError):
            Impairment(**kwargs)  # type: ignore[arg-type]
    imp = Impairment(outages=((1.0, 2.0),), rate_hz=50.0)
    assert imp.in_outage(1.0) and imp.in_outage(2.99) and not imp.in_outage(3.0)
    assert imp.bucket_size == 5.0


# -- real UDP ------------------------------------------------------------------------------


async def test_pass_through_both_directions(sink: Sink, vehicle: Sink) -> None:
    async with ImpairmentProxy((LOOP, 0), (LOOP, sink.port)) as proxy:
        await send_stamped(vehicle, proxy.listen_port, 100, extra=b"down")
        await settle(sink=sink)
        assert sink.seqs() == list(range(100))
        assert all(d.endswith(b"down") for d, _, _ in sink.got)
        assert {a for _, _, a in sink.got} == {proxy.companion_side_address}
        # the companion answers whoever sent: the proxy's companion side -> back to the stub
        assert sink.transport is not None
        for i in range(20):
            sink.transport.sendto(STAMP.pack(i, time.monotonic()) + b"up",
                                  proxy.companion_side_address)
        await settle(sink=vehicle)
        assert vehicle.seqs() == list(range(20))
        st = proxy.stats()
    assert st["down"]["received"] == st["down"]["forwarded"] == 100
    assert st["up"]["received"] == st["up"]["forwarded"] == 20
    assert all(v == 0 for d in st.values() for k, v in d.items()
               if k not in ("received", "forwarded"))


async def test_loss_is_binomial_and_seeded(sink: Sink, vehicle: Sink) -> None:
    n, p = 2000, 0.3
    runs: list[list[int]] = []
    for _ in range(2):
        sink.got.clear()
        async with ImpairmentProxy((LOOP, 0), (LOOP, sink.port), down=Impairment(loss=p),
                                   seed=42) as proxy:
            await send_stamped(vehicle, proxy.listen_port, n)
            await settle(sink=sink)
            st = proxy.stats()["down"]
        assert st["received"] == n
        assert st["lost"] + st["forwarded"] == n
        assert len(sink.got) == st["forwarded"]
        assert binomial_ok(st["lost"], n, p), st
        runs.append(sink.seqs())
    assert runs[0] == runs[1]  # same seed, same datagrams -> the same ones lost


async def test_delay_and_uniform_jitter(sink: Sink, vehicle: Sink) -> None:
    imp = Impairment(delay_s=0.040, jitter_s=0.020)  # uniform on [20, 60] ms
    async with ImpairmentProxy((LOOP, 0), (LOOP, sink.port), down=imp, seed=1) as proxy:
        await send_stamped(vehicle, proxy.listen_port, 80, every=2, pause_s=0.01)
        await settle(sink=sink)
    lat = sorted(sink.latencies_s())
    assert len(lat) == 80
    q1, med, q3 = statistics.quantiles(lat, n=4)
    assert 0.034 <= med <= 0.055, lat
    assert 0.010 <= q3 - q1 <= 0.035, (q1, q3)  # uniform +-20 ms: IQR 20 ms
    assert statistics.quantiles(lat, n=10)[0] >= 0.018  # nothing much under delay - jitter


async def test_no_jitter_delay_is_tight(sink: Sink, vehicle: Sink) -> None:
    async with ImpairmentProxy((LOOP, 0), (LOOP, sink.port),
                               down=Impairment(delay_s=0.030)) as proxy:
        await send_stamped(vehicle, proxy.listen_port, 40, every=2, pause_s=0.01)
        await settle(sink=sink)
    lat = sink.latencies_s()
    assert 0.029 <= statistics.median(lat) <= 0.040
    assert sink.seqs() == list(range(40))  # fixed delay keeps the order


async def test_time_scale_shrinks_wall_delay(sink: Sink, vehicle: Sink) -> None:
    # 0.4 mission s at time scale 10 = 40 ms wall
    async with ImpairmentProxy((LOOP, 0), (LOOP, sink.port), time_scale=10.0,
                               down=Impairment(delay_s=0.4)) as proxy:
        await send_stamped(vehicle, proxy.listen_port, 40, every=2, pause_s=0.01)
        await settle(sink=sink)
    med = statistics.median(sink.latencies_s())
    assert 0.038 <= med <= 0.055, med


async def test_duplication_counts(sink: Sink, vehicle: Sink) -> None:
    n, p = 1000, 0.2
    async with ImpairmentProxy((LOOP, 0), (LOOP, sink.port), down=Impairment(duplicate=p),
                               seed=3) as proxy:
        await send_stamped(vehicle, proxy.listen_port, n)
        await settle(sink=sink)
        st = proxy.stats()["down"]
    assert binomial_ok(st["duplicated"], n, p), st
    assert st["forwarded"] == n + st["duplicated"] == len(sink.got)
    seqs = sink.seqs()
    assert sorted(set(seqs)) == list(range(n))
    assert sum(1 for a, b in itertools.pairwise(seqs) if a == b) == st["duplicated"]


async def test_reordering_counts(sink: Sink, vehicle: Sink) -> None:
    n, p = 1000, 0.2
    async with ImpairmentProxy((LOOP, 0), (LOOP, sink.port), down=Impairment(reorder=p),
                               seed=4) as proxy:
        await send_stamped(vehicle, proxy.listen_port, n)
        await settle(sink=sink, quiet_s=0.6)  # a last held datagram waits 0.5 s
        st = proxy.stats()["down"]
    seqs = sink.seqs()
    assert sorted(seqs) == list(range(n))  # nothing lost, nothing doubled
    swaps = sum(1 for a, b in itertools.pairwise(seqs) if a > b)
    assert swaps == st["reordered"] > 0
    # one held at a time: a datagram drawn while another is held goes straight out
    assert st["reordered"] <= n * p + 5 * math.sqrt(n * p * (1 - p))
    assert st["reordered"] >= 0.5 * n * p


async def test_outage_window(sink: Sink, vehicle: Sink) -> None:
    # mission time 0 = now; outage over [0.5, 1.1) mission s, datagrams every 10 ms to 1.5 s
    epoch = time.time()
    t0 = time.monotonic()
    async with ImpairmentProxy((LOOP, 0), (LOOP, sink.port), epoch_utc=epoch,
                               down=Impairment(outages=((0.5, 0.6),))) as proxy:
        sent: list[float] = []
        assert vehicle.transport is not None
        while (t := time.monotonic() - t0) < 1.5:
            vehicle.transport.sendto(STAMP.pack(len(sent), time.monotonic()),
                                     (LOOP, proxy.listen_port))
            sent.append(t)
            await asyncio.sleep(0.01)
        await settle(sink=sink)
        st = proxy.stats()["down"]
    got = set(sink.seqs())
    inside = [i for i, t in enumerate(sent) if 0.5 <= t <= 0.85]
    outside = [i for i, t in enumerate(sent) if t < 0.25 or t >= 1.1]
    assert inside and outside
    assert not got & set(inside)
    assert set(outside) <= got
    assert st["outage_dropped"] == len(sent) - len(got) > 0


async def test_rate_limit_caps_throughput(sink: Sink, vehicle: Sink) -> None:
    rate = 50.0  # per mission s = per wall s at time scale 1; bucket 5
    async with ImpairmentProxy((LOOP, 0), (LOOP, sink.port),
                               down=Impairment(rate_hz=rate)) as proxy:
        t0 = time.monotonic()
        await send_stamped(vehicle, proxy.listen_port, 400, every=2, pause_s=0.005)
        elapsed = time.monotonic() - t0
        await settle(sink=sink)
        st = proxy.stats()["down"]
    assert st["forwarded"] == len(sink.got)
    assert st["forwarded"] + st["rate_dropped"] == 400
    assert st["forwarded"] <= rate * elapsed + 5 + 1
    assert st["forwarded"] >= 0.7 * rate * elapsed  # a cap, not a blackout


async def test_directions_are_independent(sink: Sink, vehicle: Sink) -> None:
    async with ImpairmentProxy((LOOP, 0), (LOOP, sink.port), up=Impairment(loss=1.0)) as proxy:
        await send_stamped(vehicle, proxy.listen_port, 10)
        await settle(sink=sink)
        assert sink.transport is not None
        for i in range(10):
            sink.transport.sendto(STAMP.pack(i, 0.0), proxy.companion_side_address)
        await asyncio.sleep(0.1)
        st = proxy.stats()
    assert len(sink.got) == 10 and not vehicle.got
    assert st["up"]["lost"] == 10 and st["down"]["lost"] == 0


# -- command line --------------------------------------------------------------------------


@pytest.mark.process
async def test_cli_ready_forwards_and_writes_stats_on_sigterm(
        sink: Sink, vehicle: Sink, tmp_path: Path) -> None:
    stats = tmp_path / "impair.json"
    child = ChildProcess(python_module(
        "sim.cli", "impair", "--listen", f"{LOOP}:0", "--forward", f"{LOOP}:{sink.port}",
        "--up-loss", "1", "--seed", "7", "--stats", str(stats)))
    try:
        line = await asyncio.to_thread(child.wait_for_line, "READY impair", 15.0)
        fields = dict(kv.split("=", 1) for kv in line.split()[2:])
        assert fields["seed"] == "7"
        _, port = parse_hostport(fields["listen"])
        await send_stamped(vehicle, port, 30)
        await settle(sink=sink)
        assert sink.seqs() == list(range(30))
        assert sink.transport is not None
        sink.transport.sendto(b"reply", parse_hostport(fields["bind"]))
        await asyncio.sleep(0.1)
        os.kill(child.pid, signal.SIGTERM)
        rc = await asyncio.to_thread(child.proc.wait, 10.0)
    finally:
        child.stop()
    assert rc == 0, child.stderr_text
    data = json.loads(stats.read_text())
    assert data["down"]["forwarded"] == 30 and data["up"]["lost"] == 1
    assert data["seed"] == 7
    assert any(line.startswith("DONE ") for line in child.lines)
    assert not vehicle.got


@pytest.mark.process
def test_cli_bad_arguments_exit_2(tmp_path: Path) -> None:
    child = ChildProcess(python_module("sim.cli", "impair", "--listen", f"{LOOP}:0",
                                       "--forward", f"{LOOP}:9", "--burst", "0.5"))
    try:
        rc = child.proc.wait(15.0)
    finally:
        child.stop()
    assert rc == 2 and "burst" in child.stderr_text


@pytest.mark.process
def test_cli_port_in_use_exit_2() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOP, 0))
        port = s.getsockname()[1]
        child = ChildProcess(python_module("sim.cli", "impair", "--listen", f"{LOOP}:{port}",
                                           "--forward", f"{LOOP}:9"))
        try:
            rc = child.proc.wait(15.0)
        finally:
            child.stop()
    assert rc == 2 and "cannot bind" in child.stderr_text


# -- a real stub through the proxy ---------------------------------------------------------


@pytest.mark.process
async def test_stub_heartbeats_survive_30_percent_loss(
        stub_factory: StubFactory) -> None:
    client = await MavClient.open()
    try:
        async with ImpairmentProxy((LOOP, 0), (LOOP, client.port),
                                   down=Impairment(loss=0.3), up=Impairment(loss=0.3),
                                   seed=11) as proxy:
            await asyncio.to_thread(stub_factory, api_remote_port=proxy.listen_port)
            await client.wait_until(lambda: len(client.arrivals["HEARTBEAT"]) >= 3,
                                    timeout_s=12.0)
            client.heartbeat()  # answered via the proxy's companion side
            await asyncio.sleep(0.2)
            st = proxy.stats()
    finally:
        client.close()
    assert st["down"]["lost"] > 0 and st["down"]["forwarded"] > 0
    assert st["up"]["received"] >= 1
    assert client.link is not None
    assert client.link.stats.rejects.total() == 0  # bytes arrive unchanged
