"""One asyncio MAVLink link interface over UDP (in/out), TCP and serial, chosen by a link URL.

``open_link(url, codec, name=...)`` returns a :class:`MavlinkLink`: ``send(msg) -> bool``,
``on_message`` (every decoded message), ``on_frame`` (every raw frame in and out, for the
tlog), ``stats``, ``is_open`` and ``await close()``. Nothing blocks the event loop and bad
bytes never take a link down: they are counted per reason in ``stats.rejects``.

* ``udpin://HOST:PORT`` binds and answers whoever sends (with ``pin``: only the peer pinned
  from the expected system and component, :class:`companion.mavlink.udp.PeerPin`);
  ``udpout://HOST:PORT`` sends to a fixed address from an ephemeral port (with ``pin``: the
  expected identity is taken from that address only). Both wrap
  :class:`companion.mavlink.udp.UdpLink`. TCP and serial have one fixed far end: no peers.
* ``tcp://HOST:PORT`` is a stream client that reconnects with a 0.5-5 s (wall) backoff.
* ``serial:///dev/ttyX:BAUD`` opens the device with pyserial (non-blocking, exclusive lock),
  reads it with ``loop.add_reader`` and reopens it with the same backoff after an error.

Streams carry no frame boundaries, so TCP and serial share :class:`StreamParser`, an
incremental parser that keeps state across reads and resynchronises after a corrupt frame.

``open_link`` raises :class:`LinkError` (one line: link name, URL, OS reason) when the link
cannot be opened at all; once open, a TCP or serial link that drops keeps trying to come back
and ``send`` returns False meanwhile.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import socket
import struct
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import serial

from companion.mavlink.codec import (
    DecodedDatagram,
    EncodeError,
    MavlinkCodec,
    _bad_data_reason,
)
from companion.mavlink.dialect import MAVLinkBadData, MAVLinkError, MAVLinkMessage, mavlink2
from companion.mavlink.udp import Address, LinkStats, PeerPin, UdpLink
from companion.mavlink.url import LinkUrl

log = logging.getLogger(__name__)

MessageCallback = Callable[[MAVLinkMessage], None]
FrameCallback = Callable[[bytes, bool], None]
"""``on_frame(frame, outgoing)``: one raw MAVLink frame, ``outgoing`` False for received."""

RECONNECT_MIN_WALL_S = 0.5
RECONNECT_MAX_WALL_S = 5.0
TCP_CONNECT_TIMEOUT_WALL_S = 5.0
READ_CHUNK_BYTES = 4096
MAX_OUT_BUFFER_BYTES = 64 * 1024
"""Unsent bytes a stream link keeps before it drops new frames (a slow UART, a stalled peer)."""
_COMPACT_AFTER_BYTES = 4096


class LinkError(Exception):
    """A link could not be opened; ``str()`` is one line naming the link, URL and OS reason."""

    def __init__(self, name: str, url: LinkUrl, action: str, reason: str) -> None:
        super().__init__(f"{name}: {url}: {action}: {reason}")
        self.url = url
        self.reason = reason


def os_reason(exc: BaseException) -> str:
    """A short, one-line OS reason for an exception (``Address already in use``)."""
    code = getattr(exc, "errno", None)
    strerror = getattr(exc, "strerror", None)
    text = str(exc)
    if isinstance(code, int) and code in (errno.EAGAIN, errno.EWOULDBLOCK) and "lock" in text:
        return "in use by another process (exclusive lock held)"
    if isinstance(code, int) and code > 0:
        return os.strerror(code)  # asyncio and pyserial wrap the OS text in their own
    if isinstance(strerror, str) and strerror:
        return strerror.splitlines()[0]  # resolver errors (negative codes)
    if isinstance(exc, TimeoutError):
        return "timed out"
    first = text.strip().splitlines()[0] if text.strip() else ""
    return first or type(exc).__name__


# -- stream parsing --------------------------------------------------------------------------

class StreamParser:
    """Incremental MAVLink parser for byte streams (TCP, serial, a pty).

    pymavlink's parser keeps partial frames across calls. On top of it: a frame that fails its
    CRC (or has an unknown id, which cannot be checked) is rescanned from its second byte, so
    a stray 0xFD in line noise costs only that noise, not the real frames after it; the buffer
    is compacted (pymavlink frees it only when it runs empty, which a stream may never do).
    """

    def __init__(self) -> None:
        self._parser = mavlink2.MAVLink(None, 0, 0)
        self._parser.robust_parsing = True
        self._idle_expected_length = self._parser.expected_length

    def reset(self) -> None:
        """Forget any partial frame (a new connection starts clean)."""
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = self._idle_expected_length
        p.have_prefix_error = False

    @property
    def buffered_bytes(self) -> int:
        """Bytes held for a frame not complete yet."""
        return int(self._parser.buf_len())

    def _push_front(self, data: bytes) -> None:
        p = self._parser
        rest = p.buf[p.buf_index:]
        p.buf = bytearray(data) + rest
        p.buf_index = 0
        p.expected_length = self._idle_expected_length

    def feed(self, data: bytes) -> DecodedDatagram:
        """Decoded messages and reject reasons from ``data`` (plus what was buffered)."""
        out = DecodedDatagram()
        p = self._parser
        chunk: bytes = data
        while True:
            index_before = p.buf_index
            try:
                item = p.parse_char(chunk)
            except (MAVLinkError, struct.error, IndexError, ValueError, TypeError,
                    UnicodeDecodeError) as exc:
                out.rejects.append(f"decode_error:{type(exc).__name__}")
                if p.buf_index == index_before:
                    self.reset()  # no progress: drop the buffer rather than loop
                chunk = b""
                continue
            chunk = b""
            if item is None:
                break
            if isinstance(item, MAVLinkBadData):
                reason = _bad_data_reason(item)
                out.rejects.append(reason)
                if reason != "bad_prefix" and len(item.data) > 1:
                    self._push_front(bytes(item.data[1:]))
            elif isinstance(item, mavlink2.MAVLink_unknown):
                out.rejects.append("unknown_msg")
                self._push_front(bytes(item.get_msgbuf()[1:]))
            else:
                out.messages.append(item)
        if p.buf_index > _COMPACT_AFTER_BYTES:
            del p.buf[: p.buf_index]
            p.buf_index = 0
        return out


# -- the interface ---------------------------------------------------------------------------

@dataclass
class StreamLinkStats(LinkStats):
    """LinkStats of a stream link; ``datagrams_in/out`` count reads and written frames."""

    connects: int = 0
    disconnects: int = 0
    connect_failures: int = 0
    dropped_out: int = 0
    """Frames not sent because the output buffer was full."""


class MavlinkLink(ABC):
    """One MAVLink link, whatever the transport. Create with :func:`open_link`."""

    def __init__(self, url: LinkUrl, codec: MavlinkCodec, name: str, stats: LinkStats) -> None:
        self.url = url
        self.codec = codec
        self.name = name
        self.stats = stats
        self.on_message: MessageCallback | None = None
        self.on_frame: FrameCallback | None = None

    @abstractmethod
    def send(self, msg: MAVLinkMessage) -> bool:
        """Pack with the link's codec and send; False when it cannot be sent now."""

    @property
    @abstractmethod
    def is_open(self) -> bool:
        """True while ``send`` can reach the transport (False while reconnecting, after close)."""

    @abstractmethod
    async def close(self) -> None:
        """Stop the link for good and release its socket or device."""

    # -- shared delivery ---------------------------------------------------------------------

    def _deliver(self, msg: MAVLinkMessage) -> None:
        """Hand one decoded message to the hooks; their exceptions are counted, never raised."""
        on_frame = self.on_frame
        if on_frame is not None:
            try:
                on_frame(bytes(msg.get_msgbuf()), False)
            except Exception:
                self.stats.handler_errors += 1
                log.exception("%s: on_frame failed on %s", self.name, msg.get_type())
        on_message = self.on_message
        if on_message is not None:
            try:
                on_message(msg)
            except Exception:  # a bad message or handler must never take the link down
                self.stats.handler_errors += 1
                log.exception("%s: handler failed on %s", self.name, msg.get_type())

    def _sent(self, frame: bytes) -> None:
        on_frame = self.on_frame
        if on_frame is None:
            return
        try:
            on_frame(frame, True)
        except Exception:
            self.stats.handler_errors += 1
            log.exception("%s: on_frame failed on an outgoing frame", self.name)

    def _pack(self, msg: MAVLinkMessage) -> bytes | None:
        try:
            return self.codec.pack(msg)
        except EncodeError:
            self.stats.send_errors += 1
            log.exception("%s: cannot encode %s", self.name, msg.get_type())
            return None


