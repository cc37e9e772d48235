"""The MAVSDK session's telemetry (a mixin of companion.vehicle.mavsdk_session.MavsdkSession):
MAVSDK's subscriptions recorded into TelemetryState on MAVSDK's callback thread, the flight-mode
updates handled on the loop as the session's heartbeat, and the heartbeat-loss watchdog.

MAVSDK decodes position and velocity from one GLOBAL_POSITION_INT and calls back position first:
the pair is recorded when the velocity arrives. MAVSDK publishes armed and flight mode on every
autopilot HEARTBEAT; the PX4 custom_mode is rebuilt from its FlightMode (PX4_MODES)."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import Callable
from typing import Any

from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.server_utility import ServerUtilityAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from companion.clock import MissionClock, monotonic_s
from companion.config.companion import WatchdogConfig
from companion.mavlink.enums import MavAutopilot, MavModeFlag, MavSeverity, MavType
from companion.mavlink.px4_modes import pack_custom_mode
from companion.vehicle.common import SessionCommon
from companion.vehicle.mavsdk_terms import AUTOPILOTS, LANDED_STATES, PX4_MODES, VEHICLE_TYPES

log = logging.getLogger("companion.vehicle")


class MavsdkTelemetry(SessionCommon):
    """Telemetry subscriptions and heartbeat handling of a MavsdkSession (its fields)."""

    clock: MissionClock
    watchdogs: WatchdogConfig
    dry_run: bool
    system: Any
    _telemetry_plugin: TelemetryAsync | None
    _action: ActionAsync | None
    _param: ParamAsync | None
    _server: ServerUtilityAsync | None
    _connected: asyncio.Event
    _lost: bool
    _armed: bool
    _position: Any
    _closing: bool
    _heartbeats: deque[tuple[FlightMode, float]]

    def _attach(self, system: Any) -> None:
        """Plugins and telemetry subscriptions (the module docstring).

        The subscriptions are the synchronous plugin's callbacks on MAVSDK's callback thread,
        not the asyncio wrapper's generators: each sample is recorded there, stamped at once,
        without a loop wake-up and a queue hop per sample (~800 samples a second per vehicle at
        time scale 10). In the paper run at time scale 10 the companion's belief of each
        position then lagged the truth by 8 instead of 17 mission ms (median), and position
        and velocity pair exactly (one thread, MAVSDK's order). TelemetryState's fields are
        single assignments, read by the loop's tick. Only the flight mode (the heartbeat,
        which drives the lifecycle) is handed to the loop, with its arrival stamp.
        """
        self.system = system
        tel = self._telemetry_plugin = TelemetryAsync(system)
        self._param = ParamAsync(system)
        self._server = ServerUtilityAsync(system)
        if not self.dry_run:
            self._action = ActionAsync(system)
        loop = asyncio.get_running_loop()

        def on_flight_mode(mode: FlightMode, arrival_s: float) -> None:
            if self._closing:
                return
            self._heartbeats.append((mode, arrival_s))  # deque appends are thread-safe
            with contextlib.suppress(RuntimeError):  # the loop closed under a late callback
                loop.call_soon_threadsafe(self.poll_input)

        sync = tel._plugin  # the wrapped mavsdk.plugins.telemetry.Telemetry
        handlers: dict[str, Callable[[Any, float], bool | None]] = {
            "armed": self._on_armed, "flight_mode": on_flight_mode,
            "landed_state": self._on_landed_state,
            "position": self._on_position, "velocity_ned": self._on_velocity,
            "attitude_euler": self._on_attitude, "fixedwing_metrics": self._on_fixedwing}
        for name, handler in handlers.items():
            getattr(sync, f"subscribe_{name}")(self._callback(name, handler))

    def poll_input(self) -> None:
        """Handle the heartbeats MAVSDK's thread has queued, in arrival order (on the loop)."""
        while self._heartbeats and not self._closing:
            mode, arrival_s = self._heartbeats.popleft()
            try:
                self._on_heartbeat(mode, arrival_s)
            except Exception:  # one bad update is logged; the tick and the link go on
                log.exception("%s: heartbeat handling failed", self.name)

    def _callback(self, name: str, handler: Callable[[Any, float], bool | None]
                  ) -> Callable[[Any, Any], None]:
        counts, rejects = self.telemetry.counts, self.telemetry.rejects

        def callback(sample: Any, _user_data: Any) -> None:  # MAVSDK's callback thread
            try:
                ok = handler(sample, monotonic_s())
            except (TypeError, ValueError, OverflowError):
                ok = False
            if ok is False:
                rejects[name] += 1
            else:
                counts[name] += 1
        return callback

    def _on_armed(self, armed: bool, arrival_s: float) -> None:
        self._armed = bool(armed)

    def _on_landed_state(self, state: Any, arrival_s: float) -> bool:
        """MAVSDK's LandedState (EXTENDED_SYS_STATE) by name: UNKNOWN is not recorded."""
        value = LANDED_STATES.get(state.name)
        return value is not None and self.telemetry.record_landed_state(value, arrival_s)

    def _on_heartbeat(self, mode: FlightMode, arrival_s: float) -> None:
        """One autopilot HEARTBEAT (on the loop, in arrival order), as
        VehicleSession._on_message handles it. Autopilot and vehicle type are read each time:
        MAVSDK knows the system as an autopilot from its first compid-1 message, which need
        not be a HEARTBEAT, but it has decoded the HEARTBEAT before it calls this back. They
        are read through the synchronous System the asyncio wrapper holds (its coroutines
        only call it)."""
        assert self.system is not None
        system = self.system._system  # the wrapped mavsdk.system.System
        autopilot = system.autopilot_type().name
        vehicle = system.vehicle_type().name
        base = int(MavModeFlag.CUSTOM_MODE_ENABLED)
        if self._armed:  # MAVSDK publishes armed just before the flight mode
            base |= int(MavModeFlag.SAFETY_ARMED)
        main, sub = PX4_MODES.get(mode, (0, 0))
        self.telemetry.record_heartbeat(
            arrival_s, autopilot=AUTOPILOTS.get(autopilot, int(MavAutopilot.GENERIC)),
            vehicle_type=VEHICLE_TYPES.get(vehicle, int(MavType.GENERIC)), base_mode=base,
            custom_mode=pack_custom_mode(main, sub), system_status=0)
        self._connected.set()
        if self._lost:
            self._lost = False
            self._event("heartbeat back")
        in_control = self.in_control
        if not in_control:
            self.adapter.reset()
        event = self.lifecycle.on_heartbeat(self.clock.mission_time_s(), in_control,
                                            self.mode_word)
        if event is not None:
            self._event(event, mode=self.mode_word, armed=self.telemetry.armed)
            self.announce(event, MavSeverity.WARNING if "takeover" in event
                          else MavSeverity.INFO)

    def _on_position(self, position: Any, arrival_s: float) -> None:
        self._position = position

    def _on_velocity(self, velocity: Any, arrival_s: float) -> bool | None:
        """Completes the GLOBAL_POSITION_INT pair: MAVSDK calls back position, then velocity,
        on one thread."""
        p = self._position
        if p is None:
            return None
        return self.telemetry.record_position(
            arrival_s, lat_deg=float(p.latitude_deg), lon_deg=float(p.longitude_deg),
            alt_amsl_m=float(p.absolute_altitude_m), north_m_s=float(velocity.north_m_s),
            east_m_s=float(velocity.east_m_s), down_m_s=float(velocity.down_m_s),
            boot_s=self.clock.mission_time_s())

    def _on_attitude(self, euler: Any, arrival_s: float) -> bool:
        return self.telemetry.record_yaw(arrival_s, math.radians(float(euler.yaw_deg)))

    def _on_fixedwing(self, metrics: Any, arrival_s: float) -> bool:
        return self.telemetry.record_airspeed(float(metrics.airspeed_m_s))

    async def _heartbeat_watchdog(self) -> None:
        """Heartbeat loss in mission time (MAVSDK's own timeout is 3 s wall)."""
        while True:
            age = self.telemetry.heartbeat_age_s(monotonic_s(), self.clock.time_scale)
            if (self._connected.is_set() and not self._lost
                    and age > self.watchdogs.heartbeat_timeout_s):
                self._lost = True
                event = self.lifecycle.on_link_lost()
                self._event(event or "heartbeat lost", age_s=round(age, 2))
            await self.clock.sleep(1.0)
