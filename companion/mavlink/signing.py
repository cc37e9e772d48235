"""MAVLink 2 message signing: key files and pymavlink's signing state.

Key file: exactly 32 raw bytes, or 64 hexadecimal digits (an optional trailing newline is
allowed: ``openssl rand -hex 32 > uav1.key``). The file must be a regular file that neither
group nor others can read, write or execute (``mode & 0o077 == 0``, e.g. ``chmod 600``). Every
refusal is a one-line :class:`SigningKeyError` naming the file and never holding key bytes.
The key lives only in :class:`Signing` (whose ``repr`` hides it) and pymavlink's state.

Timestamps are MAVLink's: 10 µs units since 2015-01-01 00:00 UTC, from the wall clock, and
never decreasing (:meth:`Signing.bump_timestamp` before each packed frame), so a restarted
sender is not taken for a replay.

Incoming: with ``require`` only signed frames whose signature and timestamp check out are
accepted; unsigned frames are dropped except RADIO_STATUS, the one message the MAVLink
signing guide says a system may accept unsigned (a radio modem cannot sign its own link
reports). An unsigned HEARTBEAT is dropped too: a GCS that cannot sign cannot command this
vehicle, and its heartbeat must not keep a GCS-loss failsafe quiet either. Rejected frames are
counted by the codec as ``unsigned`` or ``bad_signature`` (wrong key, or a timestamp that went
backwards: a replay). Without ``require`` outgoing frames are signed and everything incoming is
accepted (pymavlink still counts bad signatures in ``signing.badsig_count``).
"""

from __future__ import annotations

import os
import stat
import string
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

KEY_BYTES = 32
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
ALLOWED_UNSIGNED_MSG_IDS = frozenset({109})  # RADIO_STATUS
_HEX = frozenset(string.hexdigits)


class SigningKeyError(ValueError):
    """A key file that cannot be used; the message is one line naming the file."""


def signing_timestamp(unix_s: float | None = None) -> int:
    """MAVLink signing timestamp (10 µs units since 2015-01-01 UTC) of a UNIX time (now)."""
    now = time.time() if unix_s is None else unix_s
    return int(max(0.0, now - SIGNING_EPOCH_UNIX_S) * 100_000)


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

    __slots__ = ("_key", "link_id", "require", "source")

    def __init__(self, key: bytes, *, link_id: int = 0, require: bool = True,
                 source: str = "") -> None:
        if len(key) != KEY_BYTES:
            raise SigningKeyError(f"signing key{' ' + source if source else ''}: "
                                  f"{len(key)} bytes, expected {KEY_BYTES}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"signing link_id must be 0..255, got {link_id}")
        self._key = bytes(key)
        self.link_id = link_id
        self.require = require
        self.source = source

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], *, link_id: int = 0,
                  require: bool = True) -> Signing:
        return cls(load_key(path), link_id=link_id, require=require, source=str(path))

    @classmethod
    def from_config(cls, config: Any) -> Signing:
        """From a :class:`companion.config.signing.SigningConfig`."""
        return cls.from_file(config.key_file, link_id=int(config.link_id),
                             require=bool(config.require))

    def __repr__(self) -> str:
        return (f"Signing(key_file={self.source!r}, link_id={self.link_id}, "
                f"require={self.require})")

    __str__ = __repr__

    def allow_unsigned(self) -> Callable[[Any, int], bool]:
        if self.require:
            return lambda _mav, msg_id: msg_id in ALLOWED_UNSIGNED_MSG_IDS
        return lambda _mav, _msg_id: True

    def apply(self, mav: Any, *, sign_outgoing: bool) -> None:
        """Set up a pymavlink ``MAVLink`` object: an encoder signs, a parser checks."""
        s = mav.signing
        s.secret_key = self._key
        s.sign_outgoing = sign_outgoing
        s.link_id = self.link_id
        s.timestamp = signing_timestamp()
        s.allow_unsigned_callback = self.allow_unsigned()

    @staticmethod
    def bump_timestamp(mav: Any) -> None:
        """Outgoing timestamps follow the wall clock and never go backwards."""
        s = mav.signing
        s.timestamp = max(int(s.timestamp), signing_timestamp())
