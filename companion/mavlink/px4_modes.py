"""PX4 flight modes: main/sub mode enums and the packed HEARTBEAT custom_mode word.

``custom_mode = (main_mode << 16) | (sub_mode << 24)`` (PX4 ``px4_custom_mode.h``: a union of
{uint16 reserved, uint8 main_mode, uint8 sub_mode} on little-endian). MAV_CMD_DO_SET_MODE
takes them *unpacked* (param2 = main, param3 = sub); SET_MODE takes the packed word.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class Px4MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE_LEGACY = 8
    SIMPLE = 9
    TERMINATION = 10
    ALTITUDE_CRUISE = 11


class Px4AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO (sub modes of main mode AUTO)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9
    VTOL_TAKEOFF = 10
    EXTERNAL1 = 11
    """11-18: modes registered by ROS 2 apps (PX4 ``px4_custom_mode.h``)."""
    EXTERNAL2 = 12
    EXTERNAL3 = 13
    EXTERNAL4 = 14
    EXTERNAL5 = 15
    EXTERNAL6 = 16
    EXTERNAL7 = 17
    EXTERNAL8 = 18
    GUIDED_COURSE = 19
    """Guided Course (PX4 PR #27156, v1.18; moved to 19 when 11-18 became EXTERNAL1-8)."""


EXTERNAL_SUB_MODES = range(int(Px4AutoSubMode.EXTERNAL1), int(Px4AutoSubMode.EXTERNAL8) + 1)
"""AUTO sub modes PX4 keeps for modes registered by ROS 2 apps (px4_custom_mode.h)."""


def pack_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """(main, sub) -> HEARTBEAT custom_mode word."""
    if not (0 <= main_mode <= 0xFF and 0 <= sub_mode <= 0xFF):
        raise ValueError(f"PX4 main/sub mode out of range: {main_mode}, {sub_mode}")
    return (main_mode << 16) | (sub_mode << 24)


def unpack_custom_mode(custom_mode: int) -> tuple[int, int]:
    """HEARTBEAT custom_mode word -> (main, sub)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


@dataclass(frozen=True)
class Px4Mode:
    """One PX4 mode as (main, sub); sub is 0 outside AUTO (and POSCTL's ORBIT/SLOW)."""

    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        return pack_custom_mode(self.main, self.sub)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode:
        main, sub = unpack_custom_mode(custom_mode)
        return cls(main, sub)

    @property
    def name(self) -> str:
        """PX4/pymavlink-style name: ``OFFBOARD``, ``LOITER`` (AUTO sub modes by sub name)."""
        try:
            main = Px4MainMode(self.main)
        except ValueError:
            return f"MODE({self.main},{self.sub})"
        if main is Px4MainMode.AUTO:
            try:
                return Px4AutoSubMode(self.sub).name
            except ValueError:
                return f"AUTO({self.sub})"
        return main.name


OFFBOARD = Px4Mode(Px4MainMode.OFFBOARD)
HOLD = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
TAKEOFF = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF)
LAND = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND)
RTL = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.RTL)
MISSION = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.MISSION)
READY = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.READY)
POSCTL = Px4Mode(Px4MainMode.POSCTL)
GUIDED_COURSE = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.GUIDED_COURSE)
