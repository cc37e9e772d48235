"""The serial link (``serial:///dev/ttyX:BAUD``): the device opened with pyserial
(non-blocking, exclusive lock), read with ``loop.add_reader``, written through FdWriter's
bounded buffer, and reopened with the stream links' backoff after an error."""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections.abc import Callable
from typing import Any

import serial

from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.link import os_reason
from companion.mavlink.stream import MAX_OUT_BUFFER_BYTES, READ_CHUNK_BYTES, StreamLink
from companion.mavlink.url import LinkUrl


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


class SerialMavlinkLink(StreamLink):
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
