"""Restarts without the fault matrix: the lifecycle's restore (pure logic), the run state file,
the single-instance lock (a real companion process), the stub's --resume-flight."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from companion.fleet.run_state import (
    PICKUP_WINDOW_S,
    REFRESH_S,
    STATE_FILE,
    AlreadyRunningError,
    Record,
    RunLock,
    RunState,
    take_engage_request,
    write_engage_request,
)
from companion.vehicle.lifecycle import AWAITING_ENGAGEMENT, OffboardLifecycle, Phase
from sim.stub.airframes import AirframeState
from sim.stub.groundtruth import TRUTH_FILE, TruthWriter, last_truth_row
from tests.scenarios import ROOT

OFFBOARD = (6, 0)
LOITER = (4, 3)
POSCTL = (3, 0)


def _restored(previous: Phase, *, resume: bool = True) -> OffboardLifecycle:
    lc = OffboardLifecycle(resume_after_own_loss=resume,
                           loss_modes=(POSCTL, LOITER))
    lc.restore(previous)
    return lc


def _ticks(lc: OffboardLifecycle, t0: float, t1: float) -> tuple[int, int, list[str]]:
    """(setpoints sent, OFFBOARD requests, events) over [t0, t1) at 20 Hz."""
    sent = requests = 0
    events: list[str] = []
    t = t0
    while t < t1 - 1e-9:
        d = lc.decide(t, True)
        sent += d.send_setpoint
        requests += d.request_offboard
        if d.event:
            events.append(d.event)
        t += 0.05
    return sent, requests, events


def test_a_vehicle_still_in_offboard_is_streamed_again_without_a_mode_request() -> None:
    lc = _restored(Phase.OFFBOARD)
    lc.on_heartbeat(0.0, True, OFFBOARD)
    sent, requests, events = _ticks(lc, 0.0, 5.0)
    assert sent == 100 and requests == 0
    assert any("still in OFFBOARD" in e for e in events)
    assert lc.on_heartbeat(5.0, True, OFFBOARD) == "offboard confirmed"


def test_a_vehicle_in_the_loss_failsafe_mode_is_resumed_once() -> None:
    lc = _restored(Phase.OFFBOARD)
    lc.on_heartbeat(0.0, False, LOITER)
    sent, requests, events = _ticks(lc, 0.0, 1.2)
    assert sent > 0 and requests == 1
    assert any("will resume" in e for e in events)


def test_a_vehicle_in_another_mode_after_the_restart_is_a_takeover() -> None:
    lc = _restored(Phase.OFFBOARD)
    lc.on_heartbeat(0.0, False, (7, 0))  # a pilot's manual mode
    sent, requests, events = _ticks(lc, 0.0, 3.0)
    assert (sent, requests) == (0, 0)
    assert lc.phase == Phase.TAKEN_OVER and "takeover" in events[0]


def test_no_resume_policy_holds_after_a_restart_that_lost_offboard() -> None:
    lc = _restored(Phase.PAUSED, resume=False)
    lc.on_heartbeat(0.0, False, LOITER)
    assert _ticks(lc, 0.0, 3.0)[:2] == (0, 0)
    assert lc.phase == Phase.HELD


@pytest.mark.parametrize("previous", [Phase.TAKEN_OVER, Phase.HELD, Phase.OPERATOR_HOLD])
def test_a_takeover_or_hold_survives_the_restart(previous: Phase) -> None:
    lc = _restored(previous)
    lc.on_heartbeat(0.0, False, LOITER)
    assert _ticks(lc, 0.0, 3.0)[:2] == (0, 0)
    assert lc.phase == previous


def test_run_state_round_trip_whatever_the_epoch(tmp_path: Path) -> None:
    """Old code: a state file of another epoch (``epoch: now``: every start) was ignored, so a
    restart took every vehicle again, a pilot's too."""
    path = tmp_path / STATE_FILE
    state = RunState(path, epoch_utc=1000.0)
    records = {"uav1": Record(1, Phase.OFFBOARD, True), "uav2": Record(2, Phase.TAKEN_OVER, True)}
    assert state.save(records, 12.0, now_utc=5000.0)
    assert not state.save(records, 12.5, now_utc=5001.0)  # unchanged, refreshed recently
    assert state.save(records, 20.0, now_utc=5000.0 + REFRESH_S)  # an engaged one's age
    loaded, note = RunState(path, 2000.0).load({"uav1": 1, "uav2": 2, "uav3": 3},
                                               now_utc=5010.0)
    assert note is None and set(loaded) == {"uav1", "uav2"}
    assert loaded["uav1"].phase == Phase.OFFBOARD and loaded["uav1"].engaged
    assert loaded["uav2"].phase == Phase.TAKEN_OVER
    # another sysid under the same name is another vehicle
    assert RunState(path, 1000.0).load({"uav1": 7}, now_utc=5010.0)[0] == {}


