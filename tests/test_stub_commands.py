"""The stub against a pymavlink-codec peer: identity, every command's ACK and result, mode
encoding, offboard entry and loss, parameters, missions, message intervals on the wire,
time sync, ping, FTP refusal.
"""

from __future__ import annotations

import asyncio
import time

import pytest

from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import (
    TYPE_MASK_VELOCITY_YAW_RATE,
    MavCmd,
    MavParamType,
    MavResult,
    ProtocolCapability,
    SysStatusSensor,
)
from companion.mavlink.params import decode_param_value, encode_param_value
from companion.mavlink.px4_modes import HOLD, LAND, OFFBOARD, POSCTL, RTL, Px4Mode
from tests.helpers.mav_client import MavClient, velocity_stream
from tests.helpers.stub import STUB_KINDS, StubFactory, connect

pytestmark = [pytest.mark.process, pytest.mark.parametrize("stub_kind", STUB_KINDS)]
"""Every test against a single stub and against vehicle 0 of a host (``sim stub --count 2``)."""

CUSTOM = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
R = MavResult


def expect_mode(client: MavClient, word: int, timeout_s: float = 1.5
                ) -> asyncio.Future[MAVLinkMessage]:
    return client.expect("HEARTBEAT", lambda m: int(m.custom_mode) == word, timeout_s)


async def heartbeat_mode(client: MavClient, word: int, timeout_s: float = 1.5
                         ) -> MAVLinkMessage:
    return await expect_mode(client, word, timeout_s)


async def start_stream(client: MavClient, sysid: int) -> tuple[asyncio.Event, asyncio.Task[int]]:
    stop, task = velocity_stream(client, sysid)
    await asyncio.sleep(0.3)
    return stop, task


async def test_identity_and_streams(stub_factory: StubFactory, client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port, instance=4)
    hb = await client.wait_for("HEARTBEAT", timeout_s=15.0)
    assert stub.sysid == 5 and hb.get_srcSystem() == 5 and hb.get_srcComponent() == 1
    assert (hb.autopilot, hb.type) == (mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_TYPE_QUADROTOR)
    assert hb.base_mode & CUSTOM and int(hb.custom_mode) == HOLD.custom_mode
    status = await client.wait_for("SYS_STATUS")
    assert status.onboard_control_sensors_health & SysStatusSensor.PREARM_CHECK
    for kind in ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "HOME_POSITION",
                 "EXTENDED_SYS_STATE", "VFR_HUD", "BATTERY_STATUS"):
        await client.wait_for(kind, timeout_s=5.0)


