"""A JSBSim aircraft as a stub airframe (``sim stub --airframe jsbsim --model NAME``).

The FDM is stepped at its own rate (``FDM_RATE_HZ`` or faster: a whole number of FDM steps per
stub physics step) in mission time. The navigator's demand becomes an (airspeed, heading rate,
climb rate) setpoint by the same outer logic as the kinematic fixed-wing
(:meth:`UnicycleAirframe.command`: carrot, loiter on the guidance field), except a COURSE
demand (PX4 Guided Course, ArduPlane GUIDED), which the personality's own course law turns
into a heading rate or a bank; then the inner loops of :mod:`sim.stub.fw_control` turn it
into surface and throttle commands. After initialisation JSBSim is driven only through its
flight-control inputs (``FCS_INPUTS``): every property write goes through
:class:`_GuardedFdm`, which records the writes made in flight (tests/test_jsbsim_airframe.py
asserts they are FCS inputs only).

Frames: JSBSim flies in geodetic coordinates; the fleet frame is ENU metres about the stub's
geodetic origin (the terrain elevation is the origin's altitude, so h = 0 is the ground).
Heading ENU = pi/2 - JSBSim's true heading (NED). ``jsbsim`` is an optional dependency
(``pip install .[jsbsim]``): this module imports it when an aircraft is built.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from companion.config.geo import GeoOrigin
from companion.frames import wrap_pi
from sim.stub.airframes import (
    AirframeState,
    Demand,
    DemandKind,
    UnicycleAirframe,
    UnicycleLimits,
)
from sim.stub.fw_control import CourseLaw, FwAircraftState, FwController, FwGains, FwSetpoint
from sim.stub.params import ParamReader

FT_M = 0.3048
KT_M_S = 0.514444
FDM_RATE_HZ = 120.0
"""The FDM's rate at least (JSBSim's aircraft are validated at 120 Hz)."""
DEFAULT_MODEL = "J3Cub"
FCS_INPUTS = frozenset({"fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm",
                        "fcs/rudder-cmd-norm", "fcs/throttle-cmd-norm"})
"""The only properties written once the aircraft flies."""
ON_GROUND_M = 0.3
HEADING_GAIN_1_S = 0.65
"""Heading error -> heading-rate demand on carrot and loiter demands (COURSE demands fly the
personality's course law, fw_control.CourseLaw); the kinematic model's 1/s rings against the
bank's lag, 0.5 lags a circle by ~10 deg (measured with scripts/jsbsim_steps.py when course
steps went through this loop)."""
TRIMMED_CONTROLS = ("fcs/throttle-cmd-norm", "fcs/elevator-cmd-norm", "fcs/pitch-trim-cmd-norm",
                    "fcs/aileron-cmd-norm", "fcs/rudder-cmd-norm")
"""The controls JSBSim's trim sets (kept when the aircraft is restarted in the wind)."""
PREFERRED_MODELS = ("J3Cub", "c172p", "c172x", "c310", "f16")


@dataclass(frozen=True)
class AircraftSpec:
    """What the stub serves for one JSBSim aircraft over the autopilot's defaults (as the
    aircraft's airframe file would set them: PX4's 10/15/20 m/s are below a Cub's stall), and
    what its stall speed is computed from."""

    airspeed_min_m_s: float
    airspeed_cruise_m_s: float
    airspeed_max_m_s: float
    climb_max_m_s: float
    """FW_T_CLMB_MAX / TECS_CLMB_MAX: what its power allows (the autopilots' 5 m/s is not)."""
    cl_max: float
    """Maximum lift coefficient of its lift table (aero/force/Lift_alpha)."""

    def limits(self, turn_rate_max_rad_s: float = 0.2) -> UnicycleLimits:
        return UnicycleLimits(airspeed_min_m_s=self.airspeed_min_m_s,
                              airspeed_max_m_s=self.airspeed_max_m_s,
                              airspeed_trim_m_s=self.airspeed_cruise_m_s,
                              turn_rate_max_rad_s=turn_rate_max_rad_s,
                              climb_rate_max_m_s=self.climb_max_m_s)


