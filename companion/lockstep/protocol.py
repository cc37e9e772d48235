"""The lockstep control protocol's vocabulary: the environment that names the authority, the
timing constants both ends share, control messages on the wire and addresses as keys, and the
Gate interface another channel implements to join the step rule (see companion.lockstep)."""

from __future__ import annotations

import marshal
from typing import Any, Protocol

from companion.errors import CompanionError

ENV_ADDRESS = "UAV_LOCKSTEP"
"""HOST:PORT of the time authority's control socket: set, the process runs in lockstep."""
ENV_NAME = "UAV_LOCKSTEP_NAME"
"""The process's name in the authority's reports (e.g. "stub-2 (uav2)")."""

WAIT_REPORT_WALL_S = 2.0
"""A receiver still missing datagrams after this long says which (the authority fails the run
naming the step and the process)."""
ORPHAN_WALL_S = 60.0
"""No word from the authority for this long (a ping unanswered): it is gone; exit."""
BLOCK_WALL_S = 1.0
TIMER_SLACK_S = 1e-6
"""A timer due this little before a step's end runs at the next step's start (mission-time
arithmetic on 1e9-sized wall seconds lands a timer meant for a step up to ~2e-7 s either side
of it)."""
CLOCK_RESOLUTION_S = 1e-9
"""The loop's clock resolution: asyncio runs a timer due within this of "now"."""
TIME_EPS_S = 1e-7
"""Virtual time is set this far past the time a step starts or a timer is due, never onto it:
code that computes "now" in mission time and finds its deadline a rounding error ahead would
otherwise wait for it again at the same virtual instant, forever (on the wall clock, time
passes meanwhile)."""

Address = tuple[str, int]


def encode(msg: dict[str, Any]) -> bytes:
    """A control message on the wire: marshal (both ends are this interpreter; 5x cheaper
    than JSON, and a step costs every participant two of them)."""
    return marshal.dumps(msg)


def decode(data: bytes) -> dict[str, Any]:
    msg = marshal.loads(data)
    if not isinstance(msg, dict):
        raise ValueError("not a control message")
    return msg


def addr_key(addr: Address) -> str:
    return f"{addr[0]}:{addr[1]}"


def pair_key(src: Address, dst: Address) -> str:
    return f"{addr_key(src)}>{addr_key(dst)}"



def parse_key(key: str) -> Address:
    host, _, port = key.rpartition(":")
    return host, int(port)



class LockstepError(CompanionError, RuntimeError):
    """The lockstep protocol cannot go on (the authority is gone, a bad control message)."""


class Gate(Protocol):
    """Another channel taking part in the step rule (see companion.lockstep)."""

    def arrived(self, previous_step: int, info: dict[str, Any]) -> bool:
        """May the step ``info`` announces start: is what this channel owes the process from
        ``previous_step`` here?"""

    def step_started(self, step: int, info: dict[str, Any]) -> None:
        """A new step began (``info``: the advance message); release what belongs to it."""

    def ready(self, step: int) -> bool:
        """May the process report step ``step`` done? (called when the loop is idle; it may
        start I/O, e.g. publish a barrier, and return False until that went out)."""

    def sent_barrier(self, step: int) -> bool:
        """Did this channel send something in ``step`` that others must wait for?"""

    def report(self) -> dict[str, Any]:
        """What the authority should know of this channel (the bus: its id, connected)."""

    def waiting_for(self) -> dict[str, Any]:
        """What the step waits for on this channel (for a stalled run's error)."""

    def detached(self) -> None:
        """The run ended lockstep: pass everything through from now."""

