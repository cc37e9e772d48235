"""Reconnect backoff: exponential, capped, with a deterministic jitter (a leaf module).

Both reconnecting links use it: the MAVLink stream links (companion.mavlink.stream) and the MQTT
bus client (companion.bus.client), each with its own min/max constants. The jitter spreads the
reconnects of a fleet whose links all lost the same peer at the same instant; it comes from a
``random.Random`` seeded from the link's own identity (its URL, its client id), never from the
global generator, so a lockstep run reconnects the same way every time it is replayed.
"""

from __future__ import annotations

import math
import random

DEFAULT_FACTOR = 2.0
"""Growth of the base delay per failed attempt."""
DEFAULT_JITTER = 0.25
"""Fraction of the base delay the jitter may take off: a delay is in [(1 - j) * base, base],
so it never exceeds the cap nor what the un-jittered backoff would have waited."""


class Backoff:
    """Delays between reconnect attempts: ``next_delay_s()`` before each attempt, ``reset()``
    once a connection holds. The base delay starts at ``min_s`` and is multiplied by ``factor``
    after every delay handed out, up to ``max_s``."""

    def __init__(self, min_s: float, max_s: float, *, seed: str | int | bytes,
                 factor: float = DEFAULT_FACTOR, jitter: float = DEFAULT_JITTER) -> None:
        if not (math.isfinite(min_s) and math.isfinite(max_s) and 0 < min_s <= max_s):
            raise ValueError(f"need 0 < min_s <= max_s, got {min_s}, {max_s}")
        if not (math.isfinite(factor) and factor >= 1.0):
            raise ValueError(f"factor must be >= 1, got {factor}")
        if not 0.0 <= jitter < 1.0:
            raise ValueError(f"jitter must be in [0, 1), got {jitter}")
        self.min_s = min_s
        self.max_s = max_s
        self.factor = factor
        self.jitter = jitter
        self._rng = random.Random(seed)  # this link's own stream: see the module docstring
        self._base_s = min_s

    @property
    def base_s(self) -> float:
        """The un-jittered delay the next ``next_delay_s()`` starts from."""
        return self._base_s

    def next_delay_s(self) -> float:
        """The delay to wait before the next attempt; grows the base for the one after."""
        base = self._base_s
        self._base_s = min(base * self.factor, self.max_s)
        return base * (1.0 - self.jitter * self._rng.random())

    def reset(self) -> None:
        """Back to ``min_s`` (a connection held). The jitter stream continues, not restarts."""
        self._base_s = self.min_s
