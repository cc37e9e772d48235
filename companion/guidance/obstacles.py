"""Potential-flow sources that push vehicles around static and moving obstacles.

References: S. Waydo, R. M. Murray, "Vehicle motion planning using stream functions", ICRA 2003;
Milne-Thomson circle theorem; docs/guidance.md 2.1-2.4 and 3.2 (strengths, windows, the line
source's derivation). Vectors are complex (x + i y, ENU metres); each obstacle (circle, wall,
polygon) is inflated by a margin and moves rigidly at a constant velocity::

    circle:  S = Q_j (a / d) n_hat                                           (eq. 2.1)
    segment: u - i v = (sigma / 2 pi) ln( zeta / (zeta - L) ) e^{-i beta}    (eq. 2.2)

Only obstacles whose bounding circle comes within a vehicle's influence window are evaluated."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from companion.guidance.arrays import BoolArray, ComplexArray, FloatArray, IntArray
from companion.guidance.geometry import (
    polygon_area_m2,
    polygon_centroid,
    polygon_signed_distance,
    polyline_distance,
)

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
    seg_ab: ComplexArray
    """B - A per segment (translation-invariant, so valid for moving obstacles too)."""
    seg_inv_len2: FloatArray
    seg_length_m: FloatArray
    seg_rotation: ComplexArray
    """e^{-i beta} per segment."""
    seg_sigma0: FloatArray
    seg_sigma1: FloatArray
    """Line-source density per unit Q_j: sigma / Q_j = sigma0 + sigma1 * margin (walls: 2, 0;
    polygon edges: 2 pi a_circ / perimeter, 2 pi / perimeter)."""
    seg_away: ComplexArray
    """Unit normal of each segment pointing away from its obstacle's centre (fallback normal)."""
    has_circles: bool
    has_segments: bool
    circle_index: IntArray
    seg_group: IntArray
    """Per segment, the index of its obstacle among ``segment_obstacles``."""
    seg_reverse_index: IntArray
    """S - arange(S), for the first-minimum trick."""
    """Indices of the circle obstacles."""
    segment_obstacles: IntArray
    """Indices of the obstacles made of segments (walls, polygons), in segment order."""
    _coef_cache: dict[float, ComplexArray] = field(default_factory=dict, compare=False,
                                                   repr=False)

    def source_coefficient(self, margin_m: float) -> ComplexArray:
        """(sigma / Q_j) / (2 pi) * e^{-i beta} per segment for this margin (cached)."""
        coef = self._coef_cache.get(margin_m)
        if coef is None:
            sigma = self.seg_sigma0 + self.seg_sigma1 * margin_m
            coef = (sigma / (2.0 * np.pi)) * self.seg_rotation
            self._coef_cache[margin_m] = coef
        return coef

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
        a_list: list[complex] = []
        b_list: list[complex] = []
        owner: list[int] = []
        sigma0: list[float] = []
        sigma1: list[float] = []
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
            count = a.shape[0]
            a_list.extend(a.tolist())
            b_list.extend(b.tolist())
            owner.extend([j] * count)
            if ob.kind == "wall":
                sigma0.extend([2.0] * count)
                sigma1.extend([0.0] * count)
            else:
                perimeter = float(np.sum(np.abs(b - a)))
                sigma0.extend([2.0 * np.pi * equivalent[j] / perimeter] * count)
                sigma1.extend([2.0 * np.pi / perimeter] * count)
        seg_a0 = np.array(a_list, dtype=np.complex128)
        seg_b0 = np.array(b_list, dtype=np.complex128)
        seg_obstacle = np.array(owner, dtype=np.intp)
        ab = seg_b0 - seg_a0
        length = np.abs(ab)
        # 1 / length**2 must stay finite: edges shorter than ~1e-154 m square to 0
        if np.any(length**2 <= 0):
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
                   seg_ab=ab, seg_inv_len2=1.0 / length**2, seg_length_m=length,
                   seg_rotation=rotation, seg_sigma0=np.array(sigma0),
                   seg_sigma1=np.array(sigma1), seg_away=away,
                   has_circles=bool(is_circle.any()), has_segments=len(a_list) > 0,
                   circle_index=np.flatnonzero(is_circle),
                   seg_group=np.searchsorted(np.flatnonzero(~is_circle), seg_obstacle),
                   seg_reverse_index=len(a_list) - np.arange(len(a_list)),
                   segment_obstacles=np.flatnonzero(~is_circle))


