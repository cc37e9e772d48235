"""The compiled guidance backend (companion.guidance_fast) against the numpy reference.

Property: on random fleets, obstacles (circles, walls, polygons, moving or not), winds, dt and
guidance states, both give the same commands and the same next state to 1e-9 (relative above
1), including the edge cases the strategies force: vehicles at the target (target guard),
inside obstacles (emergency), a stagnation ratio that always trips, non-finite and not-live
vehicles, coincident vehicles. With the safety filter on (``safety_scene``): obstacles (some
moving) placed near the vehicles, latched sides and check times in the state, and several steps
in a row from the reference's state, so that due and not-due checks, latching and release and
the AVOIDANCE bit all occur.

Near a branch threshold (saturation, the emergency boundary, atan2's cut at
+-pi) the two may take different branches. Such inputs are FOUND, not listed: when the two
disagree, the reference is re-run on the inputs perturbed by 1e-9 (relative, and absolute
below 1) in several random directions; if the reference itself then moves by more than the
tolerance, the inputs lie within 1e-9 of a threshold and the test only requires both
backends' commands to be valid (finite, within the limits, placeholders for invalid vehicles).
Otherwise the disagreement fails the test.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("numba")

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import companion.guidance_fast as gf
from companion.analysis.metrics import compute_metrics
from companion.guidance import (
    PAPER,
    PRESETS,
    GuidanceInputs,
    GuidanceParams,
    GuidanceState,
    Obstacle,
    ObstacleSet,
    guidance_step,
)
from sim.world.scenario import load_scenario, load_scenario_mapping, scenario_from_mapping
from sim.world.simulator import simulate

TOL = 1e-9
ANGLE_FIELDS = {"heading_rad", "phase_rad", "heading_demand_rad"}

PARAM_CHOICES: list[GuidanceParams] = [
    PAPER,
    PAPER.with_changes(vortex_gain=0.3),
    PRESETS["phase-pi"].with_changes(safety_filter=False),
    PRESETS["companion-20hz"].with_changes(safety_filter=False),
    PAPER.with_changes(vortex_gain=0.3, source_mode="safe", orbit_speed_adapt=True),
    PAPER.with_changes(phase_law="chain", phase_spacing_rad=math.radians(90)),
    PAPER.with_changes(feedforward=False, stagnation_ratio=1.5),  # stagnation everywhere
    PRESETS["phase-pi"].with_changes(safety_filter=False, target_guard_radius_m=400.0),
    PRESETS["phase-pi"],
    PRESETS["companion-20hz"],
]

SAFETY_CHOICES: list[GuidanceParams] = [
    PRESETS["phase-pi"],
    PRESETS["companion-20hz"],
    PRESETS["phase-pi"].with_changes(safety_check_period_s=0.0),
    # No reaction arc (tr = 0), the filter checked every step.
    PRESETS["companion-20hz"].with_changes(safety_reaction_s=0.0, safety_check_period_s=0.0),
    PRESETS["phase-pi"].with_changes(vortex_gain=0.3, safety_buffer_m=40.0,
                                     safety_horizon_s=20.0, safety_sample_s=0.5),
    # The filter alone (no sources): it overrides far more often.
    PRESETS["companion-20hz"].with_changes(source_strength_m_s=0.0, safe_source_gain=0.0),
]


@pytest.fixture(scope="module", autouse=True)
def _warm() -> None:
    if not gf.available():
        pytest.skip("compiled backend not available")
    gf.warm_up()


coord = st.floats(-1500.0, 1500.0, allow_nan=False)


@st.composite
def obstacle(draw: Any, index: int) -> Obstacle:
    kind = draw(st.sampled_from(["circle", "wall", "polygon", "triangle"]))
    cx, cy = draw(coord), draw(coord)
    vel = draw(st.sampled_from([(0.0, 0.0), (0.0, 5.0), (-3.0, 2.0)]))
    size = draw(st.floats(10.0, 200.0))
    name = f"o{index}"
    if kind == "circle":
        return Obstacle(name, "circle", ((cx, cy),), radius_m=size, velocity_m_s=vel)
    if kind == "wall":
        a = draw(st.floats(0.0, math.pi))
        return Obstacle(name, "wall", ((cx, cy), (cx + size * math.cos(a),
                                                  cy + size * math.sin(a))), velocity_m_s=vel)
    if kind == "triangle":
        return Obstacle(name, "polygon", ((cx, cy), (cx + size, cy), (cx, cy + size)),
                        velocity_m_s=vel)
    h = size / 2
    return Obstacle(name, "polygon", ((cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h),
                                      (cx - h, cy + h)), velocity_m_s=vel)


@st.composite
def scene(draw: Any) -> tuple[GuidanceParams, ObstacleSet, GuidanceState, GuidanceInputs]:
    params = draw(st.sampled_from(PARAM_CHOICES))
    n = draw(st.integers(1, 6))
    m = draw(st.integers(0, 4))
    obstacles = [draw(obstacle(j)) for j in range(m)]
    obs = ObstacleSet.compile(obstacles)
    target = np.array([draw(coord), draw(coord)])
    pos = np.array([[draw(coord), draw(coord)] for _ in range(n)])
    # Edge cases: a vehicle on the target, inside an obstacle, on another vehicle.
    for i in range(n):
        case = draw(st.sampled_from(["free"] * 5 + ["target", "obstacle", "twin"]))
        if case == "target":
            pos[i] = target + draw(st.floats(-0.5, 0.5))
        elif case == "obstacle" and obstacles:
            o = obstacles[draw(st.integers(0, m - 1))]
            pos[i] = np.array(o.points_m[0]) + draw(st.floats(-20.0, 20.0))
        elif case == "twin" and i > 0:
            pos[i] = pos[i - 1]
    psi = np.array([draw(st.floats(-math.pi, math.pi)) for _ in range(n)])
    speed = draw(st.floats(10.0, 30.0))
    vel = speed * np.column_stack([np.cos(psi), np.sin(psi)])
    h = np.array([draw(st.floats(50.0, 150.0)) for _ in range(n)])
    dt_choice = st.sampled_from([0.0, 0.02, 0.05, 0.1, 0.5, 1.5, -0.1])
    dt = np.array([draw(dt_choice) for _ in range(n)])
    live = np.array([draw(st.booleans()) or draw(st.booleans()) for _ in range(n)])
    if draw(st.booleans()):  # a non-finite vehicle
        i = draw(st.integers(0, n - 1))
        col = draw(st.integers(0, 3))
        bad = draw(st.sampled_from([math.nan, math.inf]))
        if col == 0:
            pos[i, 0] = bad
        elif col == 1:
            vel[i, 1] = bad
        elif col == 2:
            psi[i] = bad
        else:
            dt[i] = bad
    wind = np.array([draw(st.floats(-8.0, 8.0)), draw(st.floats(-8.0, 8.0))])
    target_v = np.array([draw(st.floats(-12.0, 12.0)), draw(st.floats(-12.0, 12.0))])
    inputs = GuidanceInputs(
        t_s=draw(st.floats(0.0, 100.0)), position_m=pos, ground_velocity_m_s=vel,
        heading_rad=psi, altitude_m=h, altitude_target_m=np.full(n, 100.0), dt_s=dt,
        live=live, target_position_m=target, target_velocity_m_s=target_v, wind_m_s=wind)
    state = GuidanceState.initial(n, obs.count)
    if draw(st.booleans()):  # a state with history (and, for "pi", its memory)
        state = GuidanceState(
            heading_demand_rad=np.array([draw(st.floats(-math.pi, math.pi))
                                         for _ in range(n)]),
            has_heading_demand=np.array([draw(st.booleans()) for _ in range(n)]),
            vortex_sense=np.array([[draw(st.sampled_from([-1, 0, 1])) for _ in range(obs.count)]
                                   for _ in range(n)], dtype=np.int8).reshape(n, obs.count),
            phase_integral_rad_s=np.array([draw(st.floats(-0.003, 0.003)) for _ in range(n)]),
            valid_prev=np.array([draw(st.booleans()) for _ in range(n)]),
            radius_m=np.array([draw(st.floats(270.0, 330.0)) for _ in range(n)]),
            feedforward_rad_s=np.array([draw(st.floats(-0.2, 0.2)) for _ in range(n)]),
            **safety_memory(draw, n, inputs.t_s))
    return params, obs, state, inputs


def safety_memory(draw: Any, n: int, t_s: float) -> dict[str, Any]:
    """The filter's state: none yet, or latched sides and check times (due or not, in the
    future: a restarted clock)."""
    if not draw(st.booleans()):
        return {}
    side = np.array([draw(st.sampled_from([-1, 0, 0, 1])) for _ in range(n)], dtype=np.int8)
    checked = np.array([t_s - draw(st.sampled_from([math.inf, 0.0, 0.05, 0.1, 0.24, 0.25, 0.3,
                                                    5.0, -1.0])) for _ in range(n)])
    return {"safety_side": None if draw(st.integers(0, 5)) == 0 else side,
            "safety_checked_s": None if draw(st.integers(0, 5)) == 0 else checked}


@st.composite
def safety_scene(draw: Any) -> tuple[GuidanceParams, ObstacleSet, GuidanceState,
                                     GuidanceInputs]:
    """Obstacles within a few hundred metres of the vehicles, vehicles flying at them or past
    them, the filter's memory drawn (latched sides, check times)."""
    params = draw(st.sampled_from(SAFETY_CHOICES))
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 4))
    centre = np.array([draw(st.floats(-300.0, 300.0)), draw(st.floats(-300.0, 300.0))])
    obstacles = []
    for j in range(m):
        kind = draw(st.sampled_from(["circle", "wall", "polygon", "triangle"]))
        cx, cy = centre + np.array([draw(st.floats(-250.0, 250.0)),
                                    draw(st.floats(-250.0, 250.0))])
        vel = draw(st.sampled_from([(0.0, 0.0), (0.0, 5.0), (-3.0, 2.0), (12.0, -6.0)]))
        size = draw(st.floats(10.0, 150.0))
        name = f"o{j}"
        if kind == "circle":
            ob = Obstacle(name, "circle", ((cx, cy),), radius_m=size, velocity_m_s=vel)
        elif kind == "wall":
            a = draw(st.floats(0.0, math.pi))
            ob = Obstacle(name, "wall", ((cx, cy), (cx + size * math.cos(a),
                                                    cy + size * math.sin(a))), velocity_m_s=vel)
        elif kind == "triangle":
            ob = Obstacle(name, "polygon", ((cx, cy), (cx + size, cy), (cx, cy + size)),
                          velocity_m_s=vel)
        else:
            h = size / 2
            ob = Obstacle(name, "polygon", ((cx - h, cy - h), (cx + h, cy - h),
                                            (cx + h, cy + h), (cx - h, cy + h)),
                          velocity_m_s=vel)
        obstacles.append(ob)
    obs = ObstacleSet.compile(obstacles)
    t_s = draw(st.floats(0.0, 60.0))
    pos = np.empty((n, 2))
    psi = np.empty(n)
    for i in range(n):
        # Somewhere around an obstacle (at its position at t_s), heading roughly at it or not.
        o = obstacles[draw(st.integers(0, m - 1))]
        here = np.array(o.points_m[0]) + t_s * np.array(o.velocity_m_s)
        dist = draw(st.floats(60.0, 700.0))
        bearing = draw(st.floats(-math.pi, math.pi))
        pos[i] = here + dist * np.array([math.cos(bearing), math.sin(bearing)])
        psi[i] = math.remainder(bearing + math.pi + draw(st.floats(-1.2, 1.2)), 2 * math.pi)
    speed = draw(st.floats(12.0, 30.0))
    vel_xy = speed * np.column_stack([np.cos(psi), np.sin(psi)])
    wind = np.array([draw(st.floats(-8.0, 8.0)), draw(st.floats(-8.0, 8.0))])
    live = np.array([draw(st.integers(0, 7)) > 0 for _ in range(n)])
    target = centre + np.array([draw(st.floats(-600.0, 600.0)), draw(st.floats(-600.0, 600.0))])
    inputs = GuidanceInputs(
        t_s=t_s, position_m=pos, ground_velocity_m_s=vel_xy, heading_rad=psi,
        altitude_m=np.full(n, 100.0), altitude_target_m=np.full(n, 100.0),
        dt_s=np.full(n, draw(st.sampled_from([0.0, 0.05]))), live=live,
        target_position_m=target, target_velocity_m_s=(0.0, draw(st.floats(-10.0, 10.0))),
        wind_m_s=wind)
    state = replace(GuidanceState.initial(n, obs.count), **safety_memory(draw, n, t_s))
    return params, obs, state, inputs


