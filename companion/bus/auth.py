"""Operator input on the bus is authenticated in the application, not by the broker's ACL.

A signed payload (``cmd``, ``obstacles``) is a JSON object whose last member is
``"mac": "<64 lowercase hex digits>"``: HMAC-SHA256, keyed with the operator key, of the exact
bytes of the object without that member (the *body*: the payload with ``,"mac":"..."`` cut
out before the closing brace). No canonical form is needed: the receiver MACs the bytes it
then parses. A tool signs with ``body[:-1] + b',"mac":"' + hexmac + b'"}'``
(:func:`sign_payload`). The body names the fleet, the address, a sequence number and a time
stamp (companion.bus.messages), so a captured message cannot be replayed into another fleet,
re-addressed, re-ordered or kept for later.

The key file (``bus.operator_key_file``) holds 32 raw bytes or 64 hex digits, like a MAVLink
signing key, mode 0600; its bytes are never logged.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import re
import stat
from pathlib import Path

from companion.bus.topics import Kind
from companion.errors import CompanionError

SIGNED_KINDS: frozenset[Kind] = frozenset({"cmd", "obstacles"})
KEY_BYTES = 32
MAC_HEX_DIGITS = 64
_SUFFIX_RE = re.compile(rb',\s*"mac"\s*:\s*"([0-9a-f]{64})"\s*}\s*\Z')


class OperatorKeyError(CompanionError, ValueError):
    """The operator key file cannot be used (one line, never the key bytes)."""


def mac_hex(body: bytes, key: bytes) -> str:
    return hmac.new(key, body, hashlib.sha256).hexdigest()


def sign_payload(body: bytes, key: bytes) -> bytes:
    """The wire payload of a JSON object ``body`` (ending in ``}``): body plus its MAC."""
    body = body.rstrip()
    if not body.endswith(b"}") or body[:-1].rstrip().endswith(b"{"):
        raise ValueError("a signed payload must be a non-empty JSON object")
    return body[:-1] + b',"mac":"' + mac_hex(body, key).encode() + b'"}'


def split_signed(payload: bytes) -> tuple[bytes, str] | None:
    """``(body, mac)`` of a signed payload, or None if it does not end in a ``mac`` member."""
    m = _SUFFIX_RE.search(payload)
    if m is None:
        return None
    return payload[:m.start()] + b"}", m.group(1).decode()


def verify(body: bytes, mac: str, key: bytes) -> bool:
    return hmac.compare_digest(mac_hex(body, key), mac)


def read_operator_key(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte operator key in ``path``; raises OperatorKeyError (one line, no bytes)."""
    p = Path(path)
    where = f"bus.operator_key_file {p}"
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise OperatorKeyError(f"{where}: not a regular file")
        data = p.read_bytes()
    except OSError as exc:
        raise OperatorKeyError(f"{where}: cannot read it "
                               f"({exc.strerror or type(exc).__name__})") from None
    if st.st_mode & 0o077:
        raise OperatorKeyError(f"{where}: mode {stat.S_IMODE(st.st_mode):04o} lets group or "
                               "others read it; chmod 600 it")
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES and re.fullmatch(rb"[0-9a-fA-F]+", text):
        return bytes.fromhex(text.decode("ascii"))
    raise OperatorKeyError(f"{where}: holds {len(data)} bytes; expected {KEY_BYTES} raw bytes "
                           f"or {2 * KEY_BYTES} hex digits")
