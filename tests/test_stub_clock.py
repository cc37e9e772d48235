"""The mission clock (Time contract): epoch parsing, scaling, sleeping."""

from __future__ import annotations

import asyncio
import time

import pytest

from companion.clock import MissionClock, parse_epoch


def test_parse_epoch_forms() -> None:
    assert parse_epoch("now", now_utc_s=lambda: 123.5) == 123.5
    assert parse_epoch("1767225600.25") == 1767225600.25
    assert parse_epoch("2026-01-01T00:00:00Z") == 1767225600.0
    assert parse_epoch("2026-01-01T00:00:00") == 1767225600.0  # no zone: UTC
    assert parse_epoch("2026-01-01T01:00:00+01:00") == 1767225600.0
    for bad in ("yesterday", "nan", "inf", ""):
        with pytest.raises(ValueError):
            parse_epoch(bad)


class FakeClocks:
    def __init__(self, wall_s: float, mono_s: float) -> None:
        self.wall_s, self.mono_s = wall_s, mono_s

    def advance(self, dt_s: float) -> None:
        self.wall_s += dt_s
        self.mono_s += dt_s


def test_mission_time_scales_and_ignores_later_wall_steps() -> None:
    c = FakeClocks(wall_s=1000.0, mono_s=50.0)
    clock = MissionClock(990.0, 10.0, wall_clock_s=lambda: c.wall_s, monotonic_s=lambda: c.mono_s)
    assert clock.mission_time_s() == pytest.approx(100.0)  # 10 wall s since epoch, K = 10
    c.advance(0.5)
    assert clock.mission_time_s() == pytest.approx(105.0)
    c.wall_s += 3600.0  # an NTP/DST step must not move mission time
    assert clock.mission_time_s() == pytest.approx(105.0)
    assert clock.wall_delay_s(125.0) == pytest.approx(2.0)
    assert clock.wall_delay_s(10.0) == 0.0
    assert clock.wall_duration_s(60.0) == pytest.approx(6.0)
    assert clock.monotonic_at_s(125.0) == pytest.approx(c.mono_s + 2.0)


def test_epoch_in_the_future_gives_negative_time() -> None:
    c = FakeClocks(wall_s=1000.0, mono_s=0.0)
    clock = MissionClock(1002.0, 1.0, wall_clock_s=lambda: c.wall_s, monotonic_s=lambda: c.mono_s)
    assert clock.mission_time_s() == pytest.approx(-2.0)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_time_scale_refused(scale: float) -> None:
    with pytest.raises(ValueError):
        MissionClock(0.0, scale)


async def test_sleep_until_on_a_real_clock() -> None:
    clock = MissionClock(time.time(), 10.0)
    start_wall = time.monotonic()
    target = clock.mission_time_s() + 2.0  # 2 mission s = 0.2 wall s
    await clock.sleep_until(target)
    assert clock.mission_time_s() >= target - 1e-6
    assert time.monotonic() - start_wall == pytest.approx(0.2, abs=0.15)
    await asyncio.wait_for(clock.sleep_until(target - 5.0), 0.05)  # past: returns at once
