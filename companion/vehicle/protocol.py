"""The session boundary: what the fleet service (companion.fleet) asks of a vehicle session.

Both session classes satisfy :class:`Session` (checked statically in
companion.vehicle.factory): the pymavlink :class:`~companion.vehicle.session.VehicleSession`
and the MAVSDK :class:`~companion.vehicle.mavsdk_session.MavsdkSession`. It lists exactly the
members the service uses on any session; what only the pymavlink session has (its tlog, its
command statistics, its signing state) the service reaches after an ``isinstance`` check.
Replay (companion.fleet.replay) reads recorded logs and opens no session.

A leaf of companion.vehicle: its imports are for annotations only.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from companion.adapters import SetpointAdapter
    from companion.adapters.autopilots import AutopilotProfile, ModeResolution
    from companion.adapters.base import Setpoint
    from companion.config.companion import VehicleLinkConfig
    from companion.mavlink.firmware import FirmwareVersion
    from companion.mavlink.standard_modes import ModeDiscovery
    from companion.telemetry import TelemetryState
    from companion.vehicle.lifecycle import OffboardLifecycle


class Session(Protocol):
    """One vehicle's link, telemetry, commands and offboard lifecycle, as the service sees it."""

    config: VehicleLinkConfig
    adapter: SetpointAdapter
    telemetry: TelemetryState
    lifecycle: OffboardLifecycle

    @property
    def name(self) -> str: ...

    @property
    def profile(self) -> AutopilotProfile: ...

    @property
    def mode_word(self) -> tuple[int, int]: ...

    # connecting and setting up
    async def open(self) -> None: ...

    async def close(self) -> None: ...

    async def wait_connected(self) -> None: ...

    async def identify(self) -> tuple[FirmwareVersion | str | None, ModeDiscovery | None]: ...

    async def request_rates(self, rates_hz: dict[str, float]) -> dict[str, str]: ...

    async def read_params(self, names: list[str], timeout_s: float = 1.0
                          ) -> dict[str, float]: ...

    def use_modes(self, resolution: ModeResolution) -> None: ...

    def apply_preflight(self, params: dict[str, float]) -> None: ...

    # each tick
    def poll_input(self) -> None: ...

    def send_setpoint(self, setpoint: Setpoint) -> dict[str, Any] | None: ...

    def on_tick(self, t_s: float, sending: bool) -> None: ...

    def request_arm(self) -> None: ...

    def request_offboard(self) -> None: ...

    # the operator and the end
    async def operator_hold(self) -> None: ...

    def operator_resume(self) -> None: ...

    async def end_of_mission(self, action: str) -> None: ...
