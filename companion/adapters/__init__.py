"""Setpoint adapters: how one vehicle's guidance output becomes MAVLink for its autopilot.

Autopilot and airframe differences live behind one interface (base.SetpointAdapter; the
autopilot families' modes in companion.adapters.autopilots). Chosen per vehicle
(``vehicles[i].adapter``):

=================  ==========================  ===========  ===============================
name               command path                formulation  proof of life / on stale data
=================  ==========================  ===========  ===============================
px4-multicopter    OFFBOARD velocity+yaw rate  A            stream; PX4 COM_OF_LOSS_T acts
px4-fw-offboard    OFFBOARD position carrot    B            stream; PX4 COM_OF_LOSS_T acts
px4-fw-course      Guided Course commands      A            none; companion commands Hold
ardupilot-copter   GUIDED velocity+yaw rate    A            stream; GUID_TIMEOUT stops it
ardupilot-plane    GUIDED heading/speed/alt    A            none; companion commands LOITER
=================  ==========================  ===========  ===============================
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

from companion.adapters.base import (
    AdapterOutput,
    AirspeedLimits,
    Channels,
    CommandSpec,
    Setpoint,
    SetpointAdapter,
    VehicleContext,
)
from companion.adapters.carrot import PositionCarrot
from companion.adapters.course import CourseCommands, ardupilot_plane, px4_fw_course
from companion.adapters.velocity import (
    VelocityYawRate,
    ardupilot_copter,
    px4_multicopter,
)
from companion.guidance import GuidanceParams
from companion.mavlink.enums import TYPE_MASK_POSITION, TYPE_MASK_VELOCITY_YAW_RATE

ADAPTERS: dict[str, Callable[[float], SetpointAdapter]] = {
    "px4-multicopter": lambda _w: px4_multicopter(),
    "px4-fw-offboard": lambda w: PositionCarrot(turn_rate_max_rad_s=w),
    "px4-fw-course": px4_fw_course,
    "ardupilot-copter": lambda _w: ardupilot_copter(),
    "ardupilot-plane": ardupilot_plane,
}
ADAPTER_NAMES = tuple(ADAPTERS)


def make_adapter(name: str, turn_rate_max_rad_s: float = 0.2) -> SetpointAdapter:
    """A fresh adapter (each vehicle its own: adapters keep what they last sent)."""
    try:
        return ADAPTERS[name](turn_rate_max_rad_s)
    except KeyError:
        raise ValueError(f"unknown setpoint adapter {name!r} "
                         f"(known: {', '.join(sorted(ADAPTERS))})") from None


def fleet_params(params: GuidanceParams, adapters: Sequence[SetpointAdapter]
                 ) -> tuple[GuidanceParams, str | None]:
    """The guidance the whole fleet flies: formulation B (constant airspeed) when any vehicle's
    path has no airspeed channel, since phase keeping must use one law for every vehicle.
    Returns the parameters and, when they changed, why (for the log)."""
    needs_b = [a.name for a in adapters if a.formulation == "B"]
    if needs_b and params.formulation != "B":
        return (dataclasses.replace(params, formulation="B"),
                f"formulation B (constant airspeed): {', '.join(sorted(set(needs_b)))} has no "
                "airspeed channel")
    return params, None


__all__ = [
    "ADAPTERS",
    "ADAPTER_NAMES",
    "TYPE_MASK_POSITION",
    "TYPE_MASK_VELOCITY_YAW_RATE",
    "AdapterOutput",
    "AirspeedLimits",
    "Channels",
    "CommandSpec",
    "CourseCommands",
    "PositionCarrot",
    "Setpoint",
    "SetpointAdapter",
    "VehicleContext",
    "VelocityYawRate",
    "fleet_params",
    "make_adapter",
]
