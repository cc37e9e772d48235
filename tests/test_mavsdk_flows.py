"""MAVSDK's standard flows (telemetry, action, param, offboard) against every stub personality,
expecting what that firmware does, refusals included (issue 12 defect 8).

One MAVSDK instance per personality; what MAVSDK 4.1 sends was read off the wire (its action
plugin maps modes by autopilot type): PX4 gets NAV_TAKEOFF, DO_SET_MODE (4, 3) for hold,
(4, 5) for return, NAV_LAND and DO_REPOSITION (COMMAND_INT, frame GLOBAL, param2 = 1
CHANGE_MODE, z AMSL); ArduPilot gets DO_SET_MODE GUIDED before NAV_TAKEOFF (param7 2 m) and
before DO_REPOSITION, BRAKE (17) on a Copter / LOITER (12) on a Plane for hold, RTL by mode,
NAV_LAND for land.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any, TypeVar

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FixType, FlightMode, LandedState, TelemetryAsync

from companion.config.geo import GeoOrigin
from companion.mavlink.enums import MavCmd, MavResult
from sim.fleet.ports import free_udp_ports
from tests.helpers.mav_client import MavClient
from tests.helpers.stub import StubFactory, StubHandle, connect, start_stub

pytestmark = pytest.mark.process

T = TypeVar("T")
ORIGIN = GeoOrigin()  # the stub's default home
HOME_AMSL_M = ORIGIN.alt_m
TIME_SCALE = 5.0
GOTO_NORTH_M = 30.0
LOITER_BOUND_M = 110.0


async def wait_until(cond: Callable[[], Awaitable[bool]], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not await cond():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        await asyncio.sleep(0.05)


async def first(gen: AsyncIterator[T], what: str, timeout_s: float = 5.0) -> T:
    """The first value of a MAVSDK subscription (TimeoutError naming it if none comes)."""
    async def one() -> T:
        async for value in gen:
            return value
        raise AssertionError(f"{what}: subscription ended")
    try:
        return await asyncio.wait_for(one(), timeout_s)
    except TimeoutError:
        raise TimeoutError(f"{what} never arrived") from None


@asynccontextmanager
async def mavsdk_on_stub(tmp_path: Path, autopilot: str, airframe: str,
                         extra: tuple[str, ...] = ()) -> AsyncIterator[tuple[Any, StubHandle]]:
    (port,) = free_udp_ports(1)
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        stub = start_stub(api_remote_port=port, airframe=airframe, log_dir=tmp_path / "stub",
                          extra=("--autopilot", autopilot, "--time-scale", str(TIME_SCALE),
                                 *extra))
        try:
            system = await mavsdk.first_autopilot(timeout_s=15.0)
            assert system is not None
            yield system, stub
        finally:
            stub.stop()


class Flows:
    """MAVSDK's plugins on one system, and the checks every personality shares."""

    def __init__(self, system: Any) -> None:
        self.tel = TelemetryAsync(system)
        self.act = ActionAsync(system)
        self.param = ParamAsync(system)
        self.off = OffboardAsync(system)

    async def mode(self, mode: FlightMode, timeout_s: float = 10.0) -> None:
        async def is_mode() -> bool:
            return bool(await self.tel.flight_mode() == mode)
        await wait_until(is_mode, timeout_s, f"flight mode {mode.name}")

    async def refused(self, call: Awaitable[object], result: ActionResult) -> None:
        with pytest.raises(ActionError) as info:
            await call
        assert info.value.result == result, info.value

    async def telemetry_on_the_ground(self, *, flight_mode: FlightMode, h_m: float = 0.0,
                                      yaw_deg: float = 90.0, sys_status: bool = True) -> None:
        """Every item of MAVSDK's telemetry at the start (default start pose: home, heading
        east; ``h_m`` > 0: a stub started airborne)."""
        tel = self.tel
        pos = await first(tel.subscribe_position(), "position")
        assert pos.latitude_deg == pytest.approx(ORIGIN.lat_deg, abs=1e-6)
        assert pos.longitude_deg == pytest.approx(ORIGIN.lon_deg, abs=1e-6)
        assert pos.relative_altitude_m == pytest.approx(h_m, abs=0.1)
        gps = await first(tel.subscribe_gps_info(), "gps_info")
        assert gps.fix_type == FixType.FIX_3D and gps.num_satellites == 10
        raw = await first(tel.subscribe_raw_gps(), "raw_gps")
        assert raw.latitude_deg == pytest.approx(ORIGIN.lat_deg, abs=1e-6)
        assert raw.hdop == pytest.approx(0.7) and raw.vdop == pytest.approx(1.1)
        battery = await first(tel.subscribe_battery(), "battery")
        assert battery.remaining_percent == pytest.approx(100.0)
        home = await first(tel.subscribe_home(), "home")
        assert home.latitude_deg == pytest.approx(ORIGIN.lat_deg, abs=1e-6)
        assert home.absolute_altitude_m == pytest.approx(HOME_AMSL_M, abs=0.01)
        euler = await first(tel.subscribe_attitude_euler(), "attitude_euler")
        quat = await first(tel.subscribe_attitude_quaternion(), "attitude_quaternion")
        assert euler.yaw_deg == pytest.approx(yaw_deg, abs=0.5)
        q_yaw = math.atan2(2 * (quat.w * quat.z + quat.x * quat.y),
                           1 - 2 * (quat.y**2 + quat.z**2))
        assert math.degrees(q_yaw) == pytest.approx(yaw_deg, abs=0.5)
        in_air = await first(tel.subscribe_in_air(), "in_air")
        landed = await first(tel.subscribe_landed_state(), "landed_state")
        assert in_air is (h_m > 0.0)
        assert landed == (LandedState.IN_AIR if h_m > 0.0 else LandedState.ON_GROUND)
        assert await first(tel.subscribe_flight_mode(), "flight_mode") == flight_mode
        health = await first(tel.subscribe_health(), "health")
        # MAVSDK's health flags come from SYS_STATUS's sensor bits: without that stream (an
        # ArduCopter's shipped rates are 0 and MAVSDK's set_rate_health is refused) they stay
        # false, as a MAVSDK user on a real ArduCopter sees until SRx_EXT_STAT is set.
        assert health.is_global_position_ok is sys_status
        assert health.is_armable is sys_status
        assert health.is_home_position_ok

    def target(self, north_m: float, h_m: float) -> tuple[float, float, float]:
        lat, lon, alt = ORIGIN.to_geodetic(0.0, north_m, h_m)
        return lat, lon, alt

    async def reach(self, north_m: float, h_m: float, radius_m: float, timeout_s: float
                    ) -> None:
        async def near() -> bool:
            p = await self.tel.position()
            x, y, h = ORIGIN.to_enu_m(p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)
            return math.hypot(x, y - north_m) <= radius_m and abs(h - h_m) < 2.0
        await wait_until(near, timeout_s, f"within {radius_m} m of ({north_m}, {h_m})")

    async def loiters_about(self, north_m: float, h_m: float) -> None:
        """A fixed-wing at the point: circling it (it cannot hover), at ``h_m``. The circle's
        radius is the stub's turn-rate floor (trim airspeed / SIM_FW_TURN_RMAX, 75 m) plus
        its entry overshoot."""
        await self.reach(north_m, h_m, LOITER_BOUND_M, timeout_s=40.0)
        distances = []
        for _ in range(30):  # 30 mission s: a good part of a circle
            p = await self.tel.position()
            x, y, _ = ORIGIN.to_enu_m(p.latitude_deg, p.longitude_deg)
            distances.append(math.hypot(x, y - north_m))
            await asyncio.sleep(0.2)
        assert max(distances) <= LOITER_BOUND_M and min(distances) > 30.0, distances


