"""The offboard lifecycle state machine (pure logic)."""

from __future__ import annotations

from companion.adapters.autopilots import PX4_OFFBOARD_MC
from companion.mavlink.px4_modes import HOLD, RTL
from companion.vehicle.lifecycle import OffboardLifecycle, Phase


def _stream(lc: OffboardLifecycle, t0: float, t1: float, dt: float = 0.05,
            fresh: bool = True) -> list[float]:
    """Tick from t0 to t1; return the times an OFFBOARD request was made."""
    requests = []
    t = t0
    while t < t1 - 1e-9:
        if lc.decide(t, fresh).request_offboard:
            requests.append(t)
        t += dt
    return requests


def test_streams_for_the_pre_stream_then_requests_and_confirms_from_the_heartbeat() -> None:
    lc = OffboardLifecycle(pre_stream_s=1.0, retry_interval_s=1.0)
    assert not lc.decide(0.0, True).send_setpoint  # no heartbeat yet
    assert lc.on_heartbeat(0.0, False) == "connected"
    requests = _stream(lc, 0.0, 3.2)
    assert requests and abs(requests[0] - 1.0) < 0.051
    assert len(requests) == 3  # retried every second while not confirmed (e.g. rejected)
    assert lc.phase == Phase.STREAMING
    assert lc.on_heartbeat(3.2, True) == "offboard confirmed"
    assert lc.phase == Phase.OFFBOARD
    assert _stream(lc, 3.2, 6.0) == []  # no more requests once in OFFBOARD


def test_leaving_offboard_while_streaming_is_a_takeover_for_good() -> None:
    lc = OffboardLifecycle()
    lc.on_heartbeat(0.0, False)
    _stream(lc, 0.0, 2.0)
    lc.on_heartbeat(2.0, True)
    _stream(lc, 2.0, 5.0)
    event = lc.on_heartbeat(5.0, False)  # a ground station switched to Hold
    assert event is not None and "takeover" in event
    assert lc.phase == Phase.TAKEN_OVER
    assert _stream(lc, 5.0, 8.0) == []
    assert not lc.decide(8.0, True).send_setpoint
    lc.on_heartbeat(9.0, True)
    assert lc.phase == Phase.TAKEN_OVER  # never re-entered, even if OFFBOARD shows again


def _own_loss(resume: bool) -> OffboardLifecycle:
    lc = OffboardLifecycle(resume_after_own_loss=resume)
    lc.on_heartbeat(0.0, False)
    _stream(lc, 0.0, 2.0)
    lc.on_heartbeat(2.0, True)
    _stream(lc, 2.0, 4.0)
    assert lc.decide(4.0, False).event == "stale data: setpoints stopped"
    assert lc.phase == Phase.PAUSED
    assert not lc.decide(4.5, False).send_setpoint
    event = lc.on_heartbeat(5.2, False)  # the autopilot's COM_OF_LOSS_T failsafe fired
    assert event is not None and "stopped streaming" in event
    return lc


def test_own_loss_resumes_only_when_allowed() -> None:
    lc = _own_loss(resume=True)
    assert lc.phase == Phase.PAUSED
    requests = _stream(lc, 6.0, 8.0)
    assert requests and requests[0] >= 7.0 - 1e-9  # pre-stream again before asking
    lc.on_heartbeat(8.0, True)
    assert lc.phase == Phase.OFFBOARD
    held = _own_loss(resume=False)
    assert held.phase == Phase.HELD
    assert _stream(held, 6.0, 9.0) == [] and not held.decide(9.0, True).send_setpoint


def test_fresh_again_before_the_failsafe_carries_on() -> None:
    lc = OffboardLifecycle()
    lc.on_heartbeat(0.0, False)
    _stream(lc, 0.0, 2.0)
    lc.on_heartbeat(2.0, True)
    lc.decide(3.0, False)
    assert lc.phase == Phase.PAUSED
    d = lc.decide(3.3, True)
    assert d.send_setpoint and not d.request_offboard and lc.phase == Phase.OFFBOARD


def test_end_of_mission_stops_everything() -> None:
    lc = OffboardLifecycle()
    lc.on_heartbeat(0.0, False)
    _stream(lc, 0.0, 2.0)
    assert lc.end() == "end of mission"
    assert not lc.decide(2.1, True).send_setpoint
    assert lc.end() is None


def test_a_gap_in_our_own_stream_explains_the_failsafe() -> None:
    """The companion stalled longer than COM_OF_LOSS_T, resumed, and only then saw the
    failsafe's Hold: that is its own loss, not a takeover."""
    hold = (4, 3)
    lc = OffboardLifecycle(resume_after_own_loss=True, loss_timeout_s=1.0, loss_modes=(hold,))
    lc.on_heartbeat(0.0, False)
    _stream(lc, 0.0, 2.0)
    lc.on_heartbeat(2.0, True)
    _stream(lc, 2.0, 4.0)
    _stream(lc, 5.2, 5.3)  # a 1.2 s stall, then streaming again
    event = lc.on_heartbeat(5.35, False, hold)
    assert event is not None and "stopped streaming" in event
    assert lc.phase == Phase.PAUSED
    # The same exit into a mode the failsafe does not use (a pilot's Position) is a takeover.
    lc2 = OffboardLifecycle(resume_after_own_loss=True, loss_timeout_s=1.0, loss_modes=(hold,))
    lc2.on_heartbeat(0.0, False)
    _stream(lc2, 0.0, 2.0)
    lc2.on_heartbeat(2.0, True)
    _stream(lc2, 2.0, 4.0)
    _stream(lc2, 5.2, 5.3)
    assert lc2.on_heartbeat(5.35, False, (3, 0)) is not None
    assert lc2.phase == Phase.TAKEN_OVER


