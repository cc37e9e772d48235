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
from companion.mavlink.enums import AUTOPILOT_COMPID, MavAutopilot, MavLandedState, MavModeFlag
from companion.mavlink.px4_modes import Px4MainMode, unpack_custom_mode

LANDED_FOR_S = 2.0
"""Mission seconds on the ground (EXTENDED_SYS_STATE ON_GROUND) before a commanded vehicle is
given up: a single ON_GROUND in flight is a land detector's hiccup, not a landing."""
LANDED_STATE_MAX_AGE_S = 3.0
"""An EXTENDED_SYS_STATE older than this (mission s; the companion asks for 1 Hz) is stale."""


@dataclass(frozen=True)
class Blocker:
    """Why a vehicle may not be engaged now; ``final``: give up one being commanded."""

    reason: str
    final: bool = False
HEARTBEAT_REORDER_WINDOW_S = 0.5
"""Mission seconds after a HEARTBEAT within which one whose MAVLink sequence number is 1..127
behind it is taken for an older one that was overtaken on the way (a reordering link): its
mode is older than what is known, so it is dropped (``out_of_order``). Heartbeats come at
1 Hz; within half a period the sequence has moved by far less than 128 frames, so the
comparison is safe from wrap-around and losses. Later, or further back, a HEARTBEAT is taken
(a reboot starts the sequence again)."""
HEARTBEAT_STALE_FACTOR = 3.0
"""The link counts as lost when no frame of the autopilot came for the heartbeat timeout, or
no HEARTBEAT for this many heartbeat timeouts. Liveness by the newest frame: at 1 Hz a
heartbeat timeout of 3 s is three lost datagrams, so a link losing 30 % of them was declared
lost about once a minute while its 10-50 Hz telemetry kept coming (the fault matrix's loss-30
row); the heartbeat alone still bounds how old the known mode may grow."""
REBOOT_BACKSTEP_S = 10.0
"""A position whose time_boot_ms is less than this far behind the stored one is an overtaken
datagram (dropped); further back is a reboot (taken)."""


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
    frame_arrival_s: float | None = None
    """Monotonic arrival of the newest frame of this autopilot, of any message."""
    autopilot: int | None = None
    vehicle_type: int | None = None
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    local_ned_m: tuple[float, float, float] | None = None
    """The autopilot's own LOCAL_POSITION_NED (its EKF origin, not the fleet's)."""
    local_arrival_s: float | None = None
    home_alt_amsl_m: float | None = None
    """HOME_POSITION altitude, when the autopilot sent one."""
    landed_state: int | None = None
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE; None: never reported)."""
    landed_arrival_s: float | None = None
    """Monotonic arrival of the latest landed state."""
    landed_since_s: float | None = None
    """Monotonic arrival of the first of the current run of not-IN_AIR landed states."""
    wrong_sysids: Counter[int] = field(default_factory=Counter)
    rejects: Counter[str] = field(default_factory=Counter)
    counts: Counter[str] = field(default_factory=Counter)
    out_of_order: Counter[str] = field(default_factory=Counter)
    """Messages dropped because newer ones had already arrived (also counted in rejects)."""
    heartbeat_seq: int | None = None
    """Sequence number of the newest HEARTBEAT taken."""
    reorder_window_s: float = HEARTBEAT_REORDER_WINDOW_S
    """HEARTBEAT_REORDER_WINDOW_S in wall seconds (the session divides by the time scale)."""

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
        self.frame_arrival_s = arrival_s
        if kind == "HEARTBEAT" and self._overtaken(int(msg.get_seq()), arrival_s):
            self.out_of_order[kind] += 1  # a mode older than the one known: never act on it
            self.rejects[kind] += 1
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

    def _overtaken(self, seq: int, arrival_s: float) -> bool:
        last, at = self.heartbeat_seq, self.heartbeat_arrival_s
        return (last is not None and at is not None and 0 < (last - seq) % 256 < 128
                and arrival_s - at < self.reorder_window_s)

    def _heartbeat(self, msg: MAVLinkMessage, arrival_s: float) -> bool:
        if msg.autopilot == MavAutopilot.INVALID:
            return False  # not an autopilot (a gimbal, a companion)
        self.heartbeat_seq = int(msg.get_seq())
        self.record_heartbeat(arrival_s, autopilot=int(msg.autopilot),
                              vehicle_type=int(msg.type), base_mode=int(msg.base_mode),
                              custom_mode=int(msg.custom_mode),
                              system_status=int(msg.system_status))
        return True

    def _global_position(self, msg: MAVLinkMessage, arrival_s: float) -> bool:
        north, east, down = msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01
        return self.record_position(arrival_s, lat_deg=msg.lat * 1e-7, lon_deg=msg.lon * 1e-7,
                                    alt_amsl_m=msg.alt * 1e-3, north_m_s=north,
                                    east_m_s=east, down_m_s=down,
                                    boot_s=msg.time_boot_ms * 1e-3)

    def _attitude(self, msg: MAVLinkMessage, arrival_s: float) -> bool:
        return self.record_yaw(arrival_s, float(msg.yaw))

    def _vfr_hud(self, msg: MAVLinkMessage, arrival_s: float) -> bool:
        return self.record_airspeed(float(msg.airspeed))

    def _local_position(self, msg: MAVLinkMessage, arrival_s: float) -> bool:
        values = (float(msg.x), float(msg.y), float(msg.z))
        if not all(math.isfinite(v) and abs(v) < 1e7 for v in values):
            return False
        self.local_ned_m = values
        self.local_arrival_s = arrival_s
        return True

    def _home_position(self, msg: MAVLinkMessage, arrival_s: float) -> bool:
        alt = msg.altitude * 1e-3
        if not math.isfinite(alt) or abs(alt) > 1e5:
            return False
        self.home_alt_amsl_m = alt
        return True

    def _extended_sys_state(self, msg: MAVLinkMessage, arrival_s: float) -> bool:
        return self.record_landed_state(int(msg.landed_state), arrival_s)

    # -- ingest without MAVLink messages (links that decode for us: MAVSDK) ------------------

    def record_landed_state(self, landed_state: int, arrival_s: float) -> bool:
        if landed_state not in tuple(MavLandedState):
            return False
        if landed_state == MavLandedState.IN_AIR:
            self.landed_since_s = None
        elif self.landed_since_s is None or self.landed_state == MavLandedState.IN_AIR:
            self.landed_since_s = arrival_s
        self.landed_state = landed_state
        self.landed_arrival_s = arrival_s
        return True

    def record_heartbeat(self, arrival_s: float, *, autopilot: int, vehicle_type: int,
                         base_mode: int, custom_mode: int, system_status: int) -> None:
        self.heartbeat_arrival_s = arrival_s
        self.autopilot = autopilot
        self.vehicle_type = vehicle_type
        self.base_mode = base_mode
        self.custom_mode = custom_mode
        self.system_status = system_status

    def record_position(self, arrival_s: float, *, lat_deg: float, lon_deg: float,
                        alt_amsl_m: float, north_m_s: float, east_m_s: float,
                        down_m_s: float, boot_s: float) -> bool:
        """A geodetic position and NED velocity; False (not stored) when out of range."""
        if not (-90 <= lat_deg <= 90 and -180 <= lon_deg <= 180) \
                or (lat_deg == 0 and lon_deg == 0):
            return False
        x, y, h = self.origin.to_enu_m(lat_deg, lon_deg, alt_amsl_m)
        vx, vy, vz = ned_to_enu(north_m_s, east_m_s, down_m_s)
        values = (x, y, h, vx, vy, vz, boot_s)
        if not all(math.isfinite(v) for v in values):
            return False
        last = self.position
        if last is not None and last.boot_s - REBOOT_BACKSTEP_S < boot_s < last.boot_s:
            self.out_of_order["position"] += 1  # overtaken on the way: older than the one held
            return False
        self.position = PositionSample(x, y, h, vx, vy, vz, boot_s, arrival_s)
        return True

    def record_yaw(self, arrival_s: float, yaw_ned_rad: float) -> bool:
        if not math.isfinite(yaw_ned_rad) or abs(yaw_ned_rad) > 2 * math.pi + 1e-6:
            return False
        self.heading_rad = float(yaw_ned_to_heading_enu(yaw_ned_rad))
        self.heading_arrival_s = arrival_s
        return True

    def record_airspeed(self, airspeed_m_s: float) -> bool:
        if not (math.isfinite(airspeed_m_s) and 0 <= airspeed_m_s < 200):
            return False
        self.airspeed_m_s = airspeed_m_s
        return True

    # -- queries -----------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MavModeFlag.SAFETY_ARMED)

    def engage_blocker(self, now_s: float, time_scale: float) -> Blocker | None:
        """Why the companion must not take control of this vehicle now (None: it is armed and
        in the air): it never commands a disarmed or landed vehicle. ``final``: a vehicle the
        companion commands is given up (disarmed, or on the ground for LANDED_FOR_S); the
        rest (unknown or stale landed state, TAKEOFF / LANDING, a moment on the ground, which
        ArduPlane's is_flying() and PX4's land detector report in flight now and then) only
        keep it from being engaged."""
        if not self.armed:
            return Blocker("disarmed", final=True)
        if self.landed_state is None or self.landed_arrival_s is None:
            return Blocker("landed state unknown (no EXTENDED_SYS_STATE)")
        if (now_s - self.landed_arrival_s) * time_scale > LANDED_STATE_MAX_AGE_S:
            return Blocker("landed state stale (EXTENDED_SYS_STATE stopped)")
        if self.landed_state != MavLandedState.IN_AIR:
            since = self.landed_since_s if self.landed_since_s is not None else now_s
            on_ground = (self.landed_state == MavLandedState.ON_GROUND
                         and (now_s - since) * time_scale >= LANDED_FOR_S)
            return Blocker(f"landed state {MavLandedState(self.landed_state).name}",
                           final=on_ground)
        return None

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

    def link_age_s(self, now_s: float, time_scale: float) -> float:
        """Mission seconds since the newest frame of the autopilot (inf if none)."""
        if self.frame_arrival_s is None:
            return math.inf
        return (now_s - self.frame_arrival_s) * time_scale

    def link_lost(self, now_s: float, time_scale: float, timeout_s: float) -> bool:
        """No frame of the autopilot for ``timeout_s`` mission seconds, or no HEARTBEAT for
        HEARTBEAT_STALE_FACTOR times that (see the constant)."""
        return (self.link_age_s(now_s, time_scale) > timeout_s
                or self.heartbeat_age_s(now_s, time_scale) > HEARTBEAT_STALE_FACTOR * timeout_s)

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
    "LOCAL_POSITION_NED": TelemetryState._local_position,
    "HOME_POSITION": TelemetryState._home_position,
    "EXTENDED_SYS_STATE": TelemetryState._extended_sys_state,
}
