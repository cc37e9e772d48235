"""One vehicle's session over MAVSDK (``mavsdk.asyncio`` >= 4.1, the native binding): the
alternative to the pymavlink VehicleSession for PX4 vehicles (``vehicles[i].driver: mavsdk``).
Same public surface, lifecycle and watchdogs as VehicleSession; MAVSDK owns the port, decodes
the telemetry (companion.vehicle.mavsdk_telemetry) and sends the commands. MAVSDK's log lines go
to the ``companion.mavsdk`` logger instead of stdout.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.offboard import VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync, ParamResult
from mavsdk.asyncio.plugins.server_utility import ServerUtilityAsync, StatusTextType
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from companion.adapters import Setpoint, SetpointAdapter
from companion.clock import MissionClock, monotonic_s
from companion.config.companion import OffboardConfig, VehicleLinkConfig, WatchdogConfig
from companion.config.geo import GeoOrigin
from companion.frames import enu_to_ned, heading_enu_to_yaw_ned
from companion.mavlink.enums import COMPANION_COMPID, TYPE_MASK_VELOCITY_YAW, MavSeverity
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.link import LinkError
from companion.mavlink.tlog import TlogWriter
from companion.telemetry import HEARTBEAT_REORDER_WINDOW_S, TelemetryState
from companion.vehicle.common import IDENTIFY_TIMEOUT_S, new_lifecycle
from companion.vehicle.lifecycle import OffboardLifecycle
from companion.vehicle.mavsdk_telemetry import MavsdkTelemetry
from companion.vehicle.mavsdk_terms import (
    LANDED_IN_AIR,
    RATE_SETTERS,
    SetpointStream,
    mavsdk_call,
    mavsdk_url,
    route_mavsdk_logs,
)
from companion.vehicle.session import VehicleUnreachableError

DISCOVERY_POLL_WALL_S = 0.05


@dataclass
class MavsdkSession(MavsdkTelemetry):
    """MAVSDK link + telemetry + commands + lifecycle of one PX4 vehicle."""

    config: VehicleLinkConfig
    index: int
    origin: GeoOrigin
    clock: MissionClock
    adapter: SetpointAdapter
    offboard: OffboardConfig
    watchdogs: WatchdogConfig
    dry_run: bool = False
    tlog: TlogWriter | None = None
    """Ignored: MAVSDK owns the port, so there are no raw frames to log (and no replay)."""
    on_event: Callable[[MavsdkSession, str, dict[str, Any]], None] | None = None
    telemetry: TelemetryState = field(init=False)
    lifecycle: OffboardLifecycle = field(init=False)
    setpoints_sent: int = 0
    mavsdk: Mavsdk | None = field(default=None, init=False)
    system: Any = field(default=None, init=False)
    streams_stopped: int = field(default=0, init=False)
    """Setpoint streams this session ended because nothing was sent (stale data etc.)."""
    _telemetry_plugin: TelemetryAsync | None = field(default=None, init=False)
    _action: ActionAsync | None = field(default=None, init=False)
    _param: ParamAsync | None = field(default=None, init=False)
    _server: ServerUtilityAsync | None = field(default=None, init=False)
    _stream: SetpointStream | None = field(default=None, init=False)
    _tasks: list[asyncio.Task[Any]] = field(default_factory=list, init=False)
    _side_tasks: set[asyncio.Task[Any]] = field(default_factory=set, init=False)
    _calls: set[asyncio.Future[Any]] = field(default_factory=set, init=False)
    _connected: asyncio.Event = field(default_factory=asyncio.Event, init=False)
    _mode_task: asyncio.Task[Any] | None = field(default=None, init=False)
    _lost: bool = field(default=False, init=False)
    _armed: bool = field(default=False, init=False)
    _position: Any = field(default=None, init=False)
    _setpoint_error: str = field(default="SUCCESS", init=False)
    _closing: bool = field(default=False, init=False)
    _heartbeats: deque[tuple[FlightMode, float]] = field(default_factory=deque, init=False)
    """Flight-mode updates (the mode, its arrival) from MAVSDK's thread, not yet handled."""

    def __post_init__(self) -> None:
        if self.adapter.stale_action != "stop-stream":
            raise ValueError(f"{self.config.name}: the MAVSDK link streams setpoints; adapter "
                             f"{self.adapter.name} is a command path (use driver pymavlink)")
        self.telemetry = TelemetryState(self.config.sysid, self.origin)
        self.telemetry.reorder_window_s = self.clock.wall_duration_s(HEARTBEAT_REORDER_WINDOW_S)
        self.lifecycle = new_lifecycle(self.adapter, self.offboard, self.watchdogs)

    # -- I/O ---------------------------------------------------------------------------------

    async def open(self) -> None:
        """Create the MAVSDK instance with the companion's identity and add the connection;
        the autopilot is looked for in the background (``wait_connected`` waits for it)."""
        route_mavsdk_logs()
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        cfg.system_id = self.config.sysid
        cfg.component_id = COMPANION_COMPID
        self.mavsdk = Mavsdk(cfg)
        url = self.config.link_url
        try:
            await self.mavsdk.add_any_connection(mavsdk_url(url))
        except MavsdkError as exc:
            self.mavsdk.destroy()
            self.mavsdk = None
            raise LinkError(self.name, url, "MAVSDK connection", str(exc)) from None
        self._tasks.append(asyncio.create_task(self._discover(), name=f"{self.name}-discover"))
        self._tasks.append(asyncio.create_task(self._heartbeat_watchdog(),
                                               name=f"{self.name}-heartbeat"))

    async def close(self) -> None:
        """Stop the setpoint stream (no command), end the tasks, destroy MAVSDK.

        MAVSDK objects must not be released while the instance is destroyed elsewhere (the
        binding aborts the process): every executor-backed MAVSDK call is finished first
        (they are shielded, so a cancelled caller never leaves one running), and plugins and
        instance are destroyed on this thread."""
        self._closing = True
        tasks = [*self._tasks, *([self._mode_task] if self._mode_task is not None else [])]
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        await self._stop_stream(None)
        while self._side_tasks or self._calls:
            await asyncio.gather(*self._side_tasks, *self._calls, return_exceptions=True)
        if self._telemetry_plugin is not None:  # unsubscribes; waits for a running callback
            self._telemetry_plugin.destroy()
        if self.mavsdk is not None:
            instance, self.mavsdk = self.mavsdk, None
            instance.destroy()

    async def _shielded(self, call: Awaitable[Any]) -> Any:
        """Await an executor-backed MAVSDK call; cancelling the caller does not cancel it
        (the executor thread would go on regardless), and ``close`` waits for it."""
        task = asyncio.ensure_future(call)
        self._calls.add(task)
        task.add_done_callback(self._calls.discard)
        return await asyncio.shield(task)

    async def _call(self, call: Awaitable[Any]) -> str:
        """A shielded MAVSDK request; its result name (``SUCCESS`` or the error's)."""
        result: str = await self._shielded(mavsdk_call(call))
        return result

    def _background(self, coro: Awaitable[Any], name: str) -> None:
        task = asyncio.ensure_future(coro)
        task.set_name(f"{self.name}-{name}")
        self._side_tasks.add(task)
        task.add_done_callback(self._side_tasks.discard)

    def announce(self, text: str, severity: int = MavSeverity.INFO) -> None:
        """STATUSTEXT to the ground station through ServerUtility (not in dry-run)."""
        if self.dry_run or self._server is None:
            return
        kind = StatusTextType(7 - int(severity))  # MAV_SEVERITY counts the other way round
        self._background(self._call(self._server.send_status_text(
            kind, f"{self.name}: {text}"[:50])), "statustext")

    # -- discovery and telemetry ---------------------------------------------------------------

    async def _discover(self) -> None:
        """Poll MAVSDK's systems until the autopilot with the configured sysid is there (others
        are counted in ``telemetry.wrong_sysids``), then set up plugins and subscriptions."""
        assert self.mavsdk is not None
        while True:
            for system in await self._shielded(self.mavsdk.get_systems()):
                sysid = await system.get_system_id()
                if not await system.has_autopilot():
                    continue
                if sysid == self.config.sysid:
                    self._attach(system)
                    return
                self.telemetry.wrong_sysids[sysid] += 1
            await asyncio.sleep(DISCOVERY_POLL_WALL_S)


    # -- connection and set-up ---------------------------------------------------------------

    async def wait_connected(self) -> None:
        timeout_wall = self.clock.wall_duration_s(self.watchdogs.connect_timeout_s)
        try:
            await asyncio.wait_for(self._connected.wait(), timeout_wall)
        except TimeoutError:
            heard = sorted(self.telemetry.wrong_sysids)
            hint = (f"; heard autopilot sysid {', '.join(map(str, heard))} instead"
                    if heard else "")
            raise VehicleUnreachableError(
                f"{self.name} at {self.config.link} (MAVSDK): no HEARTBEAT from sysid "
                f"{self.config.sysid} within {self.watchdogs.connect_timeout_s:g} s{hint}"
            ) from None

    async def request_rates(self, rates_hz: dict[str, float]) -> dict[str, str]:
        """``Telemetry.set_rate_*`` per message (mission Hz, 0 = off); name -> MAVSDK result."""
        if self.dry_run or self._telemetry_plugin is None:
            return {}
        results: dict[str, str] = {}
        for name, hz in rates_hz.items():
            setter = RATE_SETTERS.get(name)
            if setter is None:
                results[name] = "no MAVSDK setter"
                continue
            call = getattr(self._telemetry_plugin, f"set_rate_{setter}")
            results[name] = await self._call(call(hz if hz > 0 else -1.0))
            if results[name] != "SUCCESS":
                self._event("rate request not accepted", message=name, result=results[name])
        return results

    async def identify(self) -> tuple[FirmwareVersion | str | None, None]:
        """The release and the mode list, as the pymavlink session's ``identify``: the release
        from MAVSDK's Info plugin (its AUTOPILOT_VERSION, flight_sw major.minor.patch), polled
        until it arrives for IDENTIFY_TIMEOUT_S; MAVSDK 4.1 exposes no AVAILABLE_MODES, so the
        modes come from the fallback table (None, None in dry-run)."""
        if self.dry_run:
            return None, None
        if self.system is None:
            return "unknown: no MAVSDK system", None
        info = InfoAsync(self.system)
        deadline = monotonic_s() + self.clock.wall_duration_s(IDENTIFY_TIMEOUT_S)
        why = "no answer"
        while monotonic_s() < deadline:
            try:
                v = await info.get_version()
            except MavsdkError as exc:  # INFORMATION_NOT_RECEIVED_YET until it came
                why = str(exc).split(";")[0]
                await asyncio.sleep(0.05)
                continue
            if v.flight_sw_major or v.flight_sw_minor or v.flight_sw_patch:
                return FirmwareVersion(int(v.flight_sw_major), int(v.flight_sw_minor),
                                       int(v.flight_sw_patch)), None
            await asyncio.sleep(0.05)
        return f"unknown: MAVSDK's get_version gave {why}", None

    async def read_params(self, names: list[str], timeout_s: float = 1.0) -> dict[str, float]:
        """``Param.get_param_float`` (``get_param_int`` on WRONG_TYPE) per name, at most
        3 x ``timeout_s`` mission seconds each; missing ones absent."""
        out: dict[str, float] = {}
        if self._param is None:
            return out
        budget_wall = self.clock.wall_duration_s(3 * timeout_s)
        for name in names:
            with contextlib.suppress(TimeoutError):
                value = await asyncio.wait_for(self._read_param(name), budget_wall)
                if value is not None:
                    out[name] = value
        return out

    async def _read_param(self, name: str) -> float | None:
        assert self._param is not None
        for getter in (self._param.get_param_float, self._param.get_param_int):
            try:
                return float(await self._shielded(getter(name)))
            except MavsdkError as exc:
                if getattr(exc, "result", None) != ParamResult.WRONG_TYPE:
                    return None
        return None

    # -- commanding --------------------------------------------------------------------------

    def send_setpoint(self, setpoint: Setpoint) -> dict[str, Any] | None:
        """Hand this tick's setpoint to MAVSDK (``set_velocity_ned``, yaw = desired heading);
        returns what was (in dry-run: would have been) sent, None when nothing could be.
        MAVSDK has no NED velocity + yaw-rate setpoint: the autopilot turns the nose at its
        own yaw-rate limit (PX4 MPC_YAWRAUTO_MAX)."""
        north, east, down = enu_to_ned(setpoint.east_m_s, setpoint.north_m_s, setpoint.up_m_s)
        yaw_deg = math.degrees(float(heading_enu_to_yaw_ned(setpoint.heading_rad)))
        record = {"driver": "mavsdk", "call": "set_velocity_ned",
                  "type_mask": TYPE_MASK_VELOCITY_YAW, "frame": "LOCAL_NED",
                  "vx_north_m_s": round(north, 4), "vy_east_m_s": round(east, 4),
                  "vz_down_m_s": round(down, 4), "yaw_deg": round(yaw_deg, 3)}
        if self.dry_run:
            return {"dry_run": True, **record}
        if self.system is None:
            return None
        if self._stream is None:
            self._stream = SetpointStream(self.system)
        result = self._stream.push(VelocityNedYaw(north, east, down, yaw_deg))
        if result != self._setpoint_error:  # log changes, not every tick
            if result != "SUCCESS":
                self._event("setpoint not taken by MAVSDK", result=result)
            self._setpoint_error = result
        if result != "SUCCESS":
            return None
        self.setpoints_sent += 1
        return record

    def on_tick(self, t_s: float, sending: bool) -> None:
        """Every tick, after the lifecycle's decision: when nothing is sent, end MAVSDK's
        re-sending of the last setpoint, so that PX4's own offboard-loss failsafe
        (COM_OF_LOSS_T, COM_OBL_RC_ACT) acts as with the pymavlink link. MAVSDK re-sends it at
        20 Hz for as long as the plugin lives (MAVSDK-Python #741); destroying the plugin stops
        that at once (pinned by tests/test_mavsdk_link.py). The stream is detached at once (a
        setpoint of the next tick starts a new one), then retired."""
        if not sending and self._stream is not None:
            self._background(self._retire(self._detach(), self.lifecycle.phase.value),
                             "stream-stop")

    def _detach(self) -> SetpointStream | None:
        stream, self._stream = self._stream, None
        return stream

    async def _retire(self, stream: SetpointStream | None, phase: str | None) -> None:
        if stream is None:
            return
        await stream.retire()
        self.streams_stopped += 1
        if phase is not None:
            self._event("setpoint stream stopped", phase=phase)

    async def _stop_stream(self, phase: str | None) -> None:
        await self._retire(self._detach(), phase)

    def request_offboard(self) -> None:
        """Ask for OFFBOARD in the background (the vehicle is armed and airborne: the
        lifecycle streams and requests only then)."""
        if self.dry_run or (self._mode_task is not None and not self._mode_task.done()):
            return
        self._mode_task = asyncio.create_task(self._enter_offboard(),
                                              name=f"{self.name}-offboard")

    def request_arm(self) -> None:
        """Arm a stub in the air but disarmed (as VehicleSession.request_arm)."""
        if (self.dry_run or not self.config.stub or not self.offboard.auto_arm
                or self._action is None or self.telemetry.landed_state != LANDED_IN_AIR
                or (self._mode_task is not None and not self._mode_task.done())):
            return
        self._mode_task = asyncio.create_task(self._arm(), name=f"{self.name}-arm")

    async def _arm(self) -> None:
        assert self._action is not None
        result = await self._call(self._action.arm())
        self._event("arm", result=result)
        await self.clock.sleep(self.offboard.retry_interval_s)  # no faster retries

    async def _enter_offboard(self) -> None:
        stream = self._stream
        result = "no setpoint stream" if stream is None else await stream.call("start")
        self._event(f"{self.profile.control_mode_name} requested", result=result,
                    attempt=self.lifecycle.requests)

    async def operator_hold(self) -> None:
        """An operator's hold over the bus: stop the stream and command Hold (as
        ``end_of_mission``'s hold), then wait for a resume."""
        commanded = self.lifecycle.commanded  # (never one a pilot flies)
        event = self.lifecycle.operator_hold()
        if event is None:
            return
        stream = self._stream
        if self.dry_run or not commanded:
            await self._stop_stream(None)
            self._event(event, result="not commanded")
            return
        if stream is not None:
            result = await stream.call("stop")  # stream off, then Hold
            await self._stop_stream(None)
        elif self._action is not None:
            result = await self._call(self._action.hold())
        else:
            result = "no action plugin"
        self._event(event, result=result)
        self.announce("operator hold")

    async def end_of_mission(self, action: str) -> None:
        """Stop streaming and carry out the end-of-mission action on commanded vehicles."""
        commanded = self.lifecycle.commanded  # (never one a pilot flies)
        self.lifecycle.end()
        if self.dry_run or not commanded or action == "none" or self._action is None:
            await self._stop_stream(None)
            self._event("end of mission", action="none" if not commanded else action)
            return
        stream = self._stream
        if action == "hold" and stream is not None:
            result = await stream.call("stop")  # stream off, then Hold
            await self._stop_stream(None)
        elif action == "hold":
            result = await self._call(self._action.hold())
        else:
            await self._stop_stream(None)
            result = await self._call(self._action.return_to_launch())
        self._event("end of mission", action=action, result=result)
        self.announce(f"end of mission: {action}")
