"""An asyncio UDP MAVLink endpoint: binds a local port, sends to a fixed remote *and* to every
peer that has sent it valid MAVLink (PX4 SITL's link behaviour; docs/mavlink-notes.md 5.3).

Built on ``DatagramProtocol``: nothing blocks, nothing raises out of the callbacks. Bad bytes
are counted per reason and dropped. A later issue adds TCP and serial links with the same
``send``/``on_message`` surface.
"""

from __future__ import annotations

import asyncio
import logging
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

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


class UdpLink(asyncio.DatagramProtocol):
    """One MAVLink link over UDP. Create with :meth:`open`."""

    def __init__(self, codec: MavlinkCodec, on_message: MessageHandler | None = None, *,
                 remote: Address | None = None, max_peers: int = 8, name: str = "udp") -> None:
        self.codec = codec
        self.on_message = on_message
        self.remote = remote
        self.name = name
        self.stats = LinkStats()
        self._max_peers = max_peers
        self._peers: OrderedDict[Address, None] = OrderedDict()
        self._transport: asyncio.DatagramTransport | None = None
        self.local_address: Address | None = None

    @classmethod
    async def open(cls, codec: MavlinkCodec, local: Address,
                   on_message: MessageHandler | None = None, *,
                   remote: Address | None = None, max_peers: int = 8,
                   name: str = "udp") -> UdpLink:
        """Bind ``local`` (port 0 picks a free one) and start receiving."""
        loop = asyncio.get_running_loop()
        link = cls(codec, on_message, remote=remote, max_peers=max_peers, name=name)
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
        self._remember(peer)
        for msg in decoded.messages:
            stats.messages_in += 1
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

    # -- sending -----------------------------------------------------------------------------

    def _remember(self, peer: Address) -> None:
        if peer in self._peers:
            self._peers.move_to_end(peer)
            return
        self._peers[peer] = None
        while len(self._peers) > self._max_peers:
            self._peers.popitem(last=False)

    @property
    def peers(self) -> list[Address]:
        """Peers heard from, least recently heard first."""
        return list(self._peers)

    def destinations(self) -> list[Address]:
        """Where :meth:`send` goes: the fixed remote, then every peer (no duplicates)."""
        out: list[Address] = [] if self.remote is None else [self.remote]
        out.extend(p for p in self._peers if p != self.remote)
        return out

    @property
    def is_open(self) -> bool:
        return self._transport is not None and not self._transport.is_closing()

    def send(self, msg: MAVLinkMessage) -> bool:
        """Pack once, send to every destination. False if nothing could be sent."""
        return self._send(msg, self.destinations())

    def send_to(self, msg: MAVLinkMessage, addr: Address) -> bool:
        """Pack and send to one address only."""
        return self._send(msg, [addr])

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
        for target in targets:
            transport.sendto(frame, target)
            self.stats.datagrams_out += 1
        self.stats.messages_out += 1
        return True

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
