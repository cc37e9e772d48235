"""One asyncio MAVLink link interface over UDP (in/out), TCP and serial, chosen by a link URL.

``open_link(url, codec, name=...)`` returns a :class:`MavlinkLink` (``send``, ``on_message``,
``on_frame``, ``stats``, ``close``). Nothing blocks the event loop and bad bytes never take a
link down: they are counted per reason in ``stats.rejects``. This module holds the UDP link and
``open_link``; the interface is companion.mavlink.link, TCP companion.mavlink.stream, serial
companion.mavlink.serial_link. The URLs, peers and reconnection: mavlink-notes 5.3 and
docs/operations.md, "UDP vehicle links: who the companion answers"."""

from __future__ import annotations

import asyncio
import socket

from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.link import FrameCallback, LinkError, MavlinkLink, MessageCallback, os_reason
from companion.mavlink.serial_link import SerialMavlinkLink
from companion.mavlink.shared import SharedLinks
from companion.mavlink.stream import TcpMavlinkLink
from companion.mavlink.udp import Address, PeerPin, UdpLink
from companion.mavlink.url import LinkUrl


class UdpMavlinkLink(MavlinkLink):
    """udpin / udpout over the project's :class:`UdpLink` (which owns the stats)."""

    def __init__(self, url: LinkUrl, codec: MavlinkCodec, name: str, udp: UdpLink) -> None:
        super().__init__(url, codec, name, udp.stats)
        self.udp = udp
        udp.on_message = self._on_udp_message

    @classmethod
    async def open(cls, url: LinkUrl, codec: MavlinkCodec, name: str,
                   pin: PeerPin | None = None) -> UdpMavlinkLink:
        remote: Address | None = None
        if url.scheme == "udpin":
            local: Address = (url.host, url.port)
            action = f"cannot bind {url.host}:{url.port}"
        else:
            action = "cannot open"
        try:
            if url.scheme == "udpout":
                # resolve now: a bad name fails here, and sendto never resolves per datagram
                remote = await _resolve_udp((url.host, url.port))
                local = ("::" if ":" in remote[0] else "0.0.0.0", 0)
            udp = await UdpLink.open(codec, local, remote=remote, name=name, pin=pin)
        except OSError as exc:
            raise LinkError(name, url, action, os_reason(exc)) from exc
        return cls(url, codec, name, udp)

    @classmethod
    async def open_shared(cls, url: LinkUrl, codec: MavlinkCodec, name: str, pin: PeerPin,
                          shared: SharedLinks) -> UdpMavlinkLink:
        """Vehicle ``pin.sysid``'s link on the socket ``url`` shares with other vehicles."""
        try:
            udp = await shared.member(url, codec, pin.sysid, name=name, pin=pin)
        except OSError as exc:
            action = (f"cannot bind {url.host}:{url.port}" if url.scheme == "udpin"
                      else "cannot open")
            raise LinkError(name, url, action, os_reason(exc)) from exc
        return cls(url, codec, name, udp)

    @property
    def local_address(self) -> Address | None:
        return self.udp.local_address

    def _on_udp_message(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        self._deliver(msg)  # UdpLink already counted it

    @property
    def is_open(self) -> bool:
        return self.udp.is_open

    def send(self, msg: MAVLinkMessage) -> bool:
        if not self.udp.send(msg):
            return False
        self._sent(bytes(msg.get_msgbuf()))  # pack() leaves the frame in the message
        return True

    async def close(self) -> None:
        self.udp.close()


async def _resolve_udp(addr: Address) -> Address:
    loop = asyncio.get_running_loop()
    infos = await loop.getaddrinfo(addr[0], addr[1], type=socket.SOCK_DGRAM)
    sockaddr = infos[0][4]
    return (str(sockaddr[0]), int(sockaddr[1]))


# -- streams (TCP, serial) -------------------------------------------------------------------

# -- factory ---------------------------------------------------------------------------------

async def open_link(url: LinkUrl, codec: MavlinkCodec, *, name: str,
                    on_message: MessageCallback | None = None,
                    on_frame: FrameCallback | None = None,
                    pin: PeerPin | None = None,
                    shared: SharedLinks | None = None) -> MavlinkLink:
    """Open the link ``url`` describes; raises :class:`LinkError` if it cannot be opened.

    ``pin``: a UDP link sends only to the peer pinned from that identity (ignored by TCP and
    serial, whose far end is fixed).

    ``shared``: the URLs several vehicles name; a UDP link of one of them is a member of
    that URL's one socket (companion.mavlink.shared), routed by ``pin.sysid``.

    ``on_message`` / ``on_frame`` may also be set on the link afterwards (nothing is received
    before the caller next yields to the event loop).
    """
    link: MavlinkLink
    if url.scheme in ("udpin", "udpout") and shared is not None and url in shared:
        if pin is None:
            raise LinkError(name, url, "cannot open", "a shared link needs the vehicle's sysid")
        link = await UdpMavlinkLink.open_shared(url, codec, name, pin, shared)
    elif url.scheme in ("udpin", "udpout"):
        link = await UdpMavlinkLink.open(url, codec, name, pin)
    elif url.scheme == "tcp":
        link = await TcpMavlinkLink.open(url, codec, name)
    elif url.scheme == "serial":
        link = await SerialMavlinkLink.open(url, codec, name)
    else:  # parse_link_url admits nothing else
        raise LinkError(name, url, "cannot open", f"unknown scheme {url.scheme!r}")
    link.on_message = on_message
    link.on_frame = on_frame
    return link