def test_an_old_record_is_no_engagement_but_a_takeover_never_expires(tmp_path: Path) -> None:
    path = tmp_path / STATE_FILE
    RunState(path, 1000.0).save({"uav1": Record(1, Phase.OFFBOARD, True),
                                 "uav2": Record(2, Phase.TAKEN_OVER, True),
                                 "uav3": Record(3, Phase.READY, False)}, 1.0, now_utc=5000.0)
    for now_utc in (5000.0 + PICKUP_WINDOW_S + 1.0, 4990.0):  # old; a clock that went back
        loaded, _ = RunState(path, 1000.0).load({"uav1": 1, "uav2": 2, "uav3": 3}, now_utc)
        assert loaded["uav1"].phase is None and not loaded["uav1"].engaged
        assert loaded["uav2"].phase == Phase.TAKEN_OVER
        assert loaded["uav3"].phase is None and not loaded["uav3"].engaged


def test_the_state_file_is_fsynced_and_an_unreadable_one_kept_aside(tmp_path: Path) -> None:
    path = tmp_path / STATE_FILE
    path.write_text("{not json", encoding="utf-8")
    loaded, note = RunState(path, 1000.0).load({"uav1": 1}, now_utc=1.0)
    assert loaded == {} and note is not None and "unreadable" in note
    assert (tmp_path / "state.json.unreadable").read_text(encoding="utf-8") == "{not json"
    assert not path.exists()
    synced: list[int] = []
    real = os.fsync
    try:
        os.fsync = lambda fd: synced.append(fd) or real(fd)  # type: ignore[assignment,func-returns-value]
        RunState(path, 1000.0).save({"uav1": Record(1, Phase.READY, True)}, 0.0, 1.0)
    finally:
        os.fsync = real
    assert len(synced) == 2  # the file, then its folder
    assert json.loads(path.read_text(encoding="utf-8"))["vehicles"]["uav1"]["engaged"] is True


def test_without_a_record_nothing_is_commanded_until_an_operator_engages() -> None:
    lc = OffboardLifecycle(engaged=False)
    lc.on_heartbeat(0.0, False, LOITER)
    sent, requests, events = _ticks(lc, 0.0, 3.0)
    assert (sent, requests) == (0, 0) and events == [AWAITING_ENGAGEMENT]
    assert lc.engage() == "engaged by an operator"
    sent, requests, _ = _ticks(lc, 3.0, 5.0)
    assert sent == 40 and requests == 1
    # not even one found in the control mode: OFFBOARD is somebody else's setpoints, and
    # ArduPilot's GUIDED a ground station's fly-to-here
    lc = OffboardLifecycle(engaged=False)
    lc.on_heartbeat(0.0, True, OFFBOARD)
    assert _ticks(lc, 0.0, 3.0)[:2] == (0, 0)
    assert not lc.engaged


