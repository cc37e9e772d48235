"""The MQTT topic layout (version 1) of a fleet.

::

    <prefix>/<fleet>/vehicle/<sysid>/state    VehicleState    QoS 0, not retained, expiry 2 s
    <prefix>/<fleet>/vehicle/<sysid>/status   VehicleStatus   QoS 1, retained (last will: offline)
    <prefix>/<fleet>/target/track             TargetTrack     QoS 0, not retained, expiry 5 s
    <prefix>/<fleet>/obstacles                ObstacleList    QoS 1, retained, signed
    <prefix>/<fleet>/cmd                      OperatorCommand QoS 1, not retained, expiry 10 s,
                                                              signed, addressed in the payload

The layout version is part of the prefix (default ``uavc/v1``): a future layout gets a new
prefix and both can share one broker. ``<sysid>`` is the vehicle's MAVLink system id in decimal
(1..254), so a broker ACL can give user ``uav<sysid>`` write access to exactly
``<prefix>/<fleet>/vehicle/<sysid>/#``. Why each topic has its QoS, retain and expiry:
docs/distributed.md ("Topics", "The client's connection").
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

LAYOUT_VERSION = 1
DEFAULT_PREFIX = f"uavc/v{LAYOUT_VERSION}"

Kind = Literal["state", "status", "target", "obstacles", "cmd"]
KINDS: tuple[Kind, ...] = ("state", "status", "target", "obstacles", "cmd")

_FLEET_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_LEVEL_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def _check_sysid(sysid: int) -> int:
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 254:
        raise ValueError(f"sysid must be an integer in 1..254, got {sysid!r}")
    return sysid


def check_filter(topic_filter: str) -> str:
    """A valid MQTT subscription filter (``+`` whole levels, ``#`` only last), else ValueError."""
    levels = topic_filter.split("/")
    ok = bool(topic_filter) and "\0" not in topic_filter and len(topic_filter) <= 1024
    for i, level in enumerate(levels):
        if ("#" in level and (level != "#" or i != len(levels) - 1)) or \
                ("+" in level and level != "+"):
            ok = False
    if not ok:
        raise ValueError(f"not a valid MQTT topic filter: {topic_filter[:100]!r}")
    return topic_filter


@dataclass(frozen=True)
class TopicRef:
    """What a concrete topic is: its kind and, for vehicle topics, the sysid in it."""

    kind: Kind
    sysid: int | None = None


@dataclass(frozen=True)
class Topics:
    """Topic names and subscription filters of one fleet under one layout prefix.

    ``prefix`` is one or more levels (``uavc/v1``); ``fleet`` is a single level of letters,
    digits, ``_ . -`` (so no ``+``, ``#`` or ``/``).
    """

    fleet: str
    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        if not _FLEET_RE.match(self.fleet):
            raise ValueError(f"fleet name must be 1..64 of [A-Za-z0-9_.-] (no '+', '#', '/'): "
                             f"{self.fleet!r}")
        levels = self.prefix.split("/")
        if not self.prefix or not all(_LEVEL_RE.match(level) for level in levels):
            raise ValueError(f"topic prefix must be '/'-separated levels of [A-Za-z0-9_.-] "
                             f"(no wildcards, no empty levels): {self.prefix!r}")

    @property
    def root(self) -> str:
        """``<prefix>/<fleet>``: every topic of the fleet is below it."""
        return f"{self.prefix}/{self.fleet}"

    # Concrete topics.
    def vehicle(self, sysid: int) -> str:
        """``<root>/vehicle/<sysid>``: the subtree a companion may write (ACL)."""
        return f"{self.root}/vehicle/{_check_sysid(sysid)}"

    def state(self, sysid: int) -> str:
        return f"{self.vehicle(sysid)}/state"

    def status(self, sysid: int) -> str:
        return f"{self.vehicle(sysid)}/status"

    def target_track(self) -> str:
        return f"{self.root}/target/track"

    def obstacles(self) -> str:
        return f"{self.root}/obstacles"

    def cmd(self) -> str:
        return f"{self.root}/cmd"

    # Subscription filters.
    def all_states(self) -> str:
        return f"{self.root}/vehicle/+/state"

    def all_status(self) -> str:
        return f"{self.root}/vehicle/+/status"

    def everything(self) -> str:
        return f"{self.root}/#"

    def companion_filters(self) -> tuple[str, ...]:
        """What a companion subscribes to: every vehicle's state and status, the target
        track, the obstacles and operator commands."""
        return (self.all_states(), self.all_status(), self.target_track(), self.obstacles(),
                self.cmd())

    def companion_filters_per_vehicle(self, own: frozenset[int] = frozenset()
                                      ) -> tuple[str, ...]:
        """What a companion subscribes to, with a state and a status filter per other
        sysid instead of the wildcards, so that it can stop one vehicle's topics alone (a
        flood: companion.bus.fleet_bus) and the broker then stops sending them."""
        vehicles = [f for s in range(1, 255) if s not in own
                    for f in (self.state(s), self.status(s))]
        return (*vehicles, self.target_track(), self.obstacles(), self.cmd())

    def parse(self, topic: str) -> TopicRef | None:
        """The kind (and sysid) of a concrete topic of this fleet; None if it is not one."""
        root = self.root + "/"
        if not topic.startswith(root):
            return None
        rest = topic[len(root):]
        if rest == "target/track":
            return TopicRef("target")
        if rest == "obstacles":
            return TopicRef("obstacles")
        if rest == "cmd":
            return TopicRef("cmd")
        parts = rest.split("/")
        if len(parts) == 3 and parts[0] == "vehicle" and parts[2] in ("state", "status"):
            text = parts[1]
            if not (text.isascii() and text.isdigit()) or (len(text) > 1 and text[0] == "0"):
                return None
            sysid = int(text)
            if not 1 <= sysid <= 254:
                return None
            return TopicRef("state" if parts[2] == "state" else "status", sysid)
        return None
