"""A scripted target in a config: constant velocity, waypoints at a speed, or legs.

Examples (YAML)::

    target: {start_m: [-400, 0], velocity_m_s: [0, 10]}
    target:                  # constant velocity, then legs: stops at 200 s, restarts turning
      start_m: [-400, 0]
      velocity_m_s: [0, 10]
      legs:
        - {duration_s: 200}
        - {duration_s: 150, speed_m_s: 0}
        - {duration_s: 300, speed_m_s: 10, turn_rate_deg_s: 0.4}
    target: {waypoints_m: [[0, 0], [1000, 0], [1000, 1000]], speed_m_s: 8, loop: true}

``start_deg`` / ``waypoints_deg`` take [lat, lon] instead.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator

from companion.config.geo import GeoOrigin
from companion.targets import (
    ConstantVelocityTarget,
    ManeuverTarget,
    TargetLeg,
    TargetMotion,
    WaypointTarget,
)

Point = tuple[float, float]


class TargetLegConfig(BaseModel):
    """One leg of a target with ``legs`` (after the last leg its motion continues)."""

    model_config = ConfigDict(extra="forbid")

    duration_s: float = Field(gt=0)
    speed_m_s: float | None = Field(None, ge=0, description="None: the previous leg's speed")
    turn_rate_deg_s: float = Field(0.0, description="course rate, + counter-clockwise")

    def to_leg(self) -> TargetLeg:
        return TargetLeg(self.duration_s, self.speed_m_s, math.radians(self.turn_rate_deg_s))


class TargetConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    start_m: Point | None = None
    start_deg: Point | None = None
    velocity_m_s: Point | None = None
    waypoints_m: list[Point] | None = None
    waypoints_deg: list[Point] | None = None
    speed_m_s: float | None = Field(None, gt=0)
    loop: bool = False
    legs: list[TargetLegConfig] | None = Field(
        None, description="with start_m/start_deg: legs of constant speed and turn rate")

    @model_validator(mode="after")
    def _one_kind(self) -> TargetConfig:
        constant = self.start_m is not None or self.start_deg is not None
        waypoints = self.waypoints_m is not None or self.waypoints_deg is not None
        if constant == waypoints:
            raise ValueError("give either start_m/start_deg (+ velocity_m_s) or "
                             "waypoints_m/waypoints_deg (+ speed_m_s)")
        if constant and self.start_m is not None and self.start_deg is not None:
            raise ValueError("give start_m or start_deg, not both")
        if waypoints:
            if self.speed_m_s is None:
                raise ValueError("a waypoint target needs speed_m_s")
            pts = self.waypoints_m if self.waypoints_m is not None else self.waypoints_deg
            if pts is not None and len(pts) < 2:
                raise ValueError("a waypoint target needs at least 2 waypoints")
            if self.legs is not None:
                raise ValueError("legs go with start_m/start_deg, not waypoints")
        return self

    def to_motion(self, origin: GeoOrigin) -> TargetMotion:
        def metres(p: Point) -> Point:
            x, y, _ = origin.to_enu_m(p[0], p[1])
            return (x, y)

        if self.start_m is not None or self.start_deg is not None:
            start = self.start_m if self.start_m is not None else metres(self.start_deg)  # type: ignore[arg-type]
            vel = self.velocity_m_s or (0.0, 0.0)
            if self.legs:
                return ManeuverTarget((float(start[0]), float(start[1])),
                                      (float(vel[0]), float(vel[1])),
                                      tuple(leg.to_leg() for leg in self.legs))
            return ConstantVelocityTarget((float(start[0]), float(start[1])),
                                          (float(vel[0]), float(vel[1])))
        pts = (self.waypoints_m if self.waypoints_m is not None
               else [metres(p) for p in self.waypoints_deg or []])
        return WaypointTarget(tuple((float(x), float(y)) for x, y in pts),
                              float(self.speed_m_s or 0.0), self.loop)
