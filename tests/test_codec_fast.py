"""companion.mavlink.fastpath gives exactly what pymavlink gives.

Decode: random payloads (every bit pattern: NaN and inf floats, any text bytes, truncated or
over-long payloads) of every fast-path message, framed with a right CRC, then corrupted at
random (bit flips, truncation, a wrong length byte, a wrong CRC, trailing bytes): the codec's
decode and pymavlink's stream parser agree on the messages (class, every attribute in order,
floats bit for bit, header, frame bytes), the rejects and the parser counters.
Encode: the setpoint messages packed by the codec are pymavlink's bytes, state and errors;
packed from their field values (``pack_values``, the stub's streams) the same bytes.
"""

from __future__ import annotations

import inspect
import math
import struct
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.mavlink.codec import DecodedDatagram, EncodeError, MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.fastpath import (
    DECODERS,
    ENCODERS,
    HOT_DECODE,
    HOT_ENCODE,
    VALUE_PACKERS,
    crc16_table,
    frame_crc,
)
from companion.mavlink.signing import Signing

FAST_IDS = sorted(DECODERS)
SETTINGS = settings(max_examples=400, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def _comparable(value: Any) -> Any:
    """A value to compare with ==, floats by their bits (NaN equals the same NaN)."""
    if isinstance(value, float):
        return ("float", struct.pack("<d", value))
    if isinstance(value, list | tuple):
        return [_comparable(v) for v in value]
    if isinstance(value, bytearray):
        return ("bytearray", bytes(value))
    if isinstance(value, mavlink2.MAVLink_header):
        return ("header", list(vars(value).items()))
    return value


def _state(msg: MAVLinkMessage) -> tuple[Any, ...]:
    return (type(msg), [(k, _comparable(v)) for k, v in vars(msg).items()])


def _summary(codec: MavlinkCodec, out: DecodedDatagram) -> tuple[Any, ...]:
    p = codec._parser
    return ([_state(m) for m in out.messages], out.rejects, p.total_bytes_received,
            p.total_packets_received, p.total_receive_errors)


def _frame(msg_id: int, payload: bytes, seq: int, sysid: int, compid: int,
           compat: int) -> bytes:
    cls = mavlink2.mavlink_map[msg_id]
    head = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, compat, seq, sysid, compid,
                       msg_id & 0xFFFF, msg_id >> 16)
    body = head + payload
    return body + struct.pack("<H", frame_crc(body, len(body), cls.crc_extra))


@st.composite
def frames(draw: st.DrawFn) -> bytes:
    msg_id = draw(st.sampled_from(FAST_IDS))
    size = mavlink2.mavlink_map[msg_id].unpacker.size
    n = draw(st.one_of(st.just(size), st.integers(0, min(size + 8, 255))))
    payload = draw(st.binary(min_size=n, max_size=n))
    if draw(st.booleans()):  # a sender that truncates its trailing zeros, as MAVLink 2 does
        payload = payload.rstrip(b"\x00") or payload[:1]
    return _frame(msg_id, payload, draw(st.integers(0, 255)), draw(st.integers(0, 255)),
                  draw(st.integers(0, 255)), draw(st.sampled_from([0, 0, 0, 1, 0x80])))


