"""The lockstep protocol (companion/lockstep/, sim/fleet/lockstep.py) with two small participant
processes over real UDP (tests/helpers/lockstep_peer.py): when datagrams arrive, that two runs
are the same, and that a hung or dead participant fails the run naming it and the step."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import os
import re
import signal
import socket
import sys
import time
from pathlib import Path

import pytest

from companion.lockstep import TIME_EPS_S
from sim.fleet.lockstep import VIRTUAL_ORIGIN_S, Authority, LockstepStallError
from sim.fleet.ports import free_udp_port
from sim.fleet.processes import ManagedProcess

pytestmark = pytest.mark.process

PEER = [sys.executable, "-m", "tests.helpers.lockstep_peer"]
STEP_S = 0.01
EPOCH = 1_767_225_600.0
ROOT = Path(__file__).resolve().parent.parent


def _authority(stall_wall_s: float = 10.0) -> Authority:
    return Authority(epoch_utc=EPOCH, time_scale=1.0, wall_at_start_s=EPOCH,
                     step_mission_s=STEP_S, stall_wall_s=stall_wall_s)


async def _start(authority: Authority, name: str, argv: list[str], folder: Path
                 ) -> ManagedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), **authority.env_for(name)}
    proc = ManagedProcess(name, argv, folder / name, ready_prefix="READY", env=env)
    await proc.start()
    return proc


async def _exchange(folder: Path, n: int, period_s: float) -> list[tuple[float, float, float]]:
    authority = _authority()
    await authority.open()
    port = free_udp_port()
    procs = [await _start(authority, "echo", [*PEER, "echo", str(port)], folder),
             await _start(authority, "talk", [*PEER, "talk", str(port), str(n), str(period_s)],
                          folder)]
    authority.alive = lambda name: all(p.running for p in procs if p.name == name)
    try:
        await authority.run_until(n * period_s + 0.5)
    finally:
        authority.close()
        for p in procs:
            await p.stop()
    rows = []
    for line in (folder / "talk" / "out.log").read_text().splitlines():
        if line.startswith("sent="):
            sent, arrived, answered = (float(w.split("=")[1]) for w in line.split())
            rows.append((sent, arrived, answered))
    return rows


def _on_grid(t: float) -> bool:
    k = (t - VIRTUAL_ORIGIN_S) / STEP_S
    return abs(k - round(k)) < 1e-4  # (on the grid plus TIME_EPS_S)


async def test_a_datagram_arrives_at_the_start_of_the_next_step(tmp_path: Path) -> None:
    rows = await _exchange(tmp_path, n=40, period_s=0.025)
    assert len(rows) == 40  # none lost, none late past the run
    for sent, arrived, answered in rows:
        # sent at its timer's own time within a step, delivered at the next step's start,
        # answered there at once and that answer delivered one step later again
        assert _on_grid(arrived) and _on_grid(answered), (sent, arrived, answered)
        assert 0 < arrived - sent <= STEP_S + 1e-9
        assert answered - arrived == pytest.approx(STEP_S, abs=1e-9)
    sends = [s for s, _, _ in rows]
    # each sleep starts TIME_EPS_S after the timer that ran it was due
    assert all(b - a == pytest.approx(0.025 + TIME_EPS_S, abs=1e-9)
               for a, b in itertools.pairwise(sends))
    assert not all(_on_grid(s) for s in sends)  # timers ran off the grid, at their own times


async def test_two_runs_are_the_same(tmp_path: Path) -> None:
    first = await _exchange(tmp_path / "a", n=30, period_s=0.013)
    second = await _exchange(tmp_path / "b", n=30, period_s=0.013)
    assert first == second and len(first) == 30


async def test_a_timer_due_within_the_clock_resolution_runs_at_now(tmp_path: Path) -> None:
    """asyncio waits a rounding error for such a timer when its pass has nothing else to do,
    and runs it at once when it has: either way it runs at the same virtual time (two runs of
    the paper scenario differed from 243 s on when time was moved past one instead)."""
    authority = _authority()
    await authority.open()
    proc = await _start(authority, "due", [*PEER, "due"], tmp_path)
    authority.alive = lambda name: proc.running
    try:
        await authority.run_until(0.5)
    finally:
        authority.close()
        await proc.stop()
    rows = [tuple(float(w.split("=")[1]) for w in line.split())
            for line in (tmp_path / "due" / "out.log").read_text().splitlines()
            if line.startswith("scheduled=")]
    assert len(rows) == 4
    assert all(ran == scheduled for scheduled, ran in rows), rows


async def test_a_hung_participant_fails_the_run_naming_it_and_the_step(tmp_path: Path) -> None:
    authority = _authority(stall_wall_s=3.0)
    await authority.open()
    proc = await _start(authority, "hanger", [*PEER, "hang"], tmp_path)
    authority.alive = lambda name: proc.running
    started = time.monotonic()
    try:
        with pytest.raises(LockstepStallError) as err:
            await asyncio.wait_for(authority.run_until(10.0), 30.0)
    finally:
        authority.close()
        await proc.stop(grace_s=1.0)
    text = str(err.value)
    assert "hanger" in text and "did not end" in text, text
    found = re.search(r"step (\d+)", text)
    assert found is not None, text
    k = int(found.group(1))
    assert math.isclose(0.5, k * STEP_S, abs_tol=STEP_S), text  # it hung at 0.5 s
    # the stall limit (3 s) from the last step's start, plus the watchdog's 0.25 s period
    assert time.monotonic() - started < 0.5 + 3.0 + 5.0


async def test_a_participant_that_dies_fails_the_run_at_once(tmp_path: Path) -> None:
    authority = _authority(stall_wall_s=60.0)
    await authority.open()
    port = free_udp_port()
    echo = await _start(authority, "echo", [*PEER, "echo", str(port)], tmp_path)
    talk = await _start(authority, "talk", [*PEER, "talk", str(port), "100000", "0.01"],
                        tmp_path)
    procs = [echo, talk]
    authority.alive = lambda name: all(p.running for p in procs if p.name == name)
    try:
        await echo.wait_ready(30.0)
        await authority.pause_at(2.0)
        os.kill(echo.pid or 0, signal.SIGKILL)
        await echo.stop()
        authority.release()
        with pytest.raises(LockstepStallError) as err:
            await asyncio.wait_for(authority.run_until(1000.0), 10.0)  # not the 60 s limit
    finally:
        authority.close()
        for p in procs:
            await p.stop(grace_s=1.0)
    assert "echo exited" in str(err.value), err.value


async def _sent_after_leaving(folder: Path, *, mute: bool) -> int:
    """Datagrams a talker sends to a plain socket in the second after it left the run."""
    authority = _authority()
    await authority.open()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    talk = await _start(authority, "talk", [*PEER, "talk", str(sink.getsockname()[1]),
                                            "100000", "0.01"], folder)
    authority.alive = lambda name: talk.running
    try:
        await talk.wait_ready(30.0)
        await authority.pause_at(0.5)  # held: the talker waits for the next advance
        with contextlib.suppress(BlockingIOError):
            while True:
                sink.recv(64)
        authority.leave("talk", mute=mute)
        await asyncio.sleep(1.0)  # (wall: detached, it would send about 100 in this second)
        after = 0
        with contextlib.suppress(BlockingIOError):
            while True:
                sink.recv(64)
                after += 1
    finally:
        authority.close()
        await talk.stop(grace_s=2.0)
        sink.close()
    return after


async def test_a_process_that_leaves_muted_sends_nothing_more(tmp_path: Path) -> None:
    """A process ended for good mid-run (FleetRun.end_process, kill_process) leaves muted:
    what it sends while it shuts down on real time would land at wall-clock steps. Left
    without muting (a restart's clean stop) it runs on and sends in real time."""
    assert await _sent_after_leaving(tmp_path / "muted", mute=True) == 0
    assert await _sent_after_leaving(tmp_path / "detached", mute=False) > 10
