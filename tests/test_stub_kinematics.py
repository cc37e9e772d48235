"""Stub physics against its ground truth: the unicycle circle, the time scale (a clock test and
the same trajectory at K = 1 and K = 10), truth.csv and summary.json on SIGTERM, Hold loiter."""

from __future__ import annotations

import asyncio
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from companion.analysis.trajectory import COLUMNS, Trajectory
from companion.mavlink.dialect import mavlink2
from companion.mavlink.enums import TYPE_MASK_VELOCITY_YAW_RATE, MavCmd, MavResult
from companion.mavlink.px4_modes import HOLD, OFFBOARD
from tests.helpers.mav_client import MavClient, stream_setpoints
from tests.helpers.stub import STUB_KINDS, StubFactory, StubHandle, connect

pytestmark = [pytest.mark.process, pytest.mark.parametrize("stub_kind", STUB_KINDS)]
"""Every test against a single stub and against vehicle 0 of a host (``sim stub --count 2``)."""

SPEED_M_S = 15.0
TURN_RATE_RAD_S = 0.1  # ENU, counter-clockwise: radius 150 m
UNICYCLE = ("--start", "0,0,100,0", "--frozen-until-offboard", "--param", "COM_OF_LOSS_T=5")


def fit_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least-squares (Kasa) circle: centre x, centre y, radius."""
    a = np.column_stack([x, y, np.ones_like(x)])
    b = x * x + y * y
    (c0, c1, c2), *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy = c0 / 2, c1 / 2
    return float(cx), float(cy), float(np.sqrt(c2 + cx * cx + cy * cy))


async def fly_turning(client: MavClient, stub: StubHandle, mission_s: float,
                      time_scale: float) -> tuple[float, float]:
    """Arm, stream velocity + yaw-rate setpoints, OFFBOARD, fly ``mission_s``.

    Returns the wall time between LOCAL_POSITION_NED samples 10 s and 10 + mission_s - 5 s
    after offboard entry (mission), and that mission span, for the clock check.
    """
    s = stub.sysid
    await connect(client, stub)
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == MavResult.ACCEPTED
    stop = asyncio.Event()
    stream = asyncio.create_task(stream_setpoints(
        client, s, 0.02, stop, type_mask=TYPE_MASK_VELOCITY_YAW_RATE, vx=SPEED_M_S,
        yaw_rate=-TURN_RATE_RAD_S))  # NED yaw rate = -ENU turn rate
    await asyncio.sleep(0.2)
    in_offboard = client.expect("HEARTBEAT", lambda m: m.custom_mode == OFFBOARD.custom_mode, 3)
    assert (await client.command(s, MavCmd.DO_SET_MODE, 1, 6, 0)).result == MavResult.ACCEPTED
    first = await in_offboard
    boot_ms0 = None
    try:
        lpn = await client.wait_for("LOCAL_POSITION_NED")
        boot_ms0 = lpn.time_boot_ms
        span_ms = int((mission_s - 5.0) * 1000)
        a = await client.wait_for("LOCAL_POSITION_NED",
                                  lambda m: m.time_boot_ms >= boot_ms0 + 2000, 30)
        wall_a = time.monotonic()
        b = await client.wait_for("LOCAL_POSITION_NED",
                                  lambda m: m.time_boot_ms >= a.time_boot_ms + span_ms,
                                  mission_s / time_scale + 30)
        wall_b = time.monotonic()
    finally:
        stop.set()
        await stream
    assert first is not None
    return wall_b - wall_a, (b.time_boot_ms - a.time_boot_ms) / 1000.0


def offboard_entry_t_s(summary: dict) -> float:  # type: ignore[type-arg]
    return next(t["t_s"] for t in summary["mode_transitions"] if t["to_mode"] == "OFFBOARD")


def stop_with_sigterm(stub: StubHandle) -> None:
    os.kill(stub.child.pid, signal.SIGTERM)
    assert stub.child.proc.wait(timeout=15) == 0


async def test_unicycle_circle_and_time_scale(stub_factory: StubFactory, client: MavClient,
                                              tmp_path: Path) -> None:
    # K = 10: 65 mission seconds take 6.5 wall seconds
    fast = stub_factory(api_remote_port=client.port, airframe="unicycle", log_dir=tmp_path / "k10",
                        extra=(*UNICYCLE, "--time-scale", "10"))
    wall_s, mission_span_s = await fly_turning(client, fast, 65.0, 10.0)
    # The first sample at or past 60 s: a machine stall makes the stub skip (never burst)
    # samples, so the span may overshoot a little; the wall time must match it.
    assert 60.0 <= mission_span_s <= 61.0
    assert wall_s == pytest.approx(mission_span_s / 10.0, abs=0.5)  # the clock test
    stop_with_sigterm(fast)
    summary = fast.summary()
    assert summary["final_state"]["finite"] and summary["time_scale"] == 10.0
    assert fast.log_dir is not None
    truth_path = fast.log_dir / "truth.csv"
    assert truth_path.read_text().splitlines()[0] == ",".join(COLUMNS)
    truth = Trajectory.read_csv(truth_path)
    assert set(truth.vehicles()) == {"uav1"} and np.isnan(truth.target_x_m).all()
    t_entry = offboard_entry_t_s(summary)
    flying = truth.t_s > t_entry + 0.5
    cx, cy, radius = fit_circle(truth.x_m[flying], truth.y_m[flying])
    expected = SPEED_M_S / TURN_RATE_RAD_S
    assert radius == pytest.approx(expected, rel=0.02)
    ranges = np.hypot(truth.x_m[flying] - cx, truth.y_m[flying] - cy)
    assert np.ptp(ranges) < 0.02 * expected
    assert np.allclose(truth.airspeed_m_s[flying], SPEED_M_S)
    assert np.allclose(truth.turn_rate_rad_s[flying], TURN_RATE_RAD_S)
    # frozen at the start state until OFFBOARD
    before = truth.t_s < t_entry - 1e-6
    assert before.any() and np.allclose(truth.x_m[before], 0.0) and np.allclose(
        truth.y_m[before], 0.0)

    # K = 1 for 12 mission seconds: the same trajectory, aligned at offboard entry
    client2 = await MavClient.open()
    try:
        slow = stub_factory(api_remote_port=client2.port, airframe="unicycle",
                            log_dir=tmp_path / "k1", extra=UNICYCLE)
        await fly_turning(client2, slow, 12.0, 1.0)
    finally:
        client2.close()
    stop_with_sigterm(slow)
    assert slow.log_dir is not None
    slow_truth = Trajectory.read_csv(slow.log_dir / "truth.csv")
    t_slow = offboard_entry_t_s(slow.summary())
    after = (slow_truth.t_s > t_slow) & (slow_truth.t_s < t_slow + 10.0)
    since = slow_truth.t_s[after] - t_slow
    x_fast = np.interp(since + t_entry, truth.t_s, truth.x_m)
    y_fast = np.interp(since + t_entry, truth.t_s, truth.y_m)
    gap_m = np.hypot(slow_truth.x_m[after] - x_fast, slow_truth.y_m[after] - y_fast)
    assert after.sum() > 50 and gap_m.max() < 0.5


async def test_unicycle_hold_loiters_within_the_turn_limit(stub_factory: StubFactory,
                                                           client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port, airframe="unicycle",
                        extra=("--start", "500,-200,80,1.0", "--time-scale", "10"))
    await connect(client, stub)
    s = stub.sysid
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == MavResult.ACCEPTED
    await client.command(s, MavCmd.DO_SET_MODE, 1, 4, 3)
    hb = await client.wait_for("HEARTBEAT")
    assert hb.custom_mode == HOLD.custom_mode
    assert hb.type == mavlink2.MAV_TYPE_GENERIC  # the paper's unicycle: no real airframe
    await asyncio.sleep(8.0)  # 80 mission s: out to the circle
    pts = []
    t_end = time.monotonic() + 6.0  # 60 mission s, most of a lap
    while time.monotonic() < t_end:
        m = await client.wait_for("LOCAL_POSITION_NED")
        pts.append((m.y, m.x))  # east, north relative to home = start
        await asyncio.sleep(0.05)
    xy = np.array(pts)
    ranges = np.hypot(xy[:, 0], xy[:, 1])
    # the loiter radius the 0.2 rad/s turn limit allows: >= 15 / 0.2 = 75 m (x 1.2 margin)
    assert ranges.min() > 75.0 and ranges.max() < 110.0
    att = await client.wait_for("ATTITUDE")
    assert abs(att.yawspeed) <= 0.2 + 1e-6
