"""MAVLink 2 message signing: key files and pymavlink's signing state.

A key file (32 raw bytes or 64 hex digits, readable by its owner only) is refused in one line
that never holds key bytes; the key lives only in :class:`Signing` and pymavlink's state.
Outgoing timestamps never decrease, and a :class:`TimestampStore` reservation on disk keeps
them above those of a previous process. With ``require``, unsigned frames are dropped except
``unsigned_msg_ids``. Key files, timestamps and the incoming rules: mavlink-notes 5.6."""

from __future__ import annotations

import contextlib
import logging
import os
import stat
import string
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.clock import wall_s
from companion.errors import CompanionError

KEY_BYTES = 32
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
# ArduPilot libraries/GCS_MAVLink/GCS_Signing.cpp accept_unsigned_callback (stored copy
# 006b972): RADIO_STATUS and the legacy RADIO (166, not modelled) pass unsigned, and all of
# the USB channel 0 (no USB link here)
ALLOWED_UNSIGNED_MSG_IDS = frozenset({109})  # RADIO_STATUS
_HEX = frozenset(string.hexdigits)
TICKS_PER_S = 100_000  # signing timestamp units (10 µs) per second
RESERVE_S = 60.0
"""How far ahead of the newest outgoing timestamp the persisted reservation reaches: a write
(with fsync) every RESERVE_S / 2 at most, and a restart at most this far ahead of the clock."""

SIGNING_STATE_SUFFIX = ".signing-timestamp"
"""LOGDIR/<vehicle><suffix>: the vehicle link's reservation (written by the service)."""

LOG = logging.getLogger(__name__)


class SigningKeyError(CompanionError, ValueError):
    """A key file that cannot be used; the message is one line naming the file."""


