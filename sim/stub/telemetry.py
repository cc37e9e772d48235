"""Telemetry of the stub: message builders from the vehicle core's state, and per-link streams
scheduled on mission time (SET_MESSAGE_INTERVAL changes one link's table).

ENU -> NED only through ``companion.frames``; geodesy through ``companion.config.geo``. Local
NED is relative to home (x, y of the start position, ground level), as on a real vehicle whose
EKF origin is where it booted; GLOBAL_POSITION_INT places it in the fleet frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from companion.clock import wall_s
from companion.config.geo import GeoOrigin
from companion.frames import (
    GRAVITY_M_S2,
    enu_to_ned,
    heading_enu_to_yaw_ned,
    turn_rate_enu_to_yaw_rate_ned,
)
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import (
    MavState,
    MavVtolState,
    MsgId,
    ProtocolCapability,
    SysStatusSensor,
)
from companion.mavlink.enums import PositionTargetMask as Mask
from sim.stub.airframes import FIXED_WING_KINDS, AirframeState
from sim.stub.modes import NavMode
from sim.stub.personality import Personality
from sim.stub.vehicle import VehicleCore

UINT16_MAX = 0xFFFF
INT16_MAX = 0x7FFF
GPS_SATELLITES_USED = 10
"""PX4 SITL's SIM_GPS_USED default (src/modules/simulation/sensor_gps_sim)."""

PERIODIC_MESSAGES: tuple[MsgId, ...] = (
    MsgId.HEARTBEAT, MsgId.SYS_STATUS, MsgId.SYSTEM_TIME, MsgId.LOCAL_POSITION_NED,
    MsgId.ATTITUDE, MsgId.ATTITUDE_QUATERNION, MsgId.GLOBAL_POSITION_INT, MsgId.GPS_RAW_INT,
    MsgId.POSITION_TARGET_LOCAL_NED, MsgId.HOME_POSITION, MsgId.EXTENDED_SYS_STATE,
    MsgId.VFR_HUD, MsgId.BATTERY_STATUS, MsgId.CURRENT_MODE)
"""The messages the stub can stream (each personality's ``default_rates_hz`` says which a link
carries at boot)."""

_CURRENT_MODE = mavlink2.MAVLINK_MSG_ID_CURRENT_MODE                      # 436
_AVAILABLE_MODES_MONITOR = mavlink2.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR  # 437
PX4_GPS_UPDATE_HZ = 8.0
"""PX4 SITL's GPS: src/modules/simulation/sensor_gps_sim SensorGpsSim::init schedules every
125 ms; GPS_RAW_INT at "unlimited" rate goes out on each such update, so 8 Hz."""

# PX4 src/modules/mavlink/mavlink_main.cpp Mavlink::configure_streams_to_default, MAVLINK_MODE_
# NORMAL: the GCS link of SITL (udp 14550). Mission Hz; HEARTBEAT is configured apart at 1 Hz.
PX4_NORMAL_RATES_HZ: dict[int, float] = {
    MsgId.HEARTBEAT: 1.0,
    MsgId.SYS_STATUS: 1.0,
    MsgId.EXTENDED_SYS_STATE: 1.0,
    MsgId.GLOBAL_POSITION_INT: 5.0,
    MsgId.LOCAL_POSITION_NED: 1.0,
    MsgId.ATTITUDE: 15.0,
    MsgId.ATTITUDE_QUATERNION: 10.0,
    MsgId.GPS_RAW_INT: 5.0,
    MsgId.VFR_HUD: 4.0,
    MsgId.HOME_POSITION: 0.5,
    MsgId.BATTERY_STATUS: 0.5,
    MsgId.POSITION_TARGET_LOCAL_NED: 1.5,
    _CURRENT_MODE: 0.5,
    _AVAILABLE_MODES_MONITOR: 0.3,
}
# Same function, MAVLINK_MODE_ONBOARD: SITL's API link (udp 14540, the companion's and
# MAVSDK's). GPS_RAW_INT is "unlimited" (-1) there: every GPS update, PX4_GPS_UPDATE_HZ.
PX4_ONBOARD_RATES_HZ: dict[int, float] = {
    MsgId.HEARTBEAT: 1.0,
    MsgId.SYS_STATUS: 5.0,
    MsgId.EXTENDED_SYS_STATE: 5.0,
    MsgId.GLOBAL_POSITION_INT: 50.0,
    MsgId.LOCAL_POSITION_NED: 30.0,
    MsgId.ATTITUDE: 100.0,
    MsgId.ATTITUDE_QUATERNION: 50.0,
    MsgId.GPS_RAW_INT: PX4_GPS_UPDATE_HZ,
    MsgId.VFR_HUD: 10.0,
    MsgId.HOME_POSITION: 0.5,
    MsgId.BATTERY_STATUS: 0.5,
    MsgId.POSITION_TARGET_LOCAL_NED: 10.0,
    MsgId.SYSTEM_TIME: 1.0,
    _CURRENT_MODE: 0.5,
    _AVAILABLE_MODES_MONITOR: 0.3,
}


