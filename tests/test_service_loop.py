"""The guidance loop's schedule (companion/fleet/service.py): what a tick is stamped with."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import pytest

from companion.config.companion import CompanionConfig
from companion.fleet.service import FleetService
from companion.logs import JsonlLog
from sim.fleet.ports import free_udp_port

LATE_WALL_S = 0.03  # each wake-up this late: a busy machine, under a tick (50 ms) behind


async def test_a_late_tick_is_stamped_with_when_it_ran(monkeypatch: pytest.MonkeyPatch) -> None:
    """Found in CI: a tick due at 31.98 s ran after 32.0 s, judged telemetry that arrived at
    32.0 s fresh, and its record said 31.98 s. The data's age is judged when the tick runs, so
    the tick's time is when it runs (the schedule stays on its grid)."""
    cfg = CompanionConfig.model_validate({
        "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]},  # the default origin
        "vehicles": [{"name": "uav1", "link": f"udpin://127.0.0.1:{free_udp_port()}",
                      "sysid": 1}]})
    service = FleetService(cfg, dry_run=True, log_dir=None, source="test")
    stamps: list[tuple[float, float]] = []
    stop = asyncio.Event()
    sleep_until = service._sleep_until

    async def late_sleep(t_s: float, ev: asyncio.Event) -> None:
        await sleep_until(t_s, ev)
        await asyncio.sleep(LATE_WALL_S)

    def tick(t_s: float) -> None:
        stamps.append((t_s, service.clock.mission_time_s()))
        if len(stamps) >= 20:
            stop.set()

    monkeypatch.setattr(service, "_sleep_until", late_sleep)
    monkeypatch.setattr(service, "_tick", tick)
    await asyncio.wait_for(service._loop(stop), 10.0)
    assert len(stamps) == 20
    lags = [now - t_s for t_s, now in stamps]
    assert all(0.0 <= lag < 0.005 for lag in lags), lags
    # still one tick per period on average: late wake-ups are not a slower schedule
    span_s = stamps[-1][0] - stamps[0][0]
    assert span_s < 19 * 0.05 + 0.1, span_s


async def test_an_overrun_skips_ticks_and_logs_one_event(monkeypatch: pytest.MonkeyPatch,
                                                         tmp_path: Path) -> None:
    """A tick that takes six periods: the ticks it missed are skipped (no burst of catch-up
    ticks) and events.jsonl says so once, with the counts."""
    cfg = CompanionConfig.model_validate({
        "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]},
        "vehicles": [{"name": "uav1", "link": f"udpin://127.0.0.1:{free_udp_port()}",
                      "sysid": 1}]})
    service = FleetService(cfg, dry_run=True, log_dir=None, source="test")
    service.events = JsonlLog(tmp_path / "events.jsonl", flush_every_s=0.0)
    walls: list[float] = []
    stop = asyncio.Event()

    def tick(t_s: float) -> None:
        walls.append(time.monotonic())
        if len(walls) == 5:
            time.sleep(0.3)  # six periods of 50 ms
        if len(walls) >= 15:
            stop.set()

    monkeypatch.setattr(service, "_tick", tick)
    await asyncio.wait_for(service._loop(stop), 10.0)
    service.events.close()
    # a burst would run the six missed ticks at once: within 100 ms of the stall's end the
    # schedule has room for two ticks (three with the one due at once)
    stall_end = walls[4] + 0.3
    assert sum(stall_end <= w < stall_end + 0.1 for w in walls) <= 3, walls
    assert service.stats.overruns >= 1 and service.stats.skipped_ticks >= 4, service.stats
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    overruns = [e for e in events if e["event"] == "loop overrun"]
    assert len(overruns) == 1, events  # the run is shorter than OVERRUN_EVENT_EVERY_S
    assert overruns[0]["took_s"] >= 0.3 and overruns[0]["skipped_ticks"] >= 4, overruns
