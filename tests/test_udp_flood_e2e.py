"""A fleet flies against stubs while a flooder sends decodable MAVLink from many ports to the
companion's udpin ports: other systems, the vehicles' own sysid from another component, the
vehicles' own identity claiming another mode (a spoof), unsigned RADIO_STATUS. The
autopilots keep getting setpoints and stay in OFFBOARD; no flood socket receives anything.
"""

from __future__ import annotations

import asyncio
import json
import socket
from pathlib import Path
from typing import Any

import pytest

from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.enums import MavAutopilot, MavModeFlag
from companion.mavlink.px4_modes import Px4AutoSubMode, Px4MainMode, pack_custom_mode
from sim.fleet.run import FleetRun
from sim.fleet.runs import fleet_with_companion, read_jsonl, read_ticks
from tests.scenarios import paper_mapping

pytestmark = pytest.mark.process

FLOOD_SOCKETS = 12
FLOOD_FROM_S = 15.0
FLOOD_UNTIL_S = 70.0
FLOOD_PERIOD_S = 1.0
"""A burst from every flood socket each mission second (the run, in lockstep, held for it)."""
DURATION_S = 80.0


def _flood_frames(sysid: int) -> list[bytes]:
    loiter = pack_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
    base = int(MavModeFlag.CUSTOM_MODE_ENABLED | MavModeFlag.SAFETY_ARMED)
    frames = []
    for src_sys, src_comp in ((sysid + 40, 1), (sysid, 154), (sysid, 1)):
        codec = MavlinkCodec(src_sys, src_comp)
        frames.append(codec.pack(codec.encoder.heartbeat_encode(
            1, MavAutopilot.PX4, base, loiter, 4)))  # "in LOITER": a takeover if believed
        frames.append(codec.pack(codec.encoder.global_position_int_encode(
            1000, 473000000, 85000000, 600_000, 100_000, 1500, 0, 0, 9000)))
    radio = MavlinkCodec(51, 68)
    frames.append(radio.pack(radio.encoder.radio_status_encode(200, 190, 100, 90, 80, 0, 0)))
    return frames


def test_a_flood_from_many_ports_and_sysids_never_gets_a_setpoint(tmp_path: Path) -> None:
    mapping = paper_mapping()
    mapping["vehicles"] = mapping["vehicles"][:2]
    socks: list[socket.socket] = []

    async def flood(run: FleetRun) -> None:
        targets = [(("127.0.0.1", p.api_remote), _flood_frames(p.sysid)) for p in run.plans]
        for _ in range(FLOOD_SOCKETS):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            socks.append(s)
        t_s = FLOOD_FROM_S
        while t_s < FLOOD_UNTIL_S:
            await run.at_mission_s(t_s)
            for s in socks:
                for addr, frames in targets:
                    for frame in frames:
                        s.sendto(frame, addr)
            t_s += FLOOD_PERIOD_S

    try:
        run = asyncio.run(fleet_with_companion(mapping, tmp_path, lockstep=True, time_scale=10.0,
                                               duration_s=DURATION_S, during=flood))
        received = []
        for s in socks:
            n = 0
            while True:
                try:
                    s.recv(4096)
                except BlockingIOError:
                    break
                n += 1
            received.append(n)
    finally:
        for s in socks:
            s.close()
    assert received == [0] * FLOOD_SOCKETS, "flood sockets were answered"
    ticks = read_ticks(tmp_path / "companion" / "ticks.jsonl")
    events: list[dict[str, Any]] = read_jsonl(tmp_path / "companion" / "events.jsonl")
    assert not [e for e in events if "takeover" in e["event"]], "the spoofed mode was believed"
    for p in run.plans:
        mine = [r for r in ticks if r["vehicle"] == p.vehicle]
        flooded = [r for r in mine if FLOOD_FROM_S <= r["t_s"] <= FLOOD_UNTIL_S]
        assert flooded and all(r["setpoint"] is not None for r in flooded), p.vehicle
        assert all(r["lifecycle"] == "offboard" for r in flooded), {
            r["lifecycle"] for r in flooded}
        summary = json.loads((p.log_dir / "summary.json").read_text())
        modes = [(t["t_s"], t["to_mode"]) for t in summary["mode_transitions"]]
        assert not summary["offboard_loss_events"], summary["offboard_loss_events"]
        entered = [t for t, m in modes if m == "OFFBOARD"]
        assert entered and entered[0] < FLOOD_FROM_S, modes
        # in OFFBOARD from before the flood until the end-of-mission hold
        assert [m for t, m in modes if t > entered[0]] in ([], ["LOITER"]), modes
        summaries = [e for e in events if e["event"] == "link summary"
                     and e["vehicle"] == p.vehicle]
        assert summaries and summaries[0]["peer_repins"] == 0, summaries
        assert summaries[0]["foreign_frames"] > 0 and summaries[0]["peer_contended"] > 0
