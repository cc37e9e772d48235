"""What the companion must know of each autopilot family: modes, mode commands, failsafes and
the parameters its pre-flight check reads (docs/mavlink-notes.md 0.3, 1, 2.4).

One profile per family, as Skybrush keeps one adapter per autopilot. A profile is pure data
and small functions; the setpoint adapters (companion/adapters) pick one, the vehicle session
sends what it returns.

* PX4: HEARTBEAT custom_mode is the packed (main, sub) word; MAV_CMD_DO_SET_MODE takes them
  unpacked (param1 CUSTOM_MODE_ENABLED, param2 main, param3 sub). OFFBOARD is main 6; Guided
  Course (PX4-Autopilot PR #27156, v1.18) is AUTO sub 19 (``px4_custom_mode.h``: 11-18 are
  EXTERNAL1..8, the slots of ROS 2 modes). Hold is AUTO/LOITER. The words here are the
  fallback table: at connect the companion reads the vehicle's own list (AVAILABLE_MODES,
  ``companion.mavlink.standard_modes``) and uses that (``resolve_modes``).
* ArduPilot: custom_mode is the plain mode number; DO_SET_MODE(1, number). Copter GUIDED 4,
  LOITER 5; Plane GUIDED 15, LOITER 12. There is no offboard-loss failsafe: Copter stops
  after GUID_TIMEOUT without a velocity target, Plane holds its last course for good.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from companion.adapters.course_loop import COURSE_LOOP_PARAMS
from companion.mavlink.enums import MavAutopilot, MavCmd, MavModeFlag
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.px4_modes import (
    EXTERNAL_SUB_MODES,
    Px4AutoSubMode,
    Px4MainMode,
    unpack_custom_mode,
)
from companion.mavlink.standard_modes import AvailableMode, ModeDiscovery

PX4_GUIDED_COURSE_SUB_MODE = int(Px4AutoSubMode.GUIDED_COURSE)

_AUTO = int(Px4MainMode.AUTO)
_HOLD_WORD = (_AUTO, int(Px4AutoSubMode.LOITER))
# COM_OBL_RC_ACT -> the PX4 modes its offboard-loss failsafe switches to (main, sub)
# (PX4 failsafe.cpp Failsafe::fromOffboardLossActParam; 0-2 also list Hold, the fallback
# when that manual mode cannot run).
PX4_LOSS_MODES: dict[int, tuple[tuple[int, int], ...]] = {
    0: ((int(Px4MainMode.POSCTL), 0), _HOLD_WORD),
    1: ((int(Px4MainMode.ALTCTL), 0), _HOLD_WORD),
    2: ((int(Px4MainMode.STABILIZED), 0), _HOLD_WORD),
    3: ((_AUTO, int(Px4AutoSubMode.RTL)),),
    4: ((_AUTO, int(Px4AutoSubMode.LAND)),),
    5: (_HOLD_WORD,),
}
SUPPORTED_RELEASES: dict[str, tuple[tuple[int, int], tuple[int, int]]] = {
    "px4": ((1, 15), (1, 18)), "ardupilot": ((4, 4), (4, 7))}
"""The releases (major, minor), inclusive, the project was written for and its stub models."""
PX4_GUIDED_COURSE_SINCE = (1, 18)
"""Guided Course: PX4 PR #27156, first released in v1.18."""
MODE_NAMES = {("px4", "OFFBOARD"): "Offboard", ("px4", "GUIDED_COURSE"): "Guided Course",
              ("ardupilot", "GUIDED"): "GUIDED"}
