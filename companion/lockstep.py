"""Lockstep: this process's asyncio loop runs on virtual time, advanced one fixed step at a time
by a run's time authority (sim/lockstep.py), over the same real UDP sockets and messages as a
real-time run. PX4 SITL does the same with its simulator; here the authority is the launcher.

A process joins when ``UAV_LOCKSTEP=HOST:PORT`` (the authority's control socket) is set: its
loop's ``time()`` and the project's time source (companion.clock) read virtual time, and every
UDP datagram it sends or receives is accounted for. The rule that makes a run deterministic:

* a datagram sent during step k is delivered at the start of step k+1 (one step of link
  latency), in a fixed order (this process's sockets in the order they were opened, then the
  sources in address order, each source's datagrams in the order sent); then the timers due by
  the new time run;
* a step ends when every process is idle (nothing ready, no executor job, no gate holding) and
  has reported what it sent; the authority then tells each receiver how many datagrams to expect
  from each participating source, and the receiver waits for exactly those before it delivers.

Gates (``Participant.add_gate``) let another channel join the rule: a bus member that
published in a step sends a barrier after it, and the next step starts at a receiver once the
barriers of everyone who published have come through the broker
(companion/bus/lockstep_gate.py).

Control messages are one marshalled dict per datagram on loopback:
``hello`` (P->A), ``advance`` (A->P: step, virtual time, expected counts, participants'
sockets and bus members when they changed, who published on the bus last step), ``done`` (P->A:
step, datagrams sent per source>destination, sockets, next timer, whether it published),
``waiting`` (P->A: what a receiver still waits for), ``detach`` (A->P: run freely on real
time from now, the run is ending), ``ping``/``pong``, ``bye``.
"""

from __future__ import annotations

import asyncio
import atexit
import logging
import marshal
import math
import os
import selectors
import socket
import sys
import time
from collections import deque
from collections.abc import Callable, Coroutine
from typing import Any, Protocol, TypeVar

from companion import clock

log = logging.getLogger(__name__)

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
T = TypeVar("T")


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


class LockstepError(RuntimeError):
    """The lockstep protocol cannot go on (the authority is gone, a bad control message)."""


class Gate(Protocol):
    """Another channel taking part in the step rule (see the module docstring)."""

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


class VirtualTime:
    """The process's time source in lockstep: the authority's virtual monotonic time, and wall
    time at a fixed offset from it; after ``detach`` both run on from there in real time."""

    def __init__(self) -> None:
        self.now_s = 0.0
        self.wall_offset_s = time.time() - self.now_s
        self._free_since: tuple[float, float] | None = None

    def monotonic_s(self) -> float:
        if self._free_since is not None:
            virtual_at, real_at = self._free_since
            return virtual_at + (time.monotonic() - real_at)
        return self.now_s

    def wall_s(self) -> float:
        return self.wall_offset_s + self.monotonic_s()

    def detach(self) -> None:
        if self._free_since is None:
            self._free_since = (self.now_s, time.monotonic())


