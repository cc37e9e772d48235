"""Signing timestamps survive a restart (issue 13 defect 9): a companion whose clock starts
behind its previous run's (no RTC, before NTP) must not sign below what it sent before, or
the autopilot drops every frame as a replay."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from companion.config.companion import CompanionConfig
from companion.fleet.service import FleetService
from companion.mavlink import signing as signing_mod
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import mavlink2
from companion.mavlink.signing import (
    RESERVE_S,
    SIGNING_STATE_SUFFIX,
    TICKS_PER_S,
    Signing,
    TimestampStore,
    signing_timestamp,
)

KEY = bytes(range(32))


def _frame(codec: MavlinkCodec) -> bytes:
    return codec.pack(mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))


def _stamp(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


def _verifier() -> MavlinkCodec:
    return MavlinkCodec(1, 1, signing=Signing(KEY, require=True))


def test_a_restart_with_the_clock_behind_is_not_a_replay(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    state = tmp_path / "uav1.signing-timestamp"
    now = [1_800_000_000.0]
    monkeypatch.setattr(signing_mod, "wall_s", lambda: now[0])
    autopilot = _verifier()
    first = MavlinkCodec(191, 191, signing=Signing(KEY, store=TimestampStore(state)))
    sent = []
    for _ in range(50):  # 50 s of frames
        sent.append(_frame(first))
        now[0] += 1.0
    assert all(len(autopilot.decode(f).messages) == 1 for f in sent)
    last = _stamp(sent[-1])
    persisted = int(state.read_text())
    assert persisted > last  # the reservation covers everything sent
    assert state.stat().st_mode & 0o077 == 0
    # restart with the clock 10 minutes behind
    now[0] -= 600.0
    second = MavlinkCodec(191, 191, signing=Signing(KEY, store=TimestampStore(state)))
    frame = _frame(second)
    assert _stamp(frame) == persisted + 1
    assert len(autopilot.decode(frame).messages) == 1  # not a replay
    # without the store (the old behaviour) the same restart is rejected as a replay
    stateless = MavlinkCodec(191, 191, signing=Signing(KEY))
    assert autopilot.decode(_frame(stateless)).messages == []


def test_the_clock_wins_when_it_is_ahead_and_the_reservation_is_renewed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    state = tmp_path / "s"
    state.write_text("5\n")
    now = [1_800_000_000.0]
    monkeypatch.setattr(signing_mod, "wall_s", lambda: now[0])
    codec = MavlinkCodec(191, 191, signing=Signing(KEY, store=TimestampStore(state)))
    assert abs(_stamp(_frame(codec)) - signing_timestamp()) < 100
    writes = []
    real_save = TimestampStore.save
    monkeypatch.setattr(TimestampStore, "save",
                        lambda self, ts: writes.append(ts) or real_save(self, ts))
    for _ in range(int(3 * RESERVE_S)):  # 3 reservations of 1 Hz frames
        _frame(codec)
        now[0] += 1.0
    # renewed every half reservation, never per frame
    assert 5 <= len(writes) <= 7
    assert int(state.read_text()) >= signing_timestamp() + RESERVE_S / 2 * TICKS_PER_S - 1


@pytest.mark.parametrize("content", [b"", b"garbage\n", b"\xff\xfe", b"-5", b"9" * 40])
def test_an_unreadable_reservation_starts_from_the_clock(tmp_path: Path,
                                                         content: bytes) -> None:
    state = tmp_path / "s"
    state.write_bytes(content)
    assert TimestampStore(state).load() is None
    assert abs(Signing(KEY, store=TimestampStore(state)).start_timestamp()
               - signing_timestamp()) < TICKS_PER_S


def test_a_write_failure_never_stops_signing(tmp_path: Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    store = TimestampStore(folder / "s")
    folder.chmod(0o500)
    try:
        if os.access(folder, os.W_OK):  # root ignores the mode: a missing folder instead
            store = TimestampStore(tmp_path / "missing" / "s")
        codec = MavlinkCodec(191, 191, signing=Signing(KEY, store=store))
        frames = [_frame(codec) for _ in range(3)]
    finally:
        folder.chmod(0o700)
    assert store.write_failed
    verifier = _verifier()
    assert all(len(verifier.decode(f).messages) == 1 for f in frames)
    assert not list(folder.iterdir())  # no temporary file left behind


def test_the_service_keeps_the_reservation_in_its_log_folder(tmp_path: Path) -> None:
    # under the log-folder lock, never next to the key (root-owned, read-only to the service)
    config = CompanionConfig.model_validate({
        "vehicles": [{"name": "uav1", "link": "udpin://127.0.0.1:14540", "sysid": 1,
                      "signing": {"key_file": str(tmp_path / "keys" / "uav1.key")}}],
        "target": {"start_m": [0, 0], "velocity_m_s": [0, 1]}})
    service = FleetService(config, log_dir=tmp_path / "log")
    assert service.sessions[0].signing_state is None  # nothing before the lock
    service._claim_log_dir()
    try:
        assert service.sessions[0].signing_state == (tmp_path / "log" /
                                                     f"uav1{SIGNING_STATE_SUFFIX}")
    finally:
        assert service._lock is not None
        service._lock.release()
