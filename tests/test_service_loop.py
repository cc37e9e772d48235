"""The guidance loop's schedule (companion/fleet/service.py): what a tick is stamped with."""

from __future__ import annotations

import asyncio

import pytest

from companion.config.companion import CompanionConfig
from companion.fleet.service import FleetService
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