@dataclass(frozen=True)
class ObstacleInfluence:
    """Geometry of every (vehicle, obstacle) pair, as (n, m) arrays.

    Pairs that the window prefilter skipped have clearance +inf (so zero weight), and zero
    normal and source.
    """

    clearance_m: FloatArray
    """Signed distance to the inflated boundary (< 0 inside); +inf where not evaluated."""
    normal: ComplexArray
    """Unit outward normal at the nearest boundary point (the escape direction)."""
    source_per_q: ComplexArray
    """Source-induced ground velocity for Q_j = 1 m/s (multiply by Q_j)."""
    any_in_reach: bool
    """False when no live vehicle is within the window of any obstacle (all weights zero)."""


# Below this many (vehicle, segment) elements every pair is evaluated densely (fewer numpy
# calls); above it only the pairs that the window prefilter keeps (less arithmetic).
DENSE_LIMIT_ELEMENTS = 4096


def ray_crosses(pa: ComplexArray, pb_y: FloatArray, ab: ComplexArray) -> BoolArray:
    """Whether the +x ray from p crosses segment AB (the crossing-number inside test), with
    pa = p - A and pb_y = p.y - B.y, each differenced from absolute coordinates: the sign of
    a floating-point difference is exact, so a vertex on the ray's line is counted once.
    (Testing p.y - A.y < B.y - A.y instead loses a vertex within rounding of p.y: a far
    polygon then counted as "inside", a false emergency.)"""
    y = pa.imag
    side = pa.real * ab.imag - y * ab.real  # < 0 with ab.y > 0: the crossing lies right of p
    out: BoolArray = ((y < 0) != (pb_y < 0)) & ((side < 0) == (ab.imag > 0))
    return out


def _segment_terms(pa: ComplexArray, pb_y: FloatArray, ab: ComplexArray, inv_len2: FloatArray,
                   rotation: ComplexArray, length: FloatArray, coef: ComplexArray
                   ) -> tuple[ComplexArray, FloatArray, ComplexArray, NDArray[np.intp]]:
    """Per (point, segment) element, with pa = p - A and pb_y = p.y - B.y: the vector from the
    nearest point to p, its length, the line-source complex velocity u - i v (eq. 2.2, for
    Q_j = 1) and whether the +x ray from p crosses the segment (0/1, ray_crosses)."""
    t = np.minimum(np.maximum((pa * np.conj(ab)).real * inv_len2, 0.0), 1.0)
    from_near = pa - t * ab
    dist = np.abs(from_near)
    # The 1e-9 j keeps the log finite exactly on a segment's ends, where the vehicle is
    # inside the inflated boundary anyway (emergency path).
    zeta = pa * rotation + 1e-9j
    w = coef * np.log(zeta / (zeta - length))
    return from_near, dist, w, ray_crosses(pa, pb_y, ab).astype(np.intp)


def evaluate(obs: ObstacleSet, position: ComplexArray, live: BoolArray, t_s: float,
             margin_m: float, window_off_m: float) -> ObstacleInfluence:
    """Clearance, escape normal and unit-strength source of every (vehicle, obstacle) pair.

    Only pairs whose bounding circles come within ``window_off_m`` of the inflated boundary
    are evaluated exactly (the rest cannot have weight), which keeps large scenes cheap.
    """
    n, m = position.shape[0], obs.count
    clearance = np.full((n, m), np.inf)
    normal = np.zeros((n, m), dtype=np.complex128)
    source = np.zeros((n, m), dtype=np.complex128)
    if m == 0 or n == 0:
        return ObstacleInfluence(clearance, normal, source, False)
    offset = obs.velocity * t_s
    centers = obs.center0 + offset
    reach = (np.abs(position[:, None] - centers[None, :])
             < (obs.bound_radius_m + (margin_m + window_off_m))[None, :]) & live[:, None]
    if not reach.any():
        return ObstacleInfluence(clearance, normal, source, False)

    if obs.has_circles:
        c = obs.circle_index
        rel = position[:, None] - centers[None, c]
        d = np.abs(rel)
        a = obs.circle_radius_m[c] + margin_m
        n_hat = np.where(d > _ON_BOUNDARY_M, rel / np.maximum(d, _ON_BOUNDARY_M), 1.0)
        clearance[:, c] = d - a
        normal[:, c] = n_hat
        source[:, c] = (a / np.maximum(d, _ON_BOUNDARY_M)) * n_hat

    if obs.has_segments:
        _segment_pairs(obs, position, reach, offset, margin_m, clearance, normal, source)
    return ObstacleInfluence(clearance, normal, source, True)


