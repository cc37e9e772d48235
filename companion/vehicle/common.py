"""What every vehicle session shares, whichever MAVLink library drives its link.

The pymavlink :class:`~companion.vehicle.session.VehicleSession` and the MAVSDK
:class:`~companion.vehicle.mavsdk_session.MavsdkSession` both keep a TelemetryState and an
OffboardLifecycle for one vehicle; the lifecycle's set-up, the mode queries through the
adapter's autopilot profile, the pre-flight lessons and the event hook live here once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion.adapters import SetpointAdapter
from companion.adapters.autopilots import AutopilotProfile, ModeResolution
from companion.config.companion import OffboardConfig, VehicleLinkConfig, WatchdogConfig
from companion.mavlink.enums import MavSeverity
from companion.telemetry import TelemetryState
from companion.vehicle.lifecycle import OffboardLifecycle

IDENTIFY_TIMEOUT_S = 2.0
"""Mission seconds to wait for AUTOPILOT_VERSION, and for the mode list, after the request's
ACK (PX4 sends AVAILABLE_MODES at once; ArduPilot at its PARAMS stream rate)."""


def new_lifecycle(adapter: SetpointAdapter, offboard: OffboardConfig,
                  watchdogs: WatchdogConfig) -> OffboardLifecycle:
    """The offboard lifecycle for a vehicle flown through ``adapter``."""
    pre_stream_s = adapter.pre_stream_s
    lifecycle = OffboardLifecycle(
        pre_stream_s=offboard.pre_stream_s if pre_stream_s is None else pre_stream_s,
        retry_interval_s=offboard.retry_interval_s,
        auto_enter=offboard.auto_enter,
        resume_after_own_loss=offboard.resume == "after-own-loss",
        fresh_stream_s=watchdogs.telemetry_timeout_s,
        # a 1 Hz heartbeat plus the jitter the telemetry watchdog allows for (1.5 s at the
        # default 0.5 s; widened with it for accelerated runs)
        heartbeat_lag_s=1.0 + watchdogs.telemetry_timeout_s,
        loss_timeout_s=(1.0 if adapter.stale_action == "stop-stream"
                        else watchdogs.command_hold_s))
    if adapter.stale_action == "hold-after-timeout":
        # The only mode change an own loss causes is the hold the session commands.
        prof = adapter.profile
        lifecycle.loss_modes = (prof.mode_word(prof.hold_mode),)
    return lifecycle


def apply_preflight(lifecycle: OffboardLifecycle, adapter: SetpointAdapter,
                    params: dict[str, float]) -> None:
    """Teach the lifecycle the autopilot's own setpoint-loss timeout and failsafe modes
    (PX4 COM_OF_LOSS_T / COM_OBL_RC_ACT; ArduCopter GUID_TIMEOUT, which keeps GUIDED)."""
    name = adapter.profile.loss_timeout_param
    loss = params.get(name) if name is not None else None
    if loss is not None and loss > 0:
        lifecycle.loss_timeout_s = loss
    if adapter.stale_action == "stop-stream":
        lifecycle.loss_modes = adapter.profile.loss_modes(params)
        lifecycle.restart_loss_modes = adapter.profile.loss_modes(params, delay_hold=False)
    else:  # the hold the session commands, in the vehicle's own word (mode discovery)
        prof = adapter.profile
        lifecycle.loss_modes = (prof.mode_word(prof.hold_mode),)


class SessionCommon:
    """Mode queries, pre-flight and events of a session (mixed into the session classes)."""

    config: VehicleLinkConfig
    adapter: SetpointAdapter
    telemetry: TelemetryState
    lifecycle: OffboardLifecycle
    on_event: Callable[[Any, str, dict[str, Any]], None] | None

    @property
    def name(self) -> str:
        return self.config.name

    def poll_input(self) -> None:
        """Handle input another thread has queued (the service calls it before each tick);
        links that read on the event loop have none."""

    @property
    def profile(self) -> AutopilotProfile:
        return self.adapter.profile

    @property
    def in_control(self) -> bool:
        """The HEARTBEAT shows the mode the companion commands in."""
        return (self.telemetry.heartbeat_arrival_s is not None
                and self.profile.in_control_mode(self.telemetry.custom_mode))

    @property
    def mode_word(self) -> tuple[int, int]:
        return self.profile.mode_word(self.telemetry.custom_mode)

    def apply_preflight(self, params: dict[str, float]) -> None:
        apply_preflight(self.lifecycle, self.adapter, params)

    def use_modes(self, resolution: ModeResolution) -> None:
        """Fly this vehicle in the mode words found at connect (its AVAILABLE_MODES, or the
        fallback table); ``apply_preflight`` afterwards sets the lifecycle's loss modes."""
        self.adapter.profile = resolution.profile

    def _event(self, text: str, **fields: Any) -> None:
        if self.on_event is not None:
            self.on_event(self, text, fields)

    def announce(self, text: str, severity: int = MavSeverity.INFO) -> None:
        """STATUSTEXT to the ground station (each session class sends it its own way)."""
        raise NotImplementedError

    def operator_resume(self) -> None:
        """An operator's resume over the bus (the lifecycle decides whether it applies)."""
        event = self.lifecycle.operator_resume()
        if event is not None:
            self.adapter.reset()
            self._event(event)
            self.announce("operator resume")