@st.composite
def corrupted(draw: st.DrawFn) -> bytes:
    d = bytearray(draw(frames()))
    kind = draw(st.sampled_from(["none", "flip", "truncate", "length", "crc", "trailing",
                                 "flags", "twice"]))
    if kind == "flip":
        for _ in range(draw(st.integers(1, 3))):
            d[draw(st.integers(0, len(d) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif kind == "truncate":
        d = d[:draw(st.integers(0, len(d) - 1))]
    elif kind == "length":
        d[1] = draw(st.integers(0, 255))
    elif kind == "crc":
        d[-1 - draw(st.integers(0, 1))] ^= draw(st.integers(1, 255))
    elif kind == "trailing":
        d += draw(st.binary(min_size=1, max_size=20))
    elif kind == "flags":
        d[2] = draw(st.integers(1, 255))
    elif kind == "twice":
        d = d + bytes(d)
    return bytes(d)


def _agree(datagram: bytes) -> None:
    fast, stream = MavlinkCodec(255, 190), MavlinkCodec(255, 190)
    for _ in range(2):  # twice: the counters keep agreeing
        a = fast.decode(datagram)
        b = stream._decode_stream(datagram, DecodedDatagram())
        assert _summary(fast, a) == _summary(stream, b), datagram.hex()


@SETTINGS
@given(frames())
def test_every_fast_message_decodes_as_pymavlink(datagram: bytes) -> None:
    _agree(datagram)
    codec = MavlinkCodec(255, 190)

    def not_here(msgbuf: bytearray) -> None:
        raise AssertionError("pymavlink's decode ran: not the fast path")

    codec._parser.decode = not_here
    out = codec.decode(datagram)
    assert len(out.messages) == 1 and not out.rejects


@SETTINGS
@given(corrupted())
def test_corrupt_datagrams_give_pymavlink_results_and_rejects(datagram: bytes) -> None:
    _agree(datagram)


@pytest.mark.parametrize("msg_id", FAST_IDS)
def test_each_fast_message_all_zero_and_all_ones(msg_id: int) -> None:
    size = mavlink2.mavlink_map[msg_id].unpacker.size
    for payload in (b"\x00", bytes(size), b"\xff" * size, b"\x7f\xc0\x00\x01" * size):
        _agree(_frame(msg_id, payload[:size], 7, 1, 1, 0))


def test_the_hot_telemetry_is_on_the_fast_path() -> None:
    names = {mavlink2.mavlink_map[i].msgname for i in DECODERS}
    assert names == set(HOT_DECODE)
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD", "LOCAL_POSITION_NED",
            "EXTENDED_SYS_STATE", "SYS_STATUS", "COMMAND_ACK", "PARAM_VALUE"} <= names
    assert {cls.msgname for cls in ENCODERS} == set(HOT_ENCODE)


def test_a_decoded_message_behaves_as_pymavlink_s() -> None:
    sender = MavlinkCodec(1, 1)
    frame = sender.pack(sender.encoder.param_value_encode(b"MPC_XY_VEL_MAX", 12.0, 9, 1024, 17))
    msg = MavlinkCodec(255, 190).decode(frame).messages[0]
    assert isinstance(msg, mavlink2.MAVLink_param_value_message)
    assert (msg.get_type(), msg.get_msgId(), msg.get_srcSystem(), msg.get_srcComponent(),
            msg.get_seq(), msg.get_signed()) == ("PARAM_VALUE", 22, 1, 1, 0, False)
    assert msg.param_id == "MPC_XY_VEL_MAX" and msg.get_fieldnames()[0] == "param_id"
    assert bytes(msg.get_msgbuf()) == frame
    assert msg == MavlinkCodec(255, 190)._parser.decode(bytearray(frame))
    assert msg.to_dict()["param_value"] == 12.0


def test_signed_links_keep_pymavlink() -> None:
    key = bytes(range(32))
    sender = MavlinkCodec(1, 1, signing=Signing(key))
    frame = sender.pack(sender.encoder.heartbeat_encode(2, 12, 0x81, 0x60000, 4))
    assert frame[2] == 1 and len(frame) == frame[1] + 12 + 13
    receiver = MavlinkCodec(255, 190, signing=Signing(key, require=True))
    out = receiver.decode(frame)
    assert [m.get_signed() for m in out.messages] == [True]
    unsigned = MavlinkCodec(1, 1).pack(MavlinkCodec(1, 1).encoder.heartbeat_encode(
        2, 12, 0x81, 0x60000, 4))
    assert receiver.decode(unsigned).rejects == ["unsigned"]  # a key set: never the fast path


def test_table_crc_is_mavlink_s() -> None:
    from pymavlink.dialects.v20.all import x25crc  # noqa: PLC0415 - the reference only here

    for data in (b"", b"123456789", bytes(range(256))):
        assert crc16_table(data) == x25crc(bytearray(data)).crc
    assert crc16_table(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value


# -- encode ----------------------------------------------------------------------------------

ENCODE_CLASSES = sorted(ENCODERS, key=lambda cls: cls.msgname)


@st.composite
def outgoing(draw: st.DrawFn) -> tuple[type[MAVLinkMessage], bytes, int, int, int]:
    cls = draw(st.sampled_from(ENCODE_CLASSES))
    size = cls.unpacker.size
    return (cls, draw(st.binary(min_size=size, max_size=size)), draw(st.integers(0, 255)),
            draw(st.integers(0, 255)), draw(st.integers(0, 255)))


def _message(cls: type[MAVLinkMessage], payload: bytes) -> MAVLinkMessage:
    """A message of ``cls`` with the field values ``payload`` holds (as pymavlink decodes)."""
    parser = mavlink2.MAVLink(None, 0, 0)
    msg: MAVLinkMessage = parser.decode(bytearray(_frame(cls.id, payload, 0, 1, 1, 0)))
    return msg


def _packed_state(msg: MAVLinkMessage) -> tuple[Any, ...]:
    return (bytes(msg.get_msgbuf()), bytes(msg.get_payload() or b""), msg.get_crc(),
            _comparable(msg.get_header()))


@SETTINGS
@given(outgoing())
def test_pack_is_pymavlink_s(case: tuple[type[MAVLinkMessage], bytes, int, int, int]) -> None:
    cls, payload, seq, sysid, compid = case
    ours, theirs = _message(cls, payload), _message(cls, payload)
    codec = MavlinkCodec(sysid, compid)
    codec.encoder.seq = seq
    encoder = mavlink2.MAVLink(None, sysid, compid)
    encoder.seq = seq
    frame = codec.pack(ours)
    assert frame == theirs.pack(encoder)
    assert _packed_state(ours) == _packed_state(theirs)
    assert codec.encoder.seq == (seq + 1) % 256


@pytest.mark.parametrize("cls", ENCODE_CLASSES, ids=lambda cls: cls.msgname)
def test_pack_refuses_what_pymavlink_refuses(cls: type[MAVLinkMessage]) -> None:
    for name, bad in ((cls.ordered_fieldnames[-1], -1), (cls.ordered_fieldnames[0], 2**64),
                      (cls.ordered_fieldnames[0], "x")):
        ours, theirs = _message(cls, bytes(cls.unpacker.size)), _message(cls,
                                                                        bytes(cls.unpacker.size))
        setattr(ours, name, bad)
        setattr(theirs, name, bad)
        try:
            theirs.pack(mavlink2.MAVLink(None, 1, 1))
        except (struct.error, TypeError, ValueError, OverflowError):
            with pytest.raises(EncodeError):
                MavlinkCodec(1, 1).pack(ours)
        else:
            assert MavlinkCodec(1, 1).pack(ours) == bytes(theirs.get_msgbuf())


def test_pack_keeps_non_finite_floats_as_pymavlink() -> None:
    codec, encoder = MavlinkCodec(1, 191), mavlink2.MAVLink(None, 1, 191)
    args = (5, 1, 1, 1, 0xDC7, math.nan, math.inf, -math.inf, 0, 0, 0, 0, 0, 0, math.nan, 0.0)
    ours = encoder.set_position_target_local_ned_encode(*args)
    theirs = encoder.set_position_target_local_ned_encode(*args)
    assert codec.pack(ours) == theirs.pack(encoder)


@SETTINGS
@given(outgoing())
def test_pack_values_is_the_message_s_pack(
        case: tuple[type[MAVLinkMessage], bytes, int, int, int]) -> None:
    """Every field (the extensions too) from its value, or the trailing ones left out as
    ``*_encode`` fills them in: pymavlink's frame of the same message."""
    cls, payload, seq, sysid, compid = case
    msg = _message(cls, payload)
    values = tuple(getattr(msg, name) for name in cls.fieldnames)
    encoder = mavlink2.MAVLink(None, sysid, compid)
    encoder.seq = seq
    codec = MavlinkCodec(sysid, compid)
    codec.encoder.seq = seq
    assert codec.pack_values(int(cls.id), values) == msg.pack(encoder)
    assert codec.encoder.seq == (seq + 1) % 256
    encode = getattr(encoder, f"{cls.msgname.lower()}_encode")
    short = values[:len(cls.fieldnames) - sum(
        1 for p in inspect.signature(encode).parameters.values()
        if p.default is not inspect.Parameter.empty)]
    codec.encoder.seq = seq
    assert codec.pack_values(int(cls.id), short) == encode(*short).pack(encoder)


def test_pack_values_covers_the_fast_encoders_and_refuses_bad_values() -> None:
    assert set(VALUE_PACKERS) == {int(cls.id) for cls in ENCODERS}
    codec = MavlinkCodec(1, 1)
    with pytest.raises(EncodeError, match="message id 33"):
        codec.pack_values(33, (0, 2**40, 0, 0, 0, 0, 0, 0, 0))  # lat is an int32
    with pytest.raises(EncodeError, match="not in the dialect"):
        codec.pack_values(65000, ())
    signed = MavlinkCodec(1, 1, signing=Signing(b"k" * 32, link_id=1))
    for msg_id, values in ((30, (1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)), (0, (1, 12, 81, 4, 3))):
        frame = signed.pack_values(msg_id, values)  # HEARTBEAT: mavlink_version filled in
        assert frame[2] & 1 and len(frame) == 12 + frame[1] + 13  # signed: pymavlink's path