class _DatagramProxy(asyncio.DatagramProtocol):
    """Sits between a datagram transport and its protocol: buffers what arrives until the
    authority says the step it belongs to is over."""

    def __init__(self, runtime: Participant, inner: asyncio.BaseProtocol) -> None:
        self.runtime = runtime
        self.inner = inner
        self.local: Address | None = None
        self.fifos: dict[Address, deque[bytes]] = {}
        # (-1 in a join step: nobody sends in one, so datagrams to it are counted from the
        # next step on like any other socket's)
        self.opened_step = -1 if runtime.joining else runtime.step

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        name = transport.get_extra_info("sockname")
        if isinstance(name, tuple) and len(name) >= 2:
            self.local = (str(name[0]), int(name[1]))
            self.runtime.socket_opened(self)
        self.inner.connection_made(transport)

    def sent(self, addr: Any) -> None:
        if self.local is not None and isinstance(addr, tuple) and len(addr) >= 2:
            self.runtime.count_sent(self.local, (str(addr[0]), int(addr[1])))

    def datagram_received(self, data: bytes, addr: Any) -> None:
        if self.runtime.detached:
            self._deliver(data, addr)
            return
        src = (str(addr[0]), int(addr[1]))
        fifo = self.fifos.get(src)
        if fifo is None:
            fifo = self.fifos[src] = deque()
        fifo.append(data)
        self.runtime.datagram_buffered()

    def _deliver(self, data: bytes, addr: Any) -> None:
        inner = self.inner
        assert isinstance(inner, asyncio.DatagramProtocol)
        inner.datagram_received(data, addr)

    def flush_all(self) -> None:
        for src, fifo in sorted(self.fifos.items()):
            while fifo:
                self._deliver(fifo.popleft(), src)

    def error_received(self, exc: Exception) -> None:
        inner = self.inner
        if isinstance(inner, asyncio.DatagramProtocol):
            inner.error_received(exc)

    def connection_lost(self, exc: Exception | None) -> None:
        self.runtime.socket_closed(self)
        self.inner.connection_lost(exc)


