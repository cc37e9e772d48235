"""The ArduPilot personality: ArduCopter (``--airframe multicopter``) and ArduPlane
(``--airframe fixed-wing``) as seen over MAVLink, after docs/mavlink-notes.md 2.4 and the
ArduPilot sources' command handlers.

- HEARTBEAT: autopilot MAV_AUTOPILOT_ARDUPILOTMEGA (3), type QUADROTOR / FIXED_WING,
  base_mode CUSTOM_MODE_ENABLED (+ SAFETY_ARMED), custom_mode the plain mode number
  (pymavlink's ``mode_mapping_acm`` / ``mode_mapping_apm`` names). Copter: 0 STABILIZE,
  1 ACRO, 2 ALT_HOLD, 3 AUTO, 4 GUIDED, 5 LOITER, 6 RTL, 9 LAND, 16 POSHOLD, 17 BRAKE.
  Plane: 0 MANUAL, 2 STABILIZE, 4 ACRO, 10 AUTO, 11 RTL, 12 LOITER, 13 TAKEOFF, 15 GUIDED.
  The stub boots in LOITER (the core's Hold). Modes that need a pilot or a mission are
  refused (FAILED).
- Mode change: MAV_CMD_DO_SET_MODE param1 = 1 (CUSTOM_MODE_ENABLED, else DENIED), param2 = the
  mode number (unknown or refused: FAILED), or the SET_MODE message (custom_mode = number).
- ARM_DISARM as ArduPilot: param1 1/0, param2 21196 forces; refusals FAILED.
- Copter GUIDED: SET_POSITION_TARGET_LOCAL_NED (frames as the stub's parser) is used only in
  GUIDED (otherwise ignored, counted ``setpoint_not_guided``). Velocity (+ yaw / yaw rate)
  targets are followed; with no update for GUID_TIMEOUT (default 3 s) the vehicle stops
  (velocity 0, altitude held) and stays in GUIDED; each such stop is counted
  (summary.json ``guided_timeouts``). Position targets do not time out. MAV_CMD_NAV_TAKEOFF
  (param7 = altitude above home) in GUIDED, armed and landed climbs and hovers, staying in
  GUIDED. NAV_LAND -> LAND, NAV_RETURN_TO_LAUNCH -> RTL.
- Plane GUIDED: loiters about the point where GUIDED was entered, at the altitude it had,
  until a course arrives. MAV_CMD_GUIDED_CHANGE_HEADING (43002: param1 HEADING_TYPE 0 course
  over ground / 1 heading, param2 degrees from north in [0, 360), param3 the lateral
  acceleration limit in m/s^2, at least 0.05: it caps the turn rate at param3 / airspeed,
  the airspeed at the time of the command; send param3 >= V * SIM_FW_TURN_RMAX),
  MAV_CMD_GUIDED_CHANGE_SPEED (43000: param1 0 = airspeed only, else DENIED; param2 m/s;
  outside AIRSPEED_MIN..AIRSPEED_MAX FAILED, as ArduPlane's ``handle_change_airspeed``),
  MAV_CMD_GUIDED_CHANGE_ALTITUDE (43001: altitude in param7 / z; 0 and -1 DENIED; COMMAND_INT
  frame 0/5 AMSL, 3/6 above home, 10/11 terrain = above home on the stub's flat world, others
  DENIED; COMMAND_LONG carries no frame and is read as above home). All three only in GUIDED
  (else FAILED), accepted as COMMAND_INT and COMMAND_LONG, held without a stream; entering
  GUIDED clears them. ArduPlane ignores SET_POSITION_TARGET_LOCAL_NED here (counted
  ``setpoint_plane_ignored``).
- Copter speed and yaw-rate limits, as ArduCopter 4.5's GUIDED: a velocity target goes
  straight to the position controller (``ModeGuided::set_velaccel`` ->
  ``AC_PosControl::input_vel_accel_NE_cm``), which shapes it by acceleration and jerk only.
  Neither WPNAV_SPEED nor any PSC_* parameter caps it (WPNAV_SPEED is the speed limit of
  *position* targets, ``pva_control_start``, and of AUTO; the stub uses it as the cruise cap of
  every position demand). What stops a real copter is its airframe: ANGLE_MAX against drag.
  The stub has no drag model, so that top speed is its own parameter SIM_MC_VEL_MAX (m/s,
  default 15, 1..50; SITL-style ``SIM_`` name because ArduCopter has no such parameter): every
  horizontal demand, GUIDED velocity included, is capped there. The yaw rate of every demand
  (a GUIDED yaw-rate target included) is capped like ``AC_AttitudeControl::
  get_slew_yaw_max_degs``: ATC_SLEW_YAW (cdeg/s, default 6000 = 60 deg/s, 500..18000), and
  ATC_RATE_Y_MAX (deg/s, default 0 = no limit, 0..1080) when it is set and lower.
- Parameters: PARAM_VALUE / PARAM_SET carry integers C-cast (``AP_Param::cast_to_float`` /
  ``set_float``: DISARM_DELAY 10 travels as 10.0), not byte-wise as PX4. AUTOPILOT_VERSION
  announces it as ArduPilot 4.5 does, with the deprecated MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
  bit only: 4.5 sets neither PARAM_ENCODE_C_CAST nor PARAM_ENCODE_BYTEWISE
  (``companion.mavlink.params.param_encoding_for`` reads PARAM_FLOAT alone as C-cast).
- No offboard mode, so no offboard proof of life; the GCS-loss failsafe (FS_GCS_ENABLE) is not
  modelled. Parameters in ArduPilot's names, units and types in the release modelled (4.5
  renamed the Plane airspeed and RTL parameters, 4.7 SYSID_THISMAV), mapped onto the core's
  internal names by a :class:`ParamView`; a name the release lacks is not answered. Default
  streams as shipped: ArduCopter HEARTBEAT only, ArduPlane 1 Hz per stream group.
"""

