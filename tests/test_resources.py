"""Bounded resources (issue 7): every queue or table that input can grow stays bounded under a
real flood, with its drop counter counting; the JSONL logs and tlogs rotate by size (no record
lost or split, file count bounded, sets read back in order); the ``logging:`` config.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import random
import socket
import time
import tracemalloc
from pathlib import Path
from typing import Any

import pytest

from companion.analysis.companion_log import trajectory_from_ticks
from companion.bus.inbox import MAX_SOURCES, Inbox
from companion.bus.neighbours import Neighbours
from companion.bus.topics import Topics
from companion.config import ConfigError, validate
from companion.config.companion import CompanionConfig, LoggingConfig
from companion.config.geo import GeoOrigin
from companion.logs import (
    DEFAULT_FILES_KEPT,
    DEFAULT_MAX_FILE_BYTES,
    JsonlLog,
    Rotation,
    jsonl_lines,
    rotated_path,
    rotated_set,
)
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.enums import MavCmd, MavResult
from companion.mavlink.stream import StreamParser
from companion.mavlink.tlog import TlogWriter, read_tlog, read_tlog_set
from companion.mavlink.udp import Address, UdpLink
from companion.vehicle.commands import MAX_QUEUED_ACKS, CommandClient
from sim.net import LOOPBACK

COMPANION = (1, 191)


def _record(i: int) -> dict[str, Any]:
    return {"t_s": i * 0.05, "seq": i, "vehicle": f"uav{i % 3 + 1}", "pad": "x" * (i % 40)}


# -- JSONL rotation ----------------------------------------------------------------------------

def test_jsonl_rotation_keeps_every_record_in_order_in_valid_files(tmp_path: Path) -> None:
    path = tmp_path / "ticks.jsonl"
    rotations: list[dict[str, Any]] = []
    log = JsonlLog(path, rotation=Rotation(max_bytes=2000, files=1000),
                   on_rotate=rotations.append)
    for i in range(3000):
        log.write(_record(i))
    log.close()
    files = rotated_set(path)
    assert len(files) == log.rotations + 1 == len(rotations) + 1 > 50
    seqs: list[int] = []
    for part in files:
        assert part.stat().st_size <= 2000
        lines = part.read_text(encoding="utf-8").splitlines()
        seqs += [json.loads(line)["seq"] for line in lines]  # every line parses: no split
    assert seqs == list(range(3000))
    assert [json.loads(line)["seq"] for line in jsonl_lines(path)] == seqs
    assert rotations[0] == {"log": "ticks.jsonl", "bytes": rotations[0]["bytes"],
                            "rotations": 1, "deleted": []}
    assert log.bytes_written == sum(p.stat().st_size for p in files)


def test_jsonl_rotation_bounds_the_file_count_and_keeps_the_newest(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    log = JsonlLog(path, rotation=Rotation(max_bytes=1500, files=3))
    for i in range(5000):
        log.write(_record(i))
    log.close()
    files = rotated_set(path)
    assert [p.name for p in files] == ["events.2.jsonl", "events.1.jsonl", "events.jsonl"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in files)
    assert sum(p.stat().st_size for p in files) <= 3 * 1500
    seqs = [json.loads(line)["seq"] for line in jsonl_lines(path)]
    assert seqs == list(range(seqs[0], 5000))  # the newest, contiguous, in order
    assert log.files_deleted == log.rotations - 2 > 0


def test_a_record_larger_than_the_bound_gets_a_file_of_its_own(tmp_path: Path) -> None:
    path = tmp_path / "x.jsonl"
    log = JsonlLog(path, rotation=Rotation(max_bytes=100, files=10))
    log.write({"a": 1})
    log.write({"big": "y" * 500})
    log.write({"a": 2})
    log.close()
    contents = [p.read_text(encoding="utf-8") for p in rotated_set(path)]
    assert [len(c.splitlines()) for c in contents] == [1, 1, 1]
    assert json.loads(contents[1])["big"] == "y" * 500


def test_reopening_appends_and_rotates_the_existing_set(tmp_path: Path) -> None:
    path = tmp_path / "ticks.jsonl"
    rot = Rotation(max_bytes=1000, files=100)
    for start in (0, 500):
        log = JsonlLog(path, rotation=rot)
        for i in range(start, start + 500):
            log.write(_record(i))
        log.close()
    assert [json.loads(line)["seq"] for line in jsonl_lines(path)] == list(range(1000))
    assert all(p.stat().st_size <= 1000 for p in rotated_set(path))


def test_the_service_and_companion_plot_read_a_rotated_ticks_set(tmp_path: Path) -> None:
    """trajectory_from_ticks over a rotated set equals the same records unrotated."""
    def ticks(i: int) -> dict[str, Any]:
        return {"t_s": i * 0.05, "vehicle": f"uav{i % 3 + 1}",
                "state": {"x_m": float(i), "y_m": -float(i), "h_m": 100.0, "psi_rad": 0.1},
                "airspeed_m_s": 20.0, "turn_rate_rad_s": 0.0, "target": {"x_m": 0, "y_m": 0}}
    for name, rot in (("plain", None), ("rotated", Rotation(max_bytes=3000, files=1000))):
        log = JsonlLog(tmp_path / name / "ticks.jsonl", rotation=rot)
        for i in range(900):
            log.write(ticks(i))
        log.close()
    plain = trajectory_from_ticks(tmp_path / "plain" / "ticks.jsonl")
    rotated = trajectory_from_ticks(tmp_path / "rotated" / "ticks.jsonl")
    assert len(rotated_set(tmp_path / "rotated" / "ticks.jsonl")) > 10
    assert len(plain.t_s) == 900
    for f in dataclasses.fields(plain):
        assert list(getattr(plain, f.name)) == list(getattr(rotated, f.name)), f.name


def test_rotated_names() -> None:
    assert rotated_path(Path("d/ticks.jsonl"), 0) == Path("d/ticks.jsonl")
    assert rotated_path(Path("d/ticks.jsonl"), 3) == Path("d/ticks.3.jsonl")
    assert rotated_path(Path("d/uav1.tlog"), 1) == Path("d/uav1.1.tlog")
    with pytest.raises(ValueError, match="files >= 1"):
        Rotation(max_bytes=10, files=0)


# -- tlog rotation -----------------------------------------------------------------------------

def test_tlog_rotation_every_file_a_valid_tlog_and_the_set_in_order(tmp_path: Path) -> None:
    codec = MavlinkCodec(1, 1)
    path = tmp_path / "uav1.tlog"
    with TlogWriter(path) as earlier:  # an earlier run's tlog: kept, the oldest of the set
        for i in range(-5, 0):
            earlier.write(codec.pack(codec.encoder.named_value_int_encode(0, b"seq", i)),
                          unix_s=1.8e9 + i)
    earlier_bytes = path.read_bytes()
    rotations: list[dict[str, Any]] = []
    writer = TlogWriter(path, rotation=Rotation(max_bytes=4000, files=1000),
                        on_rotate=rotations.append)
    for i in range(2000):
        msg = codec.encoder.named_value_int_encode(i, b"seq", i)
        writer.write(codec.pack(msg), unix_s=1.8e9 + i * 0.01)
    writer.close()
    files = rotated_set(path)
    assert len(files) == writer.rotations + 2 == len(rotations) + 2 > 10
    assert files[0].read_bytes() == earlier_bytes
    seqs: list[int] = []
    for part in files:
        assert part.stat().st_size <= 4000
        seqs += [int(m.value) for _, m in read_tlog(part)]  # each file parses on its own
    assert seqs == list(range(-5, 2000))  # the earlier run first, nothing lost
    assert [int(m.value) for _, m in read_tlog_set(path)] == seqs


def test_tlog_rotation_bounds_the_file_count(tmp_path: Path) -> None:
    codec = MavlinkCodec(1, 1)
    path = tmp_path / "uav2.tlog"
    writer = TlogWriter(path, rotation=Rotation(max_bytes=3000, files=2))
    for i in range(3000):
        writer.write(codec.pack(codec.encoder.named_value_int_encode(i, b"seq", i)))
    writer.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["uav2.1.tlog", "uav2.tlog"]
    seqs = [int(m.value) for _, m in read_tlog_set(path)]
    assert seqs == list(range(seqs[0], 3000))
    assert writer.files_deleted == writer.rotations - 1 > 0


# -- config ------------------------------------------------------------------------------------

def test_logging_config_defaults_and_checks() -> None:
    assert LoggingConfig().rotation() == Rotation(DEFAULT_MAX_FILE_BYTES, DEFAULT_FILES_KEPT)
    assert DEFAULT_MAX_FILE_BYTES == 100_000_000 and DEFAULT_FILES_KEPT == 5
    assert LoggingConfig(max_file_mb=0.5, files_kept=2).rotation() == Rotation(500_000, 2)
    base = {"vehicles": [{"name": "uav1", "link": "udpin://127.0.0.1:14540", "sysid": 1}],
            "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]}}
    for bad in ({"max_file_mb": 0}, {"files_kept": 0}, {"max_files": 3}):
        with pytest.raises(ConfigError):
            validate(CompanionConfig, {**base, "logging": bad}, "test")
    clash = {**base, "vehicles": [
        {"name": "uav", "link": "udpin://127.0.0.1:14540", "sysid": 1},
        {"name": "uav.1", "link": "udpin://127.0.0.1:14541", "sysid": 2}]}
    with pytest.raises(ConfigError, match="rotated"):
        validate(CompanionConfig, clash, "test")
    example = Path(__file__).resolve().parent.parent / "configs" / "companion-example.yaml"
    assert "max_file_mb: 100, files_kept: 5" in example.read_text(encoding="utf-8")


# -- queues and tables under a flood -----------------------------------------------------------

async def test_a_command_ack_flood_over_udp_is_bounded_and_the_final_answer_kept() -> None:
    """An autopilot answers one command with 4000 IN_PROGRESS ACKs (100 per datagram, so they
    pile up faster than the waiting command takes them), then ACCEPTED: the pending command's
    queue never holds more than MAX_QUEUED_ACKS, the excess is counted, the answer arrives."""
    ap_codec = MavlinkCodec(1, 1)
    sent = 0

    def flood(msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        nonlocal sent
        if msg.get_type() != "COMMAND_LONG" or sent:
            return
        for _ in range(40):
            frames = b"".join(ap_codec.pack(ap_codec.encoder.command_ack_encode(
                int(msg.command), MavResult.IN_PROGRESS, 50, 0, *COMPANION))
                for _ in range(100))
            assert link._transport is not None
            link._transport.sendto(frames, addr)  # 100 frames in one datagram
            sent += 100
        link.send_to(ap_codec.encoder.command_ack_encode(
            int(msg.command), MavResult.ACCEPTED, 100, 0, *COMPANION), addr)

    autopilot = await UdpLink.open(ap_codec, (LOOPBACK, 0), flood)
    codec = MavlinkCodec(*COMPANION)
    assert autopilot.local_address is not None
    link = await UdpLink.open(codec, (LOOPBACK, 0), remote=autopilot.local_address)
    client = CommandClient(link.send, codec.encoder, target_system=1, time_scale=1.0,
                           in_progress_timeout_s=10.0)
    depths: list[int] = []

    def on_message(msg: MAVLinkMessage, addr: Address, _link: UdpLink) -> None:
        client.on_message(msg)
        depths.extend(p.acks.qsize() for p in client._pending.values())

    link.on_message = on_message
    try:
        result = await client.command_long(MavCmd.DO_SET_MODE, 1, 4)
        assert result.result == MavResult.ACCEPTED
        assert max(depths) == MAX_QUEUED_ACKS
        assert client.stats.acks_dropped > 0
        assert client.stats.acks_matched == link.stats.messages_in == sent + 1
    finally:
        link.close()
        autopilot.close()


def test_inbox_flood_of_every_sysid_and_junk_topics_stays_bounded() -> None:
    """20 320 messages: states from all 254 sysids and as many junk topics, each new. The
    per-source tables hold at most MAX_SOURCES entries, every drop is counted, memory stays
    flat after the first round (tracemalloc: the inbox keeps nothing per message)."""
    topics = Topics("alpha")
    inbox = Inbox(topics)
    tracemalloc.start()
    peak_after_warmup = 0
    n = 0
    try:
        for rnd in range(4):
            for sysid in range(1, 255):
                for k in range(10):
                    seq = rnd * 10 + k
                    payload = json.dumps({
                        "v": 1, "sysid": sysid, "name": f"uav{sysid}", "seq": seq,
                        "t_s": float(seq), "x_m": 0.0, "y_m": 0.0, "h_m": 100.0,
                        "vx_m_s": 0.0, "vy_m_s": 0.0, "psi_rad": 0.0,
                        "lifecycle": "guiding", "fresh": True}).encode()
                    inbox.accept(topics.state(sysid), payload, time.monotonic(), float(seq))
                    inbox.accept(f"alpha/junk/{n}", b"{}", time.monotonic(), 0.0)
                    n += 2
            if rnd == 0:
                tracemalloc.reset_peak()
            else:
                peak_after_warmup = max(peak_after_warmup, tracemalloc.get_traced_memory()[1])
        current = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert n == 4 * 254 * 10 * 2
    assert len(inbox._last) <= MAX_SOURCES
    assert len(inbox.last_drift_s) <= MAX_SOURCES and len(inbox.drift_warnings) <= MAX_SOURCES
    assert len(inbox.drops) <= 11 * 5
    assert inbox.drops[("unknown", "unknown topic")] == n // 2
    assert inbox.accepted["state"] + inbox.dropped_total == n
    assert current < 2_000_000 and peak_after_warmup < 4_000_000


def test_neighbour_table_is_bounded_against_every_sysid() -> None:
    from companion.bus.messages import VehicleState  # noqa: PLC0415

    nb = Neighbours(GeoOrigin(), frozenset({1}), max_neighbours=16)
    for rnd in range(20):
        for sysid in range(1, 255):
            nb.update(VehicleState(v=1, sysid=sysid, name=f"u{sysid}", seq=rnd, t_s=rnd,
                                   x_m=0, y_m=0, h_m=100, vx_m_s=0, vy_m_s=0, psi_rad=0,
                                   lifecycle="guiding", fresh=True), time.monotonic())
    assert len(nb.slots) == 16 and len(nb.telemetry()) == 16
    assert nb.ignored_full == 20 * (254 - 1 - 16)


def test_stream_parser_buffer_stays_bounded_under_3_mb_of_noise_and_partial_frames() -> None:
    codec = MavlinkCodec(1, 1)
    frame = codec.pack(codec.encoder.heartbeat_encode(2, 12, 0, 0, 4))
    parser = StreamParser()
    rng = random.Random(7)
    most = 0
    good = 0
    for i in range(3000):
        noise = rng.randbytes(1000)
        chunk = noise + (frame if i % 10 == 0 else b"\xfd" + frame[1:5])  # some half frames
        good += len(parser.feed(chunk).messages)
        most = max(most, parser.buffered_bytes)
    assert most <= 280 + 1000  # one MAVLink frame at most, plus the chunk being read
    assert good >= 270


async def test_udp_link_peer_table_is_bounded_against_a_flood_from_many_ports() -> None:
    codec = MavlinkCodec(1, 1)
    link = await UdpLink.open(codec, (LOOPBACK, 0), max_peers=8)
    assert link.local_address is not None
    hb = MavlinkCodec(1, 1).pack(codec.encoder.heartbeat_encode(2, 12, 0, 0, 4))
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(100)]
    try:
        for s in socks:
            s.sendto(hb, link.local_address)
        deadline = time.monotonic() + 10
        while link.stats.messages_in < 100 and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        assert link.stats.messages_in == 100
        assert len(link.peers) == 8
    finally:
        for s in socks:
            s.close()
        link.close()
