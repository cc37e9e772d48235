"""GUIDED (``NavMode.GUIDED``) holds commands that need no stream: for a fixed-wing a course
over ground (or heading), an airspeed and an altitude, loitering about the entry point until a
course arrives; for a multicopter (ArduCopter) the latest velocity setpoint until GUID_TIMEOUT
without an update (then it stops, stays in GUIDED, and the timeout is counted), position
setpoints (no timeout) and a takeoff to an altitude without leaving the mode. Here: the
commands that set those targets (a mixin of ``sim.stub.vehicle.VehicleCore``; the navigator
flies them)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from companion.mavlink.enums import MavResult
from sim.stub.airframes import AirframeState
from sim.stub.modes import NavMode


class GuidedTargets:
    """The GUIDED target commands of ``VehicleCore`` (its state, declared here)."""

    mode: NavMode
    armed: bool
    t_s: float
    guided_course_rad: float | None
    guided_course_is_heading: bool
    guided_turn_rate_cap_rad_s: float | None
    guided_airspeed_m_s: float | None
    guided_h_m: float | None
    _anchor: tuple[float, float, float]
    _guided_entry_t_s: float
    _guided_takeoff_h_m: float | None
    _guided_stop: tuple[float, float, float] | None

    if TYPE_CHECKING:
        def state(self) -> AirframeState: ...
        @property
        def landed(self) -> bool: ...
        def statustext_warning(self, text: str) -> None: ...
        def _set_anchor_here(self) -> None: ...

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