from __future__ import annotations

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
    MsgId,
)
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.params import CAP_PARAM_FLOAT, ParamEncoding
from companion.mavlink.standard_modes import (
    MODE_PROPERTY_NOT_USER_SELECTABLE,
    STANDARD_MODE_NON_STANDARD,
)
from sim.stub.modes import FailsafeAction, NavMode
from sim.stub.params import Alias, Derived, ParamReader, ParamSpec, ParamStore, ParamView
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

CMD_GUIDED_CHANGE_SPEED = mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED        # 43000
CMD_GUIDED_CHANGE_ALTITUDE = mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE  # 43001
CMD_GUIDED_CHANGE_HEADING = mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING    # 43002
CMD_DO_CHANGE_SPEED = mavlink2.MAV_CMD_DO_CHANGE_SPEED                # 178
HEADING_TYPE_COG = mavlink2.HEADING_TYPE_COURSE_OVER_GROUND
HEADING_TYPE_HEADING = mavlink2.HEADING_TYPE_HEADING
SPEED_TYPE_AIRSPEED = mavlink2.SPEED_TYPE_AIRSPEED        # 0
SPEED_TYPE_GROUNDSPEED = mavlink2.SPEED_TYPE_GROUNDSPEED  # 1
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

INT, FLT = MavParamType.INT32, MavParamType.REAL32
INT16, INT8 = MavParamType.INT16, MavParamType.INT8

ARDUPILOT_DEFAULT_FIRMWARE = FirmwareVersion(4, 7, 0)
"""The release the ArduPilot stub reports unless told (``sim stub --firmware``)."""
ARDUPILOT_FIRMWARES = (FirmwareVersion(4, 4, 4), FirmwareVersion(4, 5, 7),
                       FirmwareVersion(4, 6, 3), ARDUPILOT_DEFAULT_FIRMWARE)
"""Releases the ArduPilot stub can stand in for: before the 4.5 airspeed parameter rename
(ArduPilot PR #26025), after it, and 4.7 with AVAILABLE_MODES (PR #28566) and MAV_GCS_SYSID
(PR #29617)."""

