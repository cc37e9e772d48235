"""The MQTT connection of one bus participant (companion, operator tool, target publisher).

:class:`BusClient` keeps its connection to the fleet's broker (MQTT v5, which mosquitto 2 and
paho 2 support, or 3.1.1) across outages: it reconnects with a jittered backoff
(companion.backoff), and on every (re)connect subscribes again and re-publishes its retained
messages (clean start, a broker without persistence). It never raises into the caller on a
broker outage: a publish while disconnected returns False and is counted in ``stats``. QoS,
retain and expiry per topic: POLICY. The wire-level client is companion.bus.mqtt.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import ssl
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import aiomqtt
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties
from paho.mqtt.reasoncodes import ReasonCode
from paho.mqtt.subscribeoptions import SubscribeOptions

from companion import lockstep
from companion.backoff import Backoff
from companion.bus.auth import SIGNED_KINDS, sign_payload
from companion.bus.inbox import DEFAULT_MAX_AGE_S
from companion.bus.lockstep_gate import (
    BusGate,
    barrier_filters,
    barrier_topic,
    publish_barrier_task,
)
from companion.bus.messages import (
    BusMessage,
    ObstacleList,
    OperatorCommand,
    TargetTrack,
    VehicleState,
    VehicleStatus,
)
from companion.bus.mqtt import (
    MAX_QUEUED_OUTGOING,
    PROTOCOLS,
    SUBSCRIBE_BATCH,
    BusStats,
    MqttClient,
    RawMessage,
)
from companion.bus.topics import Kind, Topics, check_filter
from companion.clock import monotonic_s

LOG = logging.getLogger("companion.bus")

BACKOFF_INITIAL_S = 0.1
BACKOFF_MAX_S = 2.0



@dataclass(frozen=True)
class _Policy:
    qos: int
    retain: bool
    expiry_s: float | None  # mission seconds


POLICY: dict[Kind, _Policy] = {
    "state": _Policy(0, False, DEFAULT_MAX_AGE_S["state"]),
    "status": _Policy(1, True, None),
    "target": _Policy(0, False, DEFAULT_MAX_AGE_S["target"]),
    "obstacles": _Policy(1, True, None),
    "cmd": _Policy(1, False, DEFAULT_MAX_AGE_S["cmd"]),
}


class BusClient:
    """One participant's connection to the fleet's broker, kept alive across outages.

    ``sysid`` is the companion's own vehicle (None for an operator tool or a target
    publisher): it gets a last will and an ``online`` status on its status topic.
    ``subscriptions`` are topic filters (a companion: ``Topics.companion_filters_per_vehicle``).
    ``mission_time_s`` stamps the status messages (None: ``t_s`` is null).
    ``admit(topic, monotonic_s)`` (a :class:`~companion.bus.ratelimit.SourceLimiter`) may
    refuse an incoming message before it is queued (counted in ``stats.rate_limited``).
    ``operator_key`` signs what ``publish_cmd`` and ``publish_obstacles`` send
    (companion.bus.auth); without it they refuse to publish.
    ``tls``: verified TLS, trusting ``tls_ca_file`` (which implies ``tls``) or else the
    system CA store; there is no unverified mode.
    Use ``await start()`` (or ``async with``), read ``messages()``, ``await close()``.
    """

    def __init__(self, topics: Topics, *, host: str, port: int, username: str,
                 password: str, client_id: str | None = None, sysid: int | None = None,
                 subscriptions: Sequence[str] = (), tls: bool = False,
                 tls_ca_file: Path | None = None,
                 keepalive_s: int = 5, connect_timeout_s: float = 3.0,
                 publish_timeout_s: float = 2.0, backoff_initial_s: float = BACKOFF_INITIAL_S,
                 backoff_max_s: float = BACKOFF_MAX_S, queue_size: int = 10000,
                 time_scale: float = 1.0, protocol: Literal["5", "3.1.1"] = "5",
                 mission_time_s: Callable[[], float] | None = None,
                 admit: Callable[[str, float], bool] | None = None,
                 operator_key: bytes | None = None,
                 lockstep_member: bool | None = None) -> None:
        if sysid is not None:
            topics.status(sysid)  # validates the sysid
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale must be finite and > 0, got {time_scale}")
        self.topics = topics
        self.host, self.port = host, int(port)
        self.username, self._password = username, password
        self.client_id = client_id or username
        self.sysid = sysid
        self.subscriptions = tuple(check_filter(f) for f in subscriptions)
        self.tls = tls or tls_ca_file is not None
        self.tls_ca_file = tls_ca_file
        self.keepalive_s = int(keepalive_s)
        self.connect_timeout_s = connect_timeout_s
        self.publish_timeout_s = publish_timeout_s
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.mission_time_s = mission_time_s
        self.admit = admit
        self._operator_key = operator_key
        self.stats = BusStats()
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {sorted(PROTOCOLS)}, got {protocol!r}")
        self.protocol = protocol
        self._protocol = PROTOCOLS[protocol]
        # v3.1.1 has no "no local": drop our own vehicle's echoes on arrival
        self._echo_prefix = (None if protocol == "5" or sysid is None
                             else topics.vehicle(sysid) + "/")
        self._expiry: dict[Kind, Properties] = {}
        for kind, policy in POLICY.items():
            if policy.expiry_s is not None:
                props = Properties(PacketTypes.PUBLISH)  # type: ignore[no-untyped-call]
                props.MessageExpiryInterval = max(1, math.ceil(policy.expiry_s / time_scale))
                self._expiry[kind] = props
        self._queue: asyncio.Queue[RawMessage | None] = asyncio.Queue(maxsize=queue_size)
        self._client: MqttClient | None = None
        self._connected = asyncio.Event()
        self._closing = False
        self._wake = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._owned_retained: dict[str, tuple[Kind, bytes]] = {}
        self._connecting = False
        self._gate: BusGate | None = None
        participant = lockstep.current()
        # In a lockstep run a companion or the target publisher takes part in the step rule
        # (companion/bus/lockstep_gate.py); an operator's tool stays outside, as a person.
        if participant is not None and (sysid is not None if lockstep_member is None
                                        else lockstep_member):
            self._gate = BusGate(
                barrier_topic(topics, sysid), connected=self._connected.is_set,
                connecting=lambda: self._connecting,
                publish=publish_barrier_task(
                    self.publish_raw),
                release=self._accept)
            self.subscriptions = (*self.subscriptions, *barrier_filters(topics))
            participant.add_gate(self._gate)

    # Lifecycle.
    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    async def start(self) -> None:
        """Start the connection loop (returns at once; see ``wait_connected``)."""
        if self._task is None:
            self._task = asyncio.create_task(self._run(), name=f"bus-{self.client_id}")

    async def wait_connected(self, timeout_s: float) -> bool:
        """True once connected, subscribed and announced; False after ``timeout_s``."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._connected.wait(), timeout_s)
        return self.connected

    async def close(self) -> None:
        """Publish ``offline`` (retained), disconnect cleanly, end ``messages()``."""
        if self._closing:
            return
        if self.sysid is not None and self.connected:
            await self.publish_status(VehicleStatus(sysid=self.sysid, state="offline",
                                                    t_s=self._now()))
        self._closing = True
        self._wake.set()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        self._connected.clear()
        self._client = None
        self._put(None)

    async def __aenter__(self) -> BusClient:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # Receiving.
    async def messages(self) -> AsyncIterator[RawMessage]:
        """Raw messages from all connections, in arrival order, until ``close()``."""
        while True:
            item = await self._queue.get()
            if item is None:
                return
            yield item

    def _put(self, item: RawMessage | None) -> None:
        while True:
            try:
                self._queue.put_nowait(item)
                return
            except asyncio.QueueFull:
                # Newest data is worth more than oldest: drop from the head.
                self._queue.get_nowait()
                self.stats.queue_overflow += 1

    # Publishing.
    async def publish_state(self, msg: VehicleState) -> bool:
        return await self._publish("state", self.topics.state(msg.sysid), msg)

    async def publish_status(self, msg: VehicleStatus) -> bool:
        return await self._publish("status", self.topics.status(msg.sysid), msg)

    async def publish_target(self, msg: TargetTrack) -> bool:
        return await self._publish("target", self.topics.target_track(), msg)

    async def publish_obstacles(self, msg: ObstacleList) -> bool:
        return await self._publish("obstacles", self.topics.obstacles(), msg)

    async def publish_cmd(self, msg: OperatorCommand) -> bool:
        return await self._publish("cmd", self.topics.cmd(), msg)

    async def publish_raw(self, topic: str, payload: bytes, *, qos: int = 0,
                          retain: bool = False) -> bool:
        """Publish bytes as they are (tests, tools); same outage handling."""
        return await self._send("raw", topic, payload, qos, retain, None)

    async def _publish(self, kind: Kind, topic: str, msg: BusMessage) -> bool:
        policy = POLICY[kind]
        payload = msg.to_payload()
        if kind in SIGNED_KINDS:
            if self._operator_key is None:
                raise ValueError(f"bus {self.client_id}: publishing {kind} needs an operator "
                                 "key (operator input is signed: companion.bus.auth)")
            payload = sign_payload(payload, self._operator_key)
        if policy.retain:
            self._owned_retained[topic] = (kind, payload)
        return await self._send(kind, topic, payload, policy.qos, policy.retain,
                                self._expiry.get(kind))

    async def _send(self, kind: str, topic: str, payload: bytes, qos: int, retain: bool,
                    props: Properties | None) -> bool:
        client = self._client
        if client is None or not self._connected.is_set():
            self.stats.dropped_disconnected[kind] += 1
            return False
        return await self._send_on(client, kind, topic, payload, qos, retain, props)

    async def _send_on(self, client: MqttClient, kind: str, topic: str, payload: bytes, qos: int,
                       retain: bool, props: Properties | None) -> bool:
        if self._gate is not None:
            self._gate.published(topic)  # (its step's barrier goes after it)
        try:
            reason = await client.publish_checked(topic, payload, qos, retain, props,
                                                  self.publish_timeout_s)
        except aiomqtt.MqttError as exc:
            self.stats.publish_errors[kind] += 1
            self.stats.last_error = f"publish {topic}: {exc}"
            return False
        # (an ACL refusal: a v5 broker's PUBACK reason 135, not authorised; silent for QoS 0)
        if reason is not None and reason.is_failure:
            self.stats.refused[kind] += 1
            self.stats.last_refusal = f"{topic}: {reason} ({reason.value})"
            LOG.warning("bus %s: publish to %s refused by the broker: %s", self.client_id,
                        topic, reason)
            return False
        self.stats.published[kind] += 1
        return True

    # The connection loop.
    def _now(self) -> float | None:
        return None if self.mission_time_s is None else float(self.mission_time_s())

    def _make_client(self) -> MqttClient:
        will = None
        if self.sysid is not None:
            offline = VehicleStatus(sysid=self.sysid, state="offline", t_s=None)
            will = aiomqtt.Will(self.topics.status(self.sysid), offline.to_payload(), qos=1,
                                retain=True)
        tls_context = None
        if self.tls:
            # Verified TLS: the pinned CA, else the system store (never unverified).
            tls_context = ssl.create_default_context(
                cafile=None if self.tls_ca_file is None else str(self.tls_ca_file))
        if self._protocol == aiomqtt.ProtocolVersion.V5:
            session: dict[str, Any] = {"clean_start": True}
        else:
            session = {"clean_session": True}
        return MqttClient(self.host, self.port, username=self.username,
                       password=self._password, identifier=self.client_id,
                       protocol=self._protocol, will=will, sink=self._on_raw,
                       keepalive=self.keepalive_s, timeout=self.connect_timeout_s,
                       tls_context=tls_context, **session,
                       # paho's outgoing queue is unbounded by default: a slow broker
                       # must not grow it without end (QoS 0 states are superseded anyway)
                       max_queued_outgoing_messages=MAX_QUEUED_OUTGOING,
                       logger=logging.getLogger(f"companion.bus.mqtt.{self.client_id}"))

    async def _session(self, client: MqttClient) -> None:
        """Subscribe, announce, re-publish owned retained messages, then pump messages."""
        await self._subscribe(client, self.subscriptions)
        if self.sysid is not None:
            online = VehicleStatus(sysid=self.sysid, state="online", t_s=self._now())
            self._owned_retained[self.topics.status(self.sysid)] = ("status",
                                                                     online.to_payload())
        for topic, (kind, payload) in list(self._owned_retained.items()):
            policy = POLICY[kind]
            await self._send_on(client, kind, topic, payload, policy.qos, policy.retain, None)
        self._connected.set()
        self._connecting = False
        async for _ in client.messages:  # messages go to _on_raw; this ends in MqttError
            pass

    async def _subscribe(self, client: MqttClient, filters: Sequence[str]) -> None:
        """Subscribe in batches (a companion has a filter per possible neighbour)."""
        v5 = self._protocol == aiomqtt.ProtocolVersion.V5
        for i in range(0, len(filters), SUBSCRIBE_BATCH):
            batch = list(filters[i:i + SUBSCRIBE_BATCH])
            codes: Sequence[Any]
            if v5:
                opts = SubscribeOptions(qos=1, noLocal=True)
                codes = await client.subscribe([(f, opts) for f in batch])
            else:
                codes = await client.subscribe([(f, 1) for f in batch])
            for topic_filter, code in zip(batch, codes, strict=False):
                if isinstance(code, ReasonCode) and code.is_failure:
                    LOG.warning("bus %s: subscription %s refused: %s", self.client_id,
                                topic_filter, code)

    async def subscribe(self, topic_filter: str) -> None:
        """Receive ``topic_filter`` too, now if connected and after every reconnect."""
        check_filter(topic_filter)
        if topic_filter in self.subscriptions:
            return
        self.subscriptions = (*self.subscriptions, topic_filter)
        client = self._client
        if client is not None and self.connected:
            with contextlib.suppress(aiomqtt.MqttError):
                await self._subscribe(client, [topic_filter])

    async def unsubscribe(self, topic_filter: str) -> None:
        """Stop receiving ``topic_filter`` (the broker stops sending it), also after
        reconnects."""
        self.subscriptions = tuple(f for f in self.subscriptions if f != topic_filter)
        client = self._client
        if client is not None and self.connected:
            with contextlib.suppress(aiomqtt.MqttError):
                await client.unsubscribe(topic_filter, timeout=self.publish_timeout_s)

    def _on_raw(self, topic: str, payload: bytes) -> None:
        if self._echo_prefix is not None and topic.startswith(self._echo_prefix):
            self.stats.echoes += 1  # MQTT 3.1.1 has no "no local": our own publishes
            return
        if self._gate is not None and self._gate.take(topic, payload):
            return  # (lockstep: handed over at the next step's start)
        self._accept(topic, payload)

    def _accept(self, topic: str, payload: bytes) -> None:
        now = monotonic_s()
        if self.admit is not None and not self.admit(topic, now):
            self.stats.rate_limited += 1
            return
        self.stats.received += 1
        self._put(RawMessage(topic, payload, now))

    async def _run(self) -> None:
        # Jitter seeded from this client's identity: deterministic per client, distinct per
        # vehicle (companion.backoff).
        backoff = Backoff(self.backoff_initial_s, self.backoff_max_s,
                          seed=f"{self.client_id}@{self.host}:{self.port}")
        failures = 0
        while not self._closing:
            was_connected = False
            self._connecting = True
            try:
                client = self._make_client()
                async with client:
                    self._client = client
                    was_connected = True
                    now = monotonic_s()
                    self.stats.connects += 1
                    self.stats.connected_at_s = now
                    lost_at = self.stats.disconnected_at_s
                    outage = ("" if lost_at is None else
                              f" after an outage of {now - lost_at:.2f} s ({failures} failed "
                              "attempts)")
                    LOG.info("bus %s: connected to %s:%d%s", self.client_id, self.host,
                             self.port, outage)
                    failures = 0
                    await self._session(client)
                    raise aiomqtt.MqttError("message stream ended")
            except Exception as exc:  # MqttError, OSError, ssl, ...: never raise to the caller
                self.stats.last_error = f"{type(exc).__name__}: {exc}"
                if not isinstance(exc, aiomqtt.MqttError | OSError):
                    LOG.exception("bus %s: unexpected error in the connection", self.client_id)
                if was_connected:
                    now = monotonic_s()
                    self.stats.disconnects += 1
                    self.stats.disconnected_at_s = now
                    # Back off from the start only after a connection that held: a session
                    # that fails at once (ACL, bad filter) must not reconnect in a tight loop.
                    assert self.stats.connected_at_s is not None
                    if now - self.stats.connected_at_s >= self.backoff_max_s:
                        backoff.reset()
                    LOG.warning("bus %s: connection lost: %s; reconnecting", self.client_id,
                                self.stats.last_error)
                else:
                    self.stats.connect_failures += 1
                    failures += 1
                    level = logging.WARNING if failures == 1 else logging.DEBUG
                    LOG.log(level, "bus %s: cannot connect to %s:%d: %s (retrying, backoff "
                            "up to %.1f s)", self.client_id, self.host, self.port,
                            self.stats.last_error, self.backoff_max_s)
            finally:
                self._connecting = False
                self._connected.clear()
                self._client = None
            if self._closing:
                break
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), backoff.next_delay_s())
