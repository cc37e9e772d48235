"""Telemetry logs (tlog) in pymavlink's format, both directions, and their JSON sidecar.

A tlog is a sequence of records: an 8-byte big-endian UNIX timestamp in microseconds whose two
low bits are cleared (pymavlink stores a link number there) and one raw MAVLink frame, exactly
what ``mavutil``'s ``setup_logfile`` writes for received messages (mavlink-notes 5.5).
mavutil logs only what it receives; :class:`TlogWriter` logs both directions, hooked to a
link's ``on_frame``. Per the MAVLink signing spec, SETUP_SIGNING frames (they carry the key)
are never written and signatures are stripped from signed frames.

:func:`read_tlog` reads a tlog back with the project's dialect (pymavlink's parser, the same
record walk as ``mavutil.mavlogfile``); the files are also read by ``mavlogdump.py``.
With a :class:`~companion.logs.Rotation` the writer rotates by size like the JSONL logs
(``uav1.tlog`` -> ``uav1.1.tlog`` ..., between records, so every file is a valid tlog on its
own); a restart starts a new file the same way; :func:`read_tlog_set` reads a set back in
order.
The sidecar (``<name>.tlog.json``) holds what the frames cannot: the mission epoch, the time
scale and the resolved configuration, as the caller provides them.
"""

from __future__ import annotations

import asyncio
import json
import os
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from companion import clock
from companion.logs import (
    ErrorHook,
    RotateHook,
    Rotation,
    abandon_log,
    rotated_set,
    rotation_event,
    shift_set,
    start_new_file,
)
from companion.mavlink.dialect import MAVLinkBadData, MAVLinkError, MAVLinkMessage, mavlink2

FLUSH_PERIOD_WALL_S = 1.0
SETUP_SIGNING_MSG_ID = 256
_STAMP = struct.Struct(">Q")
_V2_MAGIC = 0xFD
_V2_HEADER_BYTES = 10
_CRC_BYTES = 2
_SIGNATURE_BYTES = 13
_IFLAG_SIGNED = 0x01


def tlog_timestamp_us(unix_s: float) -> int:
    """The record header value for a UNIX time: µs with the two link bits cleared."""
    return int(unix_s * 1e6) & ~3


def frame_msg_id(frame: bytes) -> int | None:
    """Message id of a raw MAVLink 1 or 2 frame, None if it is too short to tell."""
    if len(frame) >= _V2_HEADER_BYTES and frame[0] == _V2_MAGIC:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if len(frame) >= 6 and frame[0] == 0xFE:
        return frame[5]
    return None


def strip_signature(frame: bytes) -> bytes:
    """A signed MAVLink 2 frame without its signature (flag cleared, CRC recomputed).

    Frames that are not signed, or whose message is unknown to the dialect (no CRC_EXTRA to
    recompute the checksum with), come back unchanged.
    """
    if len(frame) < _V2_HEADER_BYTES or frame[0] != _V2_MAGIC or not frame[2] & _IFLAG_SIGNED:
        return frame
    msg_id = frame_msg_id(frame)
    msg_class = mavlink2.mavlink_map.get(msg_id) if msg_id is not None else None
    payload_len = frame[1]
    end = _V2_HEADER_BYTES + payload_len
    if msg_class is None or len(frame) < end + _CRC_BYTES + _SIGNATURE_BYTES:
        return frame
    header = bytearray(frame[:_V2_HEADER_BYTES])
    header[2] &= ~_IFLAG_SIGNED & 0xFF
    body = bytes(header) + frame[_V2_HEADER_BYTES:end]
    crc = mavlink2.x25crc(body[1:])
    crc.accumulate(struct.pack("B", msg_class.crc_extra))
    return body + struct.pack("<H", crc.crc)


