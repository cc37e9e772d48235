"""Many vehicles' links on one UDP socket: a telemetry radio mesh or a MAVLink router gives a
companion every aircraft on one port, each aircraft a system id.

:class:`SharedLinks` opens one :class:`SharedSocket` per link URL that several vehicles name and
hands each vehicle a :class:`SharedMember`: a :class:`~companion.mavlink.udp.UdpLink` with the
vehicle's own codec (sequence, signing keys and timestamps), peer pin and counters, whose
datagrams the socket routes to it by the sending system id read from each frame's header.

Routing happens before decoding, so each frame is decoded once, by the codec of the vehicle it
is from: signing stays per vehicle (a MAVLink 2 signature covers the sysid, so one vehicle's key
never verifies another's frames), and a flood of one system id costs the others only the
header walk. A datagram that carries frames of several systems (a router or a stub host that
coalesces) is cut at frame boundaries; frames of a system no vehicle expects are counted and
dropped (``SharedSocket.unknown_frames``), as a pinned link drops a stranger's.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from collections.abc import Iterator
from typing import cast

from companion.clock import monotonic_s
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.udp import Address, DrainingProtocol, PeerPin, UdpLink
from companion.mavlink.url import LinkUrl

log = logging.getLogger(__name__)

_V2, _V1 = 0xFD, 0xFE
_V2_HEADER_LEN, _V2_CRC_LEN, _V2_SIGNATURE_LEN = 10, 2, 13
_V1_OVERHEAD = 8  # marker, len, seq, sysid, compid, msgid (6) + crc (2)
SHARED_RCVBUF_BYTES = 4 * 1024 * 1024
"""Receive buffer asked for a shared socket: one socket takes every vehicle's input (the kernel
caps it at net.core.rmem_max)."""
UNKNOWN_LOG_INTERVAL_WALL_S = 10.0


def widen_receive_buffer(transport: asyncio.BaseTransport) -> None:
    """Ask for SHARED_RCVBUF_BYTES on a shared socket (one socket takes every vehicle's
    input); the kernel caps it, a refusal leaves the default."""
    raw = transport.get_extra_info("socket")
    if raw is not None:
        with contextlib.suppress(OSError):
            raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SHARED_RCVBUF_BYTES)


def split_by_sysid(data: bytes) -> Iterator[tuple[int, bytes]]:
    """(sysid, bytes) runs of a datagram: consecutive frames of one system stay together.

    Frame lengths come from the headers; bytes that are not a frame start (garbage, a cut
    frame) go with the run before them (that vehicle's codec counts them), or as sysid -1
    when they come first."""
    n = len(data)
    start = i = 0
    run_sysid = -1
    while i < n:
        marker = data[i]
        if marker == _V2 and i + _V2_HEADER_LEN <= n:
            size = _V2_HEADER_LEN + data[i + 1] + _V2_CRC_LEN
            if data[i + 2] & 0x01:
                size += _V2_SIGNATURE_LEN
            sysid = data[i + 5]
        elif marker == _V1 and i + 6 <= n:
            size = _V1_OVERHEAD + data[i + 1]
            sysid = data[i + 3]
        else:
            break  # not a frame: the rest goes with the current run
        if i == 0 and size == n:
            yield sysid, data  # the usual datagram: one frame
            return
        if sysid != run_sysid and i > start:
            yield run_sysid, data[start:i]
            start = i
        run_sysid = sysid
        i += size
    if start < n:
        yield run_sysid, data[start:]


class SharedMember(UdpLink):
    """One vehicle's link on a :class:`SharedSocket`: its own codec, pin and stats; sends
    from the shared socket; ``close`` detaches it (the socket closes with its last member)."""

    def __init__(self, codec: MavlinkCodec, shared: SharedSocket, sysid: int, *,
                 name: str, pin: PeerPin | None) -> None:
        super().__init__(codec, remote=shared.remote, name=name, pin=pin)
        self._shared = shared
        self._sysid = sysid
        self._transport = shared.transport
        self.local_address = shared.local_address

    def close(self) -> None:
        self._shared.detach(self._sysid)
        self._transport = None


class SharedSocket(DrainingProtocol):
    """One UDP socket for the links of several vehicles (distinct system ids)."""

    def __init__(self, url: LinkUrl, remote: Address | None) -> None:
        self.url = url
        self.remote = remote
        self.transport: asyncio.DatagramTransport | None = None
        self.local_address: Address | None = None
        self.members: dict[int, SharedMember] = {}
        self.unknown_frames = 0
        """Datagram runs of a system id no member expects (or unparsable ones), dropped."""
        self._logged_s = -float("inf")

    @classmethod
    async def open(cls, url: LinkUrl, local: Address,
                   remote: Address | None) -> SharedSocket:
        sock = cls(url, remote)
        await asyncio.get_running_loop().create_datagram_endpoint(lambda: sock,
                                                                  local_addr=local)
        return sock

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)
        widen_receive_buffer(transport)
        name = self.transport.get_extra_info("sockname")
        self.local_address = (str(name[0]), int(name[1]))
        self.drain_from(transport)

    def connection_lost(self, exc: Exception | None) -> None:
        super().connection_lost(exc)
        self.transport = None

    def error_received(self, exc: Exception) -> None:
        # ICMP errors (nobody listening yet) are expected on loopback; every member's send
        # shares them, so they are counted here only.
        pass

    def attach(self, sysid: int, member: SharedMember) -> None:
        if sysid in self.members:
            raise ValueError(f"{self.url}: sysid {sysid} already has a link on it")
        self.members[sysid] = member

    def detach(self, sysid: int) -> None:
        self.members.pop(sysid, None)
        if not self.members and self.transport is not None:
            self.transport.close()

    def handle_datagram(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        members = self.members
        for sysid, part in split_by_sysid(data):
            member = members.get(sysid)
            if member is None:
                self._unknown(sysid, addr)
                continue
            member.datagram_received(part, addr)  # counts, decodes, pins, delivers

    def _unknown(self, sysid: int, addr: tuple[str | object, ...]) -> None:
        self.unknown_frames += 1
        now_s = monotonic_s()
        if now_s - self._logged_s >= UNKNOWN_LOG_INTERVAL_WALL_S:
            self._logged_s = now_s
            what = "unparsable bytes" if sysid < 0 else f"frames of sysid {sysid}"
            log.warning("%s: %s from %s:%s dropped (no vehicle of this link expects them; "
                        "%d so far)", self.url, what, addr[0], addr[1], self.unknown_frames)


class SharedLinks:
    """The shared UDP sockets of one companion: the URLs several vehicles name, each opened
    once (by the first vehicle that opens it) and closed with its last vehicle."""

    def __init__(self, urls: set[LinkUrl]) -> None:
        self.urls = frozenset(urls)
        self._opening: dict[LinkUrl, asyncio.Task[SharedSocket]] = {}

    def __contains__(self, url: LinkUrl) -> bool:
        return url in self.urls

    async def member(self, url: LinkUrl, codec: MavlinkCodec, sysid: int, *, name: str,
                     pin: PeerPin | None) -> SharedMember:
        """Vehicle ``sysid``'s link on the socket of ``url`` (opened now if it is not yet);
        raises OSError when the socket cannot be opened."""
        task = self._opening.get(url)
        if task is None or (task.done() and (task.exception() is not None
                                             or task.result().transport is None)):
            task = asyncio.ensure_future(self._open(url))
            self._opening[url] = task
        shared = await asyncio.shield(task)
        member = SharedMember(codec, shared, sysid, name=name, pin=pin)
        shared.attach(sysid, member)
        return member

    @staticmethod
    async def _open(url: LinkUrl) -> SharedSocket:
        if url.scheme == "udpin":
            return await SharedSocket.open(url, (url.host, url.port), None)
        loop = asyncio.get_running_loop()
        infos = await loop.getaddrinfo(url.host, url.port, type=socket.SOCK_DGRAM)
        remote = (str(infos[0][4][0]), int(infos[0][4][1]))
        local = ("::" if ":" in remote[0] else "0.0.0.0", 0)
        return await SharedSocket.open(url, local, remote)

    def sockets(self) -> list[SharedSocket]:
        """The sockets opened so far."""
        return [t.result() for t in self._opening.values()
                if t.done() and not t.cancelled() and t.exception() is None]
