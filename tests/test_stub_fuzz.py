"""Fuzz: 100k random and mutated datagrams to a stub's API port. The stub keeps sending
heartbeats and answering commands, counts what it rejected, and its state stays finite."""

from __future__ import annotations

import random

import pytest

from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import MavCmd, MavResult
from tests.helpers.mav_client import MavClient
from tests.helpers.stub import StubFactory, connect

pytestmark = pytest.mark.process

TOTAL = 100_000
BATCH = 120  # fits a default socket buffer; an ACK round trip after each drains it
NAN, INF = float("nan"), float("inf")


def bad_but_valid_frames(sysid: int) -> list[MAVLinkMessage]:
    """Well-formed frames whose content must be refused (NaN, inf, out of range, not for us)."""
    m = mavlink2
    return [
        m.MAVLink_set_position_target_local_ned_message(0, sysid, 1, 1, 1479, 0, 0, 0, NAN, 1, 0,
                                                        0, 0, 0, 0, 0.1),
        m.MAVLink_set_position_target_local_ned_message(0, sysid, 1, 1, 1479, 0, 0, 0, INF, 1, 0,
                                                        0, 0, 0, 0, -INF),
        m.MAVLink_set_position_target_local_ned_message(0, sysid, 1, 1, 2552, 1e12, 0, 0, 0, 0, 0,
                                                        0, 0, 0, 0, 0),
        m.MAVLink_set_position_target_local_ned_message(0, sysid, 1, 77, 1479, 0, 0, 0, 1, 0, 0,
                                                        0, 0, 0, 0, 0),
        m.MAVLink_set_position_target_local_ned_message(0, sysid + 1, 1, 1, 1479, 0, 0, 0, 1, 0,
                                                        0, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(sysid, 1, MavCmd.SET_MESSAGE_INTERVAL, 0, 0, NAN, 0, 0, 0,
                                       0, 0),
        m.MAVLink_command_long_message(sysid, 1, MavCmd.SET_MESSAGE_INTERVAL, 0, 0, 1e15, 0, 0,
                                       0, 0, 0),
        m.MAVLink_command_long_message(sysid, 1, MavCmd.COMPONENT_ARM_DISARM, 0, NAN, 0, 0, 0, 0,
                                       0, 0),
        m.MAVLink_command_long_message(sysid, 1, MavCmd.DO_SET_MODE, 0, INF, NAN, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(sysid, 1, MavCmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 1e30),
        m.MAVLink_command_long_message(sysid + 7, 1, MavCmd.COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0,
                                       0, 0, 0),
        m.MAVLink_command_int_message(sysid, 1, 0, MavCmd.REQUEST_MESSAGE, 0, 0, NAN, 0, 0, 0,
                                      2**31 - 1, -(2**31), NAN),
        m.MAVLink_param_set_message(sysid, 1, b"COM_OF_LOSS_T", NAN, 9),
        m.MAVLink_param_set_message(sysid, 1, b"COM_OF_LOSS_T", 1e9, 9),
        m.MAVLink_param_set_message(sysid, 1, b"\xff\xfe\x00", 1.0, 9),
        m.MAVLink_param_request_read_message(sysid, 1, b"NOPE", 30000),
        m.MAVLink_set_mode_message(sysid, 1, 0xFFFFFFFF),
        m.MAVLink_mission_request_list_message(sysid + 3, 1, 0),
        m.MAVLink_heartbeat_message(6, 8, 255, 0xFFFFFFFF, 255, 3),
    ]


def datagrams(seed: int, sysid: int, count: int) -> list[bytes]:
    rng = random.Random(seed)
    codec = MavlinkCodec(200, 190)
    templates = [codec.pack(msg) for msg in bad_but_valid_frames(sysid)]
    valid = list(templates)
    out: list[bytes] = []
    for i in range(count):
        kind = i % 5
        if kind == 0:  # random bytes
            out.append(rng.randbytes(rng.randint(1, 300)))
        elif kind == 1:  # random bytes behind a MAVLink 2 marker
            out.append(b"\xfd" + rng.randbytes(rng.randint(0, 280)))
        elif kind == 2:  # a flipped byte in a valid frame (CRC, header or payload)
            frame = bytearray(rng.choice(valid))
            frame[rng.randrange(len(frame))] ^= rng.randint(1, 255)
            out.append(bytes(frame))
        elif kind == 3:  # truncated or extended frames
            frame = rng.choice(valid)
            cut = rng.randint(1, len(frame) - 1)
            out.append(frame[:cut] if rng.random() < 0.7 else frame + rng.randbytes(cut))
        else:  # well-formed, content refused
            out.append(rng.choice(templates))
    return out


async def alive(client: MavClient, sysid: int) -> None:
    hb = client.expect("HEARTBEAT", timeout_s=5.0)
    ack = await client.command(sysid, MavCmd.GET_MESSAGE_INTERVAL, 0, timeout_s=5.0)
    assert ack.result == MavResult.ACCEPTED
    await hb


async def test_fuzz_100k_datagrams(stub_factory: StubFactory, client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port)
    await connect(client, stub)
    s = stub.sysid
    payloads = datagrams(1234, s, TOTAL)
    sent = 0
    for start in range(0, TOTAL, BATCH):
        for data in payloads[start:start + BATCH]:
            client.send_raw(data, stub.api_address)
        sent += len(payloads[start:start + BATCH])
        # The stub handles datagrams in order: this ACK means the batch has been processed.
        await client.command(s, MavCmd.GET_MESSAGE_INTERVAL, 0, timeout_s=10.0)
        if sent % 10_000 < BATCH:
            await alive(client, s)
    await alive(client, s)
    pos = await client.wait_for("LOCAL_POSITION_NED")
    assert all(abs(v) < 1e6 for v in (pos.x, pos.y, pos.z, pos.vx, pos.vy, pos.vz))
    stub.stop()
    summary = stub.summary()
    api = summary["links"]["api"]
    assert api["handler_errors"] == 0
    assert api["datagrams_in"] >= 0.95 * TOTAL
    assert summary["rejected_total"] >= 0.8 * 0.8 * TOTAL  # all but the odd lucky mutation
    assert summary["final_state"]["finite"] and not summary["final_state"]["armed"]
    reasons = summary["rejected_by_reason"]
    for key in ("api:bad_prefix", "api:bad_crc", "api:truncated", "setpoint_non_finite",
                "other_system", "param_non_finite"):
        assert reasons.get(key, 0) > 0, key
