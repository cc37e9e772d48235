"""The pre-flight check: what in the autopilot disagrees with flying this guidance through this
command path, and what the companion will do about it (one line each).

Read once per vehicle after connecting, from the parameters the adapter's autopilot profile
names. ``fatal`` problems (the wrong autopilot family: its mode numbers would be garbage)
refuse the vehicle whatever ``preflight.on_mismatch`` says; the others refuse only with
``on_mismatch: refuse``.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass, field

from companion.adapters import AirspeedLimits, SetpointAdapter
from companion.adapters.autopilots import ModeResolution
from companion.adapters.course import COURSE_CHANNELS
from companion.guidance import GuidanceParams
from companion.mavlink.dialect import mavlink2
from companion.mavlink.enums import MavAutopilot, MavType
from companion.mavlink.firmware import FirmwareVersion

VELOCITY_ADAPTERS = ("px4-multicopter", "ardupilot-copter")
"""Adapters that fly velocity setpoints: a multicopter's command path (a real PX4 fixed-wing
ignores velocity-only offboard setpoints, ArduPlane ignores SET_POSITION_TARGET_*)."""
COURSE_ADAPTERS = ("px4-fw-course", "px4-fw-offboard", "ardupilot-plane")
"""Adapters that fly a fixed-wing's course / carrot command paths."""
FIXED_WING_TYPES = frozenset({mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_TYPE_FLAPPING_WING})
ROTORCRAFT_TYPES = frozenset({
    mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_TYPE_COAXIAL, mavlink2.MAV_TYPE_HELICOPTER,
    mavlink2.MAV_TYPE_HEXAROTOR, mavlink2.MAV_TYPE_OCTOROTOR, mavlink2.MAV_TYPE_TRICOPTER,
    mavlink2.MAV_TYPE_DODECAROTOR, mavlink2.MAV_TYPE_DECAROTOR,
    mavlink2.MAV_TYPE_GENERIC_MULTIROTOR})
"""HEARTBEAT types of multicopters and helicopters (MAV_TYPE_GENERIC, e.g. the stub's
``unicycle``, is neither: no airframe rule applies to it)."""


@dataclass
class PreflightReport:
    problems: list[str] = field(default_factory=list)
    fatal: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    """Risks the user accepted in the config: logged at every start, never refused."""
    airspeed_limits: AirspeedLimits = field(default_factory=AirspeedLimits)
    airspeed_params: list[str] = field(default_factory=list)
    """The parameter names the airspeed limits and cruise were read from."""


PLAUSIBLE_AIRSPEED_M_S = (0.5, 150.0)
AIRSPEED_MIN_NAMES = ("FW_AIRSPD_MIN", "AIRSPEED_MIN", "ARSPD_FBW_MIN")
AIRSPEED_MAX_NAMES = ("FW_AIRSPD_MAX", "AIRSPEED_MAX", "ARSPD_FBW_MAX")
"""PX4; ArduPlane 4.5 and later; ArduPlane before 4.5 (ArduPilot PR #26025). All m/s."""
CRUISE_SCALES = (("FW_AIRSPD_TRIM", 1.0), ("AIRSPEED_CRUISE", 1.0), ("TRIM_ARSPD_CM", 0.01))
"""Cruise airspeed parameters and their scale to m/s (TRIM_ARSPD_CM is cm/s)."""


def _first(params: dict[str, float], names: tuple[str, ...]) -> tuple[str, float] | None:
    return next(((n, params[n]) for n in names if n in params), None)


def airspeed_param_names(params: dict[str, float]) -> list[str]:
    """The airspeed parameters the limits and cruise were read from (for the event)."""
    found = [_first(params, AIRSPEED_MIN_NAMES), _first(params, AIRSPEED_MAX_NAMES),
             _first(params, tuple(n for n, _ in CRUISE_SCALES))]
    return [f[0] for f in found if f is not None]


