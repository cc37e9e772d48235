"""The autopilot's course loop as the companion models it: how long a commanded course takes to
be flown, so that the course command can lead a course that keeps turning (base.CourseLead).

A fixed-wing autopilot turns a course error into a turn (a heading rate or a bank); on a turn
at a steady rate ``omega`` the course then lags by ``omega T`` with ``T`` the loop's time
constant (1 / its velocity-error constant: the roll loop inside it shapes the transients, not
this steady lag), which the Lyapunov field balances with a range error of about
``r_d omega T`` (docs/autopilots.md, "The course paths' commands"). The time constants, from the
firmware's sources (stored copies read through the code search, commits as stored):

- PX4 Guided Course: lateral acceleration ``p V sin(e)``, i.e. a heading rate ``p sin(e)``
  with ``p`` 0.8885 rad/s, a constant (src/lib/npfg/AirspeedDirectionController.cpp
  AirspeedDirectionController::controlHeading, ``p_gain_`` in its header): ``T = 1 / p``,
  1.13 s.
- ArduPlane GUIDED (GUIDED_CHANGE_HEADING): the bank ``K e`` with ``K`` GUIDED_P centidegrees
  per radian (5000: 50 deg per rad; ArduPlane/mode_guided.cpp ModeGuided::update,
  Parameters.h guidedHeading), so a turn at ``omega`` needs ``e = atan(omega V / g) / K``:
  ``T = V / (g K)``, 3.0 s at 26 m/s (linear in the error: the bank's tangent is taken as the
  bank).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.frames import GRAVITY_M_S2

PX4_COURSE_GAIN_1_S = 0.8885
"""PX4 AirspeedDirectionController ``p_gain_`` (4 pi zeta / T with NPFG's default damping
0.7071 and period 10 s; a constant there, not a parameter)."""
ARDUPLANE_GUIDED_P = 5000.0
"""ArduPlane GUIDED_P default (centidegrees of bank per radian of course error)."""
COURSE_LOOP_PARAMS: dict[str, tuple[str, ...]] = {"px4": (), "ardupilot": ("GUIDED_P",)}
"""What the pre-flight reads of each family for its course loop."""
MIN_BANK_GAIN = 1e-3


@dataclass(frozen=True)
class CourseLoop:
    """One autopilot's course loop: a heading-rate gain (PX4) or a bank gain (ArduPlane)."""

    rate_gain_1_s: float | None = None
    """PX4: heading rate per unit sin(course error) (1/s)."""
    bank_gain: float | None = None
    """ArduPlane: bank (rad) per radian of course error."""

    def time_constant_s(self, airspeed_m_s: float) -> float:
        """The course's lag behind a steady turn (s) at this airspeed."""
        if self.bank_gain is not None:
            return max(airspeed_m_s, 1.0) / (GRAVITY_M_S2 * max(self.bank_gain, MIN_BANK_GAIN))
        return 1.0 / max(self.rate_gain_1_s or PX4_COURSE_GAIN_1_S, MIN_BANK_GAIN)

    def course_error_rad(self, heading_rate_rad_s: float, airspeed_m_s: float) -> float:
        """A bank loop's steady course error for a turn at ``heading_rate_rad_s`` (rad, the
        turn's sense): ``atan(omega V / g) / K`` (not linearised: 0.3 m of range on the
        suite's 02_wind_north). Zero for a heading-rate loop (its lag is led on the heading)."""
        if self.bank_gain is None:
            return 0.0
        bank = math.atan(heading_rate_rad_s * max(airspeed_m_s, 1.0) / GRAVITY_M_S2)
        return bank / max(self.bank_gain, MIN_BANK_GAIN)


PX4_COURSE_LOOP = CourseLoop(rate_gain_1_s=PX4_COURSE_GAIN_1_S)
ARDUPLANE_COURSE_LOOP = CourseLoop(bank_gain=math.radians(ARDUPLANE_GUIDED_P / 100.0))


def default_course_loop(family: str) -> CourseLoop:
    return ARDUPLANE_COURSE_LOOP if family == "ardupilot" else PX4_COURSE_LOOP


def course_loop_from_params(family: str, params: dict[str, float]) -> CourseLoop:
    """The family's loop with the values read at pre-flight (a missing or non-positive value
    keeps the firmware's default)."""
    def read(name: str, default: float) -> float:
        value = params.get(name)
        return value if value is not None and math.isfinite(value) and value > 0 else default

    if family == "ardupilot":
        return CourseLoop(bank_gain=math.radians(read("GUIDED_P", ARDUPLANE_GUIDED_P) / 100.0))
    return PX4_COURSE_LOOP