async def test_command_acks_and_results(stub_factory: StubFactory, client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port)
    await connect(client, stub)
    s = stub.sysid
    cases: list[tuple[str, int, tuple[float, ...], MavResult]] = [
        ("takeoff while disarmed", MavCmd.NAV_TAKEOFF, (0, 0, 0, float("nan"), 0, 0, 500), R(1)),
        ("arm", MavCmd.COMPONENT_ARM_DISARM, (1,), R.ACCEPTED),
        ("arm again (idempotent)", MavCmd.COMPONENT_ARM_DISARM, (1,), R.ACCEPTED),
        ("arm param1=2", MavCmd.COMPONENT_ARM_DISARM, (2,), R.DENIED),
        ("disarm", MavCmd.COMPONENT_ARM_DISARM, (0,), R.ACCEPTED),
        ("hold", MavCmd.DO_SET_MODE, (CUSTOM, 4, 3), R.ACCEPTED),
        ("hold again", MavCmd.DO_SET_MODE, (CUSTOM, 4, 3), R.ACCEPTED),
        ("offboard without setpoints", MavCmd.DO_SET_MODE, (CUSTOM, 6, 0), R.TEMPORARILY_REJECTED),
        ("unknown main mode", MavCmd.DO_SET_MODE, (CUSTOM, 99, 0), R.TEMPORARILY_REJECTED),
        ("unknown auto sub mode", MavCmd.DO_SET_MODE, (CUSTOM, 4, 77), R.TEMPORARILY_REJECTED),
        ("no custom flag", MavCmd.DO_SET_MODE, (0, 4, 3), R.DENIED),
        ("posctl without RC", MavCmd.DO_SET_MODE, (CUSTOM, 3, 0), R.TEMPORARILY_REJECTED),
        ("mission without mission", MavCmd.DO_SET_MODE, (CUSTOM, 4, 4), R.TEMPORARILY_REJECTED),
        ("land", MavCmd.NAV_LAND, (), R.ACCEPTED),
        ("rtl", MavCmd.NAV_RETURN_TO_LAUNCH, (), R.ACCEPTED),
        ("set interval", MavCmd.SET_MESSAGE_INTERVAL, (32, 100_000), R.ACCEPTED),
        ("set interval of unknown msg", MavCmd.SET_MESSAGE_INTERVAL, (9999, 1000), R.DENIED),
        ("set interval NaN", MavCmd.SET_MESSAGE_INTERVAL, (32, float("nan")), R.DENIED),
        ("get interval", MavCmd.GET_MESSAGE_INTERVAL, (32,), R.ACCEPTED),
        ("request home", MavCmd.REQUEST_MESSAGE, (242,), R.ACCEPTED),
        ("request unknown msg", MavCmd.REQUEST_MESSAGE, (9999,), R.DENIED),
        ("capabilities", MavCmd.REQUEST_AUTOPILOT_CAPABILITIES, (1,), R.ACCEPTED),
        ("protocol version", MavCmd.REQUEST_PROTOCOL_VERSION, (1,), R.UNSUPPORTED),
        ("unknown command", 31000, (), R.UNSUPPORTED),
        ("reposition", MavCmd.DO_REPOSITION, (), R.UNSUPPORTED),
    ]
    for use_int in (False, True):
        for label, cmd, params, expected in cases:
            ack = await client.command(s, cmd, *params, use_int=use_int)
            assert MavResult(ack.result) is expected, (label, use_int)
            assert ack.get_srcSystem() == s and ack.get_srcComponent() == 1
            assert (ack.target_system, ack.target_component) == (255, 190)
        await client.command(s, MavCmd.DO_SET_MODE, CUSTOM, 4, 3)
    summary_wait = client.expect("AUTOPILOT_VERSION")
    await client.command(s, MavCmd.REQUEST_MESSAGE, 148)
    version = await summary_wait
    caps = int(version.capabilities)
    for bit in (ProtocolCapability.MAVLINK2, ProtocolCapability.COMMAND_INT,
                ProtocolCapability.MISSION_INT, ProtocolCapability.PARAM_ENCODE_BYTEWISE):
        assert caps & bit
    interval_wait = client.expect("MESSAGE_INTERVAL")
    await client.command(s, MavCmd.GET_MESSAGE_INTERVAL, 32)
    assert (await interval_wait).interval_us == 100_000
    # a command for another system is ignored (no ACK), and counted
    with pytest.raises(TimeoutError):
        await client.command(s + 1, MavCmd.COMPONENT_ARM_DISARM, 1, timeout_s=0.7)
    stub.stop()
    summary = stub.summary()
    assert summary["rejected_by_reason"]["other_system"] >= 1
    assert summary["commands_by_id"]["400"]["ACCEPTED"] >= 6


