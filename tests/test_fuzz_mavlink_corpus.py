"""The regression corpus of the MAVLink input-path fuzzer (tests/test_fuzz_mavlink.py): each kept
datagram through the harness, and the corpus once over a real UDP socket."""

from __future__ import annotations

import asyncio
import random
import socket
from pathlib import Path

import pytest

from companion.config.companion import CompanionConfig
from companion.fleet.service import FleetService
from sim.fleet.ports import free_udp_port
from tests.helpers.fuzz import corpus_files
from tests.helpers.fuzz_mavlink import ORIGIN, TICK_EVERY, MavCase, MavGenerator
from tests.helpers.fuzz_mavlink_harness import MavHarness

# -- the regression corpus ---------------------------------------------------------------------

CORPUS = corpus_files("mavlink")


@pytest.mark.parametrize("path", CORPUS, ids=[p.stem for p in CORPUS])
async def test_mavlink_corpus(path: Path, tmp_path: Path) -> None:
    """Each kept datagram, to every vehicle of both fleets, then ticks: no invariant broken."""
    data = path.read_bytes()
    harness = MavHarness(tmp_path)
    for _ in range(2):
        for v in range(harness.vehicles):
            for _ in range(TICK_EVERY):
                harness.feed(MavCase(data, v, 0, False))
        harness.build()
    harness.close()
    await asyncio.sleep(0)


async def test_corpus_over_real_udp() -> None:
    """The corpus once over a real socket into a session opened as the service opens it: every
    datagram is received and counted, no handler fails, and the session still answers."""
    cfg = CompanionConfig.model_validate({
        "origin": ORIGIN, "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]},
        "vehicles": [{"name": "uav1", "link": f"udpin://127.0.0.1:{free_udp_port()}",
                      "sysid": 1}]})
    service = FleetService(cfg, dry_run=True, log_dir=None, source="fuzz")
    session = service.sessions[0]
    await session.open()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setblocking(False)
        datagrams = [p.read_bytes() for p in CORPUS] + [generate_one(k) for k in range(200)]
        for data in datagrams:
            sock.sendto(data, ("127.0.0.1", session.config.link_url.port))
        assert session.link is not None
        stats = session.link.stats
        for _ in range(200):
            if stats.datagrams_in >= len(datagrams):
                break
            await asyncio.sleep(0.01)
        assert stats.datagrams_in == len(datagrams), stats
        assert stats.handler_errors == 0 and stats.messages_in > 0, stats
        assert session.telemetry.heartbeat_arrival_s is not None
        service._tick(1.0)
    finally:
        sock.close()
        await session.close()


def generate_one(k: int) -> bytes:
    """Datagram ``k`` of a seeded generator run (for the real-socket test)."""
    return MavGenerator(vehicles=1)(random.Random(k)).datagram