def test_a_second_crash_before_the_pick_up_is_judged_like_the_first() -> None:
    """Review finding: the record of a restored vehicle said "ready, engaged" until the pick-up,
    so a crash in the first ticks made the next start stream and request OFFBOARD on a vehicle
    a pilot had taken (the pick-up's takeover check skipped)."""
    lc = _restored(Phase.OFFBOARD)
    lc.on_heartbeat(0.0, False, POSCTL)  # the first HEARTBEAT, data not yet fresh
    lc.decide(0.0, setpoint_fresh=False)
    assert lc.phase == Phase.READY and lc.recorded_phase == Phase.OFFBOARD
    again = OffboardLifecycle(resume_after_own_loss=True, loss_modes=(LOITER,))
    again.restore(lc.recorded_phase)
    again.on_heartbeat(0.0, False, POSCTL)
    assert _ticks(again, 0.0, 3.0)[:2] == (0, 0) and again.phase == Phase.TAKEN_OVER


def test_unknown_loss_modes_make_any_other_mode_at_restart_a_takeover() -> None:
    """Review finding: ArduPilot (no loss mode: its guided loss keeps the mode) and PX4 with
    COM_OBL_RC_ACT unread counted any mode as the companion's own loss, so a vehicle a pilot
    flew in LOITER while the companion was down was taken back."""
    lc = OffboardLifecycle(resume_after_own_loss=True, loss_modes=None)
    lc.restore(Phase.OFFBOARD)
    lc.on_heartbeat(0.0, False, (5, 0))
    assert _ticks(lc, 0.0, 3.0)[:2] == (0, 0) and lc.phase == Phase.TAKEN_OVER
    still = OffboardLifecycle(resume_after_own_loss=True, loss_modes=None)
    still.restore(Phase.OFFBOARD)
    still.on_heartbeat(0.0, True, OFFBOARD)  # still in the control mode: carried on
    assert _ticks(still, 0.0, 1.0)[:2] == (20, 0)


def test_a_restored_vehicle_that_landed_meanwhile_is_given_up() -> None:
    """Review finding: a landing or disarm found at restart left the pick-up pending, so the
    vehicle's next flight in the loss mode was resumed."""
    lc = _restored(Phase.OFFBOARD)
    lc.on_heartbeat(0.0, False, LOITER)
    d = lc.decide(0.0, True, blocked="disarmed", blocked_final=True)
    assert not d.send_setpoint and lc.phase == Phase.TAKEN_OVER
    assert _ticks(lc, 100.0, 103.0)[:2] == (0, 0)
    # a passing block (the landed state not yet known) leaves the pick-up pending
    lc = _restored(Phase.OFFBOARD)
    lc.on_heartbeat(0.0, False, LOITER)
    lc.decide(0.0, True, blocked="landed state unknown", blocked_final=False)
    assert lc.restored_commanding and lc.phase == Phase.READY


def test_bus_engage_does_not_lift_a_takeover_but_companion_engage_does() -> None:
    lc = _restored(Phase.TAKEN_OVER)
    assert lc.engage() is None and lc.phase == Phase.TAKEN_OVER
    assert lc.engage(lift=True) == "engaged by an operator (taken-over lifted)"
    lc.on_heartbeat(0.0, False, LOITER)
    sent, requests, _ = _ticks(lc, 0.0, 2.0)
    assert sent == 40 and requests == 1


def test_an_engage_request_is_taken_once_and_an_old_one_dropped(tmp_path: Path) -> None:
    write_engage_request(tmp_path, ["uav2"], now_utc=100.0)
    taken = take_engage_request(tmp_path, now_utc=101.0)
    assert taken is not None and taken[0] == ["uav2"]
    assert take_engage_request(tmp_path, now_utc=101.0) is None
    write_engage_request(tmp_path, None, now_utc=100.0)
    taken = take_engage_request(tmp_path, now_utc=100.0 + 3600.0)
    assert taken is not None and taken[0] == [] and "too old" in taken[1]


