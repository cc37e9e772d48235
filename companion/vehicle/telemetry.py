"""One vehicle's telemetry as the companion knows it, in the fleet frame, with arrival stamps.

Positions are placed in the fleet frame from GLOBAL_POSITION_INT about the fleet's geodetic
origin (real vehicles' local NED origins differ); heading from ATTITUDE (NED yaw -> ENU psi
through companion.frames); airspeed from VFR_HUD; mode and armed state from the autopilot's
HEARTBEAT. Every sample carries its monotonic arrival time (which judges staleness) and the
vehicle's own time_boot_ms (which gives the guidance its dt). Non-finite or out-of-range fields
are rejected and counted, never stored.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from companion.config.geo import GeoOrigin
from companion.frames import ned_to_enu, yaw_ned_to_heading_enu
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.enums import MavAutopilot, MavModeFlag
from companion.mavlink.px4_modes import Px4MainMode, unpack_custom_mode

AUTOPILOT_COMPID = 1


@dataclass
class PositionSample:
    x_m: float
    y_m: float
    h_m: float
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float
    """Up positive."""
    boot_s: float
    """The vehicle's time_boot_ms / 1000 (mission seconds since its boot)."""
    arrival_s: float
    """Monotonic wall clock at arrival."""


@dataclass
class TelemetryState:
    """Latest telemetry of one vehicle (expected sysid, autopilot compid 1)."""

    sysid: int
    origin: GeoOrigin
    position: PositionSample | None = None
    heading_rad: float | None = None
    heading_arrival_s: float | None = None
    airspeed_m_s: float | None = None
    heartbeat_arrival_s: float | None = None
    autopilot: int | None = None
    vehicle_type: int | None = None
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    wrong_sysids: Counter[int] = field(default_factory=Counter)
    rejects: Counter[str] = field(default_factory=Counter)
    counts: Counter[str] = field(default_factory=Counter)

    # -- ingest ------------------------------------------------------------------------------

    def update(self, msg: MAVLinkMessage, arrival_s: float) -> str | None:
        """Take one message from the link. Returns its type if it was used, else None."""
        kind = str(msg.get_type())
        if msg.get_srcComponent() != AUTOPILOT_COMPID:
            return None
        if msg.get_srcSystem() != self.sysid:
            if kind == "HEARTBEAT":
                self.wrong_sysids[msg.get_srcSystem()] += 1
            return None
        handler = _HANDLERS.get(kind)
        if handler is None:
            return None
        try:
            ok = handler(self, msg, arrival_s)
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            self.rejects[kind] += 1
            return None
        self.counts[kind] += 1
        return kind

    def _heartbeat(self, msg: MAVLinkMessage, arrival_s: float) -> bool:
        if msg.autopilot == MavAutopilot.INVALID:
            return False  # not an autopilot (a gimbal, a companion)
        self.heartbeat_arrival_s = arrival_s
        self.autopilot = int(msg.autopilot)
        self.vehicle_type = int(msg.type)
        self.base_mode = int(msg.base_mode)
        self.custom_mode = int(msg.custom_mode)
        self.system_status = int(msg.system_status)
        return True

    def _global_position(self, msg: MAVLinkMessage, arrival_s: float) -> bool:
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
        if not (-90 <= lat <= 90 and -180 <= lon <= 180) or (msg.lat == 0 and msg.lon == 0):
            return False
        x, y, h = self.origin.to_enu_m(lat, lon, msg.alt * 1e-3)
        vx, vy, vz = ned_to_enu(msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)
        values = (x, y, h, vx, vy, vz)
        if not all(math.isfinite(v) for v in values):
            return False
        self.position = PositionSample(x, y, h, vx, vy, vz, msg.time_boot_ms * 1e-3, arrival_s)
        return True

    def _attitude(self, msg: MAVLinkMessage, arrival_s: float) -> bool:
        if not math.isfinite(msg.yaw) or abs(msg.yaw) > 2 * math.pi + 1e-6:
            return False
        self.heading_rad = float(yaw_ned_to_heading_enu(float(msg.yaw)))
        self.heading_arrival_s = arrival_s
        return True

    def _vfr_hud(self, msg: MAVLinkMessage, arrival_s: float) -> bool:
        if not (math.isfinite(msg.airspeed) and 0 <= msg.airspeed < 200):
            return False
        self.airspeed_m_s = float(msg.airspeed)
        return True

    # -- queries -----------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MavModeFlag.SAFETY_ARMED)

    @property
    def px4_mode(self) -> tuple[int, int]:
        return unpack_custom_mode(self.custom_mode)

    @property
    def in_offboard(self) -> bool:
        return self.px4_mode[0] == Px4MainMode.OFFBOARD

    def heartbeat_age_s(self, now_s: float, time_scale: float) -> float:
        """Mission seconds since the last autopilot HEARTBEAT (inf if none)."""
        if self.heartbeat_arrival_s is None:
            return math.inf
        return (now_s - self.heartbeat_arrival_s) * time_scale

    def state_age_s(self, now_s: float, time_scale: float) -> float:
        """Mission seconds since the older of position and heading arrived (inf if none)."""
        if self.position is None or self.heading_arrival_s is None:
            return math.inf
        return (now_s - min(self.position.arrival_s, self.heading_arrival_s)) * time_scale


_HANDLERS = {
    "HEARTBEAT": TelemetryState._heartbeat,
    "GLOBAL_POSITION_INT": TelemetryState._global_position,
    "ATTITUDE": TelemetryState._attitude,
    "VFR_HUD": TelemetryState._vfr_hud,
}
