"""A token bucket per publishing source, applied to what the broker hands a companion before
anything else is done with it (pure logic: times come in).

A source is what one broker credential can write (the shipped ACL): a vehicle's subtree
``<root>/vehicle/<sysid>/...`` (any topic below it counts to the same bucket, so a stolen
vehicle credential cannot multiply its buckets with made-up topics), the target track, the
operator's cmd and obstacles; anything else shares one ``other`` bucket. At most 254 + 4
buckets, whatever arrives. A flood from one source then costs the receiver a dictionary
lookup per message and leaves the others' messages (and the guidance loop) alone.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable

from companion.bus.topics import Topics

REPORT_EVERY_S = 10.0
"""Wall seconds between two reports of the same source being limited (the first at once)."""


class SourceLimiter:
    """``admit(topic, now_s)``: True while the topic's source is within ``rate_hz`` (mission
    messages per second; wall rate ``rate_hz * time_scale``) with a burst of ``burst``."""

    def __init__(self, topics: Topics, rate_hz: float, *, burst: float | None = None,
                 time_scale: float = 1.0,
                 on_limited: Callable[[str, int], None] | None = None,
                 on_drop: Callable[[str], None] | None = None) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate must be finite and > 0 Hz, got {rate_hz}")
        self.root = topics.root + "/"
        self.rate_per_wall_s = rate_hz * time_scale
        self.burst = float(burst if burst is not None else max(rate_hz, 1.0))
        self.on_limited = on_limited
        """Called with (source, drops since the last report) at most every REPORT_EVERY_S."""
        self.on_drop = on_drop
        """Called with the source of every message refused."""
        self.limited: Counter[str] = Counter()
        self._buckets: dict[str, list[float]] = {}     # source -> [tokens, last wall s]
        self._reported: dict[str, tuple[float, int]] = {}  # source -> (when, count then)

    def source_of(self, topic: str) -> str:
        rest = topic[len(self.root):] if topic.startswith(self.root) else None
        if rest is None:
            return "other"
        if rest in ("cmd", "obstacles", "target/track"):
            return rest
        if rest.startswith("vehicle/"):
            text = rest[8:].split("/", 1)[0]
            if (text.isascii() and text.isdigit() and text[0] != "0" and len(text) <= 3
                    and 1 <= int(text) <= 254):
                return f"vehicle/{text}"
        return "other"

    def admit(self, topic: str, now_s: float) -> bool:
        source = self.source_of(topic)
        bucket = self._buckets.get(source)
        if bucket is None:
            bucket = self._buckets[source] = [self.burst, now_s]
        tokens = min(self.burst, bucket[0] + (now_s - bucket[1]) * self.rate_per_wall_s)
        bucket[1] = now_s
        if tokens >= 1.0:
            bucket[0] = tokens - 1.0
            return True
        bucket[0] = tokens
        self.limited[source] += 1
        if self.on_drop is not None:
            self.on_drop(source)
        last = self._reported.get(source)
        if last is None or now_s - last[0] >= REPORT_EVERY_S:
            count = self.limited[source]
            self._reported[source] = (now_s, count)
            if self.on_limited is not None:
                self.on_limited(source, count - (0 if last is None else last[1]))
        return False
