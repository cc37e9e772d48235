"""The compiled (numba) backend of the guidance step, selected automatically (issue 18).

``guidance_step`` here has the signature and results of companion.guidance.guidance_step (the
numpy reference, which stays the specification): it runs the numba kernel of ``_kernels``
when numba is installed and the parameters are supported, and the reference otherwise.

The kernel includes the safety filter (``safety_filter=True``: the companion-20hz and
phase-pi presets). Falls back to the numpy reference (same commands, reference speed) for:
formulation B, an empty fleet; and everywhere when numba is missing or
``UAV_GUIDANCE_BACKEND=numpy`` is set.

The kernels are compiled with ``cache=True``: the first call of a fresh install compiles them
(tens of seconds) and stores them in numba's cache, so ``warm_up()`` belongs in start-up,
never in a control loop.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from companion.guidance import step as ref
from companion.guidance.obstacles import Obstacle, ObstacleSet
from companion.guidance.params import PAPER, PHASE_PI, GuidanceParams

BACKEND_ENV = "UAV_GUIDANCE_BACKEND"
"""Set to "numpy" to force the reference implementation everywhere."""

PARALLEL_MIN_PAIRS: int | None = None
"""(vehicles x obstacle elements) from which the kernel runs its vehicles in parallel by
default; None = never. Measured on the 2-core VM (docs/benchmarks.md, issue 18) the prange
variant lost to the serial one at every size (packed (1000, 200): 50 ms on 2 cores, 34 ms on
one), so it is opt-in: ``guidance_step(..., parallel=True)``."""

_K: Any = None
_import_error: str | None = None


def _load() -> Any:
    global _K, _import_error  # noqa: PLW0603 (a lazy import: numba is optional)
    if _K is None and _import_error is None:
        try:
            from companion.guidance_fast import _kernels as k  # noqa: PLC0415
            _K = k
        except ImportError as exc:  # numba not installed
            _import_error = str(exc)
    return _K


_env_seen: tuple[str | None, bool] | None = None


def available() -> bool:
    """Whether the compiled backend can run (numba importable, not forced off)."""
    global _env_seen  # noqa: PLW0603 (the answer for the environment last seen)
    value = os.environ.get(BACKEND_ENV)
    if _env_seen is None or _env_seen[0] != value:
        forced_off = (value or "").lower() == "numpy"
        _env_seen = (value, not forced_off and _load() is not None)
    return _env_seen[1]


def unsupported_reason(params: GuidanceParams) -> str | None:
    """Why these parameters run on the numpy reference (None: the kernel supports them)."""
    if params.formulation != "A":
        return "formulation B"
    return None


def backend_for(params: GuidanceParams) -> str:
    """"numba" or "numpy": what ``guidance_step`` runs for these parameters."""
    return "numba" if available() and unsupported_reason(params) is None else "numpy"


_param_cache: dict[int, tuple[GuidanceParams, Any, Any]] = {}
_obstacle_cache: dict[tuple[int, float], tuple[ObstacleSet, tuple[Any, ...]]] = {}


def pack_params(params: GuidanceParams) -> tuple[Any, Any]:
    """The kernel's (float, int) parameter arrays (cached per params object)."""
    hit = _param_cache.get(id(params))
    if hit is not None and hit[0] is params:
        return hit[1], hit[2]
    k = _load()
    prm = np.zeros(k.P_COUNT)
    sep = params.separation
    values = {
        k.P_RD: params.standoff_radius_m, k.P_LAM: float(params.orbit_sense),
        k.P_V0: params.field_speed_m_s, k.P_VMIN: params.airspeed_min_m_s,
        k.P_VMAX: params.airspeed_max_m_s, k.P_WMAX: params.turn_rate_max_rad_s,
        k.P_CLIMB: params.climb_rate_max_m_s, k.P_KPSI: params.heading_gain_1_s,
        k.P_KH: params.altitude_gain_1_s, k.P_KV: params.phase_gain_1_s,
        k.P_SPACING: (math.nan if params.phase_spacing_rad is None
                      else params.phase_spacing_rad),
        k.P_GUARD: params.target_guard_radius_m, k.P_STAG: params.stagnation_ratio,
        k.P_Q: params.source_strength_m_s, k.P_SAFE_GAIN: params.safe_source_gain,
        k.P_MARGIN: params.inflation_margin_m, k.P_WON: params.window_on_m,
        k.P_WOFF: params.window_off_m, k.P_KG: params.vortex_gain,
        k.P_SEP_R: sep.radius_m, k.P_SEP_S: sep.strength_m_s, k.P_SEP_ON: sep.window_on_m,
        k.P_SEP_OFF: sep.window_off_m, k.P_KI: params.phase_integral_gain_1_s2,
        k.P_XIMAX: params.phase_integral_max_rad_s, k.P_EZONE: params.phase_integral_zone_rad,
        k.P_RZONE: params.phase_integral_range_zone_m, k.P_UMAX: params.phase_rate_max_rad_s,
        k.P_GAP: params.phase_reset_gap_s, k.P_SMARGIN: params.speed_margin_m_s,
        k.P_RMAX: params.radius_assist_max_m, k.P_ROFF: params.radius_assist_phase_off_rad,
        k.P_RON: params.radius_assist_phase_on_rad, k.P_RRATE: params.radius_assist_rate_m_s,
        k.P_SF_HORIZON: params.safety_horizon_s, k.P_SF_STRAIGHT: params.safety_straight_s,
        k.P_SF_SAMPLE: params.safety_sample_s, k.P_SF_REACTION: params.safety_reaction_s,
        k.P_SF_BUFFER: params.safety_buffer_m, k.P_SF_RELEASE: params.safety_release_m,
        k.P_SF_PERIOD: params.safety_check_period_s,
    }
    for idx, v in values.items():
        prm[idx] = v
    iprm = np.zeros(k.I_COUNT, dtype=np.int64)
    iprm[k.I_LAW] = {"auto": 0, "ring": 1, "chain": 2}[params.phase_law]
    iprm[k.I_PI] = int(params.phase_controller == "pi")
    iprm[k.I_SAFE] = int(params.source_mode == "safe")
    iprm[k.I_FF] = int(params.feedforward)
    iprm[k.I_SEP] = int(sep.enabled)
    iprm[k.I_ADAPT] = int(params.orbit_speed_adapt)
    iprm[k.I_SF] = int(params.safety_filter)
    if len(_param_cache) > 64:
        _param_cache.clear()
    _param_cache[id(params)] = (params, prm, iprm)
    return prm, iprm