def _diff(name: str, a: Any, b: Any) -> float:
    if a is None or b is None:
        return 0.0 if a is None and b is None else math.inf
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    if x.shape != y.shape:
        return math.inf
    if x.size == 0:
        return 0.0
    with np.errstate(invalid="ignore"):  # (equal infinities: a check time never set)
        d = np.where(x == y, 0.0, np.abs(x - y))
    if name in ANGLE_FIELDS:
        d = np.abs(np.arctan2(np.sin(x - y), np.cos(x - y)))
    scale = np.maximum(np.abs(x), 1.0)
    return float(np.max(d / scale))


def mismatches(ref: Any, fast: Any) -> dict[str, float]:
    out = {}
    for f in fields(ref):
        d = _diff(f.name, getattr(ref, f.name), getattr(fast, f.name))
        if not d <= TOL:
            out[f.name] = d
    return out


def assert_valid(params: GuidanceParams, cmds: Any) -> None:
    for f in fields(cmds):
        v = np.asarray(getattr(cmds, f.name), dtype=float)
        assert np.all(np.isfinite(v)), f.name
    assert np.all(cmds.airspeed_m_s >= params.airspeed_min_m_s - 1e-12)
    assert np.all(cmds.airspeed_m_s <= params.airspeed_max_m_s + 1e-12)
    assert np.all(np.abs(cmds.turn_rate_rad_s) <= params.turn_rate_max_rad_s + 1e-12)
    assert np.all(np.abs(cmds.climb_rate_m_s) <= params.climb_rate_max_m_s + 1e-12)
    bad = ~cmds.valid
    assert np.all(cmds.turn_rate_rad_s[bad] == 0.0)
    assert np.all(cmds.ground_velocity_m_s[bad] == 0.0)


