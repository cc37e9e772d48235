"""The setpoint-adapter interface: one vehicle's guidance output -> what its autopilot takes.

An adapter is pure logic (no I/O, no clock: the mission time comes in). Per tick it turns the
vehicle's :class:`Setpoint` into an :class:`AdapterOutput`: MAVLink messages to stream now
(velocity or position setpoints, the proof of life of offboard paths) and commands to send
with their ACKs checked (course, speed, altitude, which the autopilot then holds without a
stream). Rate limiting of commands lives here too, so the logs and a replay see the same
decisions as the link.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from companion.adapters.autopilots import AutopilotProfile
from companion.mavlink.dialect import MAVLinkMessage
from companion.telemetry import TelemetryState

StaleAction = Literal["stop-stream", "hold-after-timeout"]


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
    altitude_m: float = math.nan
    """The vehicle's desired altitude (fleet frame: metres above the origin's altitude)."""

    @property
    def course_deg(self) -> float:
        """Course over ground, degrees clockwise from north in [0, 360)."""
        return math.degrees(math.atan2(self.east_m_s, self.north_m_s)) % 360.0


@dataclass(frozen=True)
class Channels:
    """What an adapter can command (for the README and the pre-flight report)."""

    course: str
    airspeed: str
    altitude: str
    rate: str
    proof_of_life: str


@dataclass(frozen=True)
class CommandSpec:
    """One command to send with its ACK checked. ``frame`` not None: COMMAND_INT with that
    MAV_FRAME (params 5-7 as x, y, z), else COMMAND_LONG."""

    key: str
    """What it sets (``course``, ``airspeed``, ``altitude``): one in flight per key."""
    command: int
    params: tuple[float, ...]
    frame: int | None = None


@dataclass
class AdapterOutput:
    """What one tick sends for one vehicle."""

    stream: list[MAVLinkMessage] = field(default_factory=list)
    commands: list[CommandSpec] = field(default_factory=list)
    record: dict[str, Any] = field(default_factory=dict)
    """The same in the autopilot's own terms, for the tick log."""


@dataclass(frozen=True)
class VehicleContext:
    """What an adapter may know of its vehicle at a tick."""

    t_s: float
    """Mission time."""
    encoder: Any
    target_system: int
    time_boot_ms: int
    telemetry: TelemetryState
    origin_alt_amsl_m: float
    """AMSL altitude of the fleet frame's origin (the datum of Setpoint.altitude_m)."""
    in_control_mode: bool


@dataclass
class AirspeedLimits:
    """The autopilot's airspeed range as read at pre-flight (None: not known)."""

    min_m_s: float | None = None
    max_m_s: float | None = None

    def clamp(self, airspeed_m_s: float) -> float:
        lo = -math.inf if self.min_m_s is None else self.min_m_s
        hi = math.inf if self.max_m_s is None else self.max_m_s
        return min(max(airspeed_m_s, lo), hi)


class SetpointAdapter(Protocol):
    """Turns a Setpoint into what one autopilot takes, through one command path."""

    name: str
    profile: AutopilotProfile
    channels: Channels
    formulation: Literal["A", "B"]
    """Guidance formulation this path can fly: "B" when it has no airspeed channel."""
    stale_action: StaleAction
    """On stale data: stop the stream (the autopilot's loss failsafe acts), or, for paths
    the autopilot holds without a stream, command the profile's hold mode after a timeout."""
    pre_stream_s: float | None
    """Stream this long before asking for the control mode (None: the config's)."""
    message_rates_hz: dict[str, float]
    """Telemetry this path needs beyond the defaults (message name -> Hz)."""
    airspeed_limits: AirspeedLimits

    def output(self, setpoint: Setpoint, ctx: VehicleContext) -> AdapterOutput: ...

    def command_result(self, spec: CommandSpec, result: int | None) -> str | None:
        """The ACK's MAV_RESULT of a command this adapter asked for (None: no ACK within the
        timeout). A refused value is not re-sent in a loop (refusal policy in
        companion.adapters.course); returns a note for the log, or None."""
        ...

    def reset(self) -> None:
        """Forget what was sent (the mode was left: course, speed and altitude are gone)."""
        ...


