"""Planar geometry on complex numbers (x + i y, metres): segments, polygons, circles.

Shared by the guidance (distances to obstacles) and by the metrics (clearance of a trajectory),
so that both measure the same thing.
"""

from __future__ import annotations

import numpy as np

from companion.guidance.arrays import BoolArray, ComplexArray, FloatArray


def nearest_on_segment(p: ComplexArray, a: ComplexArray, b: ComplexArray) -> ComplexArray:
    """Nearest point to ``p`` on segment a-b (element-wise, broadcasting)."""
    ab = b - a
    len2 = (ab * np.conj(ab)).real
    t = ((p - a) * np.conj(ab)).real / np.where(len2 > 0.0, len2, 1.0)
    out: ComplexArray = a + np.clip(t, 0.0, 1.0) * ab
    return out


def crosses_ray(p: ComplexArray, a: ComplexArray, b: ComplexArray) -> BoolArray:
    """Whether edge a-b crosses the ray from ``p`` towards +x (crossing-number test)."""
    ay, by, py = a.imag, b.imag, p.imag
    straddles = (ay > py) != (by > py)
    dy = np.where(straddles, by - ay, 1.0)
    x_cross = a.real + (py - ay) * (b.real - a.real) / dy
    out: BoolArray = straddles & (p.real < x_cross)
    return out


def polygon_signed_distance(points: ComplexArray, vertices: ComplexArray) -> FloatArray:
    """Signed distance from points (shape (k,)) to a closed polygon: > 0 outside, < 0 inside."""
    a = vertices[None, :]
    b = np.roll(vertices, -1)[None, :]
    p = points[:, None]
    dist = np.abs(p - nearest_on_segment(p, a, b)).min(axis=1)
    inside = (np.count_nonzero(crosses_ray(p, a, b), axis=1) % 2) == 1
    out: FloatArray = np.where(inside, -dist, dist)
    return out


def polyline_distance(points: ComplexArray, vertices: ComplexArray) -> FloatArray:
    """Distance from points (shape (k,)) to an open polyline (a wall): always >= 0."""
    a = vertices[None, :-1]
    b = vertices[None, 1:]
    p = points[:, None]
    out: FloatArray = np.abs(p - nearest_on_segment(p, a, b)).min(axis=1)
    return out


def circle_polygon(center: complex, radius_m: float, count: int = 64) -> ComplexArray:
    """Vertices of a regular polygon inscribed in a circle (counter-clockwise)."""
    angles = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    out: ComplexArray = center + radius_m * np.exp(1j * angles)
    return out


def polygon_area_m2(vertices: ComplexArray) -> float:
    """Signed area (shoelace): > 0 for counter-clockwise vertices."""
    x, y = vertices.real, vertices.imag
    return float(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def polygon_centroid(vertices: ComplexArray) -> complex:
    """Area centroid of a simple polygon (vertex mean if degenerate)."""
    x, y = vertices.real, vertices.imag
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = 0.5 * np.sum(cross)
    if abs(area) < 1e-12:
        return complex(np.mean(vertices))
    cx = np.sum((x + np.roll(x, -1)) * cross) / (6 * area)
    cy = np.sum((y + np.roll(y, -1)) * cross) / (6 * area)
    return complex(cx, cy)
