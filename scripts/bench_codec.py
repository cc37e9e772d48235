"""Per-message cost of MavlinkCodec.decode and .pack against plain pymavlink, in us/msg.

    PYTHONPATH=. python scripts/bench_codec.py [--loops N] [--repeat R]

decode: ``codec`` is ``MavlinkCodec.decode`` on one datagram (what udp.py calls per datagram);
``pymavlink`` is ``MAVLink.decode`` on the same frame (the codec's single-frame path before
companion.mavlink.fastpath), both with the parser counters kept. Signed frames are packed
with rising timestamps and each decoded once (a signed frame cannot be replayed).
encode: ``codec`` is ``MavlinkCodec.pack``, ``pymavlink`` is ``msg.pack(encoder)``.
Best of ``--repeat`` short runs of ``--loops`` calls each, timed in process CPU time, so
other load on the machine (preemption) inflates the figures less.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from typing import Any

from companion.config.geo import GeoOrigin
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.signing import Signing
from companion.telemetry import TelemetryState

KEY = bytes(range(32))


def telemetry(enc: Any) -> list[MAVLinkMessage]:
    """What an autopilot streams, with realistic field values."""
    return [
        enc.heartbeat_encode(2, 12, 0x81, 0x60000, 4),
        enc.global_position_int_encode(123456, 473977420, 85455940, 588000, 100000, 1200,
                                       -300, 10, 9000),
        enc.attitude_encode(123456, 0.01, -0.02, 1.57, 0.001, -0.002, 0.0),
        enc.vfr_hud_encode(12.5, 12.3, 90, 55, 488.0, -0.2),
        enc.local_position_ned_encode(123456, 10.5, -20.25, -100.0, 1.2, 0.3, -0.05),
        enc.extended_sys_state_encode(0, 2),
        enc.sys_status_encode(0x3F, 0x3F, 0x3F, 250, 12100, -1, 87, 0, 0, 0, 0, 0, 0),
        enc.command_ack_encode(176, 0, 0, 0, 190, 190),
        enc.param_value_encode(b"MPC_XY_VEL_MAX", 12.0, 9, 1024, 17),
    ]


def setpoints(enc: Any) -> list[MAVLinkMessage]:
    """What the companion sends at its setpoint rate."""
    return [
        enc.set_position_target_local_ned_encode(123456, 1, 1, 1, 0x0DC7, 100.0, 200.0,
                                                 -100.0, 0, 0, 0, 0, 0, 0, 1.57, 0.0),
        enc.set_position_target_global_int_encode(123456, 1, 1, 6, 0x0DF8, 473977420,
                                                  85455940, 120.0, 12.0, -3.0, 0.5, 0, 0, 0,
                                                  0.0, 0.0),
        enc.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        enc.heartbeat_encode(18, 8, 0, 0, 4),
    ]


def best_us(fn: Callable[[], None], loops: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time_ns()
        fn()
        best = min(best, (time.process_time_ns() - t0) / loops / 1000.0)
    return best


def decode_row(frame: bytes, loops: int, repeat: int) -> tuple[float, float]:
    codec = MavlinkCodec(255, 190)
    parser = MavlinkCodec(255, 190)._parser

    def via_codec() -> None:
        decode = codec.decode
        for _ in range(loops):
            decode(frame)

    def via_pymavlink() -> None:
        decode = parser.decode
        for _ in range(loops):
            parser.total_bytes_received += len(frame)
            decode(bytearray(frame))
            parser.total_packets_received += 1

    return best_us(via_codec, loops, repeat), best_us(via_pymavlink, loops, repeat)


def signed_decode_row(msg: MAVLinkMessage, loops: int, repeat: int) -> tuple[float, float]:
    sender = MavlinkCodec(1, 1, signing=Signing(KEY))
    frames = [sender.pack(msg) for _ in range(loops * repeat * 2)]
    chunks = iter([frames[i * loops:(i + 1) * loops] for i in range(repeat * 2)])
    codec = MavlinkCodec(255, 190, signing=Signing(KEY, require=True))
    other = MavlinkCodec(255, 190, signing=Signing(KEY, require=True))
    parser = other._parser

    def via_codec() -> None:
        decode = codec.decode
        for frame in next(chunks):
            if not decode(frame).messages:
                raise SystemExit("signed frame refused")

    def via_pymavlink() -> None:
        decode = parser.decode
        for frame in next(chunks):
            decode(bytearray(frame))

    return best_us(via_codec, loops, repeat), best_us(via_pymavlink, loops, repeat)


def encode_row(msg: MAVLinkMessage, loops: int, repeat: int) -> tuple[float, float]:
    codec = MavlinkCodec(18, 191)
    encoder = MavlinkCodec(18, 191).encoder

    def via_codec() -> None:
        pack = codec.pack
        for _ in range(loops):
            pack(msg)

    def via_pymavlink() -> None:
        for _ in range(loops):
            msg.pack(encoder)
            encoder.seq = (encoder.seq + 1) % 256

    return best_us(via_codec, loops, repeat), best_us(via_pymavlink, loops, repeat)


def receive_row(frames: list[bytes], loops: int, repeat: int) -> float:
    """One datagram through decode and TelemetryState.update (what a session does per
    frame), averaged over a mix of the telemetry frames."""
    codec = MavlinkCodec(255, 190)
    state = TelemetryState(sysid=1, origin=GeoOrigin())
    rounds = max(1, loops // len(frames))

    def receive() -> None:
        decode, update = codec.decode, state.update
        for i in range(rounds):
            for frame in frames:
                for msg in decode(frame).messages:
                    update(msg, float(i))

    return best_us(receive, rounds * len(frames), repeat)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--loops", type=int, default=500)
    ap.add_argument("--repeat", type=int, default=60)
    args = ap.parse_args(argv)
    loops, repeat = args.loops, args.repeat
    print(f"python {sys.version.split()[0]}, load average {os.getloadavg()[0]:.2f}, "
          f"best of {repeat} x {loops}")
    enc = MavlinkCodec(1, 1).encoder
    print(f"{'decode':<34} {'codec':>8} {'pymavlink':>10}  us/msg")
    sender = MavlinkCodec(1, 1)
    rates = []
    for msg in telemetry(enc):
        frame = sender.pack(msg)
        ours, theirs = decode_row(frame, loops, repeat)
        rates.append(ours)
        print(f"{msg.get_type() + ' (' + str(len(frame)) + ' B)':<34} {ours:8.2f} {theirs:10.2f}")
    for msg in telemetry(enc)[:3]:
        ours, theirs = signed_decode_row(msg, loops // 5, repeat)
        print(f"{msg.get_type() + ' signed':<34} {ours:8.2f} {theirs:10.2f}")
    print(f"{'encode':<34} {'codec':>8} {'pymavlink':>10}  us/msg")
    for msg in setpoints(enc):
        ours, theirs = encode_row(msg, loops, repeat)
        print(f"{msg.get_type():<34} {ours:8.2f} {theirs:10.2f}")
    print(f"mean unsigned decode (codec): {sum(rates) / len(rates):.2f} us/msg")
    frames = [sender.pack(msg) for msg in telemetry(enc)]
    print(f"receive (decode + TelemetryState.update), mix of the above: "
          f"{receive_row(frames, loops, repeat):.2f} us/msg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
