"""The vehicle core's navigator: what the airframe is asked to do (a ``Demand``) in each mode,
from the mode's targets (anchor, home, GUIDED targets, the offboard setpoint). A mixin of
``sim.stub.vehicle.VehicleCore``, whose state it reads."""

from __future__ import annotations

import math

from sim.stub.airframes import (
    Airframe,
    AirframeState,
    Demand,
    DemandKind,
    flies_fixed_wing,
)
from sim.stub.modes import NavMode
from sim.stub.params import ParamReader
from sim.stub.setpoint import FW_NO_GUIDANCE, Setpoint

ARRIVED_M = 1.0


class Navigator:
    """Mode -> airframe demand (the state it reads is ``VehicleCore``'s, declared here)."""

    airframe: Airframe
    params: ParamReader
    mode: NavMode
    armed: bool
    frozen: bool
    t_s: float
    home_x_m: float
    home_y_m: float
    wind_m_s: tuple[float, float]
    setpoint: Setpoint | None
    setpoint_t_s: float | None
    guided_course_rad: float | None
    guided_course_is_heading: bool
    guided_turn_rate_cap_rad_s: float | None
    guided_airspeed_m_s: float | None
    guided_h_m: float | None
    _hold_until_epoch: bool
    _anchor: tuple[float, float, float]
    _takeoff_h_m: float
    _setpoint_hold_h_m: float
    _guided_entry_t_s: float
    _guided_takeoff_h_m: float | None
    _guided_stop: tuple[float, float, float] | None
    _fw_coast: tuple[float, float, float] | None

    def _guided_setpoint(self) -> Setpoint | None:
        if self.setpoint is None or self.setpoint_t_s is None:
            return None
        return self.setpoint if self.setpoint_t_s >= self._guided_entry_t_s else None

    def _demand(self) -> Demand:
        s = self.airframe.state()
        if (self.frozen or self.mode is NavMode.TERMINATION
                or (self._hold_until_epoch and self.t_s < 0.0)):
            return Demand(DemandKind.FROZEN)
        if not self.armed:
            return Demand(DemandKind.IDLE if s.on_ground else DemandKind.FROZEN)
        fixed_wing = flies_fixed_wing(self.airframe)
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
