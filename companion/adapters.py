"""Setpoint adapters: how one vehicle's guidance output becomes MAVLink for its autopilot.

Autopilot and airframe differences live behind this one interface (architecture: Inside the
companion). The first adapter is PX4 multicopter offboard velocity + yaw rate, which the
kinematic stub's unicycle airframe also takes (it flies airspeed |v - wind| and turns at the
commanded yaw rate). Later adapters: PX4 fixed-wing carrot and Guided Course, ArduPilot GUIDED.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from companion.frames import enu_to_ned, turn_rate_enu_to_yaw_rate_ned
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.enums import MavFrame

AUTOPILOT_COMPID = 1

# POSITION_TARGET_TYPEMASK: a set bit means "ignore". 1479 = ignore position, acceleration and
# yaw; use vx, vy, vz and yaw_rate (mavlink-notes 2.1).
TYPE_MASK_VELOCITY_YAW_RATE = 1479


@dataclass(frozen=True)
class Setpoint:
    """One vehicle's guidance output in the fleet frame (ENU, SI units)."""

    east_m_s: float
    north_m_s: float
    up_m_s: float
    turn_rate_rad_s: float
    """ENU heading rate, counter-clockwise positive."""
    heading_rad: float
    airspeed_m_s: float


class SetpointAdapter(Protocol):
    """Turns a Setpoint into the messages one autopilot takes (empty: send nothing)."""

    name: str

    def messages(self, setpoint: Setpoint, encoder: Any, target_system: int,
                 time_boot_ms: int) -> list[MAVLinkMessage]: ...

    def describe(self, setpoint: Setpoint) -> dict[str, Any]:
        """What would be sent, in the autopilot's own terms (for the logs)."""
        ...


class Px4VelocityYawRate:
    """PX4 offboard SET_POSITION_TARGET_LOCAL_NED, LOCAL_NED, type_mask 1479.

    Channels: NED ground velocity (course and speed), climb rate, yaw rate; proof of life is
    the stream itself (PX4 needs > 2 Hz; COM_OF_LOSS_T ends offboard without it).
    """

    name = "px4-multicopter"

    def messages(self, setpoint: Setpoint, encoder: Any, target_system: int,
                 time_boot_ms: int) -> list[MAVLinkMessage]:
        north, east, down = enu_to_ned(setpoint.east_m_s, setpoint.north_m_s, setpoint.up_m_s)
        yaw_rate = turn_rate_enu_to_yaw_rate_ned(setpoint.turn_rate_rad_s)
        msg = encoder.set_position_target_local_ned_encode(
            time_boot_ms & 0xFFFFFFFF, target_system, AUTOPILOT_COMPID, MavFrame.LOCAL_NED,
            TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0, north, east, down, 0.0, 0.0, 0.0,
            0.0, yaw_rate)
        return [msg]

    def describe(self, setpoint: Setpoint) -> dict[str, Any]:
        north, east, down = enu_to_ned(setpoint.east_m_s, setpoint.north_m_s, setpoint.up_m_s)
        return {"type_mask": TYPE_MASK_VELOCITY_YAW_RATE, "frame": "LOCAL_NED",
                "vx_north_m_s": round(north, 4), "vy_east_m_s": round(east, 4),
                "vz_down_m_s": round(down, 4),
                "yaw_rate_rad_s": round(turn_rate_enu_to_yaw_rate_ned(
                    setpoint.turn_rate_rad_s), 6)}


ADAPTERS: dict[str, type[Px4VelocityYawRate]] = {Px4VelocityYawRate.name: Px4VelocityYawRate}


def make_adapter(name: str) -> SetpointAdapter:
    try:
        return ADAPTERS[name]()
    except KeyError:
        raise ValueError(f"unknown setpoint adapter {name!r} "
                         f"(known: {', '.join(sorted(ADAPTERS))})") from None