def autopilot_airspeed_limits(params: dict[str, float]) -> AirspeedLimits:
    """PX4 FW_AIRSPD_MIN/MAX, ArduPlane AIRSPEED_MIN/MAX or (before 4.5) ARSPD_FBW_MIN/MAX
    (m/s), whichever was read; a value no aircraft flies (a mis-decoded parameter) counts as
    not read."""
    def plausible(found: tuple[str, float] | None) -> float | None:
        lo, hi = PLAUSIBLE_AIRSPEED_M_S
        return found[1] if found is not None and lo <= found[1] <= hi else None

    return AirspeedLimits(plausible(_first(params, AIRSPEED_MIN_NAMES)),
                          plausible(_first(params, AIRSPEED_MAX_NAMES)))


def autopilot_cruise_m_s(params: dict[str, float]) -> tuple[str, float] | None:
    """(name, m/s) of the cruise airspeed read: FW_AIRSPD_TRIM, AIRSPEED_CRUISE or
    TRIM_ARSPD_CM / 100."""
    for name, scale in CRUISE_SCALES:
        if name in params:
            return name, params[name] * scale
    return None


def check(adapter: SetpointAdapter, params: dict[str, float], guidance: GuidanceParams, *,
          autopilot: int | None, vehicle_type: int | None, guidance_hz: float,
          firmware: FirmwareVersion | str | None = None, modes: ModeResolution | None = None,
          unsupported: Collection[str] = (), accept_flyaway_risk: bool = False
          ) -> PreflightReport:
    """The pre-flight report for one vehicle (``params``: what could be read; ``firmware``:
    the AUTOPILOT_VERSION release, or why it is unknown, None when not asked; ``modes``: the
    control mode as found at connect; ``unsupported``: command channels this vehicle answered
    UNSUPPORTED)."""
    report = PreflightReport()
    prof = adapter.profile
    if unsupported:
        report.fatal.append(f"adapter {adapter.name}: the autopilot answered UNSUPPORTED to "
                            f"its {', '.join(sorted(unsupported))} command: this path "
                            "cannot fly this vehicle")
    if autopilot is not None and autopilot != prof.autopilot_id:
        try:
            heard = MavAutopilot(autopilot).name
        except ValueError:
            heard = str(autopilot)
        report.fatal.append(f"adapter {adapter.name} is for {prof.family}, but the HEARTBEAT "
                            f"says autopilot {heard}: not commanding this vehicle")
        return report
    if isinstance(firmware, FirmwareVersion):
        problem = prof.firmware_problem(firmware)
        if problem is not None:
            report.fatal.append(f"adapter {adapter.name}: {problem}")
    elif firmware is not None:
        first, last = prof.releases
        report.problems.append(
            f"firmware version unknown ({firmware}): adapter {adapter.name} was written for "
            f"{prof.family} {first[0]}.{first[1]}-{last[0]}.{last[1]}")
    if modes is not None and modes.missing is not None and not report.fatal:  # one line
        report.fatal.append(f"adapter {adapter.name}: {modes.missing}")
    airframe = airframe_mismatch(adapter.name, vehicle_type)
    if airframe is not None:
        report.fatal.append(airframe)
        return report
    if adapter.profile.loss_timeout_param is None:
        # Nothing on the autopilot times out on this path: its own fence must end a flight
        # the companion can no longer steer.
        flyaway = fence_problem(adapter.profile.family, params)
        if flyaway is not None:
            text = (f"adapter {adapter.name}: the autopilot flies its last course for good "
                    f"if the companion dies, and {flyaway}")
            if accept_flyaway_risk:
                report.warnings.append(f"{text} (accepted: preflight.accept_flyaway_risk)")
            else:
                report.fatal.append(f"{text}; enable it, or set "
                                    "preflight.accept_flyaway_risk: true")
    # Unreadable matters only where the companion relies on the value: the autopilot's loss
    # timeout, and the airspeed limits that command paths clamp to.
    needed = [n for n in (prof.loss_timeout_param,) if n is not None]
    if adapter.formulation == "A" and adapter.channels is COURSE_CHANNELS:
        needed += [n for n in prof.preflight_params if "MIN" in n or "MAX" in n]
    for name in needed:
        legacy = prof.legacy_name(name)
        if name not in params and (legacy is None or legacy not in params):
            older = f" (nor {legacy}, its name before ArduPilot 4.5)" if legacy else ""
            report.problems.append(f"{name} unreadable{older}")
    if prof.family == "px4" and prof.loss_timeout_param == "COM_OF_LOSS_T":
        _px4_offboard(params, report.problems)
    if adapter.name == "ardupilot-copter":
        timeout = params.get("GUID_TIMEOUT")
        period = 1.0 / guidance_hz
        if timeout is not None and 3 * period > timeout:
            report.problems.append(
                f"GUID_TIMEOUT = {timeout:g} s is within 3 guidance periods ({period:g} s): "
                "a late tick stops the copter; raise the guidance rate")
    if adapter.name == "px4-multicopter":
        vmax = params.get("MPC_XY_VEL_MAX")
        if vmax is not None and vmax < guidance.airspeed_max_m_s - 1e-6:
            report.problems.append(
                f"MPC_XY_VEL_MAX = {vmax:g} m/s < guidance maximum "
                f"{guidance.airspeed_max_m_s:g} m/s: PX4 caps the fast legs")
    fixed_wing = vehicle_type == MavType.FIXED_WING or adapter.name in (
        "px4-fw-course", "px4-fw-offboard", "ardupilot-plane")
    if fixed_wing:
        limits = autopilot_airspeed_limits(params)
        report.airspeed_limits = limits
        report.airspeed_params = airspeed_param_names(params)
        for name in (*AIRSPEED_MIN_NAMES, *AIRSPEED_MAX_NAMES):
            value = params.get(name)
            lo, hi = PLAUSIBLE_AIRSPEED_M_S
            if value is not None and not lo <= value <= hi:
                report.problems.append(f"{name} = {value:g} m/s is implausible: ignored, "
                                       "airspeed commands are not clamped to it")
        if adapter.formulation == "B":
            _cruise(params, guidance, report.problems)
        else:
            _airspeed_range(limits, guidance, report.problems)
    return report


