"""Airframe models of the stub: what the vehicle does with a navigator demand, in fleet ENU.

- ``unicycle``: the paper's fixed-wing kinematic model (``sim.world.kinematics.UnicycleFleet`` with
  one vehicle). Velocity demand -> airspeed u1 = |v_ground - wind| (clipped), heading rate from
  the yaw-rate demand (clipped), or steered towards a heading. Loiter = the Lyapunov guidance
  field about a centre (radius >= v / omega_max), the same field the companion uses. Course
  demand (fixed-wing command paths): steer the wind-corrected heading that makes the ground
  track the commanded course, at the commanded airspeed; carrot demand: a course towards the
  point, then the loiter once within the loiter radius. Turn rate saturates at omega_max.
  Also flown for ``--airframe fixed-wing``.
- ``multicopter``: first-order lag (time constant ``tau_s``) to a ground-velocity demand and a
  yaw-rate limit; position/loiter demands become velocity by a P gain; hovers in place.

Demands come from the navigator (``sim.stub.vehicle``); units are in the names. No I/O here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple, Protocol

import numpy as np

from companion.frames import GRAVITY_M_S2, wrap_pi
from companion.guidance.lyapunov_field import turn_rate_along_field_rad_s, unit_field
from sim.stub.fw_control import CourseLaw, crab_heading_rad
from sim.stub.params import ParamReader

HEADING_GAIN_1_S = 1.0
"""Heading error -> turn rate (fixed-wing steering)."""
POSITION_GAIN_1_S = 1.0
"""Position error -> velocity demand (multicopter hold and goto)."""
ALTITUDE_GAIN_1_S = 0.5
"""Altitude error -> climb-rate demand."""
LOITER_MARGIN = 1.2
"""Loiter radius over the tightest circle the turn-rate limit allows."""
FIXED_WING_KINDS = ("unicycle", "fixed-wing")
"""Airframes flown by the unicycle model. ``unicycle`` is the paper's model with PX4 velocity
setpoints (the stub's historical behaviour); ``fixed-wing`` is the same model with the real
autopilot's fixed-wing command paths (PX4: position-only offboard, Guided Course; ArduPilot:
Plane GUIDED)."""


class DemandKind(Enum):
    IDLE = "idle"           # on the ground, motors idle
    VELOCITY = "velocity"   # ground velocity (+ optional heading or turn rate)
    POSITION = "position"   # go to and hold / loiter about a point
    COURSE = "course"       # fixed-wing: hold a course over ground (or heading), airspeed, alt
    CARROT = "carrot"       # fixed-wing: fly towards a point, loiter about it once there
    FROZEN = "frozen"       # hold the state exactly (frozen start, disarmed in the air)


class Demand(NamedTuple):
    """What the navigator asks of the airframe this step (fleet ENU, SI). A named tuple: a
    host builds one per vehicle per physics step (a frozen dataclass costs 3x to build)."""

    kind: DemandKind
    east_m_s: float = 0.0
    north_m_s: float = 0.0
    up_m_s: float | None = None          # None: hold altitude ``h_m``
    x_m: float = 0.0
    y_m: float = 0.0
    h_m: float = 0.0
    heading_rad: float | None = None     # ENU heading to steer to
    turn_rate_rad_s: float | None = None  # ENU heading rate (wins over heading_rad)
    speed_m_s: float | None = None       # cruise speed for POSITION / COURSE / CARROT
    course_rad: float | None = None      # COURSE: ENU course over ground (or heading)
    course_is_heading: bool = False      # COURSE: course_rad is the air-relative heading
    turn_rate_max_rad_s: float | None = None  # extra turn-rate limit (e.g. a lateral-accel cap)


class AirframeState(NamedTuple):
    """Ground truth of one vehicle (fleet ENU); a named tuple, as :class:`Demand`."""

    x_m: float
    y_m: float
    h_m: float
    psi_rad: float
    east_m_s: float
    north_m_s: float
    up_m_s: float
    airspeed_m_s: float
    turn_rate_rad_s: float
    on_ground: bool


class Airframe(Protocol):
    """One vehicle's dynamics."""

    kind: str

    def state(self) -> AirframeState: ...

    def step(self, demand: Demand, wind_m_s: tuple[float, float], dt_s: float) -> None: ...

    def loiter_radius_m(self) -> float: ...

    def reset_to(self, x_m: float, y_m: float, h_m: float, psi_rad: float) -> None: ...


