"""The bus's part in the lockstep step rule (companion/bus/lockstep_gate.py), on its own: which
step each message is handed over in, whose barriers a step start waits for, and that a step
without traffic costs no barrier. (Whole distributed runs through a real broker:
tests/test_distributed.py.)"""

from __future__ import annotations

from typing import Any

from companion.bus.lockstep_gate import BusGate

ROOT = "swarm/fleet"
OWN = f"{ROOT}/vehicle/1/lockstep"
X = f"{ROOT}/vehicle/2/lockstep"
Y = f"{ROOT}/vehicle/3/lockstep"


class Harness:
    def __init__(self) -> None:
        self.up = True
        self.connecting = False
        self.published: list[tuple[str, bytes]] = []
        self.released: list[str] = []
        self.gate = BusGate(OWN, connected=lambda: self.up, connecting=lambda: self.connecting,
                            publish=lambda t, p: self.published.append((t, p)),
                            release=lambda t, p: self.released.append(f"{t}={p.decode()}"))

    def start(self, step: int, **info: Any) -> None:
        self.released.clear()
        self.gate.step_started(step, {"bus": [OWN, X, Y], **info})

    def msg(self, topic: str, payload: str) -> None:
        assert self.gate.take(f"{ROOT}/{topic}", payload.encode())


def test_a_member_s_messages_are_handed_over_at_the_step_after_the_one_they_were_sent_in() -> None:
    h = Harness()
    h.start(0)
    h.gate.ready(0)  # (up from step 0)
    h.msg("vehicle/2/state", "a0")
    h.gate.take(X, b"0")  # X's barrier of step 0
    h.msg("vehicle/2/state", "a1")  # X is in step 1 already: this is step 1's
    h.msg("vehicle/3/state", "b0")  # Y's, its barrier not here yet
    h.msg("operator/cmd", "op")  # from outside the run: at the next step's start
    h.start(1)
    assert h.released == [f"{ROOT}/operator/cmd=op", f"{ROOT}/vehicle/2/state=a0"]
    h.gate.take(Y, b"0")
    h.gate.take(X, b"1")
    h.start(2)
    assert h.released == [f"{ROOT}/vehicle/2/state=a1", f"{ROOT}/vehicle/3/state=b0"]


def test_released_messages_are_sorted_by_topic_each_topic_in_arrival_order() -> None:
    h = Harness()
    h.start(0)
    for topic, payload in (("vehicle/3/status", "s"), ("vehicle/2/state", "1"),
                           ("vehicle/3/state", "t"), ("vehicle/2/state", "2")):
        h.msg(topic, payload)
    h.gate.take(X, b"0")
    h.gate.take(Y, b"0")
    h.start(1)
    assert h.released == [f"{ROOT}/vehicle/2/state=1", f"{ROOT}/vehicle/2/state=2",
                          f"{ROOT}/vehicle/3/state=t", f"{ROOT}/vehicle/3/status=s"]


def test_a_step_waits_for_the_barriers_of_those_that_published_and_only_theirs() -> None:
    h = Harness()
    h.start(4)
    h.gate.ready(4)  # up since step 4
    h.start(5)
    assert h.gate.ready(5)
    info = {"bus": [OWN, X, Y], "bus_from": [OWN, X]}
    assert not h.gate.arrived(5, info)  # X published in step 5: its barrier first
    assert h.gate.waiting_for() == {"bus_barriers": [X]}
    h.gate.take(X, b"5")
    assert h.gate.arrived(5, info)  # (never for its own, nor for Y, which did not publish)
    # X gone from the list (down): nobody waits for it
    assert h.gate.arrived(6, {"bus": [OWN, Y], "bus_from": [X]})
    # this client down: nothing to wait for
    h.up = False
    assert h.gate.arrived(6, {"bus_from": [X, Y]})


def test_a_client_that_came_up_in_the_step_does_not_wait_for_its_barriers() -> None:
    h = Harness()
    h.start(7)
    h.gate.ready(7)  # up in step 7: the others' barriers of 7 may have gone before our SUBSCRIBE
    assert h.gate.arrived(7, {"bus_from": [X]})
    h.start(8)
    h.gate.ready(8)
    assert not h.gate.arrived(8, {"bus_from": [X]})


def test_a_barrier_only_after_a_step_that_published_and_never_while_connecting() -> None:
    h = Harness()
    h.start(0)
    assert h.gate.ready(0) and h.published == []  # nothing published: no barrier
    h.start(1)
    h.gate.published(f"{ROOT}/vehicle/1/state")
    assert not h.gate.ready(1)  # publishes the barrier, then once more round the loop
    assert h.published == [(OWN, b"1")] and h.gate.sent_barrier(1)
    assert h.gate.ready(1) and h.published == [(OWN, b"1")]
    h.start(2)
    assert h.gate.ready(2) and not h.gate.sent_barrier(2)
    h.connecting = True
    assert not h.gate.ready(2)


def test_a_lost_connection_hands_over_everything_held() -> None:
    h = Harness()
    h.start(0)
    h.gate.ready(0)
    h.msg("vehicle/2/state", "open")  # no barrier will come over this connection
    h.up = False
    h.start(1)
    assert h.released == [f"{ROOT}/vehicle/2/state=open"]


def test_after_detach_everything_passes() -> None:
    h = Harness()
    h.start(0)
    h.msg("vehicle/2/state", "held")
    h.gate.detached()
    assert h.released == [f"{ROOT}/vehicle/2/state=held"]
    assert not h.gate.take(f"{ROOT}/vehicle/2/state", b"now")
