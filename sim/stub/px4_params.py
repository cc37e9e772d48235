"""PX4's parameters as the stub models them: the commander, geofence, fixed-wing and
multicopter tables with PX4's shipped defaults (and the source each comes from)."""

from __future__ import annotations

from companion.mavlink.enums import MavParamType
from sim.stub.params import ParamSpec

INT, FLT = MavParamType.INT32, MavParamType.REAL32
PX4_ROLL_TC_S = 0.4
"""FW_R_TC default (src/modules/fw_att_control/fw_att_control_params.c)."""

COMMON_PARAMS = (
    # PX4 src/modules/commander/commander_params.c: the shipped defaults
    ParamSpec("COM_OF_LOSS_T", FLT, 1.0, 0.0, 60.0, "offboard loss timeout (mission s)"),
    ParamSpec("COM_OBL_RC_ACT", INT, 0, 0, 7, "offboard loss action (0 Position ... 5 Hold)"),
    ParamSpec("COM_FAIL_ACT_T", FLT, 5.0, 0.0, 25.0,
              "Hold this long before a delayable failsafe's action (mission s)"),
    ParamSpec("COM_RC_IN_MODE", INT, 3, 0, 6, "manual input source; 0 = RC only: not armable"),
    ParamSpec("NAV_DLL_ACT", INT, 0, 0, 6, "GCS link loss action (0 disabled)"),
    ParamSpec("COM_DL_LOSS_T", INT, 10, 5, 300, "GCS link loss timeout (mission s)"),
    # PX4 src/modules/commander/commander_params.c: COM_DISARM_PRFLT 10 s, COM_DISARM_LAND 2 s
    ParamSpec("COM_DISARM_PRFLT", FLT, 10.0, -1.0, 20.0, "auto-disarm before takeoff (s, <=0 off)"),
    ParamSpec("COM_DISARM_LAND", FLT, 2.0, -1.0, 20.0, "auto-disarm after landing (s, <=0 off)"),
    # PX4 src/modules/navigator/mission_params.c MIS_TAKEOFF_ALT 2.5 m
    ParamSpec("MIS_TAKEOFF_ALT", FLT, 2.5, 0.0, 200.0, "default takeoff altitude (m)"),
    # PX4 src/modules/navigator/navigator_params.c NAV_LOITER_RAD 80 m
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
FIXED_WING_PARAMS = (
    # PX4 fw_pos_control / fw_path_navigation params (FW TECS / FW Performance): 10, 20, 15
    # m/s (the stub had FW_AIRSPD_MAX 30), FW_T_CLMB_MAX 5 m/s
    ParamSpec("FW_AIRSPD_MIN", FLT, 10.0, 0.5, 100.0, "min airspeed (m/s)"),
    ParamSpec("FW_AIRSPD_MAX", FLT, 20.0, 0.5, 100.0, "max airspeed (m/s)"),
    ParamSpec("FW_AIRSPD_TRIM", FLT, 15.0, 0.5, 100.0, "cruise airspeed (m/s)"),
    ParamSpec("FW_T_CLMB_MAX", FLT, 5.0, 0.1, 50.0, "max climb/sink rate (m/s)"),
    # PX4 src/modules/fw_att_control/fw_att_control_params.c FW_R_LIM: 50 deg (35..65)
    ParamSpec("FW_R_LIM", FLT, 50.0, 35.0, 65.0, "max roll angle (deg)"),
    # the same file's FW_R_TC: 0.4 s (0.2..1), the roll attitude loop's time constant
    ParamSpec("FW_R_TC", FLT, PX4_ROLL_TC_S, 0.2, 1.0, "roll time constant (s)"),
    # PX4 src/modules/navigator/rtl_params.c RTL_RETURN_ALT 60 m (the module's default)
    ParamSpec("RTL_RETURN_ALT", FLT, 60.0, 0.0, 500.0, "return altitude above home (m)"),
    ParamSpec("SIM_FW_TURN_RMAX", FLT, 0.2, 0.01, 3.0, "stub: max turn rate (rad/s)"),
)
# PX4 src/modules/mc_pos_control/multicopter_*_params.c: MPC_XY_VEL_MAX 12, MPC_XY_CRUISE 5,
# MPC_Z_VEL_MAX_UP 3, MPC_Z_VEL_MAX_DN 1.5, MPC_TKO_SPEED 1.5, MPC_LAND_SPEED 0.7 m/s,
# MPC_YAWRAUTO_MAX 45 deg/s (all as shipped; SIM_* are the stub's own)
MULTICOPTER_PARAMS = (
    ParamSpec("MPC_XY_VEL_MAX", FLT, 12.0, 0.1, 50.0, "max horizontal speed (m/s)"),
    ParamSpec("MPC_XY_CRUISE", FLT, 5.0, 0.1, 50.0, "auto-mode cruise speed (m/s)"),
    ParamSpec("MPC_Z_VEL_MAX_UP", FLT, 3.0, 0.1, 20.0, "max climb rate (m/s)"),
    ParamSpec("MPC_Z_VEL_MAX_DN", FLT, 1.5, 0.1, 20.0, "max descent rate (m/s)"),
    ParamSpec("MPC_TKO_SPEED", FLT, 1.5, 0.1, 10.0, "takeoff climb rate (m/s)"),
    ParamSpec("MPC_LAND_SPEED", FLT, 0.7, 0.1, 10.0, "landing descent rate (m/s)"),
    ParamSpec("MPC_YAWRAUTO_MAX", FLT, 45.0, 1.0, 360.0, "max yaw rate (deg/s, as PX4)"),
    # PX4 ROMFS/px4fmu_common/init.d/rc.mc_defaults: RTL_RETURN_ALT 30 m on every multicopter
    ParamSpec("RTL_RETURN_ALT", FLT, 30.0, 0.0, 500.0, "return altitude above home (m)"),
    ParamSpec("SIM_MC_TAU", FLT, 0.3, 0.01, 0.5, "stub: velocity lag time constant (s)"),
)
