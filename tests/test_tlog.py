"""companion.mavlink.tlog: both directions of a real link recorded in pymavlink's tlog format,
read back in order with timestamps by read_tlog, by pymavlink's mavutil and by mavlogdump.py;
SETUP_SIGNING never written, signatures stripped, flushed within a second, the JSON sidecar.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from enum import Enum
from pathlib import Path

import pytest

from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.enums import MavCmd
from companion.mavlink.links import open_link
from companion.mavlink.tlog import (
    SETUP_SIGNING_MSG_ID,
    TlogWriter,
    frame_msg_id,
    read_sidecar,
    read_tlog,
    sidecar_path,
    tlog_timestamp_us,
    write_sidecar,
)
from companion.mavlink.url import parse_link_url
from sim.fleet.ports import free_udp_port
from sim.net import LOOPBACK
from tests.helpers.stub import StubFactory
from tests.test_links import FAST, Inbox, companion_heartbeat, is_autopilot

MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


def setup_signing_frame(codec: MavlinkCodec) -> bytes:
    return codec.pack(codec.encoder.setup_signing_encode(1, 1, bytes(range(32)), 12345))


def raw_records(path: Path) -> list[tuple[int, bytes]]:
    """(µs stamp, frame) per record, walked by frame length (no pymavlink)."""
    data = path.read_bytes()
    out, pos = [], 0
    while pos < len(data):
        stamp = int.from_bytes(data[pos:pos + 8], "big")
        length = 12 + data[pos + 9] + (13 if data[pos + 10] & 1 else 0)
        out.append((stamp, data[pos + 8:pos + 8 + length]))
        pos += 8 + length
    return out


@pytest.mark.process
async def test_both_directions_recorded_and_readable_by_pymavlink(
        stub_factory: StubFactory, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "run.tlog"
    writer = TlogWriter(path)
    seen: list[tuple[bytes, bool]] = []

    def record(frame: bytes, outgoing: bool) -> None:
        seen.append((frame, outgoing))
        writer.on_frame(frame, outgoing)

    port = free_udp_port()
    codec = MavlinkCodec(1, 191)
    inbox = Inbox()
    link = await open_link(parse_link_url(f"udpin://{LOOPBACK}:{port}"), codec, name="uav1",
                           on_message=inbox, on_frame=record)
    t0 = time.time()
    stub = stub_factory(api_remote_port=port, extra=FAST)
    try:
        await inbox.wait_for("HEARTBEAT", is_autopilot(stub.sysid))
        assert link.send(companion_heartbeat(codec))
        assert link.send(codec.encoder.command_long_encode(stub.sysid, 1, MavCmd.REQUEST_MESSAGE,
                                                           0, 148, 0, 0, 0, 0, 0, 0))
        assert link.send(codec.encoder.setup_signing_encode(stub.sysid, 1, bytes(32), 1))
        await inbox.wait_for("COMMAND_ACK")
        await inbox.wait_for("AUTOPILOT_VERSION")
        record(setup_signing_frame(MavlinkCodec(1, 1)), False)  # as if one came in
    finally:
        await link.close()
        writer.close()
    t1 = time.time()
    assert writer.frames_skipped == 2
    assert writer.frames_out == 2 and writer.frames_in == len(seen) - 4

    expected = [f for f, _ in seen if frame_msg_id(f) != SETUP_SIGNING_MSG_ID]
    records = raw_records(path)
    assert [f for _, f in records] == expected
    assert all(stamp & 3 == 0 for stamp, _ in records)

    ours = list(read_tlog(path))
    assert [bytes(m.get_msgbuf()) for _, m in ours] == expected
    stamps = [t for t, _ in ours]
    assert stamps == sorted(stamps) and t0 - 1 <= stamps[0] and stamps[-1] <= t1 + 1
    sources = {(m.get_srcSystem(), m.get_srcComponent()) for _, m in ours}
    assert sources == {(1, 1), (1, 191)}
    kinds = [m.get_type() for _, m in ours]
    assert "SETUP_SIGNING" not in kinds and {"COMMAND_LONG", "COMMAND_ACK"} <= set(kinds)

    # pymavlink's own reader (MAVLink 2 semantics) sees the same records and stamps
    monkeypatch.setenv("MAVLINK20", "1")
    monkeypatch.setenv("MAVLINK_DIALECT", "all")  # the project's (CURRENT_MODE is in it)
    from pymavlink import mavutil  # noqa: PLC0415 (env first: mavutil reads it on import)

    conn = mavutil.mavlink_connection(str(path), dialect="all")
    theirs = []
    while (msg := conn.recv_match()) is not None:
        theirs.append((msg._timestamp, msg.get_type(), msg.get_srcComponent()))
    conn.close()
    assert [(k, c) for _, k, c in theirs] == [(m.get_type(), m.get_srcComponent())
                                             for _, m in ours]
    assert all(abs(a - b) < 1e-5 for (a, _, _), b in zip(theirs, stamps, strict=True))

    # and the command-line tool
    dump = subprocess.run([sys.executable, str(MAVLOGDUMP), "--dialect", "all", "--format",
                           "json", str(path)],
                          capture_output=True, text=True, timeout=60, check=True)
    rows = [json.loads(line) for line in dump.stdout.splitlines() if line.startswith("{")]
    assert [r["meta"]["type"] for r in rows] == kinds
    heartbeat_types = {r["data"]["type"] for r in rows if r["meta"]["type"] == "HEARTBEAT"}
    assert heartbeat_types == {2, 18}  # the stub's (quadrotor) and ours (onboard controller)


def test_timestamps_are_pymavlink_header_values(tmp_path: Path) -> None:
    codec = MavlinkCodec(3, 1)
    path = tmp_path / "t.tlog"
    times = [1767225600.0, 1767225600.000123, 1767225601.5]
    with TlogWriter(path) as writer:
        for i, t in enumerate(times):
            assert writer.write(codec.pack(codec.encoder.heartbeat_encode(2, 12, 0, i, 3)),
                                unix_s=t)
        assert not writer.write(b"\x00\x01not a frame")
    got = list(read_tlog(path))
    assert [t for t, _ in got] == [tlog_timestamp_us(t) * 1e-6 for t in times]
    assert [m.custom_mode for _, m in got] == [0, 1, 2]
    assert tlog_timestamp_us(1767225600.000123) == 1767225600000120  # two low bits: link id


def test_signed_frames_are_stored_without_signature(tmp_path: Path) -> None:
    codec = MavlinkCodec(3, 1)
    signing = codec.encoder.signing
    signing.secret_key, signing.sign_outgoing, signing.link_id = bytes(range(32)), True, 0
    signing.timestamp = 1
    frame = codec.pack(codec.encoder.heartbeat_encode(2, 12, 0, 77, 3))
    assert frame[2] & 1 and len(frame) == 12 + 9 + 13
    path = tmp_path / "s.tlog"
    with TlogWriter(path) as writer:
        writer.write(frame)
        writer.write(setup_signing_frame(codec))
    [(_, stored)] = raw_records(path)
    assert not stored[2] & 1 and len(stored) == 12 + 9
    [(_, msg)] = list(read_tlog(path))
    assert msg.custom_mode == 77 and not msg.get_signed()


async def test_flushed_within_a_second_without_close(tmp_path: Path) -> None:
    codec = MavlinkCodec(3, 1)
    path = tmp_path / "f.tlog"
    writer = TlogWriter(path)
    frame = codec.pack(codec.encoder.heartbeat_encode(2, 12, 0, 0, 3))
    writer.write(frame)
    try:
        await asyncio.sleep(1.3)
        assert path.stat().st_size == 8 + len(frame)
    finally:
        writer.close()
    assert not writer.write(frame)  # closed: refused, no exception


class Scale(Enum):
    TEN = 10


def test_sidecar_round_trip(tmp_path: Path) -> None:
    tlog = tmp_path / "logs" / "uav1.tlog"
    side = sidecar_path(tlog)
    assert side.name == "uav1.tlog.json"
    data = {"epoch_utc": 1767225600.25, "time_scale": 10.0,
            "config": {"vehicles": [{"name": "uav1", "link": "udpin://0.0.0.0:14540"}],
                       "log_dir": tmp_path, "scale": Scale.TEN}}
    write_sidecar(side, data)
    back = read_sidecar(side)
    assert back["epoch_utc"] == 1767225600.25 and back["time_scale"] == 10.0
    assert back["config"]["vehicles"][0]["link"] == "udpin://0.0.0.0:14540"
    assert back["config"]["log_dir"] == str(tmp_path)
    assert not list(side.parent.glob("*.tmp"))
