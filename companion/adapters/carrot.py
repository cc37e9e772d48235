"""PX4 fixed-wing OFFBOARD by a position "carrot" (``px4-fw-offboard``).

A real PX4 fixed-wing ignores velocity setpoints in OFFBOARD and flies to position setpoints,
so the desired course (led by its rate: base.CourseLead) becomes a point
``L = carrot_turn_radii * V / omega_max`` ahead of the aircraft's own LOCAL_POSITION_NED, sent
position-only at the vehicle's desired altitude on every tick. No airspeed channel (formulation
B: guidance.md 8.3) and no rate channel; stale data stops the stream and PX4's COM_OF_LOSS_T
failsafe acts. The mask, the offset and the altitude: mavlink-notes 1.7."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from companion.adapters.autopilots import PX4_OFFBOARD_FW, AutopilotProfile
from companion.adapters.base import (
    AdapterOutput,
    AirspeedLimits,
    Channels,
    CommandSpec,
    CourseLead,
    Setpoint,
    StaleAction,
    VehicleContext,
)

# TYPE_MASK_POSITION: ignore velocity, acceleration, yaw and yaw rate; use x, y, z
# (mavlink-notes 1.7).
from companion.mavlink.enums import AUTOPILOT_COMPID, TYPE_MASK_POSITION, MavFrame

CARROT_CHANNELS = Channels(
    course="position carrot ahead on the course", airspeed="none (cruise FW_AIRSPD_TRIM)",
    altitude="carrot altitude", rate="none (PX4's path controller)",
    proof_of_life="the setpoint stream")


@dataclass
class PositionCarrot:
    """Position setpoint ``carrot_turn_radii`` minimum turn radii ahead on the course."""

    turn_rate_max_rad_s: float = 0.2
    """The aircraft's turn-rate limit (rad/s): R_min = V / omega_max."""
    carrot_turn_radii: float = 2.0
    name: str = "px4-fw-offboard"
    profile: AutopilotProfile = PX4_OFFBOARD_FW
    channels: Channels = CARROT_CHANNELS
    formulation: Literal["A", "B"] = "B"
    stale_action: StaleAction = "stop-stream"
    pre_stream_s: float | None = None
    message_rates_hz: dict[str, float] = field(
        default_factory=lambda: {"LOCAL_POSITION_NED": 25.0})
    airspeed_limits: AirspeedLimits = field(default_factory=AirspeedLimits)
    lead: CourseLead = field(default_factory=CourseLead)

    def carrot_distance_m(self, airspeed_m_s: float) -> float:
        return self.carrot_turn_radii * max(airspeed_m_s, 1.0) / self.turn_rate_max_rad_s

    def output(self, setpoint: Setpoint, ctx: VehicleContext) -> AdapterOutput:
        tel = ctx.telemetry
        if tel.local_ned_m is None or tel.position is None:
            return AdapterOutput(record={"carrot": None, "why": "no LOCAL_POSITION_NED yet"})
        x, y, z = tel.local_ned_m
        speed = tel.airspeed_m_s if tel.airspeed_m_s is not None else setpoint.airspeed_m_s
        dist = self.carrot_distance_m(max(speed, setpoint.airspeed_m_s))
        course_deg = self.lead.led_course_deg(setpoint.course_deg, ctx.t_s)
        course = math.radians(course_deg)  # from north, clockwise
        north = x + dist * math.cos(course)
        east = y + dist * math.sin(course)
        if math.isfinite(setpoint.altitude_m):
            down = z + (tel.position.h_m - setpoint.altitude_m)
        else:
            down = z
        msg = ctx.encoder.set_position_target_local_ned_encode(
            ctx.time_boot_ms & 0xFFFFFFFF, ctx.target_system, AUTOPILOT_COMPID,
            MavFrame.LOCAL_NED, TYPE_MASK_POSITION, north, east, down, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0)
        return AdapterOutput(stream=[msg], record={
            "type_mask": TYPE_MASK_POSITION, "frame": "LOCAL_NED",
            "x_north_m": round(north, 2), "y_east_m": round(east, 2),
            "z_down_m": round(down, 2), "carrot_m": round(dist, 1),
            "course_deg": round(course_deg, 2),
            "desired_course_deg": round(setpoint.course_deg, 2)})

    def command_result(self, spec: CommandSpec, result: int | None) -> str | None:
        return None

    def reset(self) -> None:
        return None