COPTER_PARAMS = (
    # ArduCopter/Parameters.cpp ParametersG2 GUID_TIMEOUT: default 3 s
    ParamSpec("GUID_TIMEOUT", FLT, 3.0, 0.1, 5.0, "GUIDED velocity target timeout (s)"),
    # ArduCopter/Parameters.cpp DISARM_DELAY: AUTO_DISARMING_DELAY 10 s
    ParamSpec("DISARM_DELAY", INT8, 10, 0, 127, "auto-disarm on the ground (s, 0 off)"),
    # ArduCopter/config.h RTL_ALT 1500 cm
    ParamSpec("RTL_ALT", INT, 1500, 200, 300000, "return altitude (cm)"),
    # libraries/AC_WPNav/AC_WPNav.cpp WPNAV_WP_SPEED 1000 cm/s
    ParamSpec("WPNAV_SPEED", FLT, 1000.0, 20.0, 2000.0, "horizontal auto speed (cm/s)"),
    # libraries/AC_WPNav/AC_WPNav.cpp WPNAV_WP_SPEED_UP 250 cm/s
    ParamSpec("WPNAV_SPEED_UP", FLT, 250.0, 10.0, 1000.0, "climb speed (cm/s)"),
    # libraries/AC_WPNav/AC_WPNav.cpp WPNAV_WP_SPEED_DOWN 150 cm/s
    ParamSpec("WPNAV_SPEED_DN", FLT, 150.0, 10.0, 500.0, "descent speed (cm/s)"),
    # ArduCopter/config.h LAND_SPEED 50 cm/s
    ParamSpec("LAND_SPEED", INT16, 50, 30, 200, "final landing descent (cm/s)"),
    # libraries/AC_AttitudeControl/AC_AttitudeControl.h AC_ATTITUDE_CONTROL_SLEW_YAW_DEFAULT_CDS
    ParamSpec("ATC_SLEW_YAW", FLT, 6000.0, 500.0, 18000.0, "yaw target slew rate (cdeg/s)"),
    # libraries/AC_AttitudeControl/AC_AttitudeControl.cpp ATC_RATE_Y_MAX: 0 = no limit
    ParamSpec("ATC_RATE_Y_MAX", FLT, 0.0, 0.0, 1080.0, "max yaw rate (deg/s, 0 = no limit)"),
    # stub only (SITL-style SIM_ names): no ArduCopter parameter
    ParamSpec("SIM_MC_TAU", FLT, 0.3, 0.01, 0.5, "stub: velocity lag time constant (s)"),
    ParamSpec("SIM_MC_VEL_MAX", FLT, 15.0, 1.0, 50.0,
              "stub: airframe top horizontal speed (m/s), caps GUIDED velocity targets"),
)


FENCE_TYPE_ALT_MAX = 1
FENCE_TYPE_CIRCLE = 2
FENCE_TYPE_POLYGON = 4


def fence_params(plane: bool) -> tuple[ParamSpec, ...]:
    """libraries/AC_Fence/AC_Fence.cpp var_info (Plane's FENCE_TYPE default: polygon only)."""
    return (
        ParamSpec("FENCE_ENABLE", INT, 0, 0, 1, "fence on"),
        ParamSpec("FENCE_TYPE", INT, FENCE_TYPE_POLYGON if plane else 7, 0, 15,
                  "bits: 1 max altitude, 2 circle about home, 4 polygons (not modelled)"),
        ParamSpec("FENCE_ACTION", INT, 1, 0, 8,
                  "Plane: 0 report, 1 RTL, 6/7 guided to home, 8 autoland else RTL; Copter: "
                  "0 report, 1 RTL or land, 2 land, 3/5 SmartRTL (RTL), 4 brake (hold)"),
        ParamSpec("FENCE_RADIUS", FLT, 300.0, 30.0, 10000.0, "circle radius about home (m)"),
        ParamSpec("FENCE_ALT_MAX", FLT, 100.0, 10.0, 1000.0, "max altitude above home (m)"),
        ParamSpec("FENCE_MARGIN", FLT, 2.0, 1.0, 10.0, "distance inside the fence (m)"),
    )


