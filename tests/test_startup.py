"""companion.fleet.startup: many vehicles started at once, bounded, each within its own
timeout, with progress on stderr."""

from __future__ import annotations

import asyncio
import io
import logging
import time

import pytest

from companion.fleet.startup import StartupProgress, start_all


def test_start_all_is_bounded_and_a_stuck_vehicle_does_not_hold_the_others() -> None:
    """40 vehicles of 50 ms each with 8 in flight take about 5 x 50 ms, never more than 8 at
    once; the one that hangs is failed by its own timeout, after the others are done, and
    the one that raises is failed with its error."""
    running = 0
    peak = 0
    finished: list[str] = []

    async def start(name: str) -> None:
        nonlocal running, peak
        running += 1
        peak = max(peak, running)
        try:
            if name == "v07":
                await asyncio.sleep(60)
            await asyncio.sleep(0.05)
            if name == "v13":
                raise RuntimeError("no parameters")
            finished.append(name)
        finally:
            running -= 1

    names = [f"v{k:02d}" for k in range(40)]
    out = io.StringIO()
    progress = StartupProgress(len(names), stream=out, terminal=True)
    t0 = time.monotonic()
    failures = asyncio.run(start_all(names, str, start, concurrency=8, timeout_s=0.5,
                                     progress=progress))
    took = time.monotonic() - t0
    assert peak == 8
    assert [f.name for f in failures] == ["v07", "v13"]
    assert isinstance(failures[0].error, TimeoutError)
    assert str(failures[1].error) == "no parameters"
    assert len(finished) == 38
    assert took < 2.0  # not 60 s: the stuck one is cut at 0.5 s, the rest go on meanwhile
    assert (progress.ready, progress.failed, progress.in_flight) == (38, 2, 0)
    text = out.getvalue()
    assert text.startswith("\r[") and text.endswith("\n")
    assert "40/40 vehicles done (38 ready, 2 failed, 0 in flight)" in text.splitlines()[-1]


def test_without_a_terminal_progress_is_log_lines(caplog: pytest.LogCaptureFixture) -> None:
    async def start(name: str) -> None:
        await asyncio.sleep(0.01)

    out = io.StringIO()
    progress = StartupProgress(3, stream=out, interval_s=3600.0)
    assert progress.terminal is False
    with caplog.at_level(logging.INFO, logger="companion"):
        failures = asyncio.run(start_all(["a", "b", "c"], str, start, concurrency=2,
                                         timeout_s=None, progress=progress))
    assert failures == [] and out.getvalue() == ""  # no carriage returns in a log
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("start-up")]
    assert len(lines) == 1 and "3/3 vehicles done (3 ready, 0 failed" in lines[0]


def test_concurrency_must_be_positive() -> None:
    async def start(name: str) -> None:
        return None

    with pytest.raises(ValueError, match="concurrency"):
        asyncio.run(start_all(["a"], str, start, concurrency=0, timeout_s=None))
