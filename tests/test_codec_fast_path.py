"""MavlinkCodec.decode's one-frame fast path gives what pymavlink's stream parser gives:
same messages (bytes and fields), same rejects, same parser counters, signed or not."""

from __future__ import annotations

import random
from pathlib import Path

from companion.mavlink.codec import DecodedDatagram, MavlinkCodec
from companion.mavlink.signing import Signing

KEY = bytes(range(32))
CORPUS = Path(__file__).parent / "fuzz_corpus" / "mavlink"


def _frames(codec: MavlinkCodec) -> list[bytes]:
    enc = codec.encoder
    msgs = [enc.heartbeat_encode(2, 12, 0x81, 0x60000, 4),
            enc.local_position_ned_encode(1234, 1.5, -2.25, -100.0, 12.0, 0.0, -0.5),
            enc.global_position_int_encode(1234, 473977420, 85455940, 588000, 100000, 1200,
                                           -300, 10, 9000),
            enc.attitude_encode(99, 0.1, -0.2, 3.0, 0.0, 0.01, 0.0),
            enc.statustext_encode(4, b"PX4 low battery"),
            enc.command_ack_encode(176, 0, 0, 0, 255, 190),
            enc.set_position_target_local_ned_encode(5, 1, 1, 1, 0xDC7, 100.0, 200.0, -100.0,
                                                     0, 0, 0, 0, 0, 0, 1.0, 0.0)]
    return [codec.pack(m) for m in msgs]


def _summary(out: DecodedDatagram, codec: MavlinkCodec) -> tuple[object, ...]:
    p = codec._parser
    return ([(bytes(m.get_msgbuf()), repr(m.to_dict())) for m in out.messages], out.rejects,
            p.total_bytes_received, p.total_packets_received, p.total_receive_errors)


def _datagrams(rng: random.Random, frames: list[bytes]) -> list[bytes]:
    out = list(frames) + [f + f for f in frames] + [f[:-1] for f in frames]
    for _ in range(1500):
        d = bytearray(rng.choice(frames))
        for _ in range(rng.randint(1, 3)):
            d[rng.randrange(len(d))] = rng.randrange(256)
        out.append(bytes(d))
    out += [p.read_bytes() for p in sorted(CORPUS.glob("*")) if p.is_file()]
    return out


def _check(make: object) -> None:
    rng = random.Random(14)
    fast, stream = make(), make()  # type: ignore[operator]
    sender = MavlinkCodec(1, 1, signing=Signing(KEY)) if fast.signing else MavlinkCodec(1, 1)
    for d in _datagrams(rng, _frames(sender)):
        a = fast.decode(d)
        b = stream._decode_stream(d, DecodedDatagram())
        assert _summary(a, fast) == _summary(b, stream), d.hex()


def test_fast_path_equals_the_stream_parser_unsigned() -> None:
    _check(lambda: MavlinkCodec(255, 190))


def test_fast_path_equals_the_stream_parser_signed() -> None:
    _check(lambda: MavlinkCodec(255, 190, signing=Signing(KEY, require=True)))


def test_a_frame_of_an_unknown_message_id_is_rejected_as_unknown() -> None:
    frame = bytearray(_frames(MavlinkCodec(1, 1))[0])
    frame[7:10] = (0xFFFFFE).to_bytes(3, "little")  # no such message: CRC not checked
    out = MavlinkCodec(255, 190).decode(bytes(frame))
    assert out.messages == [] and out.rejects == ["unknown_msg"]