def _perturbed(inputs: GuidanceInputs, rng: np.random.Generator) -> GuidanceInputs:
    def jig(a: Any) -> Any:
        x = np.array(a, dtype=float)
        scale = np.where(np.isfinite(x), np.maximum(np.abs(x), 1.0), 0.0)
        return x + TOL * scale * rng.uniform(-1.0, 1.0, x.shape)

    return replace(inputs, t_s=float(jig(inputs.t_s)), position_m=jig(inputs.position_m),
                   ground_velocity_m_s=jig(inputs.ground_velocity_m_s),
                   heading_rad=jig(inputs.heading_rad), dt_s=jig(inputs.dt_s),
                   target_position_m=jig(inputs.target_position_m),
                   target_velocity_m_s=jig(inputs.target_velocity_m_s),
                   wind_m_s=jig(inputs.wind_m_s))


def near_threshold(params: GuidanceParams, obs: ObstacleSet, state: GuidanceState,
                   inputs: GuidanceInputs, ref: Any) -> bool:
    """Whether the reference itself jumps when the inputs move by 1e-9 (see the docstring)."""
    rng = np.random.default_rng(0)
    for _ in range(12):
        other, _ = guidance_step(params, obs, state, _perturbed(inputs, rng))
        if any(d > 1e-6 for d in mismatches(ref, other).values()):
            return True
    return False


