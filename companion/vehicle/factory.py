"""Which session class drives a vehicle: the project's own pymavlink link, or MAVSDK."""

from __future__ import annotations

from typing import Any

from companion.vehicle.session import VehicleSession


def make_session(driver: str, **kwargs: Any) -> Any:
    """A session for ``driver`` (``pymavlink`` or ``mavsdk``; mavsdk is imported only when
    asked for, so the default path does not need it)."""
    if driver == "mavsdk":
        from companion.vehicle.mavsdk_session import MavsdkSession  # noqa: PLC0415

        return MavsdkSession(**kwargs)
    if driver != "pymavlink":
        raise ValueError(f"unknown link driver {driver!r} (pymavlink, mavsdk)")
    return VehicleSession(**kwargs)
