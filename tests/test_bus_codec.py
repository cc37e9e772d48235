"""The MQTT bus (issue 6): the topic layout and the payload codec (every kind's schema, range
checks, one-line reasons for a malformed payload, a parse fuzz)."""

from __future__ import annotations

import json
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.bus.client import BusClient
from companion.bus.messages import (
    MAX_OBSTACLES,
    MAX_PAYLOAD_BYTES,
    MODELS,
    BadMessageError,
    OperatorCommand,
    TargetTrack,
    parse,
)
from companion.bus.topics import KINDS, Kind, TopicRef, Topics, check_filter
from sim.net import LOOPBACK
from tests.helpers.broker import TEST_FLEET, TOPICS
from tests.helpers.bus import MALFORMED, SAMPLES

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