NEAR_THRESHOLD_SEEN: list[int] = []


def check_step(params: GuidanceParams, obs: ObstacleSet, state: GuidanceState,
               inputs: GuidanceInputs) -> tuple[GuidanceState, GuidanceState]:
    _, ref_state, fast_state = check_step_commands(params, obs, state, inputs)
    return ref_state, fast_state


def check_step_commands(params: GuidanceParams, obs: ObstacleSet, state: GuidanceState,
                        inputs: GuidanceInputs) -> tuple[Any, GuidanceState, GuidanceState]:
    """check_step, also returning the reference's commands."""
    assert gf.backend_for(params) == "numba"
    ref_cmds, ref_state = guidance_step(params, obs, state, inputs)
    fast_cmds, fast_state = gf.guidance_step(params, obs, state, inputs)
    bad = {**mismatches(ref_cmds, fast_cmds),
           **{f"state.{k}": v for k, v in mismatches(ref_state, fast_state).items()}}
    if bad:
        assert near_threshold(params, obs, state, inputs, ref_cmds), bad
        NEAR_THRESHOLD_SEEN.append(1)
        assert_valid(params, ref_cmds)
        assert_valid(params, fast_cmds)
    return ref_cmds, ref_state, fast_state


def _run(data: tuple[GuidanceParams, ObstacleSet, GuidanceState, GuidanceInputs]) -> None:
    params, obs, state, inputs = data
    ref_state, _ = check_step(params, obs, state, inputs)
    # A second step from the reference's state: the memory paths (vortex latch, pi, ff).
    moved = replace(inputs, t_s=inputs.t_s + 0.05,
                    position_m=inputs.position_m + 0.05 * inputs.ground_velocity_m_s)
    check_step(params, obs, ref_state, moved)


