"""Potential-flow sources that push vehicles around static and moving obstacles.

References: S. Waydo, R. M. Murray, "Vehicle motion planning using stream functions", ICRA 2003;
Milne-Thomson circle theorem; docs/guidance-math.md 2.1-2.4 and 3.2.

Vectors are complex numbers (x + i y, ENU metres). Obstacles are circles, walls (open
polylines) and polygons; each is inflated by a margin m and moves rigidly with a constant
velocity (its geometry is advanced to the current time every step: quasi-static sources).
For a source strength Q_j (m/s, the induced speed at the inflated boundary):

* circle, inflated radius a, centre c:   S = Q_j (a / d) n_hat,  d = |p - c|
* segment A->B (length L, direction e^{i beta}), line-source density sigma (m/s)::

      u - i v = (sigma / 2 pi) ln( zeta / (zeta - L) ) e^{-i beta},  zeta = (p - A) e^{-i beta}
                                                                                   (eq. 2.2)
  just off the middle of a face the normal speed is sigma / 2, so walls use sigma = 2 Q_j;
* polygon: one line source per edge with sigma = 2 pi a_circ Q_j / perimeter (a_circ the
  inflated circumradius), so that far away it acts like a circle of that radius.

Clearance s_j is the signed distance to the inflated boundary (< 0 inside). Only obstacles whose
bounding circle comes within the influence window of a vehicle are evaluated, so a step's cost
grows with the (vehicle, nearby obstacle) pairs, not with vehicles x obstacles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from companion.guidance.geometry import (
    crosses_ray,
    nearest_on_segment,
    polygon_area_m2,
    polygon_centroid,
    polygon_signed_distance,
    polyline_distance,
)

ComplexArray = NDArray[np.complex128]
FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

ObstacleKind = Literal["circle", "wall", "polygon"]
_ON_BOUNDARY_M = 1e-9


@dataclass(frozen=True)
class Obstacle:
    """One obstacle in the fleet frame, geometry given at mission time t = 0.

    Attributes:
        id: name used in logs and outputs.
        kind: "circle" (``points_m`` = (centre,), ``radius_m``), "wall" (an open polyline of
            two or more points) or "polygon" (three or more vertices, either orientation).
        points_m: (x, y) ENU metres at t = 0.
        radius_m: circle radius (m); unused for walls and polygons.
        velocity_m_s: constant ground velocity (vx, vy) (m/s); (0, 0) for static obstacles.
    """

    id: str
    kind: ObstacleKind
    points_m: tuple[tuple[float, float], ...]
    radius_m: float = 0.0
    velocity_m_s: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        need = {"circle": 1, "wall": 2, "polygon": 3}[self.kind]
        if len(self.points_m) < need:
            raise ValueError(f"obstacle {self.id!r}: a {self.kind} needs at least {need} points")
        if self.kind == "circle" and not self.radius_m > 0:
            raise ValueError(f"obstacle {self.id!r}: a circle needs radius_m > 0")
        values = [c for pt in self.points_m for c in pt] + [self.radius_m, *self.velocity_m_s]
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"obstacle {self.id!r}: coordinates must be finite")
        if self.kind == "polygon" and abs(polygon_area_m2(self.vertices(0.0))) < 1e-6:
            raise ValueError(f"obstacle {self.id!r}: polygon has no area")

    @property
    def velocity(self) -> complex:
        return complex(*self.velocity_m_s)

    def vertices(self, t_s: float) -> ComplexArray:
        """Geometry points at mission time ``t_s`` (the centre for a circle)."""
        pts = np.array([complex(x, y) for x, y in self.points_m])
        out: ComplexArray = pts + self.velocity * t_s
        return out

    def signed_distance_m(self, points: ComplexArray, t_s: float) -> FloatArray:
        """Signed distance from ``points`` to the un-inflated obstacle at time ``t_s``."""
        v = self.vertices(t_s)
        if self.kind == "circle":
            out: FloatArray = np.abs(points - v[0]) - self.radius_m
            return out
        if self.kind == "wall":
            return polyline_distance(points, v)
        return polygon_signed_distance(points, v)


@dataclass(frozen=True)
class ObstacleSet:
    """Obstacles compiled into flat arrays for batched evaluation (margin-free)."""

    obstacles: tuple[Obstacle, ...]
    center0: ComplexArray
    """Reference centre at t = 0: circle centre, polygon centroid, wall vertex mean."""
    velocity: ComplexArray
    bound_radius_m: FloatArray
    """Radius about ``center0`` that contains the un-inflated geometry."""
    equivalent_radius_m: FloatArray
    """Un-inflated size used for the vortex term and polygon strength (circumradius)."""
    is_circle: BoolArray
    circle_radius_m: FloatArray
    closed: BoolArray
    seg_start: IntArray
    seg_count: IntArray
    seg_a0: ComplexArray
    seg_b0: ComplexArray
    seg_obstacle: IntArray
    seg_length_m: FloatArray
    seg_rotation: ComplexArray
    """e^{-i beta} per segment."""
    seg_sigma_is_wall: BoolArray
    seg_away: ComplexArray
    """Unit normal of each segment pointing away from its obstacle's centre (fallback normal)."""
    perimeter_m: FloatArray

    @property
    def count(self) -> int:
        return len(self.obstacles)

    @property
    def element_count(self) -> int:
        """Circles plus segments: the unit of cost of a guidance step."""
        return int(np.count_nonzero(self.is_circle)) + int(self.seg_a0.shape[0])

    @classmethod
    def empty(cls) -> ObstacleSet:
        return cls.compile(())

    @classmethod
    def compile(cls, obstacles: tuple[Obstacle, ...] | list[Obstacle]) -> ObstacleSet:
        obstacles = tuple(obstacles)
        m = len(obstacles)
        center0 = np.zeros(m, dtype=np.complex128)
        velocity = np.zeros(m, dtype=np.complex128)
        bound = np.zeros(m)
        equivalent = np.zeros(m)
        is_circle = np.zeros(m, dtype=bool)
        radius = np.zeros(m)
        closed = np.zeros(m, dtype=bool)
        seg_start = np.zeros(m, dtype=np.intp)
        seg_count = np.zeros(m, dtype=np.intp)
        perimeter = np.zeros(m)
        a_list: list[complex] = []
        b_list: list[complex] = []
        owner: list[int] = []
        wall_flag: list[bool] = []
        for j, ob in enumerate(obstacles):
            v = ob.vertices(0.0)
            velocity[j] = ob.velocity
            if ob.kind == "circle":
                center0[j] = v[0]
                bound[j] = equivalent[j] = radius[j] = ob.radius_m
                is_circle[j] = True
                seg_start[j] = len(a_list)
                continue
            if ob.kind == "polygon":
                center0[j] = polygon_centroid(v)
                a, b = v, np.roll(v, -1)
                closed[j] = True
            else:
                center0[j] = complex(np.mean(v))
                a, b = v[:-1], v[1:]
            bound[j] = equivalent[j] = float(np.max(np.abs(v - center0[j])))
            seg_start[j] = len(a_list)
            seg_count[j] = a.shape[0]
            perimeter[j] = float(np.sum(np.abs(b - a)))
            a_list.extend(a.tolist())
            b_list.extend(b.tolist())
            owner.extend([j] * a.shape[0])
            wall_flag.extend([ob.kind == "wall"] * a.shape[0])
        seg_a0 = np.array(a_list, dtype=np.complex128)
        seg_b0 = np.array(b_list, dtype=np.complex128)
        seg_obstacle = np.array(owner, dtype=np.intp)
        ab = seg_b0 - seg_a0
        length = np.abs(ab)
        if np.any(length <= 0):
            raise ValueError("obstacle has a zero-length edge (repeated point)")
        rotation: ComplexArray = (np.conj(ab) / length).astype(np.complex128)
        # Normal of each edge that points away from its obstacle's centre.
        normal = 1j * ab / length
        mid = 0.5 * (seg_a0 + seg_b0)
        away = np.where(((mid - center0[seg_obstacle]) * np.conj(normal)).real >= 0,
                        normal, -normal)
        return cls(obstacles=obstacles, center0=center0, velocity=velocity,
                   bound_radius_m=bound, equivalent_radius_m=equivalent, is_circle=is_circle,
                   circle_radius_m=radius, closed=closed, seg_start=seg_start,
                   seg_count=seg_count, seg_a0=seg_a0, seg_b0=seg_b0, seg_obstacle=seg_obstacle,
                   seg_length_m=length, seg_rotation=rotation,
                   seg_sigma_is_wall=np.array(wall_flag, dtype=bool), seg_away=away,
                   perimeter_m=perimeter)


