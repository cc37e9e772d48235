"""The PX4 personality: packed custom_mode, PX4 parameter names, Commander-like commands.

Behaviour follows docs/mavlink-notes.md sections 1 and 7: DO_SET_MODE takes main/sub mode
unpacked (param1 must carry CUSTOM_MODE_ENABLED), ARM_DISARM param1 1/0 with 21196 = force,
NAV_TAKEOFF param7 AMSL altitude, refusals as TEMPORARILY_REJECTED.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from companion.mavlink.enums import (
    MavAutopilot,
    MavCmd,
    MavModeFlag,
    MavParamType,
    MavResult,
    MavType,
)
from companion.mavlink.px4_modes import Px4AutoSubMode, Px4MainMode, Px4Mode
from sim.stub.params import ParamSpec, ParamStore
from sim.stub.personality import CommandRequest, FailsafeAction, NavMode

if TYPE_CHECKING:
    from sim.stub.vehicle import VehicleCore

ARM_FORCE_MAGIC = 21196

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


def _finite_int(value: float) -> int | None:
    return round(value) if math.isfinite(value) and abs(value) < 2**31 else None


class Px4Personality:
    """PX4 v1.14+ as seen over MAVLink."""

    name = "px4"
    autopilot = MavAutopilot.PX4

    def vehicle_type(self, airframe_kind: str) -> MavType:
        return MavType.FIXED_WING if airframe_kind == "unicycle" else MavType.QUADROTOR

    def custom_mode(self, mode: NavMode) -> int:
        return MODES[mode].custom_mode

    def mode_name(self, mode: NavMode) -> str:
        return MODES[mode].name

    def base_mode(self, armed: bool) -> int:
        flags = MavModeFlag.CUSTOM_MODE_ENABLED
        return int(flags | MavModeFlag.SAFETY_ARMED) if armed else int(flags)

    def mode_from_main_sub(self, main: int, sub: int) -> NavMode | None:
        if main != Px4MainMode.AUTO:
            sub = 0
        return _BY_WORD.get((main, sub))

    def mode_from_set_mode(self, base_mode: int, custom_mode: int) -> NavMode | None:
        if not base_mode & MavModeFlag.CUSTOM_MODE_ENABLED:
            return None
        mode = Px4Mode.from_custom_mode(custom_mode)
        return self.mode_from_main_sub(mode.main, mode.sub)

    def param_specs(self, airframe_kind: str, sysid: int) -> list[ParamSpec]:
        own = [ParamSpec("MAV_SYS_ID", INT, sysid, 1, 254, "system id (applies after restart)")]
        frame = FIXED_WING_PARAMS if airframe_kind == "unicycle" else MULTICOPTER_PARAMS
        return [*own, *COMMON_PARAMS, *frame]

    def offboard_loss_action(self, params: ParamStore) -> FailsafeAction:
        return _OBL_ACTIONS.get(params.get_int("COM_OBL_RC_ACT"), FailsafeAction.HOLD)

    def datalink_loss_action(self, params: ParamStore) -> FailsafeAction | None:
        return _DLL_ACTIONS.get(params.get_int("NAV_DLL_ACT"))

    def flight_sw_version(self) -> int:
        return (1 << 24) | (16 << 16) | (0 << 8) | 255  # v1.16.0 release

    def handle_command(
            self, request: CommandRequest, vehicle: VehicleCore) -> MavResult | None:
        p = request.params
        cmd = request.command
        if cmd == MavCmd.COMPONENT_ARM_DISARM:
            arm = _finite_int(p[0])
            force = _finite_int(p[1]) == ARM_FORCE_MAGIC
            if arm == 1:
                return vehicle.request_arm(force)
            if arm == 0:
                return vehicle.request_disarm(force)
            vehicle.statustext_warning("Unsupported ARM_DISARM param")
            return MavResult.DENIED
        if cmd == MavCmd.DO_SET_MODE:
            base, main, sub = (_finite_int(v) for v in p[:3])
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
        return None
