"""Lockstep: this process's asyncio loop runs on virtual time, advanced one fixed step at a time
by a run's time authority (sim/fleet/lockstep.py), over the same real UDP sockets and messages as
a real-time run. A process joins when ``UAV_LOCKSTEP=HOST:PORT`` is set: its loop's ``time()``
and companion.clock then read virtual time, and every UDP datagram it sends or receives is
accounted for, so that a datagram sent in step k is delivered at the start of step k+1.

The parts: ``protocol`` (constants, the wire, Gate), ``loop`` (virtual time and the loop that
runs on it), ``participant`` (this process's side of the protocol); this module is the
process's entry (``run``, ``join_from_env``, ``current``) and exports the names others use.
The step rule and the control messages: docs/lockstep.md, "The step rule" and "The control
protocol"."""

from __future__ import annotations

import asyncio
import atexit
import logging
import os
from collections.abc import Coroutine
from typing import Any, TypeVar

from companion import clock
from companion.lockstep.loop import LockstepLoop, VirtualTime
from companion.lockstep.participant import Participant
from companion.lockstep.protocol import (
    ENV_ADDRESS,
    ENV_NAME,
    TIME_EPS_S,
    TIMER_SLACK_S,
    Address,
    Gate,
    LockstepError,
    addr_key,
    decode,
    encode,
)

__all__ = [
    "ENV_ADDRESS",
    "ENV_NAME",
    "TIMER_SLACK_S",
    "TIME_EPS_S",
    "Address",
    "Gate",
    "LockstepError",
    "Participant",
    "addr_key",
    "authority_from_env",
    "current",
    "decode",
    "encode",
    "join_from_env",
    "run",
]

T = TypeVar("T")

_current: Participant | None = None


def current() -> Participant | None:
    """This process's lockstep participant (None: real time)."""
    return _current


def authority_from_env() -> tuple[Address, str] | None:
    value = os.environ.get(ENV_ADDRESS)
    if not value:
        return None
    host, _, port = value.rpartition(":")
    try:
        address = (host or "127.0.0.1", int(port))
    except ValueError:
        raise LockstepError(f"{ENV_ADDRESS}={value!r} is not HOST:PORT") from None
    return address, os.environ.get(ENV_NAME) or f"pid-{os.getpid()}"


def join_from_env() -> Participant | None:
    """Join the run named by the environment (once per process; None: real time). Called
    first thing by the entry points, before any clock is made."""
    global _current  # noqa: PLW0603 (one participant per process)
    if _current is not None:
        return _current
    found = authority_from_env()
    if found is None:
        return None
    participant = Participant(*found)
    participant.join()
    atexit.register(participant.close)  # (a command that never runs a loop leaves too)
    clock.install_time_source(participant.time)
    _stamp_log_records(participant.time)
    _current = participant
    return participant


def _stamp_log_records(source: VirtualTime) -> None:
    """Log records carry virtual wall time too (the events log of a lockstep run)."""
    make = logging.getLogRecordFactory()

    def factory(*args: Any, **kwargs: Any) -> logging.LogRecord:
        record = make(*args, **kwargs)
        record.created = source.wall_s()
        record.msecs = (record.created - int(record.created)) * 1000.0
        return record
    logging.setLogRecordFactory(factory)


def run(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(main)``, in lockstep when the environment names an authority."""
    participant = join_from_env()
    if participant is None:
        return asyncio.run(main)
    loop = LockstepLoop(participant)
    try:
        asyncio.set_event_loop(loop)
        participant.attach(loop)
        return loop.run_until_complete(main)
    finally:
        try:
            participant.detach()
            _cancel_all(loop)
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            participant.close()
            asyncio.set_event_loop(None)
            loop.close()


def _cancel_all(loop: asyncio.AbstractEventLoop) -> None:
    tasks = [t for t in asyncio.all_tasks(loop) if not t.done()]
    for t in tasks:
        t.cancel()
    if tasks:
        loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))

