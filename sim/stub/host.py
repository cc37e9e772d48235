"""Many stub autopilots in one process (``sim stub --count N``): one ``StubServer`` per
vehicle, each with its own sysid, parameters, modes, failsafes, links and truth.csv, on one
asyncio loop.

What the host shares instead of repeating per vehicle:

- one scheduler: a heap of each vehicle's next due time (streams, offboard timeout), one timer
  for all (no task or timer per vehicle); wake-ups closer than ``PASS_GAP_WALL_S`` are served
  in one pass on large hosts;
- one physics step per grid time for every vehicle (``sim.stub.physics``: the kinematic
  airframes as numpy batches);
- with ``shared=True`` one UDP socket per link kind for all vehicles (a radio mesh or a
  MAVLink router as the companion sees it): every vehicle's frames leave from it, each with
  its own sysid and sequence; incoming frames are routed by ``target_system`` (0, or none:
  to every vehicle).
"""

from __future__ import annotations

import asyncio
import heapq
import logging
import math
from collections import Counter
from collections.abc import Sequence
from typing import cast

from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.shared import widen_receive_buffer
from companion.mavlink.udp import MAX_BATCH_DATAGRAM, Address, DrainingProtocol, UdpLink
from sim.stub.config import StubConfig
from sim.stub.physics import BatchedKinematics, Physics, advance_all
from sim.stub.server import DRAIN_PASSES, StubServer

log = logging.getLogger(__name__)

PASS_GAP_WALL_S = 0.002
"""Hosts of LARGE_HOST vehicles or more: wall seconds between two passes at least (the
streams due meanwhile go out together, at most this late)."""
LARGE_HOST = 16


class _Wake:
    """A server's ``_wake`` in a host: SET_MESSAGE_INTERVAL marks the server for a pass."""

    def __init__(self, host: StubHost, index: int) -> None:
        self._host = host
        self._index = index

    def set(self) -> None:
        self._host.mark(self._index)


class RoutedLink(UdpLink):
    """One vehicle's link on a shared socket: sends with the vehicle's own codec (sysid,
    sequence) from the shared socket; receives what :class:`SharedSocket` routes to it."""

    def __init__(self, codec: MavlinkCodec, shared: SharedSocket, server: StubServer,
                 name: str) -> None:
        super().__init__(codec, server._dispatch, remote=shared.remote, name=name)
        self._shared = shared
        self._transport = shared.transport
        self.local_address = shared.local_address

    def deliver(self, msg: MAVLinkMessage, peer: Address, new_datagram: bool) -> None:
        stats = self.stats
        if new_datagram:
            stats.datagrams_in += 1
        stats.messages_in += 1
        self._remember(peer)
        if self.on_message is None:
            return
        try:
            self.on_message(msg, peer, self)
        except Exception:  # a bad message must never take the link down
            stats.handler_errors += 1
            log.exception("%s: handler failed on %s", self.name, msg.get_type())

    def _send_frame(self, frame: bytes, targets: list[Address]) -> bool:
        if not self._shared.coalesce:
            return super()._send_frame(frame, targets)
        for target in targets:
            self._shared.queue(frame, target)
        self.stats.messages_out += 1
        return True

    def send_batch(self, msgs: list[MAVLinkMessage]) -> bool:
        if not self._shared.coalesce:
            return super().send_batch(msgs)
        targets = self.destinations()
        sent = False
        for msg in msgs:
            sent = self._send(msg, targets) or sent
        return sent

    def close(self) -> None:
        """The socket is the host's (closed once, by :class:`SharedSocket`)."""


