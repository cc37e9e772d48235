"""The MQTT bus (issue 6): the Inbox's ordering, staleness and drift rules."""

from __future__ import annotations

import pytest

from companion.bus.inbox import Inbox
from companion.bus.messages import OperatorCommand, TargetTrack, VehicleState, VehicleStatus
from tests.helpers.broker import TEST_FLEET, TOPICS
from tests.helpers.bus import KEY, MALFORMED, SAMPLES, signed, state

# --- inbox -------------------------------------------------------------------------------


def test_inbox_counts_each_malformed_payload_by_reason() -> None:
    inbox = Inbox(TOPICS)
    for _, payload, _, _ in MALFORMED:
        assert inbox.accept(TOPICS.state(1), payload, 0.0, 0.0) is None
    want: dict[tuple[str, str], int] = {}
    for _, _, category, _ in MALFORMED:
        want[("state", category)] = want.get(("state", category), 0) + 1
    assert dict(inbox.drops) == want
    assert inbox.last_drop is not None and "missing schema version" in inbox.last_drop.reason
    assert inbox.accept(TOPICS.state(1), state().to_payload(), 0.0, 0.0) is not None


def test_inbox_drops_duplicate_and_out_of_order_seq_per_vehicle() -> None:
    inbox = Inbox(TOPICS)
    seen: list[int] = []
    for sysid, seq in [(1, 5), (1, 5), (1, 4), (2, 1), (1, 6), (2, 1), (2, 2)]:
        a = inbox.accept(TOPICS.state(sysid), state(sysid, seq, 0.01 * seq).to_payload(),
                         0.0, 0.0)
        if a is not None:
            assert isinstance(a.message, VehicleState)
            seen.append(sysid * 100 + a.message.seq)
    assert seen == [105, 201, 106, 202]
    assert inbox.drops[("state", "duplicate")] == 2
    assert inbox.drops[("state", "out-of-order")] == 1


def test_inbox_orders_target_and_cmd_globally() -> None:
    inbox = Inbox(TOPICS, operator_key=KEY)
    track = SAMPLES["target"]
    assert isinstance(track, TargetTrack)
    topic = TOPICS.target_track()
    assert inbox.accept(topic, track.to_payload(), 0.0, 2.0) is not None
    older = track.model_copy(update={"seq": 3, "t_s": 1.9})
    assert inbox.accept(topic, older.to_payload(), 0.0, 2.0) is None
    hold = OperatorCommand(fleet=TEST_FLEET, to=1, seq=7, t_s=1.0, cmd="hold")
    assert inbox.accept(TOPICS.cmd(), signed(hold), 0.0, 1.0) is not None
    assert inbox.accept(TOPICS.cmd(), signed(hold), 0.0, 1.0) is None
    assert inbox.drops[("target", "out-of-order")] == 1
    assert inbox.drops[("cmd", "duplicate")] == 1


def test_inbox_accepts_a_restarted_publisher_with_a_fresh_counter() -> None:
    inbox = Inbox(TOPICS)
    assert inbox.accept(TOPICS.state(1), state(seq=900, t_s=10.0).to_payload(), 0, 10.0)
    # lower seq but strictly later time stamp: the companion restarted
    assert inbox.accept(TOPICS.state(1), state(seq=0, t_s=10.5).to_payload(), 0, 10.5)
    assert inbox.seq_resets["state/1"] == 1
    assert inbox.accept(TOPICS.state(1), state(seq=1, t_s=10.6).to_payload(), 0, 10.6)


