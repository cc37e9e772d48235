"""MAVLink 2 encode/decode around pymavlink, one datagram at a time, never raising on input.

A datagram holds whole frames (UDP keeps boundaries), so the parser starts empty for each one:
a truncated or corrupt frame cannot poison the next datagram. Every rejected piece is reported
with a short reason key, for counting.

Signing (companion.mavlink.signing): a codec built with ``signing=`` signs what it packs and
checks what it decodes; a frame refused for its signature is counted as ``unsigned`` (no
signature) or ``bad_signature`` (wrong key or replayed timestamp).

pymavlink (2.4.x) records a frame's signing timestamp for its stream *before* it checks the
signature, so one forged frame with a late timestamp made every genuine frame of that stream
"old" for good: anyone on the link could silence a signed autopilot (found by
tests/test_fuzz_mavlink.py). :func:`verify_before_recording` replaces the check on every
parser a codec configures: the timestamp counts only once the signature is right.
"""

from __future__ import annotations

import hashlib
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from companion.errors import CompanionError
from companion.mavlink.dialect import MAVLinkBadData, MAVLinkError, MAVLinkMessage, mavlink2
from companion.mavlink.fastpath import DECODERS, ENCODERS, VALUE_PACKERS
from companion.mavlink.signing import Signing

# pymavlink's MAVLink_bad_data reasons -> short keys for counters.
_BAD_DATA_REASONS = (
    ("prefix", "bad_prefix"),
    ("CRC", "bad_crc"),
    ("length", "bad_length"),
    ("incompat_flags", "bad_flags"),
    ("signature", "bad_signature"),
)
_IFLAG_SIGNED = 0x01
_V2_MARKER = 0xFD
_V2_MIN_LEN = 12
"""A MAVLink 2 frame's header (10) and CRC (2) around its payload."""
_SIGNATURE_LEN = 13
_FAST_OK = not getattr(mavlink2, "MAVLINK_IGNORE_CRC", 0)
"""The fast paths check CRCs; a pymavlink told to ignore them keeps its own path."""


_NEW_STREAM_SLACK = 6000 * 1000
"""A new stream's first timestamp may lag ours by one minute (10 us units, as pymavlink)."""


def verify_before_recording(mav: Any) -> None:
    """Give pymavlink parser ``mav`` a signature check that records a stream's timestamp only
    for a frame whose signature verifies (same rules otherwise: a stream's timestamps must
    increase; a new stream's first may lag the parser's own by at most a minute)."""

    def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        signing = mav.signing
        key = signing.secret_key
        if key is None or len(msgbuf) < 13:
            return False
        digest = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
        if digest != bytes(msgbuf[-6:]):
            return False
        tlow, thigh = mav.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = int(tlow) + (int(thigh) << 32)
        stream_key = (msgbuf[-13], src_system, src_component)
        last = signing.stream_timestamps.get(stream_key)
        if last is not None:
            if timestamp <= last:
                return False  # a replay
        elif timestamp + _NEW_STREAM_SLACK < signing.timestamp:
            return False
        signing.stream_timestamps[stream_key] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True

    mav.check_signature = check_signature


class EncodeError(CompanionError, ValueError):
    """A message could not be packed (a field out of its wire type's range)."""


@dataclass
class DecodedDatagram:
    """What one datagram held: decoded messages and the reasons of everything rejected."""

    messages: list[MAVLinkMessage] = field(default_factory=list)
    rejects: list[str] = field(default_factory=list)


def _bad_data_reason(bad: MAVLinkBadData) -> str:
    text = str(getattr(bad, "reason", ""))
    for needle, key in _BAD_DATA_REASONS:
        if needle in text:
            if key == "bad_signature":
                data = getattr(bad, "data", b"")
                signed = len(data) > 2 and data[0] == 0xFD and data[2] & _IFLAG_SIGNED
                return "bad_signature" if signed else "unsigned"
            return key
    return "bad_data"


def non_finite_field(msg: MAVLinkMessage) -> str | None:
    """Name of the first float field holding NaN or inf, else None."""
    for name in msg.get_fieldnames():
        field_name = str(name)
        value = getattr(msg, field_name, None)
        if isinstance(value, float):
            if not math.isfinite(value):
                return field_name
        elif isinstance(value, list):
            for item in value:
                if isinstance(item, float) and not math.isfinite(item):
                    return field_name
    return None