"""AVAILABLE_MODES names of the control modes (PX4 ui.hpp nav_state_names; ArduPilot
Mode::name())."""
HOLD_MODE_NAMES = {"px4": "Hold", "ardupilot": "LOITER"}
FAIL_ACT_DELAY_MIN_S = 0.1
"""PX4 framework.cpp FailsafeBase::checkFailsafe arms the COM_FAIL_ACT_T delay only above
0.1 s."""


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
    firmware_range: tuple[tuple[int, int], tuple[int, int]] | None = None
    """The releases (major, minor), inclusive, this path was written for (None: the
    family's, ``SUPPORTED_RELEASES``)."""
    control_mode_since: tuple[int, int] | None = None
    """The first release that has the control mode (the fallback table's knowledge)."""

    @property
    def control_mode_key(self) -> str:
        """The control mode's name in the vehicle's AVAILABLE_MODES list."""
        return MODE_NAMES.get((self.family, self.control_mode_name), "")

    @property
    def hold_mode_key(self) -> str:
        return HOLD_MODE_NAMES.get(self.family, "")

    @property
    def releases(self) -> tuple[tuple[int, int], tuple[int, int]]:
        return self.firmware_range or SUPPORTED_RELEASES[self.family]
    legacy_params: tuple[tuple[str, str], ...] = field(default=())
    """(current name, older firmware's name) of renamed pre-flight parameters: the old name
    is read when the current one does not answer (a PARAM_REQUEST_READ of a name the
    firmware lacks gets no reply)."""

    def legacy_name(self, name: str) -> str | None:
        return dict(self.legacy_params).get(name)

    def fallback_params(self, read: dict[str, float]) -> list[str]:
        """The older names to read for pre-flight parameters that did not answer."""
        return [old for new, old in self.legacy_params
                if new in self.preflight_params and new not in read and old not in read]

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

    def loss_modes(self, params: dict[str, float], *, delay_hold: bool = True
                   ) -> tuple[tuple[int, int], ...] | None:
        """Modes (as mode_word) the autopilot's loss failsafe switches to (None: unknown).

        PX4's offboard loss is a mode fallback (failsafe.cpp checkStateAndMode: user takeover
        ``Always``), which FailsafeBase::checkFailsafe never delays; but while another
        failsafe's COM_FAIL_ACT_T delay runs, getSelectedAction shows any action as Hold
        first. So with COM_FAIL_ACT_T > 0.1 s Hold counts as the loss failsafe's too, unless
        ``delay_hold`` is False (a restart's judgement, which has no time window to narrow
        that edge case: there a Hold is a pilot's)."""
        if self.family != "px4":
            return None
        action = params.get("COM_OBL_RC_ACT")
        modes = None if action is None else PX4_LOSS_MODES.get(int(action))
        if modes is None:
            return None
        hold = self.mode_word(self.hold_mode)
        delay = params.get("COM_FAIL_ACT_T")
        if (delay_hold and delay is not None and delay > FAIL_ACT_DELAY_MIN_S
                and hold not in modes):
            modes = (hold, *modes)
        return modes

    def firmware_problem(self, version: FirmwareVersion) -> str | None:
        """Why this path does not fit ``version`` (None: it is in the range written for)."""
        lo, hi = self.releases
        if lo <= (version.major, version.minor) <= hi:
            return None
        return (f"{self.family} {version} is outside {lo[0]}.{lo[1]}-{hi[0]}.{hi[1]}, "
                f"the releases this path was written for")


@dataclass(frozen=True)
class ModeResolution:
    """The modes a vehicle is flown in, as found at connect."""

    profile: AutopilotProfile
    """The adapter's profile with the vehicle's own mode words."""
    source: str
    """``discovered`` (the vehicle's AVAILABLE_MODES) or ``table`` (the fallback table)."""
    missing: str | None = None
    """Why the control mode is not available on this vehicle (None: it is)."""


def _plausible(profile: AutopilotProfile, mode: AvailableMode | None,
               table_word: int) -> AvailableMode | None:
    """A discovered mode, unless its word cannot be the mode of that name: on PX4 the main
    mode is fixed (OFFBOARD 6, AUTO 4 for Hold and Guided Course) and only the sub mode may
    move, and an external mode's slot (AUTO 11-18, a ROS 2 mode registered under the same
    name) is not the built-in mode."""
    if mode is None:
        return None
    if profile.family == "px4":
        main, sub = unpack_custom_mode(mode.custom_mode)
        external = main == Px4MainMode.AUTO and sub in EXTERNAL_SUB_MODES
        if main != unpack_custom_mode(table_word)[0] or external:
            return None
    return mode


