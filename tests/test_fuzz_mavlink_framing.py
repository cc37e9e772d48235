"""Signing and framing found and checked by the MAVLink input-path fuzzer
(tests/test_fuzz_mavlink.py): a forged signature cannot silence a signed stream, and the stream
parser takes every frame wherever the bytes are cut."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import mavlink2
from companion.mavlink.signing import Signing
from companion.mavlink.stream import StreamParser
from tests.helpers.fuzz_mavlink import SIGNING_KEY, WRONG_KEY, MavGenerator


def _forged_then_genuine() -> bytes:
    """A frame signed with the wrong key and the latest possible timestamp, then a genuine
    frame of the same stream (link 0, sysid 1, compid 1) signed with the fleet's key."""
    forged = mavlink2.MAVLink(None, 1, 1)
    Signing(WRONG_KEY).apply(forged, sign_outgoing=True)
    forged.signing.timestamp = 2**48 - 2
    genuine = mavlink2.MAVLink(None, 1, 1)
    Signing(SIGNING_KEY).apply(genuine, sign_outgoing=True)
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 1 | 128, 6 << 16, 4, 3)
    return bytes(hb.pack(forged)) + bytes(hb.pack(genuine))


def test_forged_signature_cannot_silence_a_signed_stream() -> None:
    """Found by this fuzzer: pymavlink recorded a frame's timestamp before checking its
    signature, so one forged frame with a late timestamp made every later genuine frame of
    that stream a "replay" (the companion deaf to its signed autopilot). The codec's and the
    stream parsers' check now counts the timestamp only for a verified signature."""
    data = _forged_then_genuine()
    codec = MavlinkCodec(1, 191, signing=Signing(SIGNING_KEY, require=True))
    out = codec.decode(data)
    assert out.rejects == ["bad_signature"] and [m.get_type() for m in out.messages] == [
        "HEARTBEAT"]
    parser = StreamParser()
    codec.configure_parser(parser._parser)
    # (a stream resynchronises through the forged frame's bytes: here one of them starts a
    # MAVLink 1 header that wants 263 bytes, so the genuine frame needs the bytes after it)
    got = parser.feed(data + bytes(300))
    assert [m.get_type() for m in got.messages] == ["HEARTBEAT"], got.rejects
    # a replay of the genuine frame is still refused
    replay = codec.decode(data[len(data) // 2:])
    assert replay.messages == [] and replay.rejects == ["bad_signature"]


_FRAMES = [MavGenerator(vehicles=1).frame(random.Random(k), 0) for k in range(64)]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from(_FRAMES), min_size=1, max_size=8),
       st.lists(st.integers(1, 400), min_size=1, max_size=20), st.binary(max_size=40))
def test_stream_parser_takes_every_frame_whatever_the_split(
        frames: list[bytes], cuts: list[int], noise: bytes) -> None:
    """A structure-aware property: valid frames cut anywhere (a serial or TCP read ends where
    it likes) all decode, after leading noise too (noise without 0xFD/0xFE, which could
    start a header that swallows the frames until more bytes come)."""
    noise = bytes(b for b in noise if b not in (0xFD, 0xFE))
    data = noise + b"".join(frames)
    parser = StreamParser()
    got = 0
    pos = 0
    for cut in cuts * (len(data) // max(sum(cuts), 1) + 1):
        got += len(parser.feed(data[pos:pos + cut]).messages)
        pos += cut
        if pos >= len(data):
            break
    assert got == len(frames)
    assert parser.buffered_bytes == 0