def _segment_pairs(obs: ObstacleSet, position: ComplexArray, reach: BoolArray,
                   offset: ComplexArray, margin_m: float, clearance: FloatArray,
                   normal: ComplexArray, source: ComplexArray) -> None:
    """Fill the (n, m) outputs for the walls and polygons (in place)."""
    coef = obs.source_coefficient(margin_m)
    seg_a = obs.seg_a0 + offset[obs.seg_obstacle]
    seg_b_y = (obs.seg_b0 + offset[obs.seg_obstacle]).imag
    polys = obs.segment_obstacles
    rows: tuple[slice | IntArray, IntArray]
    if position.shape[0] * obs.seg_a0.shape[0] <= DENSE_LIMIT_ELEMENTS:
        # Dense: every vehicle against every segment, reduced per obstacle along axis 1.
        starts = obs.seg_start[polys]
        pa = position[:, None] - seg_a[None, :]
        pb_y = position.imag[:, None] - seg_b_y[None, :]
        from_near, dist, w, crosses = _segment_terms(
            pa, pb_y, obs.seg_ab, obs.seg_inv_len2, obs.seg_rotation, obs.seg_length_m, coef)
        dmin = np.minimum.reduceat(dist, starts, axis=1)
        # First segment attaining each obstacle's minimum (reverse index trick, one reduceat).
        size = dist.shape[1]
        rev = np.where(dist <= dmin[:, obs.seg_group], obs.seg_reverse_index, 0)
        nearest = size - np.maximum.reduceat(rev, starts, axis=1)
        from_nearest = from_near[np.arange(dist.shape[0])[:, None], nearest]
        away = obs.seg_away[nearest]
        inside = obs.closed[polys] & (np.add.reduceat(crosses, starts, axis=1) % 2 == 1)
        total_w = np.add.reduceat(w, starts, axis=1)
        rows = (slice(None), polys)
    else:
        # Sparse: only the (vehicle, obstacle) pairs in reach, expanded to their segments.
        vi, oj = np.nonzero(reach[:, polys])
        if vi.shape[0] == 0:
            return
        o = polys[oj]
        counts = obs.seg_count[o]
        ends = np.cumsum(counts)
        starts = ends - counts
        seg = np.arange(int(ends[-1])) - np.repeat(starts - obs.seg_start[o], counts)
        p_seg = np.repeat(position[vi], counts)
        pa = p_seg - seg_a[seg]
        from_near, dist, w, crosses = _segment_terms(
            pa, p_seg.imag - seg_b_y[seg], obs.seg_ab[seg], obs.seg_inv_len2[seg],
            obs.seg_rotation[seg], obs.seg_length_m[seg], coef[seg])
        dmin = np.minimum.reduceat(dist, starts)
        nearest_local = _first_min(dist, dmin, starts)
        from_nearest = from_near[nearest_local]
        away = obs.seg_away[seg[nearest_local]]
        inside = obs.closed[o] & (np.add.reduceat(crosses, starts) % 2 == 1)
        total_w = np.add.reduceat(w, starts)
        rows = (vi, o)
    n_hat = np.where(dmin > _ON_BOUNDARY_M, from_nearest / np.maximum(dmin, 1e-300), away)
    sign = 1.0 - 2.0 * inside
    clearance[rows] = sign * dmin - margin_m
    normal[rows] = sign * n_hat
    source[rows] = np.conj(total_w)


def _first_min(values: FloatArray, group_min: FloatArray, starts: IntArray) -> IntArray:
    """Index of the first element attaining each contiguous group's minimum."""
    size = values.shape[0]
    ends: IntArray = np.concatenate((starts[1:], np.array([size], dtype=np.intp)))
    counts: IntArray = ends - starts
    rev = np.where(values <= np.repeat(group_min, counts), size - np.arange(size), 0)
    out: IntArray = size - np.maximum.reduceat(rev, starts)
    return out


def window_weight(clearance_m: FloatArray, on_m: float, off_m: float) -> FloatArray:
    """Cosine influence window: 1 within ``on_m`` of the inflated boundary, 0 beyond ``off_m``."""
    x = np.minimum(np.maximum((clearance_m - on_m) * (np.pi / (off_m - on_m)), 0.0), np.pi)
    out: FloatArray = 0.5 + 0.5 * np.cos(x)
    return out
