"""Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED checked and turned into fleet-ENU terms.

As PX4's receiver does it (docs/mavlink-notes.md 1.1, 2.1): frames LOCAL_NED and BODY_NED only;
a set type_mask bit means "ignore"; BODY_NED velocity is rotated by the yaw only; BODY_NED
positions are rejected; acceleration/force setpoints are not supported by the stub. Fields in
use must be finite and within sane bounds, else the whole message is rejected with a reason.
Every accepted setpoint is proof of life for offboard, whatever the mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.frames import (
    heading_enu_to_yaw_ned,
    ned_to_enu,
    yaw_ned_to_heading_enu,
    yaw_rate_ned_to_turn_rate_enu,
)
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.enums import MavFrame
from companion.mavlink.enums import PositionTargetMask as Mask
from sim.errors import SimError

MAX_POSITION_M = 1.0e6
MAX_SPEED_M_S = 500.0
MAX_YAW_RATE_RAD_S = 50.0
MAX_ANGLE_RAD = 4.0 * math.pi

_POSITION_BITS = int(Mask.X | Mask.Y | Mask.Z)
_VELOCITY_BITS = int(Mask.VX | Mask.VY | Mask.VZ)
_ACCEL_BITS = int(Mask.AX | Mask.AY | Mask.AZ)
# Plain ints: an int & IntFlag builds a flag member (enum's machinery, ~1 us), and a host of
# 200 stubs parses 4000 setpoints a second.
_X, _Y, _Z, _VX, _VY, _VZ, _YAW, _YAW_RATE, _FORCE_SET = (
    int(Mask.X), int(Mask.Y), int(Mask.Z), int(Mask.VX), int(Mask.VY), int(Mask.VZ),
    int(Mask.YAW), int(Mask.YAW_RATE), int(Mask.FORCE_SET))


FW_NO_GUIDANCE = "none"
"""``Setpoint.fw_type`` of a PX4 fixed-wing setpoint with no position: proof of life only."""


class SetpointRejectedError(SimError, ValueError):
    """A setpoint message that must be dropped; ``reason`` is a short counter key."""

    def __init__(self, reason: str, text: str = "") -> None:
        super().__init__(text or reason)
        self.reason = reason
        self.text = text


@dataclass(frozen=True)
class Setpoint:
    """An accepted offboard setpoint in fleet ENU (positions absolute in the fleet frame).

    ``None`` means the field was ignored. The LOCAL_NED form is kept for the
    POSITION_TARGET_LOCAL_NED echo.
    """

    type_mask: int
    x_m: float | None
    y_m: float | None
    h_m: float | None
    east_m_s: float | None
    north_m_s: float | None
    up_m_s: float | None
    heading_rad: float | None
    turn_rate_rad_s: float | None
    fw_type: str | None = None
    """PX4 fixed-wing setpoint type (``position``, ``glide``, ``takeoff``, ``land``, ``loiter``,
    ``idle``; from type_mask, docs/autopilots.md; ``none``: no position, nothing to fly) when
    the personality reads it that way."""

    @property
    def has_position(self) -> bool:
        return self.x_m is not None and self.y_m is not None

    @property
    def has_velocity(self) -> bool:
        return self.east_m_s is not None and self.north_m_s is not None

    def local_ned(self, home_x_m: float, home_y_m: float) -> dict[str, float]:
        """Fields of the POSITION_TARGET_LOCAL_NED echo (ignored fields as 0)."""
        def val(v: float | None) -> float:
            return 0.0 if v is None else v
        return {
            "x": val(None if self.y_m is None else self.y_m - home_y_m),
            "y": val(None if self.x_m is None else self.x_m - home_x_m),
            "z": val(None if self.h_m is None else -self.h_m),
            "vx": val(self.north_m_s), "vy": val(self.east_m_s),
            "vz": val(None if self.up_m_s is None else -self.up_m_s),
            "yaw": val(None if self.heading_rad is None
                       else float(heading_enu_to_yaw_ned(self.heading_rad))),
            "yaw_rate": val(None if self.turn_rate_rad_s is None else -self.turn_rate_rad_s),
        }


def _used(msg: MAVLinkMessage, name: str, bit: int, mask: int, bound: float) -> float | None:
    if mask & bit:
        return None
    value = getattr(msg, name)
    if not isinstance(value, float) or not math.isfinite(value):
        raise SetpointRejectedError("non_finite", f"setpoint {name} not finite")
    if abs(value) > bound:
        raise SetpointRejectedError("out_of_range", f"setpoint {name} out of range")
    return value


def parse_local_ned_setpoint(msg: MAVLinkMessage, yaw_ned_rad: float, home_x_m: float,
                             home_y_m: float) -> Setpoint:
    """Check a SET_POSITION_TARGET_LOCAL_NED; ``yaw_ned_rad`` is the vehicle's yaw (BODY_NED).

    Raises SetpointRejectedError. Target ids are checked by the caller.
    """
    frame = int(msg.coordinate_frame)
    mask = int(msg.type_mask)
    if frame not in (MavFrame.LOCAL_NED, MavFrame.BODY_NED):
        raise SetpointRejectedError("unsupported_frame",
                               "setpoint: coordinate frame "
                                    f"{frame} unsupported")
    if mask & _FORCE_SET:
        raise SetpointRejectedError("unsupported_force",
                               "setpoint: force not supported")
    accel_only = (mask & _ACCEL_BITS) != _ACCEL_BITS and (mask & _VELOCITY_BITS) == \
        _VELOCITY_BITS and (mask & _POSITION_BITS) == _POSITION_BITS
    if accel_only:  # accelerations alongside position/velocity are ignored (feed-forward)
        raise SetpointRejectedError("unsupported_acceleration",
                               "setpoint: acceleration only, unsupported")
    north = _used(msg, "x", _X, mask, MAX_POSITION_M)
    east = _used(msg, "y", _Y, mask, MAX_POSITION_M)
    down = _used(msg, "z", _Z, mask, MAX_POSITION_M)
    vn = _used(msg, "vx", _VX, mask, MAX_SPEED_M_S)
    ve = _used(msg, "vy", _VY, mask, MAX_SPEED_M_S)
    vd = _used(msg, "vz", _VZ, mask, MAX_SPEED_M_S)
    yaw = _used(msg, "yaw", _YAW, mask, MAX_ANGLE_RAD)
    yaw_rate = _used(msg, "yaw_rate", _YAW_RATE, mask, MAX_YAW_RATE_RAD_S)
    has_pos = north is not None and east is not None
    has_vel = vn is not None and ve is not None
    if frame == MavFrame.BODY_NED:
        if north is not None or east is not None:
            raise SetpointRejectedError("body_position",
                                   "setpoint: BODY_NED position unsupported")
        if has_vel:  # rotate by yaw only (PX4 main): forward/right -> north/east
            assert vn is not None and ve is not None
            c, s = math.cos(yaw_ned_rad), math.sin(yaw_ned_rad)
            vn, ve = c * vn - s * ve, s * vn + c * ve
    if not (has_pos or has_vel or vd is not None or down is not None or yaw is not None
            or yaw_rate is not None):
        raise SetpointRejectedError("invalid", "setpoint: invalid (no field in use)")
    x = y = h = None
    if has_pos:
        assert north is not None and east is not None
        east_l, north_l, _ = ned_to_enu(north, east, 0.0)
        x, y = home_x_m + east_l, home_y_m + north_l
    if down is not None:
        h = -down
    e_v = n_v = u_v = None
    if has_vel:
        assert vn is not None and ve is not None
        e_v, n_v, _ = ned_to_enu(vn, ve, 0.0)
    if vd is not None:
        u_v = -vd
    return Setpoint(
        type_mask=mask, x_m=x, y_m=y, h_m=h, east_m_s=e_v, north_m_s=n_v, up_m_s=u_v,
        heading_rad=None if yaw is None else float(yaw_ned_to_heading_enu(yaw)),
        turn_rate_rad_s=(None if yaw_rate is None
                         else float(yaw_rate_ned_to_turn_rate_enu(yaw_rate))))