SAFETY_STEPS = 6
"""Steps in a row of a safety scene (0.05 s apart: the 0.25 s check period comes due)."""
SAFETY_SEEN: dict[str, int] = {"override": 0, "latched": 0, "not_due": 0, "avoidance": 0}


def _run_safety(data: tuple[GuidanceParams, ObstacleSet, GuidanceState, GuidanceInputs]
                ) -> None:
    params, obs, state, inputs = data
    dt = 0.05
    for _ in range(SAFETY_STEPS):
        ref_cmds, ref_state, _ = check_step_commands(params, obs, state, inputs)
        # What the multi-step paths went through (the report of the last run, not asserted).
        SAFETY_SEEN["override"] += int(ref_cmds.safety_override.any())
        SAFETY_SEEN["latched"] += int(state.safety_side is not None
                                      and bool(state.safety_side.any()))
        SAFETY_SEEN["avoidance"] += int(bool(np.any(ref_cmds.infeasible_reason & 4)))
        assert ref_state.safety_checked_s is not None
        SAFETY_SEEN["not_due"] += int(bool(np.any(
            ref_cmds.valid & (ref_state.safety_checked_s != inputs.t_s))))
        # Fly the commands for dt (the kinematics of sim.world, without their limits).
        psi = inputs.heading_rad + ref_cmds.turn_rate_rad_s * dt
        air = ref_cmds.airspeed_m_s[:, None] * np.column_stack([np.cos(psi), np.sin(psi)])
        vel = air + np.asarray(inputs.wind_m_s)
        inputs = replace(inputs, t_s=inputs.t_s + dt, position_m=inputs.position_m + vel * dt,
                         ground_velocity_m_s=vel, heading_rad=psi, dt_s=np.full(psi.shape, dt))
        state = ref_state


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(safety_scene())
def test_backends_agree_safety_filter(data: tuple[GuidanceParams, ObstacleSet, GuidanceState,
                                                  GuidanceInputs]) -> None:
    _run_safety(data)


