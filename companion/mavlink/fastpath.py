"""Decode and encode of the hot MAVLink 2 messages without pymavlink's generic per-frame work.

pymavlink's ``MAVLink.decode`` does generic work per frame (header struct, slices, a CRC
object, the field reorder loop, an ``__init__`` chain of keyword-rich constructors; many small
calls, which a profiler inflates further); the companion pays it for every frame of every
vehicle. Here one unsigned MAVLink 2 frame of a known hot message goes through straight-line
code generated once per message id (CRC, ``struct.Struct`` unpack, attribute stores), and the
result is a real instance of pymavlink's message class whose attributes equal what
``MAVLink.decode`` would have set (same ``__dict__``, same order), so ``isinstance``, tlog,
``get_msgbuf`` and ``to_dict`` keep working. The setpoint messages are packed the same way.
tests/test_codec_fast.py holds both paths to pymavlink's results for random fields and random
corruptions; scripts/bench_codec.py measures them (docs/benchmarks.md).

Anything this module does not cover (signed frames, unknown ids, other messages) stays on
pymavlink's path in :class:`companion.mavlink.codec.MavlinkCodec`.
"""

from __future__ import annotations

import inspect
import keyword
import struct
from collections.abc import Callable
from typing import Any

from companion.mavlink.dialect import MAVLinkMessage, mavlink2


def _crc_table() -> tuple[int, ...]:
    """CRC-16/MCRF4XX (X.25 polynomial 0x1021 reflected, as MAVLink) for one byte each."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16_table(data: bytes | bytearray, crc: int = 0xFFFF) -> int:
    """MAVLink's checksum of ``data`` continuing from ``crc``, table-driven."""
    table = _CRC_TABLE
    for byte in data:
        crc = (crc >> 8) ^ table[(crc ^ byte) & 0xFF]
    return crc


crc16: Callable[[bytes | bytearray, int], int] = crc16_table
try:
    # pymavlink uses fastcrc (Rust) when installed; it is many times the table loop a frame.
    from fastcrc import crc16 as _fastcrc16
except ImportError:  # pragma: no cover - the table is exact, only slower
    pass
else:
    crc16 = _fastcrc16.mcrf4xx


def frame_crc(frame: bytes | bytearray, end: int, crc_extra: int) -> int:
    """The checksum of ``frame[1:end]`` (header after the marker, payload) and CRC_EXTRA."""
    crc = crc16(frame[1:end], 0xFFFF)
    return (crc >> 8) ^ _CRC_TABLE[(crc ^ crc_extra) & 0xFF]


HOT_DECODE: tuple[str, ...] = (
    "HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME", "PARAM_VALUE", "GPS_RAW_INT", "ATTITUDE",
    "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "VFR_HUD", "COMMAND_ACK", "BATTERY_STATUS",
    "HOME_POSITION", "EXTENDED_SYS_STATE", "STATUSTEXT", "CURRENT_MODE",
    # what the stub receives at the companion's setpoint rate (200 vehicles: 4,000 a second)
    "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "COMMAND_LONG",
    "COMMAND_INT",
)
"""What autopilots stream every second or the companion waits on, and what a companion sends
an autopilot every tick; the rest stays generic."""

HOT_ENCODE: tuple[str, ...] = (
    "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT",
    # the stub's streams (a host of 200 stubs packs ~14,000 a second)
    "ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "VFR_HUD", "SYS_STATUS",
    "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED", "COMMAND_ACK", "SYSTEM_TIME", "ALTITUDE",
    "POSITION_TARGET_LOCAL_NED",
)
"""What the companion sends at its setpoint rate and what the stub streams (messages without
arrays or strings: the others keep pymavlink's pack)."""

_HEADER = mavlink2.MAVLink_header
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_new = object.__new__  # the message classes define no __new__: no __init__ runs

Decoder = Callable[[bytes], "MAVLinkMessage | None"]
"""One whole unsigned MAVLink 2 frame of one id (marker, flags, length checked by the caller)
-> its message, or None if its CRC is wrong."""
Encoder = Callable[[MAVLinkMessage, int, int, int], bytes]
"""(message, seq, src_system, src_component) -> its unsigned frame; ``msg.pack``'s state set."""
ValuePacker = Callable[[tuple[Any, ...], int, int, int], bytes]
"""(field values in ``*_encode``'s argument order, seq, src_system, src_component) -> the
unsigned frame ``*_encode(*values).pack(mav)`` gives, without a message object."""


def _compile(src: str, name: str, env: dict[str, Any]) -> Any:
    # Straight-line code per message (as namedtuple and dataclasses generate theirs): one
    # specialised attribute store per field is several times a dict build or a setattr loop.
    exec(compile(src, f"<fastpath {name}>", "exec"), env)  # names are identifiers (checked)
    return env[name]


