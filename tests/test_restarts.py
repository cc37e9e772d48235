"""Restarts without the fault matrix: the lifecycle's restore (pure logic), the run state file,
the single-instance lock (a real companion process), the stub's --resume-flight."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from companion.run_state import STATE_FILE, AlreadyRunningError, RunLock, RunState
from companion.vehicle.lifecycle import OffboardLifecycle, Phase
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


def test_run_state_round_trip_and_other_missions_ignored(tmp_path: Path) -> None:
    path = tmp_path / STATE_FILE
    state = RunState(path, epoch_utc=1000.0)
    assert state.save({"uav1": (1, Phase.OFFBOARD), "uav2": (2, Phase.TAKEN_OVER)}, 12.0)
    assert not state.save({"uav1": (1, Phase.OFFBOARD), "uav2": (2, Phase.TAKEN_OVER)}, 12.5)
    phases, note = RunState(path, 1000.0).load({"uav1": 1, "uav2": 2, "uav3": 3})
    assert phases == {"uav1": Phase.OFFBOARD, "uav2": Phase.TAKEN_OVER} and note is None
    # another sysid under the same name is another vehicle
    assert RunState(path, 1000.0).load({"uav1": 7})[0] == {}
    phases, note = RunState(path, 2000.0).load({"uav1": 1})
    assert phases == {} and note is not None and "another mission" in note
    path.write_text("{not json", encoding="utf-8")
    phases, note = RunState(path, 1000.0).load({"uav1": 1})
    assert phases == {} and note is not None and "unreadable" in note


def test_the_lock_refuses_a_second_holder(tmp_path: Path) -> None:
    first = RunLock(tmp_path)
    first.acquire()
    with pytest.raises(AlreadyRunningError, match="another companion"):
        RunLock(tmp_path).acquire()
    first.release()
    again = RunLock(tmp_path)
    again.acquire()
    again.release()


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


def test_resume_flight_without_a_truth_file_is_one_line_exit_2(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "sim.cli", "stub", "--resume-flight",
                           "--log", str(tmp_path / "empty")], cwd=ROOT,
                          capture_output=True, check=False, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "truth.csv" in lines[0] and "--resume-flight" in lines[0]
    summary = tmp_path / "empty" / "summary.json"
    assert not summary.exists() or json.loads(summary.read_text()) is not None
