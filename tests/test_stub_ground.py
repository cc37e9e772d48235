"""Stubs on the ground (issue 12 defect 5), over real UDP: the firmware's behaviour with a
companion's setpoints on a vehicle that has not taken off.

- ArduCopter GUIDED with velocity setpoints does not lift off
  (``ModeGuided::velaccel_control_run``: disarmed or landed -> ``make_safe_ground_handling``)
  and disarms DISARM_DELAY after arming, the motors never having spun up for a takeoff.
- A PX4 multicopter in OFFBOARD with vz = 0 stays on the ground.
"""

from __future__ import annotations

import asyncio

import pytest

from companion.mavlink.dialect import mavlink2
from companion.mavlink.enums import TYPE_MASK_VELOCITY_YAW_RATE, MavCmd, MavResult
from companion.mavlink.px4_modes import OFFBOARD
from tests.helpers.mav_client import MavClient, stream_setpoints
from tests.helpers.stub import StubFactory, connect

pytestmark = pytest.mark.process

K = 10.0  # time scale
LIGHT = ("--time-scale", str(K), "--rate", "LOCAL_POSITION_NED=10",
         "--rate", "GLOBAL_POSITION_INT=5", "--rate", "EXTENDED_SYS_STATE=5")
ON_GROUND = mavlink2.MAV_LANDED_STATE_ON_GROUND


async def _on_the_ground(client: MavClient, mission_s: float) -> None:
    """Every position and landed state for ``mission_s`` says: on the ground, not moving."""
    loop = asyncio.get_running_loop()
    end = loop.time() + mission_s / K
    while loop.time() < end:
        m = await client.wait_for("LOCAL_POSITION_NED")
        assert abs(m.z) < 1e-3 and abs(m.vz) < 1e-3, m
        assert abs(m.vx) < 1e-3 and abs(m.vy) < 1e-3, m  # no sliding either
    assert client.messages["EXTENDED_SYS_STATE"][-1].landed_state == ON_GROUND


async def test_arducopter_guided_velocity_on_the_ground_no_liftoff_then_disarms(
        stub_factory: StubFactory, client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port, airframe="multicopter",
                        extra=("--autopilot", "ardupilot", *LIGHT))
    await connect(client, stub)
    s = stub.sysid
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 4)).result == MavResult.ACCEPTED
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == MavResult.ACCEPTED
    armed_at = asyncio.get_running_loop().time()
    stop = asyncio.Event()
    # 5 m/s north and 2 m/s up: a velocity target, never a takeoff
    task = asyncio.create_task(stream_setpoints(
        client, s, 0.02, stop, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, vx=5.0, vz=-2.0))
    try:
        await _on_the_ground(client, 5.0)
        hb = await client.wait_for(
            "HEARTBEAT", lambda m: not m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED,
            timeout_s=20.0 / K)  # DISARM_DELAY 10 s (+ margin)
        disarmed_after_s = (asyncio.get_running_loop().time() - armed_at) * K
        assert 9.0 <= disarmed_after_s <= 14.0, disarmed_after_s
        assert int(hb.custom_mode) == 4  # still GUIDED
    finally:
        stop.set()
        await task
    stub.stop()
    summary = stub.summary()
    assert summary["final_state"]["h_m"] == 0.0 and not summary["final_state"]["armed"]


async def test_px4_multicopter_offboard_with_zero_climb_stays_on_the_ground(
        stub_factory: StubFactory, client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port, airframe="multicopter",
                        extra=("--autopilot", "px4", "--param", "COM_DISARM_PRFLT=-1",
                               *LIGHT))
    await connect(client, stub)
    s = stub.sysid
    stop = asyncio.Event()
    task = asyncio.create_task(stream_setpoints(  # 5 m/s north, vz = 0
        client, s, 0.02, stop, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, vx=5.0, vz=0.0))
    try:
        await asyncio.sleep(0.3)
        assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == \
            MavResult.ACCEPTED
        assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 6, 0)).result == \
            MavResult.ACCEPTED
        await client.wait_for("HEARTBEAT", lambda m: int(m.custom_mode) == OFFBOARD.custom_mode)
        await _on_the_ground(client, 5.0)
    finally:
        stop.set()
        await task
    stub.stop()
    assert stub.summary()["final_state"]["h_m"] == 0.0
