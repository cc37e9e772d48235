"""Course, airspeed and altitude commands: PX4 Guided Course and ArduPlane GUIDED.

Both autopilots hold a commanded course over ground, airspeed and altitude without a stream,
so the adapter sends a command only when its value moved (deadband), not more often than a
minimum interval, re-sends each now and then, never re-sends a refused value in a loop, and
sends only while the vehicle is in the control mode. There is no rate channel, so the commanded
course leads the desired one (base.CourseLead) by the autopilot's course-loop lag
(course_loop.CourseLoop, from the parameters read at pre-flight). On stale data the
companion's watchdog commands the hold mode. Messages and parameters: docs/autopilots.md,
"The course paths' commands"; the refusal policy: docs/autopilots.md, "ArduPilot GUIDED
(Copter and Plane)"."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Literal

from companion.adapters.autopilots import ARDUPLANE_GUIDED, PX4_COURSE_FW, AutopilotProfile
from companion.adapters.base import (
    LEAD_MAX_DEG,
    AdapterOutput,
    AirspeedLimits,
    Channels,
    CommandLimiter,
    CommandSpec,
    CourseLead,
    Setpoint,
    StaleAction,
    VehicleContext,
)
from companion.adapters.course_loop import CourseLoop, default_course_loop
from companion.mavlink.dialect import mavlink2
from companion.mavlink.enums import (
    HEADING_TYPE_COURSE_OVER_GROUND,
    SPEED_TYPE_AIRSPEED,
    MavCmd,
    MavResult,
)

FRAME_GLOBAL_AMSL = mavlink2.MAV_FRAME_GLOBAL                       # 0
MIN_LATERAL_ACCEL_M_S2 = 0.05
MAX_AIRSPEED_UNKNOWN_M_S = 40.0
"""Sizes ArduPlane's lateral-acceleration limit when AIRSPEED_MAX could not be read."""

COURSE_CHANNELS = Channels(
    course="course-over-ground command", airspeed="airspeed command (clamped to the limits)",
    altitude="altitude command (AMSL)", rate="none (the autopilot's course loop)",
    proof_of_life="none: commands are held; the companion's watchdog commands hold")


