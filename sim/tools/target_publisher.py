"""Detections of a scripted target, as a target sensor would report them (``sim target``).

:class:`DetectionGenerator` is pure: sample ``k`` is taken at mission time ``k / rate_hz`` (a
grid shared by every process of the run, whenever the publisher started) of the true target
(companion/targets.py motion, fleet ENU metres), with isotropic Gaussian noise of
``noise_m`` per axis. Its random numbers are drawn from ``(seed, k)`` alone, so a sample is the
same whether the publisher started at 0 s or at 100 s, and a rerun with the same seed
reproduces the run.

Two kinds of missing detections:

- a *drop-out* (``dropouts``: ``(start_s, duration_s)`` windows, mission time, start
  inclusive) is the sensor seeing nothing: no message, no sequence number used;
- a *loss* (probability ``loss_p`` per sample) is a message lost on its way: its sequence
  number is used, so a receiver sees the gap in ``seq``.

:class:`TargetPublisher` runs the generator on a :class:`~companion.clock.MissionClock` and
hands each detection to a sink (the bus: ``companion.bus.client.BusClient.publish_target``,
or stdout), writing the truth CSV (``TRUTH_COLUMNS``) of every sample as it goes.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import math
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from companion.bus.inbox import DEFAULT_MAX_AGE_S
from companion.bus.messages import TargetTrack
from companion.clock import MissionClock
from companion.targets import TargetMotion

TRUTH_COLUMNS = ("t_s", "seq", "true_x_m", "true_y_m", "meas_x_m", "meas_y_m", "dropped",
                 "reason")
"""truth.csv: every sample; ``seq`` and ``meas_*`` empty for a drop-out (nothing measured);
``dropped`` 1 when no message went out, ``reason`` ``dropout``, ``loss`` or ``unsent`` (the
sink refused it, e.g. the broker was down)."""


@dataclass(frozen=True)
class Detection:
    """One sample of the sensor."""

    k: int
    """Sample index: t_s = k / rate_hz."""
    t_s: float
    true_x_m: float
    true_y_m: float
    meas_x_m: float | None
    """None for a drop-out."""
    meas_y_m: float | None
    seq: int | None
    """The message's sequence number (None for a drop-out)."""
    reason: str | None = None
    """None: to be published; ``dropout`` or ``loss``."""

    @property
    def dropped(self) -> bool:
        return self.reason is not None


def parse_dropout(text: str) -> tuple[float, float]:
    """``START_S,DURATION_S`` (mission seconds; duration > 0)."""
    parts = text.split(",")
    if len(parts) != 2:
        raise ValueError(f"drop-out must be START_S,DURATION_S, got {text!r}")
    try:
        start, duration = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"drop-out must be two numbers START_S,DURATION_S, got {text!r}") \
            from None
    if not (math.isfinite(start) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"drop-out needs a finite start and a duration > 0, got {text!r}")
    return start, duration