def airframe_mismatch(adapter_name: str, vehicle_type: int | None) -> str | None:
    """Why this adapter cannot fly this airframe (HEARTBEAT type), or None."""
    if vehicle_type is None:
        return None
    try:
        heard = mavlink2.enums["MAV_TYPE"][vehicle_type].name
    except KeyError:
        heard = str(vehicle_type)
    if adapter_name in VELOCITY_ADAPTERS and vehicle_type in FIXED_WING_TYPES:
        return (f"adapter {adapter_name} flies velocity setpoints, but the HEARTBEAT says "
                f"{heard}: a fixed-wing autopilot does not fly them (use px4-fw-course, "
                "px4-fw-offboard or ardupilot-plane)")
    if adapter_name in COURSE_ADAPTERS and vehicle_type in ROTORCRAFT_TYPES:
        return (f"adapter {adapter_name} flies fixed-wing course commands, but the HEARTBEAT "
                f"says {heard}: a multicopter's autopilot has no such path (use "
                "px4-multicopter or ardupilot-copter)")
    return None


PX4_SAFE_GF_ACTIONS = {2: "Hold", 3: "Return", 5: "Land"}
"""PX4 GF_ACTION values that end a flight safely (not 0 none, 1 warning, 4 terminate)."""
ARDUPLANE_SAFE_FENCE_ACTIONS = {1: "RTL", 8: "AUTOLAND or RTL"}
"""ArduPlane FENCE_ACTION values that bring a GUIDED aircraft back. Not 0 (report only), 7
(throttle left to a pilot), nor 6: ArduPlane/fence.cpp Plane::fence_check sets GUIDED, which a
GUIDED aircraft is already in, so Plane::set_mode returns early and the companion's last
GUIDED_CHANGE_HEADING stays in force (ModeGuided::update flies it while target_heading_type is
set): the aircraft keeps its course past the fence."""
ARDUPILOT_FENCE_CIRCLE = 2


