"""What a companion accepts from the bus: pure logic, no I/O, no clock (times come in).

``Inbox.accept(topic, payload, arrival_monotonic_s, now_mission_s)`` returns an
:class:`Accepted` or None. It drops, in order: unknown topics, unsigned or badly signed
operator input, payloads that do not parse (:func:`companion.bus.messages.parse`), sysid
mismatches, repeated or out-of-order sequence numbers, and stale or future time stamps; it
warns of clock drift and counts every drop by kind and category. The checks, their categories
and the default ages: docs/distributed.md, "The inbox's checks, in order"."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from companion.bus.auth import SIGNED_KINDS, split_signed, verify
from companion.bus.messages import (
    BadMessageError,
    Message,
    ObstacleList,
    OperatorCommand,
    TargetTrack,
    VehicleState,
    VehicleStatus,
    max_payload_bytes,
    parse,
)
from companion.bus.topics import Kind, Topics

DEFAULT_MAX_AGE_S: dict[Kind, float] = {"state": 2.0, "target": 5.0, "cmd": 10.0,
                                         "obstacles": 600.0}
DEFAULT_DRIFT_WARN_S = 0.5
MAX_SOURCES = 254 + 3
"""Sequence sources: a state per sysid, the target track, the operator's cmd and obstacles."""

AUTH_CATEGORIES = ("unsigned", "no operator key", "bad mac", "wrong fleet")
DROP_CATEGORIES = ("unknown topic", *AUTH_CATEGORIES, "bad json", "schema", "non-finite",
                   "oversize", "version", "sysid mismatch", "duplicate", "out-of-order",
                   "stale", "future")


@dataclass(frozen=True)
class Accepted:
    """A message the companion may use."""

    kind: Kind
    message: Message
    topic: str
    sysid: int | None         # the vehicle of a state/status topic
    arrival_s: float          # monotonic arrival stamp (staleness is judged on it later)
    offset_s: float | None    # message t_s minus local mission time at arrival


@dataclass(frozen=True)
class Drop:
    """A dropped message: what, why (one line), and when it arrived."""

    kind: str
    category: str
    reason: str
    topic: str
    arrival_s: float


@dataclass
class _Last:
    seq: int
    t_s: float