PLANE_TAKEOFF_PARAMS = (
    # ArduPlane/mode_takeoff.cpp ModeTakeoff::var_info: the TAKEOFF mode's target altitude.
    ParamSpec("TKOFF_ALT", INT, 50, 0, 200, "TAKEOFF mode climb-out altitude (m)"),
)
PLANE_TAKEOFF_VIEW: dict[str, Alias | Derived | float] = {"MIS_TAKEOFF_ALT": Alias("TKOFF_ALT")}


def gcs_failsafe_params(plane: bool, firmware: FirmwareVersion) -> tuple[ParamSpec, ...]:
    """The GCS failsafe (not modelled: see docs/autopilots.md) and the sysid it watches."""
    # ArduPilot PR #29617 (4.7): SYSID_MYGCS moved into the GCS library as MAV_GCS_SYSID.
    sysid = "MAV_GCS_SYSID" if firmware.at_least(4, 7) else "SYSID_MYGCS"
    enable = (ParamSpec("FS_GCS_ENABL", INT, 0, 0, 3, "GCS failsafe (Plane; not modelled)")
              if plane else
              ParamSpec("FS_GCS_ENABLE", INT, 0, 0, 7, "GCS failsafe (Copter; not modelled)"))
    return (enable, ParamSpec(sysid, INT, 255, 1, 255, "the ground station's sysid"))


def _fence_on(store: ParamStore, bit: int) -> bool:
    return store.get_int("FENCE_ENABLE") == 1 and bool(store.get_int("FENCE_TYPE") & bit)


def fence_horizontal_m(store: ParamStore) -> float:
    """The circle fence as the core reads it (GF_MAX_HOR_DIST: m from home, 0 off)."""
    return store.get("FENCE_RADIUS") if _fence_on(store, FENCE_TYPE_CIRCLE) else 0.0


def fence_vertical_m(store: ParamStore) -> float:
    """The max-altitude fence as the core reads it (GF_MAX_VER_DIST: m above home, 0 off)."""
    return store.get("FENCE_ALT_MAX") if _fence_on(store, FENCE_TYPE_ALT_MAX) else 0.0


FENCE_VIEW: dict[str, Alias | Derived | float] = {
    "GF_MAX_HOR_DIST": Derived(fence_horizontal_m),
    "GF_MAX_VER_DIST": Derived(fence_vertical_m)}
# ArduPlane/fence.cpp Plane::fence_check (a new breach switches even GUIDED to RTL);
# ArduCopter/fence.cpp Copter::fence_check.
PLANE_FENCE_ACTIONS = {0: FailsafeAction.WARN, 1: FailsafeAction.RETURN,
                       6: FailsafeAction.GUIDED, 7: FailsafeAction.GUIDED,
                       8: FailsafeAction.RETURN}
COPTER_FENCE_ACTIONS = {0: FailsafeAction.WARN, 1: FailsafeAction.RETURN,
                        2: FailsafeAction.LAND, 3: FailsafeAction.RETURN,
                        4: FailsafeAction.HOLD, 5: FailsafeAction.RETURN}


def copter_yaw_rate_max_deg_s(store: ParamStore) -> float:
    """ArduCopter's yaw-rate limit (``AC_AttitudeControl::get_slew_yaw_max_degs``):
    ATC_SLEW_YAW (cdeg/s), or ATC_RATE_Y_MAX (deg/s) when positive and lower."""
    slew = store.get("ATC_SLEW_YAW") * 0.01
    rate_max = store.get("ATC_RATE_Y_MAX")
    return min(rate_max, slew) if rate_max > 0.0 else slew


