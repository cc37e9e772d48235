"""Stub personalities over real UDP: the PX4 fixed-wing (position-only offboard, Guided Course),
ArduCopter GUIDED (velocity setpoints, GUID_TIMEOUT, the speed and yaw-rate limits) and
ArduPlane GUIDED (heading / speed / altitude commands held without a stream). Each
autopilot's parameters and default streams are in tests/test_stub_personality_params.py.

Time scale 5 keeps them short; every wait is for a condition with a generous timeout.
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from companion.analysis.trajectory import Trajectory
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import TYPE_MASK_POSITION, TYPE_MASK_VELOCITY_YAW_RATE, MavCmd
from companion.mavlink.px4_modes import HOLD, OFFBOARD, Px4Mode
from tests.helpers.mav_client import MavClient, stream_setpoints
from tests.helpers.personalities import ARDUPILOT, LIGHT, R, read_param
from tests.helpers.stub import STUB_KINDS, StubFactory, connect

pytestmark = [pytest.mark.process, pytest.mark.parametrize("stub_kind", STUB_KINDS)]
"""Every test against a single stub and against vehicle 0 of a host (``sim stub --count 2``)."""

ARDUPILOT_READS = {"LOCAL_POSITION_NED": 10.0, "ATTITUDE": 5.0, "VFR_HUD": 2.0}
GUIDED_COURSE = Px4Mode(4, 19).custom_mode  # px4_custom_mode.h: 11-18 are EXTERNAL1..8
CHANGE_HEADING = mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING
CHANGE_SPEED_AP = mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED
CHANGE_ALT_AP = mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE
DO_CHANGE_SPEED = mavlink2.MAV_CMD_DO_CHANGE_SPEED
DO_CHANGE_ALTITUDE = mavlink2.MAV_CMD_DO_CHANGE_ALTITUDE
WAIT_S = 20.0


def course_deg(m: MAVLinkMessage) -> float:
    """Course over ground of a LOCAL_POSITION_NED, degrees from north."""
    return math.degrees(math.atan2(m.vy, m.vx)) % 360.0


def bearing_deg(m: MAVLinkMessage, north_m: float, east_m: float) -> float:
    """Bearing from a LOCAL_POSITION_NED's position to a local point, degrees from north."""
    return math.degrees(math.atan2(east_m - m.y, north_m - m.x)) % 360.0


def angle_error_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


async def mode_is(client: MavClient, word: int, timeout_s: float = 5.0) -> MAVLinkMessage:
    return await client.wait_for("HEARTBEAT", lambda m: int(m.custom_mode) == word, timeout_s)


async def steady(client: MavClient, pred: object, seconds: float = 1.0,
                 timeout_s: float = WAIT_S) -> MAVLinkMessage:
    """Wait until LOCAL_POSITION_NED satisfies ``pred`` for ``seconds`` of wall time."""
    assert callable(pred)
    deadline = time.monotonic() + timeout_s
    since: float | None = None
    while True:
        m = await client.wait_for("LOCAL_POSITION_NED", timeout_s=5.0)
        now = time.monotonic()
        if pred(m):
            since = now if since is None else since
            if now - since >= seconds:
                return m
        else:
            since = None
        if now > deadline:
            raise TimeoutError(f"not steady in {timeout_s} s; last {m}")


async def vfr_airspeed(client: MavClient, target: float, tol: float = 0.1) -> None:
    await client.wait_for("VFR_HUD", lambda m: abs(m.airspeed - target) < tol, WAIT_S)


def truth_course_deg(truth: Trajectory, t0: float, t1: float) -> float:
    sel = (truth.t_s >= t0) & (truth.t_s <= t1)
    x, y = truth.x_m[sel], truth.y_m[sel]
    return math.degrees(math.atan2(x[-1] - x[0], y[-1] - y[0])) % 360.0


