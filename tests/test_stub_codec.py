"""MAVLink codec, PX4 mode and parameter encodings, and the UDP link on real sockets."""

from __future__ import annotations

import asyncio
import os
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.mavlink.codec import MavlinkCodec, non_finite_field
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import MavParamType
from companion.mavlink.params import (
    decode_param_value,
    encode_param_value,
    is_signaling_nan_pattern,
    param_id_to_str,
)
from companion.mavlink.px4_modes import (
    HOLD,
    OFFBOARD,
    Px4AutoSubMode,
    Px4MainMode,
    Px4Mode,
    pack_custom_mode,
    unpack_custom_mode,
)
from companion.mavlink.udp import Address, UdpLink


def heartbeat() -> MAVLinkMessage:
    return mavlink2.MAVLink_heartbeat_message(2, 12, 1, HOLD.custom_mode, 3, 3)


def test_known_packed_words() -> None:
    # docs/mavlink-notes.md 1.4
    assert OFFBOARD.custom_mode == 393216
    assert HOLD.custom_mode == 50593792
    assert pack_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.RTL) == 84148224
    assert pack_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND) == 100925440
    assert pack_custom_mode(Px4MainMode.POSCTL) == 196608
    assert HOLD.name == "LOITER" and OFFBOARD.name == "OFFBOARD"


@given(st.integers(0, 255), st.integers(0, 255))
def test_mode_word_round_trip(main: int, sub: int) -> None:
    word = pack_custom_mode(main, sub)
    assert unpack_custom_mode(word) == (main, sub)
    assert Px4Mode.from_custom_mode(word) == Px4Mode(main, sub)


@given(st.integers(-(2**31), 2**31 - 1))
def test_int32_params_travel_bytewise(value: int) -> None:
    if is_signaling_nan_pattern(struct.pack("<i", value)):
        with pytest.raises(ValueError):  # a Python float cannot carry these bytes
            encode_param_value(value, MavParamType.INT32)
        return
    wire = encode_param_value(value, MavParamType.INT32)
    assert struct.pack("<f", wire) == struct.pack("<i", value)
    assert decode_param_value(wire, MavParamType.INT32) == value


@pytest.mark.parametrize("value", [-4194305, -8388607, 2139095041])
def test_int32_signaling_nan_patterns_refused(value: int) -> None:
    with pytest.raises(ValueError):
        encode_param_value(value, MavParamType.INT32)


def test_real32_params_and_bad_types() -> None:
    assert decode_param_value(encode_param_value(0.5, MavParamType.REAL32), 9) == 0.5
    with pytest.raises(ValueError):
        decode_param_value(float("nan"), MavParamType.REAL32)
    with pytest.raises(ValueError):
        decode_param_value(1.0, 77)
    assert param_id_to_str(b"COM_OF_LOSS_T\x00\x00\x00") == "COM_OF_LOSS_T"
    assert param_id_to_str(b"\xff\xfe") == ""


def test_codec_round_trip_and_rejects() -> None:
    tx, rx = MavlinkCodec(3, 1), MavlinkCodec(255, 190)
    frame = tx.pack(heartbeat())
    assert frame[0] == 0xFD  # MAVLink 2
    out = rx.decode(frame + tx.pack(heartbeat()))
    assert [m.get_type() for m in out.messages] == ["HEARTBEAT", "HEARTBEAT"]
    assert out.messages[0].get_srcSystem() == 3 and out.rejects == []
    assert rx.decode(frame[:7]).rejects == ["truncated"]
    corrupt = bytearray(frame)
    corrupt[-1] ^= 0xFF
    assert rx.decode(bytes(corrupt)).rejects == ["bad_crc"]
    assert rx.decode(b"\x00\x01\x02").rejects == ["bad_prefix"]
    # a truncated datagram does not poison the next one
    assert [m.get_type() for m in rx.decode(frame).messages] == ["HEARTBEAT"]


def test_codec_survives_random_bytes() -> None:
    rx = MavlinkCodec(1, 1)
    frame = MavlinkCodec(2, 1).pack(heartbeat())
    for i in range(3000):
        data = os.urandom(i % 300 + 1)
        if i % 2:
            mutated = bytearray(frame)
            mutated[i % len(frame)] ^= 1 + i % 255
            data = bytes(mutated)
        rx.decode(data)  # must not raise


def test_non_finite_field() -> None:
    msg = mavlink2.MAVLink_attitude_message(0, 0.0, float("nan"), 0.0, 0.0, 0.0, 0.0)
    assert non_finite_field(msg) == "pitch"
    assert non_finite_field(heartbeat()) is None


async def test_udp_link_remote_peers_and_bad_input() -> None:
    got: list[tuple[str, Address]] = []

    def on_a(msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        got.append((msg.get_type(), addr))
        if msg.get_type() == "PING":
            raise RuntimeError("handler bug")  # must be contained

    a = await UdpLink.open(MavlinkCodec(1, 1), ("127.0.0.1", 0), on_a)
    b_got: list[str] = []
    b = await UdpLink.open(MavlinkCodec(255, 190), ("127.0.0.1", 0),
                           lambda m, addr, link: b_got.append(m.get_type()),
                           remote=a.local_address)
    try:
        assert a.destinations() == []  # no remote, no peer yet
        a.send(heartbeat())  # goes nowhere, no error
        assert b._transport is not None and a.local_address is not None
        b._transport.sendto(b"\x00garbage", a.local_address)
        b.send(mavlink2.MAVLink_ping_message(1, 2, 0, 0))
        b.send(heartbeat())
        for _ in range(100):
            if len(got) >= 2:
                break
            await asyncio.sleep(0.01)
        assert [k for k, _ in got] == ["PING", "HEARTBEAT"]
        assert a.stats.rejects["bad_prefix"] == 1 and a.stats.handler_errors == 1
        assert a.destinations() == [b.local_address]  # learned the peer
        a.send(heartbeat())
        for _ in range(100):
            if b_got:
                break
            await asyncio.sleep(0.01)
        assert b_got == ["HEARTBEAT"]
    finally:
        a.close()
        b.close()