McCommand = tuple[float, float, float, float]
"""Multicopter command: east, north, up velocity (m/s), yaw rate (rad/s), clipped."""
UniCommand = tuple[float, float, float, bool]
"""Unicycle command: airspeed, turn rate, climb rate (before the limits), was on the ground."""


def flies_fixed_wing(frame: Airframe) -> bool:
    """Whether the airframe flies as a fixed-wing (the unicycle, the JSBSim aircraft: both
    keep fixed-wing limits), so that the navigator gives it the fixed-wing demands."""
    return isinstance(getattr(frame, "limits", None), UnicycleLimits)


def _finite_or(value: float, fallback: float) -> float:
    return value if math.isfinite(value) else fallback


@dataclass
class UnicycleLimits:
    """Fixed-wing limits, read from the parameters each step (they may change in flight)."""

    airspeed_min_m_s: float = 10.0
    airspeed_max_m_s: float = 30.0
    airspeed_trim_m_s: float = 15.0
    turn_rate_max_rad_s: float = 0.2
    climb_rate_max_m_s: float = 5.0
    loiter_radius_min_m: float = 80.0


class UnicycleAirframe:
    """The paper's unicycle for one vehicle: ``sim.world.kinematics.UnicycleFleet.step``'s
    equations (:func:`integrate_unicycles`, tests/test_stub_host.py holds them equal), its
    state as Python floats (a host reads and writes 200 of them 50 times a second)."""

    kind = "unicycle"

    def __init__(self, x_m: float, y_m: float, h_m: float, psi_rad: float,
                 limits: UnicycleLimits) -> None:
        self.limits = limits
        self._x, self._y, self._h = float(x_m), float(y_m), float(h_m)
        self._psi = float(psi_rad)
        self._airspeed = float(limits.airspeed_trim_m_s)
        self._turn = 0.0
        self._climb = 0.0
        self._on_ground = h_m <= 0.0
        self._wind: tuple[float, float] = (0.0, 0.0)
        self._orbit_sense = 1
        self._state: AirframeState | None = None
        """state() until the next step or reset (read several times per step)."""
        self.course_law: CourseLaw | None = None
        """The firmware's course law for COURSE demands (set for the fixed-wing command
        paths); None: the heading P loop."""
        self.step_s = 0.02
        """The physics step (s): the bank's lag is integrated once per :meth:`command`."""
        self._bank_alpha = 1.0
        """The bank lag's step weight, 1 - exp(-step / roll time constant)."""
        self._course_turn: float | None = None

    def apply_params(self, params: ParamReader) -> None:
        """The course law's parameters, read again whenever a parameter changes."""
        law = self.course_law
        if law is None:
            return
        law.read(params)
        self._bank_alpha = (1.0 - math.exp(-self.step_s / law.roll_tc_s) if law.roll_tc_s > 0.0
                            else 1.0)

    def reset_to(self, x_m: float, y_m: float, h_m: float, psi_rad: float) -> None:
        self._state = None
        self._course_turn = None
        self._x, self._y, self._h, self._psi = float(x_m), float(y_m), float(h_m), float(psi_rad)

    def loiter_radius_m(self) -> float:
        lim = self.limits
        speed = lim.airspeed_trim_m_s + math.hypot(*self._wind)
        tightest = speed / max(lim.turn_rate_max_rad_s, 1e-3)
        return max(lim.loiter_radius_min_m, LOITER_MARGIN * tightest)

    def state(self) -> AirframeState:
        if self._state is not None:
            return self._state
        on_ground = self._on_ground
        airspeed = 0.0 if on_ground else self._airspeed
        psi = self._psi
        wind_e, wind_n = (0.0, 0.0) if on_ground else self._wind
        self._state = AirframeState(
            x_m=self._x, y_m=self._y, h_m=self._h, psi_rad=psi,
            east_m_s=airspeed * math.cos(psi) + wind_e, north_m_s=airspeed * math.sin(psi) + wind_n,
            up_m_s=0.0 if on_ground else self._climb, airspeed_m_s=airspeed,
            turn_rate_rad_s=0.0 if on_ground else self._turn, on_ground=on_ground)
        return self._state

    heading_gain_1_s = HEADING_GAIN_1_S
    """Heading error -> turn rate (an aircraft that banks to turn needs a lower gain)."""

    def _steer(self, heading_rad: float, feedforward_rad_s: float = 0.0) -> float:
        error = float(wrap_pi(heading_rad - self._psi))
        return self.heading_gain_1_s * error + feedforward_rad_s

    def _course_turn_rate(self, demand: Demand, course_rad: float, airspeed_m_s: float,
                          wind_m_s: tuple[float, float]) -> float:
        """The firmware's course law (PX4 Guided Course: a heading rate; ArduPlane GUIDED: a
        bank, as the turn rate it flies) through a first-order lag of the bank's time
        constant (FW_R_TC / RLL2SRV_TCONST): the kinematic model of a banking aircraft."""
        assert self.course_law is not None
        v = max(airspeed_m_s, 1.0)
        psi = self._psi
        turn, roll = self.course_law.command(
            course_rad, is_heading=demand.course_is_heading, cap_rad_s=demand.turn_rate_max_rad_s,
            airspeed_sp_m_s=airspeed_m_s, wind_m_s=wind_m_s, psi_rad=psi, air_heading_rad=psi,
            ground_e_m_s=v * math.cos(psi) + wind_m_s[0],
            ground_n_m_s=v * math.sin(psi) + wind_m_s[1], airspeed_m_s=v)
        if roll is not None:  # (a banked unicycle turns at g tan(roll) / V)
            turn = -GRAVITY_M_S2 * math.tan(roll) / v
        prev = self._turn if self._course_turn is None else self._course_turn
        turn = prev + (turn - prev) * self._bank_alpha
        self._course_turn = turn
        return turn

    def _climb_to(self, h_m: float) -> float:
        return ALTITUDE_GAIN_1_S * (h_m - self._h)

    def step(self, demand: Demand, wind_m_s: tuple[float, float], dt_s: float) -> None:
        command = self.command(demand, wind_m_s)
        if command is not None:
            self.integrate(command, dt_s)

    def command(self, demand: Demand, wind_m_s: tuple[float, float]) -> UniCommand | None:
        """The demand as an (airspeed, turn rate, climb rate) command before the kinematic
        limits; None when the state does not move this step (frozen, on the ground)."""
        self._state = None
        self._wind = (float(wind_m_s[0]), float(wind_m_s[1]))
        if demand.kind is DemandKind.FROZEN:
            return None
        if demand.kind is DemandKind.IDLE:
            self._on_ground = self._h <= 0.0 or self._on_ground
            if self._on_ground:
                self._h = max(0.0, self._h)
                return None
        x, y = self._x, self._y
        lim = self.limits
        wind_e, wind_n = wind_m_s
        if demand.kind is DemandKind.VELOCITY:
            air_e, air_n = demand.east_m_s - wind_e, demand.north_m_s - wind_n
            airspeed = math.hypot(air_e, air_n)
            if demand.turn_rate_rad_s is not None:
                turn = demand.turn_rate_rad_s
            elif demand.heading_rad is not None:
                turn = self._steer(demand.heading_rad)
            elif airspeed > 0.1:
                turn = self._steer(math.atan2(air_n, air_e))
            else:
                turn = 0.0
            climb = (self._climb_to(demand.h_m) if demand.up_m_s is None else demand.up_m_s)
        elif demand.kind is DemandKind.COURSE or (
                demand.kind is DemandKind.CARROT
                and math.hypot(demand.x_m - x, demand.y_m - y)
                > self.loiter_radius_m()):
            # Course over ground held by steering the wind-corrected (crab) heading; the
            # carrot is a course towards the point. Turn rate saturates in the kinematics.
            airspeed = lim.airspeed_trim_m_s if demand.speed_m_s is None else demand.speed_m_s
            airspeed = min(max(airspeed, lim.airspeed_min_m_s), lim.airspeed_max_m_s)
            if demand.kind is DemandKind.CARROT:
                course = math.atan2(demand.y_m - y, demand.x_m - x)
            else:
                course = 0.0 if demand.course_rad is None else demand.course_rad
            if demand.kind is DemandKind.COURSE and self.course_law is not None:
                turn = self._course_turn_rate(demand, course, airspeed, (wind_e, wind_n))
            else:
                self._course_turn = None
                heading = (course if demand.course_is_heading
                           else crab_heading_rad(course, airspeed, (wind_e, wind_n)))
                turn = self._steer(heading)
                if demand.turn_rate_max_rad_s is not None:
                    cap = max(demand.turn_rate_max_rad_s, 0.0)
                    turn = min(max(turn, -cap), cap)
            climb = self._climb_to(demand.h_m) if demand.up_m_s is None else demand.up_m_s
        else:  # POSITION, CARROT within the loiter radius, or IDLE while airborne: loiter
            # about the point on the guidance field
            speed = lim.airspeed_trim_m_s if demand.speed_m_s is None else demand.speed_m_s
            radius = self.loiter_radius_m()
            if demand.kind is DemandKind.IDLE:
                cx, cy, h_target = x, y, 0.0
            else:
                cx, cy, h_target = demand.x_m, demand.y_m, demand.h_m
            rel = np.array([complex(x - cx, y - cy)])
            field = unit_field(rel, radius, self._orbit_sense)[0]
            air = speed * field - complex(wind_e, wind_n)
            airspeed = speed
            if abs(field) < 1e-9:  # at the centre: keep the heading until the field is defined
                turn = 0.0
            else:
                ff = float(turn_rate_along_field_rad_s(abs(rel[0]), radius, speed,
                                                       self._orbit_sense))
                turn = self._steer(math.atan2(air.imag, air.real), ff)
            climb = self._climb_to(h_target) if demand.up_m_s is None else demand.up_m_s
        turn = _finite_or(turn, 0.0)
        climb = _finite_or(climb, 0.0)
        airspeed = _finite_or(airspeed, lim.airspeed_trim_m_s)
        if self._on_ground and climb <= 0.0:
            return None  # stays on the runway
        return (airspeed, turn, climb, self._on_ground)

    def integrate(self, command: UniCommand, dt_s: float) -> None:
        """Advance by ``dt_s`` under a :meth:`command` (a batch of one)."""
        integrate_unicycles([(self, command)], dt_s)

    def touchdown(self, was_on_ground: bool, climb: float) -> None:
        if self._h <= 0.0 and not was_on_ground and climb < 0.0:
            self._h = 0.0  # touchdown
            self._on_ground = True


