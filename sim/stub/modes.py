"""The autopilot-neutral vocabulary of the vehicle core: its flight modes and what a failsafe
can do (each personality maps them to its firmware's)."""

from __future__ import annotations

from enum import Enum


class NavMode(Enum):
    """Autopilot-neutral flight modes of the vehicle core."""

    HOLD = "hold"
    BRAKE = "brake"
    """ArduCopter BRAKE (mode_brake.cpp): stop and hold where it stopped (MAVSDK's hold)."""
    OFFBOARD = "offboard"
    TAKEOFF = "takeoff"
    LAND = "land"
    RETURN = "return"
    MISSION = "mission"
    READY = "ready"
    POSITION = "position"
    ALTITUDE = "altitude"
    MANUAL = "manual"
    STABILIZED = "stabilized"
    ACRO = "acro"
    TERMINATION = "termination"
    GUIDED = "guided"
    """Commands without a stream: PX4 Guided Course (fixed-wing course / speed / altitude) and
    ArduPilot GUIDED (Copter: velocity setpoints with GUID_TIMEOUT, positions, takeoff;
    Plane: GUIDED_CHANGE_HEADING / SPEED / ALTITUDE, else a loiter about the entry point)."""


class FailsafeAction(Enum):
    """What a failsafe (offboard loss, data-link loss, geofence breach) does."""

    HOLD = "hold"
    RETURN = "return"
    LAND = "land"
    DISARM = "disarm"
    TERMINATE = "terminate"
    POSITION = "position"
    """PX4's fallbacks into manual modes (COM_OBL_RC_ACT 0-2): flown without stick input."""
    ALTITUDE = "altitude"
    STABILIZED = "stabilized"
    WARN = "warn"
    """Report only (a STATUSTEXT), no mode change."""
    GUIDED = "guided"
    """ArduPlane's fence return: GUIDED, loitering about home at the return altitude."""
