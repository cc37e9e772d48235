"""The vehicle core's failsafes: offboard loss, data-link loss (delayed as PX4's
COM_FAIL_ACT_T), the autopilot's own fence, ArduCopter's GUIDED timeout and the auto-disarm
on the ground. What each failsafe does is the personality's (``FailsafePolicy``); what it
does to the vehicle is here (a mixin of ``sim.stub.vehicle.VehicleCore``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from companion.mavlink.enums import MavSeverity
from sim.stub.airframes import AirframeState
from sim.stub.modes import FailsafeAction, NavMode
from sim.stub.params import ParamReader
from sim.stub.setpoint import Setpoint

FAILSAFE_MODES = {FailsafeAction.HOLD: NavMode.HOLD, FailsafeAction.RETURN: NavMode.RETURN,
                  FailsafeAction.LAND: NavMode.LAND, FailsafeAction.POSITION: NavMode.POSITION,
                  FailsafeAction.ALTITUDE: NavMode.ALTITUDE,
                  FailsafeAction.STABILIZED: NavMode.STABILIZED}


@dataclass(frozen=True)
class FailsafeEvent:
    t_s: float
    kind: str
    action: str


class FailsafePolicy(Protocol):
    """What the autopilot's failsafes do (the personality's part of them)."""

    def offboard_loss_action(self, params: ParamReader) -> FailsafeAction:
        ...

    def datalink_loss_action(self, params: ParamReader) -> FailsafeAction | None:
        """None: data-link loss failsafe disabled."""
        ...

    def failsafe_delay_s(self, params: ParamReader) -> float:
        """Seconds a delayable failsafe (data-link loss) holds before its action (PX4
        COM_FAIL_ACT_T; 0: none)."""
        ...

    def fence_action(self, params: ParamReader) -> FailsafeAction | None:
        """What a breach of the autopilot's own fence does (None: no fence). The fence itself
        is read by the core as GF_MAX_HOR_DIST / GF_MAX_VER_DIST (m from home, 0 off)."""
        ...


class Failsafes:
    """The failsafe checks of ``VehicleCore`` (its state, declared here for the checks)."""

    personality: FailsafePolicy
    params: ParamReader
    mode: NavMode
    armed: bool
    t_s: float
    home_x_m: float
    home_y_m: float
    setpoint_t_s: float | None
    guided_h_m: float | None
    failsafes: list[FailsafeEvent]
    fence_breaches: list[float]
    guided_timeouts: list[float]
    _anchor: tuple[float, float, float]
    _pending_failsafe: tuple[float, str, FailsafeAction] | None
    _fence_breached: bool
    _datalink_lost: bool
    _gcs_heartbeat_t_s: float | None
    _guided_timed_out: bool
    _guided_stop: tuple[float, float, float] | None
    _guided_takeoff_h_m: float | None
    _flew_since_arming: bool
    _landed_since_t_s: float | None
    _armed_t_s: float
    _fence_version = -1
    """The parameter version _fence_params holds (read per physics step: cached)."""
    _fence_params: tuple[FailsafeAction | None, float, float] = (None, 0.0, 0.0)

    if TYPE_CHECKING:
        def state(self) -> AirframeState: ...
        @property
        def landed(self) -> bool: ...
        @property
        def fixed_wing(self) -> bool: ...
        def offboard_signal(self) -> bool: ...
        def statustext(self, severity: int, text: str) -> None: ...
        def _set_mode(self, mode: NavMode, reason: str) -> None: ...
        def _set_armed(self, armed: bool, reason: str) -> None: ...
        def _guided_setpoint(self) -> Setpoint | None: ...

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
        _, radius, ceiling = self._fence()
        if radius > 0.0:
            excess = math.hypot(s.x_m - self.home_x_m, s.y_m - self.home_y_m) - radius
        if ceiling > 0.0:
            excess = max(excess, s.h_m - ceiling)
        return excess

    def _fence(self) -> tuple[FailsafeAction | None, float, float]:
        """(fence action, GF_MAX_HOR_DIST, GF_MAX_VER_DIST) as of the current parameters."""
        p = self.params
        if self._fence_version != p.version:
            self._fence_params = (self.personality.fence_action(p), p.get("GF_MAX_HOR_DIST"),
                                  p.get("GF_MAX_VER_DIST"))
            self._fence_version = p.version
        return self._fence_params

    def _check_fence(self) -> None:
        """A new breach of the fence, armed and airborne, triggers the fence action once; it
        re-arms when the vehicle is back inside (no polygons: the stub has no fence upload)."""
        if not self.armed:  # (first: the cheapest test; the action lookup has no effect)
            self._fence_breached = False
            return
        action = self._fence()[0]
        if action is None or self.landed:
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
        if not self.armed or self._datalink_lost or self._gcs_heartbeat_t_s is None:
            return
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
