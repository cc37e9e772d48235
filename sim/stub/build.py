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
from sim.stub.config import StubConfig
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
    store.apply_overrides(config.param_overrides, f"{config.autopilot} {config.airframe}")
    return store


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
        return UnicycleAirframe(s.x_m, s.y_m, s.h_m, s.psi_rad,
                                UnicycleLimits(airspeed_min_m_s=lo, airspeed_max_m_s=hi,
                                               airspeed_trim_m_s=trim))
    return MulticopterAirframe(s.x_m, s.y_m, s.h_m, s.psi_rad, MulticopterLimits())
