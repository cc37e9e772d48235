"""One vehicle's session over MAVSDK (``mavsdk.asyncio`` >= 4.1, the native binding): the
alternative to the pymavlink VehicleSession for PX4 vehicles (``vehicles[i].driver: mavsdk``).

Same public surface, lifecycle and watchdogs as VehicleSession; MAVSDK owns the port, decodes
the telemetry and sends the commands. What is used, and why:

* Identity: ``Configuration.create_with_component_type(COMPANION_COMPUTER)`` with
  ``system_id`` = the vehicle's sysid and ``component_id`` = 191, so MAVSDK's own 1 Hz (wall)
  HEARTBEAT says type ONBOARD_CONTROLLER, autopilot INVALID from (sysid, 191), as the pymavlink
  session does. One ``Mavsdk`` instance per vehicle (one identity each), one connection:
  ``udpin://`` and ``udpout://`` as configured, ``tcp://`` as MAVSDK's ``tcpout://``,
  ``serial://`` as is. The system is the autopilot that reports the configured sysid.
* Telemetry (``Telemetry`` subscriptions; the callbacks run on MAVSDK's callback thread and
  record into TelemetryState there, stamped with ``monotonic_s()``: ``_attach`` says why):
  ``position`` and ``velocity_ned`` (MAVSDK decodes both from one GLOBAL_POSITION_INT and calls
  back position first: the pair is recorded when the velocity arrives), ``attitude_euler``
  (ATTITUDE yaw, as the pymavlink session uses), ``fixedwing_metrics`` (VFR_HUD airspeed),
  ``armed`` and ``flight_mode``. MAVSDK publishes armed and flight mode on every autopilot
  HEARTBEAT, so the flight-mode update is this session's heartbeat. It is queued on the
  callback thread and handled on the event loop (``poll_input``: at once, and by the service
  before every tick), so that a tick never uses positions that arrived after a mode change
  it has not handled (the pymavlink session reads both in arrival order). The PX4
  custom_mode is rebuilt from MAVSDK's FlightMode (PX4_MODES; modes MAVSDK cannot name,
  such as Guided Course or Termination, become 0, "no mode") and fed to the
  lifecycle exactly as VehicleSession does. HEARTBEAT autopilot and type come from
  ``System.autopilot_type()`` / ``vehicle_type()`` (multicopter -> QUADROTOR); system_status
  is not exposed (0). MAVSDK does not expose time_boot_ms for positions: ``boot_s`` is the
  mission time at arrival, so the guidance's dt carries arrival jitter (it only feeds the
  turn-rate feed-forward, which this link does not send, and the fixed-wing wind estimate).
  LOCAL_POSITION_NED and HOME_POSITION are not taken (the px4-multicopter path needs neither).
* Rates: ``Telemetry.set_rate_*`` for the messages MAVSDK has a setter for (RATE_SETTERS:
  each setter's message id read off the wire); a configured 0 ("off") is sent as MAVSDK's -1,
  since MAVSDK's 0 means "the default rate". Others report "no MAVSDK setter".
* Parameters: ``Param.get_param_float``, then ``get_param_int`` on WRONG_TYPE (PX4 INT32s such
  as COM_OBL_RC_ACT). MAVSDK retries on its own (wall time, ~3 s for a missing name); this
  session waits at most the pymavlink session's budget (3 x ``timeout_s`` mission seconds).
* Setpoints: ``Offboard.set_velocity_ned(VelocityNedYaw)``: frame LOCAL_NED, type_mask 2503
  (velocity + absolute yaw). MAVSDK has no NED velocity + yaw-rate setpoint
  (``set_velocity_body`` is body-frame), so yaw is the guidance's desired heading (ENU ->
  NED through companion.frames) and the autopilot turns the nose at its own yaw-rate limit
  (PX4 MPC_YAWRAUTO_MAX), not at the guidance's rate-limited turn rate. The ground track is
  the velocity either way; what differs is the yaw, and so the turn rate a multicopter's
  telemetry reports. The call is made on the event loop's thread (_SetpointStream: why).
* Stale data: MAVSDK re-sends the last setpoint at 20 Hz (wall) for as long as the plugin
  lives (MAVSDK-Python #741). When the lifecycle sends nothing, ``on_tick`` destroys the
  ``Offboard`` plugin instance that carries the stream: MAVSDK 4.1 then stops re-sending at
  once and sends nothing else (pinned by tests/test_mavsdk_link.py), so PX4's own
  offboard-loss failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT) acts exactly as with the pymavlink
  link, and the lifecycle's own-loss and takeover logic applies unchanged. The next setpoint
  starts a new plugin. Not ``offboard.stop()``: it commands Hold on every stale blip and,
  after a takeover, would override the pilot's mode; not a zero-velocity setpoint: MAVSDK
  would stream it for good and PX4's failsafe would never act.
* Commands: ``Action.arm()`` (stub vehicles only, as configured), ``Offboard.start()`` (its
  DO_SET_MODE carries the armed flag), end of mission ``Offboard.stop()`` (stream off, Hold)
  or ``Action.hold()`` / ``Action.return_to_launch()``. Results are MAVSDK's names
  (``SUCCESS``, ``COMMAND_DENIED`` for both DENIED and TEMPORARILY_REJECTED, ``TIMEOUT``).
* STATUSTEXT: ``ServerUtility.send_status_text`` from (sysid, 191).
* tlog: not written (the argument is accepted and ignored): MAVSDK owns the port, so there are
  no raw frames to log, and a replay of a MAVSDK vehicle is not possible.
* Dry-run: no setpoint, arm, mode or rate command, and no Action or Offboard plugin (MAVSDK's
  Action plugin requests EXTENDED_SYS_STATE by itself). MAVSDK's core still sends its
  HEARTBEAT and read-only requests (REQUEST_MESSAGE for AUTOPILOT_VERSION and HOME_POSITION,
  PING); parameters are read.

MAVSDK's log lines go to the ``companion.mavsdk`` logger instead of stdout.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import mavsdk
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync, ParamResult
from mavsdk.asyncio.plugins.server_utility import ServerUtilityAsync, StatusTextType
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from companion.adapters import Setpoint, SetpointAdapter
from companion.clock import MissionClock, monotonic_s
from companion.config.companion import OffboardConfig, VehicleLinkConfig, WatchdogConfig
from companion.config.geo import GeoOrigin
from companion.frames import enu_to_ned, heading_enu_to_yaw_ned
from companion.mavlink.enums import (
    MavAutopilot,
    MavLandedState,
    MavModeFlag,
    MavSeverity,
    MavType,
)
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.links import LinkError
from companion.mavlink.px4_modes import Px4AutoSubMode, Px4MainMode, pack_custom_mode
from companion.mavlink.tlog import TlogWriter
from companion.mavlink.url import LinkUrl
from companion.telemetry import HEARTBEAT_REORDER_WINDOW_S, TelemetryState
from companion.vehicle.common import IDENTIFY_TIMEOUT_S, SessionCommon, new_lifecycle
from companion.vehicle.lifecycle import OffboardLifecycle
from companion.vehicle.session import COMPANION_COMPID, VehicleUnreachableError

log = logging.getLogger("companion.vehicle")
mavsdk_log = logging.getLogger("companion.mavsdk")

TYPE_MASK_VELOCITY_YAW = 2503
"""What ``set_velocity_ned`` sends (ignore position, acceleration and yaw rate)."""
DISCOVERY_POLL_WALL_S = 0.05

_A, _LOITER = int(Px4MainMode.AUTO), int(Px4AutoSubMode.LOITER)
PX4_MODES: dict[FlightMode, tuple[int, int]] = {
    FlightMode.READY: (_A, int(Px4AutoSubMode.READY)),
    FlightMode.TAKEOFF: (_A, int(Px4AutoSubMode.TAKEOFF)),
    FlightMode.HOLD: (_A, _LOITER),
    FlightMode.MISSION: (_A, int(Px4AutoSubMode.MISSION)),
    FlightMode.RETURN_TO_LAUNCH: (_A, int(Px4AutoSubMode.RTL)),
    FlightMode.LAND: (_A, int(Px4AutoSubMode.LAND)),
    FlightMode.FOLLOW_ME: (_A, int(Px4AutoSubMode.FOLLOW_TARGET)),
    FlightMode.OFFBOARD: (int(Px4MainMode.OFFBOARD), 0),
    FlightMode.MANUAL: (int(Px4MainMode.MANUAL), 0),
    FlightMode.ALTCTL: (int(Px4MainMode.ALTCTL), 0),
    FlightMode.POSCTL: (int(Px4MainMode.POSCTL), 0),
    FlightMode.ACRO: (int(Px4MainMode.ACRO), 0),
    FlightMode.STABILIZED: (int(Px4MainMode.STABILIZED), 0),
    FlightMode.RATTITUDE: (int(Px4MainMode.RATTITUDE_LEGACY), 0),
}
"""MAVSDK FlightMode -> PX4 (main, sub); FlightMode.UNKNOWN and the rest: custom_mode 0."""

RATE_SETTERS: dict[str, str] = {
    "GLOBAL_POSITION_INT": "position", "ATTITUDE": "attitude_euler",
    "ATTITUDE_QUATERNION": "attitude_quaternion", "VFR_HUD": "fixedwing_metrics",
    "SYS_STATUS": "health", "EXTENDED_SYS_STATE": "landed_state",
    "LOCAL_POSITION_NED": "position_velocity_ned", "HOME_POSITION": "home",
    "BATTERY_STATUS": "battery", "GPS_RAW_INT": "raw_gps", "RC_CHANNELS": "rc_status",
    "ODOMETRY": "odometry", "HIGHRES_IMU": "imu", "SCALED_IMU": "scaled_imu",
    "RAW_IMU": "raw_imu", "SYSTEM_TIME": "unix_epoch_time",
    "DISTANCE_SENSOR": "distance_sensor", "ALTITUDE": "altitude",
    "ACTUATOR_CONTROL_TARGET": "actuator_control_target",
    "ACTUATOR_OUTPUT_STATUS": "actuator_output_status", "HIL_STATE_QUATERNION": "ground_truth",
}
"""MAVLink message -> the ``Telemetry.set_rate_<name>`` that sets its interval (MAVSDK 4.1)."""

_AUTOPILOTS = {"PX4": int(MavAutopilot.PX4), "ARDUPILOT": int(MavAutopilot.ARDUPILOTMEGA)}
LANDED_IN_AIR = int(MavLandedState.IN_AIR)
_LANDED_STATES = {"ON_GROUND": int(MavLandedState.ON_GROUND), "IN_AIR": LANDED_IN_AIR,
                  "TAKING_OFF": int(MavLandedState.TAKEOFF),
                  "LANDING": int(MavLandedState.LANDING)}
_VEHICLE_TYPES = {"FIXED_WING": int(MavType.FIXED_WING), "MULTICOPTER": int(MavType.QUADROTOR),
                  "ROVER": 10, "SUBMARINE": 12}  # MAV_TYPE_GROUND_ROVER, MAV_TYPE_SUBMARINE

_logs_routed = False


def _route_mavsdk_logs() -> None:
    """MAVSDK's C++ log lines to the ``companion.mavsdk`` logger (process-wide, once)."""
    global _logs_routed  # noqa: PLW0603
    if _logs_routed:
        return
    levels = {mavsdk.LogLevel.DEBUG: logging.DEBUG, mavsdk.LogLevel.INFO: logging.INFO,
              mavsdk.LogLevel.WARN: logging.WARNING, mavsdk.LogLevel.ERROR: logging.ERROR}

    def forward(level: Any, message: str, file: str | None, line: int) -> bool:
        mavsdk_log.log(levels.get(level, logging.INFO), "%s", message)
        return True  # handled: MAVSDK prints nothing itself

    mavsdk.log_subscribe(forward)
    _logs_routed = True


