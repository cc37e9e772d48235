"""A geofence: a polygon and an altitude band per fleet, and the clamp of guidance demands to it.

Positions are fleet-frame ENU metres, altitudes fleet frame (above the origin), velocities ENU
ground-velocity demands and climb rates in m/s. Pure numpy, batched over vehicles, no I/O.
Near an edge a demand that would approach it is turned along it at the same speed; a vehicle
outside is sent back towards the nearest boundary point; the climb rate is capped by the room
left in the band. The exact rule and the flags: docs/operations.md, "The clamp, exactly"."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from companion.guidance.arrays import BoolArray, ComplexArray, FloatArray
from companion.guidance.geometry import crosses_ray, nearest_on_segment, polygon_area_m2

_TOL = 1e-12
_ON_EDGE_M = 1e-6
"""Closer to an edge than this, its normal is used: the direction to the nearest point is noise."""


@dataclass(frozen=True)
class FenceResult:
    """What ``Geofence.clamp`` returns (arrays over vehicles)."""

    velocity_m_s: FloatArray
    """(n, 2) ENU ground velocity demand after the clamp."""
    climb_rate_m_s: FloatArray
    """(n,) climb rate after the clamp (up positive)."""
    clamped: BoolArray
    outside: BoolArray
    alt_clamped: BoolArray
    alt_outside: BoolArray
    distance_m: FloatArray
    """(n,) signed distance to the polygon's boundary: + inside, - outside."""


def _segments_intersect(a: complex, b: complex, c: complex, d: complex) -> bool:
    """Whether closed segments a-b and c-d share a point."""
    def cross(o: complex, p: complex, q: complex) -> float:
        return (p - o).real * (q - o).imag - (p - o).imag * (q - o).real

    def on(o: complex, p: complex, q: complex) -> bool:  # q on segment o-p, given collinear
        return (min(o.real, p.real) <= q.real <= max(o.real, p.real)
                and min(o.imag, p.imag) <= q.imag <= max(o.imag, p.imag))

    d1, d2 = cross(c, d, a), cross(c, d, b)
    d3, d4 = cross(a, b, c), cross(a, b, d)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and 0 not in (d1, d2, d3, d4):
        return True
    return ((d1 == 0 and on(c, d, a)) or (d2 == 0 and on(c, d, b))
            or (d3 == 0 and on(a, b, c)) or (d4 == 0 and on(a, b, d)))