@pytest.mark.slow
@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(safety_scene())
def test_backends_agree_safety_filter_many(data: tuple[GuidanceParams, ObstacleSet,
                                                       GuidanceState, GuidanceInputs]) -> None:
    _run_safety(data)


def test_safety_filter_state_round_trip() -> None:
    """The filter's state: None in, arrays out (as the reference returns them); a latched
    vehicle is checked at every step, an unlatched one once per check period; off: None."""
    params = PRESETS["phase-pi"]
    obs = ObstacleSet.compile([Obstacle("c", "circle", ((0.0, 0.0),), radius_m=100.0)])
    n = 3
    inputs = GuidanceInputs(
        t_s=10.0, position_m=np.array([[-400.0, 0.0], [-400.0, 40.0], [3000.0, 3000.0]]),
        ground_velocity_m_s=np.array([[25.0, 0.0], [25.0, 0.0], [0.0, 25.0]]),
        heading_rad=np.array([0.0, 0.0, math.pi / 2]), altitude_m=np.full(n, 100.0),
        altitude_target_m=np.full(n, 100.0), dt_s=np.full(n, 0.05),
        live=np.array([True, True, False]), target_position_m=(-2000.0, 0.0),
        target_velocity_m_s=(0.0, 0.0), wind_m_s=(0.0, 0.0))
    state = GuidanceState.initial(n, obs.count)
    assert state.safety_side is None and state.safety_checked_s is None
    ref_state, fast_state = check_step(params, obs, state, inputs)
    assert fast_state.safety_side is not None and fast_state.safety_checked_s is not None
    assert fast_state.safety_side.dtype == np.int8
    assert np.array_equal(fast_state.safety_side, ref_state.safety_side)
    assert np.array_equal(fast_state.safety_checked_s, ref_state.safety_checked_s)
    assert fast_state.safety_checked_s[2] == -np.inf  # not live: never checked
    later = replace(inputs, t_s=10.1)
    latched = replace(ref_state, safety_side=np.array([1, 0, 0], dtype=np.int8))
    _, fast2 = check_step(params, obs, latched, later)
    assert fast2.safety_checked_s is not None
    assert list(fast2.safety_checked_s[:2]) == [10.1, 10.0]  # latched: due; unlatched: not
    off = params.with_changes(safety_filter=False)
    _, fast_off = check_step(off, obs, latched, later)
    assert fast_off.safety_side is None and fast_off.safety_checked_s is None


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scene())
def test_backends_agree(data: tuple[GuidanceParams, ObstacleSet, GuidanceState,
                                    GuidanceInputs]) -> None:
    _run(data)


@pytest.mark.slow
@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scene())
def test_backends_agree_many(data: tuple[GuidanceParams, ObstacleSet, GuidanceState,
                                         GuidanceInputs]) -> None:
    _run(data)


@pytest.mark.parametrize("params", [PAPER.with_changes(vortex_gain=0.3), PRESETS["phase-pi"]],
                         ids=["paper-vortex", "phase-pi"])