def mavsdk_url(url: LinkUrl) -> str:
    """The project's link URL in MAVSDK's terms (mavlink-notes 4.3)."""
    if url.scheme == "tcp":
        return f"tcpout://{url.host}:{url.port}"
    return str(url)


def _result_name(exc: BaseException) -> str:
    result = getattr(exc, "result", None)
    return str(getattr(result, "name", result if result is not None else type(exc).__name__))


async def _mavsdk_call(call: Awaitable[Any]) -> str:
    """Await a MAVSDK request; its result name (``SUCCESS`` or the error's)."""
    try:
        await call
    except MavsdkError as exc:
        return _result_name(exc)
    return "SUCCESS"


class _SetpointStream:
    """One ``Offboard`` plugin instance carrying the companion's setpoints.

    ``set_velocity_ned`` is called on the event loop's thread through the synchronous plugin
    the asyncio wrapper holds: it only hands the setpoint to MAVSDK, which sends it at once
    (ctypes releases the GIL). The wrapper's executor hop waits for a worker thread and the
    GIL: next to a guidance loop busy 3 ms per 6 ms, setpoints reached the wire 3.7 ms
    (median; p90 5.4 ms, max 138 ms) after the call, against 0.13 ms called directly (wall
    time; x10 in mission time at time scale 10). ``start`` and ``stop`` (they wait for an
    ACK) run in the executor; ``retire`` waits for them, then destroys the plugin, which ends
    MAVSDK's re-sending.
    """

    def __init__(self, system: Any) -> None:
        self.plugin = OffboardAsync(system)
        self._sync = self.plugin._plugin  # the wrapped mavsdk.plugins.offboard.Offboard
        self._calls: set[asyncio.Task[Any]] = set()

    def push(self, setpoint: VelocityNedYaw) -> str:
        """Hand a setpoint to MAVSDK; its result name."""
        try:
            self._sync.set_velocity_ned(setpoint)
        except MavsdkError as exc:
            return _result_name(exc)
        return "SUCCESS"

    async def call(self, name: str) -> str:
        """``start`` or ``stop``; shielded, so that the executor call is always waited for."""
        task = asyncio.create_task(_mavsdk_call(getattr(self.plugin, name)()))
        self._calls.add(task)
        task.add_done_callback(self._calls.discard)
        return await asyncio.shield(task)

    async def retire(self) -> None:
        await asyncio.gather(*self._calls, return_exceptions=True)
        self.plugin.destroy()