# -- UDP -------------------------------------------------------------------------------------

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

class _StreamLink(MavlinkLink):
    """A byte-stream link: connect, serve until the connection drops, reconnect with backoff."""

    stats: StreamLinkStats

    def __init__(self, url: LinkUrl, codec: MavlinkCodec, name: str) -> None:
        super().__init__(url, codec, name, StreamLinkStats())
        self.parser = StreamParser()
        self._closing = False
        self._supervisor: asyncio.Task[None] | None = None

    # transport-specific parts
    @abstractmethod
    async def _connect_once(self) -> None:
        """Open the transport or raise OSError."""

    @abstractmethod
    async def _serve(self) -> str:
        """Run until the connection is lost; returns the reason."""

    @abstractmethod
    def _disconnect(self) -> None:
        """Release the transport (idempotent)."""

    @abstractmethod
    def _write(self, frame: bytes) -> bool:
        """Queue one frame for sending; False if it cannot be."""

    @property
    @abstractmethod
    def _connected(self) -> bool: ...

    async def _start(self, action: str) -> None:
        try:
            await self._connect_once()
        except OSError as exc:
            self._disconnect()
            raise LinkError(self.name, self.url, action, os_reason(exc)) from exc
        self.stats.connects += 1
        self._supervisor = asyncio.create_task(self._supervise(), name=f"link-{self.name}")

    async def _supervise(self) -> None:
        delay_s = RECONNECT_MIN_WALL_S
        while not self._closing:
            try:
                reason = await self._serve()
            except Exception as exc:  # a bug must not leave the link dead without a word
                log.exception("%s: %s reader failed", self.name, self.url)
                reason = f"reader failed: {type(exc).__name__}"
            self._disconnect()
            self.stats.disconnects += 1
            if self._closing:
                return
            log.warning("%s: %s lost (%s); reconnecting", self.name, self.url, reason)
            delay_s = RECONNECT_MIN_WALL_S
            while not self._closing:
                await asyncio.sleep(delay_s)  # wall backoff: never a hot loop on a dead peer
                try:
                    await self._connect_once()
                except Exception as exc:  # OSError mostly; anything else: keep trying too
                    self._disconnect()
                    self.stats.connect_failures += 1
                    log.debug("%s: %s reconnect failed: %s", self.name, self.url, os_reason(exc))
                    delay_s = min(2.0 * delay_s, RECONNECT_MAX_WALL_S)
                    continue
                self.stats.connects += 1
                log.info("%s: %s reconnected", self.name, self.url)
                break

    def _received(self, data: bytes) -> None:
        stats = self.stats
        stats.datagrams_in += 1
        stats.bytes_in += len(data)
        decoded = self.parser.feed(data)
        for reason in decoded.rejects:
            stats.rejects[reason] += 1
        for msg in decoded.messages:
            stats.messages_in += 1
            self._deliver(msg)

    @property
    def is_open(self) -> bool:
        return not self._closing and self._connected

    def send(self, msg: MAVLinkMessage) -> bool:
        if not self.is_open:
            return False
        frame = self._pack(msg)
        if frame is None:
            return False
        if not self._write(frame):
            return False
        self.stats.datagrams_out += 1
        self.stats.messages_out += 1
        self._sent(frame)
        return True

    async def close(self) -> None:
        self._closing = True
        task = self._supervisor
        if task is not None and not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._disconnect()


