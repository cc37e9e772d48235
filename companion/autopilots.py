"""What the companion must know of each autopilot family: modes, mode commands, failsafes and
the parameters its pre-flight check reads (mavlink-notes 0.3, 1, 2.4; peers 0 and 1.6-1.7).

One profile per family, as Skybrush keeps one adapter per autopilot. A profile is pure data
and small functions; the setpoint adapters (companion/adapters) pick one, the vehicle session
sends what it returns.

* PX4: HEARTBEAT custom_mode is the packed (main, sub) word; MAV_CMD_DO_SET_MODE takes them
  unpacked (param1 CUSTOM_MODE_ENABLED, param2 main, param3 sub). OFFBOARD is main 6; Guided
  Course (PX4-Autopilot PR #27156) is encoded as AUTO sub 11 (the first external-mode slot,
  as the project's stub does; a real PX4 registers external modes under dynamic ids, so a
  real aircraft may show a different word: check it before flying). Hold is AUTO/LOITER.
* ArduPilot: custom_mode is the plain mode number; DO_SET_MODE(1, number). Copter GUIDED 4,
  LOITER 5; Plane GUIDED 15, LOITER 12. There is no offboard-loss failsafe: Copter stops
  after GUID_TIMEOUT without a velocity target, Plane holds its last course for good.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from companion.mavlink.enums import MavAutopilot, MavCmd, MavModeFlag
from companion.mavlink.px4_modes import Px4AutoSubMode, Px4MainMode, unpack_custom_mode

PX4_GUIDED_COURSE_SUB_MODE = 11

_AUTO = int(Px4MainMode.AUTO)
# COM_OBL_RC_ACT -> the PX4 modes its offboard-loss failsafe switches to (main, sub).
PX4_LOSS_MODES: dict[int, tuple[tuple[int, int], ...]] = {
    0: ((int(Px4MainMode.POSCTL), 0), (_AUTO, int(Px4AutoSubMode.LOITER))),
    1: ((int(Px4MainMode.ALTCTL), 0), (_AUTO, int(Px4AutoSubMode.LOITER))),
    2: ((int(Px4MainMode.STABILIZED), 0), (_AUTO, int(Px4AutoSubMode.LOITER))),
    3: ((_AUTO, int(Px4AutoSubMode.RTL)),),
    4: ((_AUTO, int(Px4AutoSubMode.LAND)),),
    5: ((_AUTO, int(Px4AutoSubMode.LOITER)),),
}


@dataclass(frozen=True)
class ModeCommand:
    """A COMMAND_LONG: command id and its params (missing ones 0)."""

    command: int
    params: tuple[float, ...]


@dataclass(frozen=True)
class AutopilotProfile:
    """One autopilot family and the mode the companion flies its vehicles in."""

    family: str
    """``px4`` or ``ardupilot``."""
    autopilot_id: int
    """HEARTBEAT autopilot (MAV_AUTOPILOT_*) the family reports."""
    control_mode: int
    """custom_mode word of the mode the companion commands in."""
    control_mode_name: str
    hold_mode: int
    """custom_mode word of the mode the companion hands over to (end of mission, watchdog)."""
    loss_timeout_param: str | None
    """The autopilot's own setpoint-loss timeout parameter (None: it has none)."""
    preflight_params: tuple[str, ...] = field(default=())

    def mode_word(self, custom_mode: int) -> tuple[int, int]:
        """The mode for the logs: PX4 (main, sub); ArduPilot (number, 0)."""
        if self.family == "px4":
            return unpack_custom_mode(custom_mode)
        return (custom_mode, 0)

    def in_control_mode(self, custom_mode: int) -> bool:
        return custom_mode == self.control_mode

    def set_mode(self, custom_mode: int, *, armed: bool) -> ModeCommand:
        """DO_SET_MODE for a custom_mode word (param1 also carries the armed flag, as MAVSDK
        sends it)."""
        base = int(MavModeFlag.CUSTOM_MODE_ENABLED)
        if armed:
            base |= int(MavModeFlag.SAFETY_ARMED)
        if self.family == "px4":
            main, sub = unpack_custom_mode(custom_mode)
            return ModeCommand(int(MavCmd.DO_SET_MODE), (float(base), float(main), float(sub)))
        return ModeCommand(int(MavCmd.DO_SET_MODE), (float(base), float(custom_mode)))

    def loss_modes(self, params: dict[str, float]) -> tuple[tuple[int, int], ...] | None:
        """Modes (as mode_word) the autopilot's loss failsafe switches to (None: unknown)."""
        if self.family != "px4":
            return None
        action = params.get("COM_OBL_RC_ACT")
        return None if action is None else PX4_LOSS_MODES.get(int(action))


PX4_OFFBOARD = (int(Px4MainMode.OFFBOARD) << 16)
PX4_GUIDED_COURSE = (_AUTO << 16) | (PX4_GUIDED_COURSE_SUB_MODE << 24)
PX4_HOLD = (_AUTO << 16) | (int(Px4AutoSubMode.LOITER) << 24)

PX4_COMMON_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_IN_MODE")

PX4_OFFBOARD_MC = AutopilotProfile(
    "px4", int(MavAutopilot.PX4), PX4_OFFBOARD, "OFFBOARD", PX4_HOLD, "COM_OF_LOSS_T",
    (*PX4_COMMON_PARAMS, "MPC_XY_VEL_MAX"))
PX4_OFFBOARD_FW = AutopilotProfile(
    "px4", int(MavAutopilot.PX4), PX4_OFFBOARD, "OFFBOARD", PX4_HOLD, "COM_OF_LOSS_T",
    (*PX4_COMMON_PARAMS, "FW_AIRSPD_MIN", "FW_AIRSPD_MAX", "FW_AIRSPD_TRIM"))
PX4_COURSE_FW = AutopilotProfile(
    "px4", int(MavAutopilot.PX4), PX4_GUIDED_COURSE, "GUIDED_COURSE", PX4_HOLD, None,
    ("FW_AIRSPD_MIN", "FW_AIRSPD_MAX", "FW_AIRSPD_TRIM"))
ARDUCOPTER_GUIDED = AutopilotProfile(
    "ardupilot", int(MavAutopilot.ARDUPILOTMEGA), 4, "GUIDED", 5, "GUID_TIMEOUT",
    ("GUID_TIMEOUT",))
ARDUPLANE_GUIDED = AutopilotProfile(
    "ardupilot", int(MavAutopilot.ARDUPILOTMEGA), 15, "GUIDED", 12, None,
    ("ARSPD_FBW_MIN", "ARSPD_FBW_MAX", "TRIM_ARSPD_CM"))

FENCE_PARAMS: dict[str, tuple[str, ...]] = {
    "px4": ("GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"),
    "ardupilot": ("FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "FENCE_RADIUS",
                  "FENCE_ALT_MAX")}
"""The autopilot's own geofence, read at pre-flight: on a command path the autopilot holds
without a stream (Guided Course, ArduPlane GUIDED) it is what bounds a fly-away when the
companion dies."""