async def test_mode_changes_show_in_the_next_heartbeat(stub_factory: StubFactory,
                                                       client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port, airframe="unicycle",
                        extra=("--start", "0,0,100,0"))
    await connect(client, stub)
    s = stub.sysid
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    for main, sub, word in ((4, 5, RTL.custom_mode), (4, 3, HOLD.custom_mode),
                            (4, 6, LAND.custom_mode), (4, 3, HOLD.custom_mode)):
        waiter = expect_mode(client, word, timeout_s=0.4)
        ack = await client.command(s, MavCmd.DO_SET_MODE, CUSTOM, main, sub)
        assert ack.result == R.ACCEPTED
        hb = await waiter  # well before the next 1 Hz heartbeat
        assert Px4Mode.from_custom_mode(int(hb.custom_mode)) == Px4Mode(main, sub)
        assert hb.base_mode & 128  # armed
    # SET_MODE message with the packed word: applied without an ACK
    waiter = expect_mode(client, RTL.custom_mode, timeout_s=0.5)
    await asyncio.sleep(0)
    client.send(mavlink2.MAVLink_set_mode_message(s, CUSTOM, RTL.custom_mode))
    await waiter


async def test_offboard_entry_refusals_and_loss(stub_factory: StubFactory,
                                                client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port, extra=("--refuse-offboard", "1"))
    await connect(client, stub)
    s = stub.sysid
    offboard = (CUSTOM, 6, 0)
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    assert (await client.command(s, MavCmd.DO_SET_MODE, *offboard)).result == R(1)  # refuse N
    assert (await client.command(s, MavCmd.DO_SET_MODE, *offboard)).result == R(1)  # no stream
    stop, task = await start_stream(client, s)
    waiter = expect_mode(client, OFFBOARD.custom_mode, 0.4)
    await asyncio.sleep(0)
    assert (await client.command(s, MavCmd.DO_SET_MODE, *offboard)).result == R.ACCEPTED
    await waiter
    echo = await client.wait_for("POSITION_TARGET_LOCAL_NED")
    assert echo.type_mask == TYPE_MASK_VELOCITY_YAW_RATE and echo.vx == pytest.approx(1.0)
    await asyncio.sleep(0.5)
    stop.set()
    await task
    last_setpoint = time.monotonic()
    text = client.expect("STATUSTEXT", lambda m: "Offboard" in m.text, 3.0)
    # PX4's shipped COM_OBL_RC_ACT 0: Position (failsafe.cpp fromOffboardLossActParam), at
    # once (a mode fallback: COM_FAIL_ACT_T does not delay it)
    await heartbeat_mode(client, POSCTL.custom_mode, timeout_s=3.0)
    lost_after = time.monotonic() - last_setpoint
    assert 0.9 <= lost_after <= 1.6, lost_after  # COM_OF_LOSS_T = 1 s
    await text
    stub.stop()
    summary = stub.summary()
    events = summary["offboard_loss_events"]
    assert len(events) == 1 and events[0]["action"] == "position"
    modes = [(t["from_mode"], t["to_mode"]) for t in summary["mode_transitions"]]
    assert ("LOITER", "OFFBOARD") in modes and ("OFFBOARD", "POSCTL") in modes