def test_the_lock_refuses_a_second_holder(tmp_path: Path) -> None:
    first = RunLock(tmp_path)
    first.acquire()
    with pytest.raises(AlreadyRunningError, match="another companion"):
        RunLock(tmp_path).acquire()
    first.release()
    again = RunLock(tmp_path)
    again.acquire()
    again.release()


@pytest.mark.process
def test_a_second_companion_on_the_same_log_folder_exits_6(tmp_path: Path) -> None:
    """A real `companion run` while the folder's lock is held: exit 6, one stderr line, and
    it never opened a link (nothing was commanded twice)."""
    cfg = tmp_path / "companion.yaml"
    cfg.write_text((ROOT / "configs" / "companion-example.yaml").read_text(), encoding="utf-8")
    log_dir = tmp_path / "log"
    log_dir.mkdir()
    lock = RunLock(log_dir)
    lock.acquire()
    try:
        proc = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--config",
                               str(cfg), "--log", str(log_dir)], cwd=ROOT,
                              capture_output=True, check=False, text=True, timeout=60)
    finally:
        lock.release()
    assert proc.returncode == 6, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "another companion" in lines[0] and str(log_dir) in lines[0]
    assert not (log_dir / "events.jsonl").exists()


def _state(x_m: float) -> AirframeState:
    return AirframeState(x_m=x_m, y_m=2.0, h_m=100.0, psi_rad=0.5, east_m_s=18.0,
                         north_m_s=0.0, up_m_s=0.0, airspeed_m_s=18.0, turn_rate_rad_s=0.0,
                         on_ground=False)


def test_last_truth_row_skips_a_torn_row_and_append_cuts_it(tmp_path: Path) -> None:
    path = tmp_path / TRUTH_FILE
    w = TruthWriter(path, "uav1", 0.1)
    for k in range(5):
        w.on_step(k * 0.1, _state(float(k)))
    w.close()
    with path.open("a", encoding="ascii") as f:
        f.write("0.500,uav1,5.0,2.")  # killed mid-row
    last = last_truth_row(path)
    assert (last.x_m, last.h_m, last.airspeed_m_s) == (4.0, 100.0, 18.0)
    w = TruthWriter(path, "uav1", 0.1, append=True)
    w.on_step(0.6, _state(6.0))
    w.close()
    lines = path.read_text(encoding="ascii").splitlines()
    assert lines[0].startswith("t_s,") and sum(ln.startswith("t_s,") for ln in lines) == 1
    assert [ln.split(",")[2] for ln in lines[1:]] == ["0.0000", "1.0000", "2.0000", "3.0000",
                                                      "4.0000", "6.0000"]


@pytest.mark.process
def test_resume_flight_without_a_truth_file_is_one_line_exit_2(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "sim.cli", "stub", "--resume-flight",
                           "--log", str(tmp_path / "empty")], cwd=ROOT,
                          capture_output=True, check=False, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "truth.csv" in lines[0] and "--resume-flight" in lines[0]
    summary = tmp_path / "empty" / "summary.json"
    assert not summary.exists() or json.loads(summary.read_text()) is not None


@pytest.mark.process
def test_a_log_folder_that_cannot_be_made_is_one_line_exit_2(tmp_path: Path) -> None:
    """Review finding: an unusable log folder raised out of run() (a traceback, exit 1), so
    systemd restarted it until its start limit; it is a deployment error, like a bad config."""
    cfg = tmp_path / "companion.yaml"
    cfg.write_text((ROOT / "configs" / "companion-example.yaml").read_text(), encoding="utf-8")
    (tmp_path / "file").write_text("", encoding="utf-8")
    log_dir = tmp_path / "file" / "log"  # under a regular file: ENOTDIR, even for root
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--config", str(cfg),
                           "--log", str(log_dir)], cwd=ROOT, capture_output=True, check=False,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(log_dir) in lines[0] and "log folder" in lines[0]
