"""Logs: JSONL records in files, and structured one-line logs on stderr.

stderr lines look like ``2026-12-12T07:45:00.123Z info companion uav1: offboard confirmed
t_s=12.30 mode=[6, 0]`` so a journal (systemd) keeps them greppable.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import math
import shutil
import sys
import time
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TextIO

from companion.clock import monotonic_s
from companion.errors import CompanionError


def _clean(value: Any) -> Any:
    """JSON-safe: non-finite floats become null (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


_STRICT = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
_LENIENT = json.JSONEncoder(separators=(",", ":"))


def json_line(record: dict[str, Any]) -> str:
    """``json.dumps(_clean(record), separators=(",", ":"))``: a record is encoded as it is
    and walked by ``_clean`` only when it holds a non-finite float (the encoder refuses it)."""
    try:
        return _STRICT.encode(record)
    except ValueError:
        return _LENIENT.encode(_clean(record))


DEFAULT_MAX_FILE_BYTES = 100 * 1000 * 1000
"""100 MB: a 3-vehicle mission at 20 Hz logs ~27 kB of ticks a mission second (tick format 2;
54 kB in format 1), so one file holds about an hour and the default set of 5 about 5 hours."""
DEFAULT_FILES_KEPT = 5


@dataclass(frozen=True)
class Rotation:
    """Size-based rotation: ``ticks.jsonl`` fills up to ``max_bytes``, then becomes
    ``ticks.1.jsonl`` (the older ones shift to ``.2``, ``.3``, ...) and a fresh ``ticks.jsonl``
    starts; ``files`` files in all are kept (the active one included), the oldest deleted
    (only a writer's own: an earlier run's files are never deleted, see :func:`shift_set`).

    A record is never split: rotation happens between records, before the one that would
    overflow (a single record larger than ``max_bytes`` gets a file of its own).
    """

    max_bytes: int = DEFAULT_MAX_FILE_BYTES
    files: int = DEFAULT_FILES_KEPT

    def __post_init__(self) -> None:
        if self.max_bytes < 1 or self.files < 1:
            raise ValueError(f"rotation needs max_bytes >= 1 and files >= 1, got "
                             f"{self.max_bytes} and {self.files}")


def rotated_path(path: Path, index: int) -> Path:
    """The ``index``-th older file of ``path``'s set: ``ticks.jsonl`` -> ``ticks.2.jsonl``
    (index 0 is ``path`` itself)."""
    if index == 0:
        return path
    return path.with_name(f"{path.stem}.{index}{path.suffix}")


def rotated_set(path: Path) -> list[Path]:
    """The existing files of ``path``'s rotation set, oldest first (``path`` itself last).

    Numbers are followed from 1 up while the files exist, so a set is read whole and in the
    order it was written."""
    older: list[Path] = []
    index = 1
    while rotated_path(path, index).exists():
        older.append(rotated_path(path, index))
        index += 1
    return [*reversed(older), *([path] if path.exists() else [])]


def shift_set(path: Path, files: int, own_older: int | None = None,
              live_own: bool = True) -> list[Path]:
    """Rename ``path`` -> ``.1``, ``.1`` -> ``.2`` ... keeping ``files`` files of this
    writer's own; returns the files deleted. ``path`` must be closed.

    ``own_older``: how many of the older files (the newest ones, ``.1`` up) this writer made
    (None: all of them); the files above are an earlier run's and are never deleted, so once
    the own files reach the bound the oldest own one goes and the earlier ones keep their
    numbers. ``live_own`` False: ``path`` holds an earlier run's records too (appended to),
    so it moves up with the rest and nothing is deleted.
    """
    n = 0
    while rotated_path(path, n + 1).exists():
        n += 1
    own = n if own_older is None else own_older
    if not live_own or own < files - 1:  # room: everything moves up one
        for i in range(n, 0, -1):  # highest first, so nothing is overwritten
            rotated_path(path, i).rename(rotated_path(path, i + 1))
        path.rename(rotated_path(path, 1))
        return []
    deleted: list[Path] = []
    for i in range(own, files - 2, -1):  # the own files beyond the bound (path too if 1)
        rotated_path(path, i).unlink()
        deleted.append(rotated_path(path, i))
    for i in range(files - 2, 0, -1):
        rotated_path(path, i).rename(rotated_path(path, i + 1))
    if files >= 2:
        path.rename(rotated_path(path, 1))
    return deleted


def rotation_event(path: Path, closed_bytes: int, rotations: int, deleted: list[Path]
                   ) -> dict[str, Any]:
    """What a log reports when it rotates (the ``on_rotate`` callback's argument): its name,
    the bytes of the file it closed, its rotations so far and the oldest files it deleted."""
    return {"log": path.name, "bytes": closed_bytes, "rotations": rotations,
            "deleted": [p.name for p in deleted]}


def start_new_file(path: Path) -> None:
    """Make room for a fresh ``path``: an earlier run's non-empty file and its older files
    move one number up (``uav1.tlog`` -> ``uav1.1.tlog``), nothing is deleted or truncated."""
    if path.exists() and path.stat().st_size > 0:
        shift_set(path, 0, live_own=False)


class FolderInUseError(CompanionError, ValueError):
    """An output folder that holds an earlier run's files (refused without ``--force`` or
    ``--resume``), or that is not a folder, or that ``--force`` may not clear."""


def folder_entries(path: Path, ignore: Collection[str] = ()) -> list[str]:
    """The names in folder ``path`` (sorted; none when it does not exist), but ``ignore``."""
    if not path.exists():
        return []
    if not path.is_dir():
        raise FolderInUseError(f"{path}: not a folder")
    return sorted(p.name for p in path.iterdir() if p.name not in ignore)


def _named(names: list[str], shown: int = 4) -> str:
    more = len(names) - shown
    return ", ".join(names[:shown]) + (f" and {more} more" if more > 0 else "")


def refuse_used_folder(path: Path, names: list[str], *, option: str,
                       resume: str | None = None) -> FolderInUseError:
    """The one-line refusal of a folder that holds ``names`` (an earlier run's files): it
    names the folder and what to do (``--force``, and ``resume`` when a run can go on)."""
    choices = "--force clears it first"
    if resume is not None:
        choices = f"--resume {resume}, {choices}"
    return FolderInUseError(f"{option} {path}: not empty ({_named(names)}): one run, one "
                            f"folder; {choices}, or give a new folder")


RUN_FILES = frozenset({
    "metrics.json", "scenario.resolved.json", "trajectory.csv", "companion.json",
    "companion.yaml", "events.jsonl", "ticks.jsonl", "state.json", "replay.json",
    "replay.jsonl", "faults.json", "suite.json", "truth.csv", "summary.json",
})
"""Files that only a run of this project writes: ``--force`` clears a folder holding one of
them (at its top or one folder down), never a folder of something else."""


def _is_run_entry(entry: Path) -> bool:
    name = entry.name
    return name in RUN_FILES or name.endswith(".tlog") or name.startswith("stub-")


def looks_like_a_run(path: Path) -> bool:
    """``path`` holds what a run of this project wrote (RUN_FILES, a tlog, a stub's folder),
    at its top or in one of its folders (a fault matrix's rows, a suite's scenarios)."""
    for entry in path.iterdir():
        if _is_run_entry(entry):
            return True
        if entry.is_dir() and not entry.is_symlink() and any(
                _is_run_entry(inner) for inner in entry.iterdir()):
            return True
    return False


def clear_folder(path: Path, *, keep: Collection[str] = ()) -> list[str]:
    """``--force``: delete everything in folder ``path`` but the names in ``keep`` (the
    folder itself stays, with its owner and mode); returns what was deleted. Refused (a
    FolderInUseError) for the file system's root, the home folder, a folder that holds the
    working directory and a folder with nothing a run writes (``looks_like_a_run``): a
    mistyped ``--out configs --force`` must not delete the configs."""
    resolved = path.resolve()
    cwd = Path.cwd().resolve()
    if (resolved == Path(resolved.anchor) or resolved == Path.home().resolve()
            or cwd == resolved or resolved in cwd.parents):
        raise FolderInUseError(f"{path}: --force will not clear the root, the home folder "
                               "or a folder that holds the working directory")
    if not looks_like_a_run(resolved):
        raise FolderInUseError(f"{path}: --force clears only a folder an earlier run wrote, "
                               "and this one holds none of a run's files (metrics.json, "
                               "ticks.jsonl, a tlog, stub-N/, ...); give a new folder")
    deleted = []
    for entry in sorted(resolved.iterdir()):
        if entry.name in keep:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
        deleted.append(entry.name)
    return deleted


def prepare_output_folder(path: Path, *, force: bool = False, option: str = "--out",
                          keep: Collection[str] = ()) -> list[str]:
    """One run, one folder: a missing or empty ``path`` is created; one that holds an earlier
    run's files is refused (FolderInUseError, one line naming the folder and ``--force``)
    unless ``force``, which clears it first (everything but ``keep``). Returns the names
    cleared."""
    names = folder_entries(path, keep)
    cleared: list[str] = []
    if names:
        if not force:
            raise refuse_used_folder(path, names, option=option)
        cleared = clear_folder(path, keep=keep)
    path.mkdir(parents=True, exist_ok=True)
    return cleared


def out_folder_problem(out: Path, *, force: bool) -> str | None:
    """``prepare_output_folder`` for a command's ``--out``: the one-line problem (without the
    command's prefix) when the folder cannot take the run, else None."""
    try:
        prepare_output_folder(out, force=force)
    except FolderInUseError as exc:
        return str(exc)
    except OSError as exc:
        return f"--out {out}: {exc.strerror or exc}"
    return None


ErrorHook = Callable[[dict[str, Any]], None]


def failure_info(path: Path, op: str, exc: OSError) -> dict[str, Any]:
    """What a log writer reports when the OS refused it (a full disk: ENOSPC)."""
    return {"log": path.name, "op": op,
            "errno": errno.errorcode.get(exc.errno or 0, exc.errno),
            "problem": exc.strerror or str(exc)}


def abandon_log(f: IO[Any] | None, path: Path, op: str, exc: OSError,
                on_error: ErrorHook | None) -> str:
    """A log writer the OS refused (``op`` on ``path``): close its file (the buffered rest
    cannot be written either), report once through ``on_error``; returns the failure text."""
    if f is not None:
        with contextlib.suppress(OSError):
            f.close()
    if on_error is not None:
        on_error(failure_info(path, op, exc))
    return f"{op}: {exc}"


def jsonl_lines(path: Path) -> Iterator[str]:
    """Every line of ``path``'s rotation set, oldest file first."""
    for part in rotated_set(path):
        with part.open(encoding="utf-8") as f:
            yield from f


class JsonlError(CompanionError, ValueError):
    """A line of a JSONL file is not JSON (``skip_bad=False``)."""


def read_jsonl(path: Path, *, rotated: bool = True,
               skip_bad: bool = False) -> Iterator[dict[str, Any]]:
    """The project's one JSONL reader: every record of ``path``, lazily.

    ``rotated``: ``path``'s whole rotation set, oldest file first (``ticks.2.jsonl``,
    ``ticks.1.jsonl``, ``ticks.jsonl``); with no file at all, opening ``path`` raises
    FileNotFoundError. Otherwise ``path`` alone.
    ``skip_bad``: a line that is not JSON (blank, or torn by a killed writer, which a restarted
    JsonlLog ends with a newline, so it may be mid-file) is skipped; otherwise it raises
    :class:`JsonlError` (a ValueError) naming the file and the line number.
    """
    parts = (rotated_set(path) or [path]) if rotated else [path]
    for part in parts:
        with part.open(encoding="utf-8") as f:
            for lineno, line in enumerate(f, 1):
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    if skip_bad:
                        continue
                    raise JsonlError(f"{part}: line {lineno}: not JSON") from None
                yield rec


RotateHook = Callable[[dict[str, Any]], None]


class JsonlLog:
    """Append-only JSONL file, flushed at least once a second (wall) and on close, rotated by
    size (``rotation``; None: never). ``on_rotate(info)`` is called after each rotation, with
    the new file open, so it may write (an event into this very log included).

    An existing file is appended to (a restart continues the mission's record; a line torn by
    a crash is ended first), and its rotated older files are never deleted by this writer's
    rotations. An OSError (a full disk) stops the log: the file is closed, ``failed`` says
    why and ``on_error(info)`` is called once; later writes are dropped, never raised.
    """

    def __init__(self, path: Path, flush_every_s: float = 1.0, *,
                 rotation: Rotation | None = None, on_rotate: RotateHook | None = None,
                 on_error: ErrorHook | None = None) -> None:
        self.path = path
        self.rotation = rotation
        self.on_rotate = on_rotate
        self.on_error = on_error
        self.failed: str | None = None
        self._flush_every_s = flush_every_s
        self._last_flush = monotonic_s()
        self.records = 0
        self.bytes_written = 0
        self.rotations = 0
        self.files_deleted = 0
        self._own_older = 0
        self._file: TextIO | None = None
        self._size = 0
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._live_own = not (path.exists() and path.stat().st_size > 0)
            self._file = path.open("a", encoding="utf-8")
            self._size = self._file.tell()
            if self._size > 0 and not _ends_with_newline(path):
                self._file.write("\n")  # a line torn by a crash: the next record starts clean
                self._size += 1
        except OSError as exc:
            self._fail("open", exc)

    def write(self, record: dict[str, Any]) -> None:
        if self._file is None:
            return
        line = json_line(record) + "\n"
        size = len(line)  # ASCII: the encoder escapes everything else
        rot = self.rotation
        try:
            if rot is not None and self._size > 0 and self._size + size > rot.max_bytes:
                self._rotate(rot)
                if self._file is None:
                    return
            self._file.write(line)
            self._size += size
            self.bytes_written += size
            self.records += 1
            now = monotonic_s()
            if now - self._last_flush >= self._flush_every_s:
                self._file.flush()
                self._last_flush = now
        except OSError as exc:
            self._fail("write", exc)

    def _rotate(self, rot: Rotation) -> None:
        assert self._file is not None
        closed_bytes = self._size
        self._file.close()
        self._file = None
        deleted = shift_set(self.path, rot.files, self._own_older, self._live_own)
        if self._live_own:
            self._own_older = min(self._own_older + 1, rot.files - 1)
        self._live_own = True
        self._file = self.path.open("a", encoding="utf-8")
        self._size = 0
        self._last_flush = monotonic_s()
        self.rotations += 1
        self.files_deleted += len(deleted)
        if self.on_rotate is not None:
            self.on_rotate(rotation_event(self.path, closed_bytes, self.rotations, deleted))

    def _fail(self, op: str, exc: OSError) -> None:
        f, self._file = self._file, None
        self.failed = abandon_log(f, self.path, op, exc, self.on_error)

    def stats(self) -> dict[str, Any]:
        return {"records": self.records, "bytes": self.bytes_written,
                "rotations": self.rotations, "files_deleted": self.files_deleted,
                "failed": self.failed}

    def close(self) -> None:
        if self._file is None:
            return
        try:
            self._file.close()  # (flushes)
        except OSError as exc:
            self._fail("close", exc)
        self._file = None


def _ends_with_newline(path: Path) -> bool:
    with path.open("rb") as f:
        f.seek(-1, 2)
        return f.read(1) == b"\n"


class _OneLine(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
        fields = getattr(record, "fields", None) or {}
        extra = " ".join(f"{k}={json.dumps(_clean(v))}" for k, v in fields.items())
        line = (f"{stamp}.{int(record.msecs):03d}Z {record.levelname.lower()} "
                f"{record.name} {record.getMessage()}")
        if extra:
            line += " " + extra
        if record.exc_info:
            line += " exc=" + json.dumps(self.formatException(record.exc_info))
        return line


def setup_stderr_logging(level: str = "info", stream: TextIO | None = None) -> None:
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(_OneLine())
    root = logging.getLogger("companion")
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    root.propagate = False
