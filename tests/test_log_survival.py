"""Logs survive what happens to the process (issue 13, defects 2 and 6): a second companion
refused by the folder lock touches no file, a restart keeps every byte of the earlier run's
logs (tlogs start a new file, JSONL appends, rotation deletes only a writer's own files), and
a writer the OS refuses (a full disk) stops with one event while the guidance goes on."""

from __future__ import annotations

import errno
import hashlib
import json
import logging
from pathlib import Path
from typing import Any

import pytest

from companion.config.companion import CompanionConfig
from companion.exit_codes import ExitCode
from companion.fleet import service_restarts
from companion.fleet.run_state import LOCK_FILE, RunLock
from companion.fleet.service import FleetService
from companion.logs import JsonlLog, Rotation, rotated_set, shift_set
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.tlog import TlogWriter, read_tlog_set
from sim.fleet.ports import free_udp_port

CODEC = MavlinkCodec(1, 1)


def _frame(i: int) -> bytes:
    return CODEC.pack(CODEC.encoder.named_value_int_encode(0, b"seq", i))


def _config(*, small_files: bool = True) -> CompanionConfig:
    return CompanionConfig.model_validate({
        "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]},
        "vehicles": [{"name": "uav1", "link": f"udpin://127.0.0.1:{free_udp_port()}",
                      "sysid": 1}],
        # rotates every 2 kB, keeping 2 files of each run
        "logging": {"max_file_mb": 0.002, "files_kept": 2} if small_files else {}})


def _set_bytes(path: Path) -> bytes:
    """A log's rotation set, oldest file first, as one byte string."""
    return b"".join(p.read_bytes() for p in rotated_set(path))


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.iterdir()) if p.name != LOCK_FILE}


def _events(folder: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for p in rotated_set(folder / "events.jsonl")
            for line in p.read_text(encoding="utf-8").splitlines()]


def _one_run(folder: Path, frames: range, ticks: int) -> None:
    """What a companion process does to its folder: lock, open, tick, write frames, close."""
    service = FleetService(_config(), dry_run=True, log_dir=folder, source="test",
                           existing_logs="resume")  # (a restart, as systemd's unit starts it)
    service._claim_log_dir()
    service._open_logs()
    for k in range(ticks):
        service._tick(k * 0.05)
    tlog = service.tlogs[0]
    for i in frames:
        tlog.write(_frame(i), unix_s=1.8e9 + i)
    service._close_logs()
    assert service._lock is not None
    service._lock.release()


# -- defect 2: restarts ------------------------------------------------------------------------

async def test_a_second_companion_refused_by_the_lock_leaves_every_byte(tmp_path: Path) -> None:
    """Old code: FleetService() opened uav1.tlog for writing (truncated) and removed its rotated
    files before run() tried the lock, so the refused instance wiped the live one's tlogs."""
    folder = tmp_path / "log"
    _one_run(folder, range(200), ticks=20)  # a set of rotated files of every kind
    assert len(rotated_set(folder / "uav1.tlog")) == 2
    before = _digests(folder)
    live = RunLock(folder)  # the running companion
    live.acquire()
    try:
        second = FleetService(_config(), dry_run=True, log_dir=folder, source="test")
        assert await second.run() == ExitCode.RUNNING
    finally:
        live.release()
    assert _digests(folder) == before


def test_a_restart_keeps_every_byte_of_the_earlier_runs_logs(tmp_path: Path) -> None:
    """Old code: the restarted TlogWriter truncated uav1.tlog and deleted uav1.1.tlog; and the
    bounded rotation (files_kept 2) deleted the earlier run's oldest JSONL file."""
    folder = tmp_path / "log"
    _one_run(folder, range(0, 200), ticks=20)
    earlier = {name: _set_bytes(folder / name)
               for name in ("uav1.tlog", "ticks.jsonl", "events.jsonl")}
    sidecar = (folder / "companion.json").read_bytes()
    kept = [int(m.value) for _, m in read_tlog_set(folder / "uav1.tlog")]  # (its own bound)
    _one_run(folder, range(200, 400), ticks=60)  # rotates each log several times
    for name, data in earlier.items():
        now = _set_bytes(folder / name)
        assert now.startswith(data) and len(now) > len(data), name
    assert (folder / "companion.1.json").read_bytes() == sidecar
    # the set reads as both runs in order (a replay of the folder sees the whole mission)
    seqs = [int(m.value) for _, m in read_tlog_set(folder / "uav1.tlog")]
    assert seqs[:len(kept)] == kept and kept[-1] == 199 and seqs[-1] == 399
    assert seqs == sorted(seqs)


def test_rotation_deletes_only_the_writers_own_oldest_files(tmp_path: Path) -> None:
    path = tmp_path / "ticks.jsonl"
    earlier = JsonlLog(path, rotation=Rotation(max_bytes=300, files=3))
    for i in range(40):
        earlier.write({"run": 1, "i": i})
    earlier.close()
    earlier_bytes = _set_bytes(path)
    earlier_files = len(rotated_set(path))
    later = JsonlLog(path, rotation=Rotation(max_bytes=300, files=3))
    for i in range(200):
        later.write({"run": 2, "i": i})
    later.close()
    files = rotated_set(path)
    assert _set_bytes(path).startswith(earlier_bytes)
    # the earlier run's files (its live one, appended to, included) + 3 of the later run's
    assert len(files) == earlier_files + 3 and later.files_deleted > 0
    runs = [json.loads(line)["run"] for p in files for line in p.read_text().splitlines()]
    assert runs == sorted(runs)