@dataclass
class CourseCommands:
    """Course/airspeed/altitude commands, rate-limited and ACK-checked."""

    name: str
    profile: AutopilotProfile
    turn_rate_max_rad_s: float = 0.2
    channels: Channels = COURSE_CHANNELS
    formulation: Literal["A", "B"] = "A"
    stale_action: StaleAction = "hold-after-timeout"
    pre_stream_s: float | None = 0.0
    message_rates_hz: dict[str, float] = field(default_factory=dict)
    airspeed_limits: AirspeedLimits = field(default_factory=AirspeedLimits)
    course: CommandLimiter = field(
        default_factory=lambda: CommandLimiter(1.0, 0.2, wrap=True))
    """Degrees; at most 5 Hz (a 0.2 rad/s turn moves 11 degrees a second)."""
    airspeed: CommandLimiter = field(default_factory=lambda: CommandLimiter(0.25, 0.5))
    altitude: CommandLimiter = field(default_factory=lambda: CommandLimiter(1.0, 1.0))
    lead: CourseLead = field(default_factory=CourseLead)
    course_loop: CourseLoop | None = None
    """The autopilot's course loop (read at pre-flight; None: the family's defaults): the
    lead's time constant, at the commanded airspeed, every tick."""
    unsupported: set[str] = field(default_factory=set)
    """Channels the autopilot answered UNSUPPORTED: never commanded again."""
    accepted: set[str] = field(default_factory=set)
    """Channels the autopilot accepted a command on (an UNSUPPORTED there is no missing
    channel)."""

    @property
    def ardupilot(self) -> bool:
        return self.profile.family == "ardupilot"

    def output(self, setpoint: Setpoint, ctx: VehicleContext) -> AdapterOutput:
        desired_deg = setpoint.course_deg
        # clamped: ArduPlane/mode_guided.cpp ModeGuided::handle_change_airspeed refuses a value
        # outside AIRSPEED_MIN..MAX (GUIDED_CHANGE_SPEED answers FAILED)
        airspeed = self.airspeed_limits.clamp(setpoint.airspeed_m_s)
        loop = self.course_loop or default_course_loop(self.profile.family)
        lag_s = loop.time_constant_s(airspeed) if math.isfinite(airspeed) else \
            self.lead.time_constant_s
        self.lead.time_constant_s = lag_s
        self.lead.course_error = (None if loop.bank_gain is None
                                  else functools.partial(loop.course_error_rad,
                                                         airspeed_m_s=airspeed))
        # a steady turn at the guidance's rate limit needs omega_max x lag of lead
        self.lead.max_deg = max(LEAD_MAX_DEG, math.degrees(self.turn_rate_max_rad_s * lag_s))
        course_deg = self.lead.setpoint_course_deg(setpoint, ctx.t_s)
        alt_amsl = ctx.origin_alt_amsl_m + setpoint.altitude_m
        record: dict[str, object] = {"course_deg": round(course_deg, 2),
                                     "desired_course_deg": round(desired_deg, 2),
                                     "airspeed_m_s": round(airspeed, 3),
                                     "altitude_amsl_m": (round(alt_amsl, 2)
                                                         if math.isfinite(alt_amsl) else None)}
        if not ctx.in_control_mode:
            record["sent"] = []
            return AdapterOutput(record=record)
        commands: list[CommandSpec] = []
        if "course" not in self.unsupported and self.course.due(course_deg, ctx.t_s):
            # (the deadband compares led courses; the command anticipates its own hold)
            last_s = self.course.last_sent_t_s
            held_deg = self.lead.held_course_deg(
                course_deg, 0.0 if last_s is None else ctx.t_s - last_s)
            self.course.sent(course_deg, ctx.t_s)
            record["held_course_deg"] = round(held_deg, 2)
            commands.append(self._course(held_deg, airspeed))
        if "airspeed" not in self.unsupported and self.airspeed.due(airspeed, ctx.t_s):
            self.airspeed.sent(airspeed, ctx.t_s)
            commands.append(self._airspeed(airspeed))
        if ("altitude" not in self.unsupported and math.isfinite(alt_amsl)
                and self.altitude.due(alt_amsl, ctx.t_s)):
            self.altitude.sent(alt_amsl, ctx.t_s)
            commands.append(self._altitude(alt_amsl))
        record["sent"] = [c.key for c in commands]
        return AdapterOutput(commands=commands, record=record)

    def _course(self, course_deg: float, airspeed_m_s: float) -> CommandSpec:
        accel = 0.0
        if self.ardupilot:
            # ArduPlane caps the turn rate at param3 / (its airspeed when the command comes),
            # which may be well above the airspeed now commanded: size the limit for the
            # fastest the aircraft may fly, so the cap is never below omega_max.
            fastest = max(airspeed_m_s, self.airspeed_limits.max_m_s or 0.0,
                          MAX_AIRSPEED_UNKNOWN_M_S if self.airspeed_limits.max_m_s is None
                          else 0.0)
            accel = max(fastest * self.turn_rate_max_rad_s, MIN_LATERAL_ACCEL_M_S2)
        return CommandSpec("course", MavCmd.GUIDED_CHANGE_HEADING,
                           (HEADING_TYPE_COURSE_OVER_GROUND, course_deg, accel))

    def _airspeed(self, airspeed_m_s: float) -> CommandSpec:
        if self.ardupilot:
            return CommandSpec("airspeed", MavCmd.GUIDED_CHANGE_SPEED,
                               (SPEED_TYPE_AIRSPEED, airspeed_m_s))
        return CommandSpec("airspeed", MavCmd.DO_CHANGE_SPEED,  # param3 -1: throttle unchanged
                           (SPEED_TYPE_AIRSPEED, airspeed_m_s, -1.0))

    def _altitude(self, alt_amsl_m: float) -> CommandSpec:
        if self.ardupilot:
            return CommandSpec("altitude", MavCmd.GUIDED_CHANGE_ALTITUDE,
                               (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt_amsl_m),
                               frame=FRAME_GLOBAL_AMSL)
        return CommandSpec("altitude", MavCmd.DO_CHANGE_ALTITUDE,
                           (alt_amsl_m, float(FRAME_GLOBAL_AMSL)))

    def command_result(self, spec: CommandSpec, result: int | None) -> str | None:
        """The refusal policy (module docstring)."""
        if result is None:  # no ACK: lost on the way there or back, send it again
            self._limiter(spec.key).forget()
            return None
        if result == MavResult.ACCEPTED:
            self.accepted.add(spec.key)
            return None
        if result == MavResult.UNSUPPORTED:
            if spec.key in self.accepted:
                # it took this command before: a late or duplicated ACK (ACKs carry only the
                # command id), not a missing channel; a refusal like the others
                return "UNSUPPORTED after ACCEPTED before: taken as a refusal, channel kept"
            self.unsupported.add(spec.key)
            return f"the autopilot has no {spec.key} command {spec.command}: channel dropped"
        # Refused: keep the limiter's record of the refused value, so that it goes out again
        # only on the channel's next occasion, never in a loop.
        limits = self.airspeed_limits
        if spec.key == "airspeed" and (limits.min_m_s is None or limits.max_m_s is None):
            return ("airspeed limits unknown at pre-flight: the value cannot be clamped; "
                    "sent again only when it changes")
        return None

    def _limiter(self, key: str) -> CommandLimiter:
        return {"course": self.course, "airspeed": self.airspeed,
                "altitude": self.altitude}[key]

    def reset(self) -> None:
        for limiter in (self.course, self.airspeed, self.altitude):
            limiter.forget()


def px4_fw_course(turn_rate_max_rad_s: float = 0.2) -> CourseCommands:
    return CourseCommands("px4-fw-course", PX4_COURSE_FW, turn_rate_max_rad_s)


def ardupilot_plane(turn_rate_max_rad_s: float = 0.2) -> CourseCommands:
    return CourseCommands("ardupilot-plane", ARDUPLANE_GUIDED, turn_rate_max_rad_s)
