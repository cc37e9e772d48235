"""The ArduPilot personality: ArduCopter (``--airframe multicopter``) and ArduPlane
(``--airframe fixed-wing``) as seen over MAVLink, after docs/mavlink-notes.md 2.4 and the
ArduPilot sources' command handlers: modes by plain number, GUIDED (Copter velocity / position
targets with GUID_TIMEOUT; Plane GUIDED_CHANGE_* commands), C-cast parameters, the fence. Its
parameter tables (names per release): ``sim.stub.ardupilot_params``."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from companion.mavlink.dialect import mavlink2
from companion.mavlink.enums import (
    HEADING_TYPE_COURSE_OVER_GROUND,
    HEADING_TYPE_HEADING,
    SPEED_TYPE_AIRSPEED,
    SPEED_TYPE_GROUNDSPEED,
    MavAutopilot,
    MavCmd,
    MavModeFlag,
    MavResult,
    MavType,
    MsgId,
)
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.params import CAP_PARAM_FLOAT, ParamEncoding
from companion.mavlink.standard_modes import (
    MODE_PROPERTY_NOT_USER_SELECTABLE,
    STANDARD_MODE_NON_STANDARD,
)
from sim.stub.ardupilot_params import (
    AIRSPEED_RENAME,
    COPTER_FENCE_ACTIONS,
    COPTER_PARAMS,
    COPTER_VIEW,
    FENCE_VIEW,
    INT16,
    MAV_SYSID_RENAME,
    PLANE_FENCE_ACTIONS,
    PLANE_PARAMS,
    PLANE_PARAMS_4_4,
    PLANE_PARAMS_4_5,
    PLANE_TAKEOFF_PARAMS,
    PLANE_TAKEOFF_VIEW,
    PLANE_VIEW_4_4,
    PLANE_VIEW_4_5,
    fence_params,
    gcs_failsafe_params,
)
from sim.stub.modes import FailsafeAction, NavMode
from sim.stub.params import ParamReader, ParamSpec, ParamStore, ParamView
from sim.stub.personality import (
    ARM_FORCE_MAGIC,
    REPOSITION_FLAG_CHANGE_MODE,
    CommandRequest,
    ModeEntry,
    command_lat_lon,
    custom_mode_base_mode,
    finite_int,
)
from sim.stub.setpoint import Setpoint

if TYPE_CHECKING:
    from sim.stub.vehicle import VehicleCore

SPEED_RESET_TO_CRUISE = -2.0
"""ArduPlane ``do_change_speed``: airspeed -2 returns to AIRSPEED_CRUISE."""
MIN_HEADING_ACCEL_M_S2 = 0.05
"""ArduPlane: ``target_heading_accel_limit = MAX(param3, 0.05)``."""
_F = mavlink2
ALT_FRAMES_AMSL = (_F.MAV_FRAME_GLOBAL, _F.MAV_FRAME_GLOBAL_INT)
ALT_FRAMES_ABOVE_HOME = (_F.MAV_FRAME_GLOBAL_RELATIVE_ALT, _F.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                         _F.MAV_FRAME_GLOBAL_TERRAIN_ALT, _F.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)

COPTER_MODES: dict[NavMode, tuple[int, str]] = {
    NavMode.STABILIZED: (0, "STABILIZE"),
    NavMode.ACRO: (1, "ACRO"),
    NavMode.ALTITUDE: (2, "ALT_HOLD"),
    NavMode.MISSION: (3, "AUTO"),
    NavMode.GUIDED: (4, "GUIDED"),
    NavMode.HOLD: (5, "LOITER"),
    NavMode.RETURN: (6, "RTL"),
    NavMode.LAND: (9, "LAND"),
    NavMode.POSITION: (16, "POSHOLD"),
    NavMode.BRAKE: (17, "BRAKE"),
}
PLANE_MODES: dict[NavMode, tuple[int, str]] = {
    NavMode.MANUAL: (0, "MANUAL"),
    NavMode.STABILIZED: (2, "STABILIZE"),
    NavMode.ACRO: (4, "ACRO"),
    NavMode.MISSION: (10, "AUTO"),
    NavMode.RETURN: (11, "RTL"),
    NavMode.HOLD: (12, "LOITER"),
    NavMode.TAKEOFF: (13, "TAKEOFF"),
    NavMode.GUIDED: (15, "GUIDED"),
}
COPTER_GUIDED = 4
PLANE_GUIDED = 15
AVAILABLE_MODES_SINCE = FirmwareVersion(4, 7, 0)
PLANE_MODE_LIST = ((0, "MANUAL"), (1, "CIRCLE"), (2, "STABILIZE"), (3, "TRAINING"), (4, "ACRO"),
                   (5, "FBWA"), (6, "FBWB"), (7, "CRUISE"), (8, "AUTOTUNE"), (10, "AUTO"),
                   (11, "RTL"), (12, "LOITER"), (14, "AVOID_ADSB"), (15, "GUIDED"),
                   (16, "INITIALISING"), (13, "TAKEOFF"))
"""ArduPlane's AVAILABLE_MODES order (GCS_MAVLINK_Plane::send_available_mode, a build without
quadplane, soaring or AUTOLAND)."""
COPTER_MODE_LIST = ((0, "STABILIZE"), (1, "ACRO"), (2, "ALT_HOLD"), (3, "AUTO"), (4, "GUIDED"),
                    (5, "LOITER"), (6, "RTL"), (7, "CIRCLE"), (9, "LAND"), (16, "POSHOLD"),
                    (17, "BRAKE"), (21, "SMART_RTL"))
"""ArduCopter's list: not read in its source; modelled as Plane's (non-standard, numbers)."""

ARDUPILOT_DEFAULT_FIRMWARE = FirmwareVersion(4, 7, 0)
"""The release the ArduPilot stub reports unless told (``sim stub --firmware``)."""
ARDUPILOT_FIRMWARES = (FirmwareVersion(4, 4, 4), FirmwareVersion(4, 5, 7),
                       FirmwareVersion(4, 6, 3), ARDUPILOT_DEFAULT_FIRMWARE)
"""Releases the ArduPilot stub can stand in for: before the 4.5 airspeed parameter rename
(ArduPilot PR #26025), after it, and 4.7 with AVAILABLE_MODES (PR #28566) and MAV_GCS_SYSID
(PR #29617)."""

# libraries/GCS_MAVLink/GCS_MAVLink_Parameters.cpp AP_MAV_DEFAULT_STREAM_RATE_*: Copter all 0
ARDUCOPTER_RATES_HZ: dict[int, float] = {
    MsgId.HEARTBEAT: 1.0,  # GCS_MAVLINK::update_send: HEARTBEAT at 1 Hz on every port, always
}
"""ArduCopter's default streams (SRx_* / MAVx_* all 0): nothing but HEARTBEAT until a client
asks (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM)."""
# libraries/GCS_MAVLink/GCS_MAVLink_Parameters.cpp: Plane 1 Hz for each stream group
ARDUPLANE_RATES_HZ: dict[int, float] = {
    MsgId.HEARTBEAT: 1.0,
    MsgId.SYS_STATUS: 1.0,           # EXT_STAT
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,  # EXT_STAT (sent once the stub builds it)
    MsgId.GLOBAL_POSITION_INT: 1.0,  # POSITION
    MsgId.LOCAL_POSITION_NED: 1.0,   # POSITION
    MsgId.ATTITUDE: 1.0,             # EXTRA1
    MsgId.VFR_HUD: 1.0,              # EXTRA2
    MsgId.SYSTEM_TIME: 1.0,          # EXTRA3
    MsgId.BATTERY_STATUS: 1.0,       # EXTRA3
}
"""ArduPlane's default streams: RAW_SENS .. EXTRA3 at 1 Hz (PARAMS 10 Hz is the parameter
queue). EXTENDED_SYS_STATE, HOME_POSITION and POSITION_TARGET_* are in no default stream: a
client requests them."""


def _refusal(result: MavResult) -> MavResult:
    """ArduPilot answers a refused arm / mode change with FAILED."""
    return MavResult.FAILED if result == MavResult.TEMPORARILY_REJECTED else result


class ArduPilotPersonality:
    """ArduCopter / ArduPlane 4.5 as seen over MAVLink."""

    name = "ardupilot"
    autopilot = MavAutopilot.ARDUPILOTMEGA
    guided_resets_targets = True
    param_encoding = ParamEncoding.C_CAST
    param_capabilities = CAP_PARAM_FLOAT

    def __init__(self, airframe_kind: str, firmware: FirmwareVersion | None = None) -> None:
        if airframe_kind not in ("multicopter", "fixed-wing"):
            raise ValueError(f"ardupilot personality: no airframe {airframe_kind!r}")
        self.airframe_kind = airframe_kind
        self.firmware = firmware or ARDUPILOT_DEFAULT_FIRMWARE
        self.plane = airframe_kind == "fixed-wing"
        self.modes = PLANE_MODES if self.plane else COPTER_MODES
        self._rates_hz = ARDUPLANE_RATES_HZ if self.plane else ARDUCOPTER_RATES_HZ
        self._by_number = {number: mode for mode, (number, _) in self.modes.items()}

    def default_rates_hz(self, link_name: str) -> dict[int, float]:
        """The same streams on every port (SRx_ / MAVx_ per serial port, all alike)."""
        return dict(self._rates_hz)

    def vehicle_type(self, airframe_kind: str) -> MavType:
        return MavType.FIXED_WING if self.plane else MavType.QUADROTOR

    def custom_mode(self, mode: NavMode) -> int:
        return self.modes.get(mode, self.modes[NavMode.HOLD])[0]

    def mode_name(self, mode: NavMode) -> str:
        entry = self.modes.get(mode)
        return entry[1] if entry is not None else mode.value.upper()

    def base_mode(self, armed: bool) -> int:
        return custom_mode_base_mode(armed)

    def mode_from_number(self, number: int) -> NavMode | None:
        return self._by_number.get(number)

    def mode_from_set_mode(self, base_mode: int, custom_mode: int) -> NavMode | None:
        if not base_mode & MavModeFlag.CUSTOM_MODE_ENABLED:
            return None
        return self.mode_from_number(custom_mode)

    def param_specs(self, airframe_kind: str, sysid: int) -> list[ParamSpec]:
        sysid_name = "MAV_SYSID" if self.firmware >= MAV_SYSID_RENAME else "SYSID_THISMAV"
        own = [ParamSpec(sysid_name, INT16, sysid, 1, 255, "system id (after restart)")]
        extra = [*fence_params(self.plane), *gcs_failsafe_params(self.plane, self.firmware)]
        if not self.plane:
            return [*own, *COPTER_PARAMS, *extra]
        renamed = self.firmware >= AIRSPEED_RENAME
        return [*own, *(PLANE_PARAMS_4_5 if renamed else PLANE_PARAMS_4_4), *PLANE_PARAMS,
                *PLANE_TAKEOFF_PARAMS, *extra]

    def vehicle_params(self, store: ParamStore) -> ParamReader:
        if not self.plane:
            return ParamView(store, {**COPTER_VIEW, **FENCE_VIEW})
        view = PLANE_VIEW_4_5 if self.firmware >= AIRSPEED_RENAME else PLANE_VIEW_4_4
        return ParamView(store, {**view, **PLANE_TAKEOFF_VIEW, **FENCE_VIEW})

    def filter_setpoint(self, setpoint: Setpoint,
                        vehicle: VehicleCore) -> tuple[Setpoint | None, str | None]:
        if vehicle.mode is not NavMode.GUIDED:
            return None, "not_guided"
        if self.plane:
            return None, "plane_ignored"
        return setpoint, None

    def offboard_loss_action(self, params: ParamReader) -> FailsafeAction:
        return FailsafeAction.HOLD  # no offboard mode: never used

    def datalink_loss_action(self, params: ParamReader) -> FailsafeAction | None:
        return None  # FS_GCS_ENABLE not modelled

    def fence_action(self, params: ParamReader) -> FailsafeAction | None:
        if params.get_int("FENCE_ENABLE") != 1:
            return None
        table = PLANE_FENCE_ACTIONS if self.plane else COPTER_FENCE_ACTIONS
        return table.get(params.get_int("FENCE_ACTION"), FailsafeAction.WARN)

    def flight_sw_version(self) -> int:
        return self.firmware.word

    # -- the standard modes protocol (ArduPilot PR #28566, 4.7) --------------------------------

    unknown_message_result = MavResult.FAILED
    """GCS_MAVLINK::handle_command_request_message: an id it has no ap_message for."""
    sends_current_mode = False
    """No MSG_CURRENT_MODE in GCS_MAVLINK::try_send_message: the mode is in HEARTBEAT only."""

    def available_modes(self) -> tuple[ModeEntry, ...] | None:
        # ArduPlane GCS_MAVLINK_Plane::send_available_mode: every mode NON_STANDARD, the
        # mode number as custom_mode, Mode::name(); INITIALISING not user-selectable
        if self.firmware < AVAILABLE_MODES_SINCE:
            return None
        listed = PLANE_MODE_LIST if self.plane else COPTER_MODE_LIST
        return tuple(ModeEntry(STANDARD_MODE_NON_STANDARD, number,
                               MODE_PROPERTY_NOT_USER_SELECTABLE if name == "INITIALISING"
                               else 0, name)
                     for number, name in listed)

    def failsafe_delay_s(self, params: ParamReader) -> float:
        return 0.0

    def on_guided_entry(self, vehicle: VehicleCore) -> None:
        return None  # guided_resets_targets clears the targets; it loiters until a course

    def handle_command(
            self, request: CommandRequest, vehicle: VehicleCore) -> MavResult | None:
        p = request.params
        cmd = request.command
        if cmd == MavCmd.COMPONENT_ARM_DISARM:
            arm = finite_int(p[0])
            force = finite_int(p[1]) == ARM_FORCE_MAGIC
            if arm == 1:
                return _refusal(vehicle.request_arm(force))
            if arm == 0:
                return _refusal(vehicle.request_disarm(force))
            return MavResult.DENIED
        if cmd == MavCmd.DO_SET_MODE:
            base, number = finite_int(p[0]), finite_int(p[1])
            if base is None or number is None or not base & MavModeFlag.CUSTOM_MODE_ENABLED:
                return MavResult.DENIED
            mode = self.mode_from_number(number)
            if mode is None:
                vehicle.statustext_warning(f"Unknown mode {number}")
                return MavResult.FAILED
            return _refusal(vehicle.request_mode(mode))
        if cmd == MavCmd.NAV_TAKEOFF:
            if self.plane:
                return MavResult.FAILED  # a plane takes off in AUTO / TAKEOFF mode
            return vehicle.request_guided_takeoff(p[6] if math.isfinite(p[6]) else 0.0)
        if cmd == MavCmd.NAV_LAND:
            return MavResult.UNSUPPORTED if self.plane else _refusal(
                vehicle.request_mode(NavMode.LAND))
        if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            return _refusal(vehicle.request_mode(NavMode.RETURN))
        if cmd == MavCmd.DO_REPOSITION:
            return self._reposition(request, vehicle)
        if self.plane and cmd in (MavCmd.GUIDED_CHANGE_SPEED, MavCmd.GUIDED_CHANGE_ALTITUDE,
                                  MavCmd.GUIDED_CHANGE_HEADING):
            return self._guided_slew(request, vehicle)
        if self.plane and cmd == MavCmd.DO_CHANGE_SPEED:
            return self._plane_change_speed(p, vehicle)
        return None

    def _reposition(self, request: CommandRequest, vehicle: VehicleCore) -> MavResult:
        """DO_REPOSITION: GUIDED to the point (Copter hovers there, Plane loiters about it).
        COMMAND_INT frames 0/5 AMSL, 3/6/10/11 above home; a COMMAND_LONG is read as above
        home (the stub's choice, as for GUIDED_CHANGE_ALTITUDE)."""
        p = request.params
        flags = finite_int(p[1]) or 0
        change_mode = bool(flags & REPOSITION_FLAG_CHANGE_MODE)
        in_guided = vehicle.mode is NavMode.GUIDED
        # ArduCopter GCS_MAVLink_Copter.cpp handle_command_int_do_reposition: DENIED
        if not self.plane and not in_guided and not change_mode:
            return MavResult.DENIED
        lat, lon = command_lat_lon(request)
        frame = request.frame if request.is_int else _F.MAV_FRAME_GLOBAL_RELATIVE_ALT
        if (lat is None or lon is None or not -90.0 <= lat <= 90.0
                or not -180.0 <= lon <= 180.0 or not math.isfinite(p[6])
                or frame not in (*ALT_FRAMES_AMSL, *ALT_FRAMES_ABOVE_HOME)):
            return MavResult.DENIED  # bad location or frame (both vehicles)
        # ArduPlane GCS_MAVLink_Plane.cpp handle_command_int_do_reposition: FAILED
        if not in_guided and not change_mode:
            return MavResult.FAILED
        if not in_guided and vehicle.request_mode(NavMode.GUIDED) != MavResult.ACCEPTED:
            return MavResult.FAILED
        h = p[6] - vehicle.home_alt_amsl_m if frame in ALT_FRAMES_AMSL else p[6]
        x, y, _ = vehicle.geo_target(lat, lon, None)
        vehicle.reposition(x, y, h)
        return MavResult.ACCEPTED
    def _plane_change_speed(self, p: tuple[float, ...], vehicle: VehicleCore) -> MavResult:
        """ArduPlane's ``handle_command_DO_CHANGE_SPEED`` and ``Plane::do_change_speed``."""
        # ArduPlane/GCS_MAVLink_Plane.cpp handle_command_DO_CHANGE_SPEED: GUIDED or AUTO only
        if vehicle.mode not in (NavMode.GUIDED, NavMode.MISSION):
            return MavResult.FAILED
        kind, speed, throttle = finite_int(p[0]), p[1], p[2]
        if kind == SPEED_TYPE_AIRSPEED and speed == SPEED_RESET_TO_CRUISE:
            return vehicle.guided_set_airspeed(None)
        lo, hi = vehicle.params.get("FW_AIRSPD_MIN"), vehicle.params.get("FW_AIRSPD_MAX")
        if kind == SPEED_TYPE_AIRSPEED and math.isfinite(speed) and lo <= speed <= hi:
            return vehicle.guided_set_airspeed(speed)
        if kind == SPEED_TYPE_GROUNDSPEED and math.isfinite(speed):
            return MavResult.ACCEPTED  # sets the minimum groundspeed (not modelled)
        # ArduPlane/commands_logic.cpp Plane::do_change_speed: else a throttle 0 < t <= 100
        if math.isfinite(throttle) and 0.0 < throttle <= 100.0:
            return MavResult.ACCEPTED  # throttle not modelled
        return MavResult.FAILED

    def _guided_slew(self, request: CommandRequest, vehicle: VehicleCore) -> MavResult:
        """ArduPlane's ``handle_command_int_guided_slew_commands``."""
        # ArduPlane/GCS_MAVLink_Plane.cpp handle_command_int_guided_slew_commands: not GUIDED
        if vehicle.mode is not NavMode.GUIDED:
            return MavResult.FAILED
        p = request.params
        cmd = request.command
        if cmd == MavCmd.GUIDED_CHANGE_SPEED:
            if finite_int(p[0]) != SPEED_TYPE_AIRSPEED:  # airspeed only
                return MavResult.DENIED
            lo = vehicle.params.get("FW_AIRSPD_MIN")
            hi = vehicle.params.get("FW_AIRSPD_MAX")
            # ArduPlane/mode_guided.cpp ModeGuided::handle_change_airspeed: false -> FAILED
            if not (math.isfinite(p[1]) and lo <= p[1] <= hi):
                return MavResult.FAILED
            return vehicle.guided_set_airspeed(p[1])
        if cmd == MavCmd.GUIDED_CHANGE_ALTITUDE:
            alt = p[6]
            if not math.isfinite(alt) or alt in (0.0, -1.0):
                return MavResult.DENIED
            frame = request.frame if request.is_int else _F.MAV_FRAME_GLOBAL_RELATIVE_ALT
            if frame in ALT_FRAMES_AMSL:
                h = alt - vehicle.home_alt_amsl_m
            elif frame in ALT_FRAMES_ABOVE_HOME:
                h = alt
            else:
                return MavResult.DENIED
            return vehicle.guided_set_altitude(h)
        # GUIDED_CHANGE_HEADING
        heading_deg = p[1]
        kind = finite_int(p[0])
        if not math.isfinite(heading_deg) or not 0.0 <= heading_deg < 360.0:
            return MavResult.DENIED
        if kind not in (HEADING_TYPE_COURSE_OVER_GROUND, HEADING_TYPE_HEADING):
            return MavResult.DENIED
        accel = max(p[2], MIN_HEADING_ACCEL_M_S2) if math.isfinite(p[2]) else \
            MIN_HEADING_ACCEL_M_S2
        speed = max(vehicle.state().airspeed_m_s, 1.0)
        return vehicle.guided_set_course(math.radians(90.0 - heading_deg),
                                         heading=kind == HEADING_TYPE_HEADING,
                                         turn_rate_cap_rad_s=accel / speed)