@dataclass
class DetectionGenerator:
    """Noisy, gappy detections of ``motion`` on the mission-time grid k / ``rate_hz``."""

    motion: TargetMotion
    rate_hz: float = 5.0
    """Detections per mission second."""
    noise_m: float = 5.0
    """Position noise, 1-sigma per axis (m)."""
    seed: int = 0
    dropouts: tuple[tuple[float, float], ...] = ()
    """(start_s, duration_s) mission-time windows without detections."""
    loss_p: float = 0.0
    """Probability that a detection's message is lost."""
    next_seq: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate must be finite and > 0 Hz, got {self.rate_hz}")
        if not (math.isfinite(self.noise_m) and self.noise_m >= 0):
            raise ValueError(f"noise must be finite and >= 0 m, got {self.noise_m}")
        if not 0.0 <= self.loss_p <= 1.0:
            raise ValueError(f"loss probability must be in [0, 1], got {self.loss_p}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        self.dropouts = tuple((float(a), float(b)) for a, b in self.dropouts)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def time_of(self, k: int) -> float:
        return k / self.rate_hz

    def first_index_at_or_after(self, t_s: float) -> int:
        k = math.ceil(t_s * self.rate_hz - 1e-9)
        return int(k)

    def in_dropout(self, t_s: float) -> bool:
        return any(a <= t_s < a + d for a, d in self.dropouts)

    def sample(self, k: int) -> Detection:
        """Sample ``k`` (uses a sequence number unless it is a drop-out: call once per k, in
        order)."""
        t = self.time_of(k)
        truth = self.motion.state_at(t)
        if self.in_dropout(t):
            return Detection(k, t, truth.x_m, truth.y_m, None, None, None, "dropout")
        # Entropy from (seed, k) only: the same sample whatever came before. A negative k
        # (before the epoch) maps to its own stream.
        rng = np.random.default_rng([self.seed, 2 * k if k >= 0 else -2 * k - 1])
        lost = bool(rng.random() < self.loss_p)
        noise = rng.normal(0.0, 1.0, 2) * self.noise_m
        seq = self.next_seq
        self.next_seq += 1
        return Detection(k, t, truth.x_m, truth.y_m, truth.x_m + float(noise[0]),
                         truth.y_m + float(noise[1]), seq, "loss" if lost else None)

    def samples(self, k0: int, k1: int) -> list[Detection]:
        """Samples k0 .. k1 - 1."""
        return [self.sample(k) for k in range(k0, k1)]

    def message(self, d: Detection) -> TargetTrack:
        """The bus message of a detection (position only; sigma_m = the noise, None if 0)."""
        if d.seq is None or d.meas_x_m is None or d.meas_y_m is None:
            raise ValueError("a drop-out has no message")
        return TargetTrack(seq=d.seq, t_s=d.t_s, x_m=d.meas_x_m, y_m=d.meas_y_m,
                           sigma_m=self.noise_m if self.noise_m > 0 else None)


class TruthWriter:
    """truth.csv of every sample (``TRUTH_COLUMNS``), flushed per row."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] = path.open("w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._file)
        self._csv.writerow(TRUTH_COLUMNS)

    def write(self, d: Detection, reason: str | None) -> None:
        def num(v: float | None) -> str:
            return "" if v is None else f"{v:.4f}"

        self._csv.writerow([f"{d.t_s:.4f}", "" if d.seq is None else d.seq, num(d.true_x_m),
                            num(d.true_y_m), num(d.meas_x_m), num(d.meas_y_m),
                            int(reason is not None), reason or ""])
        self._file.flush()

    def close(self) -> None:
        self._file.close()


Sink = Callable[[TargetTrack], Awaitable[bool]]
"""Publishes one message; False when it did not go out."""


@dataclass
class PublisherStats:
    samples: int = 0
    published: int = 0
    dropouts: int = 0
    lost: int = 0
    unsent: int = 0
    skipped_late: int = 0
    """Samples not sent because they were already more than ``max_lag_s`` (and one period)
    old when their turn came (the process was held up): it resumes at the present rather
    than flooding the bus with old detections."""

    def line(self) -> str:
        return " ".join(f"{k}={v}" for k, v in vars(self).items())


class TargetPublisher:
    """Runs a :class:`DetectionGenerator` on mission time, from now until mission time
    ``end_s`` (inclusive; None: until stopped)."""

    def __init__(self, generator: DetectionGenerator, clock: MissionClock, sink: Sink,
                 truth: TruthWriter | None = None, end_s: float | None = None,
                 max_lag_s: float = DEFAULT_MAX_AGE_S["target"]) -> None:
        self.generator = generator
        self.clock = clock
        self.sink = sink
        self.truth = truth
        self.end_s = end_s
        self.max_lag_s = max_lag_s
        """Mission seconds a sample may be late and still be sent (default the receivers'
        staleness limit for the track, 5 s: older ones they would drop anyway)."""
        self.stats = PublisherStats()

    async def run(self, stop: asyncio.Event) -> None:
        """Publish until ``stop`` is set or mission time ``end_s`` has passed."""
        g = self.generator
        end = math.inf if self.end_s is None else self.end_s
        k = g.first_index_at_or_after(self.clock.mission_time_s())
        while not stop.is_set():
            t = g.time_of(k)
            if t > end + 1e-9:
                break
            delay = self.clock.wall_delay_s(t)
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), delay)
                if stop.is_set():
                    break
            now = self.clock.mission_time_s()
            if now - t > max(g.period_s, self.max_lag_s):  # held up: resume at the present
                k_now = g.first_index_at_or_after(now)
                self.stats.skipped_late += k_now - k
                k = k_now
                continue
            await self._emit(g.sample(k))
            k += 1

    async def _emit(self, d: Detection) -> None:
        self.stats.samples += 1
        reason = d.reason
        if reason == "dropout":
            self.stats.dropouts += 1
        elif reason == "loss":
            self.stats.lost += 1
        elif await self.sink(self.generator.message(d)):
            self.stats.published += 1
        else:
            self.stats.unsent += 1
            reason = "unsent"
        if self.truth is not None:
            self.truth.write(d, reason)


def summary_counts(detections: Iterable[Detection]) -> dict[str, int]:
    """Counts by outcome of a list of samples (tests, logs)."""
    out = {"published": 0, "dropout": 0, "loss": 0}
    for d in detections:
        out["published" if d.reason is None else d.reason] += 1
    return out
