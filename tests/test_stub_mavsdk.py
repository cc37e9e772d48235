"""MAVSDK (the native ``mavsdk.asyncio`` binding, >= 4.1) as an independent client of the stub."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from sim.fleet.ports import free_udp_ports
from tests.helpers.stub import StubHandle, start_stub

pytestmark = pytest.mark.process

FLY_S = 4.0
NORTH_M_S = 5.0


async def wait_until(cond, timeout_s: float, what: str, poll_s: float = 0.1) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not await cond():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        await asyncio.sleep(poll_s)


async def fly_north(system: object, north_m_s: float) -> tuple[float, float]:
    """Arm, take off, offboard after a first setpoint, fly for FLY_S, stop into Hold.

    Returns (north displacement, east displacement) over the FLY_S window.
    """
    tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

    async def armable_with_home() -> bool:
        h = await tel.health()
        return bool(h.is_armable and h.is_home_position_ok and h.is_global_position_ok)

    await wait_until(armable_with_home, 15.0, "armable with home")
    await act.arm()
    await wait_until(tel.armed, 5.0, "armed")
    await act.takeoff()
    await wait_until(tel.in_air, 10.0, "in air")
    await wait_until(lambda: _mode_is(tel, FlightMode.HOLD), 15.0, "takeoff complete (Hold)")
    await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await off.start()
    await wait_until(lambda: _mode_is(tel, FlightMode.OFFBOARD), 3.0, "offboard")
    start = (await tel.position_velocity_ned()).position
    await off.set_velocity_ned(VelocityNedYaw(north_m_s, 0.0, 0.0, 0.0))
    await asyncio.sleep(FLY_S)
    end = (await tel.position_velocity_ned()).position
    assert await off.is_active()
    await off.stop()
    await wait_until(lambda: _mode_is(tel, FlightMode.HOLD), 3.0, "hold after stop")
    return end.north_m - start.north_m, end.east_m - start.east_m


async def _mode_is(tel: TelemetryAsync, mode: FlightMode) -> bool:
    return bool(await tel.flight_mode() == mode)


async def _systems_by_id(mavsdk: Mavsdk, count: int, timeout_s: float) -> dict[int, object]:
    deadline = time.monotonic() + timeout_s
    while True:
        found: dict[int, object] = {}
        for system in await mavsdk.get_systems():
            if await system.has_autopilot():
                found[await system.get_system_id()] = system
        if len(found) >= count:
            return found
        if time.monotonic() > deadline:
            raise TimeoutError(f"only {sorted(found)} of {count} autopilots")
        await asyncio.sleep(0.1)


@pytest.fixture
def stubs() -> list[StubHandle]:
    started: list[StubHandle] = []
    yield started
    for stub in started:
        stub.stop()


async def test_mavsdk_flies_one_stub_north(stubs: list[StubHandle], tmp_path: Path) -> None:
    (port,) = free_udp_ports(1)
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        stubs.append(start_stub(api_remote_port=port, log_dir=tmp_path / "stub"))
        system = await mavsdk.first_autopilot(timeout_s=15.0)
        assert system is not None
        north_m, east_m = await fly_north(system, NORTH_M_S)
    assert north_m == pytest.approx(NORTH_M_S * FLY_S, abs=3.0)
    assert abs(east_m) < 0.5


async def test_one_mavsdk_drives_two_stubs(stubs: list[StubHandle], tmp_path: Path) -> None:
    ports = free_udp_ports(2)
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        for port in ports:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        for i, port in enumerate(ports):
            stubs.append(start_stub(api_remote_port=port, instance=i,
                                    log_dir=tmp_path / f"stub{i}"))
        systems = await _systems_by_id(mavsdk, 2, 15.0)
        assert sorted(systems) == [1, 2]
        results = await asyncio.gather(fly_north(systems[1], NORTH_M_S),
                                       fly_north(systems[2], -NORTH_M_S))
    assert results[0][0] == pytest.approx(NORTH_M_S * FLY_S, abs=3.0)
    assert results[1][0] == pytest.approx(-NORTH_M_S * FLY_S, abs=3.0)
