"""The PX4 personality: packed custom_mode, PX4 parameter names, Commander-like commands.

Behaviour follows docs/mavlink-notes.md sections 1 and 7: DO_SET_MODE takes main/sub mode
unpacked (param1 must carry CUSTOM_MODE_ENABLED), ARM_DISARM param1 1/0 with 21196 = force,
NAV_TAKEOFF param7 AMSL altitude, refusals as TEMPORARILY_REJECTED. Airframes ``multicopter``,
``unicycle`` (the paper's model) and ``fixed-wing`` (PX4's real fixed-wing command paths,
docs/mavlink-notes.md 1.7, with Guided Course since 1.18); the standard modes protocol; PX4's
failsafes. Its parameter tables: ``sim.stub.px4_params``."""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

from companion.adapters.autopilots import FAIL_ACT_DELAY_MIN_S
from companion.mavlink.dialect import mavlink2
from companion.mavlink.enums import (
    HEADING_TYPE_COURSE_OVER_GROUND,
    SPEED_TYPE_AIRSPEED,
    MavAutopilot,
    MavCmd,
    MavModeFlag,
    MavParamType,
    MavResult,
    MavType,
)
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.params import CAP_PARAM_ENCODE_BYTEWISE, CAP_PARAM_FLOAT, ParamEncoding
from companion.mavlink.px4_modes import EXTERNAL_SUB_MODES, Px4AutoSubMode, Px4MainMode, Px4Mode
from companion.mavlink.standard_modes import (
    MODE_PROPERTY_ADVANCED,
    MODE_PROPERTY_NOT_USER_SELECTABLE,
    STANDARD_MODE_NON_STANDARD,
)
from sim.stub.airframes import FIXED_WING_KINDS
from sim.stub.modes import FailsafeAction, NavMode
from sim.stub.params import ParamReader, ParamSpec, ParamStore
from sim.stub.personality import (
    ARM_FORCE_MAGIC,
    REPOSITION_FLAG_CHANGE_MODE,
    CommandRequest,
    ModeEntry,
    command_lat_lon,
    custom_mode_base_mode,
    finite_int,
)
from sim.stub.px4_params import (
    COMMON_PARAMS,
    FIXED_WING_PARAMS,
    GEOFENCE_PARAMS,
    MULTICOPTER_PARAMS,
)
from sim.stub.setpoint import FW_NO_GUIDANCE, Setpoint
from sim.stub.telemetry import PX4_NORMAL_RATES_HZ, PX4_ONBOARD_RATES_HZ

if TYPE_CHECKING:
    from sim.stub.vehicle import VehicleCore

GUIDED_COURSE_SUB_MODE = int(Px4AutoSubMode.GUIDED_COURSE)
GUIDED_COURSE_NAME = "GUIDED_COURSE"
GUIDED_COURSE_SINCE = FirmwareVersion(1, 18, 0)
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

# PX4 failsafe.cpp Failsafe::fromOffboardLossActParam; 0-2 run without RC (see above).
_OBL_ACTIONS = {0: FailsafeAction.POSITION, 1: FailsafeAction.ALTITUDE,
                2: FailsafeAction.STABILIZED, 3: FailsafeAction.RETURN, 4: FailsafeAction.LAND,
                5: FailsafeAction.HOLD, 6: FailsafeAction.TERMINATE, 7: FailsafeAction.DISARM}
_DLL_ACTIONS = {1: FailsafeAction.HOLD, 2: FailsafeAction.RETURN, 3: FailsafeAction.LAND,
                5: FailsafeAction.TERMINATE, 6: FailsafeAction.DISARM}

INT, FLT = MavParamType.INT32, MavParamType.REAL32

