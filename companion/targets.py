"""The target's value types (its state, and an estimate with the time it refers to) and scripted
target motion on mission time: constant velocity, waypoints at a constant speed, or a
sequence of legs (constant turn rate and speed each: a target that turns, stops and restarts).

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


@dataclass(frozen=True)
class TargetLeg:
    """One leg of a ``ManeuverTarget``: ``duration_s`` at ``speed_m_s`` (None = the previous
    leg's speed) turning at ``turn_rate_rad_s`` (+ CCW; ignored while the speed is 0)."""

    duration_s: float
    speed_m_s: float | None = None
    turn_rate_rad_s: float = 0.0


@dataclass(frozen=True)
class ManeuverTarget:
    """Starts at ``start_m`` with ``velocity_m_s`` and flies ``legs`` in turn from t = 0.

    Within a leg the speed s and turn rate w are constant: the course is chi(t) = chi_0 + w t
    and the target moves along a circular arc of radius s / w (a straight line for w = 0).
    A leg at speed 0 holds the target still and keeps its course; a later leg with a speed
    restarts it along that course. After the last leg the last leg's motion continues. Speed
    changes are instantaneous (a step disturbance for the guidance).
    """

    start_m: tuple[float, float]
    velocity_m_s: tuple[float, float]
    legs: tuple[TargetLeg, ...] = ()

    def __post_init__(self) -> None:
        if any(not leg.duration_s > 0 or (leg.speed_m_s is not None and leg.speed_m_s < 0)
               or not math.isfinite(leg.turn_rate_rad_s) for leg in self.legs):
            raise ValueError("target legs need duration_s > 0, speed_m_s >= 0 and a finite "
                             "turn rate")

    def state_at(self, t_s: float) -> TargetState:
        x, y = self.start_m
        vx, vy = self.velocity_m_s
        speed = math.hypot(vx, vy)
        course = math.atan2(vy, vx)
        t = max(t_s, 0.0)
        w = 0.0
        for i, leg in enumerate(self.legs):
            speed = speed if leg.speed_m_s is None else leg.speed_m_s
            w = leg.turn_rate_rad_s
            last = i == len(self.legs) - 1
            tau = t if last else min(t, leg.duration_s)
            x, y, course = _arc(x, y, course, speed, w, tau)
            t -= tau
            if t <= 0:
                break
        else:  # no legs: constant velocity
            x, y, course = _arc(x, y, course, speed, 0.0, t)
        return TargetState(x, y, speed * math.cos(course), speed * math.sin(course))

    @property
    def start_state(self) -> TargetState:
        return self.state_at(0.0)

    @property
    def change_times_s(self) -> tuple[float, ...]:
        """Mission times at which a leg begins (after the first): the step disturbances."""
        out, t = [], 0.0
        for leg in self.legs[:-1]:
            t += leg.duration_s
            out.append(t)
        return tuple(out)


def _arc(x: float, y: float, course: float, speed: float, w: float,
         tau: float) -> tuple[float, float, float]:
    """Position and course after ``tau`` s at constant speed and turn rate."""
    if speed == 0.0 or tau <= 0.0:
        return x, y, course
    if abs(w) < 1e-12:
        return x + speed * tau * math.cos(course), y + speed * tau * math.sin(course), course
    end = course + w * tau
    radius = speed / w
    return (x + radius * (math.sin(end) - math.sin(course)),
            y - radius * (math.cos(end) - math.cos(course)), end)


TargetMotion = ConstantVelocityTarget | WaypointTarget | ManeuverTarget