async def test_px4_fixed_wing_offboard_and_guided_course(
        stub_factory: StubFactory, client: MavClient, tmp_path: Path) -> None:
    wind = (0.0, 5.0)  # ENU: 5 m/s towards north, a crosswind for an eastbound course
    stub = stub_factory(api_remote_port=client.port, airframe="fixed-wing",
                        log_dir=tmp_path / "fw",
                        extra=("--autopilot", "px4", "--start", "0,0,100,0", "--wind",
                               f"{wind[0]},{wind[1]}", "--param", "COM_OF_LOSS_T=3",
                               "--param", "COM_OBL_RC_ACT=5", *LIGHT))
    await connect(client, stub)
    s = stub.sysid
    hb = client.messages["HEARTBEAT"][-1]
    assert (hb.type, hb.autopilot) == (mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_PX4)
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED

    # 1. velocity-only setpoints (north at 15 m/s) are proof of life, so OFFBOARD is entered
    # and held, but they guide nothing: the aircraft keeps the loiter turn it had in Hold
    # (PX4 FixedWingModeManager: no valid position setpoint, no new setpoint published)
    stop = asyncio.Event()
    task = asyncio.create_task(stream_setpoints(
        client, s, 0.05, stop, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, vx=15.0))
    await asyncio.sleep(1.0)  # 5 mission s of Hold: established on its loiter turn
    turning = (await client.wait_for("ATTITUDE")).yawspeed
    assert abs(turning) > 0.05
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 6, 0)).result == R.ACCEPTED
    await mode_is(client, OFFBOARD.custom_mode)
    await asyncio.sleep(1.0)  # 5 mission s, beyond COM_OF_LOSS_T = 3: still OFFBOARD
    assert int(client.messages["HEARTBEAT"][-1].custom_mode) == OFFBOARD.custom_mode
    att = await client.wait_for("ATTITUDE")
    assert att.yawspeed == pytest.approx(turning, abs=1e-3)  # the same turn, not north
    stop.set()
    await task

    # 2. a position carrot 1 km north: turns north, flies there at trim airspeed
    stop = asyncio.Event()
    task = asyncio.create_task(stream_setpoints(
        client, s, 0.05, stop, type_mask=TYPE_MASK_POSITION, x=1000.0, y=0.0, z=-100.0))
    await mode_is(client, OFFBOARD.custom_mode)
    await steady(client, lambda m: m.x > 100.0 and angle_error_deg(
        course_deg(m), bearing_deg(m, 1000.0, 0.0)) < 1.0)
    await vfr_airspeed(client, 15.0)  # FW_AIRSPD_TRIM
    stop.set()
    await task

    # 3. in OFFBOARD, velocity-only east: OFFBOARD holds and the aircraft flies on north
    # (its last course) instead; the stream stops -> offboard loss -> Hold
    stop = asyncio.Event()
    task = asyncio.create_task(stream_setpoints(
        client, s, 0.05, stop, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, vy=15.0))
    await asyncio.sleep(1.0)
    assert int(client.messages["HEARTBEAT"][-1].custom_mode) == OFFBOARD.custom_mode
    # (the carrot's last small steering correction stays in: within 10 deg of north)
    await steady(client, lambda m: angle_error_deg(course_deg(m), 0.0) < 10.0, seconds=0.5)
    stop.set()
    await task
    await mode_is(client, HOLD.custom_mode, timeout_s=10.0)

    # 4. Guided Course, entered by an explicit mode change with the discovered word (PX4
    #    navigator_main.cpp: GUIDED_CHANGE_HEADING outside Guided Course is DENIED, and
    #    never enters it); course east, 18 m/s
    result, modes = await client.available_modes(s)
    assert result == R.ACCEPTED
    course = next(m for m in modes if m.mode_name == "Guided Course")
    assert int(course.custom_mode) == GUIDED_COURSE
    main, sub = Px4Mode.from_custom_mode(int(course.custom_mode)).main, (
        Px4Mode.from_custom_mode(int(course.custom_mode)).sub)
    assert (await client.command(s, CHANGE_HEADING, 0, 90.0)).result == R.DENIED  # in Hold
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 4, 11)).result == (
        R.TEMPORARILY_REJECTED)  # EXTERNAL1, no external mode registered
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, main, sub)).result == R.ACCEPTED
    hb = await mode_is(client, GUIDED_COURSE)
    await vfr_airspeed(client, 15.0)  # Course::on_activation: the default speed
    assert (await client.command(s, CHANGE_HEADING, 1, 90.0)).result == R.DENIED  # heading
    assert (await client.command(s, CHANGE_HEADING, 0, 90.0)).result == R.ACCEPTED
    assert (await client.command(s, DO_CHANGE_SPEED, 0, 18.0)).result == R.ACCEPTED
    assert (await client.command(s, DO_CHANGE_ALTITUDE, 150.0, 3)).result == R.ACCEPTED
    east = await steady(client, lambda m: angle_error_deg(course_deg(m), 90.0) < 1.0
                        and m.z < -149.0, seconds=1.5)
    await vfr_airspeed(client, 18.0)
    ground = math.hypot(east.vx, east.vy)
    assert ground == pytest.approx(math.sqrt(18.0**2 - 5.0**2), abs=0.2)  # crabbing
    # speed clipped to FW_AIRSPD_MAX / MIN
    assert (await client.command(s, DO_CHANGE_SPEED, 0, 55.0)).result == R.ACCEPTED
    await vfr_airspeed(client, 20.0)  # PX4's FW_AIRSPD_MAX default
    assert (await client.command(s, DO_CHANGE_SPEED, 0, 2.0)).result == R.ACCEPTED
    await vfr_airspeed(client, 10.0)
    # still east (course over ground, with 5 m/s crosswind at 10 m/s airspeed) and in mode
    await steady(client, lambda m: angle_error_deg(course_deg(m), 90.0) < 1.0, seconds=1.0)
    assert int(client.messages["HEARTBEAT"][-1].custom_mode) == GUIDED_COURSE
    stub.stop()

    summary = stub.summary()
    rejected = summary["rejected_by_reason"]
    assert rejected["setpoint_fw_velocity_ignored"] >= 10
    modes = [t["to_mode"] for t in summary["mode_transitions"]]
    assert modes[:3] == ["OFFBOARD", "LOITER", "GUIDED_COURSE"], modes
    assert [e["kind"] for e in summary["offboard_loss_events"]] == ["offboard_loss"]
    assert stub.log_dir is not None
    truth = Trajectory.read_csv(stub.log_dir / "truth.csv")
    # ground truth: the course at 18 m/s airspeed was east
    t18 = truth.t_s[np.abs(truth.airspeed_m_s - 18.0) < 1e-6]
    assert t18.size > 20
    assert angle_error_deg(truth_course_deg(truth, float(t18[-15]), float(t18[-1])),
                           90.0) < 1.0


