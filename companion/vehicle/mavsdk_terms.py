"""MAVSDK's vocabulary in the project's terms (for companion.vehicle.mavsdk_session): its
flight modes as PX4 (main, sub) modes, its rate setters, autopilot, landed-state and vehicle-type
names as MAVLink values, link URLs, result names, its log lines, and the Offboard plugin instance
that carries the setpoint stream."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable
from typing import Any

import mavsdk
from mavsdk.asyncio import MavsdkError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode

from companion.mavlink.enums import MavAutopilot, MavLandedState, MavType
from companion.mavlink.px4_modes import Px4AutoSubMode, Px4MainMode
from companion.mavlink.url import LinkUrl

mavsdk_log = logging.getLogger("companion.mavsdk")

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

AUTOPILOTS = {"PX4": int(MavAutopilot.PX4), "ARDUPILOT": int(MavAutopilot.ARDUPILOTMEGA)}
LANDED_IN_AIR = int(MavLandedState.IN_AIR)
LANDED_STATES = {"ON_GROUND": int(MavLandedState.ON_GROUND), "IN_AIR": LANDED_IN_AIR,
                  "TAKING_OFF": int(MavLandedState.TAKEOFF),
                  "LANDING": int(MavLandedState.LANDING)}
VEHICLE_TYPES = {"FIXED_WING": int(MavType.FIXED_WING), "MULTICOPTER": int(MavType.QUADROTOR),
                  "ROVER": int(MavType.GROUND_ROVER), "SUBMARINE": int(MavType.SUBMARINE)}

_logs_routed = False


def route_mavsdk_logs() -> None:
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


def result_name(exc: BaseException) -> str:
    result = getattr(exc, "result", None)
    return str(getattr(result, "name", result if result is not None else type(exc).__name__))


async def mavsdk_call(call: Awaitable[Any]) -> str:
    """Await a MAVSDK request; its result name (``SUCCESS`` or the error's)."""
    try:
        await call
    except MavsdkError as exc:
        return result_name(exc)
    return "SUCCESS"


class SetpointStream:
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
            return result_name(exc)
        return "SUCCESS"

    async def call(self, name: str) -> str:
        """``start`` or ``stop``; shielded, so that the executor call is always waited for."""
        task = asyncio.create_task(mavsdk_call(getattr(self.plugin, name)()))
        self._calls.add(task)
        task.add_done_callback(self._calls.discard)
        return await asyncio.shield(task)

    async def retire(self) -> None:
        await asyncio.gather(*self._calls, return_exceptions=True)
        self.plugin.destroy()
