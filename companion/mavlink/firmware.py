"""An autopilot's firmware version, as AUTOPILOT_VERSION.flight_sw_version carries it.

Both PX4 (``src/lib/version/version.c``) and ArduPilot (``GCS_MAVLINK::send_autopilot_version``
in ``libraries/GCS_MAVLink/GCS_Common.cpp``) pack it as ``major << 24 | minor << 16 |
patch << 8 | type``, type a FIRMWARE_VERSION_TYPE (0 dev, 64 alpha, 128 beta, 192 rc,
255 official).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

VERSION_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}
OFFICIAL = 255


@dataclass(frozen=True, order=True)
class FirmwareVersion:
    """major.minor.patch (ordered by them, then the release type)."""

    major: int
    minor: int
    patch: int = 0
    type: int = OFFICIAL

    @classmethod
    def from_flight_sw_version(cls, word: int) -> FirmwareVersion:
        word = int(word) & 0xFFFFFFFF
        return cls((word >> 24) & 0xFF, (word >> 16) & 0xFF, (word >> 8) & 0xFF, word & 0xFF)

    @classmethod
    def parse(cls, text: str) -> FirmwareVersion:
        """``"4.6.3"``, ``"1.18"``, ``"v1.18.0"``; ValueError with the reason otherwise."""
        m = re.fullmatch(r"v?(\d{1,3})\.(\d{1,3})(?:\.(\d{1,3}))?", text.strip())
        if m is None:
            raise ValueError(f"firmware version {text!r}: expected MAJOR.MINOR[.PATCH]")
        parts = [int(g) if g is not None else 0 for g in m.groups()]
        if any(p > 255 for p in parts):
            raise ValueError(f"firmware version {text!r}: each part must be 0..255")
        return cls(parts[0], parts[1], parts[2])

    @property
    def word(self) -> int:
        """The flight_sw_version word."""
        return (self.major << 24) | (self.minor << 16) | (self.patch << 8) | self.type

    def at_least(self, major: int, minor: int, patch: int = 0) -> bool:
        return (self.major, self.minor, self.patch) >= (major, minor, patch)

    def __str__(self) -> str:
        kind = "" if self.type == OFFICIAL else f" ({VERSION_TYPES.get(self.type, self.type)})"
        return f"{self.major}.{self.minor}.{self.patch}{kind}"