class _Selector(selectors.BaseSelector):
    """The loop's selector: when the loop would block (nothing ready), the process is idle for
    this step: report it, then wait for I/O only (virtual time moves by the authority alone)."""

    def __init__(self, runtime: Participant) -> None:
        self._inner = selectors.DefaultSelector()
        self._runtime = runtime
        self._quiet: selectors.DefaultSelector | None = None
        """The control socket and the loop's wake-up pipe only: what a process that has
        reported its step waits on. Data that arrives meanwhile stays in the kernel's buffers
        (no wake-up per datagram) and is read after the next advance, which also keeps a
        message sent in the next step from being taken for one of this step."""

    def quiet_on(self, fds: list[int]) -> None:
        self._quiet = selectors.DefaultSelector()
        for fd in fds:
            self._quiet.register(fd, selectors.EVENT_READ)

    def register(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._inner.register(fileobj, events, data)

    def unregister(self, fileobj: Any) -> selectors.SelectorKey:
        return self._inner.unregister(fileobj)

    def modify(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._inner.modify(fileobj, events, data)

    def get_key(self, fileobj: Any) -> selectors.SelectorKey:
        return self._inner.get_key(fileobj)

    def get_map(self) -> Any:
        return self._inner.get_map()

    def close(self) -> None:
        self._inner.close()
        if self._quiet is not None:
            self._quiet.close()

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        runtime = self._runtime
        if runtime.detached or timeout == 0:
            return self._inner.select(timeout)
        events = self._inner.select(0)
        if events:
            return events
        if runtime.idle() or runtime.work_queued():
            return []  # time moved to the next timer within the step, or a gate started work
        quiet = self._quiet if runtime.reported else None
        while True:
            if quiet is not None:
                ready = quiet.select(BLOCK_WALL_S)
                if ready:  # (only these: the advance is taken before any data)
                    return [(self._inner.get_key(key.fd), mask) for key, mask in ready]
            else:
                events = self._inner.select(BLOCK_WALL_S)
                if events:
                    return events
            if runtime.detached:
                return []
            runtime.blocked_a_while()


class LockstepLoop(asyncio.SelectorEventLoop):
    """An event loop on the participant's virtual time."""

    def __init__(self, runtime: Participant) -> None:
        super().__init__(_Selector(runtime))
        self._runtime = runtime
        self._clock_resolution = CLOCK_RESOLUTION_S  # (a timer in the future: time moves to it)

    def time(self) -> float:
        return self._runtime.time.monotonic_s()

    def _make_datagram_transport(self, sock: Any, protocol: Any, address: Any = None,
                                 waiter: Any = None, extra: Any = None) -> Any:
        proxy = _DatagramProxy(self._runtime, protocol)
        transport = super()._make_datagram_transport(  # type: ignore[misc]
            sock, proxy, address, waiter, extra)
        send = transport.sendto
        peer = address

        def sendto(data: bytes, addr: Any = None) -> None:
            # Counted on the transport itself: the protocol and whoever holds the transport
            # create_datagram_endpoint returned send through it.
            runtime = self._runtime
            if runtime.joining:
                # The step a process joins in is run by every joiner at once: a datagram sent
                # now may beat the receiver's bind or not. It goes at the next step's start,
                # when every participant has joined and bound.
                runtime.held_sends.append((send, proxy, data, addr if addr is not None else peer))
                return
            send(data, addr)
            proxy.sent(addr if addr is not None else peer)
        transport.sendto = sendto
        return transport

    def run_in_executor(  # type: ignore[override]
            self, executor: Any, func: Callable[..., T], *args: Any
                        ) -> asyncio.Future[T]:
        # An executor job (a blocking connect, a DNS lookup) takes no virtual time: the
        # process is not idle until it is done.
        future = super().run_in_executor(executor, func, *args)
        self._runtime.jobs += 1

        def finished(_: asyncio.Future[T]) -> None:
            self._runtime.jobs -= 1
        future.add_done_callback(finished)
        return future


class Participant:
    """This process's side of the lockstep protocol."""

    def __init__(self, authority: Address, name: str) -> None:
        self.authority = authority
        self.name = name
        self.time = VirtualTime()
        self.step = -1
        self.step_end_s = -math.inf
        """Virtual time the step ends at: timers before it run in it, at their own times."""
        self.detached = False
        self.jobs = 0
        self.joining = True
        """In the step this process joined in (its sends wait for the next step)."""
        self.held_sends: list[tuple[Any, _DatagramProxy, bytes, Any]] = []
        self.loop: LockstepLoop | None = None
        self._ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._ctl.bind((authority[0], 0))
        self._ctl.setblocking(False)
        self._proxies: list[_DatagramProxy] = []
        self._sent: dict[str, int] = {}
        self._pending: dict[str, Any] | None = None
        """An advance whose expected datagrams have not all arrived yet."""
        self._reported = True
        """Step ``self.step`` reported done (True until the first advance)."""
        self._participant_socks: set[str] = set()
        self._gates: list[Gate] = []
        self._socks_changed = True
        self._blocked_since: float | None = None
        self._pinged_at: float | None = None
        self._wait_reported = False

    # -- set-up ------------------------------------------------------------------------------

    def join(self) -> None:
        """Say hello and block until the welcome: nothing of this process may read the time
        before it knows the run's."""
        self._send({"op": "hello", "name": self.name, "pid": os.getpid()})
        self._ctl.setblocking(True)
        self._ctl.settimeout(ORPHAN_WALL_S)
        try:
            while True:
                data, _ = self._ctl.recvfrom(65536)
                msg = decode(data)
                if msg.get("op") == "advance":
                    break
        except TimeoutError:
            raise LockstepError(f"no welcome from the lockstep authority at "
                                f"{addr_key(self.authority)} within {ORPHAN_WALL_S:.0f} s"
                                ) from None
        finally:
            self._ctl.setblocking(False)
        self.time.wall_offset_s = float(msg["wall_offset_s"])
        self._advance(msg)

    def attach(self, loop: LockstepLoop) -> None:
        self.loop = loop
        loop.add_reader(self._ctl.fileno(), self._on_control)
        wake = getattr(loop, "_ssock", None)  # the loop's self-pipe (signals, threads)
        selector = loop._selector  # type: ignore[attr-defined]
        assert isinstance(selector, _Selector)
        selector.quiet_on([self._ctl.fileno()] + ([wake.fileno()] if wake is not None else []))

    def work_queued(self) -> bool:
        return bool(getattr(self.loop, "_ready", None))

    @property
    def reported(self) -> bool:
        """This step is reported done and no advance waits for datagrams."""
        return self._reported and self._pending is None

    def add_gate(self, gate: Gate) -> None:
        self._gates.append(gate)

    # -- accounting --------------------------------------------------------------------------

    def socket_opened(self, proxy: _DatagramProxy) -> None:
        self._proxies.append(proxy)
        self._socks_changed = True

    def socket_closed(self, proxy: _DatagramProxy) -> None:
        if proxy in self._proxies:
            self._proxies.remove(proxy)
            self._socks_changed = True

    def count_sent(self, src: Address, dst: Address) -> None:
        key = pair_key(src, dst)
        self._sent[key] = self._sent.get(key, 0) + 1

    def datagram_buffered(self) -> None:
        if self._pending is not None and self._may_start(self._pending):
            self._start_step(self._pending)

    # -- the step ----------------------------------------------------------------------------

    def _on_control(self) -> None:
        while True:
            try:
                data, _ = self._ctl.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            try:
                msg = decode(data)
                op = msg["op"]
            except (ValueError, EOFError, KeyError, TypeError):
                log.error("lockstep: bad control message %r", data[:80])
                continue
            self._pinged_at = None
            if op == "advance":
                self._advance(msg)
            elif op == "detach":
                self.detach()
            elif op == "ping":
                self._send({"op": "pong"})

    def _advance(self, msg: dict[str, Any]) -> None:
        socks = msg.get("socks")
        if socks is not None:
            self._participant_socks = set(socks)
        if self._may_start(msg):
            self._start_step(msg)
        else:
            self._pending = msg
            self._wait_reported = False

    def _may_start(self, msg: dict[str, Any]) -> bool:
        """Has everything the step owes this process arrived (datagrams, gates)?"""
        return not self._missing(msg) and all(g.arrived(self.step, msg) for g in self._gates)

    def _proxy_at(self, key: str) -> _DatagramProxy | None:
        for proxy in self._proxies:
            if proxy.local is not None and addr_key(proxy.local) == key:
                return proxy
        return None

    def _start_step(self, msg: dict[str, Any]) -> None:
        self._pending = None
        previous = self.step
        self.step = int(msg["k"])
        self.time.now_s = float(msg["t"]) + TIME_EPS_S
        self.step_end_s = float(msg["end"])
        if self.joining and previous >= 0:
            self._send_held(counted=True)
        self._reported = False
        self._blocked_since = None
        self._wait_reported = False
        expect: dict[str, int] = msg.get("expect") or {}
        members = self._participant_socks
        # Deliver before the step's timers run (they run when this callback returns).
        for proxy in list(self._proxies):
            local = addr_key(proxy.local) if proxy.local is not None else ""
            for src, fifo in sorted(proxy.fifos.items()):
                skey = addr_key(src)
                # (a socket opened during the last step: what reached it is delivered whole,
                # the authority expects nothing of it, since a send may have gone before it)
                if skey in members and proxy.opened_step < previous:
                    n = min(expect.get(f"{skey}>{local}", 0), len(fifo))
                else:
                    n = len(fifo)  # from outside the run (a GCS, an operator): at once
                for _ in range(n):
                    proxy._deliver(fifo.popleft(), src)
        for gate in self._gates:
            gate.step_started(self.step, msg)

    def idle(self) -> bool:
        """Nothing is ready in the loop. True: virtual time moved to the loop's next timer,
        within this step (run it); else the step is reported done once jobs and gates allow,
        and the loop waits for I/O."""
        if self._pending is not None and self._may_start(self._pending):
            self._start_step(self._pending)  # (a gate's wait ended: its connection went down)
            return True
        if self._reported or self._pending is not None or self.jobs:
            self._note_blocked()
            return False
        loop = self.loop
        next_deadline_s = None if loop is None else _next_timer(loop)
        if next_deadline_s is not None and next_deadline_s < self.time.now_s + CLOCK_RESOLUTION_S:
            # Due already (asyncio asked to wait a rounding error for it): run it at "now".
            # Moving time past it would make its time depend on whether the loop had other
            # work in that pass (then it is run at once): on how the datagrams and the step's
            # advance happened to arrive, which two runs do not share.
            return True
        if next_deadline_s is not None and next_deadline_s < self.step_end_s - TIMER_SLACK_S:
            self.time.now_s = max(self.time.now_s, next_deadline_s + TIME_EPS_S)
            return True
        for gate in self._gates:
            if not gate.ready(self.step):
                self._note_blocked()
                return False
        self._note_blocked()
        report: dict[str, Any] = {"op": "done", "k": self.step, "sent": self._sent,
                                  "next": next_deadline_s}
        for gate in self._gates:
            report["bus"] = gate.report()
            if gate.sent_barrier(self.step):
                report["bus_pub"] = True
        if self._socks_changed:
            report["socks"] = [[addr_key(p.local), p.opened_step] for p in self._proxies
                               if p.local is not None]
            self._socks_changed = False
        self._sent = {}
        self._reported = True
        self._send(report)
        return False

    def _note_blocked(self) -> None:
        if self._blocked_since is None:
            self._blocked_since = time.monotonic()

    def blocked_a_while(self) -> None:
        """The loop has waited BLOCK_WALL_S for I/O: say what for; find out whether the
        authority is still there."""
        now = time.monotonic()
        since = self._blocked_since if self._blocked_since is not None else now
        if not self.reported and not self._wait_reported and now - since > WAIT_REPORT_WALL_S:
            self._wait_reported = True
            what: dict[str, Any] = {}
            if self._pending is not None:
                what["datagrams"] = self._missing(self._pending)
            if self.jobs:
                what["executor_jobs"] = self.jobs
            for gate in self._gates:
                what.update(gate.waiting_for())
            self._send({"op": "waiting", "k": self.step, "missing": what})
        if now - since > ORPHAN_WALL_S / 2:
            if self._pinged_at is None:
                self._pinged_at = now
                self._send({"op": "ping"})
            elif now - self._pinged_at > ORPHAN_WALL_S / 2:
                sys.stderr.write(f"lockstep: the authority at {addr_key(self.authority)} "
                                 f"is gone (no answer for {ORPHAN_WALL_S:.0f} s): exiting\n")
                os._exit(3)

    def _missing(self, msg: dict[str, Any]) -> dict[str, int]:
        """Expected datagrams not here yet, per source>destination (a socket closed since
        has nothing to deliver)."""
        out = {}
        for key, n in (msg.get("expect") or {}).items():
            src, dst = key.split(">")
            proxy = self._proxy_at(dst)
            fifo = None if proxy is None else proxy.fifos.get(_parse(src))
            have = 0 if fifo is None else len(fifo)
            if proxy is not None and have < n:
                out[key] = n - have
        return out

    def detach(self) -> None:
        """Run freely on real time from now: deliver what is buffered, pass everything on."""
        if self.detached:
            return
        self.detached = True
        self.time.detach()
        self._send_held(counted=False)
        for proxy in list(self._proxies):
            proxy.flush_all()
        for gate in self._gates:
            gate.detached()

    def _send_held(self, *, counted: bool) -> None:
        """The sends of the join step, now (``counted``: for the authority, unless detached)."""
        self.joining = False
        held, self.held_sends = self.held_sends, []
        for send, proxy, data, addr in held:
            send(data, addr)
            if counted:
                proxy.sent(addr)

    def close(self) -> None:
        if self._ctl.fileno() < 0:
            return
        self._send({"op": "bye"})
        self._ctl.close()

    def _send(self, msg: dict[str, Any]) -> None:
        try:
            self._ctl.sendto(encode(msg), self.authority)
        except OSError as exc:
            log.warning("lockstep: cannot reach the authority: %s", exc)


def _parse(key: str) -> Address:
    host, _, port = key.rpartition(":")
    return host, int(port)


def _next_timer(loop: asyncio.AbstractEventLoop) -> float | None:
    scheduled = getattr(loop, "_scheduled", None)
    if not scheduled:
        return None
    head = scheduled[0]  # the loop pops cancelled heads before it selects
    if not head.cancelled():
        return float(head.when())
    live = [h.when() for h in scheduled if not h.cancelled()]
    return min(live) if live else None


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