COPTER_VIEW: dict[str, Alias | Derived | float] = {
    "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5, "COM_RC_IN_MODE": 4, "NAV_DLL_ACT": 0,
    "COM_DL_LOSS_T": 10.0, "COM_DISARM_PRFLT": Alias("DISARM_DELAY"),
    "COM_DISARM_LAND": 1.0, "MIS_TAKEOFF_ALT": 2.5, "RTL_RETURN_ALT": Alias("RTL_ALT", 0.01),
    "NAV_LOITER_RAD": 80.0, "MPC_XY_VEL_MAX": Alias("SIM_MC_VEL_MAX"),
    "MPC_XY_CRUISE": Alias("WPNAV_SPEED", 0.01),
    "MPC_Z_VEL_MAX_UP": Alias("WPNAV_SPEED_UP", 0.01),
    "MPC_Z_VEL_MAX_DN": Alias("WPNAV_SPEED_DN", 0.01),
    "MPC_TKO_SPEED": Alias("WPNAV_SPEED_UP", 0.01),
    "MPC_LAND_SPEED": Alias("LAND_SPEED", 0.01),
    "MPC_YAWRAUTO_MAX": Derived(copter_yaw_rate_max_deg_s),
}
AIRSPEED_RENAME = FirmwareVersion(4, 5, 0)
"""ArduPilot PR #26025 (4.5): ARSPD_FBW_MIN/MAX -> AIRSPEED_MIN/MAX, TRIM_ARSPD_CM (cm/s) ->
AIRSPEED_CRUISE (m/s), ALT_HOLD_RTL (cm) -> RTL_ALTITUDE (m); the old names are gone."""
MAV_SYSID_RENAME = FirmwareVersion(4, 7, 0)
"""ArduPilot PR #29617 (4.7): SYSID_THISMAV -> MAV_SYSID (libraries/GCS_MAVLink/GCS.cpp)."""

PLANE_PARAMS_4_5 = (
    # ArduPlane/Parameters.cpp ASCALAR(airspeed_min): AIRSPEED_FBW_MIN 9 m/s (AP_Int16)
    ParamSpec("AIRSPEED_MIN", INT16, 9, 5, 100, "min airspeed (m/s)"),
    # ArduPlane/Parameters.cpp ASCALAR(airspeed_max): AIRSPEED_FBW_MAX 22 m/s (AP_Int16)
    ParamSpec("AIRSPEED_MAX", INT16, 22, 5, 100, "max airspeed (m/s)"),
    # ArduPlane/config.h AIRSPEED_CRUISE 12 m/s (AP_Float since PR #26025)
    ParamSpec("AIRSPEED_CRUISE", FLT, 12.0, 5.0, 100.0, "cruise airspeed (m/s)"),
    # ArduPlane/Parameters.cpp RTL_ALTITUDE: 100 m (ALT_HOLD_HOME), -1 = current
    ParamSpec("RTL_ALTITUDE", FLT, 100.0, -1.0, 10000.0, "return altitude (m)"),
)
PLANE_PARAMS_4_4 = (
    # ArduPlane/Parameters.cpp ARSPD_FBW_MIN: AIRSPEED_FBW_MIN 9 m/s (AP_Int16)
    ParamSpec("ARSPD_FBW_MIN", INT16, 9, 5, 100, "min airspeed (m/s)"),
    # ArduPlane/Parameters.cpp ARSPD_FBW_MAX: AIRSPEED_FBW_MAX 22 m/s (AP_Int16)
    ParamSpec("ARSPD_FBW_MAX", INT16, 22, 5, 100, "max airspeed (m/s)"),
    # ArduPlane/config.h AIRSPEED_CRUISE_CM 1200 cm/s (AP_Int32)
    ParamSpec("TRIM_ARSPD_CM", INT, 1200, 500, 10000, "cruise airspeed (cm/s)"),
    # ArduPlane/config.h ALT_HOLD_HOME_CM 10000 cm (AP_Int32), -1 = current
    ParamSpec("ALT_HOLD_RTL", INT, 10000, -1, 1000000, "return altitude (cm)"),
)
PLANE_PARAMS = (
    # libraries/AP_TECS/AP_TECS.cpp TECS_CLMB_MAX: 5 m/s
    ParamSpec("TECS_CLMB_MAX", FLT, 5.0, 0.1, 20.0, "max climb rate (m/s)"),
    # ArduPlane/config.h LOITER_RADIUS_DEFAULT 60 m (AP_Int16)
    ParamSpec("WP_LOITER_RAD", INT16, 60, 1, 32767, "loiter radius floor (m)"),
    # ArduPlane/Parameters.cpp LAND_DISARMDELAY: 20 s (AP_Int8)
    ParamSpec("LAND_DISARMDELAY", INT8, 20, 0, 127, "auto-disarm after landing (s)"),
    # ArduPlane/Parameters.cpp GUIDED_TIMEOUT: 3 s
    ParamSpec("GUIDED_TIMEOUT", FLT, 3.0, 0.1, 5.0,
              "forced roll/pitch/throttle timeout (s; not modelled)"),
    # stub only (SITL-style SIM_ name): no ArduPlane parameter
    ParamSpec("SIM_FW_TURN_RMAX", FLT, 0.2, 0.01, 3.0, "stub: max turn rate (rad/s)"),
)
_PLANE_VIEW_COMMON: dict[str, Alias | Derived | float] = {
    "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5, "COM_RC_IN_MODE": 4, "NAV_DLL_ACT": 0,
    "COM_DL_LOSS_T": 10.0, "COM_DISARM_PRFLT": 0.0,
    "COM_DISARM_LAND": Alias("LAND_DISARMDELAY"), "MIS_TAKEOFF_ALT": 50.0,
    "NAV_LOITER_RAD": Alias("WP_LOITER_RAD"), "FW_T_CLMB_MAX": Alias("TECS_CLMB_MAX"),
}
PLANE_VIEW_4_5: dict[str, Alias | Derived | float] = {
    **_PLANE_VIEW_COMMON, "RTL_RETURN_ALT": Alias("RTL_ALTITUDE"),
    "FW_AIRSPD_MIN": Alias("AIRSPEED_MIN"), "FW_AIRSPD_MAX": Alias("AIRSPEED_MAX"),
    "FW_AIRSPD_TRIM": Alias("AIRSPEED_CRUISE"),
}
PLANE_VIEW_4_4: dict[str, Alias | Derived | float] = {
    **_PLANE_VIEW_COMMON, "RTL_RETURN_ALT": Alias("ALT_HOLD_RTL", 0.01),
    "FW_AIRSPD_MIN": Alias("ARSPD_FBW_MIN"), "FW_AIRSPD_MAX": Alias("ARSPD_FBW_MAX"),
    "FW_AIRSPD_TRIM": Alias("TRIM_ARSPD_CM", 0.01),
}