def pack_obstacles(obs: ObstacleSet, margin_m: float) -> tuple[Any, ...]:
    """The kernel's obstacle arrays, in its argument order (cached per set and margin)."""
    key = (id(obs), margin_m)
    hit = _obstacle_cache.get(key)
    if hit is not None and hit[0] is obs:
        return hit[1]
    c128, f64 = np.complex128, np.float64
    packed = (
        np.ascontiguousarray(obs.center0, dtype=c128),
        np.ascontiguousarray(obs.velocity, dtype=c128),
        np.ascontiguousarray(obs.bound_radius_m, dtype=f64),
        np.ascontiguousarray(obs.equivalent_radius_m, dtype=f64),
        np.ascontiguousarray(obs.is_circle, dtype=np.bool_),
        np.ascontiguousarray(obs.circle_radius_m, dtype=f64),
        np.ascontiguousarray(obs.closed, dtype=np.bool_),
        np.ascontiguousarray(obs.seg_start, dtype=np.int64),
        np.ascontiguousarray(obs.seg_count, dtype=np.int64),
        np.ascontiguousarray(obs.seg_a0, dtype=c128),
        np.ascontiguousarray(obs.seg_b0, dtype=c128),
        np.ascontiguousarray(obs.seg_ab, dtype=c128),
        np.ascontiguousarray(obs.seg_inv_len2, dtype=f64),
        np.ascontiguousarray(obs.seg_length_m, dtype=f64),
        np.ascontiguousarray(obs.seg_rotation, dtype=c128),
        np.ascontiguousarray(obs.source_coefficient(margin_m), dtype=c128),
        np.ascontiguousarray(obs.seg_away, dtype=c128),
    )
    if len(_obstacle_cache) > 64:
        _obstacle_cache.clear()
    _obstacle_cache[key] = (obs, packed)
    return packed


def _f64(a: Any) -> Any:
    return np.ascontiguousarray(a, dtype=np.float64)


