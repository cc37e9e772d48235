"""An asyncio UDP MAVLink endpoint: binds a local port, sends to a fixed remote *and* to every
peer that has sent it valid MAVLink (PX4 SITL's link behaviour; docs/mavlink-notes.md 5.3).

With ``pin=PeerPin(...)`` (the companion's vehicle links) it sends to one peer only, pinned from
frames of the expected system and component (signed ones when ``pin.signed``): see
:class:`PeerPin`. Without it (the stub, the ground operator) any sender becomes a peer.

Built on ``DatagramProtocol``: nothing blocks, nothing raises out of the callbacks. Bad bytes
are counted per reason and dropped. A later issue adds TCP and serial links with the same
``send``/``on_message`` surface.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

from companion.clock import monotonic_s
from companion.mavlink.codec import EncodeError, MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage

log = logging.getLogger(__name__)

Address = tuple[str, int]
MessageHandler = Callable[[MAVLinkMessage, Address, "UdpLink"], None]


@dataclass
class LinkStats:
    """Counters of one link (all since it opened)."""

    datagrams_in: int = 0
    bytes_in: int = 0
    messages_in: int = 0
    datagrams_out: int = 0
    messages_out: int = 0
    rejects: Counter[str] = field(default_factory=Counter)
    send_errors: int = 0
    handler_errors: int = 0
    foreign_frames: int = 0
    """Pinned links: frames not of the expected identity (or unsigned where signing is
    required) from another address than the peer; delivered for the session to filter (and
    the tlog), never pinned."""
    peer_contended: int = 0
    """Pinned links: frames of the expected identity from another address while the pinned
    peer is alive (a spoof on an unsigned link, or a second path): dropped."""
    peer_repins: int = 0
    """Pinned links: times the peer moved to a new address (the first pin not counted)."""


@dataclass(frozen=True)
class PeerPin:
    """Who may become the peer of a link: MAVLink system ``sysid``, component ``compid``.

    Only a frame from that identity (and, with ``signed``, whose signature verified: a replay
    fails the timestamp check) pins the address :meth:`UdpLink.send` goes to. Frames of other
    identities never move or evict it. A valid frame from a new address re-pins at once when
    ``signed`` (only a key holder can make one); on an unsigned link only once the pinned peer
    has been silent for ``hold_wall_s`` (an autopilot restarted on a new port), so a spoofer
    cannot take the slot while the autopilot talks. With a fixed remote (udpout) nothing is
    learned: the remote is the peer, and the expected identity is taken from it only.
    """

    sysid: int
    compid: int
    signed: bool = False
    hold_wall_s: float = float("inf")
    """Unsigned links: how long the pinned peer must be silent before another address of the
    same identity may take its place (default: never)."""

    def admits(self, msg: MAVLinkMessage) -> bool:
        return (msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid
                and (not self.signed or bool(msg.get_signed())))


MAX_BATCH_DATAGRAM = 1400
"""Bytes of MAVLink frames :meth:`UdpLink.send_batch` packs into one datagram at most (below an
Ethernet MTU)."""
PEER_LOG_INTERVAL_WALL_S = 10.0
"""At most one log line (and event) per kind per link this often; the counters count all."""


MAX_DRAIN = 64
"""Datagrams a :class:`DrainingProtocol` reads per wake-up beyond the one asyncio hands it."""


class DrainingProtocol(asyncio.DatagramProtocol):
    """A datagram protocol for one busy socket (many vehicles' traffic on one port): each
    wake-up also reads what else is queued, up to MAX_DRAIN datagrams. asyncio reads one
    datagram per socket and loop pass; a socket carrying 200 vehicles' telemetry (13,600
    datagrams a second) then fell behind until the kernel dropped (docs/benchmarks.md).

    Subclasses implement :meth:`handle_datagram`. In a lockstep run the transport's protocol is
    the run's proxy, which buffers datagrams per step: then nothing is read past it."""

    _raw: socket.socket | None = None

    def drain_from(self, transport: asyncio.BaseTransport) -> None:
        """Call from ``connection_made``: read directly only when this is the transport's
        own protocol (no lockstep proxy between)."""
        self._raw = None
        get_protocol = getattr(transport, "get_protocol", None)
        sock = transport.get_extra_info("socket")
        if sock is None or get_protocol is None or get_protocol() is not self:
            return
        raw = socket.socket(fileno=os.dup(sock.fileno()))
        raw.setblocking(False)
        self._raw = raw

    def handle_datagram(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        raise NotImplementedError

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        self.handle_datagram(data, addr)
        raw = self._raw
        if raw is None:
            return
        for _ in range(MAX_DRAIN):
            try:
                more, src = raw.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # (an ICMP error: as asyncio hands it over)
                self.error_received(exc)
                return
            self.handle_datagram(more, src)

    def connection_lost(self, exc: Exception | None) -> None:
        if self._raw is not None:
            self._raw.close()
            self._raw = None


class UdpLink(asyncio.DatagramProtocol):
    """One MAVLink link over UDP. Create with :meth:`open`."""

    def __init__(self, codec: MavlinkCodec, on_message: MessageHandler | None = None, *,
                 remote: Address | None = None, max_peers: int = 8, name: str = "udp",
                 pin: PeerPin | None = None) -> None:
        self.codec = codec
        self.on_message = on_message
        self._destinations: list[Address] | None = None
        """destinations() until the remote or the peers change (a send asks every time)."""
        self._remote = remote
        self.name = name
        self.stats = LinkStats()
        self.pin = pin
        self.on_peer_event: Callable[[str, dict[str, object]], None] | None = None
        """Pinned links: called (rate limited) with "peer pinned" / "peer re-pinned" /
        "foreign frames ignored" and their fields."""
        self._max_peers = 1 if pin is not None else max_peers
        self._peers: OrderedDict[Address, None] = OrderedDict()
        self._pinned_heard_s = -float("inf")
        self._logged_s: dict[str, float] = {}
        self._transport: asyncio.DatagramTransport | None = None
        self.local_address: Address | None = None

    @classmethod
    async def open(cls, codec: MavlinkCodec, local: Address,
                   on_message: MessageHandler | None = None, *,
                   remote: Address | None = None, max_peers: int = 8,
                   name: str = "udp", pin: PeerPin | None = None) -> UdpLink:
        """Bind ``local`` (port 0 picks a free one) and start receiving."""
        loop = asyncio.get_running_loop()
        link = cls(codec, on_message, remote=remote, max_peers=max_peers, name=name, pin=pin)
        await loop.create_datagram_endpoint(lambda: link, local_addr=local)
        return link

    # -- asyncio callbacks -------------------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = cast(asyncio.DatagramTransport, transport)
        sockname = self._transport.get_extra_info("sockname")
        self.local_address = (str(sockname[0]), int(sockname[1]))

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        stats = self.stats
        stats.datagrams_in += 1
        stats.bytes_in += len(data)
        peer: Address = (str(addr[0]), int(cast(int, addr[1])))
        decoded = self.codec.decode(data)
        for reason in decoded.rejects:
            stats.rejects[reason] += 1
        if not decoded.messages:
            return
        if self.pin is None:
            self._remember(peer)
        for msg in decoded.messages:
            stats.messages_in += 1
            if self.pin is not None and not self._pinned_admits(msg, peer):
                continue
            if self.on_message is None:
                continue
            try:
                self.on_message(msg, peer, self)
            except Exception:  # a bad message must never take the link down
                stats.handler_errors += 1
                log.exception("%s: handler failed on %s", self.name, msg.get_type())

    def error_received(self, exc: Exception) -> None:
        # ICMP errors (nobody listening yet) are expected on loopback; count, keep going.
        self.stats.send_errors += 1

    def connection_lost(self, exc: Exception | None) -> None:
        self._transport = None

    # -- the pinned peer ---------------------------------------------------------------------

    def _pinned_admits(self, msg: MAVLinkMessage, source: Address) -> bool:
        """Pinned links: update the peer from ``msg``; False when it is to be dropped."""
        pin = self.pin
        assert pin is not None
        stats = self.stats
        current = self.remote if self.remote is not None else self.pinned
        if not pin.admits(msg):
            # another system, a gimbal, a GCS, an unsigned frame on a signed link: the session
            # filters it (telemetry takes only the expected identity), the peer stays put;
            # counted when it comes from elsewhere than the peer (a vehicle's own gimbal is not)
            if source != current:
                stats.foreign_frames += 1
                self._report("foreign frames ignored", source=f"{source[0]}:{source[1]}",
                             sysid=int(msg.get_srcSystem()), compid=int(msg.get_srcComponent()),
                             type=str(msg.get_type()), foreign_frames=stats.foreign_frames)
            return True
        now_s = monotonic_s()
        if current is None or source == current:
            if current is None:
                self._peers[source] = None
                self._destinations = None
                self._report("peer pinned", peer=f"{source[0]}:{source[1]}", every=True,
                             level=logging.INFO)
            self._pinned_heard_s = now_s
            return True
        if self.remote is None and (pin.signed
                                    or now_s - self._pinned_heard_s >= pin.hold_wall_s):
            self._peers.clear()
            self._peers[source] = None
            self._destinations = None
            self._pinned_heard_s = now_s
            stats.peer_repins += 1
            self._report("peer re-pinned", peer=f"{source[0]}:{source[1]}",
                         previous=f"{current[0]}:{current[1]}", peer_repins=stats.peer_repins)
            return True
        stats.peer_contended += 1  # the pinned peer (or the fixed remote) is the vehicle
        self._report("foreign frames ignored", source=f"{source[0]}:{source[1]}",
                     sysid=int(msg.get_srcSystem()), compid=int(msg.get_srcComponent()),
                     type=str(msg.get_type()), peer_contended=stats.peer_contended)
        return False

    def _report(self, event: str, *, every: bool = False, level: int = logging.WARNING,
                **fields: object) -> None:
        now_s = monotonic_s()
        if not every and now_s - self._logged_s.get(event, -float("inf")) < \
                PEER_LOG_INTERVAL_WALL_S:
            return
        self._logged_s[event] = now_s
        log.log(level, "%s: %s %s", self.name, event,
                " ".join(f"{k}={v}" for k, v in fields.items()))
        if self.on_peer_event is not None:
            try:
                self.on_peer_event(event, fields)
            except Exception:
                self.stats.handler_errors += 1
                log.exception("%s: peer event handler failed", self.name)

    @property
    def pinned(self) -> Address | None:
        """Pinned links: the peer sends go to (None until a valid frame came; udpout: None)."""
        return next(iter(self._peers), None) if self.pin is not None else None

    # -- sending -----------------------------------------------------------------------------

    @property
    def remote(self) -> Address | None:
        """The fixed destination (udpout), None for a listening link."""
        return self._remote

    @remote.setter
    def remote(self, value: Address | None) -> None:
        self._remote = value
        self._destinations = None

    def _remember(self, peer: Address) -> None:
        peers = self._peers
        if peer in peers:
            if next(reversed(peers)) != peer:
                peers.move_to_end(peer)
                self._destinations = None
            return
        peers[peer] = None
        while len(peers) > self._max_peers:
            peers.popitem(last=False)
        self._destinations = None

    @property
    def peers(self) -> list[Address]:
        """Peers heard from, least recently heard first."""
        return list(self._peers)

    def destinations(self) -> list[Address]:
        """Where :meth:`send` goes: the fixed remote, then every peer (no duplicates)."""
        if self._destinations is None:
            remote = self._remote
            out: list[Address] = [] if remote is None else [remote]
            out.extend(p for p in self._peers if p != remote)
            self._destinations = out
        return list(self._destinations)

    @property
    def is_open(self) -> bool:
        return self._transport is not None and not self._transport.is_closing()

    def send(self, msg: MAVLinkMessage) -> bool:
        """Pack once, send to every destination. False if nothing could be sent."""
        return self._send(msg, self.destinations())

    def send_to(self, msg: MAVLinkMessage, addr: Address) -> bool:
        """Pack and send to one address only."""
        return self._send(msg, [addr])

    def send_values(self, msg_id: int, values: tuple[Any, ...]) -> bool:
        """:meth:`send` of the message ``*_encode(*values)`` would build, packed straight
        from the values where the codec can (``MavlinkCodec.pack_values``)."""
        targets = self.destinations()
        transport = self._transport
        if transport is None or transport.is_closing() or not targets:
            return False
        try:
            frame = self.codec.pack_values(msg_id, values)
        except EncodeError:
            self.stats.send_errors += 1
            log.exception("%s: cannot encode message id %d", self.name, msg_id)
            return False
        return self._send_frame(frame, targets)

    def _send(self, msg: MAVLinkMessage, targets: list[Address]) -> bool:
        transport = self._transport
        if transport is None or transport.is_closing() or not targets:
            return False
        try:
            frame = self.codec.pack(msg)
        except EncodeError:
            self.stats.send_errors += 1
            log.exception("%s: cannot encode %s", self.name, msg.get_type())
            return False
        return self._send_frame(frame, targets)

    def _send_frame(self, frame: bytes, targets: list[Address]) -> bool:
        """One packed frame to each target (the transport is open), counted."""
        transport = cast(asyncio.DatagramTransport, self._transport)
        for target in targets:
            transport.sendto(frame, target)
            self.stats.datagrams_out += 1
        self.stats.messages_out += 1
        return True

    def send_batch(self, msgs: list[MAVLinkMessage]) -> bool:
        """Pack each message and send them to every destination packed together, as few
        datagrams of at most MAX_BATCH_DATAGRAM bytes as hold them, as a router or a radio that
        packs frames does (a receiver parses every frame of a datagram). PX4's mavlink module
        sends one datagram per message: mavlink_main.cpp, mavlink_end_uart_send ->
        Mavlink::send_finish, one sendto per finalised message."""
        transport = self._transport
        targets = self.destinations()
        if transport is None or transport.is_closing() or not targets or not msgs:
            return False
        chunks: list[bytes] = []
        parts: list[bytes] = []
        size = 0
        for msg in msgs:
            try:
                frame = self.codec.pack(msg)
            except EncodeError:
                self.stats.send_errors += 1
                log.exception("%s: cannot encode %s", self.name, msg.get_type())
                continue
            if parts and size + len(frame) > MAX_BATCH_DATAGRAM:
                chunks.append(b"".join(parts))
                parts, size = [], 0
            parts.append(frame)
            size += len(frame)
            self.stats.messages_out += 1
        if parts:
            chunks.append(b"".join(parts))
        for target in targets:
            for chunk in chunks:
                transport.sendto(chunk, target)
                self.stats.datagrams_out += 1
        return bool(chunks)

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
