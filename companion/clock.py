"""The mission clock (architecture: Time contract).

Every process of a run shares a mission epoch (UTC wall-clock) and a time scale K:
``mission_time_s = (now - epoch) * K``. Each process maps the epoch once onto its monotonic
clock at construction, so later wall-clock steps (NTP, DST) do not move mission time.
Durations and rates elsewhere are mission time unless a name says ``wall``.

Every read of the wall or monotonic clock in the project goes through :func:`wall_s` and
:func:`monotonic_s`: the one injected time source. By default they are the system's clocks; a
lockstep run (companion/lockstep/) installs virtual ones, advanced by the run's time
authority, so that "wall" time in such a run (a tick record's ``wall_s``, a tlog's stamps) is
the lockstep's virtual wall time.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Protocol


class TimeSource(Protocol):
    """Where wall and monotonic seconds come from."""

    def wall_s(self) -> float: ...

    def monotonic_s(self) -> float: ...


class SystemTime:
    """The system's clocks."""

    def wall_s(self) -> float:
        return time.time()

    def monotonic_s(self) -> float:
        return time.monotonic()


_wall_minus_monotonic_s: dict[int, float] = {}


_source: TimeSource = SystemTime()


def install_time_source(source: TimeSource) -> TimeSource:
    """Make ``source`` the process's time source; returns the previous one."""
    global _source
    previous, _source = _source, source
    return previous


def wall_s() -> float:
    """UTC wall-clock seconds (unix time) from the process's time source."""
    return _source.wall_s()


def monotonic_s() -> float:
    """Monotonic seconds from the process's time source."""
    return _source.monotonic_s()


def instant_s() -> tuple[float, float]:
    """One instant on both clocks: (monotonic, wall) from a single monotonic reading, the
    wall time at the source's wall-minus-monotonic offset taken on first use. Two separate
    reads can be milliseconds apart when the process is preempted between them (measured:
    3.2 ms), which a replay of the logged pair would take for a real delay."""
    source = _source
    offset = _wall_minus_monotonic_s.get(id(source))
    if offset is None:
        offset = _wall_minus_monotonic_s[id(source)] = source.wall_s() - source.monotonic_s()
    mono = source.monotonic_s()
    return mono, mono + offset


_read_monotonic_s = monotonic_s  # (MissionClock's parameter shadows the name)



def parse_epoch(text: str, now_utc_s: Callable[[], float] = wall_s) -> float:
    """Epoch as unix seconds from ``"now"``, unix seconds (``"1767225600.5"``) or ISO-8601.

    An ISO time without a zone is taken as UTC; ``Z`` and explicit offsets are honoured.
    """
    value = text.strip()
    if value.lower() == "now":
        return float(now_utc_s())
    try:
        seconds = float(value)
    except ValueError:
        pass
    else:
        if not math.isfinite(seconds):
            raise ValueError(f"epoch must be finite: {text!r}")
        return seconds
    try:
        stamp = datetime.fromisoformat(value.replace("Z", "+00:00").replace("z", "+00:00"))
    except ValueError as exc:
        raise ValueError(f"epoch is neither 'now', unix seconds nor ISO-8601: {text!r}") from exc
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=UTC)
    return stamp.timestamp()


class MissionClock:
    """Mission time from a UTC epoch and a time scale, read off the monotonic clock."""

    def __init__(self, epoch_utc: float, time_scale: float = 1.0, *,
                 wall_clock_s: Callable[[], float] | None = None,
                 monotonic_s: Callable[[], float] | None = None) -> None:
        if not math.isfinite(epoch_utc):
            raise ValueError(f"epoch must be finite, got {epoch_utc}")
        if not (math.isfinite(time_scale) and time_scale > 0.0):
            raise ValueError(f"time scale must be finite and > 0, got {time_scale}")
        self.epoch_utc = float(epoch_utc)
        self.time_scale = float(time_scale)
        # Looked up at call time, so that a lockstep time source installed before the clock
        # is used (the module functions), or one passed in (tests).
        self._monotonic_s = monotonic_s or _read_monotonic_s
        wall = wall_clock_s or wall_s
        # Read both clocks back to back: the one place wall time enters.
        mono_now = self._monotonic_s()
        wall_now = wall()
        self._monotonic_at_epoch_s = mono_now - (wall_now - self.epoch_utc)

    @classmethod
    def starting_now(cls, time_scale: float = 1.0) -> MissionClock:
        """A clock whose mission time is 0 now."""
        return cls(wall_s(), time_scale)

    def mission_time_s(self) -> float:
        """Current mission time (negative before the epoch)."""
        return (self._monotonic_s() - self._monotonic_at_epoch_s) * self.time_scale

    def monotonic_at_s(self, mission_s: float) -> float:
        """The monotonic-clock reading at which mission time ``mission_s`` arrives."""
        return self._monotonic_at_epoch_s + mission_s / self.time_scale

    def wall_duration_s(self, mission_duration_s: float) -> float:
        """Wall seconds a mission duration takes."""
        return mission_duration_s / self.time_scale

    def wall_delay_s(self, mission_s: float) -> float:
        """Wall seconds from now until mission time ``mission_s`` (0 if already past)."""
        return max(0.0, (mission_s - self.mission_time_s()) / self.time_scale)

    async def sleep_until(self, mission_s: float) -> None:
        """Sleep until mission time ``mission_s`` (returns at once if it has passed)."""
        delay = self.wall_delay_s(mission_s)
        await asyncio.sleep(delay)

    async def sleep(self, mission_duration_s: float) -> None:
        """Sleep for a mission duration."""
        await asyncio.sleep(max(0.0, self.wall_duration_s(mission_duration_s)))
