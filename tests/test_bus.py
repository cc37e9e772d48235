"""The MQTT bus (issue 6): topic layout, payload validation, the Inbox's ordering, staleness
and drift rules, and BusClient against a real mosquitto (ACL, last will, broker restart,
TLS), all on free 127.0.0.1 ports, every broker and child ended by its pid."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import signal
import ssl
import sys
import time
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.bus.auth import sign_payload
from companion.bus.client import BusClient
from companion.bus.inbox import Accepted, Inbox
from companion.bus.messages import (
    MAX_OBSTACLES,
    MAX_PAYLOAD_BYTES,
    MODELS,
    BadMessageError,
    BusMessage,
    ObstacleList,
    OperatorCommand,
    TargetTrack,
    VehicleState,
    VehicleStatus,
    parse,
)
from companion.bus.mqtt import RawMessage
from companion.bus.topics import KINDS, Kind, TopicRef, Topics, check_filter
from companion.clock import MissionClock
from companion.config.obstacles import ObstacleConfig
from sim.fleet.broker import Mosquitto, hash_password, make_self_signed_tls
from sim.net import LOOPBACK
from tests.helpers.broker import TEST_FLEET, BrokerFactory, bus_client
from tests.helpers.processes import ChildProcess, python_module

TOPICS = Topics(fleet=TEST_FLEET)
KEY = bytes(range(32))
"""The operator key of the tests without a broker."""


def signed(msg: BusMessage, key: bytes = KEY) -> bytes:
    return sign_payload(msg.to_payload(), key)


def state(sysid: int = 1, seq: int = 0, t_s: float = 0.0, **kw: Any) -> VehicleState:
    fields: dict[str, Any] = {"sysid": sysid, "name": f"uav{sysid}", "seq": seq, "t_s": t_s,
                              "x_m": 100.0, "y_m": -50.5, "h_m": 120.0, "vx_m_s": 18.0,
                              "vy_m_s": -3.0, "psi_rad": 0.2, "phase_rad": 1.0,
                              "range_m": 305.0, "lifecycle": "offboard", "fresh": True}
    fields.update(kw)
    return VehicleState(**fields)


SAMPLES: dict[Kind, BusMessage] = {
    "state": state(),
    "status": VehicleStatus(sysid=1, state="online", t_s=3.5),
    "target": TargetTrack(seq=4, t_s=2.0, x_m=10.0, y_m=20.0, vx_m_s=1.0, vy_m_s=-1.0,
                          sigma_m=5.0),
    "obstacles": ObstacleList(fleet=TEST_FLEET, seq=1, t_s=0.0, obstacles=[
        ObstacleConfig(id="hill", kind="circle", center_m=(600.0, 950.0), radius_m=60.0),
        ObstacleConfig(id="ridge", kind="wall", points_m=[(250.0, 500.0), (250.0, 800.0)]),
        ObstacleConfig(id="convoy", kind="polygon", velocity_m_s=(0.0, 5.0),
                       points_m=[(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)])]),
    "cmd": OperatorCommand(fleet=TEST_FLEET, to="fleet", seq=1, t_s=0.0,
                           cmd="set_standoff_radius", value=350.0),
}


# --- topics ------------------------------------------------------------------------------


def test_topic_layout_is_versioned_and_parses_back() -> None:
    t = Topics(fleet="alpha")
    assert t.state(7) == "uavc/v1/alpha/vehicle/7/state"
    assert t.status(7) == "uavc/v1/alpha/vehicle/7/status"
    assert t.target_track() == "uavc/v1/alpha/target/track"
    assert t.obstacles() == "uavc/v1/alpha/obstacles"
    assert t.cmd() == "uavc/v1/alpha/cmd"
    assert t.all_states() == "uavc/v1/alpha/vehicle/+/state"
    assert t.parse(t.state(7)) == TopicRef("state", 7)
    assert t.parse(t.status(254)) == TopicRef("status", 254)
    assert t.parse(t.target_track()) == TopicRef("target")
    assert t.parse(t.obstacles()) == TopicRef("obstacles")
    assert t.parse(t.cmd()) == TopicRef("cmd")
    for bad in ("uavc/v1/beta/cmd", "uavc/v1/alpha/vehicle/0/state",
                "uavc/v1/alpha/vehicle/255/state", "uavc/v1/alpha/vehicle/07/state",
                "uavc/v1/alpha/vehicle/x/state", "uavc/v1/alpha/vehicle/\u00b2/state",
                "uavc/v1/alpha/vehicle/1/other", "uavc/v1/alpha/cmd/x", "uavc/v1/alpha"):
        assert t.parse(bad) is None, bad
    assert Topics(fleet="a", prefix="lab/uavc/v1").cmd() == "lab/uavc/v1/a/cmd"


@pytest.mark.parametrize("fleet", ["", "a/b", "a+", "#", "a b", "x" * 65])
def test_fleet_names_with_wildcards_or_separators_are_refused(fleet: str) -> None:
    with pytest.raises(ValueError, match="fleet name"):
        Topics(fleet=fleet)


@pytest.mark.parametrize("prefix", ["", "/uavc", "uavc/", "uavc//v1", "uavc/+", "uavc/#"])
def test_bad_prefixes_are_refused(prefix: str) -> None:
    with pytest.raises(ValueError, match="prefix"):
        Topics(fleet="a", prefix=prefix)


@pytest.mark.parametrize("bad", ["", "a/#/b", "a/b#", "a/+b", "a+/c", "x\0"])
def test_bad_subscription_filters_are_refused_up_front(bad: str) -> None:
    with pytest.raises(ValueError, match="topic filter"):
        check_filter(bad)
    with pytest.raises(ValueError, match="topic filter"):
        BusClient(TOPICS, host=LOOPBACK, port=1, username="u", password="p",
                  subscriptions=[bad])
    for good in ("#", "+", "a/+/b", "a/#", TOPICS.all_states()):
        assert check_filter(good) == good


def test_sysid_out_of_range_is_refused() -> None:
    for sysid in (0, 255, -1):
        with pytest.raises(ValueError, match="sysid"):
            TOPICS.state(sysid)


# --- messages ----------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_round_trips_with_its_schema_version(kind: Kind) -> None:
    msg = SAMPLES[kind]
    payload = msg.to_payload()
    assert json.loads(payload)["v"] == 1
    assert parse(kind, payload) == msg


def test_target_position_only_detection() -> None:
    msg = TargetTrack(seq=1, t_s=1.0, x_m=3.0, y_m=4.0, sigma_m=12.0)
    assert not msg.has_velocity
    assert parse("target", msg.to_payload()) == msg
    with pytest.raises(BadMessageError, match="both or neither"):
        parse("target", b'{"v":1,"seq":1,"t_s":1,"x_m":1,"y_m":2,"vx_m_s":1}')


@pytest.mark.parametrize(("body", "ok"), [
    ({"cmd": "hold"}, True), ({"cmd": "resume"}, True),
    ({"cmd": "hold", "value": 1}, False),
    ({"cmd": "set_standoff_radius", "value": 50}, True),
    ({"cmd": "set_standoff_radius", "value": 5000.0}, True),
    ({"cmd": "set_standoff_radius", "value": 49.9}, False),
    ({"cmd": "set_standoff_radius", "value": 5001}, False),
    ({"cmd": "set_standoff_radius"}, False),
    ({"cmd": "set_orbit_sense", "value": 1}, True),
    ({"cmd": "set_orbit_sense", "value": -1}, True),
    ({"cmd": "set_orbit_sense", "value": 0}, False),
    ({"cmd": "set_orbit_sense", "value": True}, False),
    ({"cmd": "set_orbit_sense", "value": "1"}, False),
    ({"cmd": "land"}, False),
    # addressed: a vehicle's sysid or the fleet, explicitly
    ({"cmd": "engage"}, True), ({"cmd": "hold", "to": 2}, True),
    ({"cmd": "resume", "to": 254}, True), ({"cmd": "engage", "value": 1}, False),
    ({"cmd": "hold", "to": None}, False), ({"cmd": "hold", "to": 0}, False),
    ({"cmd": "hold", "to": 255}, False), ({"cmd": "hold", "to": "uav2"}, False),
    ({"cmd": "hold", "to": True}, False), ({"cmd": "hold", "to": "2"}, False),
    ({"cmd": "set_standoff_radius", "value": 400, "to": 2}, False),
    ({"cmd": "set_orbit_sense", "value": 1, "to": 1}, False),
    ({"cmd": "hold", "fleet": ""}, False), ({"cmd": "hold", "fleet": "a/b"}, False),
])
def test_operator_commands_are_range_checked(body: dict[str, Any], ok: bool) -> None:
    data = {"v": 1, "fleet": TEST_FLEET, "to": "fleet", "seq": 1, "t_s": 0.0, **body}
    if "to" in body and body["to"] is None:
        del data["to"]  # no address at all
    payload = json.dumps(data).encode()
    if ok:
        assert isinstance(parse("cmd", payload), OperatorCommand)
    else:
        with pytest.raises(BadMessageError):
            parse("cmd", payload)


def _state_payload(**override: Any) -> bytes:
    data = json.loads(state().to_payload())
    data.update(override)
    return json.dumps(data).encode()


MALFORMED: list[tuple[str, bytes, str, str]] = [
    ("bad json", b'{"v":1,"sysid":1', "bad json", "Invalid JSON"),
    ("not utf-8", b"\xff\xfe\x00", "bad json", "Invalid JSON"),
    ("not an object", b"[1, 2]", "schema", "not a JSON object"),
    ("string for a number", _state_payload(x_m="100"), "schema", "x_m"),
    ("float for an integer", _state_payload(seq=1.5), "schema", "seq"),
    ("number for a bool", _state_payload(fresh=1), "schema", "fresh"),
    ("unknown key", _state_payload(extra=1), "schema", "extra"),
    ("missing key", json.dumps({"v": 1, "sysid": 1}).encode(), "schema", "name"),
    ("sysid 0", _state_payload(sysid=0), "schema", "sysid"),
    ("NaN", _state_payload(y_m=float("nan")), "non-finite", "y_m"),
    ("Infinity", _state_payload(vx_m_s=float("inf")), "non-finite", "vx_m_s"),
    ("1e999", _state_payload(h_m=1).replace(b'"h_m": 1', b'"h_m": 1e999'), "non-finite",
     "h_m"),
    ("oversize", b'{"v":1,' + b" " * MAX_PAYLOAD_BYTES + b"}", "oversize", "exceeds 4096"),
    ("version 2", _state_payload(v=2), "version", "schema version"),
    ("version true", _state_payload(v=True), "version", "schema version"),
    ("version 1.0", _state_payload(v=1.0), "version", "schema version"),
    ("no version", json.dumps({k: v for k, v in json.loads(state().to_payload()).items()
                               if k != "v"}).encode(), "version", "missing schema version"),
]


@pytest.mark.parametrize(("payload", "category", "needle"),
                         [m[1:] for m in MALFORMED], ids=[m[0] for m in MALFORMED])
def test_malformed_payloads_are_refused_with_a_one_line_reason(
        payload: bytes, category: str, needle: str) -> None:
    with pytest.raises(BadMessageError) as info:
        parse("state", payload)
    assert info.value.category == category
    assert needle in info.value.reason
    assert "\n" not in info.value.reason and len(info.value.reason) <= 200


def test_obstacle_lists_are_validated_by_the_obstacle_schema() -> None:
    def payload(obstacles: list[dict[str, Any]]) -> bytes:
        return json.dumps({"v": 1, "fleet": TEST_FLEET, "seq": 1, "t_s": 0.0,
                           "obstacles": obstacles}).encode()

    circle = {"id": "c", "kind": "circle", "center_m": [1, 2], "radius_m": 5}
    assert len(parse("obstacles", payload([circle])).obstacles) == 1  # type: ignore[union-attr]
    cases: list[tuple[list[dict[str, Any]], str, str]] = [
        ([{**circle, "radius_m": None}], "schema", "radius_m"),
        ([{**circle, "center_m": [1, float("nan")]}], "non-finite", "finite"),
        ([{"id": "w", "kind": "wall", "points_m": [[0, 0]]}], "schema", "at least 2"),
        ([circle, circle], "schema", "duplicate id"),
        ([{**circle, "id": f"c{i}"} for i in range(MAX_OBSTACLES + 1)], "schema", "obstacles"),
    ]
    for obstacles, category, needle in cases:
        with pytest.raises(BadMessageError) as info:
            parse("obstacles", payload(obstacles))
        assert info.value.category == category, obstacles[:1]
        assert needle in info.value.reason
    # 256 circles fit the obstacle bound (larger than the 4 kB of the other kinds)
    full = payload([{**circle, "id": f"c{i}", "center_m": [1234.5, -2345.5]}
                    for i in range(MAX_OBSTACLES)])
    assert len(full) > MAX_PAYLOAD_BYTES
    assert len(parse("obstacles", full).obstacles) == MAX_OBSTACLES  # type: ignore[union-attr]


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                 max_size=4),
    max_leaves=12)


@st.composite
def _payloads(draw: st.DrawFn) -> tuple[Kind, bytes]:
    kind: Kind = draw(st.sampled_from(KINDS))
    how = draw(st.sampled_from(["bytes", "json", "mutate", "drop"]))
    if how == "bytes":
        return kind, draw(st.binary(max_size=300))
    if how == "json":
        return kind, json.dumps(draw(_JSON)).encode()
    data = json.loads(SAMPLES[kind].to_payload())
    key = draw(st.sampled_from([*MODELS[kind].model_fields, "extra"]))
    if how == "drop":
        data.pop(key, None)
    else:
        data[key] = draw(_JSON)
    return kind, json.dumps(data).encode()


def _check_parse(case: tuple[Kind, bytes]) -> None:
    kind, payload = case
    try:
        msg = parse(kind, payload)
    except BadMessageError as exc:
        assert exc.category in ("bad json", "schema", "non-finite", "oversize", "version")
        assert "\n" not in exc.reason
    else:
        assert parse(kind, msg.to_payload()) == msg  # what validates re-serialises


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_payloads())
def test_fuzz_parse_raises_only_bad_message_error(case: tuple[Kind, bytes]) -> None:
    _check_parse(case)


@pytest.mark.slow
@settings(max_examples=20000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_payloads())
def test_fuzz_parse_large(case: tuple[Kind, bytes]) -> None:
    _check_parse(case)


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


# --- against mosquitto -------------------------------------------------------------------


class Collector:
    """Reads a client's messages through an Inbox on mission time."""

    def __init__(self, client: BusClient, clock: MissionClock,
                 operator_key: bytes | None = None) -> None:
        self.client = client
        self.clock = clock
        self.inbox = Inbox(client.topics, operator_key=operator_key)
        self.raw: list[RawMessage] = []
        self.accepted: list[Accepted] = []
        self.task = asyncio.create_task(self._run())

    async def _run(self) -> None:
        async for m in self.client.messages():
            self.raw.append(m)
            a = self.inbox.accept(m.topic, m.payload, m.arrival_s, self.clock.mission_time_s())
            if a is not None:
                self.accepted.append(a)

    async def wait_for(self, pred: Callable[[Accepted], bool], timeout_s: float = 5.0
                       ) -> Accepted:
        deadline = time.monotonic() + timeout_s
        while True:
            for a in self.accepted:
                if pred(a):
                    return a
            if time.monotonic() > deadline:
                raise AssertionError(f"no matching message within {timeout_s} s; got "
                                     f"{[x.topic for x in self.accepted][-10:]}, inbox "
                                     f"{self.inbox.stats()}")
            await asyncio.sleep(0.01)

    async def wait_drops(self, total: int, timeout_s: float = 5.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.inbox.dropped_total < total:
            if time.monotonic() > deadline:
                raise AssertionError(f"drops {self.inbox.stats()}")
            await asyncio.sleep(0.01)


async def _started(*clients: BusClient) -> None:
    for c in clients:
        await c.start()
    for c in clients:
        assert await c.wait_connected(5.0), c.stats.as_dict()


def _is_state(sysid: int, seq: int | None = None) -> Callable[[Accepted], bool]:
    def pred(a: Accepted) -> bool:
        return (isinstance(a.message, VehicleState) and a.message.sysid == sysid
                and (seq is None or a.message.seq == seq))
    return pred


@pytest.mark.process
async def test_every_kind_crosses_the_broker_and_is_accepted(mosquitto: Mosquitto) -> None:
    clock = MissionClock.starting_now()
    uav1 = bus_client(mosquitto, "uav1", sysid=1, mission_time_s=clock.mission_time_s)
    operator = bus_client(mosquitto, "operator")
    target = bus_client(mosquitto, "target")
    uav2 = bus_client(mosquitto, "uav2", sysid=2, subscriptions=TOPICS.companion_filters())
    await _started(uav1, operator, target, uav2)
    got = Collector(uav2, clock, mosquitto.operator_key)
    try:
        now = clock.mission_time_s()
        sent: list[BusMessage] = [state(1, 1, now)]
        assert await uav1.publish_state(state(1, 1, now))
        track = TargetTrack(seq=1, t_s=now, x_m=5.0, y_m=6.0, vx_m_s=1.0, vy_m_s=2.0)
        assert await target.publish_target(track)
        obstacles = SAMPLES["obstacles"].model_copy(update={"t_s": now})
        assert isinstance(obstacles, ObstacleList)
        assert await operator.publish_obstacles(obstacles)
        cmd = OperatorCommand(fleet=TEST_FLEET, to="fleet", seq=1, t_s=now,
                              cmd="set_orbit_sense", value=-1)
        assert await operator.publish_cmd(cmd)
        sent += [track, obstacles, cmd]
        for msg in sent:
            await got.wait_for(lambda a, m=msg: a.message == m)  # type: ignore[misc]
        online = await got.wait_for(lambda a: a.kind == "status" and a.sysid == 1)
        assert isinstance(online.message, VehicleStatus) and online.message.state == "online"
        assert online.message.t_s is not None
        # no local: uav2 never sees its own status
        assert not [a for a in got.accepted if a.sysid == 2]
        assert uav1.stats.published["state"] == 1 and not uav1.stats.refused
    finally:
        for c in (uav1, operator, target, uav2):
            await c.close()
    await got.task
    # a late joiner gets the retained obstacles and the offline status of a closed client
    late = bus_client(mosquitto, "monitor", subscriptions=[TOPICS.obstacles(),
                                                            TOPICS.all_status()])
    await _started(late)
    seen = Collector(late, clock, mosquitto.operator_key)
    try:
        await seen.wait_for(lambda a: a.message == obstacles)
        status = await seen.wait_for(lambda a: a.kind == "status" and a.sysid == 1)
        assert isinstance(status.message, VehicleStatus) and status.message.state == "offline"
    finally:
        await late.close()


@pytest.mark.process
async def test_acl_refuses_publishing_into_another_vehicles_topics(mosquitto: Mosquitto
                                                                   ) -> None:
    clock = MissionClock.starting_now()
    uav1 = bus_client(mosquitto, "uav1", sysid=1)
    watcher = bus_client(mosquitto, "monitor", subscriptions=[TOPICS.everything()])
    await _started(uav1, watcher)
    got = Collector(watcher, clock)
    try:
        now = clock.mission_time_s()
        forged = state(sysid=2, seq=1, t_s=now).to_payload()
        # QoS 0: silently dropped by the broker (MQTT has no acknowledgement for QoS 0)
        assert await uav1.publish_raw(TOPICS.state(2), forged, qos=0)
        # QoS 1: the v5 PUBACK says "not authorised" (135)
        assert not await uav1.publish_raw(TOPICS.state(2), forged, qos=1)
        assert not await uav1.publish_raw(TOPICS.status(2), b'{"v":1,"sysid":2,"state":"offline"}',
                                          qos=1, retain=True)
        assert not await uav1.publish_raw(TOPICS.cmd(), signed(OperatorCommand(
            fleet=TEST_FLEET, to=1, seq=1, t_s=now, cmd="hold"), mosquitto.operator_key),
            qos=1)
        assert not await uav1.publish_raw(TOPICS.target_track(), b"{}", qos=1)
        assert not await uav1.publish_raw(TOPICS.obstacles(), b"{}", qos=1)
        assert uav1.stats.refused == {"raw": 5}
        assert uav1.stats.last_refusal is not None and "135" in uav1.stats.last_refusal
        # its own topic works; messages of one client arrive in order, so once this one is
        # here, anything forged before it would have been too
        assert await uav1.publish_state(state(sysid=1, seq=1, t_s=now))
        await got.wait_for(_is_state(1, 1))
        topics = {m.topic for m in got.raw}
        assert TOPICS.state(2) not in topics and TOPICS.status(2) not in topics
        assert TOPICS.cmd() not in topics and TOPICS.target_track() not in topics
    finally:
        await uav1.close()
        await watcher.close()


@pytest.mark.process
async def test_cmd_from_an_unauthorised_user_has_no_effect(mosquitto: Mosquitto) -> None:
    clock = MissionClock.starting_now()
    # (even with the operator key: the broker's ACL still decides who may publish)
    impostor = bus_client(mosquitto, "target", operator_key=mosquitto.operator_key)
    operator = bus_client(mosquitto, "operator")
    companion = bus_client(mosquitto, "uav1", sysid=1, subscriptions=TOPICS.companion_filters())
    await _started(impostor, operator, companion)
    got = Collector(companion, clock, mosquitto.operator_key)
    try:
        now = clock.mission_time_s()
        assert not await impostor.publish_cmd(OperatorCommand(
            fleet=TEST_FLEET, to="fleet", seq=50, t_s=now, cmd="hold"))
        # QoS 0 has no acknowledgement: "sent", and silently dropped by the broker
        assert await impostor.publish_raw(TOPICS.cmd(), signed(OperatorCommand(
            fleet=TEST_FLEET, to="fleet", seq=51, t_s=now, cmd="hold"),
            mosquitto.operator_key), qos=0)
        assert impostor.stats.refused["cmd"] == 1
        assert await operator.publish_cmd(OperatorCommand(
            fleet=TEST_FLEET, to="fleet", seq=1, t_s=now, cmd="resume"))
        resume = await got.wait_for(lambda a: a.kind == "cmd")
        await asyncio.sleep(0.2)
        cmds = [a.message for a in got.accepted if a.kind == "cmd"]
        assert cmds == [resume.message]
        assert isinstance(resume.message, OperatorCommand) and resume.message.cmd == "resume"
        # had the impostor's seq 50/51 reached the Inbox, the operator's seq 1 would have
        # been dropped as out-of-order
        assert not got.inbox.drops
    finally:
        for c in (impostor, operator, companion):
            await c.close()


@pytest.mark.process
async def test_malformed_payloads_through_the_broker_are_counted_and_dropped(
        mosquitto: Mosquitto) -> None:
    clock = MissionClock.starting_now()
    uav1 = bus_client(mosquitto, "uav1", sysid=1)
    uav2 = bus_client(mosquitto, "uav2", sysid=2, subscriptions=[TOPICS.all_states()])
    await _started(uav1, uav2)
    got = Collector(uav2, clock)
    try:
        now = clock.mission_time_s()
        good = json.loads(state(1, 1, now).to_payload())
        bad = {
            "bad json": b'{"v":1,"sysid":',
            "schema": json.dumps({**good, "x_m": "12"}).encode(),
            "non-finite": json.dumps({**good, "y_m": float("nan")}).encode(),
            "oversize": json.dumps(good).encode()[:-1] + b" " * 5000 + b"}",
            "version": json.dumps({**good, "v": 2}).encode(),
        }
        for payload in bad.values():
            assert await uav1.publish_raw(TOPICS.state(1), payload, qos=1)
        await got.wait_drops(len(bad))
        assert dict(got.inbox.drops) == {("state", c): 1 for c in bad}
        assert await uav1.publish_state(state(1, 1, now))
        await got.wait_for(_is_state(1, 1))
    finally:
        await uav1.close()
        await uav2.close()


@pytest.mark.process
async def test_last_will_marks_a_killed_companion_offline(mosquitto: Mosquitto) -> None:
    clock = MissionClock.starting_now()
    code = ("import asyncio, os, sys\n"
            "from companion.bus.client import BusClient\n"
            "from companion.bus.topics import Topics\n"
            "async def main():\n"
            "    c = BusClient(Topics(fleet=sys.argv[1]), host=sys.argv[2], port=int(sys.argv[3]),"
            " username='uav3', password=os.environ['BUS_PASSWORD'], sysid=3)\n"
            "    await c.start()\n"
            "    print('ready' if await c.wait_connected(5) else 'failed', flush=True)\n"
            "    await asyncio.sleep(60)\n"
            "asyncio.run(main())\n")
    env = {**os.environ, "BUS_PASSWORD": mosquitto.password("uav3")}
    child = ChildProcess([sys.executable, "-c", code, TEST_FLEET, mosquitto.host,
                          str(mosquitto.port)], env=env)
    watcher = bus_client(mosquitto, "monitor", subscriptions=[TOPICS.status(3)])
    try:
        assert child.wait_for_line("ready", 20.0) == "ready"
        await _started(watcher)
        got = Collector(watcher, clock)
        online = await got.wait_for(lambda a: a.kind == "status")
        assert isinstance(online.message, VehicleStatus) and online.message.state == "online"
        os.kill(child.pid, signal.SIGKILL)  # no DISCONNECT: the broker sends the will
        offline = await got.wait_for(lambda a: isinstance(a.message, VehicleStatus)
                                     and a.message.state == "offline")
        assert offline.sysid == 3
    finally:
        child.stop()
        await watcher.close()
    late = bus_client(mosquitto, "operator", subscriptions=[TOPICS.all_status()])
    await _started(late)
    seen = Collector(late, clock)
    try:
        retained = await seen.wait_for(lambda a: a.kind == "status" and a.sysid == 3)
        assert isinstance(retained.message, VehicleStatus)
        assert retained.message.state == "offline"
    finally:
        await late.close()


@pytest.mark.process
@pytest.mark.parametrize("how", ["stop", "kill"])
async def test_broker_restart_mid_flight_recovers_within_5_s(
        broker_factory: BrokerFactory, how: str, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="companion.bus")
    broker = broker_factory(sysids=[1, 2])
    clock = MissionClock.starting_now()
    pub = bus_client(broker, "uav1", sysid=1, mission_time_s=clock.mission_time_s)
    sub = bus_client(broker, "uav2", sysid=2, subscriptions=TOPICS.companion_filters(),
                     mission_time_s=clock.mission_time_s)
    await _started(pub, sub)
    got = Collector(sub, clock)
    results: list[bool] = []

    async def fly() -> None:  # a 20 Hz state stream that never stops for the outage
        seq = 0
        while True:
            seq += 1
            results.append(await pub.publish_state(state(1, seq, clock.mission_time_s())))
            await asyncio.sleep(0.05)

    flying = asyncio.create_task(fly())
    try:
        await got.wait_for(_is_state(1))
        await asyncio.to_thread(broker.stop if how == "stop" else broker.kill)
        await asyncio.sleep(3.0)  # long enough for the backoff to reach its 2 s ceiling
        assert not pub.connected and not sub.connected
        assert pub.stats.dropped_disconnected["state"] > 10
        assert not flying.done()  # the publisher kept going without raising
        await asyncio.to_thread(broker.start)
        back_s = time.monotonic()
        first = await got.wait_for(lambda a: _is_state(1)(a) and a.arrival_s > back_s, 6.0)
        recovery_s = first.arrival_s - back_s
        print(f"broker {how}: first state after the broker's return in {recovery_s:.2f} s")
        assert recovery_s < 5.0
        assert pub.stats.connects == 2 and sub.stats.connects == 2
        # the restarted broker forgot retained messages: uav1 re-announced itself
        status = await got.wait_for(lambda a: a.kind == "status" and a.sysid == 1
                                    and a.arrival_s > back_s)
        assert isinstance(status.message, VehicleStatus) and status.message.state == "online"
        assert not [k for k in got.inbox.drops if k[1] != "stale"], got.inbox.stats()
    finally:
        flying.cancel()
        await pub.close()
        await sub.close()
    text = caplog.text
    assert "connection lost" in text and "after an outage of" in text


@pytest.mark.process
async def test_mqtt_311_works_too_and_drops_its_own_echoes(mosquitto: Mosquitto) -> None:
    clock = MissionClock.starting_now()
    uav1 = bus_client(mosquitto, "uav1", sysid=1, subscriptions=[TOPICS.all_states()],
                      protocol="3.1.1")
    uav2 = bus_client(mosquitto, "uav2", sysid=2, subscriptions=[TOPICS.all_states()],
                      protocol="3.1.1")
    await _started(uav1, uav2)
    got1, got2 = Collector(uav1, clock), Collector(uav2, clock)
    try:
        now = clock.mission_time_s()
        assert await uav1.publish_state(state(1, 1, now))
        assert await uav2.publish_state(state(2, 1, now))
        await got2.wait_for(_is_state(1, 1))
        await got1.wait_for(_is_state(2, 1))
        assert uav1.stats.echoes == 1 and uav2.stats.echoes == 1  # no "no local" in 3.1.1
        assert not [a for a in got1.accepted if a.sysid == 1]
        # no PUBACK reason codes in 3.1.1: a refused QoS 1 publish looks accepted, but the
        # broker still drops it
        assert await uav1.publish_raw(TOPICS.state(2), state(2, 9, now).to_payload(), qos=1)
        assert await uav1.publish_state(state(1, 2, now))
        await got2.wait_for(_is_state(1, 2))
        for _ in range(500):  # the echo of state 2 follows anything uav1 sent before it
            if uav1.stats.echoes >= 2:
                break
            await asyncio.sleep(0.01)
        assert uav1.stats.echoes == 2
        # uav1 itself would have received a forged vehicle-2 state had the broker taken it
        assert not [m for m in got1.raw if b'"seq":9' in m.payload]
    finally:
        await uav1.close()
        await uav2.close()


@pytest.mark.process
async def test_no_broker_publishes_are_dropped_and_counted_without_raising(
        mosquitto: Mosquitto) -> None:
    mosquitto.stop()
    client = bus_client(mosquitto, "uav1", sysid=1)
    await client.start()
    assert not await client.wait_connected(0.5)
    assert not await client.publish_state(state())
    assert client.stats.dropped_disconnected["state"] == 1
    assert client.stats.connect_failures >= 1
    await client.close()  # no exception, messages() ends
    assert [m async for m in client.messages()] == []


@pytest.mark.process
async def test_wrong_password_never_connects_and_never_raises(mosquitto: Mosquitto) -> None:
    client = BusClient(TOPICS, host=mosquitto.host, port=mosquitto.port, username="uav1",
                       password="wrong", sysid=1)
    await client.start()
    assert not await client.wait_connected(1.0)
    assert client.stats.connect_failures >= 1 and client.stats.connects == 0
    assert client.stats.last_error is not None
    await client.close()


@pytest.mark.process
async def test_own_password_hash_format_is_accepted_by_mosquitto(
        broker_factory: BrokerFactory) -> None:
    broker = broker_factory(sysids=[1], hash_with_tool=False)
    assert broker.passwd_path.read_text().startswith("operator:$7$101$")
    client = bus_client(broker, "uav1", sysid=1)
    await _started(client)
    await client.close()
    assert hash_password("x", salt=b"\0" * 12) == hash_password("x", salt=b"\0" * 12)


@pytest.mark.process
async def test_tls_listener_round_trip(broker_factory: BrokerFactory, tmp_path: Any) -> None:
    try:
        tls = make_self_signed_tls(tmp_path / "tls")
    except RuntimeError as exc:  # scripts/setup installs openssl: never a silent skip
        pytest.fail(f"{exc}: run scripts/setup (it installs openssl)")
    broker = broker_factory(sysids=[1, 2], tls=tls)
    clock = MissionClock.starting_now()
    uav1 = bus_client(broker, "uav1", sysid=1)
    uav2 = bus_client(broker, "uav2", sysid=2, subscriptions=[TOPICS.all_states()])
    await _started(uav1, uav2)
    got = Collector(uav2, clock)
    try:
        assert await uav1.publish_state(state(1, 1, clock.mission_time_s()))
        await got.wait_for(_is_state(1, 1))
    finally:
        await uav1.close()
        await uav2.close()
    # TLS without the pinned CA verifies against the system store: a self-signed broker is
    # refused (and nothing raises); plain text to the TLS listener never connects either
    for kwargs in ({"tls": True, "tls_ca_file": None}, {"tls": False, "tls_ca_file": None}):
        other = bus_client(broker, "uav1", sysid=1, **kwargs)
        await other.start()
        assert not await other.wait_connected(1.0), kwargs
        assert other.stats.connects == 0
        await other.close()


async def test_tls_client_verifies_with_the_system_store_without_a_ca_file() -> None:
    # mqtts:// without ca_file: TLS all the same (it used to be plain text), verified
    client = BusClient(TOPICS, host=LOOPBACK, port=1, username="u", password="p", tls=True)
    ctx = client._make_client()._client._ssl_context
    assert isinstance(ctx, ssl.SSLContext) and ctx.verify_mode == ssl.CERT_REQUIRED
    assert ctx.check_hostname
    plain = BusClient(TOPICS, host=LOOPBACK, port=1, username="u", password="p")
    assert plain._make_client()._client._ssl_context is None


@pytest.mark.process
def test_broker_cli_prints_its_address(tmp_path: Any) -> None:
    child = ChildProcess(python_module("sim.broker", "--dir", str(tmp_path / "b"),
                                       "--fleet", "cli", "--vehicles", "2"))
    try:
        line = child.wait_for_line("broker ready", 20.0)
        creds = json.loads((tmp_path / "b" / "credentials.json").read_text())
        assert f"127.0.0.1:{creds['port']}" in line
        assert set(creds["users"]) == {"operator", "target", "monitor", "uav1", "uav2"}
        assert "user uav2\ntopic write uavc/v1/cli/vehicle/2/#" in (tmp_path / "b" / "acl"
                                                                   ).read_text()
    finally:
        assert child.stop() == 0
