"""The target's value types (its state, and an estimate with the time it refers to) and scripted
target motion on mission time: constant velocity, or waypoints at a constant speed.

Pure functions of mission time (no clock), shared by the simulator (the true target) and the
companion (a scripted target source).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import pairwise


@dataclass(frozen=True)
class TargetState:
    """Target position and velocity in the fleet frame (ENU m, m/s)."""

    x_m: float
    y_m: float
    vx_m_s: float
    vy_m_s: float


@dataclass(frozen=True)
class TargetEstimate:
    """A target estimate and the mission time it refers to."""

    state: TargetState
    t_s: float

    def predicted(self, t_s: float) -> TargetState:
        dt = t_s - self.t_s
        s = self.state
        return TargetState(s.x_m + s.vx_m_s * dt, s.y_m + s.vy_m_s * dt, s.vx_m_s, s.vy_m_s)


@dataclass(frozen=True)
class ConstantVelocityTarget:
    """p(t) = p0 + v max(t, 0): the mission starts at t = 0, so before it the target waits
    at its start (as WaypointTarget does), and a companion that starts early sees the t = 0
    geometry rather than a target extrapolated backwards."""

    start_m: tuple[float, float]
    velocity_m_s: tuple[float, float]

    def state_at(self, t_s: float) -> TargetState:
        vx, vy = self.velocity_m_s
        t = max(t_s, 0.0)
        return TargetState(self.start_m[0] + vx * t, self.start_m[1] + vy * t, vx, vy)

    @property
    def start_state(self) -> TargetState:
        return self.state_at(0.0)


@dataclass(frozen=True)
class WaypointTarget:
    """Moves through ``waypoints_m`` at ``speed_m_s`` from t = 0, then stops (or loops)."""

    waypoints_m: tuple[tuple[float, float], ...]
    speed_m_s: float
    loop: bool = False

    def __post_init__(self) -> None:
        if len(self.waypoints_m) < 2 or not self.speed_m_s > 0:
            raise ValueError("a waypoint target needs >= 2 waypoints and speed_m_s > 0")

    def state_at(self, t_s: float) -> TargetState:
        pts = list(self.waypoints_m) + ([self.waypoints_m[0]] if self.loop else [])
        legs = [(a, b, math.dist(a, b)) for a, b in pairwise(pts)]
        total = sum(length for _, _, length in legs)
        s = max(t_s, 0.0) * self.speed_m_s
        if self.loop and total > 0:
            s = math.fmod(s, total)
        for a, b, length in legs:
            if s <= length and length > 0:
                f = s / length
                ux, uy = (b[0] - a[0]) / length, (b[1] - a[1]) / length
                return TargetState(a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]),
                                   ux * self.speed_m_s, uy * self.speed_m_s)
            s -= length
        end = pts[-1]
        return TargetState(end[0], end[1], 0.0, 0.0)

    @property
    def start_state(self) -> TargetState:
        return self.state_at(0.0)


TargetMotion = ConstantVelocityTarget | WaypointTarget
