"""The process's side of virtual time: its time source (VirtualTime) and the asyncio loop that
runs on it (LockstepLoop), whose selector reports the process idle and whose datagram
transports are proxied so that every datagram is counted and delivered at a step's start."""

from __future__ import annotations

import asyncio
import selectors
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol, TypeVar

from companion.lockstep.protocol import BLOCK_WALL_S, CLOCK_RESOLUTION_S, Address

T = TypeVar("T")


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



class Runtime(Protocol):
    """What the loop needs of the process's participant (companion.lockstep.participant)."""

    time: VirtualTime
    step: int
    detached: bool
    muted: bool
    joining: bool
    jobs: int
    held_sends: list[tuple[Any, DatagramProxy, bytes, Any]]

    @property
    def reported(self) -> bool: ...

    def socket_opened(self, proxy: DatagramProxy) -> None: ...

    def socket_closed(self, proxy: DatagramProxy) -> None: ...

    def count_sent(self, src: Address, dst: Address) -> None: ...

    def datagram_buffered(self, proxy: DatagramProxy, src: Address) -> None: ...

    def idle(self) -> bool: ...

    def work_queued(self) -> bool: ...

    def blocked_a_while(self) -> None: ...


class DatagramProxy(asyncio.DatagramProtocol):
    """Sits between a datagram transport and its protocol: buffers what arrives until the
    authority says the step it belongs to is over."""

    def __init__(self, runtime: Runtime, inner: asyncio.BaseProtocol) -> None:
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
        self.runtime.datagram_buffered(self, src)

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


class StepSelector(selectors.BaseSelector):
    """The loop's selector: when the loop would block (nothing ready), the process is idle for
    this step: report it, then wait for I/O only (virtual time moves by the authority alone)."""

    def __init__(self, runtime: Runtime) -> None:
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

    def __init__(self, runtime: Runtime) -> None:
        super().__init__(StepSelector(runtime))
        self._runtime = runtime
        self._clock_resolution = CLOCK_RESOLUTION_S  # (a timer in the future: time moves to it)

    def time(self) -> float:
        return self._runtime.time.monotonic_s()

    def _make_datagram_transport(self, sock: Any, protocol: Any, address: Any = None,
                                 waiter: Any = None, extra: Any = None) -> Any:
        proxy = DatagramProxy(self._runtime, protocol)
        transport = super()._make_datagram_transport(  # type: ignore[misc]
            sock, proxy, address, waiter, extra)
        send = transport.sendto
        peer = address

        def sendto(data: bytes, addr: Any = None) -> None:
            # Counted on the transport itself: the protocol and whoever holds the transport
            # create_datagram_endpoint returned send through it.
            runtime = self._runtime
            if runtime.muted:
                # Ended mid-run: the run was held at the step it left in, and what it would
                # send while it shuts down (on real time) must not reach a step of the run.
                return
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



def next_timer(loop: asyncio.AbstractEventLoop) -> float | None:
    scheduled = getattr(loop, "_scheduled", None)
    if not scheduled:
        return None
    head = scheduled[0]  # the loop pops cancelled heads before it selects
    if not head.cancelled():
        return float(head.when())
    live = [h.when() for h in scheduled if not h.cancelled()]
    return min(live) if live else None