def test_parallel_variant_agrees(params: GuidanceParams) -> None:
    rng = np.random.default_rng(7)
    n = 300
    obs = ObstacleSet.compile([Obstacle(f"c{j}", "circle", ((float(x), float(y)),),
                                        radius_m=50.0)
                               for j, (x, y) in enumerate(rng.uniform(-2000, 2000, (20, 2)))])
    psi = rng.uniform(-math.pi, math.pi, n)
    inputs = GuidanceInputs(
        t_s=3.0, position_m=rng.uniform(-2000, 2000, (n, 2)),
        ground_velocity_m_s=20 * np.column_stack([np.cos(psi), np.sin(psi)]),
        heading_rad=psi, altitude_m=np.full(n, 100.0), altitude_target_m=np.full(n, 100.0),
        dt_s=np.full(n, 0.05), live=np.ones(n, dtype=bool), target_position_m=(0.0, 0.0),
        target_velocity_m_s=(0.0, 5.0), wind_m_s=(1.0, 0.0))
    state = GuidanceState.initial(n, obs.count)
    ref, ref_state = guidance_step(params, obs, state, inputs)
    for par in (False, True):
        fast, fast_state = gf.guidance_step(params, obs, state, inputs, parallel=par)
        assert not mismatches(ref, fast)
        assert not mismatches(ref_state, fast_state)


def test_fallbacks_and_switch(monkeypatch: pytest.MonkeyPatch) -> None:
    assert gf.backend_for(PRESETS["phase-pi"]) == "numba"  # the safety filter is compiled
    assert gf.unsupported_reason(PRESETS["companion-20hz"]) is None
    assert gf.unsupported_reason(PAPER.with_changes(formulation="B")) == "formulation B"
    assert gf.backend_for(PRESETS["phase-pi"].with_changes(formulation="B")) == "numpy"
    assert gf.backend_for(PAPER) == "numba"
    monkeypatch.setenv(gf.BACKEND_ENV, "numpy")
    assert gf.backend_for(PAPER) == "numpy"


PAPER_YAML = Path(__file__).resolve().parent.parent / "configs" / "paper.yaml"


def _short_paper(duration_s: float) -> Any:
    scn = load_scenario(PAPER_YAML)
    return replace(scn, duration_s=duration_s)


def _paper_phase_pi(duration_s: float) -> Any:
    """configs/paper.yaml with ``guidance: {preset: phase-pi}`` (the default preset: the
    safety filter on)."""
    data = load_scenario_mapping(PAPER_YAML)
    data["guidance"] = {"preset": "phase-pi"}
    data["duration_s"] = duration_s
    return scenario_from_mapping(data, str(PAPER_YAML))


def _compare_runs(scn: Any) -> None:
    fast = simulate(scn, backend="numba")
    ref = simulate(scn, backend="numpy")
    for col in ("x_m", "y_m", "h_m", "psi_rad", "airspeed_m_s", "turn_rate_rad_s"):
        a = np.asarray(getattr(fast.trajectory, col), dtype=float)
        b = np.asarray(getattr(ref.trajectory, col), dtype=float)
        assert np.max(np.abs(a - b)) < 1e-6, col
    assert fast.guidance_report() == ref.guidance_report()
    ma = compute_metrics(fast.trajectory, scn.resolved(fast.start_headings_rad))
    mb = compute_metrics(ref.trajectory, scn.resolved(ref.start_headings_rad))

    def flat(x: Any, prefix: str = "") -> dict[str, Any]:
        if isinstance(x, dict):
            out: dict[str, Any] = {}
            for k, v in x.items():
                out.update(flat(v, f"{prefix}.{k}"))
            return out
        if isinstance(x, (list, tuple)):
            out = {}
            for i, v in enumerate(x):
                out.update(flat(v, f"{prefix}[{i}]"))
            return out
        return {prefix: x}

    fa, fb = flat(ma), flat(mb)
    assert fa.keys() == fb.keys()
    for k in fa:
        if isinstance(fa[k], float) and isinstance(fb[k], float):
            assert fa[k] == pytest.approx(fb[k], abs=1e-6, rel=1e-6), k
        else:
            assert fa[k] == fb[k], k


def test_simulate_matches_reference_short() -> None:
    _compare_runs(_short_paper(40.0))


@pytest.mark.slow
def test_simulate_matches_reference_paper() -> None:
    _compare_runs(_short_paper(500.0))


