"""The PX4 personality: packed custom_mode, PX4 parameter names, Commander-like commands.

Behaviour follows docs/mavlink-notes.md sections 1 and 7: DO_SET_MODE takes main/sub mode
unpacked (param1 must carry CUSTOM_MODE_ENABLED), ARM_DISARM param1 1/0 with 21196 = force,
NAV_TAKEOFF param7 AMSL altitude, refusals as TEMPORARILY_REJECTED.

Airframes: ``multicopter``; ``unicycle`` (the paper's model: flies velocity + yaw-rate
setpoints, the stub's historical behaviour); ``fixed-wing`` (PX4's real fixed-wing command
paths, mavlink-notes 1.7 and peers 0.2):

- OFFBOARD takes position setpoints only (type_mask 3576, and the FW types of 1.7: 292 glide,
  4096 takeoff, 8192 land, 12288 loiter = circle about the point, 16384 idle). A setpoint
  without a finite x/y (velocity-only, altitude-only) is proof of life (PX4 publishes
  offboard_control_mode for it, so OFFBOARD is entered and held) but guides nothing:
  FixedWingModeManager finds no valid position setpoint and publishes no new one, so the
  aircraft keeps the turn rate, airspeed and altitude it had (straight on, or circling).
  Counted in summary.json ``rejected_by_reason`` as ``setpoint_fw_velocity_ignored`` /
  ``setpoint_fw_no_position`` (the setpoint's content was ignored, not its arrival).
  Velocity, acceleration and yaw fields of accepted setpoints are
  dropped; the aircraft flies towards the point at FW_AIRSPD_TRIM (course to the point, wind
  corrected, turn rate saturated at SIM_FW_TURN_RMAX) and loiters about it once within the
  loiter radius; loiter (12288) circles it. Takeoff, land, idle and glide are flown as that
  same position setpoint (a simplification).
- Guided Course (PX4 PR #27156), encoded here as main AUTO (4), sub 11 (the first EXTERNAL
  slot; custom_mode 184811520 = 0x0B040000): entered by DO_SET_MODE(1, 4, 11) or implicitly by
  the first MAV_CMD_GUIDED_CHANGE_HEADING (armed and airborne only). GUIDED_CHANGE_HEADING:
  param1 HEADING_TYPE 0 (course over ground; other types DENIED), param2 course in degrees
  from north in [0, 360). MAV_CMD_DO_CHANGE_SPEED: param1 speed type 0 (airspeed; others
  DENIED), param2 airspeed m/s clipped to FW_AIRSPD_MIN..MAX (-1 no change, -2 back to
  FW_AIRSPD_TRIM). MAV_CMD_DO_CHANGE_ALTITUDE: param1 altitude m, param2 MAV_FRAME (0/5 AMSL,
  3/6 above home). Course, speed and altitude are held without a stream; without a course the
  aircraft loiters about the point where it entered the mode (at the altitude it had). Speed
  and altitude may be sent before or after entry and persist across mode changes until
  overridden (they act in Guided Course only); the course is cleared on every mode change.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

from companion.mavlink.dialect import mavlink2
from companion.mavlink.enums import (
    MavAutopilot,
    MavCmd,
    MavModeFlag,
    MavParamType,
    MavResult,
    MavType,
)
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.params import CAP_PARAM_ENCODE_BYTEWISE, CAP_PARAM_FLOAT, ParamEncoding
from companion.mavlink.px4_modes import Px4AutoSubMode, Px4MainMode, Px4Mode
from sim.stub.airframes import FIXED_WING_KINDS
from sim.stub.params import ParamReader, ParamSpec, ParamStore
from sim.stub.personality import (
    ARM_FORCE_MAGIC,
    CommandRequest,
    FailsafeAction,
    NavMode,
    custom_mode_base_mode,
    finite_int,
)
from sim.stub.setpoint import FW_NO_GUIDANCE, Setpoint

if TYPE_CHECKING:
    from sim.stub.vehicle import VehicleCore

GUIDED_COURSE_SUB_MODE = 11
"""Guided Course as AUTO sub mode 11 (EXTERNAL1's slot): the stub's choice, see above."""
GUIDED_COURSE_NAME = "GUIDED_COURSE"
CMD_GUIDED_CHANGE_HEADING = mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING    # 43002
CMD_DO_CHANGE_SPEED = mavlink2.MAV_CMD_DO_CHANGE_SPEED                # 178
CMD_DO_CHANGE_ALTITUDE = mavlink2.MAV_CMD_DO_CHANGE_ALTITUDE          # 186
HEADING_TYPE_COURSE_OVER_GROUND = mavlink2.HEADING_TYPE_COURSE_OVER_GROUND  # 0
SPEED_TYPE_AIRSPEED = mavlink2.SPEED_TYPE_AIRSPEED                    # 0
FRAMES_AMSL = (mavlink2.MAV_FRAME_GLOBAL, mavlink2.MAV_FRAME_GLOBAL_INT)
FRAMES_ABOVE_HOME = (mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                     mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
FW_TYPE_TAKEOFF = 0x1000
FW_TYPE_LAND = 0x2000
FW_TYPE_LOITER = 0x3000
FW_TYPE_IDLE = 0x4000

_A = Px4MainMode.AUTO
MODES: dict[NavMode, Px4Mode] = {
    NavMode.HOLD: Px4Mode(_A, Px4AutoSubMode.LOITER),
    NavMode.TAKEOFF: Px4Mode(_A, Px4AutoSubMode.TAKEOFF),
    NavMode.LAND: Px4Mode(_A, Px4AutoSubMode.LAND),
    NavMode.RETURN: Px4Mode(_A, Px4AutoSubMode.RTL),
    NavMode.MISSION: Px4Mode(_A, Px4AutoSubMode.MISSION),
    NavMode.READY: Px4Mode(_A, Px4AutoSubMode.READY),
    NavMode.OFFBOARD: Px4Mode(Px4MainMode.OFFBOARD),
    NavMode.POSITION: Px4Mode(Px4MainMode.POSCTL),
    NavMode.ALTITUDE: Px4Mode(Px4MainMode.ALTCTL),
    NavMode.MANUAL: Px4Mode(Px4MainMode.MANUAL),
    NavMode.STABILIZED: Px4Mode(Px4MainMode.STABILIZED),
    NavMode.ACRO: Px4Mode(Px4MainMode.ACRO),
    NavMode.TERMINATION: Px4Mode(Px4MainMode.TERMINATION),
    NavMode.GUIDED: Px4Mode(_A, GUIDED_COURSE_SUB_MODE),
}
_BY_WORD = {(m.main, m.sub): mode for mode, m in MODES.items()}

# COM_OBL_RC_ACT: 0 Position, 1 Altitude, 2 Stabilized need RC, which the stub never has, so
# they fall back to Hold (as PX4 does without manual control).
_OBL_ACTIONS = {0: FailsafeAction.HOLD, 1: FailsafeAction.HOLD, 2: FailsafeAction.HOLD,
                3: FailsafeAction.RETURN, 4: FailsafeAction.LAND, 5: FailsafeAction.HOLD,
                6: FailsafeAction.TERMINATE, 7: FailsafeAction.DISARM}
_DLL_ACTIONS = {1: FailsafeAction.HOLD, 2: FailsafeAction.RETURN, 3: FailsafeAction.LAND,
                5: FailsafeAction.TERMINATE, 6: FailsafeAction.DISARM}

INT, FLT = MavParamType.INT32, MavParamType.REAL32

PX4_DEFAULT_FIRMWARE = FirmwareVersion(1, 18, 0)
"""The release the PX4 stub reports unless told (``sim stub --firmware``): the first with
Guided Course (PX4 PR #27156; AUTO sub mode 19 since the EXTERNAL1..8 slots took 11-18)."""
PX4_FIRMWARES = (FirmwareVersion(1, 15, 4), FirmwareVersion(1, 16, 0), PX4_DEFAULT_FIRMWARE)
"""Releases the PX4 stub can stand in for."""

COMMON_PARAMS = (
    ParamSpec("COM_OF_LOSS_T", FLT, 1.0, 0.0, 60.0, "offboard loss timeout (mission s)"),
    ParamSpec("COM_OBL_RC_ACT", INT, 5, 0, 7, "offboard loss action (stub default 5 Hold)"),
    ParamSpec("COM_RC_IN_MODE", INT, 4, 0, 8, "manual input source; 0 = RC only: not armable"),
    ParamSpec("NAV_DLL_ACT", INT, 0, 0, 6, "GCS link loss action (0 disabled)"),
    ParamSpec("COM_DL_LOSS_T", INT, 10, 5, 300, "GCS link loss timeout (mission s)"),
    ParamSpec("COM_DISARM_PRFLT", FLT, 10.0, -1.0, 20.0, "auto-disarm before takeoff (s, <=0 off)"),
    ParamSpec("COM_DISARM_LAND", FLT, 2.0, -1.0, 20.0, "auto-disarm after landing (s, <=0 off)"),
    ParamSpec("MIS_TAKEOFF_ALT", FLT, 2.5, 0.0, 200.0, "default takeoff altitude (m)"),
    ParamSpec("RTL_RETURN_ALT", FLT, 30.0, 0.0, 500.0, "return altitude above home (m)"),
    ParamSpec("NAV_LOITER_RAD", FLT, 80.0, 5.0, 1000.0, "fixed-wing loiter radius floor (m)"),
)
GEOFENCE_PARAMS = (
    # PX4 src/modules/navigator/geofence_params.c (GF_ACTION 2 Hold; older releases: 1).
    ParamSpec("GF_ACTION", INT, 2, 0, 5,
              "geofence breach action: 0 none, 1 warn, 2 Hold, 3 Return, 4 Terminate, 5 Land"),
    ParamSpec("GF_MAX_HOR_DIST", FLT, 0.0, 0.0, 10000.0,
              "max horizontal distance from home (m, 0 = off)"),
    ParamSpec("GF_MAX_VER_DIST", FLT, 0.0, 0.0, 10000.0,
              "max altitude above home (m, 0 = off)"),
)
# PX4 src/modules/commander/failsafe/failsafe.cpp Failsafe::fromGfActParam.
_GF_ACTIONS = {1: FailsafeAction.WARN, 2: FailsafeAction.HOLD, 3: FailsafeAction.RETURN,
               4: FailsafeAction.TERMINATE, 5: FailsafeAction.LAND}
FIXED_WING_PARAMS = (
    ParamSpec("FW_AIRSPD_MIN", FLT, 10.0, 0.5, 100.0, "min airspeed (m/s)"),
    ParamSpec("FW_AIRSPD_MAX", FLT, 30.0, 0.5, 100.0, "max airspeed (m/s)"),
    ParamSpec("FW_AIRSPD_TRIM", FLT, 15.0, 0.5, 100.0, "cruise airspeed (m/s)"),
    ParamSpec("FW_T_CLMB_MAX", FLT, 5.0, 0.1, 50.0, "max climb/sink rate (m/s)"),
    ParamSpec("SIM_FW_TURN_RMAX", FLT, 0.2, 0.01, 3.0, "stub: max turn rate (rad/s)"),
)
MULTICOPTER_PARAMS = (
    ParamSpec("MPC_XY_VEL_MAX", FLT, 12.0, 0.1, 50.0, "max horizontal speed (m/s)"),
    ParamSpec("MPC_XY_CRUISE", FLT, 5.0, 0.1, 50.0, "auto-mode cruise speed (m/s)"),
    ParamSpec("MPC_Z_VEL_MAX_UP", FLT, 3.0, 0.1, 20.0, "max climb rate (m/s)"),
    ParamSpec("MPC_Z_VEL_MAX_DN", FLT, 1.5, 0.1, 20.0, "max descent rate (m/s)"),
    ParamSpec("MPC_TKO_SPEED", FLT, 1.5, 0.1, 10.0, "takeoff climb rate (m/s)"),
    ParamSpec("MPC_LAND_SPEED", FLT, 0.7, 0.1, 10.0, "landing descent rate (m/s)"),
    ParamSpec("MPC_YAWRAUTO_MAX", FLT, 45.0, 1.0, 360.0, "max yaw rate (deg/s, as PX4)"),
    ParamSpec("SIM_MC_TAU", FLT, 0.3, 0.01, 0.5, "stub: velocity lag time constant (s)"),
)


def fixed_wing_setpoint(setpoint: Setpoint) -> tuple[Setpoint | None, str | None]:
    """PX4 fixed-wing offboard: position only, the type from the type_mask's high bits."""
    if not setpoint.has_position:
        # PX4 src/modules/fw_mode_manager/FixedWingModeManager.cpp set_control_mode_current:
        # no valid position setpoint -> FW_POSCTRL_MODE_OTHER, no setpoint published.
        reason = "fw_velocity_ignored" if setpoint.has_velocity else "fw_no_position"
        return dataclasses.replace(setpoint, east_m_s=None, north_m_s=None, up_m_s=None,
                                   heading_rad=None, turn_rate_rad_s=None,
                                   fw_type=FW_NO_GUIDANCE), reason
    mask = setpoint.type_mask
    if mask & FW_TYPE_LOITER == FW_TYPE_LOITER:
        kind = "loiter"
    elif mask & FW_TYPE_IDLE:
        kind = "idle"
    elif mask & FW_TYPE_TAKEOFF:
        kind = "takeoff"
    elif mask & FW_TYPE_LAND:
        kind = "land"
    elif setpoint.h_m is None:
        kind = "glide"
    else:
        kind = "position"
    return dataclasses.replace(setpoint, east_m_s=None, north_m_s=None, up_m_s=None,
                               heading_rad=None, turn_rate_rad_s=None, fw_type=kind), None


class Px4Personality:
    """PX4 v1.14+ as seen over MAVLink."""

    name = "px4"
    autopilot = MavAutopilot.PX4
    guided_resets_targets = False
    param_encoding = ParamEncoding.BYTEWISE
    param_capabilities = CAP_PARAM_FLOAT | CAP_PARAM_ENCODE_BYTEWISE

    def __init__(self, airframe_kind: str = "multicopter",
                 firmware: FirmwareVersion | None = None) -> None:
        self.airframe_kind = airframe_kind
        self.firmware = firmware or PX4_DEFAULT_FIRMWARE

    @property
    def fixed_wing(self) -> bool:
        return self.airframe_kind in FIXED_WING_KINDS

    def vehicle_type(self, airframe_kind: str) -> MavType:
        if airframe_kind == "unicycle":
            # The paper's model flying velocity setpoints: no real PX4 airframe does that (a
            # fixed-wing ignores velocity-only setpoints), so it does not claim to be one.
            return MavType.GENERIC
        return MavType.FIXED_WING if airframe_kind in FIXED_WING_KINDS else MavType.QUADROTOR

    def custom_mode(self, mode: NavMode) -> int:
        return MODES[mode].custom_mode

    def mode_name(self, mode: NavMode) -> str:
        return GUIDED_COURSE_NAME if mode is NavMode.GUIDED else MODES[mode].name

    def base_mode(self, armed: bool) -> int:
        return custom_mode_base_mode(armed)

    def mode_from_main_sub(self, main: int, sub: int) -> NavMode | None:
        if main != Px4MainMode.AUTO:
            sub = 0
        mode = _BY_WORD.get((main, sub))
        if mode is NavMode.GUIDED and not self.fixed_wing:
            return None  # Guided Course is a fixed-wing mode
        return mode

    def mode_from_set_mode(self, base_mode: int, custom_mode: int) -> NavMode | None:
        if not base_mode & MavModeFlag.CUSTOM_MODE_ENABLED:
            return None
        mode = Px4Mode.from_custom_mode(custom_mode)
        return self.mode_from_main_sub(mode.main, mode.sub)

    def param_specs(self, airframe_kind: str, sysid: int) -> list[ParamSpec]:
        own = [ParamSpec("MAV_SYS_ID", INT, sysid, 1, 254, "system id (applies after restart)")]
        frame = FIXED_WING_PARAMS if airframe_kind in FIXED_WING_KINDS else MULTICOPTER_PARAMS
        return [*own, *COMMON_PARAMS, *frame, *GEOFENCE_PARAMS]

    def vehicle_params(self, store: ParamStore) -> ParamReader:
        return store

    def filter_setpoint(self, setpoint: Setpoint,
                        vehicle: VehicleCore) -> tuple[Setpoint | None, str | None]:
        if self.airframe_kind == "fixed-wing":
            return fixed_wing_setpoint(setpoint)
        return setpoint, None

    def offboard_loss_action(self, params: ParamReader) -> FailsafeAction:
        return _OBL_ACTIONS.get(params.get_int("COM_OBL_RC_ACT"), FailsafeAction.HOLD)

    def datalink_loss_action(self, params: ParamReader) -> FailsafeAction | None:
        return _DLL_ACTIONS.get(params.get_int("NAV_DLL_ACT"))

    def fence_action(self, params: ParamReader) -> FailsafeAction | None:
        return _GF_ACTIONS.get(params.get_int("GF_ACTION"))

    def flight_sw_version(self) -> int:
        return self.firmware.word

    def handle_command(
            self, request: CommandRequest, vehicle: VehicleCore) -> MavResult | None:
        p = request.params
        cmd = request.command
        if cmd == MavCmd.COMPONENT_ARM_DISARM:
            arm = finite_int(p[0])
            force = finite_int(p[1]) == ARM_FORCE_MAGIC
            if arm == 1:
                return vehicle.request_arm(force)
            if arm == 0:
                return vehicle.request_disarm(force)
            vehicle.statustext_warning("Unsupported ARM_DISARM param")
            return MavResult.DENIED
        if cmd == MavCmd.DO_SET_MODE:
            base, main, sub = (finite_int(v) for v in p[:3])
            if base is None or main is None or sub is None:
                return MavResult.DENIED
            if not base & MavModeFlag.CUSTOM_MODE_ENABLED:
                return MavResult.DENIED  # only custom modes are meaningful on PX4
            mode = self.mode_from_main_sub(main, sub)
            if mode is None:
                vehicle.statustext_warning("Unsupported mode")
                return MavResult.TEMPORARILY_REJECTED
            return vehicle.request_mode(mode)
        if cmd == MavCmd.NAV_TAKEOFF:
            return vehicle.request_takeoff(p[6] if math.isfinite(p[6]) else None)
        if cmd == MavCmd.NAV_LAND:
            return vehicle.request_mode(NavMode.LAND)
        if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            return vehicle.request_mode(NavMode.RETURN)
        if self.fixed_wing and cmd in (CMD_GUIDED_CHANGE_HEADING, CMD_DO_CHANGE_SPEED,
                                       CMD_DO_CHANGE_ALTITUDE):
            return self._guided_course_command(request, vehicle)
        return None

    def _guided_course_command(self, request: CommandRequest,
                               vehicle: VehicleCore) -> MavResult:
        p = request.params
        cmd = request.command
        if cmd == CMD_GUIDED_CHANGE_HEADING:
            course_deg = p[1]
            if (finite_int(p[0]) != HEADING_TYPE_COURSE_OVER_GROUND
                    or not math.isfinite(course_deg) or not 0.0 <= course_deg < 360.0):
                return MavResult.DENIED
            return vehicle.guided_set_course(math.radians(90.0 - course_deg), enter=True)
        if cmd == CMD_DO_CHANGE_SPEED:
            speed_type = finite_int(p[0]) if math.isfinite(p[0]) else SPEED_TYPE_AIRSPEED
            speed = p[1]
            if speed_type != SPEED_TYPE_AIRSPEED or not math.isfinite(speed):
                return MavResult.DENIED
            if speed == -1.0:
                return MavResult.ACCEPTED
            if speed == -2.0:
                return vehicle.guided_set_airspeed(None)
            if speed <= 0.0:
                return MavResult.DENIED
            lo, hi = vehicle.params.get("FW_AIRSPD_MIN"), vehicle.params.get("FW_AIRSPD_MAX")
            return vehicle.guided_set_airspeed(min(max(speed, lo), max(hi, lo)))
        # DO_CHANGE_ALTITUDE
        frame = finite_int(p[1]) if math.isfinite(p[1]) else mavlink2.MAV_FRAME_GLOBAL
        if not math.isfinite(p[0]):
            return MavResult.DENIED
        if frame in FRAMES_AMSL:
            h = p[0] - vehicle.home_alt_amsl_m
        elif frame in FRAMES_ABOVE_HOME:
            h = p[0]
        else:
            return MavResult.DENIED
        if not 0.0 < h < 10_000.0:
            return MavResult.DENIED
        return vehicle.guided_set_altitude(h)
