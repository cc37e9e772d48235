"""Stream links (TCP, and the serial link's base): streams carry no frame boundaries, so they
share StreamParser, an incremental parser that keeps state across reads and resynchronises
after a corrupt frame, and StreamLink, which reconnects with a 0.5-5 s (wall) backoff, jittered
per link (companion.backoff, seeded from the link's URL)."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import struct
from abc import abstractmethod
from dataclasses import dataclass

from companion.backoff import Backoff
from companion.mavlink.codec import (
    DecodedDatagram,
    MavlinkCodec,
    _bad_data_reason,
)
from companion.mavlink.dialect import MAVLinkBadData, MAVLinkError, MAVLinkMessage, mavlink2
from companion.mavlink.link import LinkError, MavlinkLink, os_reason
from companion.mavlink.udp import Address, LinkStats
from companion.mavlink.url import LinkUrl

log = logging.getLogger("companion.mavlink.links")

RECONNECT_MIN_WALL_S = 0.5
RECONNECT_MAX_WALL_S = 5.0
TCP_CONNECT_TIMEOUT_WALL_S = 5.0
READ_CHUNK_BYTES = 4096
MAX_OUT_BUFFER_BYTES = 64 * 1024
"""Unsent bytes a stream link keeps before it drops new frames (a slow UART, a stalled peer)."""
_COMPACT_AFTER_BYTES = 4096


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


class StreamLink(MavlinkLink):
    """A byte-stream link: connect, serve until the connection drops, reconnect with backoff."""

    stats: StreamLinkStats

    def __init__(self, url: LinkUrl, codec: MavlinkCodec, name: str) -> None:
        super().__init__(url, codec, name, StreamLinkStats())
        self.parser = StreamParser()
        self._closing = False
        self._supervisor: asyncio.Task[None] | None = None
        self._backoff = Backoff(RECONNECT_MIN_WALL_S, RECONNECT_MAX_WALL_S, seed=str(url))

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
            self._backoff.reset()
            while not self._closing:
                # wall backoff: never a hot loop on a dead peer
                await asyncio.sleep(self._backoff.next_delay_s())
                try:
                    await self._connect_once()
                except Exception as exc:  # OSError mostly; anything else: keep trying too
                    self._disconnect()
                    self.stats.connect_failures += 1
                    log.debug("%s: %s reconnect failed: %s", self.name, self.url, os_reason(exc))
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


class TcpMavlinkLink(StreamLink):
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