class TcpMavlinkLink(_StreamLink):
    """tcp://HOST:PORT: an asyncio stream client that reconnects when the connection drops."""

    def __init__(self, url: LinkUrl, codec: MavlinkCodec, name: str) -> None:
        super().__init__(url, codec, name)
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None

    @classmethod
    async def open(cls, url: LinkUrl, codec: MavlinkCodec, name: str) -> TcpMavlinkLink:
        link = cls(url, codec, name)
        await link._start("cannot connect")
        return link

    async def _connect_once(self) -> None:
        reader, writer = await asyncio.wait_for(
            asyncio.open_connection(self.url.host, self.url.port), TCP_CONNECT_TIMEOUT_WALL_S)
        self.parser.reset()  # a partial frame from the old connection would corrupt the new
        self._reader, self._writer = reader, writer

    @property
    def local_address(self) -> Address | None:
        if self._writer is None:
            return None
        sockname = self._writer.get_extra_info("sockname")
        return (str(sockname[0]), int(sockname[1]))

    @property
    def _connected(self) -> bool:
        return self._writer is not None and not self._writer.is_closing()

    async def _serve(self) -> str:
        reader = self._reader
        if reader is None:
            return "not connected"
        while True:
            try:
                data = await reader.read(READ_CHUNK_BYTES)
            except OSError as exc:
                return os_reason(exc)
            if not data:
                return "closed by peer"
            self._received(data)

    def _disconnect(self) -> None:
        writer = self._writer
        self._reader = self._writer = None
        if writer is not None:
            writer.close()  # no wait_closed: the transport finishes closing on its own

    def _write(self, frame: bytes) -> bool:
        writer = self._writer
        if writer is None or writer.is_closing():
            return False
        if writer.transport.get_write_buffer_size() + len(frame) > MAX_OUT_BUFFER_BYTES:
            self.stats.dropped_out += 1
            return False
        writer.write(frame)
        return True


