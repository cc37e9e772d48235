"""MAVLink parameter values on the wire: PX4's byte-wise and ArduPilot's C-cast encoding.

PARAM_VALUE / PARAM_SET carry every value in a float field; REAL32 travels as itself in both
encodings. Integer parameters differ (https://mavlink.io/en/services/parameter.html):

- ``ParamEncoding.BYTEWISE`` (PX4, and MAVSDK / MAVProxy with a PX4 autopilot): the integer's
  bytes reinterpreted as a float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
- ``ParamEncoding.C_CAST`` (ArduPilot: ``AP_Param::cast_to_float`` on the way out,
  ``set_float`` on the way in): the number itself converted to float, so 9 travels as 9.0
  (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST; integers beyond 2**24 lose precision).

The default everywhere is BYTEWISE (the original PX4-only API). :func:`param_encoding_for`
picks the encoding for a vehicle from AUTOPILOT_VERSION.capabilities and/or HEARTBEAT.autopilot.
"""

from __future__ import annotations

import math
import struct
from enum import Enum

from companion.mavlink.dialect import mavlink2
from companion.mavlink.enums import MavAutopilot, MavParamType

PARAM_ID_LEN = 16

_INT_TYPES = {MavParamType.UINT8: "<B", MavParamType.INT8: "<b", MavParamType.UINT16: "<H",
              MavParamType.INT16: "<h", MavParamType.UINT32: "<I", MavParamType.INT32: "<i"}
_INT_RANGES = {MavParamType.UINT8: (0, 0xFF), MavParamType.INT8: (-0x80, 0x7F),
               MavParamType.UINT16: (0, 0xFFFF), MavParamType.INT16: (-0x8000, 0x7FFF),
               MavParamType.UINT32: (0, 0xFFFFFFFF), MavParamType.INT32: (-0x80000000, 0x7FFFFFFF)}

CAP_PARAM_FLOAT = int(mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)                  # 2
CAP_PARAM_ENCODE_BYTEWISE = int(mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)  # 16
CAP_PARAM_ENCODE_C_CAST = int(mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)  # 131072


class ParamEncoding(Enum):
    """How an integer parameter rides in PARAM_VALUE / PARAM_SET ``param_value``."""

    BYTEWISE = "bytewise"
    """PX4: the integer's bytes reinterpreted as a float."""
    C_CAST = "c_cast"
    """ArduPilot: the integer converted to float (``(float)value``)."""


def param_encoding_for(capabilities: int | None = None,
                       autopilot: int | None = None) -> ParamEncoding:
    """The encoding a vehicle uses, from what it said about itself.

    AUTOPILOT_VERSION.capabilities decides when it carries an encoding bit: ENCODE_BYTEWISE
    wins (PX4 sets it, and older PX4 also set the deprecated PARAM_FLOAT), then ENCODE_C_CAST,
    then the deprecated PARAM_FLOAT alone: ArduPilot 4.5 sets only that one (neither ENCODE
    bit), although it casts. Otherwise HEARTBEAT.autopilot: ARDUPILOTMEGA is C_CAST; anything
    else, or nothing known, BYTEWISE."""
    if capabilities is not None:
        caps = int(capabilities)
        if caps & CAP_PARAM_ENCODE_BYTEWISE:
            return ParamEncoding.BYTEWISE
        if caps & (CAP_PARAM_ENCODE_C_CAST | CAP_PARAM_FLOAT):
            return ParamEncoding.C_CAST
    if autopilot is not None and int(autopilot) == MavAutopilot.ARDUPILOTMEGA:
        return ParamEncoding.C_CAST
    return ParamEncoding.BYTEWISE


def is_signaling_nan_pattern(raw: bytes) -> bool:
    """True for the 4-byte patterns of a signalling NaN, which a Python float cannot carry
    (the float -> double conversion quiets it, changing the bytes)."""
    bits = int.from_bytes(raw, "little")
    return (bits & 0x7F800000) == 0x7F800000 and not bits & 0x00400000 and bool(bits & 0x003FFFFF)


def encode_param_value(value: float, param_type: MavParamType,
                       encoding: ParamEncoding = ParamEncoding.BYTEWISE) -> float:
    """Native value -> the float to put on the wire (integers byte-wise unless ``encoding`` is
    C_CAST).

    BYTEWISE raises ValueError for the few int32 values whose bytes form a signalling NaN
    (-8388607..-4194305 and 2139095041..2143289343): they cannot travel through pymavlink.
    C_CAST raises ValueError for an integer outside its type's range; it returns the float32
    the wire will carry (exact up to 2**24).
    """
    if param_type is MavParamType.REAL32:
        return float(value)
    if encoding is ParamEncoding.C_CAST:
        lo, hi = _INT_RANGES[param_type]
        number = int(value)
        if not lo <= number <= hi:
            raise ValueError(f"int value {value} out of range for {param_type.name}")
        cast: float = struct.unpack("<f", struct.pack("<f", float(number)))[0]
        return cast
    fmt = _INT_TYPES[param_type]
    raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    if is_signaling_nan_pattern(raw):
        raise ValueError(f"int value {value} is not representable in a PX4 bytewise float")
    wire: float = struct.unpack("<f", raw)[0]
    return wire


def decode_param_value(wire: float, param_type: int,
                       encoding: ParamEncoding = ParamEncoding.BYTEWISE) -> float | int:
    """Wire float -> native value (integers byte-wise unless ``encoding`` is C_CAST). Raises
    ValueError for unknown types or non-finite REAL32; with C_CAST also for a non-finite
    integer value or one outside its type's range (a fractional one is rounded to nearest)."""
    try:
        ptype = MavParamType(param_type)
    except ValueError as exc:
        raise ValueError(f"unsupported param type {param_type}") from exc
    if ptype is MavParamType.REAL32:
        if not math.isfinite(wire):
            raise ValueError("non-finite REAL32 parameter value")
        return float(wire)
    if encoding is ParamEncoding.C_CAST:
        if not math.isfinite(wire):
            raise ValueError(f"non-finite {ptype.name} parameter value")
        number = round(wire)
        lo, hi = _INT_RANGES[ptype]
        if not lo <= number <= hi:
            raise ValueError(f"{ptype.name} parameter value {wire!r} out of range")
        return number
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
