"""PX4 Guided Course, the standard modes protocol and PX4's failsafe delay, as the stub models
them (PX4 navigator_main.cpp, course.cpp, FixedWingModeManager, streams/AVAILABLE_MODES.hpp,
commander/failsafe), through a raw MAVLink client."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import pytest

from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import TYPE_MASK_VELOCITY_YAW_RATE, MavCmd, MavResult
from companion.mavlink.px4_modes import HOLD, OFFBOARD, RTL, Px4Mode
from tests.helpers.mav_client import MavClient, stream_setpoints
from tests.helpers.stub import StubFactory, connect

pytestmark = pytest.mark.process

R = MavResult
K = 5.0
LIGHT = ("--time-scale", str(K), "--rate", "LOCAL_POSITION_NED=10", "--rate", "ATTITUDE=2",
         "--rate", "GLOBAL_POSITION_INT=2", "--rate", "POSITION_TARGET_LOCAL_NED=0")
FW = ("--autopilot", "px4", "--start", "0,0,100,0", *LIGHT)
HEADING = mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING
SPEED = mavlink2.MAV_CMD_DO_CHANGE_SPEED
GUIDED_COURSE = Px4Mode(4, 19)


async def _mode(client: MavClient, word: int, timeout_s: float = 5.0) -> MAVLinkMessage:
    return await client.wait_for("HEARTBEAT", lambda m: int(m.custom_mode) == word, timeout_s)


async def _airspeed(client: MavClient, target: float, timeout_s: float = 10.0) -> None:
    await client.wait_for("VFR_HUD", lambda m: abs(m.airspeed - target) < 0.1, timeout_s)


async def _course_mode(client: MavClient, s: int) -> Px4Mode:
    result, modes = await client.available_modes(s)
    assert result == R.ACCEPTED
    found = [m for m in modes if m.mode_name == "Guided Course"]
    assert len(found) == 1
    return Px4Mode.from_custom_mode(int(found[0].custom_mode))


async def test_available_modes_list_guided_course_and_sub_mode_11_is_refused(
        stub_factory: StubFactory, client: MavClient) -> None:
    """The issue's acceptance: a raw client sees AVAILABLE_MODES listing Guided Course, is
    refused DO_SET_MODE(1, 4, 11) and gets Guided Course with the discovered mode. Failed
    before the fix: no AVAILABLE_MODES (REQUEST_MESSAGE 435 DENIED) and (4, 11) accepted."""
    stub = stub_factory(api_remote_port=client.port, airframe="fixed-wing", extra=FW)
    await connect(client, stub)
    s = stub.sysid
    result, modes = await client.available_modes(s)
    assert result == R.ACCEPTED and len(modes) == int(modes[0].number_modes) == 28
    assert [int(m.mode_index) for m in modes] == list(range(1, 29))
    by_name = {m.mode_name: m for m in modes if m.mode_name}
    assert int(by_name["Guided Course"].custom_mode) == GUIDED_COURSE.custom_mode
    assert int(by_name["Hold"].custom_mode) == HOLD.custom_mode
    assert int(by_name["Offboard"].custom_mode) == OFFBOARD.custom_mode
    # standard modes carry no name (PX4 AVAILABLE_MODES.hpp); Position is CRUISE on a plane
    position = next(m for m in modes if int(m.custom_mode) == Px4Mode(3, 0).custom_mode)
    assert (position.mode_name, int(position.standard_mode)) == ("", 3)
    external = [m for m in modes if m.mode_name == "(Mode not available)"]
    assert len(external) == 8 and all(int(m.properties) & 2 for m in external)
    # one mode by its 1-based index; an index beyond the list FAILED (nothing sent)
    waiter = client.expect("AVAILABLE_MODES")
    ack = await client.command(s, MavCmd.REQUEST_MESSAGE, 435, 5)
    assert ack.result == R.ACCEPTED and int((await waiter).mode_index) == 5
    assert (await client.command(s, MavCmd.REQUEST_MESSAGE, 435, 29)).result == R.FAILED
    # CURRENT_MODE streams (0.5 Hz): Hold, a non-standard mode
    current = await client.wait_for("CURRENT_MODE", timeout_s=5.0)
    assert (int(current.custom_mode), int(current.standard_mode)) == (HOLD.custom_mode, 0)

    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    course = await _course_mode(client, s)
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 4, 11)).result == (
        R.TEMPORARILY_REJECTED)  # EXTERNAL1: no ROS 2 mode registered
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 4, 25)).result == (
        R.TEMPORARILY_REJECTED)  # "Unsupported auto mode"
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, course.main, course.sub)).result == (
        R.ACCEPTED)
    await _mode(client, GUIDED_COURSE.custom_mode)
    assert int(client.messages["HEARTBEAT"][-1].custom_mode) == GUIDED_COURSE.custom_mode


async def test_change_heading_denials_and_explicit_entry(stub_factory: StubFactory,
                                                          client: MavClient) -> None:
    """GUIDED_CHANGE_HEADING is DENIED unless fixed-wing, armed, in Guided Course, heading
    type 0, finite, with a valid velocity estimate (the stub's estimator warms up for
    --arm-delay); it never enters the mode. Failed before: the first heading command entered
    Guided Course."""
    stub = stub_factory(api_remote_port=client.port, airframe="fixed-wing",
                        extra=(*FW, "--arm-delay", "6"))
    await connect(client, stub)
    s = stub.sysid
    assert (await client.command(s, HEADING, 0, 90.0)).result == R.DENIED  # disarmed
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1, 21196)).result == (
        R.ACCEPTED)  # forced: the estimator is not ready yet
    assert (await client.command(s, HEADING, 0, 90.0)).result == R.DENIED  # in Hold
    assert int(client.messages["HEARTBEAT"][-1].custom_mode) == HOLD.custom_mode
    course = await _course_mode(client, s)
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, course.main, course.sub)).result == (
        R.ACCEPTED)
    await _mode(client, GUIDED_COURSE.custom_mode)
    assert (await client.command(s, HEADING, 0, 90.0)).result == R.DENIED  # no velocity yet
    assert (await client.command(s, HEADING, 1, 90.0)).result == R.DENIED  # heading type
    assert (await client.command(s, HEADING, 0, math.nan)).result == R.DENIED
    # after the estimator's warm-up the same command is accepted (a passing denial)
    deadline = time.monotonic() + 6.0 / K + 3.0
    while (await client.command(s, HEADING, 0, 90.0)).result != R.ACCEPTED:
        assert time.monotonic() < deadline
        await asyncio.sleep(0.1)


async def test_multicopter_and_old_release_have_no_guided_course(
        stub_factory: StubFactory, client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port, airframe="fixed-wing",
                        extra=(*FW, "--firmware", "1.16.0"))
    await connect(client, stub)
    s = stub.sysid
    result, modes = await client.available_modes(s)
    assert result == R.ACCEPTED and "Guided Course" not in {m.mode_name for m in modes}
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 4, 19)).result == (
        R.TEMPORARILY_REJECTED)
    assert (await client.command(s, HEADING, 0, 90.0)).result == R.UNSUPPORTED  # no handler
    stub.stop()
    mc = stub_factory(api_remote_port=client.port, airframe="multicopter",
                      extra=("--autopilot", "px4", *LIGHT))
    await connect(client, mc)
    assert (await client.command(mc.sysid, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    assert (await client.command(mc.sysid, HEADING, 0, 90.0)).result == R.DENIED
    assert (await client.command(mc.sysid, SPEED, 0, 5.0)).result == R.ACCEPTED  # navigator


async def test_activation_keeps_course_resets_speed_and_speed_reset_semantics(
        stub_factory: StubFactory, client: MavClient) -> None:
    """Course::on_activation keeps the ground track and resets the speed to FW_AIRSPD_TRIM
    (15); DO_CHANGE_SPEED is always ACCEPTED, an airspeed applies at once (clamped), and
    param2 <= 0 restores the default only when the course setpoint is republished (the next
    heading command). Failed before: the stub kept the old speed, loitered on entry, and read
    -1 as "no change"."""
    stub = stub_factory(api_remote_port=client.port, airframe="fixed-wing",
                        extra=(*FW, "--param", "COM_OBL_RC_ACT=5",
                               "--param", "FW_AIRSPD_MAX=30"))  # PX4 ships 20
    await connect(client, stub)
    s = stub.sysid
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    # fly a position carrot due east at trim (OFFBOARD), at 22 m/s asked before the entry
    stop = asyncio.Event()
    task = asyncio.create_task(stream_setpoints(client, s, 0.05, stop, type_mask=3576,
                                                x=0.0, y=3000.0, z=-100.0))
    await asyncio.sleep(0.5)
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 6, 0)).result == R.ACCEPTED
    await client.wait_for("LOCAL_POSITION_NED", lambda m: m.vy > 14.0 and abs(m.vx) < 0.5,
                          timeout_s=15.0)
    assert (await client.command(s, SPEED, 0, 22.0)).result == R.ACCEPTED  # not in Course
    course = await _course_mode(client, s)
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, course.main, course.sub)).result == (
        R.ACCEPTED)
    stop.set()
    await task
    await _mode(client, GUIDED_COURSE.custom_mode)
    await asyncio.sleep(2.0)
    m = await client.wait_for("LOCAL_POSITION_NED")
    assert math.degrees(math.atan2(m.vy, m.vx)) == pytest.approx(90.0, abs=2.0)  # east, kept
    assert m.z == pytest.approx(-100.0, abs=2.0)
    assert client.messages["VFR_HUD"][-1].airspeed == pytest.approx(15.0, abs=0.1)  # reset
    # an airspeed applies at once, clamped to FW_AIRSPD_MAX (30)
    assert (await client.command(s, SPEED, 0, 40.0)).result == R.ACCEPTED
    await _airspeed(client, 30.0)
    assert (await client.command(s, SPEED, 0, 22.0)).result == R.ACCEPTED
    await _airspeed(client, 22.0)
    # param2 -1: ACCEPTED, the speed stays until the next republish ...
    assert (await client.command(s, SPEED, 0, -1.0, -1.0)).result == R.ACCEPTED
    await asyncio.sleep(1.0)
    assert client.messages["VFR_HUD"][-1].airspeed == pytest.approx(22.0, abs=0.1)
    # ... which a heading command is: back to the default 15 m/s
    assert (await client.command(s, HEADING, 0, 90.0)).result == R.ACCEPTED
    await _airspeed(client, 15.0)
    # a ground speed (param1 1) also waits for the next republish
    assert (await client.command(s, SPEED, 1, 20.0)).result == R.ACCEPTED
    await asyncio.sleep(1.0)
    assert client.messages["VFR_HUD"][-1].airspeed == pytest.approx(15.0, abs=0.1)
    assert (await client.command(s, HEADING, 0, 80.0)).result == R.ACCEPTED
    await _airspeed(client, 20.0)


async def test_offboard_loss_is_not_delayed_but_datalink_loss_holds_first(
        stub_factory: StubFactory, client: MavClient, tmp_path: Path) -> None:
    """COM_FAIL_ACT_T (framework.cpp): the offboard-loss mode fallback (takeover Always) goes
    straight to its action (COM_OBL_RC_ACT 3 Return); the data-link loss (NAV_DLL_ACT 2
    Return, takeover Auto) holds for COM_FAIL_ACT_T first. Failed before: the stub had no
    COM_FAIL_ACT_T and returned at once on a data-link loss."""
    stub = stub_factory(api_remote_port=client.port, log_dir=tmp_path / "stub",
                        extra=("--autopilot", "px4", "--start", "0,0,50,0", *LIGHT,
                               "--param", "COM_OBL_RC_ACT=3", "--param", "COM_FAIL_ACT_T=3",
                               "--param", "NAV_DLL_ACT=2", "--param", "COM_DL_LOSS_T=5"))
    await connect(client, stub)
    s = stub.sysid
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    stop = asyncio.Event()
    task = asyncio.create_task(stream_setpoints(client, s, 0.05, stop,
                                                type_mask=TYPE_MASK_VELOCITY_YAW_RATE))
    await asyncio.sleep(0.4)
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 6, 0)).result == R.ACCEPTED
    await _mode(client, OFFBOARD.custom_mode)
    words: list[int] = []

    def returning(m: MAVLinkMessage) -> bool:
        words.append(int(m.custom_mode))
        return int(m.custom_mode) == RTL.custom_mode

    stop.set()
    await task
    await client.wait_for("HEARTBEAT", returning, timeout_s=5.0)
    assert HOLD.custom_mode not in words  # OFFBOARD -> Return, no Hold in between
    # the data-link loss: a GCS heartbeat, then silence for COM_DL_LOSS_T (5 s)
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 4, 3)).result == R.ACCEPTED
    client.heartbeat()
    t_lost = time.monotonic()
    await _mode(client, RTL.custom_mode, timeout_s=(5.0 + 3.0) / K + 3.0)
    held_s = (time.monotonic() - t_lost) * K
    assert held_s >= 5.0 + 3.0 - 1.0, held_s  # the loss timeout, then the Hold delay
    stub.stop()
    summary = stub.summary()
    kinds = [(e["kind"], e["action"]) for e in summary["failsafe_events"]]
    assert kinds[:2] == [("offboard_loss", "return"), ("datalink_loss", "hold, then return")]


@pytest.mark.parametrize(("firmware", "listed"), [("4.7.0", True), ("4.5.7", False)])
async def test_ardupilot_lists_its_modes_from_4_7_and_never_sends_current_mode(
        stub_factory: StubFactory, client: MavClient, firmware: str, listed: bool) -> None:
    """ArduPlane 4.7 (PR #28566): every mode NON_STANDARD with its number and name; before
    4.7 REQUEST_MESSAGE(435) is FAILED (handle_command_request_message: no ap_message).
    ArduPilot has no CURRENT_MODE."""
    stub = stub_factory(api_remote_port=client.port, airframe="fixed-wing",
                        extra=("--autopilot", "ardupilot", "--firmware", firmware, *LIGHT))
    await connect(client, stub)
    result, modes = await client.available_modes(stub.sysid)
    if listed:
        assert result == R.ACCEPTED and len(modes) == int(modes[0].number_modes)
        names = {m.mode_name: int(m.custom_mode) for m in modes}
        assert names["GUIDED"] == 15 and names["LOITER"] == 12
        assert all(int(m.standard_mode) == 0 for m in modes)
    else:
        assert (result, modes) == (R.FAILED, [])
    await asyncio.sleep(3.0)  # CURRENT_MODE would come at 0.5 Hz (wall: x K)
    assert client.messages["CURRENT_MODE"] == []