def _open_serial(device: str, baud: int) -> Any:
    # timeout=0: non-blocking reads; exclusive: a second opener fails instead of stealing bytes
    return serial.Serial(device, baud, timeout=0, write_timeout=0, exclusive=True)


class FdWriter:
    """Non-blocking writes to a descriptor (a tty, a pty master) from the event loop.

    What the descriptor does not take at once waits in a buffer of at most ``max_bytes``
    flushed by ``loop.add_writer``; beyond that new data is refused (a slow UART drops frames
    instead of delivering stale ones late). A write error calls ``on_error(reason)`` once.
    """

    def __init__(self, fd: int, *, max_bytes: int = MAX_OUT_BUFFER_BYTES,
                 on_error: Callable[[str], None] | None = None) -> None:
        self._fd: int | None = fd
        self._loop = asyncio.get_running_loop()
        self.max_bytes = max_bytes
        self._on_error = on_error
        self._out = bytearray()
        self._armed = False
        self.dropped = 0

    @property
    def buffered_bytes(self) -> int:
        return len(self._out)

    def write(self, data: bytes) -> bool:
        """Queue ``data`` whole or not at all; False when refused or closed."""
        if self._fd is None:
            return False
        if len(self._out) + len(data) > self.max_bytes:
            self.dropped += 1
            return False
        self._out += data
        if not self._armed:
            self._flush()
        return self._fd is not None  # False if that flush hit an error

    def _flush(self) -> None:
        fd = self._fd
        if fd is None:
            return
        try:
            n = os.write(fd, self._out)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            reason = f"write failed: {os_reason(exc)}"
            self.close()
            if self._on_error is not None:
                self._on_error(reason)
            return
        del self._out[:n]
        if self._out and not self._armed:
            self._loop.add_writer(fd, self._flush)
            self._armed = True
        elif not self._out and self._armed:
            self._loop.remove_writer(fd)
            self._armed = False

    def close(self) -> None:
        """Stop writing (the descriptor itself belongs to the caller); drops what is queued."""
        if self._fd is not None and self._armed:
            self._loop.remove_writer(self._fd)
        self._armed = False
        self._fd = None
        self._out.clear()


