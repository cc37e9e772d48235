"""The MQTT bus in a lockstep run (companion/lockstep.py): a step ends only when every bus
member's traffic of that step has been delivered through the (real) broker.

Each member (a companion, the target publisher) ends its step by publishing a barrier, the
step number, on its own barrier topic (below the topics its ACL lets it write), after
everything else it published in the step; it reports the step done once it holds the barrier
of every other member the authority listed as connected. The broker forwards one client's
messages in order, so by then it has all of their step's messages. What arrives is held and
handed to the client's queue at the next step's start, sorted by topic (each topic's messages
in arrival order): the next step sees exactly the previous step's traffic, whatever the
interleaving on the wire. While the client connects and subscribes the step does not end either,
so a connection takes no virtual time.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

from companion.bus.topics import Topics

LOG = logging.getLogger(__name__)

BARRIER_LEVEL = "lockstep"


def barrier_topic(topics: Topics, sysid: int | None) -> str:
    """A member's barrier topic: below its vehicle (a companion) or the target's."""
    if sysid is not None:
        return f"{topics.vehicle(sysid)}/{BARRIER_LEVEL}"
    return f"{topics.root}/target/{BARRIER_LEVEL}"


def barrier_filters(topics: Topics) -> tuple[str, ...]:
    return (f"{topics.root}/vehicle/+/{BARRIER_LEVEL}", f"{topics.root}/target/{BARRIER_LEVEL}")


class BusGate:
    """One bus client's part in the step rule (a ``companion.lockstep.Gate``)."""

    def __init__(self, own_topic: str, *, connected: Callable[[], bool],
                 connecting: Callable[[], bool],
                 publish: Callable[[str, bytes], Any],
                 release: Callable[[str, bytes], None]) -> None:
        self.own_topic = own_topic
        self._connected = connected
        self._connecting = connecting
        self._publish = publish
        self._release = release
        self._held: list[tuple[str, bytes]] = []
        self._barriers: dict[int, set[str]] = {}
        self._members: set[str] = set()
        self._published_k = -1
        self._up_k: int | None = None
        """The step this client's connection came up in (None: down)."""
        self._passing = False

    def is_barrier(self, topic: str) -> bool:
        return topic.endswith("/" + BARRIER_LEVEL)

    def take(self, topic: str, payload: bytes) -> bool:
        """An arrival: True if the gate keeps it (a barrier, or data for the next step)."""
        if self.is_barrier(topic):
            try:
                k = int(payload)
            except ValueError:
                return True
            self._barriers.setdefault(k, set()).add(topic)
            return True
        if self._passing:
            return False
        self._held.append((topic, payload))
        return True

    # -- companion.lockstep.Gate -------------------------------------------------------------

    def step_started(self, step: int, info: dict[str, Any]) -> None:
        bus = info.get("bus")
        if bus is not None:
            self._members = set(bus)
        held, self._held = self._held, []
        held.sort(key=lambda item: item[0])  # (stable: each topic keeps its order)
        for topic, payload in held:
            self._release(topic, payload)
        for k in [k for k in self._barriers if k < step]:
            del self._barriers[k]

    def ready(self, step: int) -> bool:
        if self._connecting():
            return False
        if not self._connected():
            self._up_k = None
            return True  # nothing of ours to deliver, nothing to wait for
        if self._up_k is None:
            self._up_k = step
        if self._published_k < step:
            self._published_k = step
            self._publish(self.own_topic, str(step).encode())
            return False
        if step == self._up_k:
            # (Re)connected in this step: the others' barriers of it may have gone before our
            # subscription did (they do not wait for ours until the authority lists us).
            return True
        waiting = self._members - {self.own_topic} - self._barriers.get(step, set())
        return not waiting

    def waiting_for(self) -> dict[str, Any]:
        if self._connecting():
            return {"bus": "connecting"}
        missing = self._members - {self.own_topic} - self._barriers.get(self._published_k, set())
        return {"bus_barriers": sorted(missing)} if missing and self._connected() else {}

    def report(self) -> dict[str, Any]:
        return {"id": self.own_topic, "up": self._connected()}

    def detached(self) -> None:
        self._passing = True
        held, self._held = self._held, []
        for topic, payload in held:
            self._release(topic, payload)


def publish_barrier_task(publish: Callable[[str, bytes], Any]) -> Callable[[str, bytes], None]:
    """``publish`` (a coroutine function) as a fire-and-forget call for the gate."""
    tasks: set[asyncio.Task[Any]] = set()

    def start(topic: str, payload: bytes) -> None:
        task = asyncio.ensure_future(publish(topic, payload))
        tasks.add(task)
        task.add_done_callback(tasks.discard)
    return start
