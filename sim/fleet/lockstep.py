"""The time authority of a lockstep run: advances every participant (stubs, proxies, companions,
the target publisher) through fixed steps of virtual time together; the participants' side and
the step rule are in companion/lockstep/.

Steps are ``step_mission_s`` of mission time apart on a fixed grid; a step where nothing is due
anywhere and nothing is in flight is skipped (time jumps to the next grid step where some
participant has a timer), so a run is as fast as its work allows and identical every time.
A step that does not end within ``stall_wall_s`` wall seconds (a process hung or crashed, a
datagram lost on the way) fails the run, naming the step and the processes.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

from companion.lockstep import (
    ENV_ADDRESS,
    ENV_NAME,
    TIMER_SLACK_S,
    Address,
    addr_key,
    decode,
    encode,
)
from sim.fleet.processes import ProcessFailedError

log = logging.getLogger(__name__)

VIRTUAL_ORIGIN_S = 100_000.0
"""Virtual monotonic time at step 0 (a machine up for a day, as a real monotonic clock reads:
code that starts its "last done" stamps at 0 behaves as on a real machine)."""
LOCKSTEP_EPOCH_UTC = 1_767_225_600.0
"""The mission epoch of a lockstep run (2026-01-01T00:00:00Z): virtual wall time is the same in
every run, so are the logs that carry it."""
STEP_MISSION_S = 0.025
"""The default step, and so the link latency of a lockstep run (a datagram sent in a step
arrives at the next one's start, 0-25 ms later; timers run at their own times within a step):
half the companion's 20 Hz tick period. The latency shapes the guidance: with 50 ms steps the
mixed fleet's phase gaps ended 73.6-110.4 degrees (fail, tolerance 20), with 25 ms 74.4-108.7,
real-time runs 74.5-107.7. A step costs every participant a wake-up and a report whatever its
length (the 600 s paper run: 24.9 s wall with 50 ms steps, 35.5 s with 20 ms; 34.6 s with
25 ms in scripts/bench_lockstep.py)."""
STALL_WALL_S = 10.0
JOIN_WALL_S = 60.0


class LockstepStallError(ProcessFailedError):
    """A step did not end in time, or a participant exited while the run needed it."""


@dataclass
class Member:
    name: str
    addr: Address
    pid: int
    done_k: int = -1
    next_s: float | None = None
    socks: dict[str, int] = field(default_factory=dict)
    """Its sockets (host:port) and the step each was opened in."""
    socks_version_sent: int = -1
    expect: dict[str, int] = field(default_factory=dict)
    sent: dict[str, int] = field(default_factory=dict)
    """Datagrams it sent in this step, per source>destination."""
    waiting: dict[str, int] | None = None
    bus: dict[str, Any] | None = None
    bus_pub: bool = False
    """It published on the bus in this step (and a barrier after it)."""
    joined_k: int = -1


class Authority(asyncio.DatagramProtocol):
    """One run's virtual time. ``await open()``, give each child ``env_for(name)``, then
    ``await run_until(mission_s)``; ``pause_at``/``release`` hold the run at a mission time
    for an action between steps; ``detach_all`` before the children are ended."""

    def __init__(self, *, epoch_utc: float, time_scale: float, wall_at_start_s: float,
                 step_mission_s: float = STEP_MISSION_S, stall_wall_s: float = STALL_WALL_S,
                 host: str = "127.0.0.1") -> None:
        if not (math.isfinite(step_mission_s) and step_mission_s > 0):
            raise ValueError(f"lockstep step must be > 0 s, got {step_mission_s}")
        self.epoch_utc = epoch_utc
        self.time_scale = time_scale
        self.step_mission_s = step_mission_s
        self.step_s = step_mission_s / time_scale  # virtual (wall) seconds
        self.stall_wall_s = stall_wall_s
        self.host = host
        self.k = 0
        self.t_s = VIRTUAL_ORIGIN_S
        self.wall_offset_s = wall_at_start_s - VIRTUAL_ORIGIN_S
        # Mission time from the step index, never from the 1e9-sized wall seconds (whose last
        # bit is 2e-7 s): exact enough for "has the run reached t" comparisons.
        self._mission_at_start_s = (wall_at_start_s - epoch_utc) * time_scale
        self.members: dict[Address, Member] = {}
        self.expected: set[str] = set()
        """Processes started whose hello has not come yet: no step before they joined."""
        self.steps_run = 0
        self.alive: Callable[[str], bool] | None = None
        """The launcher's word whether a process still runs (a dead one fails the run)."""
        self._transport: asyncio.DatagramTransport | None = None
        self._socks_version = 0
        self._pause_s: float | None = None
        self._waiters: list[tuple[float, asyncio.Future[None]]] = []
        self._failure: BaseException | None = None
        self._step_wall_s = time.monotonic()
        self._watch: asyncio.Task[None] | None = None
        self.address: Address | None = None

    # -- set-up ------------------------------------------------------------------------------

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=(self.host, 0))
        self._watch = asyncio.create_task(self._watchdog(), name="lockstep-watchdog")

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = cast(asyncio.DatagramTransport, transport)
        name = self._transport.get_extra_info("sockname")
        self.address = (str(name[0]), int(name[1]))

    def env_for(self, name: str) -> dict[str, str]:
        """The environment entries that make a child ``name`` a participant; the authority
        waits for its hello before the next step."""
        assert self.address is not None, "open() first"
        self.expected.add(name)
        return {ENV_ADDRESS: addr_key(self.address), ENV_NAME: name}

    def leave(self, name: str, *, mute: bool = False) -> None:
        """``name`` is ended on purpose (or never started): the run goes on without it.
        ``mute``: it is gone at this step (a vehicle lost, a crash), so nothing it sends while
        it shuts down on real time is delivered, which would land at a step that depends on
        the wall clock."""
        self.expected.discard(name)
        for addr, m in list(self.members.items()):
            if m.name == name:
                self._send(m, {"op": "detach", "mute": True} if mute else {"op": "detach"})
                del self.members[addr]
                self._socks_version += 1
        self._maybe_advance()

    def has_member(self, name: str) -> bool:
        """``name`` has joined and not left (a participant that ends says so at a step)."""
        return any(m.name == name for m in self.members.values()) or name in self.expected

    def mission_time_s(self) -> float:
        return self._mission_at_start_s + self.k * self.step_mission_s

    def _step_of_mission(self, mission_s: float) -> int:
        """The first step at or after mission time ``mission_s``."""
        return max(0, math.ceil((mission_s - self._mission_at_start_s) / self.step_mission_s
                                - 1e-6))

    # -- driving -----------------------------------------------------------------------------

    async def run_until(self, mission_s: float) -> None:
        """Step until mission time ``mission_s`` (raises LockstepStallError)."""
        await self.wait_mission(mission_s)

    async def wait_mission(self, mission_s: float) -> None:
        """Until the run has stepped to ``mission_s`` (the runner drives it)."""
        self._raise_failure()
        if self.mission_time_s() >= mission_s - 1e-9:
            return
        future: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiters.append((mission_s, future))
        self._maybe_advance()
        await future

    async def pause_at(self, mission_s: float) -> None:
        """Hold the run at the first step at or after ``mission_s`` (returns once it is
        there) until ``release``: the caller acts between two steps."""
        self._pause_s = mission_s
        self._maybe_advance()
        await self.wait_mission(mission_s)

    def release(self) -> None:
        self._pause_s = None
        self._maybe_advance()

    def detach_all(self) -> None:
        """Every participant runs on real time from now (the run is ending)."""
        for m in self.members.values():
            self._send(m, {"op": "detach"})

    def detach(self, name: str) -> None:
        """One participant runs on real time from now (it is being stopped on purpose)."""
        for m in list(self.members.values()):
            if m.name == name:
                self._send(m, {"op": "detach"})

    def close(self) -> None:
        self.detach_all()
        if self._watch is not None:
            self._watch.cancel()
        if self._transport is not None:
            self._transport.close()

    # -- the protocol ------------------------------------------------------------------------

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        source = (str(addr[0]), int(addr[1]))
        try:
            msg = decode(data)
            op = msg["op"]
        except (ValueError, EOFError, KeyError, TypeError):
            log.error("lockstep: bad control message from %s: %r", source, data[:80])
            return
        member = self.members.get(source)
        if op == "hello":
            name = str(msg.get("name"))
            self.expected.discard(name)
            member = Member(name, source, int(msg.get("pid", 0)), joined_k=self.k)
            self.members[source] = member
            self._socks_version += 1
            self._send(member, self._advance_msg(member, welcome=True))
            return
        if member is None:
            if op == "ping":
                self._send_to(source, {"op": "pong"})
            return
        if op == "done":
            self._on_done(member, msg)
        elif op == "waiting":
            member.waiting = msg.get("missing")
        elif op == "ping":
            self._send(member, {"op": "pong"})
        elif op == "bye":
            del self.members[source]
            self._socks_version += 1
            self._maybe_advance()

    def _on_done(self, member: Member, msg: dict[str, Any]) -> None:
        k = int(msg["k"])
        if k != self.k:
            self._fail(f"lockstep: {member.name} reported step {k} at step {self.k}")
            return
        socks = msg.get("socks")
        if socks is not None:
            member.socks = {str(a): int(s) for a, s in socks}
            self._socks_version += 1
        for pair, n in (msg.get("sent") or {}).items():
            member.sent[pair] = member.sent.get(pair, 0) + int(n)
        member.next_s = msg.get("next")
        member.bus_pub = bool(msg.get("bus_pub"))
        bus = msg.get("bus")
        if bus != member.bus:
            member.bus = bus
            self._socks_version += 1  # (the members list goes out with the sockets)
        member.done_k = k
        member.waiting = None
        self._maybe_advance()

    def _owners(self) -> dict[str, tuple[Member, int]]:
        return {sock: (m, step) for m in self.members.values() for sock, step in m.socks.items()}

    def _settle_expectations(self) -> None:
        """Every member reported: tell each receiver what to wait for."""
        owner = self._owners()
        for m in self.members.values():
            for pair, n in m.sent.items():
                found = owner.get(pair.split(">", 1)[1])
                # (nobody's, opened in this very step or its owner joined in it: a send may
                # have gone before the bind)
                if found is None or found[1] >= self.k or found[0].joined_k >= self.k:
                    continue
                found[0].expect[pair] = found[0].expect.get(pair, 0) + n
            m.sent = {}

    def _maybe_advance(self) -> None:
        while self._advance_once() and not self.members:
            pass  # nobody left to wait for: straight on to the horizon

    def _advance_once(self) -> bool:
        if self._failure is not None or self.expected:
            return False
        members = list(self.members.values())
        if any(m.done_k != self.k for m in members):
            return False
        mission = self.mission_time_s()
        for target, future in list(self._waiters):
            if mission >= target - 1e-9:
                self._waiters.remove((target, future))
                if not future.done():
                    future.set_result(None)
        if not self._waiters:
            return False  # nobody drives the run (between run_until calls)
        horizon = min(target for target, _ in self._waiters)
        if self._pause_s is not None:
            if mission >= self._pause_s - 1e-9:
                return False  # held for an action between steps
            horizon = min(horizon, self._pause_s)
        self._settle_expectations()
        bus_from = sorted(str(m.bus["id"]) for m in members if m.bus_pub and m.bus is not None)
        in_flight = bool(bus_from) or any(m.expect for m in members)
        k_horizon = max(self.k + 1, self._step_of_mission(horizon))
        k_next = self.k + 1
        if not in_flight:
            deadlines = [m.next_s for m in members if m.next_s is not None]
            k_next = max(k_next, self._step_at(min(deadlines)) if deadlines else k_horizon)
        k_next = min(k_next, k_horizon)
        self.k = k_next
        self.t_s = VIRTUAL_ORIGIN_S + k_next * self.step_s
        self.steps_run += 1
        self._step_wall_s = time.monotonic()
        for m in members:
            msg = self._advance_msg(m)
            if bus_from:
                msg["bus_from"] = bus_from
            self._send(m, msg)
            m.expect = {}
            m.bus_pub = False
        return True

    def _step_at(self, t_s: float) -> int:
        """The grid step virtual time ``t_s`` falls in (a timer runs at its own time within
        its step)."""
        return max(0, math.floor((t_s + TIMER_SLACK_S - VIRTUAL_ORIGIN_S) / self.step_s))

    def _advance_msg(self, member: Member, welcome: bool = False) -> dict[str, Any]:
        msg: dict[str, Any] = {"op": "advance", "k": self.k, "t": self.t_s,
                               "end": VIRTUAL_ORIGIN_S + (self.k + 1) * self.step_s}
        if member.expect:
            msg["expect"] = member.expect
        if member.socks_version_sent != self._socks_version:
            member.socks_version_sent = self._socks_version
            msg["socks"] = sorted(s for m in self.members.values() for s in m.socks)
            msg["bus"] = sorted(str(m.bus["id"]) for m in self.members.values()
                                if m.bus is not None and m.bus.get("up"))
        if welcome:
            msg["wall_offset_s"] = self.wall_offset_s
        return msg

    def _send(self, member: Member, msg: dict[str, Any]) -> None:
        self._send_to(member.addr, msg)

    def _send_to(self, addr: Address, msg: dict[str, Any]) -> None:
        if self._transport is not None:
            self._transport.sendto(encode(msg), addr)

    # -- failure -----------------------------------------------------------------------------

    def _fail(self, text: str) -> None:
        if self._failure is None:
            self._failure = LockstepStallError(text)
            log.error("%s", text)
        for _, future in self._waiters:
            if not future.done():
                future.set_exception(self._failure)
        self._waiters.clear()

    def _raise_failure(self) -> None:
        if self._failure is not None:
            raise self._failure

    def describe_stall(self) -> str:
        late = [m for m in self.members.values() if m.done_k != self.k]
        parts = []
        for m in late:
            what = f"{m.name} (pid {m.pid})"
            if m.waiting:
                what += f" waiting for {m.waiting}"
            parts.append(what)
        parts.extend(f"{name} (never joined)" for name in sorted(self.expected))
        return (f"lockstep step {self.k} (mission {self.mission_time_s():.2f} s) did not end "
                f"within {self.stall_wall_s:.0f} wall s: " + ("; ".join(parts) or "?"))

    async def _watchdog(self) -> None:
        while True:
            await asyncio.sleep(0.25)
            held = self._pause_s is not None and \
                self.mission_time_s() >= self._pause_s - 1e-9
            if self._failure is not None or not self._waiters or held:
                self._step_wall_s = time.monotonic()
                continue
            if self.alive is not None:
                dead = [m.name for m in self.members.values() if not self.alive(m.name)]
                dead += [n for n in self.expected if not self.alive(n)]
                if dead:
                    self._fail(f"lockstep step {self.k} (mission "
                               f"{self.mission_time_s():.2f} s): {', '.join(sorted(dead))} "
                               "exited")
                    continue
            # (a process starting up is given the launcher's ready time, not a step's)
            limit = self.stall_wall_s if not self.expected else JOIN_WALL_S
            if time.monotonic() - self._step_wall_s > limit:
                self._fail(self.describe_stall())