def _close_opened_serial(opening: asyncio.Future[Any]) -> None:
    if opening.cancelled() or opening.exception() is not None:
        return
    with contextlib.suppress(Exception):
        opening.result().close()


class SerialMavlinkLink(_StreamLink):
    """serial:///dev/ttyX:BAUD via pyserial; reads with ``loop.add_reader``, never blocking.

    Writes go straight to the (non-blocking) descriptor through an :class:`FdWriter`
    (pyserial's own ``write`` spins on EAGAIN when ``write_timeout=0``).
    """

    def __init__(self, url: LinkUrl, codec: MavlinkCodec, name: str) -> None:
        super().__init__(url, codec, name)
        self._serial: Any = None
        self._fd: int | None = None
        self._lost: asyncio.Future[str] | None = None
        self._writer: FdWriter | None = None

    @classmethod
    async def open(cls, url: LinkUrl, codec: MavlinkCodec, name: str) -> SerialMavlinkLink:
        link = cls(url, codec, name)
        await link._start(f"cannot open {url.device}")
        return link

    async def _connect_once(self) -> None:
        # The open does termios ioctls (and may wait on a USB adapter): off the loop.
        # pyserial's SerialException is an OSError already.
        opening = asyncio.ensure_future(
            asyncio.to_thread(_open_serial, self.url.device, self.url.baud))
        try:
            ser = await asyncio.shield(opening)
        except asyncio.CancelledError:
            # closed while the thread opens the port: release it (and its lock) when it has
            opening.add_done_callback(_close_opened_serial)
            raise
        except ValueError as exc:  # a baud rate the driver refuses
            raise OSError(f"bad setting: {exc}") from exc
        loop = asyncio.get_running_loop()
        self.parser.reset()
        self._serial = ser
        self._fd = int(ser.fileno())
        self._lost = loop.create_future()
        self._writer = FdWriter(self._fd, on_error=self._on_write_error)
        loop.add_reader(self._fd, self._on_readable)

    @property
    def _connected(self) -> bool:
        return self._fd is not None

    async def _serve(self) -> str:
        lost = self._lost
        if lost is None:
            return "not open"
        return await lost

    def _on_write_error(self, reason: str) -> None:
        self.stats.send_errors += 1
        self._mark_lost(reason)

    def _mark_lost(self, reason: str) -> None:
        if self._fd is not None:
            asyncio.get_running_loop().remove_reader(self._fd)
        self._fd = None  # no more reads or writes until reopened
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        lost = self._lost
        if lost is not None and not lost.done():
            lost.set_result(reason)

    def _on_readable(self) -> None:
        fd = self._fd
        if fd is None:
            return
        try:
            data = os.read(fd, READ_CHUNK_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:  # EIO: the device (or the pty's other end) went away
            self._mark_lost(f"read failed: {os_reason(exc)}")
            return
        if not data:
            self._mark_lost("end of file")
            return
        self._received(data)

    def _write(self, frame: bytes) -> bool:
        writer = self._writer
        if writer is None:
            return False
        if not writer.write(frame):
            self.stats.dropped_out += 1
            return False
        return True

    def _disconnect(self) -> None:
        self._mark_lost("closed")
        ser, self._serial = self._serial, None
        if ser is not None:
            with contextlib.suppress(Exception):
                ser.close()


# -- factory ---------------------------------------------------------------------------------

async def open_link(url: LinkUrl, codec: MavlinkCodec, *, name: str,
                    on_message: MessageCallback | None = None,
                    on_frame: FrameCallback | None = None,
                    pin: PeerPin | None = None) -> MavlinkLink:
    """Open the link ``url`` describes; raises :class:`LinkError` if it cannot be opened.

    ``pin``: a UDP link sends only to the peer pinned from that identity (ignored by TCP and
    serial, whose far end is fixed).

    ``on_message`` / ``on_frame`` may also be set on the link afterwards (nothing is received
    before the caller next yields to the event loop).
    """
    link: MavlinkLink
    if url.scheme in ("udpin", "udpout"):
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