@dataclass
class _Sent:
    value: float
    t_s: float


@dataclass
class CommandLimiter:
    """When to re-send a held command: its value moved by more than ``deadband`` and at
    least ``min_interval_s`` passed, or ``refresh_s`` passed (a lost ACK, a reboot).

    Mission seconds; ``wrap`` for angles in degrees (the difference is taken mod 360).
    """

    deadband: float
    min_interval_s: float
    refresh_s: float = 5.0
    wrap: bool = False
    _last: _Sent | None = None

    def due(self, value: float, t_s: float) -> bool:
        last = self._last
        if last is None:
            return True
        age = t_s - last.t_s
        if age < self.min_interval_s:
            return False
        delta = value - last.value
        if self.wrap:
            delta = (delta + 180.0) % 360.0 - 180.0
        return abs(delta) > self.deadband or age >= self.refresh_s

    @property
    def last_sent_t_s(self) -> float | None:
        """When the held value was sent (None: nothing held)."""
        return None if self._last is None else self._last.t_s

    def sent(self, value: float, t_s: float) -> None:
        self._last = _Sent(value, t_s)

    def forget(self) -> None:
        self._last = None


LEAD_MAX_DEG = 10.0
"""The course lead's cap (deg) at least: a sudden swing of the desired course is not
overshot; the course adapter raises it to what a steady turn at the rate limit needs."""