async def test_ardupilot_copter_guided_velocity_and_timeout(
        stub_factory: StubFactory, client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port, airframe="multicopter", extra=ARDUPILOT)
    await connect(client, stub)
    s = stub.sysid
    await client.request_rates(s, ARDUPILOT_READS)
    hb = client.messages["HEARTBEAT"][-1]
    assert hb.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA == 3
    assert hb.type == mavlink2.MAV_TYPE_QUADROTOR and int(hb.custom_mode) == 5
    assert mavutil.mode_string_v10(hb) == "LOITER"
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 99)).result == R.FAILED
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 4)).result == R.ACCEPTED
    hb = await mode_is(client, 4)
    assert mavutil.mode_string_v10(hb) == "GUIDED"
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    assert (await client.command(s, MavCmd.NAV_TAKEOFF, *[0.0] * 6, 10.0)).result == R.ACCEPTED
    await steady(client, lambda m: m.z < -9.5, seconds=0.2)

    stop = asyncio.Event()
    task = asyncio.create_task(stream_setpoints(
        client, s, 0.1, stop, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, vx=3.0, vy=1.0))
    await steady(client, lambda m: abs(m.vx - 3.0) < 0.05 and abs(m.vy - 1.0) < 0.05,
                 seconds=0.5)
    stop.set()
    await task
    last_sent_ms = client.messages["LOCAL_POSITION_NED"][-1].time_boot_ms
    # keeps flying for GUID_TIMEOUT (3 s), then stops, staying in GUIDED
    slowed = await client.wait_for("LOCAL_POSITION_NED", lambda m: m.vx < 2.9, WAIT_S)
    timeout_s = (slowed.time_boot_ms - last_sent_ms) / 1000.0
    assert 2.6 < timeout_s < 4.0, timeout_s
    stopped = await steady(client, lambda m: math.hypot(m.vx, m.vy) < 0.05, seconds=0.5)
    assert stopped.z == pytest.approx(-10.0, abs=0.5)
    assert int((await client.wait_for("HEARTBEAT")).custom_mode) == 4
    stub.stop()
    summary = stub.summary()
    assert summary["guided_timeouts"] == 1
    assert summary["final_state"]["mode"] == "GUIDED"
    assert summary["autopilot"] == "ardupilot"