def plane_airspeed_param_names(firmware: FirmwareVersion) -> tuple[str, str, str]:
    """ArduPlane's (min, max, cruise) airspeed parameter names in a release."""
    if firmware >= AIRSPEED_RENAME:
        return ("AIRSPEED_MIN", "AIRSPEED_MAX", "AIRSPEED_CRUISE")
    return ("ARSPD_FBW_MIN", "ARSPD_FBW_MAX", "TRIM_ARSPD_CM")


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
        if self.plane and cmd in (CMD_GUIDED_CHANGE_SPEED, CMD_GUIDED_CHANGE_ALTITUDE,
                                  CMD_GUIDED_CHANGE_HEADING):
            return self._guided_slew(request, vehicle)
        if self.plane and cmd == CMD_DO_CHANGE_SPEED:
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
        if cmd == CMD_GUIDED_CHANGE_SPEED:
            if finite_int(p[0]) != SPEED_TYPE_AIRSPEED:  # airspeed only
                return MavResult.DENIED
            lo = vehicle.params.get("FW_AIRSPD_MIN")
            hi = vehicle.params.get("FW_AIRSPD_MAX")
            # ArduPlane/mode_guided.cpp ModeGuided::handle_change_airspeed: false -> FAILED
            if not (math.isfinite(p[1]) and lo <= p[1] <= hi):
                return MavResult.FAILED
            return vehicle.guided_set_airspeed(p[1])
        if cmd == CMD_GUIDED_CHANGE_ALTITUDE:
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
        if kind not in (HEADING_TYPE_COG, HEADING_TYPE_HEADING):
            return MavResult.DENIED
        accel = max(p[2], MIN_HEADING_ACCEL_M_S2) if math.isfinite(p[2]) else \
            MIN_HEADING_ACCEL_M_S2
        speed = max(vehicle.state().airspeed_m_s, 1.0)
        return vehicle.guided_set_course(math.radians(90.0 - heading_deg),
                                         heading=kind == HEADING_TYPE_HEADING,
                                         turn_rate_cap_rad_s=accel / speed)
