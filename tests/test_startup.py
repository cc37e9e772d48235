"""companion.fleet.startup: many vehicles started at once, bounded, each within its own
timeout, with progress on stderr."""

from __future__ import annotations

import asyncio
import io
import logging
import time

import pytest

from companion.config import validate
from companion.config.companion import CompanionConfig
from companion.exit_codes import ExitCode
from companion.fleet.service import FleetService, PreflightRefusedError
from companion.fleet.startup import StartupProgress, start_all
from companion.vehicle.protocol import Session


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


def _fleet_config(n: int, **preflight: object) -> CompanionConfig:
    return validate(CompanionConfig, {
        "vehicles": [{"name": f"uav{k}", "link": f"udpin://127.0.0.1:{16000 + k}",
                      "sysid": k + 1} for k in range(n)],
        "target": {"start_m": [0, 0]}, "preflight": preflight}, "x")


def test_the_service_starts_every_vehicle_and_names_every_failure(
        caplog: pytest.LogCaptureFixture) -> None:
    """12 vehicles, 4 at a time: uav3 never answers (its own timeout fails it), uav8 is
    refused by its pre-flight check; the other ten are set up meanwhile, and the run's exit
    code is UNREACHABLE (one did not answer) with both failures logged."""
    service = FleetService(_fleet_config(12, concurrency=4, vehicle_timeout_s=0.3),
                           dry_run=True)
    set_up: list[str] = []
    peak = running = 0

    async def connected(name: str) -> None:
        nonlocal peak, running
        running += 1
        peak = max(peak, running)
        try:
            await asyncio.sleep(3600 if name == "uav3" else 0.02)
        finally:
            running -= 1

    async def fake_set_up(s: Session) -> None:
        name = s.name
        if name == "uav8":
            raise PreflightRefusedError(f"{name}: preflight refused: COM_OF_LOSS_T")
        set_up.append(name)

    for s in service.sessions:
        s.wait_connected = (lambda name=s.name: connected(name))  # type: ignore[method-assign]
    service._set_up = fake_set_up  # type: ignore[method-assign]
    with caplog.at_level(logging.INFO, logger="companion"):
        code = asyncio.run(service._start_vehicles())
    assert code == ExitCode.UNREACHABLE
    assert peak <= 4
    assert sorted(set_up) == sorted(f"uav{k}" for k in range(12) if k not in (3, 8))
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert any(m.startswith("uav3: start-up took longer") for m in errors)
    assert any("uav8: preflight refused" in m for m in errors)
    started = [r for r in caplog.records if r.getMessage().endswith(": started")]
    assert len(started) == 10


def test_a_refusal_alone_is_the_preflight_exit_code() -> None:
    service = FleetService(_fleet_config(3), dry_run=True)

    async def ok() -> None:
        return None

    async def refuse(s: Session) -> None:
        if s.name == "uav1":
            raise PreflightRefusedError("uav1: preflight refused: x")

    for s in service.sessions:
        s.wait_connected = ok  # type: ignore[method-assign]
    service._set_up = refuse  # type: ignore[method-assign]
    assert asyncio.run(service._start_vehicles()) == ExitCode.PREFLIGHT