@dataclass(frozen=True)
class ObstacleInfluence:
    """(vehicle, obstacle) pairs within reach of the window, with their geometry.

    All arrays have one entry per pair.
    """

    vehicle: IntArray
    obstacle: IntArray
    clearance_m: FloatArray
    """Signed distance to the inflated boundary (< 0 inside)."""
    normal: ComplexArray
    """Unit outward normal at the nearest boundary point (the escape direction)."""
    source_per_q: ComplexArray
    """Source-induced ground velocity for Q_j = 1 m/s (multiply by Q_j)."""

    @property
    def count(self) -> int:
        return int(self.vehicle.shape[0])


def _line_source_per_q(p: ComplexArray, seg: IntArray, obs: ObstacleSet, offset: ComplexArray,
                       sigma_per_q: FloatArray, dist: FloatArray) -> ComplexArray:
    """Velocity of uniform line sources (eq. 2.2) at points p, for Q_j = 1."""
    zeta = (p - obs.seg_a0[seg] - offset) * obs.seg_rotation[seg]
    length = obs.seg_length_m[seg]
    on_line = dist < _ON_BOUNDARY_M
    zeta = np.where(on_line, zeta + 1j, zeta)  # finite placeholder; zeroed below
    w = (sigma_per_q / (2.0 * np.pi)) * np.log(zeta / (zeta - length)) * obs.seg_rotation[seg]
    out: ComplexArray = np.where(on_line, 0.0, np.conj(w))
    return out


