"""Property tests of the batched guidance step: for arbitrary vehicle, target and obstacle
states (including a vehicle exactly at the target, at an obstacle's centre and inside an
obstacle) every output is finite, the turn rate stays within its limit and the airspeed within
its bounds."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import companion.guidance.obstacles as obstacles_module
from companion.guidance import (
    PAPER,
    GuidanceInputs,
    GuidanceParams,
    GuidanceState,
    Obstacle,
    ObstacleSet,
    SeparationParams,
    guidance_step,
)

coord = st.floats(-3000, 3000, allow_nan=False)
speed = st.floats(-40, 40, allow_nan=False)


@st.composite
def obstacle(draw: st.DrawFn, index: int) -> Obstacle:
    kind = draw(st.sampled_from(["circle", "wall", "polygon"]))
    cx, cy = draw(coord), draw(coord)
    size = draw(st.floats(1, 300))
    vel = (draw(st.floats(-8, 8)), draw(st.floats(-8, 8)))
    if kind == "circle":
        return Obstacle(f"o{index}", "circle", ((cx, cy),), radius_m=size, velocity_m_s=vel)
    if kind == "wall":
        angle = draw(st.floats(-math.pi, math.pi))
        end = (cx + size * math.cos(angle), cy + size * math.sin(angle))
        return Obstacle(f"o{index}", "wall", ((cx, cy), end), velocity_m_s=vel)
    count = draw(st.integers(3, 7))
    angles = sorted(draw(st.lists(st.floats(0, 2 * math.pi), min_size=count, max_size=count,
                                  unique=True)))
    radii = draw(st.lists(st.floats(0.3 * size, size), min_size=count, max_size=count))
    pts = tuple((cx + r * math.cos(a), cy + r * math.sin(a))
                for a, r in zip(angles, radii, strict=True))
    pts_c = np.array([complex(*p) for p in pts])
    area = 0.5 * np.sum(pts_c.real * np.roll(pts_c.imag, -1) - np.roll(pts_c.real, -1) * pts_c.imag)
    lengths = np.abs(np.roll(pts_c, -1) - pts_c)
    assume(abs(area) > 1.0 and lengths.min() > 1e-3)
    return Obstacle(f"o{index}", "polygon", pts, velocity_m_s=vel)


@st.composite
def scene(draw: st.DrawFn) -> tuple[GuidanceParams, list[Obstacle], GuidanceInputs]:
    n = draw(st.integers(1, 6))
    obs = [draw(obstacle(i)) for i in range(draw(st.integers(0, 4)))]
    target = (draw(coord), draw(coord))
    pos = [(draw(coord), draw(coord)) for _ in range(n)]
    # Special places: exactly at the target, at an obstacle's centre/vertex, inside one.
    for i in range(n):
        where = draw(st.sampled_from(["free", "target", "obstacle", "near"]))
        if where == "target":
            pos[i] = target
        elif where == "obstacle" and obs:
            pos[i] = draw(st.sampled_from(obs)).points_m[0]
        elif where == "near" and obs:
            ox, oy = draw(st.sampled_from(obs)).points_m[-1]
            pos[i] = (ox + draw(st.floats(-60, 60)), oy + draw(st.floats(-60, 60)))
    params = PAPER.with_changes(
        vortex_gain=draw(st.sampled_from([0.0, 0.4])),
        source_mode=draw(st.sampled_from(["paper", "safe"])),
        inflation_margin_m=draw(st.sampled_from([0.0, 50.0])),
        heading_gain_1_s=draw(st.sampled_from([1.0, 20.0])),
        orbit_sense=draw(st.sampled_from([1, -1])),
        separation=SeparationParams(enabled=draw(st.booleans())),
        phase_spacing_rad=draw(st.sampled_from([None, math.pi / 2])),
        formulation=draw(st.sampled_from(["A", "B"])),
    )
    t_s = draw(st.floats(0, 600))
    inputs = GuidanceInputs(
        t_s=t_s,
        position_m=np.array(pos, dtype=float),
        ground_velocity_m_s=np.array([(draw(speed), draw(speed)) for _ in range(n)]),
        heading_rad=np.array([draw(st.floats(-10, 10)) for _ in range(n)]),
        altitude_m=np.array([draw(st.floats(-100, 3000)) for _ in range(n)]),
        altitude_target_m=np.full(n, 100.0),
        dt_s=np.array([draw(st.sampled_from([0.0, 0.02, 0.05, 1.0])) for _ in range(n)]),
        live=np.array([draw(st.booleans()) or i == 0 for i in range(n)]),
        target_position_m=np.array(target),
        target_velocity_m_s=np.array([draw(st.floats(-15, 15)), draw(st.floats(-15, 15))]),
        wind_m_s=np.array([draw(st.floats(-8, 8)), draw(st.floats(-8, 8))]),
    )
    return params, obs, inputs


def _check(params: GuidanceParams, cmds, inputs: GuidanceInputs) -> None:  # type: ignore[no-untyped-def]
    for name in ("heading_rad", "airspeed_m_s", "turn_rate_rad_s", "climb_rate_m_s",
                 "ground_velocity_m_s", "range_m", "phase_rad", "phase_error_rad",
                 "speed_demand_m_s"):
        assert np.all(np.isfinite(getattr(cmds, name))), name
    assert np.all(np.abs(cmds.turn_rate_rad_s) <= params.turn_rate_max_rad_s + 1e-12)
    assert np.all(cmds.airspeed_m_s >= params.airspeed_min_m_s - 1e-12)
    assert np.all(cmds.airspeed_m_s <= params.airspeed_max_m_s + 1e-12)
    assert np.all(np.abs(cmds.climb_rate_m_s) <= params.climb_rate_max_m_s + 1e-12)
    assert np.array_equal(cmds.valid, inputs.live)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scene(), st.integers(1, 3))
def test_outputs_finite_and_within_limits(data: tuple, steps: int) -> None:  # type: ignore[type-arg]
    params, obs, inputs = data
    obstacle_set = ObstacleSet.compile(obs)
    state = GuidanceState.initial(inputs.count, obstacle_set.count)
    for _ in range(steps):  # later steps exercise the carried memory (heading, latches)
        cmds, state = guidance_step(params, obstacle_set, state, inputs)
        _check(params, cmds, inputs)
        assert np.all(np.isfinite(state.heading_demand_rad))


@settings(max_examples=150, deadline=None)
@given(scene())
def test_non_finite_inputs_invalidate_only_their_vehicle(data: tuple) -> None:  # type: ignore[type-arg]
    params, obs, inputs = data
    bad = inputs.position_m.copy()
    bad[0, 0] = np.nan
    broken = GuidanceInputs(**{**vars(inputs), "position_m": bad})
    cmds, _ = guidance_step(params, ObstacleSet.compile(obs),
                            GuidanceState.initial(inputs.count, len(obs)), broken)
    assert not cmds.valid[0]
    assert np.array_equal(cmds.valid[1:], inputs.live[1:])
    for name in ("heading_rad", "airspeed_m_s", "turn_rate_rad_s", "ground_velocity_m_s"):
        assert np.all(np.isfinite(getattr(cmds, name))), name


@settings(max_examples=100, deadline=None)
@given(scene())
def test_dense_and_sparse_obstacle_paths_agree(data: tuple) -> None:  # type: ignore[type-arg]
    params, obs, inputs = data
    obstacle_set = ObstacleSet.compile(obs)
    results = []
    limit = obstacles_module.DENSE_LIMIT_ELEMENTS
    try:
        for dense_limit in (10**9, 0):
            obstacles_module.DENSE_LIMIT_ELEMENTS = dense_limit
            results.append(guidance_step(params, obstacle_set,
                                         GuidanceState.initial(inputs.count, len(obs)), inputs)[0])
    finally:
        obstacles_module.DENSE_LIMIT_ELEMENTS = limit
    dense, sparse = results
    assert np.allclose(dense.heading_rad, sparse.heading_rad, atol=1e-9)
    assert np.allclose(dense.turn_rate_rad_s, sparse.turn_rate_rad_s, atol=1e-9)
    assert np.array_equal(dense.emergency, sparse.emergency)


def test_a_vertex_within_rounding_of_the_ray_is_counted_once() -> None:
    """Found by the property above: a polygon 600 m east with a vertex 5e-97 m north of the
    vehicle's line. p.y - A.y < B.y - A.y rounds that vertex onto the line and counted the far
    polygon as "inside" (a false emergency on the dense path only)."""
    far = Obstacle(id="far", kind="polygon", radius_m=0.0, velocity_m_s=(0.0, 0.0),
                   points_m=((602.0, 5.443401383471771e-97), (602.0806046117362, 1.682941969615793),
                             (600.5838531634529, 0.9092974268256817)))
    obstacle_set = ObstacleSet.compile([far])
    limit = obstacles_module.DENSE_LIMIT_ELEMENTS
    try:
        for dense_limit in (10**9, 0):
            obstacles_module.DENSE_LIMIT_ELEMENTS = dense_limit
            infl = obstacles_module.evaluate(obstacle_set, np.array([0j]), np.array([True]),
                                             0.0, 0.0, 700.0)
            assert infl.clearance_m[0, 0] > 600.0, dense_limit
    finally:
        obstacles_module.DENSE_LIMIT_ELEMENTS = limit