AIRCRAFT: dict[str, AircraftSpec] = {
    # J3Cub: stall 16.6 m/s TAS at the default origin's 488 m + 100 m (stall_speed_m_s: W 902
    # lbf, S 178.5 ft^2, CLmax 1.62 of J3Cub.xml's lift table at Re 1.67e6); min = 1.3 x stall,
    # max about a Cub's 75 mph cruise (JSBSim's J3Cub trims level at 35 m/s on 0.67 throttle)
    "J3Cub": AircraftSpec(22.0, 26.0, 34.0, climb_max_m_s=2.0, cl_max=1.62),
}
"""The aircraft the stub flies (others the jsbsim package ships are refused)."""


def _jsbsim() -> Any:
    try:
        import jsbsim  # noqa: PLC0415 (an optional dependency)
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ValueError("--airframe jsbsim needs the jsbsim package: "
                         "pip install '.[jsbsim]'") from exc
    module: Any = jsbsim
    module.FGJSBBase().debug_lvl = 0  # no start-up banner on stdout (the ready line's)
    return module


def shipped_models() -> list[str]:
    """The aircraft the installed ``jsbsim`` package ships (folder names)."""
    root = os.path.join(os.path.dirname(_jsbsim().__file__), "aircraft")
    return sorted(d for d in os.listdir(root)
                  if os.path.isfile(os.path.join(root, d, f"{d}.xml")))


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """JSBSim's C++ prints (trim reports) kept off file descriptor 1: the stub's ready line."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


TURBULENCE = {"light": (15.0, 3), "moderate": (30.0, 4), "severe": (45.0, 6)}
"""Severity -> (wind speed at 20 ft, kt; JSBSim's probability-of-exceedance row): MIL-F-8785C's
low-altitude W20 of 15 / 30 / 45 kt and its 1e-2 / 1e-3 / 1e-5 rows (JSBSim FGWinds, turbulence
type ttMilspec)."""
TURB_MILSPEC = 3
KT_FPS = 1.687810


def parse_turbulence(text: str) -> tuple[str, int]:
    """``SEVERITY[:SEED]`` -> (severity, seed); ValueError naming what is wrong."""
    severity, _, seed = text.partition(":")
    if severity not in TURBULENCE:
        raise ValueError(f"severity {severity!r}: one of {', '.join(TURBULENCE)}")
    try:
        value = int(seed) if seed else 0
    except ValueError:
        raise ValueError(f"seed {seed!r}: a whole number") from None
    if not 0 <= value < 2**31:
        raise ValueError(f"seed {value}: must be 0..2^31-1")
    return severity, value


def check_jsbsim(model: str, start_h_m: float) -> None:
    """Refuse, before any socket opens, what :class:`JsbsimAirframe` cannot fly: jsbsim not
    installed, an aircraft it does not ship, a start on the ground."""
    models = shipped_models()
    if model not in models:
        raise ValueError(f"--model {model}: not an aircraft the jsbsim package ships "
                         f"(e.g. {', '.join(m for m in models if m in PREFERRED_MODELS)})")
    if model not in AIRCRAFT:
        raise ValueError(f"--model {model}: no airspeeds and climb limit for it yet (flown: "
                         f"{', '.join(AIRCRAFT)}; the autopilot's defaults would "
                         "stall or overspeed another aircraft)")
    if start_h_m <= ON_GROUND_M:
        raise ValueError(f"--airframe jsbsim: start altitude {start_h_m:g} m; it starts in the "
                         "air (--start X,Y,H,PSI with H > 0): no runway take-off is modelled")


class _GuardedFdm:
    """The FDM's property access; records every write made after :meth:`start_flight`."""

    def __init__(self, fdm: Any) -> None:
        self.fdm = fdm
        self.flying = False
        self.writes_in_flight: set[str] = set()

    def __getitem__(self, name: str) -> float:
        return float(self.fdm[name])

    def __setitem__(self, name: str, value: float) -> None:
        if self.flying:
            self.writes_in_flight.add(name)
        self.fdm[name] = value

    def start_flight(self) -> None:
        self.flying = True


class JsbsimAirframe:
    """One JSBSim aircraft; state and demands in the fleet frame (see the module docstring)."""

    kind = "jsbsim"

    def __init__(self, x_m: float, y_m: float, h_m: float, psi_rad: float,
                 limits: UnicycleLimits, origin: GeoOrigin, *, model: str = DEFAULT_MODEL,
                 step_s: float = 0.02, wind_m_s: tuple[float, float] = (0.0, 0.0),
                 gains: FwGains | None = None, turbulence: tuple[str, int] | None = None,
                 course_law: CourseLaw | None = None) -> None:
        if h_m <= ON_GROUND_M:
            raise ValueError("--airframe jsbsim starts in the air (start altitude > 0): "
                             "the stub has no runway take-off for it")
        jsbsim = _jsbsim()
        self.limits = limits
        self.origin = origin
        self.model = model
        self.substeps = max(1, math.ceil(step_s * FDM_RATE_HZ - 1e-9))
        self.step_s = step_s
        fdm = jsbsim.FGFDMExec(None)
        fdm.set_debug_level(0)
        if not fdm.load_model(model):
            raise ValueError(f"--model {model}: JSBSim could not load it "
                             f"(shipped: {', '.join(shipped_models())})")
        fdm.set_dt(step_s / self.substeps)
        self._fdm = _GuardedFdm(fdm)
        f = self._fdm
        lat, lon, alt = origin.to_geodetic(x_m, y_m, h_m)
        f["ic/lat-geod-deg"] = lat
        f["ic/long-gc-deg"] = lon
        f["ic/terrain-elevation-ft"] = origin.alt_m / FT_M
        f["ic/h-sl-ft"] = alt / FT_M
        f["ic/psi-true-deg"] = math.degrees(math.pi / 2 - psi_rad) % 360.0
        f["ic/vt-kts"] = limits.airspeed_trim_m_s / KT_M_S
        if turbulence is not None:
            w20_kt, row = TURBULENCE[turbulence[0]]
            f["simulation/randomseed"] = turbulence[1]
            f["atmosphere/turb-type"] = TURB_MILSPEC
            f["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w20_kt * KT_FPS
            f["atmosphere/turbulence/milspec/severity"] = row
        if not fdm.run_ic():
            raise ValueError(f"--model {model}: JSBSim's initial conditions failed")
        f["propulsion/set-running"] = -1
        try:
            with _quiet_stdout():
                f["simulation/do_simple_trim"] = 1  # level flight at the cruise airspeed
        except RuntimeError as exc:
            raise ValueError(f"--model {model}: JSBSim cannot trim it for level flight at "
                             f"{limits.airspeed_trim_m_s:g} m/s ({exc})") from None
        if wind_m_s != (0.0, 0.0):
            self._start_in_wind(psi_rad, wind_m_s)
        self.controller = FwController(gains or FwGains(),
                                       airspeed_trim_m_s=limits.airspeed_trim_m_s)
        self.course_law = course_law or CourseLaw("px4", math.radians(45.0),
                                                  self.controller.gains.roll_tc_s)
        """The personality's course law and roll limit (:meth:`apply_params`)."""
        self._guide = UnicycleAirframe(x_m, y_m, h_m, psi_rad, limits)
        self._guide._on_ground = False
        self._guide.heading_gain_1_s = HEADING_GAIN_1_S
        self._last_vt_m_s = f["velocities/vt-fps"] * FT_M
        self._accel_m_s2 = 0.0
        self._state: AirframeState | None = None
        f.start_flight()

    # -- the Airframe protocol ------------------------------------------------------------

    def reset_to(self, x_m: float, y_m: float, h_m: float, psi_rad: float) -> None:
        raise ValueError("a JSBSim aircraft cannot be moved: only its controls are driven")

    def loiter_radius_m(self) -> float:
        return self._guide.loiter_radius_m()

    @property
    def writes_in_flight(self) -> set[str]:
        return set(self._fdm.writes_in_flight)

    def state(self) -> AirframeState:
        if self._state is not None:
            return self._state
        f = self._fdm
        x, y, h = self.origin.to_enu_m(f["position/lat-geod-deg"], f["position/long-gc-deg"],
                                       f["position/h-sl-ft"] * FT_M)
        psi = float(wrap_pi(math.pi / 2 - f["attitude/psi-rad"]))
        self._state = AirframeState(
            x_m=x, y_m=y, h_m=h, psi_rad=psi,
            east_m_s=f["velocities/v-east-fps"] * FT_M,
            north_m_s=f["velocities/v-north-fps"] * FT_M,
            up_m_s=-f["velocities/v-down-fps"] * FT_M,
            airspeed_m_s=f["velocities/vt-fps"] * FT_M,
            turn_rate_rad_s=-f["velocities/psidot-rad_sec"],
            on_ground=h <= ON_GROUND_M and f["velocities/vt-fps"] * FT_M < 1.0)
        return self._state

    def stall_speed_m_s(self) -> float | None:
        """1 g stall speed (TAS) at the present air density: sqrt(2 W / (rho S CLmax));
        None for an aircraft without an AIRCRAFT entry."""
        spec = AIRCRAFT.get(self.model)
        if spec is None:
            return None
        cl_max = spec.cl_max
        f = self._fdm
        weight_n = f["inertia/weight-lbs"] * 4.448222
        area_m2 = f["metrics/Sw-sqft"] * FT_M * FT_M
        rho = f["atmosphere/rho-slugs_ft3"] * 515.3788
        return math.sqrt(2.0 * weight_n / (rho * area_m2 * cl_max))

    def fdm_state(self) -> tuple[float, float, float, float, float]:
        """fdm.csv's row (sim.stub.groundtruth.FDM_HEADER): roll, pitch (rad), true airspeed
        (m/s), angle of attack and sideslip (rad), from the FDM."""
        f = self._fdm
        return (f["attitude/phi-rad"], f["attitude/theta-rad"], f["velocities/vt-fps"] * FT_M,
                f["aero/alpha-rad"], f["aero/beta-rad"])

    def body_attitude(self) -> tuple[float, float, float, float, float, float]:
        """ATTITUDE's fields from the FDM: roll, pitch, yaw (NED, rad), body rates p, q, r."""
        f = self._fdm
        return (f["attitude/phi-rad"], f["attitude/theta-rad"],
                float(wrap_pi(f["attitude/psi-rad"])), f["velocities/p-rad_sec"],
                f["velocities/q-rad_sec"], f["velocities/r-rad_sec"])

    def attitude(self) -> tuple[float, float, float]:
        """(roll, pitch, ENU heading) in radians, from the FDM."""
        f = self._fdm
        return (f["attitude/phi-rad"], f["attitude/theta-rad"],
                float(wrap_pi(math.pi / 2 - f["attitude/psi-rad"])))

    def step(self, demand: Demand, wind_m_s: tuple[float, float], dt_s: float) -> None:
        if demand.kind is DemandKind.FROZEN:
            return  # held at the start (--frozen-until-offboard): the FDM's time stands still
        s = self.state()
        guide = self._guide
        guide._state = None
        guide._x, guide._y, guide._h, guide._psi = s.x_m, s.y_m, s.h_m, s.psi_rad
        command = guide.command(demand, wind_m_s)
        lim = self.limits
        if command is None:  # idle in the air: level flight at the trim airspeed
            airspeed, turn, climb = lim.airspeed_trim_m_s, 0.0, 0.0
        else:
            airspeed, turn, climb, _ = command
        airspeed = min(max(airspeed, lim.airspeed_min_m_s), lim.airspeed_max_m_s)
        climb = min(max(climb, -lim.climb_rate_max_m_s), lim.climb_rate_max_m_s)
        roll: float | None = None
        if demand.kind is DemandKind.COURSE and command is not None:
            # the autopilot's own course law, limited by its roll limit (not the kinematic
            # model's turn-rate limit SIM_FW_TURN_RMAX)
            turn, roll = self._course_law(demand, airspeed, wind_m_s, s)
        else:
            turn = min(max(turn, -lim.turn_rate_max_rad_s), lim.turn_rate_max_rad_s)
        self.fly(FwSetpoint(airspeed_m_s=airspeed, turn_rate_rad_s=turn, climb_m_s=climb,
                            airspeed_min_m_s=lim.airspeed_min_m_s, roll_rad=roll), dt_s)

    def _course_law(self, demand: Demand, airspeed_m_s: float, wind_m_s: tuple[float, float],
                    s: AirframeState) -> tuple[float, float | None]:
        """(heading rate, bank or None) for a COURSE demand, as the personality's firmware
        computes it (fw_control: PX4 Guided Course, ArduPlane GUIDED)."""
        air_e, air_n = s.east_m_s - wind_m_s[0], s.north_m_s - wind_m_s[1]
        return self.course_law.command(
            0.0 if demand.course_rad is None else demand.course_rad,
            is_heading=demand.course_is_heading, cap_rad_s=demand.turn_rate_max_rad_s,
            airspeed_sp_m_s=airspeed_m_s, wind_m_s=wind_m_s, psi_rad=s.psi_rad,
            air_heading_rad=(math.atan2(air_n, air_e) if math.hypot(air_e, air_n) > 1.0
                             else s.psi_rad),
            ground_e_m_s=s.east_m_s, ground_n_m_s=s.north_m_s, airspeed_m_s=s.airspeed_m_s)

    def apply_params(self, params: ParamReader) -> None:
        """The course law's parameters (CourseLaw.read), the roll time constant into the
        roll loop; read again whenever a parameter changes."""
        law = self.course_law
        law.read(params)
        if law.roll_tc_s != self.controller.gains.roll_tc_s:
            self.controller.gains = dataclasses.replace(self.controller.gains,
                                                        roll_tc_s=law.roll_tc_s)

    def fly(self, sp: FwSetpoint, dt_s: float) -> None:
        """The inner loops and the FDM for ``dt_s`` under an (airspeed, turn, climb) setpoint."""
        f = self._fdm
        if abs(dt_s - self.step_s) > 1e-9:
            self.step_s = dt_s
            self.substeps = max(1, math.ceil(dt_s * FDM_RATE_HZ - 1e-9))
            f.fdm.set_dt(dt_s / self.substeps)
        vt = f["velocities/vt-fps"] * FT_M
        aircraft = FwAircraftState(
            airspeed_m_s=vt, roll_rad=f["attitude/phi-rad"], pitch_rad=f["attitude/theta-rad"],
            p_rad_s=f["velocities/p-rad_sec"], q_rad_s=f["velocities/q-rad_sec"],
            r_rad_s=f["velocities/r-rad_sec"], climb_m_s=-f["velocities/v-down-fps"] * FT_M,
            accel_m_s2=self._accel_m_s2, beta_rad=f["aero/beta-rad"])
        out = self.controller.update(sp, aircraft, self.course_law.roll_limit_rad, dt_s)
        f["fcs/aileron-cmd-norm"] = out.aileron
        f["fcs/elevator-cmd-norm"] = out.elevator
        f["fcs/rudder-cmd-norm"] = out.rudder
        f["fcs/throttle-cmd-norm"] = out.throttle
        for _ in range(self.substeps):
            f.fdm.run()
        self._state = None
        vt_now = f["velocities/vt-fps"] * FT_M
        self._accel_m_s2 = (vt_now - self._last_vt_m_s) / dt_s
        self._last_vt_m_s = vt_now

    def _start_in_wind(self, psi_rad: float, wind_m_s: tuple[float, float]) -> None:
        """The calm trim carried into the wind: JSBSim's trim and run_ic reset the wind, so the
        trimmed attitude and controls are kept, the aircraft restarted with the ground velocity
        its air velocity plus the wind makes, and the wind set after (steady: the
        scenario's wind_m_s). Initialisation: before the first :meth:`fly`."""
        f = self._fdm
        controls = {k: f[k] for k in TRIMMED_CONTROLS}
        theta_deg = math.degrees(f["attitude/theta-rad"])
        vt_fps = f["velocities/vt-fps"]
        f["ic/theta-deg"] = theta_deg
        f["ic/phi-deg"] = 0.0
        f["ic/vn-fps"] = vt_fps * math.sin(psi_rad) + wind_m_s[1] / FT_M
        f["ic/ve-fps"] = vt_fps * math.cos(psi_rad) + wind_m_s[0] / FT_M
        f["ic/vd-fps"] = 0.0
        if not f.fdm.run_ic():
            raise ValueError(f"--model {self.model}: JSBSim's initial conditions failed")
        f["atmosphere/wind-north-fps"] = wind_m_s[1] / FT_M
        f["atmosphere/wind-east-fps"] = wind_m_s[0] / FT_M
        f["propulsion/set-running"] = -1
        for name, value in controls.items():
            f[name] = value
