"""The other aircraft of a distributed fleet, as this companion learns them from the bus.

In the single-process fleet every vehicle has its own session and telemetry. In distributed
mode (one companion per aircraft) the others arrive as published states (companion.bus
VehicleState, fleet frame, mission time). Each neighbour is kept as a
:class:`~companion.telemetry.TelemetryState` filled from its messages, so the fleet's
guidance tick treats it exactly like a vehicle of its own: extrapolated to the tick with its
velocity, excluded when older than the neighbour timeout (its state then is stale and, with
spacing auto, the others re-space), and never commanded.

Slots: the guidance keeps per-vehicle memory, so neighbours get fixed slots in the order they
first appear (``max_neighbours`` of them); a neighbour that comes back keeps its slot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.bus.messages import VehicleState
from companion.config.geo import GeoOrigin
from companion.telemetry import PositionSample, TelemetryState
from companion.vehicle.lifecycle import NOT_COMMANDABLE


@dataclass
class Neighbour:
    sysid: int
    name: str
    telemetry: TelemetryState
    lifecycle: str = "waiting"
    publisher_fresh: bool = False
    messages: int = 0


@dataclass
class Neighbours:
    """Neighbour states from the bus, in fixed guidance slots."""

    origin: GeoOrigin
    own_sysids: frozenset[int]
    max_neighbours: int = 16
    slots: list[Neighbour] = field(default_factory=list)
    ignored_full: int = 0
    """States from a sysid that found every slot taken."""

    def update(self, msg: VehicleState, arrival_s: float) -> bool:
        """Take one validated state (``arrival_s``: monotonic wall time it arrived)."""
        if msg.sysid in self.own_sysids:
            return False  # our own echo
        slot = next((n for n in self.slots if n.sysid == msg.sysid), None)
        if slot is None:
            if len(self.slots) >= self.max_neighbours:
                self.ignored_full += 1
                return False
            slot = Neighbour(msg.sysid, msg.name, TelemetryState(msg.sysid, self.origin))
            self.slots.append(slot)
        values = (msg.x_m, msg.y_m, msg.h_m, msg.vx_m_s, msg.vy_m_s, msg.psi_rad, msg.t_s)
        if not all(math.isfinite(v) for v in values):
            return False
        tel = slot.telemetry
        tel.position = PositionSample(msg.x_m, msg.y_m, msg.h_m, msg.vx_m_s, msg.vy_m_s, 0.0,
                                      msg.t_s, arrival_s)
        tel.heading_rad = msg.psi_rad
        tel.heading_arrival_s = arrival_s
        slot.lifecycle = msg.lifecycle
        slot.publisher_fresh = msg.fresh
        slot.messages += 1
        return True

    def __post_init__(self) -> None:
        # Slots not yet taken: telemetry without a position, never fresh, never live.
        self._empty = [TelemetryState(0, self.origin) for _ in range(self.max_neighbours)]

    def telemetry(self) -> list[TelemetryState]:
        """``max_neighbours`` entries: the neighbours in slot order, then empty slots."""
        taken = [n.telemetry for n in self.slots]
        return taken + self._empty[len(taken):]

    def commandable(self) -> list[bool]:
        """Whether each slot counts for phase spacing: its own companion guides it with fresh
        data (a neighbour taken over, held or without fresh data of its own flies something
        else)."""
        taken = [n.publisher_fresh and n.lifecycle not in NOT_COMMANDABLE for n in self.slots]
        return taken + [False] * (self.max_neighbours - len(taken))

    def names(self) -> list[str]:
        return [n.name for n in self.slots] + [""] * (self.max_neighbours - len(self.slots))
