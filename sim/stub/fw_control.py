"""Fixed-wing inner loops of the JSBSim airframe: turn -> roll, roll/pitch attitude -> surfaces,
airspeed and climb -> pitch and throttle. No I/O, no JSBSim: plain functions of the state.

Structure as PX4's fixed-wing controllers have it (and ArduPlane's, which share the shape);
PX4-Autopilot stored copies read through the code search (commits as stored, not the newest):

- course (Guided Course, PX4 >= 1.16): the heading that makes good the course in the wind
  (CourseToAirspeedRefMapper::mapCourseSetpointToHeadingSetpoint), then a lateral
  acceleration ``a = p V sin(e)`` from the error ``e`` between it and the direction of the air
  velocity (ground velocity less the wind), held at ``p V`` beyond 90 degrees, ``p`` 0.8885
  rad/s: src/lib/npfg/AirspeedDirectionController.cpp
  AirspeedDirectionController::controlHeading and its header's ``p_gain_`` (stored copies of
  PX4 main), called from src/modules/fw_lateral_longitudinal_control/
  FwLateralLongitudinalControl.cpp FwLateralLongitudinalControl::Run;
- course (ArduPlane GUIDED, GUIDED_CHANGE_HEADING): the bank ``GUIDED_P e`` (centidegrees per
  radian of course-over-ground error, the ground velocity's direction), clipped to
  ``min(atan(a_max / g), ROLL_LIMIT_DEG)``: ArduPlane/mode_guided.cpp ModeGuided::update
  (g2.guidedHeading, an AC_PID with P 5000, I 0, D 0 by default: Parameters.h);
- coordinated turn: a heading rate ``r`` at true airspeed ``V`` needs the bank
  ``phi = atan(V r / g)``: the lateral acceleration ``a = V r`` as a roll setpoint
  ``atan(a / g)``, clipped to the roll limit, as src/lib/npfg/npfg.cpp NPFG::updateRollSetpoint
  (@0b405868) and ArduPilot libraries/AP_L1_Control/AP_L1_Control.cpp nav_roll_cd do;
- attitude: angle error -> body-rate setpoint by a time constant (``(phi_sp - phi) / tau``,
  FW_R_TC / FW_P_TC), rate error -> surface by P + I + feed-forward on the rate setpoint, the
  feed-forward scaled by ``s = V_trim / V`` and P and I by ``s^2``:
  src/modules/fw_att_control/ecl_roll_controller.cpp ECL_RollController::control_attitude and
  control_bodyrate, ecl_pitch_controller.cpp (@06da6161); the yaw damper's coordinated-turn
  rate ``g tan(phi) / V`` as ecl_yaw_controller.cpp ECL_YawController::control_attitude;
- energy (TECS's split, simplified; src/lib/tecs/TECS.cpp, ArduPilot AP_TECS.cpp): throttle
  from the specific energy rate demand (``V dV + g dh``), pitch from the climb angle
  ``climb / V`` plus an integrator that finds the trim angle of attack, the climb giving way
  below the minimum airspeed (TECS's underspeed handling, blended, not ported).

Gains are per aircraft (``FwGains``); the defaults are tuned for JSBSim's J3Cub (docs/simulation.md,
"JSBSim airframe", gives the step responses). Angles in radians, rates in rad/s, speeds in m/s,
surfaces normalised to [-1, 1], throttle to [0, 1].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.adapters.course_loop import ARDUPLANE_GUIDED_P, PX4_COURSE_GAIN_1_S
from companion.frames import GRAVITY_M_S2, wrap_pi
from sim.stub.params import ParamReader
from sim.stub.px4_params import PX4_ROLL_TC_S


def crab_heading_rad(course_rad: float, airspeed_m_s: float,
                     wind_m_s: tuple[float, float]) -> float:
    """Air-relative heading whose ground track is ``course_rad`` (ENU) in the wind: the
    crosswind component is cancelled, ``V sin(psi - course) = -W . n`` (n: left normal).
    A crosswind stronger than the airspeed is cancelled as far as it goes."""
    cross = -wind_m_s[0] * math.sin(course_rad) + wind_m_s[1] * math.cos(course_rad)
    ratio = min(max(-cross / max(airspeed_m_s, 1e-3), -1.0), 1.0)
    return course_rad + math.asin(ratio)


def px4_course_turn_rate_rad_s(heading_sp_rad: float, heading_rad: float,
                               p_gain_rad_s: float = PX4_COURSE_GAIN_1_S) -> float:
    """PX4's heading -> lateral acceleration law as an ENU heading rate (``a / V``): ``p sin(e)``,
    ``+-p`` beyond 90 degrees of error (the sense of the shorter turn; at exactly 180 degrees
    PX4 turns right, clockwise). Headings ENU, counter-clockwise positive."""
    err = float(wrap_pi(heading_sp_rad - heading_rad))
    if math.cos(err) < 0.0:
        return p_gain_rad_s if math.sin(err) > 0.0 else -p_gain_rad_s
    return p_gain_rad_s * math.sin(err)


def ardupilot_guided_roll_rad(course_sp_rad: float, course_rad: float, guided_p: float,
                              bank_limit_rad: float) -> float:
    """ArduPlane GUIDED's bank for a course error (right wing down positive; ENU courses,
    counter-clockwise positive, so a clockwise error banks right)."""
    err = float(wrap_pi(course_sp_rad - course_rad))
    roll = -math.radians(guided_p / 100.0) * err
    return _clip(roll, -bank_limit_rad, bank_limit_rad)


@dataclass
class CourseLaw:
    """One autopilot's course law with the parameters it reads: the roll limit (FW_R_LIM;
    ArduPlane ROLL_LIMIT_DEG or LIM_ROLL_CD through the personality's view), the roll time
    constant (FW_R_TC; RLL2SRV_TCONST) and ArduPlane's GUIDED_P."""

    autopilot: str
    """"px4" or "ardupilot"."""
    roll_limit_rad: float
    roll_tc_s: float = PX4_ROLL_TC_S
    guided_p: float = ARDUPLANE_GUIDED_P

    @classmethod
    def from_params(cls, autopilot: str, params: ParamReader) -> CourseLaw:
        law = cls(autopilot, 0.0)
        law.read(params)
        return law

    def read(self, params: ParamReader) -> None:
        """The parameters again (whenever one changes)."""
        self.roll_limit_rad = math.radians(params.get("FW_R_LIM"))
        self.roll_tc_s = params.get("FW_R_TC")
        if self.autopilot == "ardupilot":
            self.guided_p = params.get("GUIDED_P")

    def command(self, course_rad: float, *, is_heading: bool, cap_rad_s: float | None,
                airspeed_sp_m_s: float, wind_m_s: tuple[float, float], psi_rad: float,
                air_heading_rad: float, ground_e_m_s: float, ground_n_m_s: float,
                airspeed_m_s: float) -> tuple[float, float | None]:
        """(heading rate, bank or None) for a course (ENU; the yaw for ``is_heading``): PX4's
        heading rate on the wind-corrected heading against the air velocity's direction,
        within ``cap_rad_s``; ArduPlane's bank on the ground course's error, within
        min(atan(cap V / g), the roll limit) (param3's lateral acceleration: cap x V)."""
        if self.autopilot == "ardupilot":
            slow = math.hypot(ground_e_m_s, ground_n_m_s) < 1.0
            current = (psi_rad if is_heading or slow
                       else math.atan2(ground_n_m_s, ground_e_m_s))
            bank_limit = self.roll_limit_rad
            if cap_rad_s is not None:
                bank_limit = min(bank_limit, math.atan(max(cap_rad_s, 0.0) * airspeed_m_s
                                                       / GRAVITY_M_S2))
            return 0.0, ardupilot_guided_roll_rad(course_rad, current, self.guided_p, bank_limit)
        heading_sp = (course_rad if is_heading
                      else crab_heading_rad(course_rad, airspeed_sp_m_s, wind_m_s))
        turn = px4_course_turn_rate_rad_s(heading_sp, air_heading_rad)
        if cap_rad_s is not None:
            turn = min(max(turn, -cap_rad_s), cap_rad_s)
        return turn, None