def integrate_unicycles(batch: list[tuple[UnicycleAirframe, UniCommand]], dt_s: float) -> None:
    """UnicycleFleet.step (sim.world.kinematics) of each vehicle under its command, as one
    numpy batch: each keeps its own limits and wind, and wraps its own heading."""
    frames = [f for f, _ in batch]
    n = len(frames)
    cmd = np.array([c[:3] for _, c in batch], dtype=float)            # (n, 3)
    lim = np.array([(f.limits.airspeed_min_m_s, f.limits.airspeed_max_m_s,
                     f.limits.turn_rate_max_rad_s, f.limits.climb_rate_max_m_s)
                    for f in frames], dtype=float)
    wind = np.array([f._wind for f in frames], dtype=float).reshape(n, 2)
    state = np.array([(f._x, f._y, f._h, f._psi) for f in frames], dtype=float)
    pos, h, psi = state[:, :2], state[:, 2], state[:, 3]
    u1 = np.minimum(np.maximum(cmd[:, 0], lim[:, 0]), lim[:, 1])
    u2 = np.minimum(np.maximum(cmd[:, 1], -lim[:, 2]), lim[:, 2])
    u3 = np.minimum(np.maximum(cmd[:, 2], -lim[:, 3]), lim[:, 3])
    ground = np.column_stack([u1 * np.cos(psi) + wind[:, 0], u1 * np.sin(psi) + wind[:, 1]])
    pos = pos + ground * dt_s
    h = h + u3 * dt_s
    psi = psi + u2 * dt_s
    out = np.abs(psi) > np.pi
    if out.any():  # wrap to (-pi, pi] only when needed, as UnicycleFleet.step
        psi = np.where(out, np.arctan2(np.sin(psi), np.cos(psi)), psi)
    rows = zip(pos.tolist(), h.tolist(), psi.tolist(), u1.tolist(), u2.tolist(), u3.tolist(),
               strict=True)
    for (frame, (_, _, climb, was_on_ground)), ((x, y), z, yaw, a, turn, up) in zip(
            batch, rows, strict=True):
        frame._state = None
        frame._x, frame._y, frame._h, frame._psi = x, y, z, yaw
        frame._airspeed, frame._turn, frame._climb = a, turn, up
        frame._on_ground = False
        frame.touchdown(was_on_ground, climb)


