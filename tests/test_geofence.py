"""The geofence (issue 7): near the edge no demand points out, outside it points back in, the
altitude band holds; config errors are one line naming the field; FleetGuidance with a fence."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from companion.config import ConfigError, load_yaml_mapping, validate
from companion.config.companion import CompanionConfig
from companion.config.geo import GeoOrigin
from companion.config.geofence import GeofenceConfig
from companion.fleet.fleet_guidance import FleetGuidance, tick_record
from companion.geofence import Geofence
from companion.guidance import COMPANION_20HZ, ObstacleSet
from companion.targets import TargetEstimate, TargetState
from companion.telemetry import PositionSample, TelemetryState
from tests.scenarios import ROOT

SQUARE = [(0.0, 0.0), (1000.0, 0.0), (1000.0, 1000.0), (0.0, 1000.0)]
# An L: the square minus its top-right quarter; reflex (inner) corner at (500, 500).
L_SHAPE = [(0.0, 0.0), (1000.0, 0.0), (1000.0, 500.0), (500.0, 500.0), (500.0, 1000.0),
           (0.0, 1000.0)]


def _nearest_direction(poly: list[tuple[float, float]], p: np.ndarray) -> tuple[float, np.ndarray]:
    """Brute force: distance to the boundary and the unit vector towards its nearest point."""
    best = (math.inf, np.zeros(2))
    k = len(poly)
    for j in range(k):
        a, b = np.array(poly[j]), np.array(poly[(j + 1) % k])
        ab = b - a
        t = float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0))
        q = a + t * ab
        d = float(np.linalg.norm(q - p))
        if d < best[0]:
            best = (d, (q - p) / d if d > 0 else np.zeros(2))
    return best


def _one(fence: Geofence, p: tuple[float, float], v: tuple[float, float], h: float = 100.0,
         climb: float = 0.0):  # type: ignore[no-untyped-def]
    return fence.clamp(np.array([p]), np.array([h]), np.array([v]), np.array([climb]))


# --- unit tests, one per rule ---------------------------------------------------------------

def test_inside_near_edge_loses_the_outward_component_and_keeps_the_speed() -> None:
    fence = Geofence(SQUARE, 50.0, 150.0, margin_m=50.0)
    r = _one(fence, (500.0, 980.0), (6.0, 8.0))  # 20 m from the north edge, climbing out
    assert r.clamped[0] and not r.outside[0]
    assert r.velocity_m_s[0, 1] <= 1e-12
    assert r.velocity_m_s[0] == pytest.approx([10.0, 0.0])  # along the edge, same speed
    assert r.distance_m[0] == pytest.approx(20.0)
    # Flying along or away from the edge: unchanged.
    r = _one(fence, (500.0, 980.0), (6.0, -8.0))
    assert not r.clamped[0] and r.velocity_m_s[0] == pytest.approx([6.0, -8.0])


def test_either_winding_is_the_same_fence() -> None:
    cw = Geofence(SQUARE[::-1], 50.0, 150.0)
    r = _one(cw, (500.0, 980.0), (6.0, 8.0))
    assert r.velocity_m_s[0] == pytest.approx([10.0, 0.0]) and r.distance_m[0] > 0


def test_deep_inside_is_unchanged() -> None:
    fence = Geofence(SQUARE, 50.0, 150.0, margin_m=50.0)
    r = _one(fence, (500.0, 500.0), (0.0, 25.0), climb=3.0)
    assert not (r.clamped[0] or r.outside[0] or r.alt_clamped[0] or r.alt_outside[0])
    assert r.velocity_m_s[0].tolist() == [0.0, 25.0] and r.climb_rate_m_s[0] == 3.0


def test_convex_corner_slides_along_neither_edge_outwards() -> None:
    fence = Geofence(SQUARE, 50.0, 150.0, margin_m=50.0)
    r = _one(fence, (990.0, 970.0), (10.0, 10.0))  # near the north-east corner
    assert r.velocity_m_s[0, 0] <= 1e-12 and r.velocity_m_s[0, 1] <= 1e-12
    assert np.hypot(*r.velocity_m_s[0]) == pytest.approx(math.hypot(10.0, 10.0))


def test_outside_points_back_in_at_the_same_speed() -> None:
    fence = Geofence(SQUARE, 50.0, 150.0)
    r = _one(fence, (1100.0, 500.0), (0.0, 20.0))  # 100 m east of the east edge
    assert r.outside[0] and r.distance_m[0] == pytest.approx(-100.0)
    assert r.velocity_m_s[0] == pytest.approx([-20.0, 0.0])
    r = _one(fence, (1100.0, 1100.0), (5.0, 0.0))  # beyond the corner: towards the corner
    assert r.velocity_m_s[0] == pytest.approx([-5.0 / math.sqrt(2)] * 2)


@pytest.mark.parametrize(("h", "climb", "expected", "flag"), [
    (148.0, 5.0, 1.0, "alt_clamped"),     # 2 m below the ceiling, tau 2 s: at most 1 m/s up
    (52.0, -5.0, -1.0, "alt_clamped"),    # 2 m above the floor: at most 1 m/s down
    (148.0, -5.0, -5.0, None),            # away from the ceiling: unchanged
    (100.0, 5.0, 5.0, None),              # mid-band: unchanged
    (160.0, 3.0, -3.0, "alt_outside"),    # above the band: back down, same magnitude
    (40.0, -3.0, 3.0, "alt_outside"),     # below: back up
])
def test_altitude_band_both_ends(h: float, climb: float, expected: float,
                                 flag: str | None) -> None:
    fence = Geofence(SQUARE, 50.0, 150.0, alt_tau_s=2.0)
    r = _one(fence, (500.0, 500.0), (0.0, 10.0), h=h, climb=climb)
    assert r.climb_rate_m_s[0] == pytest.approx(expected)
    assert bool(r.alt_clamped[0]) == (flag == "alt_clamped")
    assert bool(r.alt_outside[0]) == (flag == "alt_outside")


def test_altitude_never_crosses_the_ceiling_when_integrated() -> None:
    fence = Geofence(SQUARE, 50.0, 150.0, alt_tau_s=2.0)
    h = 140.0
    for _ in range(400):
        h += 0.05 * float(_one(fence, (500.0, 500.0), (0.0, 10.0), h=h, climb=10.0)
                          .climb_rate_m_s[0])
        assert h <= 150.0


def test_concave_inner_corner() -> None:
    fence = Geofence(L_SHAPE, 50.0, 150.0, margin_m=50.0)
    # Near the reflex corner (500, 500), inside, heading straight at it.
    r = _one(fence, (480.0, 480.0), (10.0, 10.0))
    assert r.clamped[0]
    u = np.array([1.0, 1.0]) / math.sqrt(2)  # towards the corner, the nearest boundary point
    assert float(np.dot(r.velocity_m_s[0], u)) <= 1e-9
    assert np.hypot(*r.velocity_m_s[0]) == pytest.approx(math.hypot(10.0, 10.0))
    # Passing the corner below it (east along y = 480) is allowed: it nears no edge.
    r = _one(fence, (480.0, 480.0), (10.0, -10.0))
    assert not r.clamped[0]
    # In the cut-out quarter: outside, commanded back towards the corner's edges.
    r = _one(fence, (700.0, 520.0), (10.0, 10.0))
    assert r.outside[0] and r.velocity_m_s[0] == pytest.approx([0.0, -math.hypot(10, 10)])


@pytest.mark.parametrize(("polygon", "field"), [
    ([(0, 0), (1, 0)], "polygon_m: needs at least 3 points"),
    ([(0, 0), (1, 0), (math.nan, 1)], "polygon_m: points must be finite"),
    ([(0, 0), (1, 0), (1, 0), (0, 1)], "polygon_m: duplicate consecutive points"),
    ([(0, 0), (1, 0), (2, 0)], "polygon_m: zero area"),
    ([(0, 0), (10, 10), (10, 0), (0, 10)], "polygon_m: self-intersecting"),
])
def test_geofence_validation(polygon: list[tuple[float, float]], field: str) -> None:
    with pytest.raises(ValueError, match=f"^{re_escape(field)}"):
        Geofence(polygon, 0.0, 100.0)


def re_escape(text: str) -> str:
    return re.escape(text)


def test_geofence_band_validation() -> None:
    with pytest.raises(ValueError, match=r"^alt_max_m: must be above alt_min_m"):
        Geofence(SQUARE, 100.0, 100.0)
    with pytest.raises(ValueError, match=r"^margin_m"):
        Geofence(SQUARE, 0.0, 100.0, margin_m=-1.0)


# --- config ---------------------------------------------------------------------------------

def _config(geofence: dict) -> dict:  # type: ignore[type-arg]
    data = load_yaml_mapping(ROOT / "configs" / "companion-example.yaml")
    data["geofence"] = geofence
    return data  # type: ignore[no-any-return]


@pytest.mark.parametrize(("geofence", "message"), [
    ({"polygon_m": [[0, 0], [1, 0], [1, 1]], "alt_min_m": 100, "alt_max_m": 50},
     "geofence: alt_max_m must be above alt_min_m (100.0)"),
    ({"polygon_m": [[0, 0], [10, 10], [10, 0], [0, 10]], "alt_min_m": 0, "alt_max_m": 50},
     "geofence: polygon_m: self-intersecting (edges 0 and 2)"),
    ({"polygon_deg": [[47.39, 8.54], [47.39, 8.54], [47.40, 8.55]], "alt_min_m": 0,
      "alt_max_m": 50}, "geofence: polygon_deg: duplicate consecutive points"),
    ({"alt_min_m": 0, "alt_max_m": 50},
     "geofence: geofence needs exactly one of polygon_m or polygon_deg"),
    ({"polygon_m": [[0, 0], [1, 0], [1, 1]], "alt_min_m": 0, "alt_max_m": 50,
      "margin_m": -5}, "geofence.margin_m: Input should be greater than or equal to 0"),
    ({"polygon_m": [[0, 0], [1, 0], [1, 1]], "alt_max_m": 50},
     "geofence.alt_min_m: Field required"),
])
def test_config_errors_are_one_line_naming_the_field(geofence: dict,  # type: ignore[type-arg]
                                                     message: str) -> None:
    with pytest.raises(ConfigError) as info:
        validate(CompanionConfig, _config(geofence), "c.yaml")
    assert info.value.problems == [message]


def test_config_in_metres_and_degrees() -> None:
    cfg = validate(CompanionConfig, _config({"polygon_m": SQUARE, "alt_min_m": 50,
                                             "alt_max_m": 150}), "c.yaml")
    assert cfg.geofence is not None
    fence = cfg.geofence.to_geofence(cfg.origin)
    assert fence.margin_m == 50.0 and fence.alt_max_m == 150.0
    origin = GeoOrigin()
    deg = [origin.to_geodetic(x, y)[:2] for x, y in SQUARE]
    gcfg = GeofenceConfig(polygon_deg=deg, alt_min_m=50, alt_max_m=150)  # type: ignore[arg-type]
    fence = gcfg.to_geofence(origin)
    assert fence.signed_distance_m([[500.0, 980.0]])[0] == pytest.approx(20.0, abs=1e-3)
    assert validate(CompanionConfig, load_yaml_mapping(ROOT / "configs" /
                                                       "companion-example.yaml"),
                    "c.yaml").geofence is None


# --- properties -----------------------------------------------------------------------------

@st.composite
def polygons(draw: st.DrawFn) -> list[tuple[float, float]]:
    """Star-shaped polygons (simple by construction): constant radius = convex, else mostly
    concave; either winding."""
    k = draw(st.integers(3, 10))
    gaps = draw(st.lists(st.floats(0.2, 1.0), min_size=k, max_size=k))
    angles = np.cumsum(gaps) / sum(gaps) * 2 * math.pi
    convex = draw(st.booleans())
    radii = [400.0] * k if convex else draw(st.lists(st.floats(150.0, 800.0), min_size=k,
                                                     max_size=k))
    cx, cy = draw(st.floats(-5000, 5000)), draw(st.floats(-5000, 5000))
    pts = [(cx + r * math.cos(a), cy + r * math.sin(a)) for r, a in zip(radii, angles,
                                                                       strict=True)]
    return pts[::-1] if draw(st.booleans()) else pts


demands = st.tuples(st.floats(-40, 40), st.floats(-40, 40))


def _edge_point(poly: list[tuple[float, float]], j: int, t: float, offset: float,
                ) -> np.ndarray:
    """A point ``offset`` metres off edge j at fraction t, to the inside (+) if CCW."""
    k = len(poly)
    a, b = np.array(poly[j % k]), np.array(poly[(j + 1) % k])
    tangent = (b - a) / np.linalg.norm(b - a)
    left = np.array([-tangent[1], tangent[0]])
    return a + t * (b - a) + offset * left  # type: ignore[no-any-return]


def _ccw(poly: list[tuple[float, float]]) -> bool:
    x, y = np.array(poly).T
    return float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) > 0


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.filter_too_much])
@given(polygons(), st.integers(0, 9), st.floats(0.0, 1.0), st.floats(0.0, 50.0), demands)
def test_property_near_the_edge_no_command_points_out(poly: list[tuple[float, float]], j: int,
                                                      t: float, depth: float,
                                                      v: tuple[float, float]) -> None:
    fence = Geofence(poly, 0.0, 100.0, margin_m=50.0)
    p = _edge_point(poly, j, t, depth if _ccw(poly) else -depth)
    dist, u = _nearest_direction(poly, p)
    d = float(fence.signed_distance_m([p])[0])
    assume(1e-3 < d < 50.0)  # on the edge itself the nearest edge is ambiguous
    r = _one(fence, (float(p[0]), float(p[1])), v)
    out = r.velocity_m_s[0]
    assert np.all(np.isfinite(out))
    assert not r.outside[0] and r.distance_m[0] == pytest.approx(dist, abs=1e-9)
    assert float(np.dot(out, u)) <= 1e-9
    assert abs(float(np.hypot(*out)) - math.hypot(*v)) <= 1e-9


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.filter_too_much])
@given(polygons(), st.integers(0, 9), st.floats(0.0, 1.0), st.floats(1.0, 500.0), demands)
def test_property_outside_the_command_points_back_in(poly: list[tuple[float, float]], j: int,
                                                     t: float, off: float,
                                                     v: tuple[float, float]) -> None:
    speed = math.hypot(*v)
    assume(speed > 0.1)
    fence = Geofence(poly, 0.0, 100.0)
    p = _edge_point(poly, j, t, -off if _ccw(poly) else off)
    d0 = float(fence.signed_distance_m([p])[0])
    assume(d0 < -1e-6)
    r = _one(fence, (float(p[0]), float(p[1])), v)
    out = r.velocity_m_s[0]
    assert r.outside[0] and np.all(np.isfinite(out))
    assert abs(float(np.hypot(*out)) - speed) <= 1e-9
    step = 0.5 * abs(d0)
    d1 = float(fence.signed_distance_m([p + out / speed * step])[0])
    assert d1 >= d0 + 0.99 * step  # the distance to the polygon shrinks by the step


@settings(max_examples=300, deadline=None)
@given(polygons(), st.lists(st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
                            min_size=1, max_size=8),
       demands, st.floats(-1e3, 1e3), st.floats(-50, 50))
def test_property_outputs_finite(poly: list[tuple[float, float]],
                                 points: list[tuple[float, float]], v: tuple[float, float],
                                 h: float, climb: float) -> None:
    fence = Geofence(poly, 0.0, 100.0)
    n = len(points)
    r = fence.clamp(np.array(points), np.full(n, h), np.tile(v, (n, 1)), np.full(n, climb))
    for arr in (r.velocity_m_s, r.climb_rate_m_s, r.distance_m):
        assert np.all(np.isfinite(arr))
    assert r.velocity_m_s.shape == (n, 2) and r.climb_rate_m_s.shape == (n,)


# --- FleetGuidance --------------------------------------------------------------------------

def _vehicle(x: float, y: float, arrival_s: float) -> TelemetryState:
    tel = TelemetryState(1, GeoOrigin())
    tel.position = PositionSample(x, y, 100.0, 0.0, 20.0, 0.0, arrival_s, arrival_s)
    tel.heading_rad = math.pi / 2  # north, straight at the fence's north edge
    tel.heading_arrival_s = arrival_s
    return tel


def test_tick_with_a_fence_does_not_cross_it() -> None:
    # Orbiting a target at the origin, the vehicle at (300, 0) flies north; the fence's north
    # edge is 20 m ahead.
    fence = Geofence([(-1000, -1000), (1000, -1000), (1000, 20), (-1000, 20)], 50.0, 150.0)
    target = TargetEstimate(TargetState(0.0, 0.0, 0.0, 0.0), 10.0)
    free = FleetGuidance(COMPANION_20HZ, ObstacleSet.empty(), [100.0], 0.5, 2.0)
    res = free.tick(10.0, 10.0, 1.0, [_vehicle(300, 0, 10.0)], target, [True])
    assert res.fence is None and "fence" not in tick_record(res, 0, "uav1")
    sp = res.setpoints[0]
    assert sp is not None and sp.north_m_s > 5.0  # unfenced: it would cross
    g = FleetGuidance(COMPANION_20HZ, ObstacleSet.empty(), [100.0], 0.5, 2.0, geofence=fence)
    res = g.tick(10.0, 10.0, 1.0, [_vehicle(300, 0, 10.0)], target, [True])
    sp2 = res.setpoints[0]
    assert sp2 is not None and res.fence is not None and res.fence.clamped[0]
    assert sp2.north_m_s <= 1e-9
    assert math.hypot(sp2.east_m_s, sp2.north_m_s) == pytest.approx(
        math.hypot(sp.east_m_s, sp.north_m_s))
    assert sp2.heading_rad == pytest.approx(math.atan2(sp2.north_m_s, sp2.east_m_s))
    for dt in (0.1, 1.0, 10.0):
        assert 0.0 + sp2.north_m_s * dt <= 20.0  # y after dt: still inside
    rec = tick_record(res, 0, "uav1")
    assert rec["fence"] == {"clamped": True, "outside": False, "alt_clamped": False,
                            "alt_outside": False, "distance_m": 20.0}


def test_tick_with_a_fence_and_a_stale_vehicle() -> None:
    fence = Geofence([(-1000, -1000), (1000, -1000), (1000, 20), (-1000, 20)], 50.0, 150.0)
    target = TargetEstimate(TargetState(0.0, 0.0, 0.0, 0.0), 10.0)
    g = FleetGuidance(COMPANION_20HZ, ObstacleSet.empty(), [100.0, 100.0], 0.5, 2.0,
                      geofence=fence)
    res = g.tick(10.0, 10.0, 1.0, [_vehicle(300, 0, 10.0), _vehicle(-300, 0, 5.0)], target,
                 [True, True], wind_m_s=(3.0, -2.0))
    assert res.setpoints[1] is None
    sp = res.setpoints[0]
    assert sp is not None and sp.north_m_s <= 1e-9
    # With wind the heading is that of the air velocity: ground velocity less the wind.
    assert sp.heading_rad == pytest.approx(math.atan2(sp.north_m_s + 2.0, sp.east_m_s - 3.0))
