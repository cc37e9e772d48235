"""Which session class drives a vehicle: the project's own pymavlink link, or MAVSDK."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal, overload

from companion.vehicle.protocol import Session
from companion.vehicle.session import VehicleSession

if TYPE_CHECKING:
    from companion.vehicle.mavsdk_session import MavsdkSession


@overload
def make_session(driver: Literal["pymavlink"], **kwargs: Any) -> VehicleSession: ...
@overload
def make_session(driver: Literal["mavsdk"], **kwargs: Any) -> MavsdkSession: ...
@overload
def make_session(driver: str, **kwargs: Any) -> Session: ...


def make_session(driver: str, **kwargs: Any) -> Session:
    """A session for ``driver`` (``pymavlink`` or ``mavsdk``; mavsdk is imported only when
    asked for, so the default path does not need it)."""
    if driver == "mavsdk":
        from companion.vehicle.mavsdk_session import MavsdkSession  # noqa: PLC0415

        return MavsdkSession(**kwargs)
    if driver != "pymavlink":
        raise ValueError(f"unknown link driver {driver!r} (pymavlink, mavsdk)")
    return VehicleSession(**kwargs)


if TYPE_CHECKING:
    # mypy checks that both session classes satisfy the Session protocol.
    def _both_are_sessions(pymavlink: VehicleSession, mavsdk: MavsdkSession) -> list[Session]:
        sessions: list[Session] = [pymavlink, mavsdk]
        return sessions