def fence_problem(family: str, params: dict[str, float]) -> str | None:
    """Why the autopilot's own fence does not bound a fly-away (None: it does): a circle
    about home with an action that ends the flight safely."""
    def whole(name: str) -> int | None:
        value = params.get(name)
        return None if value is None or not math.isfinite(value) else round(value)

    if family == "px4":
        action, radius = whole("GF_ACTION"), params.get("GF_MAX_HOR_DIST")
        if action is None or radius is None or not math.isfinite(radius):
            return "its geofence (GF_ACTION, GF_MAX_HOR_DIST) is unreadable"
        if radius <= 0:
            return "its geofence is off (GF_MAX_HOR_DIST = 0)"
        if action not in PX4_SAFE_GF_ACTIONS:
            return (f"its geofence action GF_ACTION = {action} does not end the flight "
                    "(need 2 Hold, 3 Return or 5 Land)")
        return None
    enable, kind, action = whole("FENCE_ENABLE"), whole("FENCE_TYPE"), whole("FENCE_ACTION")
    if enable is None or kind is None or action is None:
        return "its fence (FENCE_ENABLE, FENCE_TYPE, FENCE_ACTION) is unreadable"
    if enable != 1:
        return "its fence is off (FENCE_ENABLE = 0)"
    if not kind & ARDUPILOT_FENCE_CIRCLE:
        return (f"its fence has no circle about home (FENCE_TYPE = {kind}, needs its value 2; "
                "a polygon cannot be checked from here)")
    if action not in ARDUPLANE_SAFE_FENCE_ACTIONS:
        return (f"its fence action FENCE_ACTION = {action} does not bring it back "
                "(need 1 RTL or 8 AUTOLAND; 6 GUIDED leaves a GUIDED aircraft on its course)")
    return None


def _px4_offboard(params: dict[str, float], problems: list[str]) -> None:
    loss = params.get("COM_OF_LOSS_T")
    if loss is not None and loss > 2.0:
        problems.append(f"COM_OF_LOSS_T = {loss:g} s: offboard loss acts late")
    action = params.get("COM_OBL_RC_ACT")
    if action is not None and int(action) in (0, 1, 2):
        problems.append(f"COM_OBL_RC_ACT = {int(action)} needs RC (Position/Altitude/"
                        "Stabilized); use 5 Hold or 4 Land for a companion-only fleet")


def _airspeed_range(limits: AirspeedLimits, guidance: GuidanceParams,
                    problems: list[str]) -> None:
    lo, hi = limits.min_m_s, limits.max_m_s
    if lo is not None and lo > guidance.airspeed_min_m_s + 1e-6:
        problems.append(f"autopilot minimum airspeed {lo:g} m/s > guidance minimum "
                        f"{guidance.airspeed_min_m_s:g} m/s: airspeed commands are raised to "
                        f"{lo:g} m/s, so phase keeping loses authority on slow legs")
    if hi is not None and hi < guidance.airspeed_max_m_s - 1e-6:
        problems.append(f"autopilot maximum airspeed {hi:g} m/s < guidance maximum "
                        f"{guidance.airspeed_max_m_s:g} m/s: airspeed commands are capped at "
                        f"{hi:g} m/s, so fast legs fall behind")
    if lo is not None and hi is not None and lo > hi:
        problems.append(f"autopilot airspeed limits inverted ({lo:g} > {hi:g} m/s)")


def _cruise(params: dict[str, float], guidance: GuidanceParams, problems: list[str]) -> None:
    found = autopilot_cruise_m_s(params)
    if found is None:
        return
    name, trim = found
    if abs(trim - guidance.field_speed_m_s) > 0.5:
        problems.append(f"{name}: cruise {trim:g} m/s, but the constant-airspeed guidance "
                        f"assumes {guidance.field_speed_m_s:g} m/s (field_speed_m_s): "
                        "the orbit is flown at the cruise speed, phase keeping adapts")