@dataclass
class MavsdkSession(SessionCommon):
    """MAVSDK link + telemetry + commands + lifecycle of one PX4 vehicle (module docstring)."""

    config: VehicleLinkConfig
    index: int
    origin: GeoOrigin
    clock: MissionClock
    adapter: SetpointAdapter
    offboard: OffboardConfig
    watchdogs: WatchdogConfig
    dry_run: bool = False
    tlog: TlogWriter | None = None
    """Ignored: MAVSDK owns the port (module docstring)."""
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
    _stream: _SetpointStream | None = field(default=None, init=False)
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
        _route_mavsdk_logs()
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
        result: str = await self._shielded(_mavsdk_call(call))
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

    def _attach(self, system: Any) -> None:
        """Plugins and telemetry subscriptions (module docstring: Telemetry).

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
        value = _LANDED_STATES.get(state.name)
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
            arrival_s, autopilot=_AUTOPILOTS.get(autopilot, int(MavAutopilot.GENERIC)),
            vehicle_type=_VEHICLE_TYPES.get(vehicle, int(MavType.GENERIC)), base_mode=base,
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
        returns what was (in dry-run: would have been) sent, None when nothing could be."""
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
            self._stream = _SetpointStream(self.system)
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
        re-sending of the last setpoint (module docstring: Stale data). The stream is
        detached at once (a setpoint of the next tick starts a new one), then retired."""
        if not sending and self._stream is not None:
            self._background(self._retire(self._detach(), self.lifecycle.phase.value),
                             "stream-stop")

    def _detach(self) -> _SetpointStream | None:
        stream, self._stream = self._stream, None
        return stream

    async def _retire(self, stream: _SetpointStream | None, phase: str | None) -> None:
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
