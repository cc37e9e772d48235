"""The MQTT wire of a bus connection (for companion.bus.client.BusClient): aiomqtt's client
with incoming messages handed straight to a sink and the PUBACK reason code of each QoS 1
publish kept, the message as it came off the wire, and the connection's counters."""

from __future__ import annotations

import contextlib
import socket
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import aiomqtt
from paho.mqtt.properties import Properties
from paho.mqtt.reasoncodes import ReasonCode

PROTOCOLS = {"5": aiomqtt.ProtocolVersion.V5, "3.1.1": aiomqtt.ProtocolVersion.V311}


class RawMessage(NamedTuple):
    """A message as it came off the wire: topic, payload, monotonic arrival stamp."""

    topic: str
    payload: bytes
    arrival_s: float


@dataclass
class BusStats:
    """What the connection did (counters by message kind where it matters)."""

    connects: int = 0
    disconnects: int = 0
    connect_failures: int = 0
    published: Counter[str] = field(default_factory=Counter)
    dropped_disconnected: Counter[str] = field(default_factory=Counter)
    publish_errors: Counter[str] = field(default_factory=Counter)
    refused: Counter[str] = field(default_factory=Counter)
    received: int = 0
    rate_limited: int = 0
    echoes: int = 0
    queue_overflow: int = 0
    last_error: str | None = None
    last_refusal: str | None = None
    connected_at_s: float | None = None      # monotonic, last successful connect
    disconnected_at_s: float | None = None   # monotonic, last loss of the connection

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able data (counters as dicts)."""
        return {f.name: dict(v) if isinstance(v := getattr(self, f.name), Counter) else v
                for f in fields(self)}


SUBSCRIBE_BATCH = 64
"""Topic filters per SUBSCRIBE packet."""
MAX_QUEUED_OUTGOING = 1000
"""Messages paho may queue for a slow or absent broker before publishes fail (counted)."""


class MqttClient(aiomqtt.Client):
    """aiomqtt's client with two changes, both on aiomqtt 2.x's paho callbacks:

    - incoming messages go straight to ``sink(topic, payload)`` from paho's ``on_message``
      (aiomqtt's own path builds a ``Message`` and a validated ``Topic`` and runs a task per
      message in its iterator: about 30 % of the receive cost in ``scripts/bench_bus.py``);
      ``messages`` then only serves to notice the disconnection;
    - the PUBACK reason code of each QoS 1 publish is kept (aiomqtt drops it). This relies on
      aiomqtt calling paho's ``publish`` synchronously inside its own ``publish``; without it
      reasons stay unknown (None), never wrong.
    """

    def __init__(self, *args: Any, sink: Callable[[str, bytes], None], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._sink = sink
        self._mid_sink: list[int] | None = None
        self._awaited: set[int] = set()          # mids of checked publishes in flight
        self._reasons: dict[int, ReasonCode] = {}
        paho_publish = self._client.publish

        def publish(*a: Any, **kw: Any) -> Any:
            info = paho_publish(*a, **kw)
            sink = self._mid_sink
            if sink is not None:  # the checked publish that set it, and only that one
                self._mid_sink = None
                sink.append(info.mid)
                self._awaited.add(info.mid)
            return info

        self._client.publish = publish  # type: ignore[method-assign]

    def _on_socket_open(self, client: Any, userdata: Any, sock: Any) -> None:
        # paho leaves Nagle's algorithm on: a small publish right after another (a barrier
        # after a state, a status after a state) then waits for the first one's ACK, up to
        # the peer's delayed-ACK time (tens of ms), where the broker already sends at once.
        if isinstance(sock, socket.socket) and sock.family in (socket.AF_INET, socket.AF_INET6):
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        super()._on_socket_open(client, userdata, sock)

    def _on_message(self, client: Any, userdata: Any, message: Any) -> None:
        try:
            topic = message.topic  # paho decodes UTF-8 (mosquitto has validated it)
        except UnicodeDecodeError:
            return
        self._sink(topic, message.payload)

    def _on_publish(self, client: Any, userdata: Any, mid: int,
                    reason_code: ReasonCode, properties: Any) -> None:
        if mid in self._awaited:
            self._reasons[mid] = reason_code
        super()._on_publish(client, userdata, mid, reason_code, properties)

    async def publish_checked(self, topic: str, payload: bytes, qos: int, retain: bool,
                              properties: Properties | None, timeout_s: float
                              ) -> ReasonCode | None:
        """Publish; for QoS 1 the broker's PUBACK reason code (None if unknown)."""
        if qos == 0:
            await self.publish(topic, payload, qos=0, retain=retain, properties=properties,
                               timeout=timeout_s)
            return None
        sink: list[int] = []
        # Awaited directly, aiomqtt's publish calls paho's synchronously, before its first
        # suspension, so the mid the wrapper above records is this publish's.
        self._mid_sink = sink
        reason: ReasonCode | None = None
        try:
            await self.publish(topic, payload, qos=qos, retain=retain, properties=properties,
                               timeout=timeout_s)
        finally:
            if self._mid_sink is sink:
                self._mid_sink = None
            for mid in sink:
                self._awaited.discard(mid)
                reason = self._reasons.pop(mid, None)
        return reason