def _names_ok(cls: type[MAVLinkMessage]) -> bool:
    # Field names become attribute names in generated source: no keyword, nothing else.
    return all(str(n).isidentifier() and not keyword.iskeyword(str(n))
               for n in (*cls.fieldnames, *cls.ordered_fieldnames))


def _header_lines(obj: str, mlen: str, seq: str, sysid: str, compid: str, msg_id: int,
                  compat: str) -> list[str]:
    # MAVLink_header.__init__'s assignments, in its order (instances then share key layout).
    return [f"{obj} = new(Header)", f"{obj}.mlen = {mlen}", f"{obj}.seq = {seq}",
            f"{obj}.srcSystem = {sysid}", f"{obj}.srcComponent = {compid}",
            f"{obj}.msgId = {msg_id}", f"{obj}.incompat_flags = 0",
            f"{obj}.compat_flags = {compat}"]


def _decoder(cls: type[MAVLinkMessage]) -> Decoder | None:
    """``MAVLink.decode`` for an unsigned frame of ``cls``, or None if a field kind is one
    this does not mirror (a lone ``char``)."""
    if not _names_ok(cls):
        return None
    orders, lengths = list(cls.orders), list(cls.lengths)
    codes: list[str] = []  # one struct code per unpacked item, to know which are bytes
    count = ""
    for c in str(cls.unpacker.format).lstrip("<"):
        if c.isdigit():
            count += c
            continue
        codes.extend([c] * (1 if c == "s" else int(count or 1)))
        count = ""
    field_lines: list[str] = []
    for i, name in enumerate(cls.fieldnames):
        order = orders[i]
        tip, n = sum(lengths[:order]), lengths[order]
        if codes[tip] == "s":
            if cls.fieldtypes[i] != "char" or cls.array_lengths[order] == 0:
                return None
            # decode strips trailing NULs; the constructor keeps that as _<name>_raw and
            # the text up to the first NUL as <name>.
            field_lines += [f"r = t[{tip}].rstrip(b'\\x00')", f"m._{name}_raw = r",
                            f"m.{name} = r.split(b'\\x00', 1)[0].decode('ascii', "
                            f"errors='replace')"]
        elif codes[tip] == "c":
            return None
        elif n == 1:
            field_lines.append(f"m.{name} = t[{tip}]")
        else:
            field_lines.append(f"m.{name} = list(t[{tip}:{tip + n}])")
    size = cls.unpacker.size
    body = [
        "n = len(frame)",
        "crc = frame[n - 2] | (frame[n - 1] << 8)",
        "c = crc16(frame[1:n - 2], 0xFFFF)",
        f"if crc != (c >> 8) ^ TABLE[(c ^ {cls.crc_extra}) & 0xFF]:",
        "    return None",
        "mlen = frame[1]",
        f"if mlen >= {size}:",
        "    t = unpack_from(frame, 10)  # payload beyond the message ignored, as pymavlink",
        "else:",
        "    t = unpack(frame[10:n - 2] + ZEROS[mlen:])  # MAVLink 2 trailing-zero truncation",
        *_header_lines("h", "mlen", "frame[4]", "frame[5]", "frame[6]", cls.id, "frame[3]"),
        "b = bytearray(frame)",
        # MAVLink_message.__init__ then the subclass's, in their order; then decode's four.
        "m = new(Cls)",
        "m._header = h", "m._payload = b[6:n - 2]", "m._msgbuf = b", "m._crc = crc",
        "m._fieldnames = FIELDNAMES", "m._type = NAME", "m._signed = False",
        "m._link_id = None", "m._instances = None", "m._instance_field = INSTANCE_FIELD",
        "m._instance_offset = INSTANCE_OFFSET",
        *field_lines,
        "return m",
    ]
    src = "def decode(frame):\n" + "".join(f"    {line}\n" for line in body)
    env = {"new": _new, "Header": _HEADER, "Cls": cls, "crc16": crc16, "TABLE": _CRC_TABLE,
           "unpack_from": cls.unpacker.unpack_from, "unpack": cls.unpacker.unpack,
           "ZEROS": bytes(size), "FIELDNAMES": cls.fieldnames, "NAME": cls.msgname,
           "INSTANCE_FIELD": cls.instance_field, "INSTANCE_OFFSET": cls.instance_offset}
    fn: Decoder = _compile(src, "decode", env)
    return fn


