"""The autopilot-personality interface: what differs between PX4, ArduPilot, ... at the MAVLink
boundary (mode encoding, vehicle type, parameter names, command semantics, failsafe mapping),
in front of one autopilot-neutral vehicle core (``sim.stub.vehicle``).

Personalities: PX4 (``sim.stub.px4``: multicopter, the paper's unicycle, and a fixed-wing with
PX4's real fixed-wing command paths) and ArduPilot (``sim.stub.ardupilot``: Copter, Plane).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from companion.mavlink.enums import MavAutopilot, MavModeFlag, MavResult, MavType
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.params import ParamEncoding
from sim.stub.modes import NavMode
from sim.stub.params import ParamReader, ParamSpec, ParamStore
from sim.stub.setpoint import Setpoint
from sim.stub.vehicle import CorePersonality, VehicleCore


@dataclass(frozen=True)
class CommandRequest:
    """A COMMAND_LONG or COMMAND_INT, normalised (COMMAND_INT x/y as degE7 ints in param5/6)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int
    is_int: bool = False
    frame: int = 0


@dataclass(frozen=True)
class ModeEntry:
    """One mode as the autopilot lists it in AVAILABLE_MODES (the standard modes protocol)."""

    standard_mode: int
    custom_mode: int
    properties: int
    name: str
    """Empty for a standard mode (PX4); the autopilot's name otherwise."""


ARM_FORCE_MAGIC = 21196
"""COMPONENT_ARM_DISARM param2 that forces arming/disarming (PX4 and ArduPilot alike)."""


def finite_int(value: float) -> int | None:
    """A command parameter as an int, or None if it is not a finite int32-sized number."""
    return round(value) if math.isfinite(value) and abs(value) < 2**31 else None


INT32_MAX = 2**31 - 1
"""COMMAND_INT x / y meaning "not set" (MAVLink's convention for an int coordinate)."""
REPOSITION_FLAG_CHANGE_MODE = 1
"""MAV_DO_REPOSITION_FLAGS_CHANGE_MODE: DO_REPOSITION param2 bit 0."""


def command_lat_lon(request: CommandRequest) -> tuple[float | None, float | None]:
    """A command's latitude / longitude in degrees (param5/6; COMMAND_INT degE7), None when
    unset (NaN, or INT32_MAX in a COMMAND_INT)."""
    lat, lon = request.params[4], request.params[5]
    if request.is_int:
        if INT32_MAX in (lat, lon):
            return None, None
        return lat * 1e-7, lon * 1e-7
    if not (math.isfinite(lat) and math.isfinite(lon)):
        return None, None
    return lat, lon


def custom_mode_base_mode(armed: bool) -> int:
    """HEARTBEAT.base_mode of an autopilot that reports custom modes (PX4, ArduPilot)."""
    flags = MavModeFlag.CUSTOM_MODE_ENABLED
    return int(flags | MavModeFlag.SAFETY_ARMED) if armed else int(flags)


class Personality(CorePersonality, Protocol):
    """An autopilot's MAVLink face (beside what the vehicle core asks of it:
    ``CorePersonality``, ``FailsafePolicy``)."""

    name: str
    autopilot: MavAutopilot
    airframe_kind: str
    firmware: FirmwareVersion
    """The firmware release this personality models (AUTOPILOT_VERSION, and what depends on
    the release: parameter names, modes, the standard modes protocol)."""
    param_encoding: ParamEncoding
    """How integer parameters ride in PARAM_VALUE / PARAM_SET: PX4 byte-wise, ArduPilot
    C-cast."""
    param_capabilities: int
    """The AUTOPILOT_VERSION.capabilities bits this autopilot sets about its parameter protocol
    (the rest of the capabilities are common to the personalities)."""
    def default_rates_hz(self, link_name: str) -> dict[int, float]:
        """The streams link ``link_name`` (``api`` / ``gcs``) carries before any client asks
        (message id -> mission Hz), as this firmware ships; ``sim stub --rate`` overrides
        single entries."""
        ...

    def vehicle_type(self, airframe_kind: str) -> MavType:
        """HEARTBEAT.type for the airframe."""
        ...

    def custom_mode(self, mode: NavMode) -> int:
        """HEARTBEAT.custom_mode for a mode."""
        ...

    def base_mode(self, armed: bool) -> int:
        """HEARTBEAT.base_mode flags."""
        ...

    def mode_from_set_mode(self, base_mode: int, custom_mode: int) -> NavMode | None:
        """The SET_MODE message's mode, or None if unknown."""
        ...

    def param_specs(self, airframe_kind: str, sysid: int) -> list[ParamSpec]:
        """The parameter table (names and defaults in the autopilot's vocabulary)."""
        ...

    def vehicle_params(self, store: ParamStore) -> ParamReader:
        """The table as the vehicle core reads it (internal PX4 names)."""
        ...

    def filter_setpoint(self, setpoint: Setpoint,
                        vehicle: VehicleCore) -> tuple[Setpoint | None, str | None]:
        """A parsed SET_POSITION_TARGET_LOCAL_NED as this autopilot uses it, or (None,
        reason) when it ignores it (then it is no proof of life either); (setpoint, reason):
        its content is ignored but it still counts as proof of life."""
        ...

    def handle_command(self, request: CommandRequest, vehicle: VehicleCore) -> MavResult | None:
        """Execute a vehicle command; None if the personality does not handle it (the link
        layer then answers the generic ones, the rest UNSUPPORTED)."""
        ...

    def flight_sw_version(self) -> int:
        ...

    unknown_message_result: MavResult
    """REQUEST_MESSAGE for a message id it cannot send (PX4 DENIED, ArduPilot FAILED)."""
    sends_current_mode: bool
    """CURRENT_MODE streamed (PX4); ArduPilot does not send it."""

    def available_modes(self) -> tuple[ModeEntry, ...] | None:
        """The AVAILABLE_MODES list in index order (None: the release does not answer
        REQUEST_MESSAGE(435))."""
        ...