def test_a_pause_for_stale_data_explains_the_failsafe_reported_after_it() -> None:
    """The autopilot stalled (or its telemetry was late): the companion paused for stale data
    for less than the loss timeout, was fresh again while the last heartbeat still showed
    OFFBOARD and carried on; the autopilot had seen a longer gap and its failsafe's Hold
    arrives next. That is the companion's own loss (the CI case of the MAVSDK paper run),
    not a takeover; a mode the failsafe does not use still is one."""
    hold = (4, 3)

    def paused_then_fresh() -> OffboardLifecycle:
        lc = OffboardLifecycle(resume_after_own_loss=True, loss_timeout_s=3.6,
                               loss_modes=(hold,), heartbeat_lag_s=4.0)
        lc.on_heartbeat(0.0, False)
        _stream(lc, 0.0, 2.0)
        lc.on_heartbeat(2.0, True)
        _stream(lc, 2.0, 10.0)
        _stream(lc, 10.0, 11.0, fresh=False)  # 1 s of stale data: below 0.8 x 3.6 s
        assert lc.decide(11.0, True).event == "data fresh again: streaming"
        assert lc.phase == Phase.OFFBOARD
        _stream(lc, 11.05, 11.5)
        return lc

    lc = paused_then_fresh()
    event = lc.on_heartbeat(11.5, False, hold)
    assert event is not None and "will resume" in event
    assert lc.phase == Phase.PAUSED
    lc = paused_then_fresh()
    assert "takeover" in (lc.on_heartbeat(11.5, False, (3, 0)) or "")
    assert lc.phase == Phase.TAKEN_OVER
    # Long after the pause the explanation has expired: a Hold then is a takeover.
    lc = paused_then_fresh()
    _stream(lc, 11.5, 20.0)
    assert "takeover" in (lc.on_heartbeat(20.0, False, hold) or "")


def test_px4_loss_modes_with_com_fail_act_t_count_the_hold_as_own_loss() -> None:
    """COM_OBL_RC_ACT 3 (Return) with COM_FAIL_ACT_T 5 s: PX4's offboard-loss mode fallback is
    not delayed itself, but while another failsafe's delay runs getSelectedAction shows it as
    Hold first (framework.cpp). Both the Hold and the Return after an own gap are the loss
    failsafe's; without the delay (COM_FAIL_ACT_T 0) a Hold is a takeover. Failed before the
    fix: loss_modes ignored COM_FAIL_ACT_T, so the Hold was a takeover."""
    hold, rtl = (HOLD.main, HOLD.sub), (RTL.main, RTL.sub)
    delayed = PX4_OFFBOARD_MC.loss_modes({"COM_OBL_RC_ACT": 3, "COM_FAIL_ACT_T": 5.0})
    assert delayed is not None and set(delayed) == {hold, rtl}
    assert PX4_OFFBOARD_MC.loss_modes({"COM_OBL_RC_ACT": 3, "COM_FAIL_ACT_T": 0.0}) == (rtl,)

    def own_gap_then(mode: tuple[int, int], loss_modes: tuple[tuple[int, int], ...]
                     ) -> OffboardLifecycle:
        lc = OffboardLifecycle(resume_after_own_loss=True, loss_timeout_s=1.0,
                               loss_modes=loss_modes)
        lc.on_heartbeat(0.0, False)
        _stream(lc, 0.0, 2.0)
        lc.on_heartbeat(2.0, True)
        _stream(lc, 2.0, 4.0)
        _stream(lc, 5.2, 5.3)  # a 1.2 s gap of ours, then streaming again
        lc.on_heartbeat(5.35, False, mode)
        return lc

    assert own_gap_then(hold, delayed).phase == Phase.PAUSED
    lc = own_gap_then(hold, delayed)
    lc.on_heartbeat(10.4, False, rtl)  # the delayed action after the Hold
    assert lc.phase == Phase.PAUSED
    assert own_gap_then(rtl, delayed).phase == Phase.PAUSED
    assert own_gap_then(hold, (rtl,)).phase == Phase.TAKEN_OVER


def test_a_restart_that_finds_hold_takes_it_for_a_pilot_even_with_com_fail_act_t() -> None:
    """The Hold that COM_FAIL_ACT_T adds to the loss modes is judged only just after an own
    gap; a restarted companion has no such window, so a Hold it finds (say, a pilot who
    stopped the Return) is a takeover and never re-taken, while the failsafe's own Return is
    an own loss. Failed before: the restart used the widened set and resumed the Hold."""
    params = {"COM_OBL_RC_ACT": 3, "COM_FAIL_ACT_T": 5.0}
    hold, rtl = (HOLD.main, HOLD.sub), (RTL.main, RTL.sub)

    def restarted_in(mode: tuple[int, int]) -> OffboardLifecycle:
        lc = OffboardLifecycle(resume_after_own_loss=True,
                               loss_modes=PX4_OFFBOARD_MC.loss_modes(params),
                               restart_loss_modes=PX4_OFFBOARD_MC.loss_modes(
                                   params, delay_hold=False))
        lc.restore(Phase.OFFBOARD)
        lc.on_heartbeat(0.0, False, mode)
        lc.decide(0.1, setpoint_fresh=True)
        return lc

    assert restarted_in(hold).phase == Phase.TAKEN_OVER
    assert restarted_in(rtl).phase == Phase.STREAMING  # own loss, resumed by the policy
