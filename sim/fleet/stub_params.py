"""A stub's start parameters: the scenario's airframe limits in that personality's own
parameter names and units (``stub_params``), the failsafe settings an operator of a
companion-only fleet makes, and the autopilot's own fence over the mission area
(``fence_params``)."""

from __future__ import annotations

import math

from sim.fleet.errors import LaunchError
from sim.stub.ardupilot_params import plane_airspeed_param_names
from sim.stub.build import make_personality
from sim.stub.params import ParamSpec
from sim.world.scenario import Scenario, VehicleSpec


def _cm(value_m: float) -> float:
    return float(round(value_m * 100.0))


PX4_FLEET_PARAMS = (("COM_OBL_RC_ACT", 5.0),)
"""What an operator of a companion-only PX4 fleet sets (no RC): offboard loss -> Hold instead
of PX4's shipped 0 Position, a stick mode nobody flies (the pre-flight warns about 0-2)."""


def stub_params(autopilot: str, airframe: str, v: VehicleSpec, scn: Scenario,
                firmware: str | None = None) -> tuple[tuple[str, float], ...]:
    """The scenario's airframe limits as the stub personality's start parameters (its names
    in that firmware release, None: the stub's default; its units), and the failsafe settings
    an operator would make (``PX4_FLEET_PARAMS``). Fixed-wing cruise is the guidance's field
    speed, as the simulator starts."""
    lim = v.limits
    field_speed = float(scn.guidance.field_speed_m_s)
    climb = float(lim.climb_rate_max_m_s)
    if autopilot == "px4" and airframe in ("unicycle", "fixed-wing"):
        return (*PX4_FLEET_PARAMS, ("FW_AIRSPD_MIN", float(lim.airspeed_min_m_s)),
                ("FW_AIRSPD_MAX", float(lim.airspeed_max_m_s)),
                ("FW_AIRSPD_TRIM", field_speed),
                ("SIM_FW_TURN_RMAX", float(lim.turn_rate_max_rad_s)),
                ("FW_T_CLMB_MAX", climb))
    # A multicopter follows the velocity setpoint itself: allow every ground speed the
    # guidance can ask for (its airspeed bound plus the wind).
    top = max(lim.airspeed_max_m_s, scn.guidance.airspeed_max_m_s) + math.hypot(*scn.wind_m_s)
    if autopilot == "px4" and airframe == "multicopter":
        return (*PX4_FLEET_PARAMS, ("MPC_XY_VEL_MAX", float(top)),
                ("MPC_XY_CRUISE", field_speed),
                ("MPC_Z_VEL_MAX_UP", climb),
                ("MPC_Z_VEL_MAX_DN", climb),
                ("MPC_YAWRAUTO_MAX", math.degrees(lim.turn_rate_max_rad_s)))  # deg/s
    if autopilot == "ardupilot" and airframe == "fixed-wing":
        lo_name, hi_name, cruise_name = plane_airspeed_param_names(
            make_personality(autopilot, airframe, firmware).firmware)
        # the min/max are whole m/s (AP_Int16): rounded inwards, so that the autopilot never
        # allows an airspeed the airframe cannot fly. Cruise: m/s, or cm/s before 4.5.
        cruise = _cm(field_speed) if cruise_name == "TRIM_ARSPD_CM" else field_speed
        return ((lo_name, float(math.ceil(lim.airspeed_min_m_s - 1e-9))),
                (hi_name, float(math.floor(lim.airspeed_max_m_s + 1e-9))),
                (cruise_name, cruise),
                ("SIM_FW_TURN_RMAX", float(lim.turn_rate_max_rad_s)),  # rad/s
                ("TECS_CLMB_MAX", climb))                              # m/s
    if autopilot == "ardupilot" and airframe == "multicopter":
        # ArduCopter caps GUIDED velocity targets by no parameter (lean angle and drag do):
        # the stub's SIM_MC_VEL_MAX stands in for that airframe limit.
        return (("SIM_MC_VEL_MAX", float(top)),       # m/s
                ("WPNAV_SPEED", _cm(field_speed)),    # cm/s: the stub's cruise speed
                ("WPNAV_SPEED_UP", _cm(climb)),       # cm/s
                ("WPNAV_SPEED_DN", _cm(climb)))       # cm/s
    raise LaunchError(f"no stub personality {autopilot}/{airframe}")


FENCE_AREA_MARGIN_M = 500.0
"""How far the launcher's fence reaches beyond the mission area (the target's track over the
scenario's duration plus the standoff radius): the approach's detours and loiter turns."""
FENCE_CEILING_MARGIN_M = 50.0
"""The max-altitude fence above the highest altitude the vehicle is given."""
FENCE_SAMPLE_S = 1.0
FENCE_RADIUS_MAX_M = 10000.0
"""The largest circle either firmware takes (PX4 GF_MAX_HOR_DIST, ArduPilot FENCE_RADIUS)."""


def fence_radius_m(v: VehicleSpec, scn: Scenario, mission_s: float | None = None) -> float:
    """A circle about the vehicle's home (its start) covering the whole mission area: the
    target's track over the scenario's duration, or ``mission_s`` when the run is longer.
    At most FENCE_RADIUS_MAX_M: a mission reaching further is ended there by the fence."""
    far = 0.0
    duration = max(scn.duration_s, mission_s or 0.0)
    steps = max(1, math.ceil(duration / FENCE_SAMPLE_S))
    for k in range(steps + 1):
        t = scn.target.state_at(k * duration / steps)
        far = max(far, math.hypot(t.x_m - v.start_x_m, t.y_m - v.start_y_m))
    return min(math.ceil(far + float(scn.guidance.standoff_radius_m) + FENCE_AREA_MARGIN_M),
               FENCE_RADIUS_MAX_M)


def fence_params(autopilot: str, v: VehicleSpec, scn: Scenario, mission_s: float | None = None
                 ) -> tuple[tuple[str, float], ...]:
    """The autopilot's own fence, set as an operator would before flying the mission: a
    circle about home over the mission area and a ceiling, breach action Return (PX4
    GF_ACTION 3) / RTL (ArduPilot FENCE_ACTION 1, FENCE_TYPE 3 = max altitude + circle). On a
    course path it is what ends the flight if the companion dies (companion.fleet.preflight)."""
    radius = float(fence_radius_m(v, scn, mission_s))
    ceiling = float(math.ceil(max(v.altitude_m, v.start_h_m) + FENCE_CEILING_MARGIN_M))
    if autopilot == "px4":
        return (("GF_ACTION", 3.0), ("GF_MAX_HOR_DIST", radius), ("GF_MAX_VER_DIST", ceiling))
    return (("FENCE_ENABLE", 1.0), ("FENCE_TYPE", 3.0), ("FENCE_ACTION", 1.0),
            ("FENCE_RADIUS", radius), ("FENCE_ALT_MAX", ceiling))


def stub_param_specs(autopilot: str, airframe: str, sysid: int,
                      firmware: str | None = None) -> dict[str, ParamSpec]:
    personality = make_personality(autopilot, airframe, firmware)
    return {s.name: s for s in personality.param_specs(airframe, sysid)}