def _clip(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


@dataclass(frozen=True)
class FwGains:
    """Inner-loop gains of one aircraft (time constants in s)."""

    roll_tc_s: float = PX4_ROLL_TC_S  # FW_R_TC (served: CourseLaw.read)
    roll_rate_p: float = 2.5        # (PX4 FW_RR_P 0.05, FW_RR_I 0.1, FW_RR_FF 0.5: its sim
    roll_rate_i: float = 0.5        # plane's; J3Cub's small ailerons need more)
    roll_rate_ff: float = 0.4
    roll_rate_max_rad_s: float = math.radians(70.0)  # PX4 FW_R_RMAX (fw_att_control_params.c)
    pitch_tc_s: float = 0.4         # PX4 FW_P_TC
    pitch_rate_p: float = 0.6
    pitch_rate_i: float = 0.1
    pitch_rate_ff: float = 0.3
    yaw_damper: float = 1.0         # rudder per rad/s of yaw-rate error (turn coordination)
    pitch_min_rad: float = math.radians(-15.0)
    pitch_max_rad: float = math.radians(20.0)
    climb_to_pitch_p: float = 0.05  # pitch per (m/s) of climb-rate error
    climb_to_pitch_i: float = 0.15  # pitch integrator per (m/s) s of climb-rate error
    throttle_per_load: float = 0.5  # throttle per unit of load factor above 1 (turns)
    throttle_trim: float = 0.53     # J3Cub level at 20 m/s (JSBSim's trim)
    throttle_per_ste: float = 0.1   # throttle per (m/s) of specific-energy-rate demand / g
    throttle_i: float = 0.1
    underspeed_margin_m_s: float = 2.0  # below min airspeed, climb gives way to speed (fully
    # this far below it)
    underspeed_sink_m_s: float = 1.0
    airspeed_tc_s: float = 3.0      # airspeed error -> acceleration demand
    rate_i_max: float = 0.3         # integrators' bound (surface units)


@dataclass
class FwSetpoint:
    """What the outer loops ask this step."""

    airspeed_m_s: float
    turn_rate_rad_s: float
    climb_m_s: float
    airspeed_min_m_s: float = 0.0
    roll_rad: float | None = None
    """A bank asked directly (ArduPlane GUIDED's course law) in place of ``turn_rate_rad_s``."""


@dataclass
class FwAircraftState:
    """What the inner loops read of the aircraft (body rates p, q, r)."""

    airspeed_m_s: float
    roll_rad: float
    pitch_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float
    climb_m_s: float
    accel_m_s2: float = 0.0  # along the flight path
    beta_rad: float = 0.0    # sideslip


@dataclass
class FwSurfaces:
    aileron: float
    elevator: float
    rudder: float
    throttle: float


@dataclass
class FwController:
    """The inner loops of one aircraft with their integrators."""

    gains: FwGains = field(default_factory=FwGains)
    airspeed_trim_m_s: float = 20.0
    _roll_i: float = 0.0
    _pitch_i: float = 0.0
    _climb_i: float = 0.0
    _throttle_i: float = 0.0
    roll_sp_rad: float = 0.0
    pitch_sp_rad: float = 0.0

    def reset(self) -> None:
        self._roll_i = self._pitch_i = self._climb_i = self._throttle_i = 0.0

    def update(self, sp: FwSetpoint, s: FwAircraftState, roll_limit_rad: float,
               dt_s: float) -> FwSurfaces:
        g = self.gains
        v = max(s.airspeed_m_s, 1.0)
        speed_scale = _clip(self.airspeed_trim_m_s / v, 0.5, 2.0)
        scaler = speed_scale * speed_scale
        # lateral: the bank of a coordinated turn at this heading rate (roll right-wing-down
        # positive turns clockwise: an ENU heading rate of -r)
        bank = (math.atan(-v * sp.turn_rate_rad_s / GRAVITY_M_S2) if sp.roll_rad is None
                else sp.roll_rad)
        roll_sp = _clip(bank, -roll_limit_rad, roll_limit_rad)
        self.roll_sp_rad = roll_sp
        # the Euler roll rate as a body rate: minus sin(pitch) x the turn's yaw rate (PX4
        # ECL_RollController::control_attitude's Jacobian), or a steep turn's body roll rate
        # reads as a roll error the integrator then fights
        yaw_rate = GRAVITY_M_S2 * math.tan(s.roll_rad) / v
        p_sp = _clip((roll_sp - s.roll_rad) / g.roll_tc_s - math.sin(s.pitch_rad) * yaw_rate,
                     -g.roll_rate_max_rad_s, g.roll_rate_max_rad_s)
        p_err = p_sp - s.p_rad_s
        self._roll_i = _clip(self._roll_i + g.roll_rate_i * p_err * dt_s * scaler,
                             -g.rate_i_max, g.rate_i_max)
        aileron = (g.roll_rate_p * p_err * scaler + g.roll_rate_ff * p_sp * speed_scale
                   + self._roll_i)
        # rudder: damp the yaw rate away from the coordinated turn's
        r_sp = GRAVITY_M_S2 * math.tan(s.roll_rad) / v * math.cos(s.roll_rad)
        rudder = -g.yaw_damper * (r_sp - s.r_rad_s) * scaler  # JSBSim: + rudder yaws left
        # energy: pitch holds the climb (flight path angle + trim angle integrator)
        # underspeed: speed before height, as PX4's TECS blends its height-rate setpoint by
        # the undersped fraction (src/lib/tecs/TECS.cpp; the blend here is the stub's own):
        # below the min airspeed the climb demand gives way, to a sink at min - margin.
        undersped = _clip((sp.airspeed_min_m_s - s.airspeed_m_s) / g.underspeed_margin_m_s,
                          0.0, 1.0)
        climb_sp = (1.0 - undersped) * sp.climb_m_s - undersped * g.underspeed_sink_m_s
        climb_err = climb_sp - s.climb_m_s
        self._climb_i = _clip(self._climb_i + g.climb_to_pitch_i * climb_err * dt_s,
                              g.pitch_min_rad, g.pitch_max_rad)
        # a bank of phi needs 1/cos(phi) of the lift: more angle of attack (the trim angle in
        # the integrator, scaled) and more power (PX4 FW_T_RLL2THR's load factor term)
        load = 1.0 / max(math.cos(s.roll_rad), 0.5) - 1.0
        pitch_sp = _clip(math.asin(_clip(climb_sp / v, -0.9, 0.9))
                         + g.climb_to_pitch_p * climb_err
                         + self._climb_i * (1.0 + load), g.pitch_min_rad, g.pitch_max_rad)
        self.pitch_sp_rad = pitch_sp
        q_sp = (pitch_sp - s.pitch_rad) / g.pitch_tc_s
        # a banked aircraft pitches up at r sin(phi) to keep its nose on the horizon
        q_sp += r_sp * math.sin(s.roll_rad)
        q_err = q_sp - s.q_rad_s
        self._pitch_i = _clip(self._pitch_i + g.pitch_rate_i * q_err * dt_s * scaler,
                              -g.rate_i_max, g.rate_i_max)
        pitch_out = (g.pitch_rate_p * q_err * scaler + g.pitch_rate_ff * q_sp * speed_scale
                     + self._pitch_i)
        # throttle: specific energy rate demand (V dV/dt + g dh/dt) / g
        accel_sp = (sp.airspeed_m_s - s.airspeed_m_s) / g.airspeed_tc_s
        ste_err = (v * (accel_sp - s.accel_m_s2) + GRAVITY_M_S2 * climb_err) / GRAVITY_M_S2
        ste_sp = (v * accel_sp + GRAVITY_M_S2 * climb_sp) / GRAVITY_M_S2
        throttle = (g.throttle_trim + g.throttle_per_ste * ste_sp + g.throttle_per_load * load
                    + self._throttle_i)
        if 0.0 < throttle < 1.0 or (throttle >= 1.0) == (ste_err < 0.0):  # no wind-up
            self._throttle_i = _clip(self._throttle_i + g.throttle_i * ste_err * dt_s,
                                     -0.5, 0.5)
        return FwSurfaces(aileron=_clip(aileron, -1.0, 1.0),
                          elevator=_clip(-pitch_out, -1.0, 1.0),  # JSBSim: + is nose down
                          rudder=_clip(rudder, -1.0, 1.0),
                          throttle=_clip(throttle, 0.0, 1.0))