class Inbox:
    """Validates, orders and ages bus messages for one companion."""

    def __init__(self, topics: Topics, *, max_age_s: Mapping[Kind, float] | None = None,
                 drift_warn_s: float = DEFAULT_DRIFT_WARN_S,
                 operator_key: bytes | None = None,
                 on_drop: Callable[[Drop], None] | None = None,
                 on_drift: Callable[[str, float], None] | None = None) -> None:
        self.topics = topics
        self.max_age_s: dict[Kind, float] = {**DEFAULT_MAX_AGE_S, **(max_age_s or {})}
        for kind, age in self.max_age_s.items():
            if not age > 0.0:
                raise ValueError(f"max_age_s[{kind}] must be > 0, got {age}")
        if not drift_warn_s > 0.0:
            raise ValueError(f"drift_warn_s must be > 0, got {drift_warn_s}")
        self.drift_warn_s = float(drift_warn_s)
        self._operator_key = operator_key
        self.on_drop = on_drop
        self.on_drift = on_drift
        # Bounded by construction, whatever arrives: the counters are keyed by kind and drop
        # category (fixed sets), the per-source maps by 'target', 'cmd' and 'state/<sysid>'
        # with the sysid of a topic Topics.parse accepted (1..254): at most MAX_SOURCES keys.
        self.accepted: Counter[str] = Counter()
        self.drops: Counter[tuple[str, str]] = Counter()
        self.last_drop: Drop | None = None
        self.drift_warnings: Counter[str] = Counter()
        self.last_drift_s: dict[str, float] = {}
        self.seq_resets: Counter[str] = Counter()
        self._last: dict[str, _Last] = {}

    @property
    def dropped_total(self) -> int:
        return sum(self.drops.values())

    def forget(self, source: str) -> None:
        """Forget a source's last sequence number (``state/<sysid>``, ``target``, ``cmd``)."""
        self._last.pop(source, None)

    def _drop(self, kind: str, category: str, reason: str, topic: str,
              arrival_s: float) -> None:
        drop = Drop(kind, category, reason, topic, arrival_s)
        self.drops[(kind, category)] += 1
        self.last_drop = drop
        if self.on_drop is not None:
            self.on_drop(drop)

    def accept(self, topic: str, payload: bytes | bytearray, arrival_monotonic_s: float,
               now_mission_s: float) -> Accepted | None:
        """The message if the companion may use it, else None (counted, reason kept)."""
        ref = self.topics.parse(topic)
        if ref is None:
            self._drop("unknown", "unknown topic", f"not a topic of fleet "
                       f"{self.topics.root!r}: {topic[:120]!r}", topic, arrival_monotonic_s)
            return None
        kind = ref.kind
        if kind in SIGNED_KINDS and len(payload) <= max_payload_bytes(kind):
            refusal = self._authenticate(kind, bytes(payload))
            if refusal is not None:
                self._drop(kind, refusal[0], f"{kind}: {refusal[1]}", topic, arrival_monotonic_s)
                return None
        try:
            msg = parse(kind, payload)
        except BadMessageError as exc:
            self._drop(kind, exc.category, exc.reason, topic, arrival_monotonic_s)
            return None
        if isinstance(msg, OperatorCommand | ObstacleList) and msg.fleet != self.topics.fleet:
            self._drop(kind, "wrong fleet", f"{kind}: signed for fleet {msg.fleet!r}, this is "
                       f"{self.topics.fleet!r}", topic, arrival_monotonic_s)
            return None
        if isinstance(msg, VehicleState | VehicleStatus) and msg.sysid != ref.sysid:
            self._drop(kind, "sysid mismatch", f"{kind}: topic sysid {ref.sysid} but payload "
                       f"sysid {msg.sysid} (topic/payload sysid mismatch)", topic,
                       arrival_monotonic_s)
            return None
        if not isinstance(msg, VehicleState | TargetTrack | OperatorCommand | ObstacleList):
            # status: retained, no sequence, no age bound
            self.accepted[kind] += 1
            return Accepted(kind, msg, topic, ref.sysid, arrival_monotonic_s, None)

        source = f"state/{msg.sysid}" if isinstance(msg, VehicleState) else kind
        last = self._last.get(source)
        restarted = False
        if last is not None and msg.seq <= last.seq:
            if msg.t_s > last.t_s:
                restarted = True
            else:
                category = "duplicate" if msg.seq == last.seq else "out-of-order"
                self._drop(kind, category, f"{source}: seq {msg.seq} after {last.seq} "
                           f"({category})", topic, arrival_monotonic_s)
                return None

        offset_s = msg.t_s - now_mission_s
        # (a retained set's age is how long ago it was published, not a clock's drift)
        if abs(offset_s) > self.drift_warn_s and kind != "obstacles":
            self.drift_warnings[source] += 1
            self.last_drift_s[source] = offset_s
            if self.on_drift is not None:
                self.on_drift(source, offset_s)

        max_age = self.max_age_s.get(kind)
        if max_age is not None and offset_s < -max_age:
            self._drop(kind, "stale", f"{source}: t_s {msg.t_s:.3f} is {-offset_s:.3f} s old "
                       f"(max {max_age:g} s)", topic, arrival_monotonic_s)
            return None
        if max_age is not None and offset_s > max_age:
            self._drop(kind, "future", f"{source}: t_s {msg.t_s:.3f} is {offset_s:.3f} s ahead "
                       f"of local time (max {max_age:g} s)", topic, arrival_monotonic_s)
            return None

        if restarted:
            self.seq_resets[source] += 1
        self._last[source] = _Last(msg.seq, msg.t_s)
        self.accepted[kind] += 1
        return Accepted(kind, msg, topic, ref.sysid, arrival_monotonic_s, offset_s)

    def _authenticate(self, kind: Kind, payload: bytes) -> tuple[str, str] | None:
        """None if ``payload`` carries the operator key's MAC, else (category, reason)."""
        signed = split_signed(payload)
        if signed is None:
            return "unsigned", "no MAC (operator input must be signed: bus.operator_key_file)"
        if self._operator_key is None:
            return "no operator key", ("refused: this companion has no operator key "
                                       "(bus.operator_key_file)")
        if not verify(signed[0], signed[1], self._operator_key):
            return "bad mac", "MAC does not match the operator key (forged or altered)"
        return None

    def stats(self) -> dict[str, Any]:
        """Counters as plain JSON-able data (for a log line or a run summary)."""
        return {
            "accepted": dict(self.accepted),
            "dropped": {f"{k}/{c}": n for (k, c), n in sorted(self.drops.items())},
            "last_drop": None if self.last_drop is None else self.last_drop.reason,
            "drift_warnings": dict(self.drift_warnings),
            "last_drift_s": {k: round(v, 3) for k, v in self.last_drift_s.items()},
            "seq_resets": dict(self.seq_resets),
        }