def evaluate(obs: ObstacleSet, position: ComplexArray, live: BoolArray, t_s: float,
             margin_m: float, window_off_m: float) -> ObstacleInfluence:
    """Find the (vehicle, obstacle) pairs within the window and their clearance and sources."""
    empty_i = np.zeros(0, dtype=np.intp)
    empty_c = np.zeros(0, dtype=np.complex128)
    if obs.count == 0 or position.shape[0] == 0:
        return ObstacleInfluence(empty_i, empty_i, np.zeros(0), empty_c, empty_c)
    offset_all = obs.velocity * t_s
    centers = obs.center0 + offset_all
    lower_bound = (np.abs(position[:, None] - centers[None, :])
                   - obs.bound_radius_m[None, :] - margin_m)
    vi, oj = np.nonzero((lower_bound < window_off_m) & live[:, None])
    n_pairs = vi.shape[0]
    if n_pairs == 0:
        return ObstacleInfluence(empty_i, empty_i, np.zeros(0), empty_c, empty_c)
    p = position[vi]
    clearance = np.empty(n_pairs)
    normal = np.empty(n_pairs, dtype=np.complex128)
    source = np.empty(n_pairs, dtype=np.complex128)

    circ = obs.is_circle[oj]
    if np.any(circ):
        k = np.flatnonzero(circ)
        rel = p[k] - centers[oj[k]]
        d = np.abs(rel)
        a = obs.circle_radius_m[oj[k]] + margin_m
        n_hat = np.where(d > _ON_BOUNDARY_M, rel / np.where(d > 0, d, 1.0), 1.0)
        clearance[k] = d - a
        normal[k] = n_hat
        source[k] = (a / np.maximum(d, _ON_BOUNDARY_M)) * n_hat

    if not np.all(circ):
        k = np.flatnonzero(~circ)
        o = oj[k]
        counts = obs.seg_count[o]
        starts = np.cumsum(counts) - counts
        total = int(counts.sum())
        seg = (np.arange(total) - np.repeat(starts - obs.seg_start[o], counts))
        pe = np.repeat(p[k], counts)
        off = offset_all[obs.seg_obstacle[seg]]
        a_e = obs.seg_a0[seg] + off
        b_e = obs.seg_b0[seg] + off
        near = nearest_on_segment(pe, a_e, b_e)
        dist = np.abs(pe - near)
        # sigma / Q_j: 2 for walls, 2 pi a_circ / perimeter for polygon edges (a_circ inflated).
        owner = obs.seg_obstacle[seg]
        sigma = np.where(obs.seg_sigma_is_wall[seg], 2.0,
                         2.0 * np.pi * (obs.equivalent_radius_m[owner] + margin_m)
                         / np.where(obs.perimeter_m[owner] > 0, obs.perimeter_m[owner], 1.0))
        src = _line_source_per_q(pe, seg, obs, off, sigma, dist)
        dmin = np.minimum.reduceat(dist, starts)
        # First element attaining the minimum, per pair (for the normal).
        rev = np.where(dist <= np.repeat(dmin, counts), total - np.arange(total), 0)
        first = total - np.maximum.reduceat(rev, starts)
        crossings = np.add.reduceat(crosses_ray(pe, a_e, b_e).astype(np.intp), starts)
        inside = obs.closed[o] & (crossings % 2 == 1)
        rel = p[k] - near[first]
        n_hat = np.where(dmin > _ON_BOUNDARY_M, rel / np.where(dmin > 0, dmin, 1.0),
                         obs.seg_away[seg[first]])
        n_hat = np.where(inside, -n_hat, n_hat)
        clearance[k] = np.where(inside, -dmin, dmin) - margin_m
        normal[k] = n_hat
        source[k] = np.add.reduceat(src, starts)
    return ObstacleInfluence(vi.astype(np.intp), oj.astype(np.intp), clearance, normal, source)


def window_weight(clearance_m: FloatArray, on_m: float, off_m: float) -> FloatArray:
    """Cosine influence window: 1 within ``on_m`` of the inflated boundary, 0 beyond ``off_m``."""
    x = np.clip((clearance_m - on_m) / (off_m - on_m), 0.0, 1.0)
    out: FloatArray = 0.5 * (1.0 + np.cos(np.pi * x))
    return out