@dataclass
class CourseLead:
    """A course command that leads the desired course by its rate times the autopilot's
    course time constant.

    An autopilot's course loop (PX4's and ArduPlane's L1/NPFG, the stub's P loop) lags a
    course that keeps turning by about rate x time constant; on the orbit that lag is a
    steady heading error, which the Lyapunov field balances with a range error of about
    r_d x lag (24 m for a 1 s loop at the paper's 0.07-0.1 rad/s). The rate is a low-pass
    filtered finite difference of the desired course over the ticks; the lead is capped so
    that a sudden swing (an obstacle's source, the target guard) is not overshot.
    """

    time_constant_s: float = 1.0
    """The autopilot's course time constant (its course loop's lag and its roll's; the
    course adapter sets it each tick from course_loop.CourseLoop), mission s."""
    max_deg: float = LEAD_MAX_DEG
    rate_tau_s: float = 0.2
    """Low-pass time constant of the desired course's rate (mission s)."""
    _prev: tuple[float, float] | None = None
    _rate_deg_s: float = 0.0

    hold_max_s: float = 1.0
    """``held_course_deg``: holds longer than this are not anticipated (a course that hardly
    turns, the refresh)."""
    _led: tuple[float, float, float, float] | None = None
    """``setpoint_course_deg``'s last led heading (ENU deg), airspeed and wind (east, north)."""
    course_error: Callable[[float], float] | None = None
    """Set when the autopilot's loop banks on the ground course's error (ArduPlane GUIDED),
    not on the heading's (PX4's crab heading): the heading's rate (rad/s) -> the steady course
    error its law needs (rad), which is added to the ground course itself (the heading's lead,
    converted through the wind, would carry the crab's own turning: 13 m of range in 8 m/s of
    wind, 02_wind_north)."""
    _heading: tuple[float, float] | None = None
    _heading_rate_deg_s: float = 0.0

    def setpoint_course_deg(self, setpoint: Setpoint, t_s: float) -> float:
        """The course to command for ``setpoint``: its air-relative heading led by the
        heading's rate times the time constant, as the ground course that heading gives at
        the setpoint's airspeed in its wind (the setpoint's ground velocity less its airspeed
        along its heading).

        The autopilot steers the heading that holds the commanded course at the commanded
        airspeed in the wind it knows (the crab angle), and its heading loop is what lags, by
        the heading's rate x time constant. In wind the heading's rate is not the course's
        (the crab changes with the airspeed, 11-29 m/s around the orbit in 8 m/s of wind), so
        a lead by the course's rate overshot there: measured 0.55 deg ahead on average, 2.3 m
        inside the circle (02_wind_north, px4-fw-course); without wind both are the same.
        The lag is the autopilot's course loop and its roll loop in series
        (companion.adapters.course_loop: PX4's heading-rate law, ArduPlane's GUIDED_P bank
        law), which the stub's airframes fly too."""
        wind_e = setpoint.east_m_s - setpoint.airspeed_m_s * math.cos(setpoint.heading_rad)
        wind_n = setpoint.north_m_s - setpoint.airspeed_m_s * math.sin(setpoint.heading_rad)
        if not all(math.isfinite(v) for v in (wind_e, wind_n, setpoint.heading_rad)):
            return self.led_course_deg(setpoint.course_deg, t_s)
        if self.course_error is not None:
            self._led = None
            # (ENU heading rate, counter-clockwise; the compass course falls as it rises)
            rate = self._filtered_heading_rate(math.degrees(setpoint.heading_rad), t_s)
            lead = math.degrees(self.course_error(math.radians(rate)))
            lead = min(max(lead, -self.max_deg), self.max_deg)
            return self.led_course_deg(setpoint.course_deg, t_s, lead_deg=-lead)
        # (ENU heading in degrees, counter-clockwise: the course's rate has the other sign)
        led = self.led_course_deg(math.degrees(setpoint.heading_rad), t_s)
        self._led = (led, setpoint.airspeed_m_s, wind_e, wind_n)
        return self._ground_course_deg(led)

    def _ground_course_deg(self, heading_deg: float) -> float:
        assert self._led is not None
        _, airspeed, wind_e, wind_n = self._led
        h = math.radians(heading_deg)
        east = airspeed * math.cos(h) + wind_e
        north = airspeed * math.sin(h) + wind_n
        return math.degrees(math.atan2(east, north)) % 360.0

    def held_course_deg(self, led_course_deg: float, hold_s: float) -> float:
        """The value to send for a course that the autopilot will hold ``hold_s`` (the time
        between this command and the next, taken as the last one's): the led heading moved on
        by half the hold, so that the held step is on average where the led course is
        (``led_course_deg`` itself when the last lead was not a setpoint's).

        A held command only moves when the led course has left it by the limiter's deadband
        (1 deg at 5 Hz at most: a step every 0.3 s at the orbit's 3.8 deg/s), so without this
        it lags the led course by half a step (0.57 deg); the Lyapunov field balances that
        steady heading error with r_d x 0.01 rad = 3 m outside the circle (measured 3.6 m
        on px4-fw-course and ardupilot-plane, docs/guidance.md section 12.4)."""
        ahead = self._rate_deg_s * min(max(hold_s, 0.0), self.hold_max_s) / 2.0
        ahead = min(max(ahead, -self.max_deg), self.max_deg)
        if self._led is None:
            return (led_course_deg + ahead) % 360.0
        return self._ground_course_deg(self._led[0] + ahead)

    def led_course_deg(self, course_deg: float, t_s: float,
                       lead_deg: float | None = None) -> float:
        """``course_deg`` led by its own rate x the time constant (or by ``lead_deg``); the
        rate is kept for :meth:`held_course_deg`."""
        prev = self._prev
        self._prev = (t_s, course_deg)
        if prev is None or not t_s > prev[0]:
            return course_deg % 360.0
        dt = t_s - prev[0]
        rate = ((course_deg - prev[1] + 180.0) % 360.0 - 180.0) / dt
        self._rate_deg_s += min(dt / self.rate_tau_s, 1.0) * (rate - self._rate_deg_s)
        if lead_deg is None:
            lead_deg = min(max(self._rate_deg_s * self.time_constant_s, -self.max_deg),
                           self.max_deg)
        return (course_deg + lead_deg) % 360.0

    def _filtered_heading_rate(self, heading_deg: float, t_s: float) -> float:
        prev = self._heading
        self._heading = (t_s, heading_deg)
        if prev is None or not t_s > prev[0]:
            return self._heading_rate_deg_s
        dt = t_s - prev[0]
        rate = ((heading_deg - prev[1] + 180.0) % 360.0 - 180.0) / dt
        self._heading_rate_deg_s += min(dt / self.rate_tau_s, 1.0) * (
            rate - self._heading_rate_deg_s)
        return self._heading_rate_deg_s


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)
