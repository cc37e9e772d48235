"""Starting many vehicles at once: connect, heartbeat, rates, identification, parameter
reads and the pre-flight checks of every vehicle run concurrently, at most
``preflight.concurrency`` vehicles in flight (a semaphore), each within its own
``preflight.vehicle_timeout_s`` (mission time, from when its turn comes): a vehicle that
fails or runs out of time is marked failed and the others go on. Progress goes to stderr: a
bar that redraws itself on a terminal, else a log line every ``PROGRESS_INTERVAL_S`` wall
seconds and one at the end (companion.fleet.service decides what the failures mean for the
run).
"""

from __future__ import annotations

import asyncio
import logging
import sys
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import IO, TypeVar

log = logging.getLogger("companion")

PROGRESS_INTERVAL_S = 5.0
"""Wall seconds between progress lines when stderr is not a terminal."""

T = TypeVar("T")


@dataclass(frozen=True)
class StartFailure:
    """A vehicle whose start-up failed: ``error`` is what it raised (a TimeoutError of its own
    timeout included)."""

    name: str
    error: BaseException


@dataclass
class StartupProgress:
    """Counts of a fleet's start-up, shown on ``stream``."""

    total: int
    stream: IO[str] = field(default_factory=lambda: sys.stderr)
    terminal: bool | None = None
    interval_s: float = PROGRESS_INTERVAL_S
    enabled: bool = True
    ready: int = 0
    failed: int = 0
    in_flight: int = 0
    _t0: float = field(default_factory=time.monotonic)
    _last_line_s: float = field(default=0.0)
    _drawn: bool = False

    def __post_init__(self) -> None:
        if self.terminal is None:
            isatty = getattr(self.stream, "isatty", None)
            self.terminal = bool(isatty()) if callable(isatty) else False
        self._last_line_s = self._t0

    def line(self) -> str:
        done = self.ready + self.failed
        return (f"start-up: {done}/{self.total} vehicles done ({self.ready} ready, "
                f"{self.failed} failed, {self.in_flight} in flight), "
                f"{time.monotonic() - self._t0:.1f} s")

    def update(self, *, final: bool = False) -> None:
        if not self.enabled:
            return
        if self.terminal:
            done = self.ready + self.failed
            width = 30
            filled = width * done // max(self.total, 1)
            self.stream.write(f"\r[{'#' * filled:<{width}}] {self.line()}"
                              + ("\n" if final else ""))
            self.stream.flush()
            self._drawn = not final
            return
        now = time.monotonic()
        if final or now - self._last_line_s >= self.interval_s:
            self._last_line_s = now
            log.info("%s", self.line())

    def elapsed_s(self) -> float:
        return time.monotonic() - self._t0


async def start_all(items: Sequence[T], name: Callable[[T], str],
                    start: Callable[[T], Awaitable[None]], *, concurrency: int,
                    timeout_s: float | None, progress: StartupProgress | None = None
                    ) -> list[StartFailure]:
    """Run ``start(item)`` for every item, at most ``concurrency`` at once, each within
    ``timeout_s`` wall seconds from when it starts (None: no limit of its own). Returns the
    failures in the items' order; an item's exception never stops the others. Cancelling
    this cancels every start still running."""
    if concurrency < 1:
        raise ValueError(f"concurrency must be >= 1, got {concurrency}")
    gate = asyncio.Semaphore(concurrency)
    failures: dict[int, StartFailure] = {}

    async def one(k: int, item: T) -> None:
        async with gate:
            if progress is not None:
                progress.in_flight += 1
                progress.update()
            try:
                if timeout_s is None:
                    await start(item)
                else:
                    await asyncio.wait_for(start(item), timeout_s)
            except Exception as exc:  # the vehicle failed, not the fleet
                failures[k] = StartFailure(name(item), exc)
            finally:
                if progress is not None:
                    progress.in_flight -= 1
                    if k in failures:
                        progress.failed += 1
                    else:
                        progress.ready += 1
                    progress.update()

    ticker: asyncio.Task[None] | None = None
    if progress is not None:
        ticker = asyncio.create_task(_tick(progress), name="startup-progress")
    try:
        await asyncio.gather(*(one(k, item) for k, item in enumerate(items)))
    finally:
        if ticker is not None:
            ticker.cancel()
        if progress is not None:
            progress.update(final=True)
    return [failures[k] for k in sorted(failures)]


async def _tick(progress: StartupProgress) -> None:
    """Redraw (or log) now and then while nothing finishes (a slow vehicle's elapsed time)."""
    interval = 0.5 if progress.terminal else progress.interval_s
    while True:
        await asyncio.sleep(interval)
        progress.update()