async def test_ardupilot_plane_guided_commands_hold_without_stream(
        stub_factory: StubFactory, client: MavClient, tmp_path: Path) -> None:
    stub = stub_factory(api_remote_port=client.port, airframe="fixed-wing",
                        log_dir=tmp_path / "plane",
                        extra=(*ARDUPILOT, "--start", "0,0,100,0", "--wind", "4,0"))
    await connect(client, stub)
    s = stub.sysid
    await client.request_rates(s, ARDUPILOT_READS)
    hb = client.messages["HEARTBEAT"][-1]
    assert (hb.autopilot, hb.type) == (3, mavlink2.MAV_TYPE_FIXED_WING)
    assert int(hb.custom_mode) == 12 and mavutil.mode_string_v10(hb) == "LOITER"
    assert (await client.command(s, CHANGE_HEADING, 0, 180.0, 4.0,
                                 use_int=True)).result == R.FAILED  # not in GUIDED
    assert (await client.command(s, CHANGE_SPEED_AP, 0, 15.0)).result == R.FAILED  # LOITER
    assert (await client.command(s, DO_CHANGE_SPEED, 0, 15.0, -1)).result == R.FAILED
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 15)).result == R.ACCEPTED
    hb = await mode_is(client, 15)
    assert mavutil.mode_string_v10(hb) == "GUIDED"
    # course south (COMMAND_INT, as ArduPilot documents), speed and altitude (COMMAND_LONG)
    assert (await client.command(s, CHANGE_HEADING, 0, 180.0, 4.0,
                                 use_int=True)).result == R.ACCEPTED
    assert (await client.command(s, CHANGE_HEADING, 0, 360.0)).result == R.DENIED
    assert (await client.command(s, CHANGE_SPEED_AP, 0, 20.0)).result == R.ACCEPTED
    # ArduPlane ModeGuided::handle_change_airspeed: outside AIRSPEED_MIN..MAX -> FAILED;
    # a speed type other than airspeed -> DENIED
    assert (await client.command(s, CHANGE_SPEED_AP, 0, 30.0)).result == R.FAILED  # > 22
    assert (await client.command(s, CHANGE_SPEED_AP, 0, 5.0, use_int=True)
            ).result == R.FAILED  # < AIRSPEED_MIN 9
    assert (await client.command(s, CHANGE_SPEED_AP, 1, 15.0)).result == R.DENIED
    # DO_CHANGE_SPEED in GUIDED: Plane::do_change_speed refuses an airspeed out of range
    assert (await client.command(s, DO_CHANGE_SPEED, 0, 30.0, -1)).result == R.FAILED
    assert (await client.command(s, CHANGE_ALT_AP, *[0.0] * 6, 130.0, use_int=True,
                                 frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            ).result == R.ACCEPTED
    south = await steady(client, lambda m: angle_error_deg(course_deg(m), 180.0) < 1.0
                         and abs(m.z + 130.0) < 1.0, seconds=1.0)
    await vfr_airspeed(client, 20.0)
    assert math.hypot(south.vx, south.vy) == pytest.approx(math.sqrt(20.0**2 - 4.0**2),
                                                           abs=0.2)
    # nothing sent for 20 mission seconds: course, speed and altitude still held
    t0 = south.time_boot_ms
    held = await client.wait_for("LOCAL_POSITION_NED",
                                 lambda m: m.time_boot_ms > t0 + 20_000, WAIT_S)
    assert angle_error_deg(course_deg(held), 180.0) < 1.0 and abs(held.z + 130.0) < 1.0
    assert client.messages["VFR_HUD"][-1].airspeed == pytest.approx(20.0, abs=0.1)
    assert int(client.messages["HEARTBEAT"][-1].custom_mode) == 15
    stub.stop()
    summary = stub.summary()
    assert summary["commands_by_id"][str(CHANGE_SPEED_AP)] == {"ACCEPTED": 1, "FAILED": 3,
                                                                "DENIED": 1}
    assert summary["commands_by_id"][str(DO_CHANGE_SPEED)] == {"FAILED": 2}
    assert summary["guided_timeouts"] == 0


async def test_ardupilot_copter_guided_velocity_and_yaw_rate_limits(
        stub_factory: StubFactory, client: MavClient) -> None:
    """ArduCopter does not cap GUIDED velocity targets by WPNAV_SPEED (that caps position
    targets): the stub's airframe top speed SIM_MC_VEL_MAX does. With it at 20 m/s, 25 m/s
    asked gives 20 m/s over ground, and 10 m/s asked gives 10 (above a WPNAV_SPEED of 5 m/s;
    its default is 10). The yaw rate is capped at ATC_SLEW_YAW (60 deg/s) or ATC_RATE_Y_MAX
    when lower (45)."""
    stub = stub_factory(api_remote_port=client.port, airframe="multicopter",
                        extra=(*ARDUPILOT, "--param", "SIM_MC_VEL_MAX=20",
                               "--param", "ATC_RATE_Y_MAX=45", "--param", "WPNAV_SPEED=500"))
    await connect(client, stub)
    s = stub.sysid
    await client.request_rates(s, ARDUPILOT_READS)
    assert (await read_param(client, s, "SIM_MC_VEL_MAX")).param_value == 20.0
    assert (await read_param(client, s, "WPNAV_SPEED")).param_value == 500.0  # cm/s
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 4)).result == R.ACCEPTED
    await mode_is(client, 4)
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == R.ACCEPTED
    assert (await client.command(s, MavCmd.NAV_TAKEOFF, *[0.0] * 6, 10.0)).result == R.ACCEPTED
    await steady(client, lambda m: m.z < -9.5, seconds=0.2)

    for asked, expected in ((25.0, 20.0), (10.0, 10.0)):
        stop = asyncio.Event()
        task = asyncio.create_task(stream_setpoints(
            client, s, 0.1, stop, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, vx=asked * 0.6,
            vy=asked * 0.8, yaw_rate=math.radians(120.0)))
        m = await steady(client, lambda m, e=expected: abs(math.hypot(m.vx, m.vy) - e) < 0.05,
                         seconds=0.5)
        assert math.degrees(math.atan2(m.vy, m.vx)) == pytest.approx(53.13, abs=0.5)
        yaw = await client.wait_for("ATTITUDE", timeout_s=5.0)
        assert math.degrees(abs(yaw.yawspeed)) == pytest.approx(45.0, abs=0.5)
        stop.set()
        await task
    stub.stop()
    assert stub.summary()["final_state"]["mode"] == "GUIDED"
