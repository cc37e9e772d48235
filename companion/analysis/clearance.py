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
"""Added to the bounding-disc tests below: a bound and the exact distance are computed
differently, so a point whose two values tie may round either way. Only exact distances (the
same calls on the same values as ``clearance_m``) decide a result; the bounds only skip points
that cannot matter."""

_BLOCK = 64
"""Consecutive samples per block of a path (``_Blocks``)."""


class _Blocks:
    """A sampled path cut into runs of ``_BLOCK`` consecutive samples, each run bounded by a
    disc (the run's middle sample, the largest distance from it) and a time span. For an
    obstacle moving at v, q = p - v t stays within radius + |v| (half span) of the run's
    middle q, so one |q_mid - c| per run bounds |q - c| for all of its samples: runs that
    cannot matter are skipped whole, without touching their samples."""

    def __init__(self, x_m: FloatArray, y_m: FloatArray, t_s: FloatArray) -> None:
        self.count = n = x_m.shape[0]
        full = n // _BLOCK
        mids, p_radius, t_radius = [], [], []
        # Whole runs as (runs, _BLOCK) views of the columns (no copies), then the short tail.
        parts = [(full * _BLOCK, _BLOCK, full)] if full else []
        if n > full * _BLOCK:
            parts.append((n - full * _BLOCK, n - full * _BLOCK, 1))
        start = 0
        for length, width, rows in parts:
            sl = slice(start, start + length)
            xx, yy, tt = (a[sl].reshape(rows, width) for a in (x_m, y_m, t_s))
            mid = min(_BLOCK // 2, width - 1)
            # (real arithmetic, squared: cheaper than |complex|; the slack covers rounding)
            dx, dy = xx - xx[:, mid:mid + 1], yy - yy[:, mid:mid + 1]
            mids.append(start + mid + width * np.arange(rows))
            p_radius.append(np.sqrt((dx * dx + dy * dy).max(axis=1)))
            t_radius.append(np.abs(tt - tt[:, mid:mid + 1]).max(axis=1))
            start += length
        mid_idx = np.concatenate(mids)
        self.p_mid = x_m[mid_idx] + 1j * y_m[mid_idx]
        self.t_mid = t_s[mid_idx]
        self.p_radius = np.concatenate(p_radius)
        self.t_radius = np.concatenate(t_radius)

    def distance_bounds(self, center: complex, velocity: complex
                        ) -> tuple[FloatArray, FloatArray]:
        """Per run, bounds (low, high) of |q - center| over its samples (q = p - v t)."""
        if velocity != 0:
            mid = self.p_mid - velocity * self.t_mid
            radius = self.p_radius + abs(velocity) * self.t_radius
        else:
            mid, radius = self.p_mid, self.p_radius
        d = np.abs(mid - center)
        radius = radius + _BOUND_SLACK_M
        return d - radius, d + radius

    def samples(self, runs: BoolArray) -> NDArray[np.intp]:
        """The sample indices of the selected runs, ascending."""
        first = np.flatnonzero(runs) * _BLOCK
        idx = (first[:, None] + np.arange(_BLOCK)).reshape(-1)
        out: NDArray[np.intp] = idx[idx < self.count]
        return out


def _moved(p: NDArray[np.complex128], t_s: FloatArray, idx: NDArray[np.intp],
           ob: Obstacle) -> NDArray[np.complex128]:
    """p - v t at the samples ``idx``: the values clearance_m computes there."""
    return p[idx] - ob.velocity * t_s[idx] if ob.velocity != 0 else p[idx]


def _exact(ob: Obstacle, q: NDArray[np.complex128]) -> FloatArray:
    return clearance_m([ob], q.real, q.imag, np.zeros(q.shape[0]))


def clearance_below(obstacles: list[Obstacle], x_m: FloatArray, y_m: FloatArray,
                    t_s: FloatArray, threshold_m: float) -> BoolArray:
    """``clearance_m(...) < threshold_m``, computing exact distances only where the bounding
    disc (c, R) of an obstacle cannot decide: with d = |p - c| the signed distance lies in
    [d - R, d + R], so a point with d - R >= threshold is not below it for that obstacle and
    one with d + R < threshold is (a band of width 2 R about the threshold is left). Whole
    runs of samples are decided at once where their bounds allow (``_Blocks``: give one
    vehicle's path in time order, or several one after the other, not interleaved)."""
    n = x_m.shape[0]
    below = np.zeros(n, dtype=bool)
    if n == 0:
        return below
    p = x_m + 1j * y_m
    blocks = _Blocks(x_m, y_m, t_s)
    for ob in obstacles:
        center, bound_m = _bound_circle(ob)
        low, high = blocks.distance_bounds(center, ob.velocity)
        inside = high + bound_m < threshold_m  # every sample: d + R < threshold
        below[blocks.samples(inside)] = True
        idx = blocks.samples(~inside & (low - bound_m < threshold_m))
        idx = idx[~below[idx]]
        if idx.size:
            q = _moved(p, t_s, idx, ob)
            d = np.abs(q - center)
            below[idx[d + bound_m < threshold_m - _BOUND_SLACK_M]] = True
            band = (d - bound_m < threshold_m + _BOUND_SLACK_M) & \
                (d + bound_m >= threshold_m - _BOUND_SLACK_M)
            if band.any():
                below[idx[band]] = _exact(ob, q[band]) < threshold_m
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
    minimum, so most of an orbit is skipped for obstacles it never comes near (whole runs of
    samples at once: ``_Blocks``).
    """
    best = math.inf
    n = x_m.shape[0]
    if n == 0:
        return best
    p = x_m + 1j * y_m
    blocks = _Blocks(x_m, y_m, t_s)
    steps: tuple[float, float] | None = None  # largest |p[i + 1] - p[i]|, t step (walls)
    for ob in obstacles:
        center, bound_m = _bound_circle(ob)
        low, _ = blocks.distance_bounds(center, ob.velocity)
        # A first exact value: the middle sample of the run that may come nearest.
        k = min(int(np.argmin(low)) * _BLOCK + _BLOCK // 2, n - 1)
        cap = min(best, float(_exact(ob, _moved(p, t_s, np.array([k]), ob))[0]))
        idx = blocks.samples(low - bound_m <= cap + _BOUND_SLACK_M)
        q = _moved(p, t_s, idx, ob)
        candidates = q[np.abs(q - center) - bound_m <= cap + _BOUND_SLACK_M]
        if candidates.size:
            cap = min(cap, float(_exact(ob, candidates).min()))
        best = min(best, cap)
        if ob.kind == "wall" and n >= 2:
            if steps is None:
                steps = float(np.abs(np.diff(p)).max()), float(np.diff(t_s).max())
            # A crossing pair (i, i + 1) has a sample within R + |q[i + 1] - q[i]| of c, and
            # that step is at most the path's largest plus what the wall moved meanwhile.
            reach = bound_m + steps[0] + abs(ob.velocity) * steps[1] + _BOUND_SLACK_M
            near = blocks.samples(low <= reach)
            pairs = np.union1d(near, near - 1)
            pairs = pairs[(pairs >= 0) & (pairs < n - 1)]
            best = min(best, _wall_crossing_m(ob, _moved(p, t_s, pairs, ob),
                                              _moved(p, t_s, pairs + 1, ob)))
    return best


def _cross(a: NDArray[np.complex128], b: NDArray[np.complex128]) -> FloatArray:
    return (a.real * b.imag - a.imag * b.real).astype(np.float64)


def _wall_crossing_m(ob: Obstacle, a: NDArray[np.complex128],
                     b: NDArray[np.complex128]) -> float:
    """A wall has no inside: a path that goes through it between two samples never comes
    near it at a sample (at 10 Hz and 20 m/s the samples are 2 m apart). Such a crossing is a
    hit: minus the nearer sample's distance to the wall (inf when the path never crosses).
    ``a``, ``b``: the path's steps a -> b (q = p - v t at consecutive samples; the caller
    may leave out steps that cannot come near the wall)."""
    if a.shape[0] == 0:
        return math.inf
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