async def test_px4_multicopter(tmp_path: Path) -> None:
    async with mavsdk_on_stub(tmp_path, "px4", "multicopter") as (system, stub):
        f = Flows(system)
        await f.telemetry_on_the_ground(flight_mode=FlightMode.HOLD)

        # param: PX4's shipped defaults, int and float round trips
        assert await f.param.get_param_int("MAV_SYS_ID") == 1
        assert await f.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
        assert await f.param.get_param_float("RTL_RETURN_ALT") == pytest.approx(30.0)
        await f.param.set_param_int("COM_DL_LOSS_T", 12)
        assert await f.param.get_param_int("COM_DL_LOSS_T") == 12
        await f.param.set_param_float("MPC_XY_CRUISE", 6.0)
        assert await f.param.get_param_float("MPC_XY_CRUISE") == pytest.approx(6.0)

        # arm, disarm on the ground, arm, take off to MIS_TAKEOFF_ALT, Hold when there
        await f.act.arm()
        await f.act.disarm()
        await f.act.arm()
        await f.act.takeoff()
        await wait_until(f.tel.in_air, 10.0, "in air")
        await f.mode(FlightMode.HOLD)
        assert (await f.tel.position()).relative_altitude_m == pytest.approx(2.5, abs=0.35)
        await f.refused(f.act.disarm(), ActionResult.COMMAND_DENIED)  # in the air

        # goto: DO_REPOSITION -> Hold at the point (PX4 hovers there)
        await f.act.goto_location(*f.target(GOTO_NORTH_M, 10.0), float("nan"))
        await f.mode(FlightMode.HOLD)
        await f.reach(GOTO_NORTH_M, 10.0, radius_m=1.0, timeout_s=30.0)
        await f.act.hold()

        # offboard: a first setpoint, start, fly north, stop (MAVSDK's stop: Hold)
        await f.off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await f.off.start()
        await f.mode(FlightMode.OFFBOARD, 3.0)
        before = (await f.tel.position_velocity_ned()).position.north_m
        await f.off.set_velocity_ned(VelocityNedYaw(3.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(1.0)  # 5 mission s
        after = (await f.tel.position_velocity_ned()).position.north_m
        assert after - before > 8.0
        await f.off.stop()
        await f.mode(FlightMode.HOLD, 3.0)

        # return, then land where it is; PX4 disarms COM_DISARM_LAND after touchdown
        await f.act.return_to_launch()
        await f.mode(FlightMode.RETURN_TO_LAUNCH)
        await f.act.land()
        await f.mode(FlightMode.LAND)
        await wait_until(lambda: _landed(f.tel), 30.0, "landed")
        await wait_until(lambda: _disarmed(f.tel), 10.0, "auto-disarmed")
        await f.act.disarm()  # already disarmed: accepted
    assert stub.summary()["commands_by_id"][str(int(MavCmd.DO_REPOSITION))] == {"ACCEPTED": 1}


async def test_px4_reposition_refusals(stub_factory: StubFactory, client: MavClient) -> None:
    """DO_REPOSITION without the CHANGE_MODE flag is UNSUPPORTED (PX4 Commander); with it a
    disarmed vehicle only switches to Hold (the navigator ignores the target)."""
    stub = stub_factory(api_remote_port=client.port, extra=("--time-scale", str(TIME_SCALE)))
    await connect(client, stub)
    lat, lon, alt = ORIGIN.to_geodetic(0.0, 20.0, 10.0)
    x, y = float(round(lat * 1e7)), float(round(lon * 1e7))
    nan = float("nan")
    ack = await client.command(stub.sysid, MavCmd.DO_REPOSITION, -1.0, 0.0, 0.0, nan, x, y,
                               alt, use_int=True)
    assert ack.result == MavResult.UNSUPPORTED
    ack = await client.command(stub.sysid, MavCmd.DO_REPOSITION, -1.0, 3.0, 0.0, nan, x, y,
                               alt, use_int=True)
    assert ack.result == MavResult.UNSUPPORTED  # a flag bit PX4 does not know
    ack = await client.command(stub.sysid, MavCmd.DO_REPOSITION, -1.0, 1.0, 0.0, nan, x, y,
                               alt, use_int=True)
    assert ack.result == MavResult.ACCEPTED
    await asyncio.sleep(1.0)
    pos = await client.wait_for("LOCAL_POSITION_NED", timeout_s=2.0)
    assert abs(pos.x) < 0.01 and abs(pos.y) < 0.01 and abs(pos.z) < 0.01


async def test_px4_fixed_wing(tmp_path: Path) -> None:
    async with mavsdk_on_stub(tmp_path, "px4", "fixed-wing") as (system, _stub):
        f = Flows(system)
        await f.telemetry_on_the_ground(flight_mode=FlightMode.HOLD)
        assert await f.param.get_param_float("FW_AIRSPD_MAX") == pytest.approx(20.0)
        assert await f.param.get_param_float("RTL_RETURN_ALT") == pytest.approx(60.0)
        await f.param.set_param_float("NAV_LOITER_RAD", 60.0)
        assert await f.param.get_param_float("NAV_LOITER_RAD") == pytest.approx(60.0)
        await f.act.arm()
        await f.act.takeoff()  # AUTO_TAKEOFF: accepted, climbs out
        await wait_until(f.tel.in_air, 10.0, "in air")
        # goto: Hold, loitering about the point (a fixed-wing cannot hover)
        await f.act.goto_location(*f.target(300.0, 60.0), float("nan"))
        await f.mode(FlightMode.HOLD)
        await f.loiters_about(300.0, 60.0)
        await f.refused(f.act.disarm(), ActionResult.COMMAND_DENIED)  # in the air
        await f.act.return_to_launch()
        await f.mode(FlightMode.RETURN_TO_LAUNCH)
        await f.act.hold()
        await f.mode(FlightMode.HOLD)
        await f.act.land()  # PX4 fixed-wing Land: accepted, descends
        await f.mode(FlightMode.LAND)


async def test_ardupilot_copter(tmp_path: Path) -> None:
    async with mavsdk_on_stub(tmp_path, "ardupilot", "multicopter") as (system, _stub):
        f = Flows(system)
        await _ardupilot_rates(f)
        # ArduCopter boots in LOITER, which MAVSDK shows as HOLD
        await f.telemetry_on_the_ground(flight_mode=FlightMode.HOLD, sys_status=False)
        assert await f.param.get_param_float("GUID_TIMEOUT") == pytest.approx(3.0)
        await f.param.set_param_int("DISARM_DELAY", 8)
        assert await f.param.get_param_int("DISARM_DELAY") == 8
        await f.param.set_param_float("GUID_TIMEOUT", 2.5)
        assert await f.param.get_param_float("GUID_TIMEOUT") == pytest.approx(2.5)

        await f.act.arm()
        await f.act.takeoff()  # GUIDED, then NAV_TAKEOFF to 2 m; stays in GUIDED
        await wait_until(f.tel.in_air, 10.0, "in air")
        await f.reach(0.0, 2.0, radius_m=0.5, timeout_s=10.0)
        await f.refused(f.act.disarm(), ActionResult.FAILED)  # in the air
        await f.act.goto_location(*f.target(GOTO_NORTH_M, 10.0), float("nan"))
        await f.reach(GOTO_NORTH_M, 10.0, radius_m=1.0, timeout_s=30.0)
        await f.act.hold()  # BRAKE: stops and holds there
        await f.mode(FlightMode.HOLD)
        await f.act.return_to_launch()
        await f.mode(FlightMode.RETURN_TO_LAUNCH)
        await f.act.land()
        await f.mode(FlightMode.LAND)
        await wait_until(lambda: _landed(f.tel), 40.0, "landed")
        await wait_until(lambda: _disarmed(f.tel), 10.0, "disarmed after landing")
        await f.act.disarm()


async def test_ardupilot_plane(tmp_path: Path) -> None:
    """Starts airborne (a Plane takes off in its TAKEOFF or AUTO mode, which MAVSDK cannot
    select): MAVSDK's takeoff and land are refused as ArduPlane refuses them."""
    async with mavsdk_on_stub(tmp_path, "ardupilot", "fixed-wing",
                              extra=("--start", "0,0,100,1.5707963")) as (system, _stub):
        f = Flows(system)
        await _ardupilot_rates(f)
        await f.telemetry_on_the_ground(flight_mode=FlightMode.HOLD, h_m=100.0, yaw_deg=0.0)
        assert await f.param.get_param_float("TECS_CLMB_MAX") == pytest.approx(5.0)
        await f.param.set_param_int("WP_LOITER_RAD", 70)
        assert await f.param.get_param_int("WP_LOITER_RAD") == 70
        await f.act.arm()
        # GUIDED is entered, but NAV_TAKEOFF is FAILED without a quadplane
        await f.refused(f.act.takeoff(), ActionResult.FAILED)
        await f.act.goto_location(*f.target(400.0, 80.0), float("nan"))
        await f.loiters_about(400.0, 80.0)
        await f.refused(f.act.disarm(), ActionResult.FAILED)  # in the air
        await f.act.hold()  # LOITER
        await f.mode(FlightMode.HOLD)
        await f.refused(f.act.land(), ActionResult.UNSUPPORTED)  # no NAV_LAND command
        await f.act.return_to_launch()
        await f.mode(FlightMode.RETURN_TO_LAUNCH)


async def _ardupilot_rates(f: Flows) -> None:
    """ArduCopter streams nothing by default (its SRx/MAVx rates are 0): a MAVSDK user on
    ArduPilot asks for what it subscribes to (SET_MESSAGE_INTERVAL)."""
    tel = f.tel
    for setter in (tel.set_rate_position, tel.set_rate_gps_info, tel.set_rate_battery,
                   tel.set_rate_home, tel.set_rate_attitude_euler,
                   tel.set_rate_attitude_quaternion, tel.set_rate_landed_state):
        await setter(2.0)


async def _landed(tel: TelemetryAsync) -> bool:
    return bool(await tel.landed_state() == LandedState.ON_GROUND)


async def _disarmed(tel: TelemetryAsync) -> bool:
    return not await tel.armed()