class Geofence:
    """A simple polygon (either winding) and an altitude band; see the module docstring."""

    def __init__(self, polygon_m: Sequence[Sequence[float]] | ArrayLike,
                 alt_min_m: float, alt_max_m: float, margin_m: float = 50.0,
                 alt_tau_s: float = 2.0) -> None:
        pts = np.asarray(polygon_m, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError("polygon_m: must be a list of (x, y) points")
        if pts.shape[0] < 3:
            raise ValueError(f"polygon_m: needs at least 3 points, got {pts.shape[0]}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("polygon_m: points must be finite")
        if np.array_equal(pts[0], pts[-1]):
            pts = pts[:-1]  # an explicitly closed ring
            if pts.shape[0] < 3:
                raise ValueError("polygon_m: needs at least 3 distinct points")
        v = pts[:, 0] + 1j * pts[:, 1]
        if np.any(np.abs(np.roll(v, -1) - v) == 0.0):
            raise ValueError("polygon_m: duplicate consecutive points")
        k = v.size
        for i in range(k):
            for j in range(i + 1, k):
                if j == i + 1 or (i == 0 and j == k - 1):
                    continue  # neighbours share a vertex
                if _segments_intersect(complex(v[i]), complex(v[(i + 1) % k]),
                                       complex(v[j]), complex(v[(j + 1) % k])):
                    raise ValueError(f"polygon_m: self-intersecting (edges {i} and {j})")
        area = polygon_area_m2(v)
        if abs(area) <= 1e-9:
            raise ValueError("polygon_m: zero area")
        for name, x in (("alt_min_m", alt_min_m), ("alt_max_m", alt_max_m),
                        ("margin_m", margin_m), ("alt_tau_s", alt_tau_s)):
            if not math.isfinite(x):
                raise ValueError(f"{name}: must be finite")
        if not alt_min_m < alt_max_m:
            raise ValueError(f"alt_max_m: must be above alt_min_m ({alt_min_m})")
        if margin_m < 0:
            raise ValueError("margin_m: must be >= 0")
        if alt_tau_s <= 0:
            raise ValueError("alt_tau_s: must be > 0")
        if area < 0:
            v = v[::-1].copy()  # counter-clockwise from here on
        self.vertices: ComplexArray = v.astype(np.complex128)
        self.alt_min_m = float(alt_min_m)
        self.alt_max_m = float(alt_max_m)
        self.margin_m = float(margin_m)
        self.alt_tau_s = float(alt_tau_s)
        edge = np.roll(self.vertices, -1) - self.vertices
        self._tangent: ComplexArray = edge / np.abs(edge)
        self._normal: ComplexArray = self._tangent * -1j  # outward, counter-clockwise ring

    def _nearest(self, p: ComplexArray) -> tuple[ComplexArray, FloatArray, BoolArray]:
        """Nearest points on every edge (n, k), their distances (n, k), inside flags (n,)."""
        a = self.vertices[None, :]
        b = np.roll(self.vertices, -1)[None, :]
        q = nearest_on_segment(p[:, None], a, b)
        dist: FloatArray = np.abs(q - p[:, None])
        inside: BoolArray = (np.count_nonzero(crosses_ray(p[:, None], a, b), axis=1) % 2) == 1
        return q, dist, inside & (dist.min(axis=1) > 0.0)

    def signed_distance_m(self, position_m: ArrayLike) -> FloatArray:
        """Signed distance of (n, 2) positions to the boundary: + inside."""
        pos = np.asarray(position_m, dtype=float).reshape(-1, 2)
        _, dist, inside = self._nearest(pos[:, 0] + 1j * pos[:, 1])
        d = dist.min(axis=1)
        out: FloatArray = np.where(inside, d, -d)
        return out

    def clamp(self, position_m: ArrayLike, altitude_m: ArrayLike, velocity_m_s: ArrayLike,
              climb_rate_m_s: ArrayLike) -> FenceResult:
        """Clamp (n, 2) ground velocity and (n,) climb rate demands to the fence."""
        pos = np.asarray(position_m, dtype=float).reshape(-1, 2)
        n = pos.shape[0]
        h = np.asarray(altitude_m, dtype=float).reshape(n)
        vel = np.asarray(velocity_m_s, dtype=float).reshape(n, 2)
        climb = np.asarray(climb_rate_m_s, dtype=float).reshape(n)
        p = pos[:, 0] + 1j * pos[:, 1]
        w = vel[:, 0] + 1j * vel[:, 1]
        speed = np.abs(w)
        q, dist, inside = self._nearest(p)
        nearest = np.argmin(dist, axis=1) if n else np.zeros(0, dtype=int)
        rows = np.arange(n)
        dmin = dist[rows, nearest]
        # Constraint directions: towards the nearest point of each edge (the outward normal
        # when on the edge).
        far = dist > _ON_EDGE_M
        u = np.where(far, (q - p[:, None]) / np.where(far, dist, 1.0), self._normal[None, :])
        active = inside[:, None] & (dist < self.margin_m)
        dots = (w[:, None] * np.conj(u)).real  # v . u_j
        scale = np.maximum(speed, 1.0)[:, None]
        violated = active & (dots > _TOL * scale)
        needs = violated.any(axis=1)
        # Candidates: the tangents (+-) of every active constraint; allowed ones only.
        tang = u * 1j  # (n, k) unit, perpendicular to u
        cand = np.concatenate([tang, -tang], axis=1)  # (n, 2k)
        cand_active = np.concatenate([active, active], axis=1)
        cdots = (cand[:, :, None] * np.conj(u[:, None, :])).real  # (n, 2k, k)
        allowed = cand_active & np.all((cdots <= 1e-12) | ~active[:, None, :], axis=2)
        score = np.where(allowed, (cand * np.conj(w[:, None])).real, -np.inf)
        best = np.argmax(score, axis=1) if n else np.zeros(0, dtype=int)
        any_allowed = allowed.any(axis=1)
        # Fallback (nothing allowed): the nearest edge's constraint only.
        un = u[rows, nearest]
        tn = un * 1j
        t_dot = (w * np.conj(tn)).real
        fallback = np.where(t_dot >= 0.0, tn, -tn)
        direction = np.where(any_allowed, cand[rows, best], fallback)
        new_w = np.where(needs & (speed > 0.0), direction * speed, w)
        # Outside (or on the boundary): towards the nearest boundary point, at the same speed.
        back = np.where(dmin > _ON_EDGE_M, un, -self._normal[nearest])
        outside = ~inside
        new_w = np.where(outside, back * speed, new_w)
        clamped = needs & inside & (speed > 0.0)
        # Altitude band.
        below, above = h < self.alt_min_m, h > self.alt_max_m
        alt_outside = below | above
        up_max = (self.alt_max_m - h) / self.alt_tau_s
        down_max = (h - self.alt_min_m) / self.alt_tau_s
        limited = np.clip(climb, -np.maximum(down_max, 0.0), np.maximum(up_max, 0.0))
        alt_clamped = ~alt_outside & (limited != climb)
        mag = np.abs(climb)
        new_climb = np.where(below, mag, np.where(above, -mag, limited))
        out_v = np.stack([new_w.real, new_w.imag], axis=1).astype(np.float64)
        return FenceResult(velocity_m_s=out_v, climb_rate_m_s=new_climb.astype(np.float64),
                           clamped=clamped, outside=outside, alt_clamped=alt_clamped,
                           alt_outside=alt_outside,
                           distance_m=np.where(inside, dmin, -dmin).astype(np.float64))