async def test_parameters_set_read_back_and_behaviour(stub_factory: StubFactory,
                                                      client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port)
    await connect(client, stub)
    s = stub.sysid
    client.send(mavlink2.MAVLink_param_request_list_message(s, 1))
    first = await client.wait_for("PARAM_VALUE")
    total = int(first.param_count)
    await client.wait_until(lambda: len(client.messages["PARAM_VALUE"]) >= total, 5.0)
    values = {m.param_id: m for m in client.messages["PARAM_VALUE"]}
    for name in ("MAV_SYS_ID", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_IN_MODE",
                 "NAV_DLL_ACT", "MPC_XY_VEL_MAX"):
        assert name in values, name
    sys_id = values["MAV_SYS_ID"]
    assert sys_id.param_type == MavParamType.INT32
    assert decode_param_value(sys_id.param_value, MavParamType.INT32) == s

    async def set_param(name: str, value: float, ptype: MavParamType) -> MAVLinkMessage:
        waiter = client.expect("PARAM_VALUE",
                                                       lambda m: m.param_id == name)
        client.send(mavlink2.MAVLink_param_set_message(
            s, 1, name.encode(), encode_param_value(value, ptype), ptype))
        return await waiter

    echo = await set_param("COM_OF_LOSS_T", 0.5, MavParamType.REAL32)
    assert echo.param_value == pytest.approx(0.5)
    echo = await set_param("COM_OBL_RC_ACT", 4, MavParamType.INT32)  # Land
    assert decode_param_value(echo.param_value, MavParamType.INT32) == 4
    echo = await set_param("COM_OBL_RC_ACT", 99, MavParamType.INT32)  # out of range: unchanged
    assert decode_param_value(echo.param_value, MavParamType.INT32) == 4
    # read back by name and by index
    waiter = client.expect("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T")
    await asyncio.sleep(0)
    client.send(mavlink2.MAVLink_param_request_read_message(s, 1, b"COM_OF_LOSS_T", -1))
    assert (await waiter).param_value == pytest.approx(0.5)
    index = int(values["COM_OBL_RC_ACT"].param_index)
    waiter = client.expect("PARAM_VALUE",
                                                   lambda m: m.param_index == index)
    await asyncio.sleep(0)
    client.send(mavlink2.MAVLink_param_request_read_message(s, 1, b"", index))
    assert decode_param_value((await waiter).param_value, MavParamType.INT32) == 4

    # behaviour follows: loss after 0.5 s into Land
    await client.command(s, MavCmd.NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, float("nan"))
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    stop, task = await start_stream(client, s)
    assert (await client.command(s, MavCmd.DO_SET_MODE, CUSTOM, 6, 0)).result == R.ACCEPTED
    stop.set()
    await task
    t0 = time.monotonic()
    await heartbeat_mode(client, LAND.custom_mode, timeout_s=3.0)
    assert time.monotonic() - t0 < 1.1
    # COM_RC_IN_MODE 0 (RC only, and the stub has no RC): not armable
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 0, 21196)).result == R.ACCEPTED
    await set_param("COM_RC_IN_MODE", 0, MavParamType.INT32)
    status = await client.wait_for("SYS_STATUS", lambda m: not (
        m.onboard_control_sensors_health & SysStatusSensor.PREARM_CHECK), 3.0)
    assert status.onboard_control_sensors_present & SysStatusSensor.PREARM_CHECK
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R(1)


async def test_missions_time_ping_ftp(stub_factory: StubFactory, client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port)
    await connect(client, stub)
    s = stub.sysid
    for mission_type in (0, 1, 2):
        waiter = client.expect("MISSION_COUNT", lambda m, t=mission_type: m.mission_type == t)
        client.send(mavlink2.MAVLink_mission_request_list_message(s, 1, mission_type))
        count = await waiter
        assert count.count == 0 and count.target_system == 255
    waiter = client.expect("TIMESYNC", lambda m: m.ts1 == 123456789)
    await asyncio.sleep(0)
    client.send(mavlink2.MAVLink_timesync_message(0, 123456789))
    assert (await waiter).tc1 > 0
    waiter = client.expect("PING", lambda m: m.seq == 42)
    await asyncio.sleep(0)
    client.send(mavlink2.MAVLink_ping_message(987, 42, 0, 0))
    ping = await waiter
    assert (ping.target_system, ping.target_component, ping.time_usec) == (255, 190, 987)
    waiter = client.expect("FILE_TRANSFER_PROTOCOL")
    await asyncio.sleep(0)
    request = [0] * 251
    request[3] = 3  # OpenFileRO
    client.send(mavlink2.MAVLink_file_transfer_protocol_message(0, s, 1, request))
    nak = await waiter
    assert nak.payload[3] == 129 and nak.payload[5] == 3  # NAK of the request


def _rate_hz(client: MavClient, kind: str, since: float, until: float) -> float:
    times = [t for t in client.arrivals[kind] if since <= t <= until]
    return len(times) / (until - since)