def guidance_step(params: GuidanceParams, obstacles: ObstacleSet, state: ref.GuidanceState,
                  inputs: ref.GuidanceInputs, *, parallel: bool | None = None
                  ) -> tuple[ref.GuidanceCommands, ref.GuidanceState]:
    """companion.guidance.guidance_step on the compiled backend when it can run these
    parameters (``backend_for``), else the reference itself. ``parallel``: run the vehicles
    on all cores (default: from ``PARALLEL_MIN_PAIRS`` vehicle-element pairs; off)."""
    n = inputs.count
    if n == 0 or backend_for(params) != "numba":
        return ref.guidance_step(params, obstacles, state, inputs)
    k = _K
    prm, iprm = pack_params(params)
    obs = pack_obstacles(obstacles, params.inflation_margin_m)
    m = obs[0].shape[0]
    if parallel is None:
        # (obstacles + segments: an upper bound of the element count, without its numpy call)
        parallel = (PARALLEL_MIN_PAIRS is not None
                    and n * max(obs[0].shape[0] + obs[9].shape[0], 1) >= PARALLEL_MIN_PAIRS)
    tp, tv, wd = inputs.target_position_m, inputs.target_velocity_m_s, inputs.wind_m_s
    target = np.array([tp[0], tp[1], tv[0], tv[1]], dtype=np.float64)
    wind = np.array([wd[0], wd[1]], dtype=np.float64)
    xi = state.phase_integral_rad_s
    valid_prev = state.valid_prev
    radius_prev = state.radius_m
    ff_prev = state.feedforward_rad_s
    side_prev = state.safety_side
    checked_prev = state.safety_checked_s
    zeros = np.zeros(n)
    valid = np.empty(n, dtype=np.bool_)
    psi_d, u1, u2, u3 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    gvel = np.empty((n, 2))
    r, theta, e, v_i = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    emergency = np.empty(n, dtype=np.bool_)
    stagnation = np.empty(n, dtype=np.bool_)
    guard = np.empty(n, dtype=np.bool_)
    active = np.empty(n, dtype=np.intp)
    reason = np.empty(n, dtype=np.int8)
    field_speed = np.empty(n)
    hd_next = np.empty(n)
    has_next = np.empty(n, dtype=np.bool_)
    vortex_next = np.empty((n, m), dtype=np.int8)
    xi_next, radius_next, ff_next = np.zeros(n), np.zeros(n), np.zeros(n)
    override = np.empty(n, dtype=np.bool_)
    side_next = np.empty(n, dtype=np.int8)
    checked_next = np.empty(n)
    kernel = k.guidance_kernel_parallel if parallel else k.guidance_kernel
    kernel(
        prm, iprm, float(inputs.t_s), target, wind, _f64(inputs.position_m),
        _f64(inputs.ground_velocity_m_s), _f64(inputs.heading_rad), _f64(inputs.altitude_m),
        _f64(inputs.altitude_target_m), _f64(inputs.dt_s),
        np.ascontiguousarray(inputs.live, dtype=np.bool_), *obs,
        _f64(state.heading_demand_rad), np.ascontiguousarray(state.has_heading_demand,
                                                             dtype=np.bool_),
        np.ascontiguousarray(state.vortex_sense, dtype=np.int8),
        zeros if xi is None else _f64(xi),
        np.ascontiguousarray(valid if valid_prev is None else valid_prev, dtype=np.bool_),
        valid_prev is not None, zeros if radius_prev is None else _f64(radius_prev),
        radius_prev is not None, zeros if ff_prev is None else _f64(ff_prev),
        ff_prev is not None,
        np.zeros(n, dtype=np.int8) if side_prev is None
        else np.ascontiguousarray(side_prev, dtype=np.int8),
        np.full(n, -np.inf) if checked_prev is None else _f64(checked_prev),
        valid, psi_d, u1, u2, u3, gvel, r, theta, e, v_i, emergency, stagnation, guard, active,
        reason, field_speed, hd_next, has_next, vortex_next, xi_next, radius_next, ff_next,
        override, side_next, checked_next)
    commands = ref.GuidanceCommands(
        valid=valid, heading_rad=psi_d, airspeed_m_s=u1, turn_rate_rad_s=u2,
        climb_rate_m_s=u3, ground_velocity_m_s=gvel, range_m=r, phase_rad=theta,
        phase_error_rad=e, speed_demand_m_s=v_i, emergency=emergency, stagnation=stagnation,
        target_guard=guard, obstacles_active=active, safety_override=override,
        infeasible=reason != 0, infeasible_reason=reason, field_speed_m_s=field_speed)
    use_pi = params.phase_controller == "pi"
    new_state = ref.GuidanceState(
        heading_demand_rad=hd_next, has_heading_demand=has_next, vortex_sense=vortex_next,
        phase_integral_rad_s=xi_next if use_pi else None,
        valid_prev=valid.copy() if use_pi else None,
        radius_m=radius_next if use_pi else None,
        feedforward_rad_s=ff_next if (use_pi and params.feedforward) else None,
        safety_side=side_next if params.safety_filter else None,
        safety_checked_s=checked_next if params.safety_filter else None)
    return commands, new_state


def warm_up() -> bool:
    """Compile (or load from numba's cache) every kernel variant with a tiny scene, so that
    no compile happens later inside a control loop. Returns whether the backend is in use."""
    if not available():
        return False

    obs = ObstacleSet.compile([Obstacle("c", "circle", ((0.0, 0.0),), radius_m=10.0),
                               Obstacle("w", "wall", ((0.0, 50.0), (50.0, 50.0)))])
    n = 2
    inputs = ref.GuidanceInputs(
        t_s=0.0, position_m=np.array([[100.0, 0.0], [0.0, 100.0]]),
        ground_velocity_m_s=np.zeros((n, 2)), heading_rad=np.zeros(n),
        altitude_m=np.zeros(n), altitude_target_m=np.zeros(n), dt_s=np.zeros(n),
        live=np.ones(n, dtype=bool), target_position_m=(0.0, 0.0),
        target_velocity_m_s=(0.0, 0.0), wind_m_s=(0.0, 0.0))
    for params in (PAPER, PHASE_PI):
        for par in (False, True):
            guidance_step(params, obs, ref.GuidanceState.initial(n, obs.count), inputs,
                          parallel=par)
    return True


__all__ = ["BACKEND_ENV", "available", "backend_for", "guidance_step", "pack_obstacles",
           "pack_params", "unsupported_reason", "warm_up"]
