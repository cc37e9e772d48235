"""Distributed mode: this companion's side of the fleet bus (issue 6).

One companion per aircraft; each guides its own vehicle(s) and learns the rest of the fleet over
MQTT (companion.bus). This module joins the bus to the fleet service: incoming neighbour states
(into :class:`~companion.bus.neighbours.Neighbours`, never commanded), target detections (into
a :class:`~companion.estimation.target_track.TargetTracker`), signed obstacle sets and operator
commands, rate-limited per source and queued for the service's next tick; outgoing, the own
vehicles' states at ``bus.state_hz``. A broker outage never stops the service. What is done with
each message: docs/distributed.md, "What a companion does with what it receives"."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from companion.bus.auth import SIGNED_KINDS, read_operator_key
from companion.bus.client import BACKOFF_INITIAL_S, BACKOFF_MAX_S, BusClient
from companion.bus.inbox import Accepted, Drop, Inbox
from companion.bus.messages import (
    ObstacleList,
    OperatorCommand,
    TargetTrack,
    VehicleState,
    VehicleStatus,
)
from companion.bus.neighbours import Neighbours
from companion.bus.ratelimit import SourceLimiter
from companion.bus.topics import Topics
from companion.clock import MissionClock
from companion.config.companion import BusConfig
from companion.config.geo import GeoOrigin
from companion.estimation.target_track import TargetTracker, TrackerParams

EventFn = Callable[[str, dict[str, Any]], None]
QUARANTINE_S = 10.0
"""Mission seconds a vehicle whose topics flood past the rate limit is unsubscribed from (the
broker stops sending them; its vehicle drops out of the spacing as stale) before the
companion subscribes to it again."""
REFUSAL_REPORT_S = 10.0
"""Wall seconds between two events of the same refusal of operator input (the first at
once; the counters carry every one)."""


def read_password(path: str | None) -> str:
    """The broker password from its file (first line), or "" without one."""
    if path is None:
        return ""
    try:
        return Path(path).read_text(encoding="utf-8").splitlines()[0].strip()
    except (OSError, IndexError) as exc:
        raise ValueError(f"bus.password_file {path}: cannot read a password ({exc})") from None


@dataclass
class FleetBus:
    """The bus side of one companion: what it hears and what it says."""

    config: BusConfig
    origin: GeoOrigin
    clock: MissionClock
    own: dict[int, str]
    """Own vehicles: sysid -> name."""
    on_event: EventFn
    topics: Topics = field(init=False)
    inbox: Inbox = field(init=False)
    neighbours: Neighbours = field(init=False)
    tracker: TargetTracker = field(init=False)
    client: BusClient = field(init=False)
    commands: deque[OperatorCommand] = field(default_factory=lambda: deque(maxlen=64))
    commands_dropped: int = 0
    obstacles: ObstacleList | None = None
    """The newest obstacle set from the bus (None: the config's); the service takes it."""
    obstacles_changed: bool = False
    offline: set[int] = field(default_factory=set)
    limiter: SourceLimiter = field(init=False)
    operator_key: bool = field(init=False)
    """Whether an operator key is configured (without one, operator input is refused)."""
    _seq: dict[int, int] = field(default_factory=dict)
    _next_publish_s: float = -math.inf
    _reader: asyncio.Task[None] | None = None
    _publishing: set[asyncio.Task[bool]] = field(default_factory=set)
    _reported: set[tuple[str, str]] = field(default_factory=set)
    quarantined: set[int] = field(default_factory=set)
    _quarantines: set[asyncio.Task[None]] = field(default_factory=set)
    _refusals_reported: dict[tuple[str, str], tuple[float, int]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        cfg = self.config
        self.topics = Topics(prefix=cfg.prefix, fleet=cfg.fleet)
        key = (None if cfg.operator_key_file is None
               else read_operator_key(cfg.operator_key_file))  # ValueError: exit 2
        self.operator_key = key is not None
        self.inbox = Inbox(self.topics, max_age_s={"state": cfg.neighbour_timeout_s,
                                                   "target": cfg.target_max_age_s,
                                                   "obstacles": cfg.obstacles_max_age_s},
                           drift_warn_s=cfg.drift_warn_s, operator_key=key,
                           on_drop=self._on_drop, on_drift=self._on_drift)
        self.limiter = SourceLimiter(self.topics, cfg.source_rate_hz,
                                     time_scale=self.clock.time_scale,
                                     on_limited=self._on_limited,
                                     on_drop=self._on_limit_drop)
        self.neighbours = Neighbours(self.origin, frozenset(self.own), cfg.max_neighbours)
        self.tracker = TargetTracker(TrackerParams(max_age_s=cfg.target_max_age_s))
        url = urlsplit(cfg.url)
        sysid = next(iter(self.own)) if len(self.own) == 1 else None
        self.client = BusClient(
            self.topics, host=url.hostname or "", port=url.port or 1883,
            username=cfg.username or "", password=read_password(cfg.password_file),
            # the client id is the username, as the broker enforces it
            # (use_username_as_clientid): no other credential can take this id over
            client_id=None, admit=self.limiter.admit, sysid=sysid,
            subscriptions=self.topics.companion_filters_per_vehicle(frozenset(self.own)),
            tls=cfg.tls, tls_ca_file=Path(cfg.ca_file) if cfg.ca_file else None,
            # Backoff in mission time (0.1 s doubling to 2 s at time scale 1), so that a run
            # at time scale K is back as soon, in mission seconds, as a real one.
            backoff_initial_s=BACKOFF_INITIAL_S / max(self.clock.time_scale, 1.0),
            backoff_max_s=BACKOFF_MAX_S / max(self.clock.time_scale, 1.0),
            time_scale=self.clock.time_scale, mission_time_s=self.clock.mission_time_s)

    # -- lifecycle ---------------------------------------------------------------------------

    async def start(self) -> None:
        if not self.operator_key:
            self.on_event("no operator key", {
                "effect": "operator commands and bus obstacle sets are refused",
                "setting": "bus.operator_key_file"})
        await self.client.start()
        self._reader = asyncio.create_task(self._read(), name="bus-reader")

    async def close(self) -> None:
        for q in list(self._quarantines):
            q.cancel()
        for task in list(self._publishing):
            with contextlib.suppress(Exception):
                await asyncio.wait_for(task, 1.0)
        await self.client.close()
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reader

    def stats(self) -> dict[str, Any]:
        return {"client": self.client.stats.as_dict(), "inbox": self.inbox.stats(),
                "tracker": self.tracker.record(self.clock.mission_time_s()),
                "neighbours": {n.name: n.messages for n in self.neighbours.slots},
                "neighbours_ignored_full": self.neighbours.ignored_full,
                "rate_limited": dict(self.limiter.limited),
                "commands_dropped": self.commands_dropped}

    # -- incoming ----------------------------------------------------------------------------

    async def _read(self) -> None:
        async for raw in self.client.messages():
            acc = self.inbox.accept(raw.topic, raw.payload, raw.arrival_s,
                                    self.clock.mission_time_s())
            if acc is not None:
                self._take(acc)

    def _take(self, acc: Accepted) -> None:
        msg = acc.message
        if isinstance(msg, VehicleState):
            if self.neighbours.update(msg, acc.arrival_s) and msg.sysid in self.offline:
                self.offline.discard(msg.sysid)
                self.on_event("neighbour back", {"sysid": msg.sysid, "name": msg.name})
        elif isinstance(msg, VehicleStatus):
            if msg.sysid in self.own:
                return
            if msg.state == "offline" and msg.sysid not in self.offline:
                self.offline.add(msg.sysid)
                self._mark_offline(msg.sysid)
                self.on_event("neighbour offline", {"sysid": msg.sysid})
        elif isinstance(msg, TargetTrack):
            self.tracker.update(msg.t_s, msg.x_m, msg.y_m, msg.sigma_m, msg.vx_m_s,
                                msg.vy_m_s)
        elif isinstance(msg, OperatorCommand):
            if len(self.commands) == self.commands.maxlen:  # the oldest goes: count it
                self.commands_dropped += 1
            self.commands.append(msg)
        elif isinstance(msg, ObstacleList):
            self.obstacles = msg
            self.obstacles_changed = True

    def _mark_offline(self, sysid: int) -> None:
        """Its companion is gone (last will): out of the spacing at once, not after the
        state timeout (its vehicle now flies its autopilot's failsafe)."""
        for n in self.neighbours.slots:
            if n.sysid == sysid:
                n.publisher_fresh = False

    def _on_drop(self, drop: Drop) -> None:
        key = (drop.kind, drop.category)
        if key not in self._reported:  # the first of each; the counters carry the rest
            self._reported.add(key)
            self.on_event("bus message dropped", {"kind": drop.kind,
                                                  "category": drop.category,
                                                  "reason": drop.reason})
            self._refusals_reported[key] = (drop.arrival_s, self.inbox.drops[key])
        elif drop.kind in SIGNED_KINDS:
            # Refused operator input is what an attack looks like: said again (with the count
            # since) at most every REFUSAL_REPORT_S, so a later one is not hidden by the first.
            when, count = self._refusals_reported[key]
            if drop.arrival_s - when >= REFUSAL_REPORT_S:
                total = self.inbox.drops[key]
                self._refusals_reported[key] = (drop.arrival_s, total)
                self.on_event("bus message dropped", {"kind": drop.kind,
                                                      "category": drop.category,
                                                      "reason": drop.reason,
                                                      "since_last": total - count})

    def _on_limited(self, source: str, count: int) -> None:
        self.on_event("bus source rate-limited", {
            "source": source, "dropped": count,
            "limit_hz": self.config.source_rate_hz})

    def _on_limit_drop(self, source: str) -> None:
        """A vehicle's topics past the rate limit: a flood (a vehicle publishes its state at
        bus.state_hz), so unsubscribe from them for QUARANTINE_S. Dropping them here alone
        would still let the flood fill this connection ahead of everyone else's states."""
        if not source.startswith("vehicle/"):
            return  # the operator's and the target's: dropped at arrival only
        sysid = int(source.removeprefix("vehicle/"))
        if sysid in self.quarantined or sysid in self.own:
            return
        self.quarantined.add(sysid)
        task = asyncio.get_running_loop().create_task(self._quarantine(sysid))
        self._quarantines.add(task)
        task.add_done_callback(self._quarantines.discard)

    async def _quarantine(self, sysid: int) -> None:
        filters = (self.topics.state(sysid), self.topics.status(sysid))
        self.on_event("bus source quarantined", {
            "sysid": sysid, "for_s": QUARANTINE_S, "limit_hz": self.config.source_rate_hz})
        try:
            for f in filters:
                await self.client.unsubscribe(f)
            await asyncio.sleep(QUARANTINE_S / self.clock.time_scale)
            for f in filters:
                await self.client.subscribe(f)
        finally:
            self.quarantined.discard(sysid)

    def _on_drift(self, source: str, offset_s: float) -> None:
        key = ("drift", source)
        if key not in self._reported:
            self._reported.add(key)
            self.on_event("bus clock drift", {
                "source": source, "offset_s": round(offset_s, 3),
                "hint": "companions share the mission epoch as UTC: check NTP"})

    # -- outgoing ----------------------------------------------------------------------------

    def publish_states(self, t_s: float, states: list[VehicleState | None]) -> None:
        """Publish the own vehicles' states if one is due at ``bus.state_hz``."""
        if t_s < self._next_publish_s:
            return
        period = 1.0 / self.config.state_hz
        self._next_publish_s = max(self._next_publish_s + period, t_s) if math.isfinite(
            self._next_publish_s) else t_s + period
        for state in states:
            if state is None:
                continue
            task = asyncio.create_task(self.client.publish_state(state))
            self._publishing.add(task)
            task.add_done_callback(self._publishing.discard)

    def next_seq(self, sysid: int) -> int:
        seq = self._seq.get(sysid, -1) + 1
        self._seq[sysid] = seq
        return seq