STREAM_NAMES: dict[str, int] = {MsgId(k).name: int(k) for k in PERIODIC_MESSAGES}
"""Streams ``--rate`` may set (every periodic message the stub builds)."""

_SENSORS = (SysStatusSensor.GYRO_3D | SysStatusSensor.ACCEL_3D | SysStatusSensor.MAG_3D
            | SysStatusSensor.ABSOLUTE_PRESSURE | SysStatusSensor.GPS
            | SysStatusSensor.GEOFENCE | SysStatusSensor.BATTERY)
BASE_CAPABILITIES = int(ProtocolCapability.MAVLINK2 | ProtocolCapability.COMMAND_INT
                        | ProtocolCapability.MISSION_INT
                        | ProtocolCapability.SET_POSITION_TARGET_LOCAL_NED
                        | ProtocolCapability.SET_ATTITUDE_TARGET)
"""AUTOPILOT_VERSION.capabilities of every personality; each adds its parameter-encoding bits
(``Personality.param_capabilities``)."""

_B = mavlink2.MAVLink(None)  # only for its *_encode builders (they hold no link state)


def _clip_int(value: float, lo: int, hi: int) -> int:
    if lo <= value <= hi:  # the usual case (NaN is not): what the clip would give
        return round(value)
    if not math.isfinite(value):
        return 0
    return int(min(max(round(value), lo), hi))


