"""Velocity + yaw-rate setpoints: PX4 multicopter OFFBOARD and ArduCopter GUIDED.

Both take SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED with type_mask 1479 (ignore
position, acceleration and yaw; use vx, vy, vz and yaw_rate: mavlink-notes 2.1, 2.4). The
kinematic stub's unicycle airframe takes the same stream (it flies airspeed |v - W| and turns
at the commanded yaw rate).

Channels: NED ground velocity (course and speed, so the full guidance, formulation A), climb
rate, yaw rate. Proof of life is the stream itself, sent every guidance tick:

* PX4 needs > 2 Hz; without it COM_OF_LOSS_T ends OFFBOARD (its failsafe then acts);
* ArduCopter stops (velocity 0, altitude held, still GUIDED) after GUID_TIMEOUT (3 s default)
  without a new target. At the 20 Hz default loop the companion re-sends every 0.05 s, 60
  times inside the timeout; the pre-flight check warns when the loop period is not well
  inside it. On stale data the companion sends nothing, so that timeout is the failsafe.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from companion.adapters.autopilots import ARDUCOPTER_GUIDED, PX4_OFFBOARD_MC, AutopilotProfile
from companion.adapters.base import (
    AdapterOutput,
    AirspeedLimits,
    Channels,
    CommandSpec,
    Setpoint,
    StaleAction,
    VehicleContext,
)
from companion.frames import enu_to_ned, turn_rate_enu_to_yaw_rate_ned

# POSITION_TARGET_TYPEMASK: a set bit means "ignore". TYPE_MASK_VELOCITY_YAW_RATE (1479) =
# ignore position, acceleration and yaw; use vx, vy, vz and yaw_rate (mavlink-notes 2.1).
from companion.mavlink.enums import AUTOPILOT_COMPID, TYPE_MASK_VELOCITY_YAW_RATE, MavFrame

VELOCITY_CHANNELS = Channels(
    course="ground velocity (NED vx, vy)", airspeed="implied by the ground velocity",
    altitude="climb rate (vz)", rate="yaw rate", proof_of_life="the setpoint stream")


@dataclass
class VelocityYawRate:
    """SET_POSITION_TARGET_LOCAL_NED, LOCAL_NED, type_mask 1479, every tick."""

    name: str = "px4-multicopter"
    profile: AutopilotProfile = PX4_OFFBOARD_MC
    channels: Channels = VELOCITY_CHANNELS
    formulation: Literal["A", "B"] = "A"
    stale_action: StaleAction = "stop-stream"
    pre_stream_s: float | None = None
    message_rates_hz: dict[str, float] = field(default_factory=dict)
    airspeed_limits: AirspeedLimits = field(default_factory=AirspeedLimits)

    def output(self, setpoint: Setpoint, ctx: VehicleContext) -> AdapterOutput:
        north, east, down = enu_to_ned(setpoint.east_m_s, setpoint.north_m_s, setpoint.up_m_s)
        yaw_rate = turn_rate_enu_to_yaw_rate_ned(setpoint.turn_rate_rad_s)
        msg = ctx.encoder.set_position_target_local_ned_encode(
            ctx.time_boot_ms & 0xFFFFFFFF, ctx.target_system, AUTOPILOT_COMPID,
            MavFrame.LOCAL_NED, TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0, north, east, down,
            0.0, 0.0, 0.0, 0.0, yaw_rate)
        return AdapterOutput(stream=[msg], record={
            "type_mask": TYPE_MASK_VELOCITY_YAW_RATE, "frame": "LOCAL_NED",
            "vx_north_m_s": round(north, 4), "vy_east_m_s": round(east, 4),
            "vz_down_m_s": round(down, 4), "yaw_rate_rad_s": round(yaw_rate, 6)})

    def command_result(self, spec: CommandSpec, result: int | None) -> str | None:
        return None

    def reset(self) -> None:
        return None


def px4_multicopter() -> VelocityYawRate:
    return VelocityYawRate()


def ardupilot_copter() -> VelocityYawRate:
    return VelocityYawRate(name="ardupilot-copter", profile=ARDUCOPTER_GUIDED,
                           pre_stream_s=0.0)