@dataclass
class MulticopterLimits:
    """Multicopter limits (PX4 MPC_* equivalents, SI)."""

    horizontal_speed_max_m_s: float = 12.0
    up_speed_max_m_s: float = 3.0
    down_speed_max_m_s: float = 1.5
    yaw_rate_max_rad_s: float = math.radians(45.0)
    cruise_speed_m_s: float = 5.0
    tau_s: float = 0.3


class MulticopterAirframe:
    """Point mass with a first-order velocity lag and a rate-limited yaw."""

    kind = "multicopter"

    def __init__(self, x_m: float, y_m: float, h_m: float, psi_rad: float,
                 limits: MulticopterLimits) -> None:
        self.limits = limits
        self._pos = [x_m, y_m, h_m]
        self._vel = [0.0, 0.0, 0.0]
        self._psi = psi_rad
        self._turn_rate = 0.0
        self._on_ground = h_m <= 0.0
        self._wind = (0.0, 0.0)
        self._state: AirframeState | None = None
        """state() until the state changes (read several times per step)."""

    def reset_to(self, x_m: float, y_m: float, h_m: float, psi_rad: float) -> None:
        self._state = None
        self._pos = [x_m, y_m, h_m]
        self._psi = psi_rad

    def loiter_radius_m(self) -> float:
        return 0.0

    def state(self) -> AirframeState:
        if self._state is not None:
            return self._state
        ve, vn, vu = self._vel
        self._state = AirframeState(
            x_m=self._pos[0], y_m=self._pos[1], h_m=self._pos[2], psi_rad=self._psi,
            east_m_s=ve, north_m_s=vn, up_m_s=vu,
            airspeed_m_s=math.hypot(ve - self._wind[0], vn - self._wind[1]),
            turn_rate_rad_s=self._turn_rate, on_ground=self._on_ground)
        return self._state

    def step(self, demand: Demand, wind_m_s: tuple[float, float], dt_s: float) -> None:
        command = self.command(demand, wind_m_s)
        if command is not None:
            self.integrate(command, dt_s)

    def command(self, demand: Demand, wind_m_s: tuple[float, float]) -> McCommand | None:
        """The demand as a clipped (east, north, up velocity, yaw rate) command; None when
        the state does not move this step (frozen, parked on the ground)."""
        self._state = None
        self._wind = wind_m_s
        if demand.kind is DemandKind.FROZEN:
            return None
        lim = self.limits
        x, y, h = self._pos
        if demand.kind is DemandKind.IDLE:
            ve_d, vn_d, vu_d = 0.0, 0.0, (0.0 if self._on_ground else -lim.down_speed_max_m_s)
            turn_d = 0.0
        else:
            if demand.kind is DemandKind.VELOCITY:
                ve_d, vn_d = demand.east_m_s, demand.north_m_s
            elif demand.kind is DemandKind.COURSE:
                speed_c = lim.cruise_speed_m_s if demand.speed_m_s is None else demand.speed_m_s
                course_c = 0.0 if demand.course_rad is None else demand.course_rad
                ve_d, vn_d = speed_c * math.cos(course_c), speed_c * math.sin(course_c)
            else:  # POSITION, CARROT
                ve_d = POSITION_GAIN_1_S * (demand.x_m - x)
                vn_d = POSITION_GAIN_1_S * (demand.y_m - y)
                cap = lim.cruise_speed_m_s if demand.speed_m_s is None else demand.speed_m_s
                speed = math.hypot(ve_d, vn_d)
                if speed > cap > 0.0:
                    ve_d, vn_d = ve_d * cap / speed, vn_d * cap / speed
            vu_d = (POSITION_GAIN_1_S * (demand.h_m - h) if demand.up_m_s is None
                    else demand.up_m_s)
            if demand.turn_rate_rad_s is not None:
                turn_d = demand.turn_rate_rad_s
            elif demand.heading_rad is not None:
                turn_d = 2.0 * float(wrap_pi(demand.heading_rad - self._psi))
            else:
                turn_d = 0.0
        speed = math.hypot(ve_d, vn_d)
        if speed > lim.horizontal_speed_max_m_s:
            scale = lim.horizontal_speed_max_m_s / speed
            ve_d, vn_d = ve_d * scale, vn_d * scale
        vu_d = min(max(vu_d, -lim.down_speed_max_m_s), lim.up_speed_max_m_s)
        turn_d = min(max(turn_d, -lim.yaw_rate_max_rad_s), lim.yaw_rate_max_rad_s)
        if self._on_ground:
            if vu_d <= 0.0:  # no sliding on the ground
                self._vel = [0.0, 0.0, 0.0]
                self._turn_rate = 0.0
                return None
            self._on_ground = False
        return (ve_d, vn_d, vu_d, turn_d)

    def lag_alpha(self, dt_s: float) -> float:
        return 1.0 - math.exp(-dt_s / max(self.limits.tau_s, 1e-3))

    def integrate(self, command: McCommand, dt_s: float) -> None:
        """Advance by ``dt_s`` under a :meth:`command` (the first-order lag, Euler)."""
        ve_d, vn_d, vu_d, turn_d = command
        self._state = None
        x, y, h = self._pos
        alpha = self.lag_alpha(dt_s)
        ve, vn, vu = self._vel
        ve += (ve_d - ve) * alpha
        vn += (vn_d - vn) * alpha
        vu += (vu_d - vu) * alpha
        self._vel = [ve, vn, vu]
        self._pos = [x + ve * dt_s, y + vn * dt_s, h + vu * dt_s]
        self._turn_rate = turn_d
        self._psi = float(wrap_pi(self._psi + turn_d * dt_s))
        if self._pos[2] <= 0.0 and vu <= 0.0:
            self._pos[2] = 0.0
            self._vel = [0.0, 0.0, 0.0]
            self._on_ground = True
