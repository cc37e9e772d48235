"""The autopilot-personality interface: what differs between PX4, ArduPilot, ... at the MAVLink
boundary (mode encoding, vehicle type, parameter names, command semantics, failsafe mapping),
in front of one autopilot-neutral vehicle core (``sim.stub.vehicle``).

Personalities: PX4 (``sim.stub.px4``: multicopter, the paper's unicycle, and a fixed-wing with
PX4's real fixed-wing command paths) and ArduPilot (``sim.stub.ardupilot``: Copter, Plane).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Protocol

from companion.mavlink.enums import MavAutopilot, MavModeFlag, MavResult, MavType
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.params import ParamEncoding
from sim.stub.params import ParamReader, ParamSpec, ParamStore
from sim.stub.setpoint import Setpoint

if TYPE_CHECKING:
    from sim.stub.vehicle import VehicleCore


class NavMode(Enum):
    """Autopilot-neutral flight modes of the vehicle core."""

    HOLD = "hold"
    OFFBOARD = "offboard"
    TAKEOFF = "takeoff"
    LAND = "land"
    RETURN = "return"
    MISSION = "mission"
    READY = "ready"
    POSITION = "position"
    ALTITUDE = "altitude"
    MANUAL = "manual"
    STABILIZED = "stabilized"
    ACRO = "acro"
    TERMINATION = "termination"
    GUIDED = "guided"
    """Commands without a stream: PX4 Guided Course (fixed-wing course / speed / altitude) and
    ArduPilot GUIDED (Copter: velocity setpoints with GUID_TIMEOUT, positions, takeoff;
    Plane: GUIDED_CHANGE_HEADING / SPEED / ALTITUDE, else a loiter about the entry point)."""


class FailsafeAction(Enum):
    """What a failsafe (offboard loss, data-link loss, geofence breach) does."""

    HOLD = "hold"
    RETURN = "return"
    LAND = "land"
    DISARM = "disarm"
    TERMINATE = "terminate"
    WARN = "warn"
    """Report only (a STATUSTEXT), no mode change."""
    GUIDED = "guided"
    """ArduPlane's fence return: GUIDED, loitering about home at the return altitude."""


@dataclass(frozen=True)
class CommandRequest:
    """A COMMAND_LONG or COMMAND_INT, normalised (COMMAND_INT x/y as degE7 ints in param5/6)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int
    is_int: bool = False
    frame: int = 0


ARM_FORCE_MAGIC = 21196
"""COMPONENT_ARM_DISARM param2 that forces arming/disarming (PX4 and ArduPilot alike)."""


def finite_int(value: float) -> int | None:
    """A command parameter as an int, or None if it is not a finite int32-sized number."""
    return round(value) if math.isfinite(value) and abs(value) < 2**31 else None


def custom_mode_base_mode(armed: bool) -> int:
    """HEARTBEAT.base_mode of an autopilot that reports custom modes (PX4, ArduPilot)."""
    flags = MavModeFlag.CUSTOM_MODE_ENABLED
    return int(flags | MavModeFlag.SAFETY_ARMED) if armed else int(flags)


class Personality(Protocol):
    """An autopilot's MAVLink face."""

    name: str
    autopilot: MavAutopilot
    airframe_kind: str
    firmware: FirmwareVersion
    """The firmware release this personality models (AUTOPILOT_VERSION, and what depends on
    the release: parameter names, modes, the standard modes protocol)."""
    guided_resets_targets: bool
    """True: entering GUIDED clears the speed and altitude targets (ArduPilot); False: they
    persist until overridden (PX4's cruise speed / altitude commands)."""
    param_encoding: ParamEncoding
    """How integer parameters ride in PARAM_VALUE / PARAM_SET: PX4 byte-wise, ArduPilot
    C-cast."""
    param_capabilities: int
    """The AUTOPILOT_VERSION.capabilities bits this autopilot sets about its parameter protocol
    (the rest of the capabilities are common to the personalities)."""

    def vehicle_type(self, airframe_kind: str) -> MavType:
        """HEARTBEAT.type for the airframe."""
        ...

    def custom_mode(self, mode: NavMode) -> int:
        """HEARTBEAT.custom_mode for a mode."""
        ...

    def base_mode(self, armed: bool) -> int:
        """HEARTBEAT.base_mode flags."""
        ...

    def mode_name(self, mode: NavMode) -> str:
        """The autopilot's own name of a mode (for logs and STATUSTEXT)."""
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

    def offboard_loss_action(self, params: ParamReader) -> FailsafeAction:
        ...

    def datalink_loss_action(self, params: ParamReader) -> FailsafeAction | None:
        """None: data-link loss failsafe disabled."""
        ...

    def fence_action(self, params: ParamReader) -> FailsafeAction | None:
        """What a breach of the autopilot's own fence does (None: no fence). The fence itself
        is read by the core as GF_MAX_HOR_DIST / GF_MAX_VER_DIST (m from home, 0 off)."""
        ...

    def handle_command(self, request: CommandRequest, vehicle: VehicleCore) -> MavResult | None:
        """Execute a vehicle command; None if the personality does not handle it (the link
        layer then answers the generic ones, the rest UNSUPPORTED)."""
        ...

    def flight_sw_version(self) -> int:
        ...