def _packable(cls: type[MAVLinkMessage]) -> bool:
    """A message without arrays or strings (the others keep pymavlink's pack)."""
    return (_names_ok(cls) and sum(cls.lengths) == len(cls.lengths)
            and "char" not in cls.fieldtypes)


def _frame_lines(cls: type[MAVLinkMessage], args: str) -> list[str]:
    """``payload``, ``plen``, ``crc`` and ``frame`` of an unsigned MAVLink 2 frame of ``cls``
    from the field expressions ``args`` (in wire order), as pymavlink's ``_pack`` makes it."""
    return [
        f"payload = pack({args})",
        # _pack strips trailing zeros but keeps one byte.
        "payload = payload.rstrip(b'\\x00') or payload[:1]",
        "plen = len(payload)",
        f"body = pack_header(253, plen, 0, 0, seq, sysid, compid, {cls.id & 0xFFFF}, "
        f"{cls.id >> 16}) + payload",
        "c = crc16(body[1:], 0xFFFF)",
        f"crc = (c >> 8) ^ TABLE[(c ^ {cls.crc_extra}) & 0xFF]",
        "frame = body + pack_crc(crc)",
    ]


def _encoder(cls: type[MAVLinkMessage]) -> Encoder | None:
    """``msg.pack(mav)`` for an unsigned MAVLink 2 link (messages :func:`_packable` takes)."""
    if not _packable(cls):
        return None
    body = [
        *_frame_lines(cls, ", ".join(f"msg.{name}" for name in cls.ordered_fieldnames)),
        "msg._payload = payload",
        *_header_lines("h", "plen", "seq", "sysid", "compid", cls.id, "0"),
        "msg._header = h",
        "msg._msgbuf = bytearray(frame)",
        "msg._crc = crc",
        "return frame",
    ]
    src = "def encode(msg, seq, sysid, compid):\n" + "".join(f"    {line}\n" for line in body)
    env = {"new": _new, "Header": _HEADER, "crc16": crc16, "TABLE": _CRC_TABLE,
           "pack": cls.unpacker.pack, "pack_header": _V2_HEADER.pack, "pack_crc": _CRC.pack}
    fn: Encoder = _compile(src, "encode", env)
    return fn


def _value_packer(cls: type[MAVLinkMessage]) -> ValuePacker | None:
    """:func:`_encoder` from the field values (a stub host streams ~13,000 messages a second:
    the message object and the state ``pack`` leaves on it cost as much as the frame)."""
    if not _packable(cls):
        return None
    names = list(cls.fieldnames)
    # what ``*_encode`` fills in for trailing arguments left out (extensions, HEARTBEAT's
    # mavlink_version)
    encode = getattr(mavlink2.MAVLink, f"{str(cls.msgname).lower()}_encode", cls.__init__)
    defaults = tuple(p.default for p in inspect.signature(encode).parameters.values()
                     if p.default is not inspect.Parameter.empty)
    required = len(names) - len(defaults)
    body = [
        f"if len(values) < {len(names)}:",
        f"    values = values + DEFAULTS[len(values) - {required}:]",
        f"({', '.join(names)},) = values",
        *_frame_lines(cls, ", ".join(cls.ordered_fieldnames)),
        "return frame",
    ]
    src = ("def pack_values(values, seq, sysid, compid):\n"
           + "".join(f"    {line}\n" for line in body))
    env = {"crc16": crc16, "TABLE": _CRC_TABLE, "pack": cls.unpacker.pack,
           "pack_header": _V2_HEADER.pack, "pack_crc": _CRC.pack, "DEFAULTS": defaults}
    fn: ValuePacker = _compile(src, "pack_values", env)
    return fn


def _by_name() -> dict[str, type[MAVLinkMessage]]:
    return {cls.msgname: cls for cls in mavlink2.mavlink_map.values()}


def _table(names: tuple[str, ...], make: Callable[[type[MAVLinkMessage]], Any | None]
           ) -> dict[type[MAVLinkMessage], Any]:
    """Message class -> ``make(cls)`` for the messages ``names`` lists that it can serve."""
    out = {}
    for name, cls in _by_name().items():
        fn = make(cls) if name in names else None
        if fn is not None:
            out[cls] = fn
    return out


DECODERS: dict[int, Decoder] = {int(c.id): f for c, f in _table(HOT_DECODE, _decoder).items()}
"""Message id -> its fast decode."""
ENCODERS: dict[type[MAVLinkMessage], Encoder] = _table(HOT_ENCODE, _encoder)
"""Message class -> its fast unsigned pack."""
VALUE_PACKERS: dict[int, ValuePacker] = {
    int(c.id): f for c, f in _table(HOT_ENCODE, _value_packer).items()}
"""Message id -> its fast unsigned pack from field values."""