class TelemetryBuilder:
    """Builds each periodic message from the current state (cached per physics time)."""

    def __init__(self, vehicle: VehicleCore, personality: Personality, origin: GeoOrigin,
                 airframe_kind: str, sysid: int) -> None:
        self.vehicle = vehicle
        self.personality = personality
        self.origin = origin
        self.sysid = sysid
        self.airframe_kind = airframe_kind
        self._body_attitude = getattr(vehicle.airframe, "body_attitude", None)
        """An FDM's own attitude and body rates (the JSBSim aircraft), else None: derived."""
        home = origin.to_geodetic(vehicle.home_x_m, vehicle.home_y_m, 0.0)
        self.home_lat_deg, self.home_lon_deg, self.home_alt_m = home
        self._geo_cache: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
        self.builders: dict[int, Callable[[], MAVLinkMessage | None]] = {
            MsgId.HEARTBEAT: self.heartbeat,
            MsgId.SYS_STATUS: self.sys_status,
            MsgId.SYSTEM_TIME: self.system_time,
            MsgId.LOCAL_POSITION_NED: self.local_position_ned,
            MsgId.ATTITUDE: self.attitude,
            MsgId.ATTITUDE_QUATERNION: self.attitude_quaternion,
            MsgId.GPS_RAW_INT: self.gps_raw_int,
            MsgId.GLOBAL_POSITION_INT: self.global_position_int,
            MsgId.POSITION_TARGET_LOCAL_NED: self.position_target_local_ned,
            MsgId.HOME_POSITION: self.home_position,
            MsgId.EXTENDED_SYS_STATE: self.extended_sys_state,
            MsgId.VFR_HUD: self.vfr_hud,
            MsgId.BATTERY_STATUS: self.battery_status,
            MsgId.AUTOPILOT_VERSION: self.autopilot_version,
            MsgId.CURRENT_MODE: self.current_mode,
        }
        self.values: dict[int, Callable[[], tuple[Any, ...]]] = {
            MsgId.HEARTBEAT: self.heartbeat_values,
            MsgId.SYS_STATUS: self.sys_status_values,
            MsgId.LOCAL_POSITION_NED: self.local_position_ned_values,
            MsgId.ATTITUDE: self.attitude_values,
            MsgId.GPS_RAW_INT: self.gps_raw_int_values,
            MsgId.GLOBAL_POSITION_INT: self.global_position_int_values,
            MsgId.EXTENDED_SYS_STATE: self.extended_sys_state_values,
            MsgId.VFR_HUD: self.vfr_hud_values,
        }
        """The streams' field values (``*_encode``'s argument order) for a link's
        ``send_values``: the builder's message without building it (the hot streams)."""

    # -- helpers ---------------------------------------------------------------------------

    def time_boot_ms(self) -> int:
        return int((self.vehicle.t_s - self.vehicle.boot_t_s) * 1000.0) & 0xFFFFFFFF

    def _geodetic(self, s: AirframeState) -> tuple[float, float, float]:
        key = (s.x_m, s.y_m, s.h_m)  # a hovering or parked vehicle converts once
        if self._geo_cache is None or self._geo_cache[0] != key:
            self._geo_cache = (key, self.origin.to_geodetic(s.x_m, s.y_m, s.h_m))
        return self._geo_cache[1]

    def _local(self, s: AirframeState) -> tuple[float, float, float, float, float, float]:
        v = self.vehicle
        north, east, down = enu_to_ned(s.x_m - v.home_x_m, s.y_m - v.home_y_m, s.h_m)
        vn, ve, vd = enu_to_ned(s.east_m_s, s.north_m_s, s.up_m_s)
        return north, east, down, vn, ve, vd

    def battery_remaining_pct(self) -> int:
        # Drains 1 %/min of armed mission time down to 20 %: plausible, never a failsafe.
        v = self.vehicle
        return max(20, 100 - int((v.t_s - v.boot_t_s) / 60.0)) if v.armed else 100

    # -- builders --------------------------------------------------------------------------

    def heartbeat(self) -> MAVLinkMessage:
        return _B.heartbeat_encode(*self.heartbeat_values())

    def heartbeat_values(self) -> tuple[Any, ...]:
        v = self.vehicle
        p = self.personality
        if v.mode is NavMode.TERMINATION:
            status = MavState.FLIGHT_TERMINATION
        else:
            status = MavState.ACTIVE if v.armed else MavState.STANDBY
        return (int(p.vehicle_type(self.airframe_kind)), int(p.autopilot),
                int(p.base_mode(v.armed)), int(p.custom_mode(v.mode)), int(status))

    def sys_status(self) -> MAVLinkMessage:
        return _B.sys_status_encode(*self.sys_status_values())

    def sys_status_values(self) -> tuple[Any, ...]:
        v = self.vehicle
        present = int(_SENSORS | SysStatusSensor.PREARM_CHECK)
        health = int(_SENSORS)
        if v.armed or v.armable():
            health |= int(SysStatusSensor.PREARM_CHECK)
        remaining = self.battery_remaining_pct()
        voltage_mv = int(12000 + 6 * remaining * 10)
        return (present, present, health, 100, voltage_mv, -1, remaining, 0, 0, 0, 0, 0, 0)

    def system_time(self) -> MAVLinkMessage:
        return _B.system_time_encode(int(wall_s() * 1e6), self.time_boot_ms())

    def local_position_ned(self) -> MAVLinkMessage:
        return _B.local_position_ned_encode(*self.local_position_ned_values())

    def local_position_ned_values(self) -> tuple[Any, ...]:
        return (self.time_boot_ms(), *self._local(self.vehicle.state()))

    def attitude(self) -> MAVLinkMessage:
        return _B.attitude_encode(*self.attitude_values())

    def attitude_values(self) -> tuple[Any, ...]:
        if self._body_attitude is not None:
            return (self.time_boot_ms(), *self._body_attitude())
        s = self.vehicle.state()
        yaw = float(heading_enu_to_yaw_ned(s.psi_rad))
        yaw_rate = float(turn_rate_enu_to_yaw_rate_ned(s.turn_rate_rad_s))
        if self.airframe_kind in FIXED_WING_KINDS and not s.on_ground:
            roll = math.atan(s.airspeed_m_s * yaw_rate / GRAVITY_M_S2)  # coordinated turn
            pitch = math.atan2(s.up_m_s, max(s.airspeed_m_s, 1.0))
        else:
            roll = pitch = 0.0
        return (self.time_boot_ms(), roll, pitch, yaw, 0.0, 0.0, yaw_rate)

    def attitude_quaternion(self) -> MAVLinkMessage:
        """The attitude of :meth:`attitude` as PX4 streams it to MAVSDK (Hamilton, w first,
        body FRD to NED; ZYX Euler order)."""
        a = self.attitude()
        cr, sr = math.cos(a.roll / 2.0), math.sin(a.roll / 2.0)
        cp, sp = math.cos(a.pitch / 2.0), math.sin(a.pitch / 2.0)
        cy, sy = math.cos(a.yaw / 2.0), math.sin(a.yaw / 2.0)
        q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
             cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
        return _B.attitude_quaternion_encode(a.time_boot_ms, *q, a.rollspeed, a.pitchspeed,
                                             a.yawspeed, [0.0, 0.0, 0.0, 0.0])

    def gps_raw_int(self) -> MAVLinkMessage:
        return _B.gps_raw_int_encode(*self.gps_raw_int_values())

    def gps_raw_int_values(self) -> tuple[Any, ...]:
        """A healthy 3D fix at the true position, with the accuracies PX4 SITL's simulated GPS
        reports (src/modules/simulation/sensor_gps_sim SensorGpsSim::Run: eph 0.9 m, epv
        1.78 m, hdop 0.7, vdop 1.1, speed variance 0.5, SIM_GPS_USED satellites), in
        GPS_RAW_INT's units (eph/epv = DOP x 100; h_acc, v_acc, vel_acc in mm, mm/s)."""
        s = self.vehicle.state()
        lat, lon, alt = self._geodetic(s)
        ground_m_s = math.hypot(s.east_m_s, s.north_m_s)
        cog_deg = math.degrees(math.atan2(s.east_m_s, s.north_m_s)) % 360.0
        alt_mm = _clip_int(alt * 1000.0, -(2**31), 2**31 - 1)
        return (
            int((self.vehicle.t_s - self.vehicle.boot_t_s) * 1e6),
            mavlink2.GPS_FIX_TYPE_3D_FIX, _clip_int(lat * 1e7, -900_000_000, 900_000_000),
            _clip_int(lon * 1e7, -1_800_000_000, 1_800_000_000), alt_mm, 70, 110,
            _clip_int(ground_m_s * 100.0, 0, UINT16_MAX - 1),
            _clip_int(cog_deg * 100.0, 0, 35999) if ground_m_s > 0.0 else UINT16_MAX,
            GPS_SATELLITES_USED, alt_mm, 900, 1780, 500, 0, 0)

    def global_position_int(self) -> MAVLinkMessage:
        return _B.global_position_int_encode(*self.global_position_int_values())

    def global_position_int_values(self) -> tuple[Any, ...]:
        s = self.vehicle.state()
        lat, lon, alt = self._geodetic(s)
        _, _, _, vn, ve, vd = self._local(s)
        hdg_deg = math.degrees(float(heading_enu_to_yaw_ned(s.psi_rad))) % 360.0
        return (
            self.time_boot_ms(), _clip_int(lat * 1e7, -900_000_000, 900_000_000),
            _clip_int(lon * 1e7, -1_800_000_000, 1_800_000_000),
            _clip_int(alt * 1000.0, -(2**31), 2**31 - 1),
            _clip_int(s.h_m * 1000.0, -(2**31), 2**31 - 1),
            _clip_int(vn * 100.0, -32768, 32767), _clip_int(ve * 100.0, -32768, 32767),
            _clip_int(vd * 100.0, -32768, 32767), _clip_int(hdg_deg * 100.0, 0, 35999))

    def position_target_local_ned(self) -> MAVLinkMessage | None:
        v = self.vehicle
        sp = v.setpoint
        if v.mode is NavMode.OFFBOARD and sp is not None:
            f = sp.local_ned(v.home_x_m, v.home_y_m)
            return _B.position_target_local_ned_encode(
                self.time_boot_ms(), mavlink2.MAV_FRAME_LOCAL_NED, sp.type_mask, f["x"], f["y"],
                f["z"], f["vx"], f["vy"], f["vz"], 0.0, 0.0, 0.0, f["yaw"], f["yaw_rate"])
        if not v.armed:
            return None
        north, east, down = enu_to_ned(*self._anchor_rel())
        mask = int(Mask.VX | Mask.VY | Mask.VZ | Mask.AX | Mask.AY | Mask.AZ | Mask.YAW
                   | Mask.YAW_RATE)
        return _B.position_target_local_ned_encode(
            self.time_boot_ms(), mavlink2.MAV_FRAME_LOCAL_NED, mask, north, east, down,
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _anchor_rel(self) -> tuple[float, float, float]:
        v = self.vehicle
        ax, ay, ah = v.anchor
        return ax - v.home_x_m, ay - v.home_y_m, ah

    def home_position(self) -> MAVLinkMessage:
        return _B.home_position_encode(
            _clip_int(self.home_lat_deg * 1e7, -900_000_000, 900_000_000),
            _clip_int(self.home_lon_deg * 1e7, -1_800_000_000, 1_800_000_000),
            _clip_int(self.home_alt_m * 1000.0, -(2**31), 2**31 - 1),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(wall_s() * 1e6))

    def extended_sys_state(self) -> MAVLinkMessage:
        return _B.extended_sys_state_encode(*self.extended_sys_state_values())

    def extended_sys_state_values(self) -> tuple[Any, ...]:
        return (int(MavVtolState.UNDEFINED), int(self.vehicle.landed_state))

    def vfr_hud(self) -> MAVLinkMessage:
        return _B.vfr_hud_encode(*self.vfr_hud_values())

    def vfr_hud_values(self) -> tuple[Any, ...]:
        s = self.vehicle.state()
        _, _, alt = self._geodetic(s)
        heading = int(math.degrees(float(heading_enu_to_yaw_ned(s.psi_rad))) % 360.0)
        throttle = 0 if s.on_ground or not self.vehicle.armed else 50
        return (s.airspeed_m_s, math.hypot(s.east_m_s, s.north_m_s), heading, throttle, alt,
                s.up_m_s)

    def battery_status(self) -> MAVLinkMessage:
        remaining = self.battery_remaining_pct()
        voltages = [int(12000 + 6 * remaining * 10)] + [UINT16_MAX] * 9
        return _B.battery_status_encode(0, mavlink2.MAV_BATTERY_FUNCTION_ALL,
                                        mavlink2.MAV_BATTERY_TYPE_LIPO, INT16_MAX, voltages,
                                        -1, -1, -1, remaining)

    def current_mode(self) -> MAVLinkMessage | None:
        """PX4 streams/CURRENT_MODE.hpp: custom_mode, its standard mode; the intended mode is
        the same (the stub keeps no separate user intention). None: not sent (ArduPilot)."""
        p = self.personality
        if not p.sends_current_mode:
            return None
        word = p.custom_mode(self.vehicle.mode)
        listed = p.available_modes() or ()
        # Descend and Land share AUTO/LAND: the standard one (Land) is the stub's LAND
        standard = max((m.standard_mode for m in listed if m.custom_mode == word), default=0)
        return _B.current_mode_encode(standard, word, word)

    def autopilot_version(self) -> MAVLinkMessage:
        p = self.personality
        caps = BASE_CAPABILITIES | p.param_capabilities
        return _B.autopilot_version_encode(caps, p.flight_sw_version(), 0, 0, 0,
                                           [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                           0x5354_5542_0000_0000 | self.sysid)


@dataclass
class StreamTable:
    """One link's periodic messages: interval (mission s, None = off) and next due time."""

    intervals_s: dict[int, float | None]
    next_due_s: dict[int, float] = field(default_factory=dict)
    _on: list[tuple[int, float]] = field(default_factory=list, init=False, repr=False,
                                         compare=False)
    """(msg id, interval) of the streams that are on, in table order."""
    _earliest_s: float | None = field(default=None, init=False, repr=False, compare=False)
    """min(next_due_s) as of the last :meth:`due`: a host asks ~13,000 times a second."""
    _started: bool = field(default=False, init=False, repr=False, compare=False)
    """A first :meth:`due` gave every stream that is on its next time (from then on
    next_due_s holds all of them: set_interval keeps it so)."""

    def __post_init__(self) -> None:
        self.intervals_s = {int(k): v for k, v in self.intervals_s.items()}
        self._streams_changed()

    @classmethod
    def from_rates(cls, rates_hz: dict[int, float]) -> StreamTable:
        return cls({k: (1.0 / hz if hz > 0 else None) for k, hz in rates_hz.items()})

    def _streams_changed(self) -> None:
        self._on = [(k, v) for k, v in self.intervals_s.items() if v is not None]
        self._earliest_s = min(self.next_due_s.values(), default=None)

    def set_interval(self, msg_id: int, interval_s: float | None, now_s: float) -> None:
        msg_id = int(msg_id)
        self.intervals_s[msg_id] = interval_s
        if interval_s is None:
            self.next_due_s.pop(msg_id, None)
        else:
            self.next_due_s[msg_id] = now_s  # start the new rate at once
        self._streams_changed()

    def due(self, now_s: float) -> list[int]:
        """Message ids due at ``now_s``; advances their schedules (phase-locked, no bursts)."""
        earliest = self._earliest_s
        if self._started and earliest is not None and earliest > now_s + 1e-9:
            return []  # nothing due
        out: list[int] = []
        next_due = self.next_due_s
        soonest = math.inf
        for msg_id, interval in self._on:
            due = next_due.get(msg_id, now_s)
            if due <= now_s + 1e-9:
                out.append(msg_id)
                due += interval
                if due <= now_s:  # fell behind (stall): restart from now
                    due = now_s + interval
                next_due[msg_id] = due
            soonest = min(soonest, due)
        self._earliest_s = soonest if soonest < math.inf else None
        self._started = True
        return out

    def next_time_s(self) -> float | None:
        # next_due_s holds the streams that are on (set_interval drops a stream turned off)
        return self._earliest_s