def resolve_modes(profile: AutopilotProfile, discovery: ModeDiscovery | None,
                  firmware: FirmwareVersion | None) -> ModeResolution:
    """The control and hold mode words from the vehicle's mode list when it gave a complete
    one, else from the per-firmware table (this module's words, and the release the control
    mode first appeared in)."""
    if discovery is not None and discovery.complete and profile.control_mode_key:
        control = _plausible(profile, discovery.by_name(profile.control_mode_key),
                             profile.control_mode)
        hold = _plausible(profile, discovery.by_name(profile.hold_mode_key),
                          profile.hold_mode) if profile.hold_mode_key else None
        if hold is not None and not hold.selectable:
            hold = None  # the table's hold word: a hold the vehicle refuses helps nobody
        resolved = dataclasses.replace(
            profile, control_mode=profile.control_mode if control is None
            else control.custom_mode,
            hold_mode=profile.hold_mode if hold is None else hold.custom_mode)
        missing = None
        if control is None or not control.selectable:
            missing = (f"{profile.control_mode_key} is not in the vehicle's mode list "
                       f"(AVAILABLE_MODES, {discovery.number_modes} modes)")
        return ModeResolution(resolved, "discovered", missing)
    since = profile.control_mode_since
    if firmware is not None and since is not None and (firmware.major, firmware.minor) < since:
        return ModeResolution(profile, "table",
                              f"{profile.control_mode_key or profile.control_mode_name} first "
                              f"appeared in {profile.family} {since[0]}.{since[1]}; the "
                              f"vehicle runs {firmware}")
    return ModeResolution(profile, "table")


PX4_OFFBOARD = (int(Px4MainMode.OFFBOARD) << 16)
PX4_GUIDED_COURSE = (_AUTO << 16) | (PX4_GUIDED_COURSE_SUB_MODE << 24)
PX4_HOLD = (_AUTO << 16) | (int(Px4AutoSubMode.LOITER) << 24)

PX4_COMMON_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_IN_MODE", "COM_FAIL_ACT_T")

PX4_OFFBOARD_MC = AutopilotProfile(
    "px4", int(MavAutopilot.PX4), PX4_OFFBOARD, "OFFBOARD", PX4_HOLD, "COM_OF_LOSS_T",
    (*PX4_COMMON_PARAMS, "MPC_XY_VEL_MAX"))
PX4_OFFBOARD_FW = AutopilotProfile(
    "px4", int(MavAutopilot.PX4), PX4_OFFBOARD, "OFFBOARD", PX4_HOLD, "COM_OF_LOSS_T",
    (*PX4_COMMON_PARAMS, "FW_AIRSPD_MIN", "FW_AIRSPD_MAX", "FW_AIRSPD_TRIM"))
PX4_COURSE_FW = AutopilotProfile(
    "px4", int(MavAutopilot.PX4), PX4_GUIDED_COURSE, "GUIDED_COURSE", PX4_HOLD, None,
    ("FW_AIRSPD_MIN", "FW_AIRSPD_MAX", "FW_AIRSPD_TRIM", *COURSE_LOOP_PARAMS["px4"]),
    firmware_range=(PX4_GUIDED_COURSE_SINCE, SUPPORTED_RELEASES["px4"][1]),
    control_mode_since=PX4_GUIDED_COURSE_SINCE)
ARDUCOPTER_GUIDED = AutopilotProfile(
    "ardupilot", int(MavAutopilot.ARDUPILOTMEGA), 4, "GUIDED", 5, "GUID_TIMEOUT",
    ("GUID_TIMEOUT",))
ARDUPLANE_AIRSPEED_RENAMES = (("AIRSPEED_MIN", "ARSPD_FBW_MIN"),
                              ("AIRSPEED_MAX", "ARSPD_FBW_MAX"),
                              ("AIRSPEED_CRUISE", "TRIM_ARSPD_CM"))
"""ArduPilot PR #26025 (4.5): the old names (TRIM_ARSPD_CM in cm/s) are gone from 4.5 on."""
ARDUPLANE_GUIDED = AutopilotProfile(
    "ardupilot", int(MavAutopilot.ARDUPILOTMEGA), 15, "GUIDED", 12, None,
    ("AIRSPEED_MIN", "AIRSPEED_MAX", "AIRSPEED_CRUISE", *COURSE_LOOP_PARAMS["ardupilot"]),
    legacy_params=ARDUPLANE_AIRSPEED_RENAMES)

FENCE_PARAMS: dict[str, tuple[str, ...]] = {
    "px4": ("GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"),
    "ardupilot": ("FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "FENCE_RADIUS",
                  "FENCE_ALT_MAX")}
"""The autopilot's own geofence, read at pre-flight: on a command path the autopilot holds
without a stream (Guided Course, ArduPlane GUIDED) it is what bounds a fly-away when the
companion dies."""