def test_simulate_phase_pi_compiled_short() -> None:
    scn = _paper_phase_pi(20.0)
    assert scn.guidance.safety_filter
    assert gf.backend_for(scn.guidance) == "numba"
    _compare_runs(scn)


@pytest.mark.slow
def test_simulate_phase_pi_compiled_paper() -> None:
    _compare_runs(_paper_phase_pi(500.0))


def test_near_threshold_probe_finds_the_emergency_boundary() -> None:
    """The probe of the near-threshold rule: a vehicle exactly on an inflated boundary
    (clearance 0: emergency, heading along the normal) leaves the emergency when moved 1e-9
    outwards, so the reference jumps and the probe says so; 100 m outside it does not. (The
    window's outer edge is no such threshold: the cosine window is flat there, so a 1e-9 move
    gives a weight that rounds to 0.)"""
    params = PAPER
    obs = ObstacleSet.compile([Obstacle("c", "circle", ((0.0, 0.0),), radius_m=100.0)])
    edge = 100.0 + params.inflation_margin_m

    def at(x_m: float) -> tuple[GuidanceState, GuidanceInputs]:
        state = GuidanceState(heading_demand_rad=np.array([1.0]),
                              has_heading_demand=np.array([True]),
                              vortex_sense=np.zeros((1, 1), dtype=np.int8))
        inputs = GuidanceInputs(
            t_s=0.0, position_m=np.array([[x_m, 0.0]]),
            ground_velocity_m_s=np.array([[0.0, 20.0]]), heading_rad=np.array([math.pi / 2]),
            altitude_m=np.array([100.0]), altitude_target_m=np.array([100.0]),
            dt_s=np.array([0.02]), live=np.array([True]), target_position_m=(-1000.0, 0.0),
            target_velocity_m_s=(0.0, 0.0), wind_m_s=(0.0, 0.0))
        return state, inputs

    state, inputs = at(edge)
    ref, _ = guidance_step(params, obs, state, inputs)
    assert ref.emergency[0]
    assert near_threshold(params, obs, state, inputs, ref)
    check_step(params, obs, state, inputs)
    state, inputs = at(edge + 100.0)
    ref, _ = guidance_step(params, obs, state, inputs)
    assert not near_threshold(params, obs, state, inputs, ref)
    check_step(params, obs, state, inputs)


@pytest.mark.parametrize("n", [40, 120])
def test_a_fleet_past_the_in_place_sort_agrees(n: int) -> None:
    """The kernel sorts up to 32 phases in place and hands larger fleets to numpy's argsort:
    both paths give the reference's phase errors and commands (ring law, PI, three steps)."""
    rng = np.random.default_rng(n)
    obs = ObstacleSet.compile([Obstacle("c", "circle", ((200.0, 0.0),), radius_m=60.0)])
    angle = rng.uniform(-math.pi, math.pi, n)
    radius = rng.uniform(250.0, 450.0, n)
    psi = rng.uniform(-math.pi, math.pi, n)
    inputs = GuidanceInputs(
        t_s=0.0, position_m=np.column_stack([radius * np.cos(angle), radius * np.sin(angle)]),
        ground_velocity_m_s=20.0 * np.column_stack([np.cos(psi), np.sin(psi)]),
        heading_rad=psi, altitude_m=np.full(n, 100.0), altitude_target_m=np.full(n, 100.0),
        dt_s=np.full(n, 0.05), live=rng.uniform(size=n) > 0.1, target_position_m=(0.0, 0.0),
        target_velocity_m_s=(0.0, 3.0), wind_m_s=(1.0, -2.0))
    for params in (PAPER, PRESETS["phase-pi"]):
        state = GuidanceState.initial(n, obs.count)
        for step in range(3):
            ref_cmds, state, _ = check_step_commands(
                params, obs, state, replace(inputs, t_s=0.05 * step))
            assert np.count_nonzero(ref_cmds.valid) > 32  # the argsort path