class MavlinkCodec:
    """Packs outgoing messages as (src_system, src_component) and parses incoming datagrams.

    ``encoder`` exposes pymavlink's ``<msg>_encode`` builders; :meth:`pack` assigns the
    sequence number. One codec per link, since MAVLink sequence numbers are per link.
    """

    def __init__(self, src_system: int, src_component: int, *,
                 signing: Signing | None = None) -> None:
        self.encoder = mavlink2.MAVLink(None, src_system, src_component)
        self._parser = mavlink2.MAVLink(None, 0, 0)
        self._parser.robust_parsing = True
        self._idle_expected_length = self._parser.expected_length
        self.signing: Signing | None = None
        if signing is not None:
            self.set_signing(signing)

    def set_signing(self, signing: Signing) -> None:
        """Sign everything packed from now on; check incoming frames per ``signing.require``."""
        self.signing = signing
        signing.apply(self.encoder, sign_outgoing=True)
        signing.apply(self._parser, sign_outgoing=False)
        verify_before_recording(self._parser)

    def configure_parser(self, mav: object) -> None:
        """Give another pymavlink parser (a stream link's) this codec's signature checks."""
        if self.signing is not None and mav is not None:
            self.signing.apply(mav, sign_outgoing=False)
            verify_before_recording(mav)

    @property
    def src_system(self) -> int:
        return int(self.encoder.srcSystem)

    @property
    def src_component(self) -> int:
        return int(self.encoder.srcComponent)

    def pack(self, msg: MAVLinkMessage) -> bytes:
        """Serialise one message as a MAVLink 2 frame; raises EncodeError on bad field values."""
        fast = ENCODERS.get(type(msg)) if self._unsigned_fast() else None
        if fast is not None:
            return self._fast_frame(fast, msg, msg.get_type())
        if self.signing is not None:
            self.signing.advance(self.encoder)
        try:
            buf = msg.pack(self.encoder)
        except (struct.error, TypeError, ValueError, OverflowError) as exc:
            raise EncodeError(f"cannot pack {msg.get_type()}: {exc}") from exc
        self.encoder.seq = (self.encoder.seq + 1) % 256
        return bytes(buf)

    def pack_values(self, msg_id: int, values: tuple[Any, ...]) -> bytes:
        """:meth:`pack` of the message ``*_encode(*values)`` would build (field values in its
        argument order), without building it where the fast path allows; raises EncodeError
        on bad field values or an unknown id."""
        fast = VALUE_PACKERS.get(msg_id) if self._unsigned_fast() else None
        if fast is not None:
            return self._fast_frame(fast, values, f"message id {msg_id}")
        cls = mavlink2.mavlink_map.get(msg_id)
        if cls is None:
            raise EncodeError(f"cannot pack message id {msg_id}: not in the dialect")
        try:  # *_encode: it fills in what trailing fields ``values`` leaves out
            msg = getattr(self.encoder, f"{str(cls.msgname).lower()}_encode")(*values)
        except (TypeError, ValueError) as exc:
            raise EncodeError(f"cannot pack {cls.msgname}: {exc}") from exc
        return self.pack(msg)

    def _unsigned_fast(self) -> bool:
        # (signing set on pymavlink's encoder directly, as tlog tests do, keeps its path too)
        return self.signing is None and not self.encoder.signing.sign_outgoing and _FAST_OK

    def _fast_frame(self, fast: Callable[[Any, int, int, int], bytes], what: Any,
                    name: str) -> bytes:
        """A fastpath packer's frame of ``what`` with this codec's sequence and ids."""
        encoder = self.encoder
        try:
            frame = fast(what, encoder.seq, encoder.srcSystem, encoder.srcComponent)
        except (struct.error, TypeError, ValueError, OverflowError) as exc:
            raise EncodeError(f"cannot pack {name}: {exc}") from exc
        encoder.seq = (encoder.seq + 1) % 256
        return frame

    def decode(self, datagram: bytes) -> DecodedDatagram:
        """All frames in one datagram; never raises."""
        out = DecodedDatagram()
        parser = self._parser
        n = len(datagram)
        if (n >= _V2_MIN_LEN and datagram[0] == _V2_MARKER and datagram[2] & ~_IFLAG_SIGNED == 0
                and n == datagram[1] + _V2_MIN_LEN + (_SIGNATURE_LEN if datagram[2] else 0)):
            # The usual datagram, one whole MAVLink 2 frame: what parse_buffer does for it
            # (same decode, same counters) without its byte-stream state machine.
            parser.total_bytes_received += n
            fast = (DECODERS.get(datagram[7] | (datagram[8] << 8) | (datagram[9] << 16))
                    if not datagram[2] and parser.signing.secret_key is None and _FAST_OK
                    else None)
            if fast is not None:
                # A hot message's unsigned frame (no signing to check): fastpath's decode,
                # the same message and counters as pymavlink's.
                msg = fast(datagram)
                parser.total_packets_received += 1
                if msg is None:
                    parser.total_receive_errors += 1
                    out.rejects.append("bad_crc")
                else:
                    out.messages.append(msg)
                return out
            try:
                item = parser.decode(bytearray(datagram))
            except MAVLinkError as exc:
                item = MAVLinkBadData(bytearray(datagram), exc.message)
                parser.total_receive_errors += 1
            except (struct.error, IndexError, ValueError, TypeError, UnicodeDecodeError) as exc:
                out.rejects.append(f"decode_error:{type(exc).__name__}")
                return out
            parser.total_packets_received += 1
            self._classify(item, out)
            return out
        return self._decode_stream(datagram, out)

    def _decode_stream(self, datagram: bytes, out: DecodedDatagram) -> DecodedDatagram:
        """Any datagram, through pymavlink's byte-stream parser."""
        parser = self._parser
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = self._idle_expected_length
        parser.have_prefix_error = False
        try:
            items = parser.parse_buffer(datagram) or []
        except (MAVLinkError, struct.error, IndexError, ValueError, TypeError,
                UnicodeDecodeError) as exc:
            out.rejects.append(f"decode_error:{type(exc).__name__}")
            return out
        for item in items:
            self._classify(item, out)
        if parser.buf_len() > 0:
            out.rejects.append("truncated")
        return out

    @staticmethod
    def _classify(item: MAVLinkMessage, out: DecodedDatagram) -> None:
        if isinstance(item, MAVLinkBadData):
            out.rejects.append(_bad_data_reason(item))
        elif isinstance(item, mavlink2.MAVLink_unknown):
            out.rejects.append("unknown_msg")
        else:
            out.messages.append(item)
