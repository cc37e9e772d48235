"""systemd's notification protocol (sd_notify(3)), without a dependency: one datagram per
message to the AF_UNIX socket in ``$NOTIFY_SOCKET`` (a leading ``@`` is Linux's abstract
namespace). ``READY=1`` when the mission starts (``Type=notify``), ``WATCHDOG=1`` from the
guidance loop (``WatchdogSec=``: systemd kills and restarts a companion whose loop stalls),
``STOPPING=1`` on the way out. Without ``$NOTIFY_SOCKET`` (not under systemd) nothing is sent.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

from companion.clock import monotonic_s

LOG = logging.getLogger("companion.sd_notify")  # (its name before the move: logs unchanged)

WATCHDOG_PINGS_PER_TIMEOUT = 4
"""WATCHDOG=1 this many times per WatchdogSec: a ping never more than half of it apart even
when a tick runs late."""


class Notifier:
    """The service manager's notification socket (a no-op without one)."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self.address: str | bytes | None = None
        if address.startswith("@"):
            self.address = b"\0" + address[1:].encode()
        elif address.startswith("/"):
            self.address = address
        self.watchdog_interval_s: float | None = None
        usec, pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
        if self.address is not None and usec.isdigit() and int(usec) > 0 \
                and (not pid or pid == str(os.getpid())):
            self.watchdog_interval_s = int(usec) / 1e6 / WATCHDOG_PINGS_PER_TIMEOUT
        self._socket: socket.socket | None = None
        self._last_ping_s = -float("inf")
        self._failed = False

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, message: str) -> bool:
        """Send one message (``KEY=VALUE`` lines); False when there is no socket or it fails."""
        if self.address is None:
            return False
        try:
            if self._socket is None:
                self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                self._socket.setblocking(False)
            self._socket.sendto(message.encode(), self.address)
        except OSError as exc:
            if not self._failed:  # once: the watchdog would send it 20 times a second
                LOG.warning("sd_notify to %s failed: %s", os.environ.get("NOTIFY_SOCKET"),
                            exc.strerror or type(exc).__name__)
            self._failed = True
            return False
        return True

    def ready(self) -> bool:
        return self.notify("READY=1\nSTATUS=mission running")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def watchdog(self, now_s: float | None = None) -> bool:
        """``WATCHDOG=1`` if one is due (call it as often as you like)."""
        if self.watchdog_interval_s is None:
            return False
        now = monotonic_s() if now_s is None else now_s
        if now - self._last_ping_s < self.watchdog_interval_s:
            return False
        self._last_ping_s = now
        return self.notify("WATCHDOG=1")

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
