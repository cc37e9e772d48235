"""The autopilot-neutral vehicle core: arming, modes, offboard proof of life and failsafes, the
navigator that turns a mode into an airframe demand, and fixed-step physics on mission time.

No I/O and no clock: the server calls :meth:`VehicleCore.advance_to` with the mission time
before it reads or changes anything, so physics always runs on the fixed grid
``t = k * step_s`` whatever the wall-clock jitter (the same trajectory at any time scale).
Parameters are read by their PX4 names (the stub's internal vocabulary; another personality
maps its own names onto them through ``Personality.vehicle_params``).

GUIDED (``NavMode.GUIDED``) holds commands that need no stream: for a fixed-wing a course over
ground (or heading), an airspeed and an altitude, loitering about the entry point until a
course arrives; for a multicopter (ArduCopter) the latest velocity setpoint until GUID_TIMEOUT
without an update (then it stops, stays in GUIDED, and the timeout is counted), position
setpoints (no timeout) and a takeoff to an altitude without leaving the mode.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from companion.config.geo import GeoOrigin
from companion.mavlink.enums import MavLandedState, MavResult, MavSeverity
from sim.stub.airframes import (
    Airframe,
    AirframeState,
    Demand,
    DemandKind,
    MulticopterAirframe,
    UnicycleAirframe,
)
from sim.stub.params import ParamReader
from sim.stub.personality import FailsafeAction, NavMode, Personality
from sim.stub.setpoint import FW_NO_GUIDANCE, Setpoint

MAX_CATCH_UP_STEPS = 100_000
"""Beyond this many steps behind (a stalled process) the core skips ahead instead."""
ARRIVED_M = 1.0
TAKEOFF_DONE_M = 0.2
MANUAL_MODES = (NavMode.POSITION, NavMode.ALTITUDE, NavMode.MANUAL, NavMode.STABILIZED,
                NavMode.ACRO)
FAILSAFE_MODES = {FailsafeAction.HOLD: NavMode.HOLD, FailsafeAction.RETURN: NavMode.RETURN,
                  FailsafeAction.LAND: NavMode.LAND, FailsafeAction.POSITION: NavMode.POSITION,
                  FailsafeAction.ALTITUDE: NavMode.ALTITUDE,
                  FailsafeAction.STABILIZED: NavMode.STABILIZED}


@dataclass(frozen=True)
class ModeTransition:
    t_s: float
    from_mode: str
    to_mode: str
    reason: str


@dataclass(frozen=True)
class FailsafeEvent:
    t_s: float
    kind: str
    action: str


ModeListener = Callable[[ModeTransition], None]
TextListener = Callable[[int, str], None]
SampleListener = Callable[[float, AirframeState], None]


class VehicleCore:
    """State machine + navigator + physics of one vehicle."""

    def __init__(self, *, airframe: Airframe, params: ParamReader, personality: Personality,
                 home_x_m: float, home_y_m: float, wind_m_s: tuple[float, float],
                 step_s: float, start_t_s: float, frozen_until_offboard: bool = False,
                 refuse_offboard: int = 0, arm_delay_s: float = 0.0) -> None:
        self.airframe = airframe
        self.params = params
        self.personality = personality
        self.home_x_m = home_x_m
        self.home_y_m = home_y_m
        self.wind_m_s = wind_m_s
        self.step_s = step_s
        self._k = math.floor(start_t_s / step_s)
        self.t_s = self._k * step_s
        self.boot_t_s = self.t_s
        self.armed = False
        self.mode = NavMode.HOLD
        self.frozen = frozen_until_offboard
        # A frozen start also waits for mission time 0, so that every vehicle of a run
        # begins the mission at its start state at t = 0 (architecture: Time contract).
        self._hold_until_epoch = frozen_until_offboard
        self.refuse_offboard_left = refuse_offboard
        self.armable_from_t_s = self.t_s + arm_delay_s
        self.setpoint: Setpoint | None = None
        self.setpoint_t_s: float | None = None
        self._setpoint_hold_h_m = 0.0
        self._anchor = (0.0, 0.0, 0.0)
        self._takeoff_h_m = 0.0
        self._armed_t_s = 0.0
        self._flew_since_arming = False
        self._landed_since_t_s: float | None = None
        self._gcs_heartbeat_t_s: float | None = None
        self._datalink_lost = False
        self._params_version = -1
        self.transitions: list[ModeTransition] = []
        self.failsafes: list[FailsafeEvent] = []
        self.on_mode_change: ModeListener | None = None
        self.on_statustext: TextListener | None = None
        self.on_step: SampleListener | None = None
        # GUIDED targets (see the module docstring); ENU radians, m/s, m above home.
        self.guided_course_rad: float | None = None
        self.guided_course_is_heading = False
        self.guided_turn_rate_cap_rad_s: float | None = None
        self.guided_airspeed_m_s: float | None = None
        self.guided_h_m: float | None = None
        self._guided_entry_t_s = -math.inf
        self._guided_takeoff_h_m: float | None = None
        self._guided_timed_out = False
        self._guided_stop: tuple[float, float, float] | None = None
        self._pending_failsafe: tuple[float, str, FailsafeAction] | None = None
        self.guided_timeouts: list[float] = []
        """Mission times at which a GUIDED velocity setpoint timed out (GUID_TIMEOUT)."""
        self._fence_breached = False
        self.fence_breaches: list[float] = []
        """Mission times of each new breach of the autopilot's own fence."""
        self._fw_coast: tuple[float, float, float] | None = None
        """PX4 fixed-wing OFFBOARD without a position: (turn rate, airspeed, altitude) kept."""
        self._apply_params()
        self._set_anchor_here()

    # -- derived state ---------------------------------------------------------------------

    def state(self) -> AirframeState:
        return self.airframe.state()

    @property
    def landed(self) -> bool:
        return self.airframe.state().on_ground

    @property
    def landed_state(self) -> MavLandedState:
        if self.landed:
            return MavLandedState.ON_GROUND
        if self.mode is NavMode.TAKEOFF:
            return MavLandedState.TAKEOFF
        if self.mode is NavMode.LAND:
            return MavLandedState.LANDING
        return MavLandedState.IN_AIR

    @property
    def anchor(self) -> tuple[float, float, float]:
        """The hold / land / takeoff point (fleet ENU)."""
        return self._anchor

    def armable(self) -> bool:
        """Pre-arm checks: boot delay over and a manual-input setting that needs no RC."""
        return self.t_s >= self.armable_from_t_s and self.params.get_int("COM_RC_IN_MODE") != 0

    def velocity_valid(self) -> bool:
        """A valid horizontal velocity estimate: the stub's estimator is ready once the boot
        delay (``arm_delay_s``, the pre-arm wait) is over."""
        return self.t_s >= self.armable_from_t_s

    def offboard_signal(self) -> bool:
        """A valid setpoint within COM_OF_LOSS_T (mission s)."""
        if self.setpoint_t_s is None:
            return False
        return self.t_s - self.setpoint_t_s <= self.params.get("COM_OF_LOSS_T")

    # -- events ----------------------------------------------------------------------------

    def statustext(self, severity: int, text: str) -> None:
        if self.on_statustext is not None:
            self.on_statustext(severity, text)

    def statustext_warning(self, text: str) -> None:
        self.statustext(MavSeverity.WARNING, text)

    def _set_mode(self, mode: NavMode, reason: str) -> None:
        if mode is self.mode:
            return
        old = self.mode
        self.mode = mode
        self._fw_coast = None
        if mode is NavMode.OFFBOARD or mode is NavMode.GUIDED:
            self.frozen = False
        if mode in (NavMode.HOLD, NavMode.LAND, NavMode.BRAKE) or mode in MANUAL_MODES:
            self._set_anchor_here()  # a stick-less manual mode holds where it began
        if old is NavMode.GUIDED or mode is NavMode.GUIDED:
            self._reset_guided(entering=mode is NavMode.GUIDED)
        if mode is NavMode.RETURN:
            self._set_anchor_here()
        event = ModeTransition(self.t_s, self.personality.mode_name(old),
                               self.personality.mode_name(mode), reason)
        self.transitions.append(event)
        if self.on_mode_change is not None:
            self.on_mode_change(event)

    def _reset_guided(self, entering: bool) -> None:
        self.guided_course_rad = None
        self.guided_course_is_heading = False
        self.guided_turn_rate_cap_rad_s = None
        self._guided_takeoff_h_m = None
        self._guided_timed_out = False
        self._guided_stop = None
        if self.personality.guided_resets_targets:
            self.guided_airspeed_m_s = None
            self.guided_h_m = None
        if entering:
            self._guided_entry_t_s = self.t_s
            self._set_anchor_here()
            self.personality.on_guided_entry(self)

    def resume_in_flight(self) -> None:
        """A restarted autopilot process picking up a vehicle that is still flying: armed,
        unfrozen, in the hold mode around where it is (no takeoff, no arming checks)."""
        self.frozen = False
        self._hold_until_epoch = False
        self._set_armed(True, "restart in flight")
        self._flew_since_arming = True
        self._set_anchor_here()

    def _set_anchor_here(self) -> None:
        s = self.airframe.state()
        self._anchor = (s.x_m, s.y_m, s.h_m)

    def _set_armed(self, armed: bool, reason: str) -> None:
        if armed == self.armed:
            return
        self.armed = armed
        self._armed_t_s = self.t_s
        self._flew_since_arming = False
        self._landed_since_t_s = self.t_s if self.landed else None
        self.statustext(MavSeverity.INFO, f"{'Armed' if armed else 'Disarmed'} by {reason}")
        # A mode change is not involved, but clients watch base_mode: tell them now.
        if self.on_mode_change is not None:
            self.on_mode_change(ModeTransition(self.t_s, self.personality.mode_name(self.mode),
                                               self.personality.mode_name(self.mode),
                                               "armed" if armed else "disarmed"))

    # -- requests (from commands) ----------------------------------------------------------

    def request_arm(self, force: bool) -> MavResult:
        if self.armed:
            return MavResult.ACCEPTED
        if not force and not self.armable():
            self.statustext_warning("Arming denied: pre-arm checks failed")
            return MavResult.TEMPORARILY_REJECTED
        if not force and self.mode is NavMode.OFFBOARD and not self.offboard_signal():
            self.statustext_warning("Arming denied: no offboard signal")
            return MavResult.TEMPORARILY_REJECTED
        self._set_armed(True, "external command")
        return MavResult.ACCEPTED

    def request_disarm(self, force: bool) -> MavResult:
        if not self.armed:
            return MavResult.ACCEPTED
        if not force and not self.landed:
            self.statustext_warning("Disarming denied: not landed")
            return MavResult.TEMPORARILY_REJECTED
        self._set_armed(False, "external command")
        return MavResult.ACCEPTED

    def request_mode(
            self, mode: NavMode, reason: str = "command") -> MavResult:
        if mode is self.mode:
            return MavResult.ACCEPTED
        if mode is NavMode.OFFBOARD:
            if self.refuse_offboard_left > 0:
                self.refuse_offboard_left -= 1
                self.statustext_warning("Offboard refused (stub --refuse-offboard)")
                return MavResult.TEMPORARILY_REJECTED
            if not self.offboard_signal():
                self.statustext_warning("Switching to Offboard is currently not available")
                return MavResult.TEMPORARILY_REJECTED
        elif mode is NavMode.TAKEOFF:
            return self.request_takeoff(None)
        elif mode is NavMode.MISSION:
            self.statustext_warning("Mission rejected: no valid mission")
            return MavResult.TEMPORARILY_REJECTED
        elif mode in MANUAL_MODES or mode is NavMode.READY:
            self.statustext_warning("Mode not available: no manual control input")
            return MavResult.TEMPORARILY_REJECTED
        elif mode is NavMode.TERMINATION:
            return MavResult.DENIED
        elif mode is NavMode.GUIDED and self.fixed_wing and (not self.armed or self.landed):
            self.statustext_warning("Guided: not available on the ground")
            return MavResult.TEMPORARILY_REJECTED
        self._set_mode(mode, reason)
        return MavResult.ACCEPTED

    @property
    def fixed_wing(self) -> bool:
        return isinstance(self.airframe, UnicycleAirframe)

    # -- GUIDED targets (commands without a stream) ------------------------------------------

    def guided_set_course(self, course_rad: float, *, heading: bool = False,
                          turn_rate_cap_rad_s: float | None = None) -> MavResult:
        """Hold a course over ground (ENU rad; ``heading``: air-relative heading instead);
        only in GUIDED (entered by a mode change, never by this command)."""
        if self.mode is not NavMode.GUIDED:
            return MavResult.FAILED
        self.guided_course_rad = course_rad
        self.guided_course_is_heading = heading
        self.guided_turn_rate_cap_rad_s = turn_rate_cap_rad_s
        return MavResult.ACCEPTED

    def guided_set_airspeed(self, airspeed_m_s: float | None) -> MavResult:
        """The GUIDED airspeed (None: back to the cruise airspeed FW_AIRSPD_TRIM)."""
        self.guided_airspeed_m_s = airspeed_m_s
        return MavResult.ACCEPTED

    def guided_set_altitude(self, h_m: float) -> MavResult:
        """The GUIDED altitude (m above home)."""
        self.guided_h_m = h_m
        return MavResult.ACCEPTED

    def request_guided_takeoff(self, h_m: float) -> MavResult:
        """ArduCopter's NAV_TAKEOFF: in GUIDED, armed, on the ground; climbs to ``h_m`` above
        home and hovers there, staying in GUIDED."""
        if self.mode is not NavMode.GUIDED or not self.armed or not self.landed:
            self.statustext_warning("Takeoff: needs GUIDED, armed and landed")
            return MavResult.FAILED
        if not 0.0 < h_m < 10_000.0:
            return MavResult.DENIED
        self._set_anchor_here()
        self._guided_takeoff_h_m = h_m
        self._guided_entry_t_s = self.t_s  # setpoints sent before the takeoff are stale
        return MavResult.ACCEPTED

    def reposition(self, x_m: float | None, y_m: float | None, h_m: float | None) -> None:
        """Fly to a point and stay there (a ground station's "fly here", DO_REPOSITION): in
        HOLD a multicopter hovers at it, a fixed-wing loiters about it; in GUIDED it replaces
        the guided target (setpoints, course, altitude). None keeps that coordinate of the
        current position (fleet ENU, h above home). Ignored while disarmed or in another
        mode: the personality has already changed the mode as its firmware does."""
        if not self.armed or self.mode not in (NavMode.HOLD, NavMode.GUIDED):
            return
        s = self.state()
        self._anchor = (s.x_m if x_m is None else x_m, s.y_m if y_m is None else y_m,
                        s.h_m if h_m is None else h_m)
        if self.mode is NavMode.GUIDED:
            self.guided_course_rad = None
            self.guided_h_m = None
            self._guided_takeoff_h_m = None
            self._guided_stop = None
            self._guided_entry_t_s = self.t_s  # earlier setpoints no longer apply

    def _guided_setpoint(self) -> Setpoint | None:
        if self.setpoint is None or self.setpoint_t_s is None:
            return None
        return self.setpoint if self.setpoint_t_s >= self._guided_entry_t_s else None

    def request_takeoff(self, altitude_amsl_m: float | None) -> MavResult:
        if not self.armed:
            self.statustext_warning("Takeoff denied: disarmed")
            return MavResult.TEMPORARILY_REJECTED
        default_h = self.params.get("MIS_TAKEOFF_ALT")
        if altitude_amsl_m is None:
            target = self.state().h_m + default_h if not self.landed else default_h
        else:
            target = altitude_amsl_m - self.home_alt_amsl_m
            if not 0.0 < target < 10_000.0:
                return MavResult.DENIED
        if self.mode is NavMode.TAKEOFF:
            return MavResult.ACCEPTED  # a retry: keep the running takeoff
        self._takeoff_h_m = max(target, default_h if self.landed else 0.0)
        self._set_anchor_here()
        self._set_mode(NavMode.TAKEOFF, "command")
        return MavResult.ACCEPTED

    home_alt_amsl_m = 0.0
    """Set by the server: AMSL altitude of home (h = 0), for AMSL command altitudes."""
    origin: GeoOrigin = GeoOrigin()
    """Set by the server: the fleet frame's origin, for commands with a latitude/longitude."""

    def geo_target(self, lat_deg: float | None, lon_deg: float | None, alt_amsl_m: float | None
                   ) -> tuple[float | None, float | None, float | None]:
        """A command's target in fleet ENU (x, y, h above home); None where unset."""
        x = y = None
        if lat_deg is not None and lon_deg is not None:
            x, y, _ = self.origin.to_enu_m(lat_deg, lon_deg)
        h = None if alt_amsl_m is None else alt_amsl_m - self.home_alt_amsl_m
        return x, y, h

    # -- inputs ----------------------------------------------------------------------------

    def on_setpoint(self, setpoint: Setpoint) -> None:
        """An accepted offboard setpoint (proof of life in any mode; applied in OFFBOARD)."""
        self.setpoint = setpoint
        self.setpoint_t_s = self.t_s
        if setpoint.fw_type != FW_NO_GUIDANCE:
            self._fw_coast = None
        self._guided_timed_out = False
        self._guided_stop = None
        if setpoint.h_m is None and setpoint.up_m_s is None:
            self._setpoint_hold_h_m = self.state().h_m

    def on_gcs_heartbeat(self) -> None:
        self._gcs_heartbeat_t_s = self.t_s
        if self._datalink_lost:
            self._datalink_lost = False
            self.statustext(MavSeverity.INFO, "Data link regained")

    # -- physics ---------------------------------------------------------------------------

    def advance_to(self, t_s: float, *, judge: bool = True) -> None:
        """Integrate fixed steps until the state is at the last grid time <= t_s. ``judge``
        False skips the input-age checks (offboard loss, GUID_TIMEOUT) on the way: the server
        catching up after its own stall, before the input that waited meanwhile is read."""
        target_k = math.floor(t_s / self.step_s)
        if target_k - self._k > MAX_CATCH_UP_STEPS:
            self._k = target_k - MAX_CATCH_UP_STEPS
        while self._k < target_k:
            self._k += 1
            self.t_s = self._k * self.step_s
            self._step(judge)

    def _apply_params(self) -> None:
        if self.params.version == self._params_version:
            return
        self._params_version = self.params.version
        p = self.params
        frame = self.airframe
        if isinstance(frame, UnicycleAirframe):
            lim = frame.limits
            lim.airspeed_min_m_s = p.get("FW_AIRSPD_MIN")
            lim.airspeed_max_m_s = max(p.get("FW_AIRSPD_MAX"), lim.airspeed_min_m_s)
            lim.airspeed_trim_m_s = min(max(p.get("FW_AIRSPD_TRIM"), lim.airspeed_min_m_s),
                                        lim.airspeed_max_m_s)
            lim.turn_rate_max_rad_s = p.get("SIM_FW_TURN_RMAX")
            lim.climb_rate_max_m_s = p.get("FW_T_CLMB_MAX")
            lim.loiter_radius_min_m = p.get("NAV_LOITER_RAD")
        elif isinstance(frame, MulticopterAirframe):
            mc = frame.limits
            mc.horizontal_speed_max_m_s = p.get("MPC_XY_VEL_MAX")
            mc.cruise_speed_m_s = p.get("MPC_XY_CRUISE")
            mc.up_speed_max_m_s = p.get("MPC_Z_VEL_MAX_UP")
            mc.down_speed_max_m_s = p.get("MPC_Z_VEL_MAX_DN")
            mc.yaw_rate_max_rad_s = math.radians(p.get("MPC_YAWRAUTO_MAX"))
            mc.tau_s = p.get("SIM_MC_TAU")

    def _failsafe(self, kind: str, action: FailsafeAction, text: str) -> None:
        self.failsafes.append(FailsafeEvent(self.t_s, kind, action.value))
        self.statustext(MavSeverity.CRITICAL, f"{text}, failsafe: {action.value}")
        if action is FailsafeAction.DISARM:
            self._set_mode(NavMode.HOLD, kind)
            self._set_armed(False, f"failsafe ({kind})")
        elif action is FailsafeAction.TERMINATE:
            self._set_mode(NavMode.TERMINATION, kind)
            self._set_armed(False, f"termination ({kind})")
        elif action is FailsafeAction.GUIDED:
            self._set_mode(NavMode.GUIDED, kind)
            self._anchor = (self.home_x_m, self.home_y_m,
                            max(self.params.get("RTL_RETURN_ALT"), 10.0))
            self.guided_h_m = self._anchor[2]
        elif action is not FailsafeAction.WARN:
            self._set_mode(FAILSAFE_MODES[action], kind)

    def _delayed_failsafe(self, kind: str, action: FailsafeAction, text: str) -> None:
        """A failsafe the autopilot delays (PX4 COM_FAIL_ACT_T): Hold first, the action when
        the delay ends, unless a mode change took over meanwhile."""
        delay = self.personality.failsafe_delay_s(self.params)
        # PX4 framework.cpp FailsafeBase::getSelectedAction: Hold while _current_delay > 0
        if delay <= 0.0 or action in (FailsafeAction.HOLD, FailsafeAction.DISARM,
                                      FailsafeAction.TERMINATE):
            self._failsafe(kind, action, text)
            return
        self.failsafes.append(FailsafeEvent(self.t_s, kind, f"hold, then {action.value}"))
        self.statustext(MavSeverity.CRITICAL, f"{text}, failsafe: hold for {delay:g} s")
        self._set_mode(NavMode.HOLD, f"{kind} (delay)")
        self._pending_failsafe = (self.t_s + delay, kind, action)

    def _check_pending_failsafe(self) -> None:
        pending = self._pending_failsafe
        if pending is None:
            return
        due_s, kind, action = pending
        if self.mode is not NavMode.HOLD or not self.armed:
            self._pending_failsafe = None  # a mode change during the delay: user takeover
        elif self.t_s >= due_s:
            self._pending_failsafe = None
            self._failsafe(kind, action, "Failsafe delay over")

    def fence_excess_m(self) -> float:
        """How far the vehicle is past the autopilot's circle / max-altitude fence (m; <= 0
        inside, -inf with no fence)."""
        s = self.state()
        excess = -math.inf
        radius = self.params.get("GF_MAX_HOR_DIST")
        if radius > 0.0:
            excess = math.hypot(s.x_m - self.home_x_m, s.y_m - self.home_y_m) - radius
        ceiling = self.params.get("GF_MAX_VER_DIST")
        if ceiling > 0.0:
            excess = max(excess, s.h_m - ceiling)
        return excess

    def _check_fence(self) -> None:
        """A new breach of the fence, armed and airborne, triggers the fence action once; it
        re-arms when the vehicle is back inside (no polygons: the stub has no fence upload)."""
        action = self.personality.fence_action(self.params)
        if action is None or not self.armed or self.landed:
            self._fence_breached = False
            return
        outside = self.fence_excess_m() > 0.0
        # ArduPlane/fence.cpp Plane::fence_check and PX4 Failsafe::fromGfActParam (per
        # personality's fence_action): a new breach while armed acts once, not every check
        if outside and not self._fence_breached:
            self.fence_breaches.append(self.t_s)
            self._failsafe("geofence", action, "Geofence breached")
        self._fence_breached = outside

    def _check_failsafes(self) -> None:
        p = self.params
        if self.mode is NavMode.OFFBOARD and not self.offboard_signal():
            self._failsafe("offboard_loss", self.personality.offboard_loss_action(p),
                           "Offboard connection lost")
        dll = self.personality.datalink_loss_action(p)
        if (dll is not None and self.armed and not self._datalink_lost
                and self._gcs_heartbeat_t_s is not None
                and self.t_s - self._gcs_heartbeat_t_s > p.get("COM_DL_LOSS_T")):
            self._datalink_lost = True
            self._delayed_failsafe("datalink_loss", dll, "Connection to ground station lost")

    def _check_guided_timeout(self) -> None:
        """ArduCopter: a GUIDED velocity target older than GUID_TIMEOUT stops the vehicle."""
        if self.mode is not NavMode.GUIDED or self.fixed_wing or self._guided_timed_out:
            return
        sp = self._guided_setpoint()
        if sp is None or not sp.has_velocity or self.setpoint_t_s is None:
            return
        if self.t_s - self.setpoint_t_s > self.params.get("GUID_TIMEOUT"):
            self._guided_timed_out = True
            s = self.state()
            self._guided_stop = (s.x_m, s.y_m, s.h_m)
            self.guided_timeouts.append(self.t_s)

    def _check_auto_disarm(self) -> None:
        if not self.armed:
            return
        if not self.landed:
            self._flew_since_arming = True
            self._landed_since_t_s = None
            return
        if self._landed_since_t_s is None:
            self._landed_since_t_s = self.t_s
        if self.mode is NavMode.TAKEOFF or self._guided_takeoff_h_m is not None:
            return
        if self._flew_since_arming:
            limit = self.params.get("COM_DISARM_LAND")
            since = self._landed_since_t_s
        else:
            limit = self.params.get("COM_DISARM_PRFLT")
            since = self._armed_t_s
        if limit > 0.0 and self.t_s - since >= limit:
            if self.mode in (NavMode.LAND, NavMode.RETURN):
                self._set_mode(NavMode.HOLD, "landed")
            self._set_armed(False, "auto disarm")

    def _step(self, judge: bool = True) -> None:
        self._apply_params()
        if judge:
            self._check_failsafes()
        self._check_pending_failsafe()
        if judge:
            self._check_guided_timeout()
        self._check_auto_disarm()
        demand = self._demand()
        self.airframe.step(demand, self.wind_m_s, self.step_s)
        self._check_fence()
        if self.mode is NavMode.TAKEOFF and self.state().h_m >= self._takeoff_h_m - TAKEOFF_DONE_M:
            self._set_mode(NavMode.HOLD, "takeoff complete")
        if (self._guided_takeoff_h_m is not None
                and self.state().h_m >= self._guided_takeoff_h_m - TAKEOFF_DONE_M):
            self._guided_takeoff_h_m = None
            self._set_anchor_here()
            self.statustext(MavSeverity.INFO, "Takeoff complete")
        if self.on_step is not None:
            self.on_step(self.t_s, self.airframe.state())

    # -- navigator -------------------------------------------------------------------------

    def _demand(self) -> Demand:
        s = self.airframe.state()
        if (self.frozen or self.mode is NavMode.TERMINATION
                or (self._hold_until_epoch and self.t_s < 0.0)):
            return Demand(DemandKind.FROZEN)
        if not self.armed:
            return Demand(DemandKind.IDLE if s.on_ground else DemandKind.FROZEN)
        fixed_wing = isinstance(self.airframe, UnicycleAirframe)
        ax, ay, ah = self._anchor
        mode = self.mode
        if mode is NavMode.OFFBOARD and self.setpoint is not None:
            return self._offboard_demand(self.setpoint)
        if mode is NavMode.GUIDED:
            return self._guided_demand(s, fixed_wing)
        if mode is NavMode.TAKEOFF:
            if fixed_wing:
                speed = self.params.get("FW_AIRSPD_TRIM")
                return Demand(DemandKind.VELOCITY, east_m_s=speed * math.cos(s.psi_rad),
                              north_m_s=speed * math.sin(s.psi_rad),
                              up_m_s=self.params.get("FW_T_CLMB_MAX"), turn_rate_rad_s=0.0)
            climb = min(self.params.get("MPC_TKO_SPEED"), max(0.3, self._takeoff_h_m - s.h_m))
            return Demand(DemandKind.POSITION, x_m=ax, y_m=ay, h_m=self._takeoff_h_m,
                          up_m_s=climb)
        if mode is NavMode.LAND:
            if s.on_ground:
                return Demand(DemandKind.IDLE)
            if fixed_wing:
                speed = self.params.get("FW_AIRSPD_MIN")
                sink = min(2.0, self.params.get("FW_T_CLMB_MAX"))
                return Demand(DemandKind.VELOCITY, east_m_s=speed * math.cos(s.psi_rad),
                              north_m_s=speed * math.sin(s.psi_rad), up_m_s=-sink,
                              turn_rate_rad_s=0.0)
            return Demand(DemandKind.POSITION, x_m=ax, y_m=ay, h_m=0.0,
                          up_m_s=-self.params.get("MPC_LAND_SPEED"))
        if mode is NavMode.RETURN:
            return self._return_demand(s, fixed_wing)
        # HOLD and anything else: loiter / hover at the anchor.
        if s.on_ground:
            return Demand(DemandKind.IDLE)
        return Demand(DemandKind.POSITION, x_m=ax, y_m=ay, h_m=ah)

    def _return_demand(self, s: AirframeState, fixed_wing: bool) -> Demand:
        rtl_h = max(self.params.get("RTL_RETURN_ALT"), 0.0)
        hx, hy = self.home_x_m, self.home_y_m
        if s.on_ground:
            return Demand(DemandKind.IDLE)
        if fixed_wing:
            return Demand(DemandKind.POSITION, x_m=hx, y_m=hy, h_m=max(rtl_h, 10.0))
        away = math.hypot(s.x_m - hx, s.y_m - hy)
        if away > ARRIVED_M and s.h_m < rtl_h - 0.5:  # climb first, in place
            ax, ay, _ = self._anchor
            return Demand(DemandKind.POSITION, x_m=ax, y_m=ay, h_m=rtl_h)
        if away > ARRIVED_M:
            return Demand(DemandKind.POSITION, x_m=hx, y_m=hy, h_m=max(rtl_h, s.h_m))
        return Demand(DemandKind.POSITION, x_m=hx, y_m=hy, h_m=0.0,
                      up_m_s=-self.params.get("MPC_LAND_SPEED"))

    def _guided_demand(self, s: AirframeState, fixed_wing: bool) -> Demand:
        ax, ay, ah = self._anchor
        if fixed_wing:
            if s.on_ground:
                return Demand(DemandKind.IDLE)
            h = ah if self.guided_h_m is None else self.guided_h_m
            if self.guided_course_rad is None:  # loiter about the entry point
                return Demand(DemandKind.POSITION, x_m=ax, y_m=ay, h_m=h,
                              speed_m_s=self.guided_airspeed_m_s)
            return Demand(DemandKind.COURSE, h_m=h, speed_m_s=self.guided_airspeed_m_s,
                          course_rad=self.guided_course_rad,
                          course_is_heading=self.guided_course_is_heading,
                          turn_rate_max_rad_s=self.guided_turn_rate_cap_rad_s)
        sp = self._guided_setpoint()
        if self._guided_takeoff_h_m is not None and sp is None:
            climb = min(self.params.get("MPC_TKO_SPEED"),
                        max(0.3, self._guided_takeoff_h_m - s.h_m))
            return Demand(DemandKind.POSITION, x_m=ax, y_m=ay, h_m=self._guided_takeoff_h_m,
                          up_m_s=climb)
        if s.on_ground:
            return Demand(DemandKind.IDLE)  # velocity setpoints do not take off
        if sp is not None and sp.has_velocity:
            if self._guided_stop is not None:  # GUID_TIMEOUT: stop, hold the altitude
                return Demand(DemandKind.VELOCITY, h_m=self._guided_stop[2], turn_rate_rad_s=0.0)
            return self._offboard_demand(sp)
        if sp is not None and sp.has_position:
            return self._offboard_demand(sp)
        return Demand(DemandKind.POSITION, x_m=ax, y_m=ay, h_m=ah)

    def _offboard_demand(self, sp: Setpoint) -> Demand:
        s = self.airframe.state()
        hold_h = self._setpoint_hold_h_m if sp.h_m is None else sp.h_m
        if sp.fw_type == FW_NO_GUIDANCE:
            # PX4 FixedWingModeManager::set_control_mode_current: FW_POSCTRL_MODE_OTHER, no
            # new setpoint, so the controllers keep the last one: same turn, speed, altitude.
            if self._fw_coast is None:
                self._fw_coast = (s.turn_rate_rad_s, s.airspeed_m_s, s.h_m)
            turn, speed, h = self._fw_coast
            return Demand(DemandKind.VELOCITY, east_m_s=speed * math.cos(s.psi_rad)
                          + self.wind_m_s[0], north_m_s=speed * math.sin(s.psi_rad)
                          + self.wind_m_s[1], h_m=h, turn_rate_rad_s=turn)
        if sp.fw_type is not None and sp.x_m is not None and sp.y_m is not None:
            # PX4 fixed-wing position setpoint: fly to the point (carrot), or circle it.
            kind = DemandKind.POSITION if sp.fw_type == "loiter" else DemandKind.CARROT
            return Demand(kind, x_m=sp.x_m, y_m=sp.y_m, h_m=hold_h)
        if sp.has_velocity:
            assert sp.east_m_s is not None and sp.north_m_s is not None
            return Demand(DemandKind.VELOCITY, east_m_s=sp.east_m_s, north_m_s=sp.north_m_s,
                          up_m_s=sp.up_m_s, h_m=hold_h, heading_rad=sp.heading_rad,
                          turn_rate_rad_s=sp.turn_rate_rad_s)
        if sp.has_position:
            assert sp.x_m is not None and sp.y_m is not None
            return Demand(DemandKind.POSITION, x_m=sp.x_m, y_m=sp.y_m, h_m=hold_h,
                          up_m_s=sp.up_m_s, heading_rad=sp.heading_rad,
                          turn_rate_rad_s=sp.turn_rate_rad_s)
        # Vertical / yaw only: keep the horizontal position of the moment.
        return Demand(DemandKind.POSITION, x_m=s.x_m, y_m=s.y_m, h_m=hold_h, up_m_s=sp.up_m_s,
                      heading_rad=sp.heading_rad, turn_rate_rad_s=sp.turn_rate_rad_s)
