"""The MQTT bus in a lockstep run (companion/lockstep/): the next step sees exactly the
previous step's bus traffic, through the (real) broker, whatever the interleaving on the wire.

A member (a companion, the target publisher) that published anything in a step ends it by
publishing a barrier, the step number, on its own barrier topic (below the topics its ACL lets
it write, so a topic names its publisher), and says so in its report; a step without traffic
costs the bus nothing. The authority lists, with the next step's advance, the members that
published (``bus_from``). A receiver starts that step once it holds the barrier of each of
them: the broker forwards one client's messages in order, so by then it has all of their
step's messages. Each member's messages are kept in the order they came, cut into steps by its
barriers; at a step's start everything of earlier steps (and whatever came from outside the
run, an operator's command say) is handed to the client's queue, sorted by topic (each topic's
messages in arrival order). A member's messages after its last barrier belong to a step that
is not over and stay. While the client connects and subscribes the step does not end, so a
connection takes no virtual time; a receiver that is not connected, or came up in the step the
barriers belong to (they may have gone before its subscription), does not wait for them.
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Callable
from typing import Any

from companion.bus.topics import Topics

LOG = logging.getLogger(__name__)

BARRIER_LEVEL = "lockstep"
_SUFFIX = "/" + BARRIER_LEVEL


def barrier_topic(topics: Topics, sysid: int | None) -> str:
    """A member's barrier topic: below its vehicle (a companion) or the target's."""
    if sysid is not None:
        return f"{topics.vehicle(sysid)}/{BARRIER_LEVEL}"
    return f"{topics.root}/target/{BARRIER_LEVEL}"


def barrier_filters(topics: Topics) -> tuple[str, ...]:
    return (f"{topics.root}/vehicle/+/{BARRIER_LEVEL}", f"{topics.root}/target/{BARRIER_LEVEL}")


Held = tuple[str, bytes]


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
        self._step = -1
        self._members: set[str] = set()
        """Barrier topics of the members the authority lists as connected."""
        self._queues: dict[str, deque[Held | int]] = {}
        """Per member publisher (its barrier topic's prefix): messages and barrier steps."""
        self._barriers: dict[str, set[int]] = {}
        """Per member barrier topic: the steps of its barriers still queued."""
        self._outside: list[Held] = []
        self._data_k = -1
        """The step this client last published data in."""
        self._barrier_k = -1
        self._up_k: int | None = None
        """The step this client's connection came up in (None: down)."""
        self._missing: set[str] = set()
        self._passing = False

    # -- the client's side -------------------------------------------------------------------

    def published(self, topic: str) -> None:
        """The client hands ``topic`` to the broker now (before its barrier of this step)."""
        if topic != self.own_topic:
            self._data_k = self._step

    def take(self, topic: str, payload: bytes) -> bool:
        """An arrival: True if the gate keeps it (a barrier, or data for a later step)."""
        if self._passing:
            return False
        if topic.endswith(_SUFFIX):
            try:
                k = int(payload)
            except ValueError:
                return True
            self._barriers.setdefault(topic, set()).add(k)
            self._queues.setdefault(topic[:-len(_SUFFIX)], deque()).append(k)
            return True
        queue = self._publisher_queue(topic)
        if queue is None:
            self._outside.append((topic, payload))
        else:
            queue.append((topic, payload))
        return True

    def _publisher_queue(self, topic: str) -> deque[Held | int] | None:
        prefix = topic
        while "/" in prefix:
            prefix = prefix.rsplit("/", 1)[0]
            queue = self._queues.get(prefix)
            if queue is not None:
                return queue
            if prefix + _SUFFIX in self._members:
                return self._queues.setdefault(prefix, deque())
        return None

    # -- companion.lockstep.Gate -------------------------------------------------------------

    def arrived(self, previous_step: int, info: dict[str, Any]) -> bool:
        """Are the barriers of ``previous_step`` of every member that published in it here?"""
        self._missing = set()
        if (self._passing or not self._connected() or self._up_k is None
                or self._up_k >= previous_step):
            return True
        members = set(info["bus"]) if "bus" in info else self._members
        senders = (set(info.get("bus_from") or ()) & members) - {self.own_topic}
        self._missing = {b for b in senders
                         if previous_step not in self._barriers.get(b, ())}
        return not self._missing

    def step_started(self, step: int, info: dict[str, Any]) -> None:
        self._step = step
        bus = info.get("bus")
        if bus is not None:
            self._members = set(bus)
        self._missing = set()
        everything = not self._connected()  # (nothing more comes over a lost connection)
        out, self._outside = self._outside, []
        for prefix, queue in self._queues.items():
            # Up to its last barrier of an earlier step: the rest belongs to a step not over.
            # (a member gone from the list sends no more barriers: what it sent is whole)
            cut = len(queue)
            if not everything and prefix + _SUFFIX in self._members:
                cut = 0
                for i, item in enumerate(queue):
                    if isinstance(item, int):
                        if item >= step:
                            break
                        cut = i + 1
            barriers = self._barriers.get(prefix + _SUFFIX, set())
            for _ in range(cut):
                item = queue.popleft()
                if isinstance(item, int):
                    barriers.discard(item)
                else:
                    out.append(item)
        out.sort(key=lambda item: item[0])  # (stable: each topic keeps its order)
        for topic, payload in out:
            self._release(topic, payload)

    def ready(self, step: int) -> bool:
        if self._connecting():
            return False
        if not self._connected():
            self._up_k = None
            return True  # nothing of ours to deliver, nothing to wait for
        if self._up_k is None:
            self._up_k = step
        if self._data_k == step and self._barrier_k < step:
            # (a member that goes down after this reports it: receivers then stop waiting)
            self._barrier_k = step
            self._publish(self.own_topic, str(step).encode())
            return False  # (once more round the loop: the barrier goes out before the report)
        return True

    def sent_barrier(self, step: int) -> bool:
        return self._barrier_k == step

    def waiting_for(self) -> dict[str, Any]:
        if self._connecting():
            return {"bus": "connecting"}
        return {"bus_barriers": sorted(self._missing)} if self._missing else {}

    def report(self) -> dict[str, Any]:
        return {"id": self.own_topic, "up": self._connected()}

    def detached(self) -> None:
        self._passing = True
        out, self._outside = self._outside, []
        for queue in self._queues.values():
            out.extend(item for item in queue if not isinstance(item, int))
            queue.clear()
        for topic, payload in out:
            self._release(topic, payload)


def publish_barrier_task(publish: Callable[[str, bytes], Any]) -> Callable[[str, bytes], None]:
    """``publish`` (a coroutine function) as a fire-and-forget call for the gate."""
    tasks: set[asyncio.Task[Any]] = set()

    def start(topic: str, payload: bytes) -> None:
        task = asyncio.ensure_future(publish(topic, payload))
        tasks.add(task)
        task.add_done_callback(tasks.discard)
    return start
