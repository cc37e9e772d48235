"""Obstacle clearance of a run: obstacles to and from scenario.resolved.json, and the signed
distance of sampled paths to them (negative inside), a path through a wall between two samples
counting as a hit (docs/guidance.md 10, "The clearance metric")."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.guidance.arrays import BoolArray, FloatArray
from companion.guidance.geometry import circle_polygon
from companion.guidance.obstacles import Obstacle

_CHUNK_POINTS = 16384
"""Points per signed-distance call: bounds the (points x vertices) temporaries."""


def obstacle_resolved(ob: Obstacle) -> dict[str, Any]:
    """An obstacle as the resolved-scenario contract gives it (polygon at t = 0)."""
    out: dict[str, Any] = {"id": ob.id, "kind": ob.kind,
                           "velocity_m_s": list(ob.velocity_m_s)}
    if ob.kind == "circle":
        c = complex(*ob.points_m[0])
        poly = circle_polygon(c, ob.radius_m, 64)
        out["polygon_m"] = [[float(p.real), float(p.imag)] for p in poly]
        out["center_m"] = [c.real, c.imag]
        out["radius_m"] = ob.radius_m
    else:
        out["polygon_m"] = [list(p) for p in ob.points_m]
    return out


def obstacles_from_resolved(resolved: Mapping[str, Any]) -> list[Obstacle]:
    """The obstacles of ``scenario.resolved.json`` as guidance ``Obstacle`` objects (t = 0)."""
    out: list[Obstacle] = []
    for k, spec in enumerate(resolved.get("obstacles") or []):
        ob_id = str(spec.get("id", f"obstacle{k}"))
        kind = spec.get("kind")
        velocity = tuple(float(v) for v in spec.get("velocity_m_s", (0.0, 0.0)))
        if len(velocity) != 2:
            raise ValueError(f"obstacle {ob_id!r}: velocity_m_s must be [vx, vy]")
        vel = (velocity[0], velocity[1])
        if kind == "circle":
            cx, cy = (float(c) for c in spec["center_m"])
            out.append(Obstacle(ob_id, "circle", ((cx, cy),), float(spec["radius_m"]), vel))
        elif kind in ("wall", "polygon"):
            pts = tuple((float(p[0]), float(p[1])) for p in spec["polygon_m"])
            out.append(Obstacle(ob_id, kind, pts, 0.0, vel))
        else:
            raise ValueError(f"obstacle {ob_id!r}: unknown kind {kind!r}")
    return out


def clearance_m(obstacles: list[Obstacle], x_m: FloatArray, y_m: FloatArray,
                t_s: FloatArray) -> FloatArray:
    """Per point, the smallest signed distance to any obstacle at that point's own time.

    Obstacles move rigidly, so the distance to obstacle j at time t equals the distance from
    p - v_j t to obstacle j at t = 0: one vectorised call per obstacle, whatever the times.
    Returns +inf everywhere when there are no obstacles.
    """
    p = x_m + 1j * y_m
    best = np.full(p.shape[0], np.inf)
    for ob in obstacles:
        q = p - ob.velocity * t_s if ob.velocity != 0 else p
        for start in range(0, q.shape[0], _CHUNK_POINTS):
            sl = slice(start, start + _CHUNK_POINTS)
            best[sl] = np.minimum(best[sl], ob.signed_distance_m(q[sl], 0.0))
    return best


_BOUND_SLACK_M = 1e-6
"""Added to the bounding-disc tests below: the lower bound |p - c| - R and the exact distance
are computed differently, so a point whose two values tie may round either way."""


def clearance_below(obstacles: list[Obstacle], x_m: FloatArray, y_m: FloatArray,
                    t_s: FloatArray, threshold_m: float) -> BoolArray:
    """``clearance_m(...) < threshold_m``, computing exact distances only for the points within
    ``threshold_m`` of an obstacle's bounding disc: the signed distance to an obstacle is at
    least |p - c| - R (c, R its bounding disc), so the others are not below the threshold."""
    p = x_m + 1j * y_m
    below = np.zeros(p.shape[0], dtype=bool)
    for ob in obstacles:
        q = p - ob.velocity * t_s if ob.velocity != 0 else p
        center, bound_m = _bound_circle(ob)
        near = np.flatnonzero(np.abs(q - center) - bound_m < threshold_m + _BOUND_SLACK_M)
        if near.size:
            below[near] |= clearance_m([ob], q[near].real, q[near].imag,
                                       np.zeros(near.shape[0])) < threshold_m
    return below


def _bound_circle(ob: Obstacle) -> tuple[complex, float]:
    """A centre and radius whose disc contains the obstacle at t = 0."""
    v = ob.vertices(0.0)
    if ob.kind == "circle":
        return complex(v[0]), ob.radius_m
    center = complex(np.mean(v))
    return center, float(np.max(np.abs(v - center)))


def min_clearance_m(obstacles: list[Obstacle], x_m: FloatArray, y_m: FloatArray,
                    t_s: FloatArray) -> float:
    """min over points of ``clearance_m``, evaluating exact distances only where they matter.

    With c, R the obstacle's bounding disc and d = |p - c|, the signed distance lies in
    [d - R, d + R]; points whose lower bound exceeds a known exact value cannot hold the
    minimum, so most of an orbit is skipped for obstacles it never comes near.
    """
    best = math.inf
    if x_m.shape[0] == 0:
        return best
    p = x_m + 1j * y_m
    for ob in obstacles:
        q = p - ob.velocity * t_s if ob.velocity != 0 else p
        center, bound_m = _bound_circle(ob)
        lower = np.abs(q - center) - bound_m
        k = int(np.argmin(lower))
        cap = min(best, float(ob.signed_distance_m(q[k:k + 1], 0.0)[0]))
        candidates = q[lower <= cap + _BOUND_SLACK_M]
        if candidates.size:
            cap = min(cap, float(clearance_m([ob], candidates.real, candidates.imag,
                                             np.zeros(candidates.shape[0])).min()))
        best = min(best, cap)
        if ob.kind == "wall":
            best = min(best, _wall_crossing_m(ob, q))
    return best


def _cross(a: NDArray[np.complex128], b: NDArray[np.complex128]) -> FloatArray:
    return (a.real * b.imag - a.imag * b.real).astype(np.float64)


def _wall_crossing_m(ob: Obstacle, q: NDArray[np.complex128]) -> float:
    """A wall has no inside: a path that goes through it between two samples never comes
    near it at a sample (at 10 Hz and 20 m/s the samples are 2 m apart). Such a crossing is a
    hit: minus the nearer sample's distance to the wall (inf when the path never crosses)."""
    if q.shape[0] < 2:
        return math.inf
    a, b = q[:-1], q[1:]
    v = ob.vertices(0.0)
    center, bound_m = _bound_circle(ob)
    near = np.minimum(np.abs(a - center), np.abs(b - center)) - bound_m <= np.abs(b - a)
    if not near.any():
        return math.inf
    a, b = a[near], b[near]
    hit = np.zeros(a.shape[0], dtype=bool)
    for c, d in itertools.pairwise(v):
        s1 = _cross(b - a, np.full_like(a, c) - a)
        s2 = _cross(b - a, np.full_like(a, d) - a)
        s3 = _cross(np.full_like(a, d - c), a - c)
        s4 = _cross(np.full_like(a, d - c), b - c)
        hit |= (s1 * s2 < 0) & (s3 * s4 < 0)
    if not hit.any():
        return math.inf
    dist = np.minimum(np.abs(ob.signed_distance_m(a[hit], 0.0)),
                      np.abs(ob.signed_distance_m(b[hit], 0.0)))
    return -float(dist.min())


# -- metrics ---------------------------------------------------------------------------------
