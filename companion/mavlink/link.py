"""The MAVLink link interface (MavlinkLink: ``send``, ``on_message``, ``on_frame``, ``stats``,
``is_open``, ``close``) every transport implements, and LinkError, the one-line error of a link
that cannot be opened (companion.mavlink.links opens them)."""

from __future__ import annotations

import errno
import logging
import os
from abc import ABC, abstractmethod
from collections.abc import Callable

from companion.errors import CompanionError
from companion.mavlink.codec import (
    EncodeError,
    MavlinkCodec,
)
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.udp import LinkStats
from companion.mavlink.url import LinkUrl

log = logging.getLogger("companion.mavlink.links")

MessageCallback = Callable[[MAVLinkMessage], None]
FrameCallback = Callable[[bytes, bool], None]
"""``on_frame(frame, outgoing)``: one raw MAVLink frame, ``outgoing`` False for received."""


class LinkError(CompanionError):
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