def test_shift_set_without_an_earlier_run_is_the_plain_bound(tmp_path: Path) -> None:
    path = tmp_path / "x.tlog"
    for name in ("x.tlog", "x.1.tlog", "x.2.tlog"):
        (tmp_path / name).write_text(name)
    assert shift_set(path, 3) == [tmp_path / "x.2.tlog"]
    assert [p.read_text() for p in rotated_set(path)] == ["x.1.tlog", "x.tlog"]


# -- defect 6: a full disk ---------------------------------------------------------------------

class _Full:
    """A file object whose writes fail like a full disk."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def write(self, data: Any) -> int:
        raise OSError(errno.ENOSPC, "No space left on device")

    def flush(self) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    def close(self) -> None:
        self.inner.close()


def test_jsonl_log_stops_with_one_report_on_a_full_disk(tmp_path: Path) -> None:
    reports: list[dict[str, Any]] = []
    log = JsonlLog(tmp_path / "ticks.jsonl", on_error=reports.append)
    log.write({"i": 0})
    log._file = _Full(log._file)  # type: ignore[assignment]
    for i in range(1, 50):
        log.write({"i": i})  # never raises
    log.close()
    assert reports == [{"log": "ticks.jsonl", "op": "write", "errno": "ENOSPC",
                        "problem": "No space left on device"}]
    assert log.failed is not None and log.stats()["failed"] == log.failed


def test_tlog_writer_stops_with_one_report_on_a_full_disk(tmp_path: Path) -> None:
    reports: list[dict[str, Any]] = []
    tlog = TlogWriter(tmp_path / "uav1.tlog", on_error=reports.append)
    assert tlog.write(_frame(0))
    tlog._file = _Full(tlog._file)  # type: ignore[assignment]
    assert not any(tlog.write(_frame(i)) for i in range(1, 50))
    tlog.flush()
    tlog.close()
    assert [r["errno"] for r in reports] == ["ENOSPC"] and tlog.closed


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


@pytest.mark.parametrize("failing", ["ticks", "tlog", "events", "state"])
def test_the_tick_goes_on_when_a_log_fails(tmp_path: Path, failing: str,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """Old code: the OSError propagated out of _tick (the process exited 1, systemd restarted
    it every 5 s)."""
    folder = tmp_path / "log"
    service = FleetService(_config(small_files=False), dry_run=False, log_dir=folder,
                           source="test")
    service._claim_log_dir()
    service._open_logs()
    handler = _Records()
    logging.getLogger("companion").addHandler(handler)
    try:
        service._tick(0.0)
        assert service.jsonl is not None and service.events is not None
        if failing == "ticks":
            service.jsonl._file = _Full(service.jsonl._file)  # type: ignore[assignment]
        elif failing == "events":
            service.events._file = _Full(service.events._file)  # type: ignore[assignment]
        elif failing == "tlog":
            service.tlogs[0]._file = _Full(service.tlogs[0]._file)  # type: ignore[assignment]
        else:
            def full(*_: Any, **__: Any) -> None:
                raise OSError(errno.ENOSPC, "No space left on device")
            assert service._state is not None
            monkeypatch.setattr(service._state, "save", full)
            # every tick hands the unchanged state on (as a refresh would): each one fails
            monkeypatch.setattr(service_restarts, "STATE_CHECK_WALL_S", 0.0)
        for k in range(1, 40):
            service._tick(k * 0.05)
            if failing == "tlog":
                service.tlogs[0].write(_frame(k))
            elif failing == "events":
                service._on_bus_event("something", {})
        service._close_logs()
    finally:
        logging.getLogger("companion").removeHandler(handler)
        assert service._lock is not None
        service._lock.release()
    event = "state not saved" if failing == "state" else "log stopped"
    stopped = [line for line in handler.lines if line.startswith(event)]
    assert len(stopped) == 1, handler.lines  # said once, on stderr
    expected = {"ticks": "ticks.jsonl", "tlog": "uav1.tlog", "events": "events.jsonl",
                "state": "state.json"}[failing]
    assert stopped[0] == f"{event}: {expected}"
    events = [e for e in _events(folder) if e["event"] == event]
    if failing == "events":
        assert events == []  # (the events log itself: stderr only)
    else:
        assert [(e["log"], e["errno"]) for e in events] == [(expected, "ENOSPC")]
    if failing != "ticks":
        ticks = (folder / "ticks.jsonl").read_text(encoding="utf-8").splitlines()
        assert len(ticks) == 40  # every tick ran and was logged


def test_the_run_state_goes_to_save_on_a_change_and_not_every_tick(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The tick of 200 vehicles built 200 records every tick for a save that found nothing
    new: an unchanged state goes at most every STATE_CHECK_WALL_S, a change at once."""
    service = FleetService(_config(small_files=False), dry_run=False, log_dir=tmp_path / "log",
                           source="test")
    service._claim_log_dir()
    service._open_logs()
    calls: list[dict[str, Any]] = []
    try:
        assert service._state is not None
        monkeypatch.setattr(service._state, "save",
                            lambda records, *_: calls.append(records) or True)
        for k in range(10):
            service._tick(k * 0.05)
        assert len(calls) == 1
        session = service.sessions[0]
        session.lifecycle.engaged = not session.lifecycle.engaged
        service._tick(0.5)
        assert len(calls) == 2
        assert calls[1][session.name].engaged == session.lifecycle.engaged
        service._save_state(force=True)
        assert len(calls) == 3
        service._close_logs()
    finally:
        assert service._lock is not None
        service._lock.release()