class TlogWriter:
    """Appends frames to a tlog; use :meth:`on_frame` as a link's ``on_frame`` hook.

    Writes are buffered and flushed at least once a second (on the next write, and by a timer
    when an event loop is running) and on :meth:`close`; the page-cache writes of a buffered
    file are short enough for the event loop. Each writer starts a fresh file: an earlier
    run's file and its rotated set move one number up (``uav1.tlog`` -> ``uav1.1.tlog``) and
    are never deleted or truncated, so a set read oldest first holds every run in order;
    ``rotation`` rotates by size (deleting only this writer's oldest files), calling
    ``on_rotate(info)`` after each rotation. An OSError (a full disk) stops the log: the
    file is closed, ``failed`` says why and ``on_error(info)`` is called once.
    """

    def __init__(self, path: str | os.PathLike[str], *,
                 wall_clock_s: Callable[[], float] = clock.wall_s,
                 monotonic_s: Callable[[], float] = clock.monotonic_s,
                 rotation: Rotation | None = None, on_rotate: RotateHook | None = None,
                 on_error: ErrorHook | None = None) -> None:
        self.path = Path(path)
        self.rotation = rotation
        self.on_rotate = on_rotate
        self.on_error = on_error
        self.failed: str | None = None
        self._size = 0
        self._own_older = 0
        self.bytes_written = 0
        self.rotations = 0
        self.files_deleted = 0
        self._wall_clock_s = wall_clock_s
        self._monotonic_s = monotonic_s
        self._last_flush_s = monotonic_s()
        self._flush_timer: asyncio.TimerHandle | None = None
        self.frames_written = 0
        self.frames_in = 0
        self.frames_out = 0
        self.frames_skipped = 0
        """SETUP_SIGNING frames and anything that is not a frame."""
        self._file: IO[bytes] | None = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            start_new_file(self.path)
            self._file = open(self.path, "ab")  # noqa: SIM115 (closed in close())
        except OSError as exc:
            self._fail("open", exc)

    @property
    def closed(self) -> bool:
        return self._file is None

    def on_frame(self, frame: bytes, outgoing: bool) -> None:
        """Record one frame (the ``on_frame(frame, outgoing)`` link hook)."""
        self.write(frame, outgoing=outgoing)

    def write(self, frame: bytes, *, outgoing: bool = False,
              unix_s: float | None = None) -> bool:
        """Record one frame at ``unix_s`` (default now); False if skipped or closed."""
        f = self._file
        if f is None:
            return False
        msg_id = frame_msg_id(frame)
        if msg_id is None or msg_id == SETUP_SIGNING_MSG_ID:
            self.frames_skipped += 1  # the signing key must never reach a log
            return False
        stamp = tlog_timestamp_us(self._wall_clock_s() if unix_s is None else unix_s)
        record = _STAMP.pack(stamp) + strip_signature(bytes(frame))
        rot = self.rotation
        try:
            if rot is not None and self._size > 0 and self._size + len(record) > rot.max_bytes:
                f = self._rotate(rot)
            f.write(record)
        except OSError as exc:
            self._fail("write", exc)
            return False
        self._size += len(record)
        self.bytes_written += len(record)
        self.frames_written += 1
        if outgoing:
            self.frames_out += 1
        else:
            self.frames_in += 1
        if self._monotonic_s() - self._last_flush_s >= FLUSH_PERIOD_WALL_S:
            self.flush()
        elif self._flush_timer is None:
            self._arm_timer()
        return True

    def _rotate(self, rot: Rotation) -> IO[bytes]:
        assert self._file is not None
        closed_bytes = self._size
        self._file.close()
        self._file = None
        deleted = shift_set(self.path, rot.files, self._own_older)
        self._own_older = min(self._own_older + 1, rot.files - 1)
        f: IO[bytes] = open(self.path, "ab")  # noqa: SIM115 (closed in close())
        self._file = f
        self._size = 0
        self.rotations += 1
        self.files_deleted += len(deleted)
        if self.on_rotate is not None:
            self.on_rotate(rotation_event(self.path, closed_bytes, self.rotations, deleted))
        return f

    def _fail(self, op: str, exc: OSError) -> None:
        if self._flush_timer is not None:
            self._flush_timer.cancel()
            self._flush_timer = None
        f, self._file = self._file, None
        self.failed = abandon_log(f, self.path, op, exc, self.on_error)

    def _arm_timer(self) -> None:
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return  # no loop: flushed on the next write after a second, and on close
        self._flush_timer = loop.call_later(FLUSH_PERIOD_WALL_S, self.flush)

    def flush(self) -> None:
        if self._flush_timer is not None:
            self._flush_timer.cancel()
            self._flush_timer = None
        if self._file is not None:
            try:
                self._file.flush()
            except OSError as exc:
                self._fail("flush", exc)
        self._last_flush_s = self._monotonic_s()

    def close(self) -> None:
        if self._file is None:
            return
        self.flush()
        if self._file is None:
            return
        try:
            self._file.close()
        except OSError as exc:
            self._fail("close", exc)
        self._file = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def sidecar_path(tlog_path: str | os.PathLike[str]) -> Path:
    """Where a tlog's sidecar goes: ``run.tlog`` -> ``run.tlog.json``."""
    path = Path(tlog_path)
    return path.with_name(path.name + ".json")


def write_sidecar(path: str | os.PathLike[str], data: dict[str, Any]) -> Path:
    """Write the sidecar JSON (epoch, time scale, resolved config: the caller's dict).

    Written to a temporary file and renamed, so a reader never sees half a file. Values JSON
    cannot hold (paths, enums, datetimes) are written as their ``str()``.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")
    os.replace(tmp, target)
    return target


def read_sidecar(path: str | os.PathLike[str]) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(Path(path).read_text())
    return data


def read_tlog(path: str | os.PathLike[str]) -> Iterator[tuple[float, MAVLinkMessage]]:
    """(UNIX seconds, message) for every decodable record, in file order.

    Walks the records like ``mavutil.mavlogfile``: an 8-byte stamp, then the parser reads
    exactly the bytes the frame header asks for. Corrupt frames are skipped; a truncated last
    record (a log cut by a crash) ends the iteration.
    """
    parser = mavlink2.MAVLink(None, 0, 0)
    parser.robust_parsing = True
    with open(path, "rb") as f:
        while True:
            stamp = f.read(_STAMP.size)
            if len(stamp) < _STAMP.size:
                return
            t_s = _STAMP.unpack(stamp)[0] * 1e-6
            msg = _read_one(parser, f)
            if msg is None:
                return
            if isinstance(msg, MAVLinkBadData | mavlink2.MAVLink_unknown):
                continue
            yield t_s, msg


def read_tlog_set(path: str | os.PathLike[str]) -> Iterator[tuple[float, MAVLinkMessage]]:
    """:func:`read_tlog` over ``path``'s rotation set, oldest file first."""
    for part in rotated_set(Path(path)) or [Path(path)]:  # none: fails as read_tlog
        yield from read_tlog(part)


def _read_one(parser: Any, f: IO[bytes]) -> MAVLinkMessage | None:
    """The next frame's message (BAD_DATA if undecodable), None at the end of the file."""
    while True:
        chunk = f.read(parser.bytes_needed())
        try:
            msg: MAVLinkMessage | None = parser.parse_char(chunk)
        except (MAVLinkError, struct.error, ValueError, IndexError, TypeError,
                UnicodeDecodeError) as exc:
            return MAVLinkBadData(b"", f"decode error: {type(exc).__name__}")
        if msg is not None:
            return msg
        if not chunk:
            return None
