"""Wall-clock jitter an accelerated run must ride through, and the mission-time timeouts
widened to cover it (the stubs', the companions' and the bus's watchdogs)."""

from __future__ import annotations

WALL_JITTER_ALLOWANCE_S = 0.3
"""Wall-clock hiccups an accelerated run must ride through. This 2-core VM stalls every
process for 30-190 ms a few times a minute even when idle (a sleep of 2 ms measured); at time
scale K that is K times as long in mission time, so the run's mission-time timeouts are
widened to cover this much wall time (at K = 1 the defaults already do)."""


def widened_s(default_mission_s: float, time_scale: float,
              allowance_wall_s: float = WALL_JITTER_ALLOWANCE_S) -> float:
    """A mission-time timeout that still covers ``allowance_wall_s`` of wall-clock jitter."""
    return max(default_mission_s, allowance_wall_s * time_scale)
