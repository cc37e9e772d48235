"""The MQTT bus (issue 6): BusClient against a real mosquitto (ACL, last will, broker restart,
TLS), all on free 127.0.0.1 ports, every broker and child ended by its pid. The topic layout
and payload codec are in tests/test_bus_codec.py, the Inbox in tests/test_bus_inbox.py."""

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

from companion.bus.client import BusClient
from companion.bus.inbox import Accepted, Inbox
from companion.bus.messages import (
    BusMessage,
    ObstacleList,
    OperatorCommand,
    TargetTrack,
    VehicleState,
    VehicleStatus,
)
from companion.bus.mqtt import RawMessage
from companion.clock import MissionClock
from sim.fleet.broker import Mosquitto, hash_password, make_self_signed_tls
from sim.net import LOOPBACK
from tests.helpers.broker import TEST_FLEET, TOPICS, BrokerFactory, bus_client
from tests.helpers.bus import SAMPLES, signed, state
from tests.helpers.processes import ChildProcess, python_module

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
