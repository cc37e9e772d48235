"""The autopilot-neutral vehicle core: arming, modes, offboard proof of life and failsafes, the
navigator that turns a mode into an airframe demand, and fixed-step physics on mission time.

No I/O and no clock: the server calls :meth:`VehicleCore.advance_to` with the mission time
before it reads or changes anything, so physics always runs on the fixed grid
``t = k * step_s`` whatever the wall-clock jitter (the same trajectory at any time scale).
Parameters are read by their PX4 names (the stub's internal vocabulary; another personality
maps its own names onto them through ``Personality.vehicle_params``). The failsafe checks
(``sim.stub.failsafes``), the GUIDED target commands (``sim.stub.guided``) and the navigator
(``sim.stub.navigator``) are mixins of the core.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from companion.config.geo import GeoOrigin
from companion.mavlink.enums import MavLandedState, MavResult, MavSeverity
from sim.stub.airframes import (
    Airframe,
    AirframeState,
    Demand,
    MulticopterAirframe,
    UnicycleLimits,
    flies_fixed_wing,
)
from sim.stub.failsafes import FailsafeEvent, FailsafePolicy, Failsafes
from sim.stub.guided import GuidedTargets
from sim.stub.modes import FailsafeAction, NavMode
from sim.stub.navigator import Navigator
from sim.stub.params import ParamReader
from sim.stub.setpoint import FW_NO_GUIDANCE, Setpoint

MAX_CATCH_UP_STEPS = 100_000
"""Beyond this many steps behind (a stalled process) the core skips ahead instead."""
TAKEOFF_DONE_M = 0.2
MANUAL_MODES = (NavMode.POSITION, NavMode.ALTITUDE, NavMode.MANUAL, NavMode.STABILIZED,
                NavMode.ACRO)


@dataclass(frozen=True)
class ModeTransition:
    t_s: float
    from_mode: str
    to_mode: str
    reason: str


ModeListener = Callable[[ModeTransition], None]
TextListener = Callable[[int, str], None]
SampleListener = Callable[[float, AirframeState], None]


class CorePersonality(FailsafePolicy, Protocol):
    """What the vehicle core asks of its personality (``sim.stub.personality.Personality``
    is the whole of it)."""

    guided_resets_targets: bool
    """True: entering GUIDED clears the speed and altitude targets (ArduPilot); False: they
    persist until overridden (PX4's cruise speed / altitude commands)."""

    def mode_name(self, mode: NavMode) -> str:
        """The autopilot's own name of a mode (for logs and STATUSTEXT)."""
        ...

    def on_guided_entry(self, vehicle: VehicleCore) -> None:
        """What entering GUIDED sets (PX4 Guided Course: the course, altitude and speed of
        Course::on_activation; ArduPilot: nothing beyond ``guided_resets_targets``)."""
        ...


class VehicleCore(Failsafes, GuidedTargets, Navigator):
    """State machine + navigator + physics of one vehicle."""

    personality: CorePersonality

    def __init__(self, *, airframe: Airframe, params: ParamReader, personality: CorePersonality,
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
        return flies_fixed_wing(self.airframe)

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
        lim = getattr(frame, "limits", None)
        if isinstance(lim, UnicycleLimits):  # the unicycle and the JSBSim aircraft
            lim.airspeed_min_m_s = p.get("FW_AIRSPD_MIN")
            lim.airspeed_max_m_s = max(p.get("FW_AIRSPD_MAX"), lim.airspeed_min_m_s)
            lim.airspeed_trim_m_s = min(max(p.get("FW_AIRSPD_TRIM"), lim.airspeed_min_m_s),
                                        lim.airspeed_max_m_s)
            lim.turn_rate_max_rad_s = p.get("SIM_FW_TURN_RMAX")
            lim.climb_rate_max_m_s = p.get("FW_T_CLMB_MAX")
            lim.loiter_radius_min_m = p.get("NAV_LOITER_RAD")
            apply = getattr(frame, "apply_params", None)
            if apply is not None:  # the JSBSim aircraft: roll limit, course gains
                apply(p)
        elif isinstance(frame, MulticopterAirframe):
            mc = frame.limits
            mc.horizontal_speed_max_m_s = p.get("MPC_XY_VEL_MAX")
            mc.cruise_speed_m_s = p.get("MPC_XY_CRUISE")
            mc.up_speed_max_m_s = p.get("MPC_Z_VEL_MAX_UP")
            mc.down_speed_max_m_s = p.get("MPC_Z_VEL_MAX_DN")
            mc.yaw_rate_max_rad_s = math.radians(p.get("MPC_YAWRAUTO_MAX"))
            mc.tau_s = p.get("SIM_MC_TAU")

    def _step(self, judge: bool = True) -> None:
        demand = self.pre_step(judge)
        self.airframe.step(demand, self.wind_m_s, self.step_s)
        self.post_step()

    def next_grid_k(self, t_s: float) -> int:
        """The grid index :meth:`advance_to` would reach for ``t_s`` (skipping ahead past
        MAX_CATCH_UP_STEPS); a batched physics steps while ``self.k`` is below it."""
        target_k = math.floor(t_s / self.step_s)
        if target_k - self._k > MAX_CATCH_UP_STEPS:
            self._k = target_k - MAX_CATCH_UP_STEPS
        return target_k

    @property
    def k(self) -> int:
        """The grid index of the state (``t_s = k * step_s``)."""
        return self._k

    def begin_step(self, judge: bool = True) -> Demand:
        """A batched physics' step, first half: on to the next grid time, the checks and
        the navigator's demand (then the airframe moves, then :meth:`post_step`)."""
        self._k += 1
        self.t_s = self._k * self.step_s
        return self.pre_step(judge)

    def pre_step(self, judge: bool = True) -> Demand:
        self._apply_params()
        if judge:
            self._check_failsafes()
        self._check_pending_failsafe()
        if judge:
            self._check_guided_timeout()
        self._check_auto_disarm()
        return self._demand()

    def post_step(self) -> None:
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
