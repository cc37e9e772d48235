"""The autopilot-personality interface: what differs between PX4, ArduPilot, ... at the MAVLink
boundary (mode encoding, vehicle type, parameter names, command semantics, failsafe mapping),
in front of one autopilot-neutral vehicle core (``sim.stub.vehicle``).

Only PX4 exists now (``sim.stub.px4``); a later issue adds ArduPilot and PX4 fixed-wing ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Protocol

from companion.mavlink.enums import MavAutopilot, MavResult, MavType
from sim.stub.params import ParamSpec, ParamStore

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


class FailsafeAction(Enum):
    """What a failsafe (offboard loss, data-link loss) does."""

    HOLD = "hold"
    RETURN = "return"
    LAND = "land"
    DISARM = "disarm"
    TERMINATE = "terminate"


@dataclass(frozen=True)
class CommandRequest:
    """A COMMAND_LONG or COMMAND_INT, normalised (COMMAND_INT x/y as degE7 ints in param5/6)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int
    is_int: bool = False
    frame: int = 0


class Personality(Protocol):
    """An autopilot's MAVLink face."""

    name: str
    autopilot: MavAutopilot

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

    def offboard_loss_action(self, params: ParamStore) -> FailsafeAction:
        ...

    def datalink_loss_action(self, params: ParamStore) -> FailsafeAction | None:
        """None: data-link loss failsafe disabled."""
        ...

    def handle_command(self, request: CommandRequest, vehicle: VehicleCore) -> MavResult | None:
        """Execute a vehicle command; None if the personality does not handle it (the link
        layer then answers the generic ones, the rest UNSUPPORTED)."""
        ...

    def flight_sw_version(self) -> int:
        ...