def signing_timestamp(unix_s: float | None = None) -> int:
    """MAVLink signing timestamp (10 µs units since 2015-01-01 UTC) of a UNIX time (now)."""
    now = wall_s() if unix_s is None else unix_s
    return int(max(0.0, now - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)


class TimestampStore:
    """The persisted reservation of one signer: a file holding one decimal timestamp,
    replaced atomically (temporary file, fsync, rename, fsync of the folder). It must live
    where the service can write (its log folder), not next to the read-only key."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.write_failed = False

    def load(self) -> int | None:
        """The reservation, or None (no file yet, or unreadable: logged)."""
        try:
            text = self.path.read_text(encoding="ascii").strip()
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as exc:
            LOG.warning("signing timestamp file %s: cannot read it (%s); starting from the "
                        "clock", self.path, type(exc).__name__)
            return None
        if not text.isdigit() or len(text) > 20:
            LOG.warning("signing timestamp file %s: not a timestamp; starting from the clock",
                        self.path)
            return None
        return int(text)

    def save(self, timestamp: int) -> bool:
        """Write ``timestamp``; False (logged once) when the disk refuses: signing goes on,
        a restart then relies on the clock alone."""
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, f"{timestamp}\n".encode("ascii"))
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
            dir_fd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)
        except OSError as exc:
            if not self.write_failed:
                LOG.warning("signing timestamp file %s: cannot write it (%s); a restart with "
                            "the clock behind may be taken for a replay", self.path,
                            exc.strerror or type(exc).__name__)
            self.write_failed = True
            with contextlib.suppress(OSError):
                tmp.unlink()
            return False
        self.write_failed = False
        return True


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte secret in ``path``; raises SigningKeyError (one line, no key bytes)."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise SigningKeyError(f"signing key file {p}: cannot read it "
                              f"({exc.strerror or type(exc).__name__})") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningKeyError(f"signing key file {p}: not a regular file")
    if st.st_mode & 0o077:
        raise SigningKeyError(f"signing key file {p}: mode {stat.S_IMODE(st.st_mode):04o} lets "
                              "group or others access it; chmod 600 it")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"signing key file {p}: cannot read it "
                              f"({exc.strerror or type(exc).__name__})") from None
    if len(data) == KEY_BYTES:
        return data
    text = data[:-1] if data.endswith(b"\n") else data
    text = text[:-1] if text.endswith(b"\r") else text
    if len(text) == 2 * KEY_BYTES and all(chr(b) in _HEX for b in text):
        return bytes.fromhex(text.decode("ascii"))
    raise SigningKeyError(f"signing key file {p}: holds {len(data)} bytes; expected "
                          f"{KEY_BYTES} raw bytes or {2 * KEY_BYTES} hex digits")


class Signing:
    """A secret key with the link id and policy it is used with; applied to pymavlink."""

    __slots__ = ("_key", "_reserved", "link_id", "require", "source", "store",
                 "unsigned_msg_ids")

    def __init__(self, key: bytes, *, link_id: int = 0, require: bool = True,
                 source: str = "", store: TimestampStore | None = None,
                 unsigned_msg_ids: frozenset[int] = ALLOWED_UNSIGNED_MSG_IDS) -> None:
        if len(key) != KEY_BYTES:
            raise SigningKeyError(f"signing key{' ' + source if source else ''}: "
                                  f"{len(key)} bytes, expected {KEY_BYTES}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"signing link_id must be 0..255, got {link_id}")
        self._key = bytes(key)
        self.link_id = link_id
        self.require = require
        self.source = source
        self.store = store
        self.unsigned_msg_ids = unsigned_msg_ids
        """Message ids accepted unsigned under ``require``."""
        self._reserved = store.load() if store is not None else None

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], *, link_id: int = 0,
                  require: bool = True) -> Signing:
        return cls(load_key(path), link_id=link_id, require=require, source=str(path))

    @classmethod
    def from_config(cls, config: Any, store: TimestampStore | None = None, *,
                    unsigned_msg_ids: frozenset[int] = ALLOWED_UNSIGNED_MSG_IDS) -> Signing:
        """From a :class:`companion.config.signing.SigningConfig`."""
        return cls(load_key(config.key_file), link_id=int(config.link_id),
                   require=bool(config.require), source=str(config.key_file), store=store,
                   unsigned_msg_ids=unsigned_msg_ids)

    def start_timestamp(self) -> int:
        """The first outgoing timestamp: the clock's, or past the persisted reservation."""
        now = signing_timestamp()
        return now if self._reserved is None else max(now, self._reserved + 1)

    def __repr__(self) -> str:
        return (f"Signing(key_file={self.source!r}, link_id={self.link_id}, "
                f"require={self.require})")

    __str__ = __repr__

    def allow_unsigned(self) -> Callable[[Any, int], bool]:
        if self.require:
            allowed = self.unsigned_msg_ids
            return lambda _mav, msg_id: msg_id in allowed
        return lambda _mav, _msg_id: True

    def apply(self, mav: Any, *, sign_outgoing: bool) -> None:
        """Set up a pymavlink ``MAVLink`` object: an encoder signs, a parser checks."""
        s = mav.signing
        s.secret_key = self._key
        s.sign_outgoing = sign_outgoing
        s.link_id = self.link_id
        s.timestamp = self.start_timestamp()
        s.allow_unsigned_callback = self.allow_unsigned()
        if sign_outgoing:
            self._reserve(int(s.timestamp))

    @staticmethod
    def bump_timestamp(mav: Any) -> None:
        """Outgoing timestamps follow the wall clock and never go backwards."""
        s = mav.signing
        s.timestamp = max(int(s.timestamp), signing_timestamp())

    def advance(self, mav: Any) -> None:
        """Before each signed frame: :meth:`bump_timestamp`, and renew the persisted
        reservation before the timestamps reach it."""
        self.bump_timestamp(mav)
        self._reserve(int(mav.signing.timestamp))

    def _reserve(self, timestamp: int) -> None:
        if self.store is None:
            return
        half = int(RESERVE_S / 2 * TICKS_PER_S)
        if self._reserved is not None and timestamp + half <= self._reserved:
            return
        reservation = timestamp + int(RESERVE_S * TICKS_PER_S)
        self.store.save(reservation)  # on failure too: retried half a reservation later
        self._reserved = reservation
