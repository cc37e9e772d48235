"""ArduPilot's parameters as the stub models them: Copter's and Plane's tables in each
release's names, units and types (with the source each default comes from), the fence and GCS
failsafe parameters, and the views that map them onto the vehicle core's internal (PX4) names."""

from __future__ import annotations

from companion.adapters.course_loop import ARDUPLANE_GUIDED_P
from companion.mavlink.enums import MavParamType
from companion.mavlink.firmware import FirmwareVersion
from sim.stub.modes import FailsafeAction
from sim.stub.params import Alias, Derived, ParamSpec, ParamStore

INT, FLT = MavParamType.INT32, MavParamType.REAL32
INT16, INT8 = MavParamType.INT16, MavParamType.INT8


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
    # ArduPlane/Parameters.cpp ASCALAR(roll_limit, "ROLL_LIMIT_DEG"): 45 deg (config.h)
    ParamSpec("ROLL_LIMIT_DEG", FLT, 45.0, 0.0, 90.0, "max bank angle (deg)"),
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
    # ArduPlane/Parameters.cpp ASCALAR(roll_limit_cd, "LIM_ROLL_CD"): HEAD_MAX_CENTIDEGREE 4500
    # (renamed ROLL_LIMIT_DEG, in degrees, among the parameter renames this table's split
    # follows; that both came in the same release is taken, not read)
    ParamSpec("LIM_ROLL_CD", INT16, 4500, 0, 9000, "max bank angle (cdeg)"),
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
    # ArduPlane/Parameters.cpp AP_SUBGROUPINFO(guidedHeading, "GUIDED_"): the course-error
    # PID of GUIDED_CHANGE_HEADING, P 5000 cdeg/rad (Parameters.h); I and D are 0 there and
    # not modelled
    ParamSpec("GUIDED_P", FLT, ARDUPLANE_GUIDED_P, 0.0, 100000.0,
              "GUIDED course error -> bank gain (cdeg/rad)"),
    # libraries/APM_Control/AP_RollController.cpp TCONST in the RLL2SRV_ group: 0.5 s
    ParamSpec("RLL2SRV_TCONST", FLT, 0.5, 0.4, 1.0,
              "roll time constant (s)"),
    # stub only (SITL-style SIM_ name): no ArduPlane parameter
    ParamSpec("SIM_FW_TURN_RMAX", FLT, 0.2, 0.01, 3.0, "stub: max turn rate (rad/s)"),
)
_PLANE_VIEW_COMMON: dict[str, Alias | Derived | float] = {
    "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5, "COM_RC_IN_MODE": 4, "NAV_DLL_ACT": 0,
    "COM_DL_LOSS_T": 10.0, "COM_DISARM_PRFLT": 0.0,
    "COM_DISARM_LAND": Alias("LAND_DISARMDELAY"), "MIS_TAKEOFF_ALT": 50.0,
    "NAV_LOITER_RAD": Alias("WP_LOITER_RAD"), "FW_T_CLMB_MAX": Alias("TECS_CLMB_MAX"),
    "FW_R_TC": Alias("RLL2SRV_TCONST"),
}
PLANE_VIEW_4_5: dict[str, Alias | Derived | float] = {
    **_PLANE_VIEW_COMMON, "RTL_RETURN_ALT": Alias("RTL_ALTITUDE"),
    "FW_AIRSPD_MIN": Alias("AIRSPEED_MIN"), "FW_AIRSPD_MAX": Alias("AIRSPEED_MAX"),
    "FW_AIRSPD_TRIM": Alias("AIRSPEED_CRUISE"), "FW_R_LIM": Alias("ROLL_LIMIT_DEG"),
}
PLANE_VIEW_4_4: dict[str, Alias | Derived | float] = {
    **_PLANE_VIEW_COMMON, "RTL_RETURN_ALT": Alias("ALT_HOLD_RTL", 0.01),
    "FW_AIRSPD_MIN": Alias("ARSPD_FBW_MIN"), "FW_AIRSPD_MAX": Alias("ARSPD_FBW_MAX"),
    "FW_AIRSPD_TRIM": Alias("TRIM_ARSPD_CM", 0.01), "FW_R_LIM": Alias("LIM_ROLL_CD", 0.01),
}


def plane_airspeed_param_names(firmware: FirmwareVersion) -> tuple[str, str, str]:
    """ArduPlane's (min, max, cruise) airspeed parameter names in a release."""
    if firmware >= AIRSPEED_RENAME:
        return ("AIRSPEED_MIN", "AIRSPEED_MAX", "AIRSPEED_CRUISE")
    return ("ARSPD_FBW_MIN", "ARSPD_FBW_MAX", "TRIM_ARSPD_CM")