async def test_message_interval_measured_on_the_wire(stub_factory: StubFactory,
                                                     client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port)
    await connect(client, stub)
    s = stub.sysid
    await asyncio.sleep(1.0)
    t0 = time.monotonic()
    await asyncio.sleep(2.0)
    rate_hz = _rate_hz(client, "LOCAL_POSITION_NED", t0, time.monotonic())
    # PX4's ONBOARD default on the API link (mavlink_main.cpp configure_streams_to_default)
    assert rate_hz == pytest.approx(30, rel=0.15)
    ack = await client.command(s, MavCmd.SET_MESSAGE_INTERVAL, 32, 200_000)  # 5 Hz
    assert ack.result == R.ACCEPTED
    await asyncio.sleep(0.3)
    t0 = time.monotonic()
    await asyncio.sleep(2.0)
    assert _rate_hz(client, "LOCAL_POSITION_NED", t0, time.monotonic()) == pytest.approx(5, abs=1.1)
    await client.command(s, MavCmd.SET_MESSAGE_INTERVAL, 32, -1)  # off
    await asyncio.sleep(0.3)
    t0 = time.monotonic()
    await asyncio.sleep(1.0)
    assert _rate_hz(client, "LOCAL_POSITION_NED", t0, time.monotonic()) == 0.0
    await client.command(s, MavCmd.SET_MESSAGE_INTERVAL, 32, 0)  # default again
    await client.wait_for("LOCAL_POSITION_NED", timeout_s=1.0)


async def test_takeoff_and_land_multicopter(stub_factory: StubFactory, client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port, extra=("--time-scale", "5"))
    await connect(client, stub)
    s = stub.sysid
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    ack = await client.command(s, MavCmd.NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"),
                               float("nan"), float("nan"))
    assert ack.result == R.ACCEPTED
    await client.wait_for("EXTENDED_SYS_STATE", lambda m: m.landed_state == 2, 10.0)
    await heartbeat_mode(client, HOLD.custom_mode, timeout_s=10.0)  # takeoff complete
    pos = await client.wait_for("LOCAL_POSITION_NED")
    assert -pos.z == pytest.approx(2.5, abs=0.35)
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 0)).result == R(1)  # in air
    assert (await client.command(s, MavCmd.NAV_LAND)).result == R.ACCEPTED
    await client.wait_for("EXTENDED_SYS_STATE", lambda m: m.landed_state == 1, 15.0)
    hb = await client.wait_for("HEARTBEAT", lambda m: not m.base_mode & 128, 10.0)  # auto-disarm
    assert int(hb.custom_mode) == HOLD.custom_mode


async def test_bad_setpoints_are_counted_and_dropped(stub_factory: StubFactory,
                                                     client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port)
    await connect(client, stub)
    s = stub.sysid
    text = client.expect("STATUSTEXT", lambda m: "coordinate frame 9 unsupported" in m.text, 3.0)
    await asyncio.sleep(0)
    client.setpoint(s, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, frame=9, vx=1.0)
    await text
    client.setpoint(s, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, vx=float("nan"))
    client.setpoint(s, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, vx=float("inf"))
    client.setpoint(s, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, vx=1e9)
    client.setpoint(s, type_mask=0x0DFF)  # nothing in use
    client.setpoint(s, type_mask=TYPE_MASK_VELOCITY_YAW_RATE | 512, vx=1.0)  # force
    client.setpoint(s + 1, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, vx=1.0)  # not for us
    await asyncio.sleep(0.3)
    # none of them counts as proof of life
    ack = await client.command(s, MavCmd.DO_SET_MODE, CUSTOM, 6, 0)
    assert ack.result == R.TEMPORARILY_REJECTED
    stub.stop()
    rejected = stub.summary()["rejected_by_reason"]
    for reason in ("setpoint_unsupported_frame", "setpoint_non_finite", "setpoint_out_of_range",
                   "setpoint_invalid", "setpoint_unsupported_force", "other_system"):
        assert rejected.get(reason, 0) >= 1, reason
    assert rejected["setpoint_non_finite"] == 2
