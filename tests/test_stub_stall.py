"""The stub stalled by the machine's scheduler (SIGSTOP/SIGCONT of its process) while its
peer streams setpoints: the setpoints that waited in the socket are read before the offboard
signal is judged, so the stall is not an offboard loss; a peer that really stopped sending
still trips the failsafe after the same stall.

A CI run of the MAVSDK paper scenario lost a vehicle this way: the stub woke from a stall,
advanced its physics past COM_OF_LOSS_T before reading the queued setpoints, and fell back
to Hold although the companion had streamed throughout.
"""

from __future__ import annotations

import asyncio
import os
import signal

import pytest

from companion.mavlink.enums import MavCmd, MavResult
from companion.mavlink.px4_modes import HOLD, OFFBOARD
from tests.helpers.mav_client import MavClient, velocity_stream
from tests.helpers.stub import PX4_FLEET_PARAMS, StubFactory, StubHandle, connect

pytestmark = pytest.mark.process

CUSTOM = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
STALL_S = 2.5
"""Wall (= mission: time scale 1) seconds the stub is stopped: 2.5 x its COM_OF_LOSS_T."""


async def _in_offboard(client: MavClient, stub: StubHandle, period_s: float = 0.05
                       ) -> tuple[asyncio.Event, asyncio.Task[int]]:
    await connect(client, stub)
    s = stub.sysid
    assert (await client.command(s, MavCmd.COMPONENT_ARM_DISARM, 1)).result == MavResult.ACCEPTED
    stop, task = velocity_stream(client, s, period_s)
    await asyncio.sleep(0.3)
    ack = await client.command(s, MavCmd.DO_SET_MODE, CUSTOM, 6, 0)
    assert ack.result == MavResult.ACCEPTED
    await client.wait_for("HEARTBEAT", lambda m: int(m.custom_mode) == OFFBOARD.custom_mode,
                          timeout_s=3.0)
    return stop, task


async def _stall(stub: StubHandle, seconds: float) -> None:
    pid = stub.child.proc.pid
    os.kill(pid, signal.SIGSTOP)
    try:
        await asyncio.sleep(seconds)
    finally:
        os.kill(pid, signal.SIGCONT)


async def test_a_stall_of_the_stub_is_not_an_offboard_loss(stub_factory: StubFactory,
                                                            client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port)
    stop, task = await _in_offboard(client, stub)
    await _stall(stub, STALL_S)  # the peer streams on: 50 setpoints wait in the socket
    await asyncio.sleep(1.5)  # > COM_OF_LOSS_T after the stall: a loss would have shown
    stop.set()
    await task
    stub.stop()
    summary = stub.summary()
    assert summary["offboard_loss_events"] == []
    assert [t["to_mode"] for t in summary["mode_transitions"]] == ["OFFBOARD"]


async def test_stalls_at_time_scale_10_while_the_peer_pauses(stub_factory: StubFactory,
                                                            client: MavClient) -> None:
    """The paper runs' case: time scale 10, COM_OF_LOSS_T 3.6 mission s; the stub stalls
    0.37-0.51 wall s (3.7-5.1 mission s) and its peer stops 0.3 wall s into each stall (the
    companion pausing for stale data), resuming when the stub is back. Stalls that hit the
    stub in the middle of a loop pass are caught too (they once went unseen: the loop planned
    its next wake-up after the stall)."""
    stub = stub_factory(api_remote_port=client.port,
                        extra=("--time-scale", "10", "--param", "COM_OF_LOSS_T=3.6"))
    period_s = 0.005  # 20 Hz in mission time
    stop, task = await _in_offboard(client, stub, period_s)
    pid = stub.child.proc.pid
    for k in range(8):
        os.kill(pid, signal.SIGSTOP)
        try:
            await asyncio.sleep(0.3)
            stop.set()
            await task
            await asyncio.sleep(0.07 + 0.02 * k)
        finally:
            os.kill(pid, signal.SIGCONT)
        await asyncio.sleep(0.005)
        stop, task = velocity_stream(client, stub.sysid, period_s)
        await asyncio.sleep(1.0)
    stop.set()
    await task
    stub.stop()
    summary = stub.summary()
    assert summary["offboard_loss_events"] == []
    assert summary["received_by_type"]["SET_POSITION_TARGET_LOCAL_NED"] > 1000


async def test_a_peer_silent_through_the_stall_still_trips_the_failsafe(
        stub_factory: StubFactory, client: MavClient) -> None:
    stub = stub_factory(api_remote_port=client.port, extra=PX4_FLEET_PARAMS)
    stop, task = await _in_offboard(client, stub)
    stop.set()
    await task
    await _stall(stub, STALL_S)
    await client.wait_for("HEARTBEAT", lambda m: int(m.custom_mode) == HOLD.custom_mode,
                          timeout_s=3.0)
    stub.stop()
    events = stub.summary()["offboard_loss_events"]
    assert len(events) == 1 and events[0]["action"] == "hold"