class SharedSocket(DrainingProtocol):
    """One UDP socket for many vehicles' links of one kind (api or gcs)."""

    def __init__(self, remote: Address | None, coalesce: bool = False) -> None:
        self.remote = remote
        self.coalesce = coalesce
        """Every vehicle's frames of one loop pass in as few datagrams per destination as
        hold them (``--coalesce``), flushed once the pass is over."""
        self._outbox: dict[Address, list[bytes]] = {}
        self.datagrams_out = 0
        self.codec = MavlinkCodec(0, 0)  # decoding only
        self.transport: asyncio.DatagramTransport | None = None
        self.local_address: Address | None = None
        self.by_sysid: dict[int, RoutedLink] = {}
        self.links: list[RoutedLink] = []
        self.rejects: Counter[str] = Counter()

    @classmethod
    async def open(cls, local: Address, remote: Address | None,
                   coalesce: bool = False) -> SharedSocket:
        sock = cls(remote, coalesce)
        await asyncio.get_running_loop().create_datagram_endpoint(lambda: sock,
                                                                  local_addr=local)
        return sock

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)
        widen_receive_buffer(transport)
        name = self.transport.get_extra_info("sockname")
        self.local_address = (str(name[0]), int(name[1]))
        self.drain_from(transport)

    def attach(self, sysid: int, link: RoutedLink) -> None:
        self.by_sysid[sysid] = link
        self.links.append(link)

    def handle_datagram(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        peer: Address = (str(addr[0]), int(cast(int, addr[1])))
        decoded = self.codec.decode(data)
        for reason in decoded.rejects:
            self.rejects[reason] += 1
        seen: set[int] = set()
        for msg in decoded.messages:
            target = int(getattr(msg, "target_system", 0))
            if target == 0:
                for link in self.links:
                    link.deliver(msg, peer, id(link) not in seen)
                    seen.add(id(link))
                continue
            routed = self.by_sysid.get(target)
            if routed is None:
                self.rejects["other_system"] += 1
                continue
            routed.deliver(msg, peer, id(routed) not in seen)
            seen.add(id(routed))

    def queue(self, frame: bytes, target: Address) -> None:
        """A frame for ``target``, sent with the others of this loop pass (``flush``)."""
        if not self._outbox:
            asyncio.get_running_loop().call_soon(self.flush)
        self._outbox.setdefault(target, []).append(frame)

    def flush(self) -> None:
        outbox, self._outbox = self._outbox, {}
        transport = self.transport
        if transport is None or transport.is_closing():
            return
        for target, frames in outbox.items():
            parts: list[bytes] = []
            size = 0
            for frame in frames:
                if parts and size + len(frame) > MAX_BATCH_DATAGRAM:
                    transport.sendto(b"".join(parts), target)
                    self.datagrams_out += 1
                    parts, size = [], 0
                parts.append(frame)
                size += len(frame)
            if parts:
                transport.sendto(b"".join(parts), target)
                self.datagrams_out += 1

    def error_received(self, exc: Exception) -> None:
        self.rejects["send_error"] += 1

    def close(self) -> None:
        self.flush()
        if self.transport is not None:
            self.transport.close()


class StubHost:
    """N stub servers on one loop (see the module docstring)."""

    def __init__(self, configs: Sequence[StubConfig], *, shared: bool = False,
                 physics: Physics | None = None) -> None:
        if not configs:
            raise ValueError("a host needs at least one vehicle")
        sysids = [c.sysid for c in configs]
        if len(set(sysids)) != len(sysids):
            raise ValueError("the vehicles of a host need distinct sysids")
        if len({(c.physics_step_s, c.epoch_utc, c.time_scale) for c in configs}) != 1:
            raise ValueError("the vehicles of a host share the epoch, time scale and step")
        self.shared = shared
        self.physics: Physics = physics or BatchedKinematics()
        self.servers = [StubServer(c) for c in configs]
        self.vehicles = [s.vehicle for s in self.servers]
        self.clock = self.servers[0].clock
        self._step_s = configs[0].physics_step_s
        self._grid_k: int | None = None
        """The last grid index advanced to (None: none yet; before the epoch, as a fleet's
        lead has it, indexes are negative)."""
        self._marked: set[int] = set()
        self._wake = asyncio.Event()
        self.sockets: list[SharedSocket] = []
        for i, server in enumerate(self.servers):
            server.advance = self.advance  # type: ignore[method-assign]
            server._wake = _Wake(self, i)  # type: ignore[assignment]

    def advance(self, t_s: float, judge: bool = True) -> None:
        """Every vehicle to the last grid time <= t_s, one batched physics step per grid
        time (a no-op within a step)."""
        k = math.floor(t_s / self._step_s)  # as VehicleCore.advance_to reckons its grid
        if self._grid_k is not None and k <= self._grid_k:
            return
        self._grid_k = k
        advance_all(self.vehicles, t_s, self.physics, judge)

    def mark(self, index: int) -> None:
        self._marked.add(index)
        self._wake.set()

    async def open(self) -> None:
        if not self.shared:
            for server in self.servers:
                await server.open()
            return
        first = self.servers[0].config
        kinds: list[tuple[str, Address, Address | None]] = [
            ("api", first.api_bind, first.api_remote)]
        if first.gcs_bind is not None:
            kinds.append(("gcs", first.gcs_bind, first.gcs_remote))
        for name, bind, remote in kinds:
            sock = await SharedSocket.open(bind, remote, coalesce=first.coalesce)
            self.sockets.append(sock)
            for server in self.servers:
                c = server.config
                link = RoutedLink(MavlinkCodec(c.sysid, c.compid), sock, server, name)
                sock.attach(c.sysid, link)
                server.links.append(link)
        for server in self.servers:
            server.setup_streams()

    def ready_lines(self) -> list[str]:
        return [s.ready_line() for s in self.servers]

    def _stalled(self) -> bool:
        return self.servers[0]._stalled()

    async def run(self, stop: asyncio.Event) -> None:
        """One loop for all: advance the physics, give each server whose next event is due a
        pass (``StubServer.tick``), sleep to the earliest next event."""
        loop = asyncio.get_running_loop()
        now = self.clock.mission_time_s()
        version = [0] * len(self.servers)
        heap: list[tuple[float, int, int]] = [(now, 0, i) for i in range(len(self.servers))]
        gap_s = PASS_GAP_WALL_S if len(self.servers) >= LARGE_HOST else 0.0
        while not stop.is_set():
            if self._stalled():
                for s in self.servers:
                    s._catching_up = True
                for _ in range(DRAIN_PASSES):
                    await asyncio.sleep(0)
                for s in self.servers:
                    s._catching_up = False
            now = self.clock.mission_time_s()
            self.advance(now, True)
            due: set[int] = self._marked
            self._marked = set()
            while heap and heap[0][0] <= now + 1e-9:
                _, ver, i = heapq.heappop(heap)
                if ver == version[i]:
                    due.add(i)
            for i in due:
                version[i] += 1
                heapq.heappush(heap, (self.servers[i].tick(now), version[i], i))
            self._wake.clear()
            delay = max(self.clock.wall_delay_s(heap[0][0]), gap_s) if heap else gap_s
            timer = loop.call_later(delay, self._wake.set)
            await self._wake.wait()
            timer.cancel()

    def close(self) -> None:
        # One batched advance to one time for all, then each server closes without advancing:
        # a server's own advance would step the whole batch, whose earlier vehicles' truth
        # files are already closed.
        self.advance(self.clock.mission_time_s(), True)
        for server in self.servers:
            server.close(advance=False)
        for sock in self.sockets:
            sock.close()