def test_inbox_drops_stale_and_future_messages_per_kind() -> None:
    inbox = Inbox(TOPICS, operator_key=KEY)
    now = 100.0
    assert inbox.accept(TOPICS.state(1), state(seq=1, t_s=now - 1.9).to_payload(), 0, now)
    assert not inbox.accept(TOPICS.state(1), state(seq=2, t_s=now - 2.1).to_payload(), 0, now)
    assert not inbox.accept(TOPICS.state(2), state(2, 1, now + 2.5).to_payload(), 0, now)
    target = TargetTrack(seq=1, t_s=now - 4.5, x_m=0, y_m=0)
    assert inbox.accept(TOPICS.target_track(), target.to_payload(), 0, now)
    target = TargetTrack(seq=2, t_s=now - 5.5, x_m=0, y_m=0)
    assert not inbox.accept(TOPICS.target_track(), target.to_payload(), 0, now)
    cmd = OperatorCommand(fleet=TEST_FLEET, to="fleet", seq=1, t_s=now - 9.0, cmd="resume")
    assert inbox.accept(TOPICS.cmd(), signed(cmd), 0, now)
    cmd = OperatorCommand(fleet=TEST_FLEET, to="fleet", seq=2, t_s=now - 11.0, cmd="hold")
    assert not inbox.accept(TOPICS.cmd(), signed(cmd), 0, now)
    assert inbox.drops[("state", "stale")] == 1
    assert inbox.drops[("state", "future")] == 1
    assert inbox.drops[("target", "stale")] == 1
    assert inbox.drops[("cmd", "stale")] == 1
    assert "old" in (inbox.last_drop.reason if inbox.last_drop else "")
    # a stale message does not advance the sequence: a fresh seq 2 is still taken
    assert inbox.accept(TOPICS.cmd(), signed(OperatorCommand(
        fleet=TEST_FLEET, to="fleet", seq=2, t_s=now, cmd="hold")), 0, now)
    # limits are configurable
    strict = Inbox(TOPICS, max_age_s={"state": 0.5})
    assert not strict.accept(TOPICS.state(1), state(seq=1, t_s=now - 0.6).to_payload(), 0, now)


def test_inbox_warns_when_a_neighbours_clock_drifts() -> None:
    seen: list[tuple[str, float]] = []
    inbox = Inbox(TOPICS, on_drift=lambda source, offset: seen.append((source, offset)))
    a = inbox.accept(TOPICS.state(2), state(2, 1, 50.3).to_payload(), 0, 50.0)
    assert a is not None and not inbox.drift_warnings
    assert a.offset_s == pytest.approx(0.3)
    a = inbox.accept(TOPICS.state(2), state(2, 2, 49.2).to_payload(), 0, 50.0)
    assert a is not None  # drifted 0.8 s: warned, but still fresh (max age 2 s)
    assert inbox.drift_warnings["state/2"] == 1
    assert inbox.last_drift_s["state/2"] == pytest.approx(-0.8)
    assert len(seen) == 1 and seen[0][0] == "state/2"
    assert seen[0][1] == pytest.approx(-0.8)
    assert inbox.stats()["drift_warnings"] == {"state/2": 1}


def test_inbox_drops_topic_payload_sysid_mismatch_and_unknown_topics() -> None:
    drops: list[str] = []
    inbox = Inbox(TOPICS, on_drop=lambda d: drops.append(d.category))
    assert inbox.accept(TOPICS.state(2), state(sysid=3).to_payload(), 0, 0) is None
    status = VehicleStatus(sysid=1, state="online")
    assert inbox.accept(TOPICS.status(2), status.to_payload(), 0, 0) is None
    assert inbox.accept("uavc/v1/other/cmd", b"{}", 0, 0) is None
    assert drops == ["sysid mismatch", "sysid mismatch", "unknown topic"]
    assert inbox.last_drop is not None and "other" in inbox.last_drop.reason
    stats = inbox.stats()
    assert stats["dropped"] == {"state/sysid mismatch": 1, "status/sysid mismatch": 1,
                                "unknown/unknown topic": 1}


def test_inbox_passes_retained_status_without_time_bounds_and_obstacles_within_age() -> None:
    inbox = Inbox(TOPICS, operator_key=KEY)
    offline = VehicleStatus(sysid=3, state="offline", t_s=None)
    a = inbox.accept(TOPICS.status(3), offline.to_payload(), 1.0, 1e6)
    assert a is not None and a.sysid == 3 and a.message == offline
    # a retained set is published once: 500 s old is within the 600 s, and no clock drift
    obstacles = SAMPLES["obstacles"].model_copy(update={"t_s": 1e6 - 500.0})
    a = inbox.accept(TOPICS.obstacles(), signed(obstacles), 1.0, 1e6)
    assert a is not None and a.kind == "obstacles"
    assert not inbox.drift_warnings
