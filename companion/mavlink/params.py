"""MAVLink parameter values on the wire, PX4 style.

PARAM_VALUE / PARAM_SET carry every value in a float field. PX4 (and MAVSDK, MAVProxy with a
PX4 autopilot) put integer parameters there *byte-wise* (the int32's four bytes reinterpreted as
a float: MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); REAL32 travels as itself.
"""

from __future__ import annotations

import math
import struct

from companion.mavlink.enums import MavParamType

PARAM_ID_LEN = 16

_INT_TYPES = {MavParamType.UINT8: "<B", MavParamType.INT8: "<b", MavParamType.UINT16: "<H",
              MavParamType.INT16: "<h", MavParamType.UINT32: "<I", MavParamType.INT32: "<i"}


def is_signaling_nan_pattern(raw: bytes) -> bool:
    """True for the 4-byte patterns of a signalling NaN, which a Python float cannot carry
    (the float -> double conversion quiets it, changing the bytes)."""
    bits = int.from_bytes(raw, "little")
    return (bits & 0x7F800000) == 0x7F800000 and not bits & 0x00400000 and bool(bits & 0x003FFFFF)


def encode_param_value(value: float, param_type: MavParamType) -> float:
    """Native value -> the float to put on the wire (integers byte-wise).

    Raises ValueError for the few int32 values whose bytes form a signalling NaN
    (-8388607..-4194305 and 2139095041..2143289343): they cannot travel through pymavlink.
    """
    if param_type is MavParamType.REAL32:
        return float(value)
    fmt = _INT_TYPES[param_type]
    raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    if is_signaling_nan_pattern(raw):
        raise ValueError(f"int value {value} is not representable in a PX4 bytewise float")
    wire: float = struct.unpack("<f", raw)[0]
    return wire


def decode_param_value(wire: float, param_type: int) -> float | int:
    """Wire float -> native value. Raises ValueError for unknown types or non-finite REAL32."""
    try:
        ptype = MavParamType(param_type)
    except ValueError as exc:
        raise ValueError(f"unsupported param type {param_type}") from exc
    if ptype is MavParamType.REAL32:
        if not math.isfinite(wire):
            raise ValueError("non-finite REAL32 parameter value")
        return float(wire)
    raw = struct.pack("<f", wire)
    fmt = _INT_TYPES[ptype]
    value: int = struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0]
    return value


def param_id_to_str(param_id: bytes | str) -> str:
    """PARAM_* param_id (char[16], NUL-padded unless 16 long) -> str; invalid bytes -> ''."""
    raw = param_id.encode("latin-1", "replace") if isinstance(param_id, str) else param_id
    raw = raw.split(b"\x00", 1)[0][:PARAM_ID_LEN]
    try:
        return raw.decode("ascii")
    except UnicodeDecodeError:
        return ""


def param_id_to_bytes(name: str) -> bytes:
    """Parameter name -> param_id bytes (at most 16 ASCII characters)."""
    raw = name.encode("ascii")
    if len(raw) > PARAM_ID_LEN:
        raise ValueError(f"parameter name longer than {PARAM_ID_LEN}: {name!r}")
    return raw
