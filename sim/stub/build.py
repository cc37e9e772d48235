"""What a stub process is built from its config: the autopilot personality (a firmware
release it models), the parameter table with the ``--param`` overrides, the signing, the
airframe at its start state."""

from __future__ import annotations

from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.signing import Signing
from sim.stub.airframes import (
    FIXED_WING_KINDS,
    Airframe,
    MulticopterAirframe,
    MulticopterLimits,
    UnicycleAirframe,
    UnicycleLimits,
)
from sim.stub.ardupilot import ARDUPILOT_FIRMWARES, ArduPilotPersonality
from sim.stub.ardupilot_params import plane_airspeed_param_names
from sim.stub.config import JSBSIM, StubConfig
from sim.stub.fw_control import CourseLaw
from sim.stub.jsbsim_airframe import AIRCRAFT, JsbsimAirframe
from sim.stub.params import ParamReader, ParamStore
from sim.stub.personality import Personality
from sim.stub.px4 import PX4_FIRMWARES, Px4Personality


def make_personality(name: str, airframe: str = "multicopter",
                     firmware: str | None = None) -> Personality:
    """The personality for ``sim stub --autopilot NAME --airframe A --firmware X.Y.Z`` (a
    release it models; None: its default); ValueError naming what is wrong."""
    if name not in ("px4", "ardupilot"):
        raise ValueError(f"unknown autopilot personality {name!r}")
    known = PX4_FIRMWARES if name == "px4" else ARDUPILOT_FIRMWARES
    version = None
    if firmware is not None:
        version = FirmwareVersion.parse(firmware)
        if version not in known:
            raise ValueError(f"--firmware {firmware}: the {name} stub models "
                             f"{', '.join(str(v) for v in known)}")
    if name == "px4":
        return Px4Personality(airframe, version)
    return ArduPilotPersonality(airframe, version)


def make_params(config: StubConfig, personality: Personality | None = None) -> ParamStore:
    """The parameter table with the ``--param`` overrides applied; ValueError with a one-line
    reason (unknown on this autopilot / airframe, out of range) for the first bad one."""
    personality = personality or make_personality(config.autopilot, config.airframe,
                                                  config.firmware)
    store = ParamStore(personality.param_specs(config.airframe, config.sysid),
                       personality.param_encoding)
    if config.dynamics == JSBSIM:  # the aircraft's airspeeds, as its airframe file sets them
        store.apply_overrides(_model_airspeeds(config, personality),
                              f"--model {config.fdm_model}")
    store.apply_overrides(config.param_overrides, f"{config.autopilot} {config.airframe}")
    return store


def _model_airspeeds(config: StubConfig, personality: Personality) -> dict[str, float]:
    """The JSBSim aircraft's (min, cruise, max) airspeeds and climb limit by the personality's
    native names."""
    spec = AIRCRAFT.get(config.fdm_model)
    if spec is None:  # (refused before: check_jsbsim)
        return {}
    lo, trim, hi = spec.airspeed_min_m_s, spec.airspeed_cruise_m_s, spec.airspeed_max_m_s
    if isinstance(personality, ArduPilotPersonality):
        n_min, n_max, n_cruise = plane_airspeed_param_names(personality.firmware)
        scale = 100.0 if n_cruise.endswith("_CM") else 1.0
        return {n_min: lo, n_max: hi, n_cruise: trim * scale, "TECS_CLMB_MAX": spec.climb_max_m_s}
    return {"FW_AIRSPD_MIN": lo, "FW_AIRSPD_TRIM": trim, "FW_AIRSPD_MAX": hi,
            "FW_T_CLMB_MAX": spec.climb_max_m_s}


def make_signing(config: StubConfig) -> Signing | None:
    """The stub's signing from its key file (None without one); SigningKeyError if unusable."""
    if config.signing_key is None:
        return None
    return Signing.from_file(config.signing_key, require=config.require_signing)


def make_airframe(config: StubConfig, params: ParamReader) -> Airframe:
    s = config.start
    if config.airframe in FIXED_WING_KINDS:
        # Start at the configured trim airspeed (the vehicle core re-reads the limits from
        # the parameters every step; this only sets the initial state).
        lo, hi = params.get("FW_AIRSPD_MIN"), params.get("FW_AIRSPD_MAX")
        trim = min(max(params.get("FW_AIRSPD_TRIM"), lo), hi)
        limits = UnicycleLimits(airspeed_min_m_s=lo, airspeed_max_m_s=hi,
                                airspeed_trim_m_s=trim)
        law = CourseLaw.from_params(config.autopilot, params)  # on COURSE demands
        if config.dynamics == JSBSIM:
            return JsbsimAirframe(s.x_m, s.y_m, s.h_m, s.psi_rad, limits, config.origin,
                                  model=config.fdm_model, step_s=config.physics_step_s,
                                  wind_m_s=config.wind_m_s, turbulence=config.turbulence,
                                  course_law=law)
        frame = UnicycleAirframe(s.x_m, s.y_m, s.h_m, s.psi_rad, limits)
        frame.course_law = law
        frame.step_s = config.physics_step_s
        return frame
    return MulticopterAirframe(s.x_m, s.y_m, s.h_m, s.psi_rad, MulticopterLimits())
