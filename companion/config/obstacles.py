"""Obstacles in a config, in fleet-frame metres or in lat/lon.

Examples (YAML)::

    - {id: hill, kind: circle, center_m: [600, 950], radius_m: 60}
    - {id: ridge, kind: wall, points_m: [[250, 500], [250, 800]]}
    - {id: block, kind: polygon, points_m: [[100, 100], [180, 100], [180, 180], [100, 180]]}
    - {id: convoy, kind: polygon, points_deg: [[47.39, 8.54], ...], velocity_m_s: [0, 5]}

``points_deg`` are [lat, lon] pairs (``center_deg`` likewise), converted about the fleet origin.
"""

from __future__ import annotations

import itertools
import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic_core import PydanticCustomError

from companion.config.geo import GeoOrigin
from companion.guidance.obstacles import Obstacle

Point = tuple[float, float]
MAX_COORDINATE_M = 1.0e7
"""Fleet-frame coordinates (and radii, speeds) beyond 10 000 km are garbage, not obstacles."""
MIN_EDGE_M = 1.0e-3


class ObstacleConfig(BaseModel):
    """One obstacle; geometry at mission time 0, moving at ``velocity_m_s``."""

    model_config = ConfigDict(extra="forbid")

    id: str = Field(min_length=1)
    kind: Literal["circle", "wall", "polygon"]
    points_m: list[Point] | None = None
    points_deg: list[Point] | None = None
    center_m: Point | None = None
    center_deg: Point | None = None
    radius_m: float | None = Field(None, gt=0)
    velocity_m_s: Point = (0.0, 0.0)

    @model_validator(mode="after")
    def _shape(self) -> ObstacleConfig:
        if self.kind == "circle":
            if (self.center_m is None) == (self.center_deg is None):
                raise ValueError("a circle needs exactly one of center_m or center_deg")
            if self.radius_m is None:
                raise ValueError("a circle needs radius_m")
            if self.points_m is not None or self.points_deg is not None:
                raise ValueError("a circle takes center_m/center_deg, not points")
        else:
            if (self.points_m is None) == (self.points_deg is None):
                raise ValueError(f"a {self.kind} needs exactly one of points_m or points_deg")
            need = 2 if self.kind == "wall" else 3
            pts = self.points_m if self.points_m is not None else self.points_deg
            if pts is not None and len(pts) < need:
                raise ValueError(f"a {self.kind} needs at least {need} points")
        self._check_geometry()
        return self

    def _check_geometry(self) -> None:
        """Refuse what the guidance would refuse later (a polygon without area, a repeated
        point, a non-finite or huge coordinate, a lat/lon out of range), so that a bad
        obstacle is a config or bus error naming it, not a failure when the set is compiled.
        Lat/lon geometry is checked about its own first point (the fleet origin is not known
        here; shape and area do not depend on it for obstacles of a few km)."""
        degs = list(self.points_deg or ())
        if self.center_deg is not None:
            degs.append(self.center_deg)
        for lat, lon in degs:
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise ValueError(f"[{lat}, {lon}] is not a [lat, lon] pair")
        metres = [c for p in (self.points_m or ()) for c in p] + list(self.center_m or ())
        numbers = [*metres, *self.velocity_m_s, self.radius_m or 0.0]
        if not all(math.isfinite(v) for v in numbers):
            # the same error type as pydantic's own (the bus counts it as "non-finite")
            raise PydanticCustomError("finite_number", "input should be a finite number")
        if not all(abs(v) <= MAX_COORDINATE_M for v in numbers):
            raise ValueError(f"coordinates, radius and velocity must be within "
                             f"{MAX_COORDINATE_M:g} (m, m/s)")
        origin = GeoOrigin() if not degs else GeoOrigin(lat_deg=degs[0][0], lon_deg=degs[0][1])
        try:
            ob = self.to_obstacle(origin)  # counts, finiteness, a polygon's area
        except ValueError as exc:
            raise ValueError(str(exc).removeprefix(f"obstacle {self.id!r}: ")) from None
        # What ObstacleSet.compile refuses, and edges so short that 1 / length^2 overflows.
        pts = ob.points_m
        edges = list(itertools.pairwise(pts)) if self.kind != "circle" else []
        if self.kind == "polygon":
            edges.append((pts[-1], pts[0]))
        for k, (a, b) in enumerate(edges):
            if math.hypot(b[0] - a[0], b[1] - a[1]) < MIN_EDGE_M:
                raise ValueError(f"edge {k} is shorter than {MIN_EDGE_M * 1000:g} mm "
                                 f"(a repeated point)")

    def to_obstacle(self, origin: GeoOrigin) -> Obstacle:
        def metres(p: Point | None, p_deg: Point | None) -> Point:
            if p is not None:
                return (float(p[0]), float(p[1]))
            assert p_deg is not None
            x, y, _ = origin.to_enu_m(p_deg[0], p_deg[1])
            return (x, y)

        if self.kind == "circle":
            points: tuple[Point, ...] = (metres(self.center_m, self.center_deg),)
        elif self.points_m is not None:
            points = tuple((float(x), float(y)) for x, y in self.points_m)
        else:
            points = tuple(metres(None, p) for p in self.points_deg or [])
        return Obstacle(id=self.id, kind=self.kind, points_m=points,
                        radius_m=float(self.radius_m or 0.0),
                        velocity_m_s=(float(self.velocity_m_s[0]), float(self.velocity_m_s[1])))