# MAV_STANDARD_MODE and MAV_MODE_PROPERTY (src/lib/modes/standard_modes.hpp)
# MAV_STANDARD_MODE (the current numbering, RETURN_HOME removed) and MAV_MODE_PROPERTY
STD_NON_STANDARD = STANDARD_MODE_NON_STANDARD
STD_POSITION_HOLD, STD_ORBIT, STD_CRUISE, STD_ALTITUDE_HOLD = 1, 2, 3, 4
STD_SAFE_RECOVERY, STD_MISSION, STD_LAND, STD_TAKEOFF = 5, 6, 7, 8
PROP_ADVANCED, PROP_NOT_USER_SELECTABLE = MODE_PROPERTY_ADVANCED, MODE_PROPERTY_NOT_USER_SELECTABLE
_P, _M = Px4MainMode, Px4AutoSubMode
# (nav_state name, main, sub, standard mode on a multicopter, on a fixed-wing) in nav_state
# order: src/lib/modes/ui.hpp getValidNavStates / nav_state_names.
_NAV_STATES: tuple[tuple[str, int, int, int, int], ...] = (
    ("Manual", _P.MANUAL, 0, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Altitude", _P.ALTCTL, 0, STD_ALTITUDE_HOLD, STD_ALTITUDE_HOLD),
    ("Position", _P.POSCTL, 0, STD_POSITION_HOLD, STD_CRUISE),
    ("Mission", _P.AUTO, _M.MISSION, STD_MISSION, STD_MISSION),
    ("Hold", _P.AUTO, _M.LOITER, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Return", _P.AUTO, _M.RTL, STD_SAFE_RECOVERY, STD_SAFE_RECOVERY),
    ("Position Slow", _P.POSCTL, 2, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Guided Course", _P.AUTO, _M.GUIDED_COURSE, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Altitude Cruise", _P.ALTITUDE_CRUISE, 0, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Acro", _P.ACRO, 0, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Descend", _P.AUTO, _M.LAND, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Termination", _P.TERMINATION, 0, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Offboard", _P.OFFBOARD, 0, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Stabilized", _P.STABILIZED, 0, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Takeoff", _P.AUTO, _M.TAKEOFF, STD_TAKEOFF, STD_TAKEOFF),
    ("Land", _P.AUTO, _M.LAND, STD_LAND, STD_LAND),
    ("Follow Target", _P.AUTO, _M.FOLLOW_TARGET, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Precision Landing", _P.AUTO, _M.PRECLAND, STD_NON_STANDARD, STD_NON_STANDARD),
    ("Orbit", _P.POSCTL, 1, STD_ORBIT, STD_ORBIT),
    ("VTOL Takeoff", _P.AUTO, _M.VTOL_TAKEOFF, STD_NON_STANDARD, STD_NON_STANDARD),
)
_SINCE_1_18 = ("Guided Course", "Altitude Cruise")
"""Listed from 1.18 only (the newest ui.hpp read has them; older releases: not verified
for Altitude Cruise)."""
_NOT_ADVANCED = ("Altitude", "Position")  # mode_util::isAdvanced (and the external modes)


def px4_available_modes(fixed_wing: bool, firmware: FirmwareVersion) -> tuple[ModeEntry, ...]:
    """PX4's AVAILABLE_MODES list (streams/AVAILABLE_MODES.hpp): the valid nav states in
    nav_state order, the standard mode of getStandardModeFromNavState, an empty name for a
    standard mode, and the eight EXTERNAL slots unregistered ("(Mode not available)")."""
    out: list[ModeEntry] = []
    for name, main, sub, std_mc, std_fw in _NAV_STATES:
        if name in _SINCE_1_18 and firmware < GUIDED_COURSE_SINCE:
            continue
        std = std_fw if fixed_wing else std_mc
        props = 0 if name in _NOT_ADVANCED else PROP_ADVANCED
        if name == "Termination":
            props |= PROP_NOT_USER_SELECTABLE  # valid, never in can_set_nav_states_mask
        out.append(ModeEntry(std, Px4Mode(main, sub).custom_mode, props,
                             "" if std != STD_NON_STANDARD else name))
    for sub in EXTERNAL_SUB_MODES:
        out.append(ModeEntry(STD_NON_STANDARD, Px4Mode(_P.AUTO, sub).custom_mode,
                             PROP_NOT_USER_SELECTABLE, "(Mode not available)"))
    return tuple(out)


PX4_DEFAULT_FIRMWARE = FirmwareVersion(1, 18, 0)
"""The release the PX4 stub reports unless told (``sim stub --firmware``): the first with
Guided Course (PX4 PR #27156; AUTO sub mode 19 since the EXTERNAL1..8 slots took 11-18)."""
PX4_FIRMWARES = (FirmwareVersion(1, 15, 4), FirmwareVersion(1, 16, 0), PX4_DEFAULT_FIRMWARE)
"""Releases the PX4 stub can stand in for."""

# PX4 src/modules/commander/failsafe/failsafe.cpp Failsafe::fromGfActParam.
_GF_ACTIONS = {1: FailsafeAction.WARN, 2: FailsafeAction.HOLD, 3: FailsafeAction.RETURN,
               4: FailsafeAction.TERMINATE, 5: FailsafeAction.LAND}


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
    unknown_message_result = MavResult.DENIED
    sends_current_mode = True

    def __init__(self, airframe_kind: str = "multicopter",
                 firmware: FirmwareVersion | None = None) -> None:
        self.airframe_kind = airframe_kind
        self.firmware = firmware or PX4_DEFAULT_FIRMWARE
        self._modes = px4_available_modes(self.fixed_wing, self.firmware)
        self.nav_speed_m_s: float | None = None
        """The navigator's cruising speed (None: the default, FW_AIRSPD_TRIM)."""

    @property
    def guided_course(self) -> bool:
        return self.fixed_wing and self.firmware >= GUIDED_COURSE_SINCE

    def available_modes(self) -> tuple[ModeEntry, ...]:
        return self._modes

    def failsafe_delay_s(self, params: ParamReader) -> float:
        delay = params.get("COM_FAIL_ACT_T")
        return delay if delay > FAIL_ACT_DELAY_MIN_S else 0.0

    def on_guided_entry(self, vehicle: VehicleCore) -> None:
        # PX4 src/modules/navigator/course.cpp Course::on_activation: keeps the ground track
        # and the altitude, resets the cruising speed
        s = vehicle.state()
        if vehicle.velocity_valid() and math.hypot(s.east_m_s, s.north_m_s) > 0.1:
            vehicle.guided_course_rad = math.atan2(s.north_m_s, s.east_m_s)
        else:
            vehicle.guided_course_rad = s.psi_rad
        vehicle.guided_h_m = s.h_m
        self.nav_speed_m_s = None
        self._republish(vehicle)

    def _republish(self, vehicle: VehicleCore) -> None:
        """The course setpoint republished: it carries the navigator's cruising speed."""
        vehicle.guided_set_airspeed(None if self.nav_speed_m_s is None
                                    else _clamp_airspeed(vehicle, self.nav_speed_m_s))

    @property
    def fixed_wing(self) -> bool:
        return self.airframe_kind in FIXED_WING_KINDS

    def default_rates_hz(self, link_name: str) -> dict[int, float]:
        """PX4's ONBOARD table on SITL's API link, NORMAL on its GCS link."""
        return dict(PX4_ONBOARD_RATES_HZ if link_name == "api" else PX4_NORMAL_RATES_HZ)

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
        if mode is NavMode.GUIDED and not self.guided_course:
            return None  # Guided Course: fixed-wing, PX4 1.18+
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
            if mode is None and main == Px4MainMode.AUTO and sub in EXTERNAL_SUB_MODES:
                # PX4 externalChecks.cpp checkNonRegisteredModes: no ROS 2 mode registered
                vehicle.statustext_warning("Mode not available")
                return MavResult.TEMPORARILY_REJECTED
            if mode is None:
                # PX4 Commander::handle_command DO_SET_MODE: default -> TRANSITION_DENIED
                vehicle.statustext_warning("Unsupported auto mode" if main == Px4MainMode.AUTO
                                           else "Unsupported mode")
                return MavResult.TEMPORARILY_REJECTED
            return vehicle.request_mode(mode)
        if cmd == MavCmd.NAV_TAKEOFF:
            return vehicle.request_takeoff(p[6] if math.isfinite(p[6]) else None)
        if cmd == MavCmd.NAV_LAND:
            return vehicle.request_mode(NavMode.LAND)
        if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            return vehicle.request_mode(NavMode.RETURN)
        if cmd == MavCmd.DO_REPOSITION:
            return self._reposition(request, vehicle)
        if cmd == MavCmd.DO_CHANGE_SPEED:
            return self._change_speed(request, vehicle)
        if cmd == MavCmd.GUIDED_CHANGE_HEADING and self.firmware >= GUIDED_COURSE_SINCE:
            return self._change_heading(request, vehicle)
        if self.fixed_wing and cmd == MavCmd.DO_CHANGE_ALTITUDE:
            return self._change_altitude(request, vehicle)
        return None

    def _reposition(self, request: CommandRequest, vehicle: VehicleCore) -> MavResult:
        """DO_REPOSITION (a ground station's "fly here"; MAVSDK's goto_location): param2
        flags, param5/6 lat/lon, param7 altitude AMSL (COMMAND_INT: frame 0/5 AMSL, 3/6 above
        home, others DENIED by the stub); NaN / unset = the current coordinate."""
        p = request.params
        # PX4 Commander.cpp Commander::handle_command: bit 0 (CHANGE_MODE) alone, else UNSUPPORTED
        if finite_int(p[1]) != REPOSITION_FLAG_CHANGE_MODE:
            return MavResult.UNSUPPORTED
        alt: float | None = p[6] if math.isfinite(p[6]) else None
        if request.is_int and alt is not None:
            if request.frame in FRAMES_ABOVE_HOME:
                alt += vehicle.home_alt_amsl_m
            elif request.frame not in FRAMES_AMSL:
                return MavResult.DENIED
        result = vehicle.request_mode(NavMode.HOLD)  # Hold; TEMPORARILY_REJECTED if it cannot
        if result != MavResult.ACCEPTED:
            return result
        # PX4 navigator_main.cpp Navigator::run: the target applies only when armed
        vehicle.reposition(*vehicle.geo_target(*command_lat_lon(request), alt))
        return MavResult.ACCEPTED

    def _change_heading(self, request: CommandRequest, vehicle: VehicleCore) -> MavResult:
        # PX4 navigator_main.cpp Navigator::run GUIDED_CHANGE_HEADING: DENIED unless all hold
        # (when disarmed the navigator leaves it to Commander; the stub answers DENIED too)
        p = request.params
        if (not self.fixed_wing or not vehicle.armed or vehicle.mode is not NavMode.GUIDED
                or finite_int(p[0]) != HEADING_TYPE_COURSE_OVER_GROUND
                or not math.isfinite(p[1]) or not vehicle.velocity_valid()):
            return MavResult.DENIED
        result = vehicle.guided_set_course(math.radians(90.0 - p[1]) % (2.0 * math.pi))
        if result == MavResult.ACCEPTED:
            self._republish(vehicle)  # Course::set_course republishes the triplet
        return result

    def _change_speed(self, request: CommandRequest, vehicle: VehicleCore) -> MavResult:
        # PX4 navigator_main.cpp DO_CHANGE_SPEED: always ACCEPTED; param2 <= 0 resets
        p = request.params
        speed = p[1]
        airspeed = (finite_int(p[0]) if math.isfinite(p[0]) else SPEED_TYPE_AIRSPEED
                    ) == SPEED_TYPE_AIRSPEED
        self.nav_speed_m_s = speed if math.isfinite(speed) and speed > 0.0 else None
        if (self.nav_speed_m_s is not None and airspeed and self.fixed_wing
                and vehicle.mode is NavMode.GUIDED):
            # PX4 FixedWingModeManager::vehicle_command_poll: an airspeed applies at once
            vehicle.guided_set_airspeed(_clamp_airspeed(vehicle, self.nav_speed_m_s))
        return MavResult.ACCEPTED

    def _change_altitude(self, request: CommandRequest, vehicle: VehicleCore) -> MavResult:
        p = request.params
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
        result = vehicle.guided_set_altitude(h)
        if vehicle.mode is NavMode.GUIDED:
            self._republish(vehicle)  # Course::set_altitude republishes the triplet
        return result


def _clamp_airspeed(vehicle: VehicleCore, airspeed_m_s: float) -> float:
    lo, hi = vehicle.params.get("FW_AIRSPD_MIN"), vehicle.params.get("FW_AIRSPD_MAX")
    return min(max(airspeed_m_s, lo), max(hi, lo))
