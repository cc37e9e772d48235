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
    """The kernel's six obstacle arrays (per obstacle: complex centre and velocity, float
    radii, bool shape flags, int segment ranges; per segment: complex and float rows), cached
    per set and margin."""
    key = (id(obs), margin_m)
    hit = _obstacle_cache.get(key)
    if hit is not None and hit[0] is obs:
        return hit[1]

    def rows(dtype: Any, *columns: Any) -> Any:
        m = len(columns[0])
        out = np.empty((len(columns), m), dtype=dtype)
        for i, c in enumerate(columns):
            out[i] = c
        return out

    c128, f64 = np.complex128, np.float64
    packed = (
        rows(c128, obs.center0, obs.velocity),
        rows(f64, obs.bound_radius_m, obs.equivalent_radius_m, obs.circle_radius_m),
        rows(np.bool_, obs.is_circle, obs.closed),
        rows(np.int64, obs.seg_start, obs.seg_count),
        rows(c128, obs.seg_a0, obs.seg_b0, obs.seg_ab, obs.seg_rotation,
             obs.source_coefficient(margin_m), obs.seg_away),
        rows(f64, obs.seg_inv_len2, obs.seg_length_m),
    )
    if len(_obstacle_cache) > 64:
        _obstacle_cache.clear()
    _obstacle_cache[key] = (obs, packed)
    return packed


class Stepper:
    """The compiled step for one fleet size, parameters and obstacle set, with its buffers
    allocated once: the fast path for a loop that calls the step from Python (a simulator of
    its own, a sweep). ``guidance_step`` is the same kernel behind the reference's dataclasses.

    Write the vehicles' inputs into ``vehicles`` (rows ``V_X, V_Y, V_VX, V_VY, V_PSI, V_H,
    V_HT`` (altitude target), ``V_DT`` of ``companion.guidance_fast``; one column per vehicle)
    and ``live``, then call ``step``. Its outputs are rows of ``commands_f`` (``O_*``: heading,
    airspeed, turn and climb rate, ...), ``commands_b`` (``B_*``) and ``commands_i`` (``N_*``),
    valid until the next ``step`` (two buffer sets, swapped: a step reads the last one's
    outputs as its state). ``reset()`` forgets the state (as ``GuidanceState.initial``)."""

    def __init__(self, params: GuidanceParams, obstacles: ObstacleSet, n: int, *,
                 parallel: bool = False) -> None:
        reason = unsupported_reason(params)
        if not available() or reason is not None:
            raise ValueError(f"the compiled step cannot run these parameters "
                             f"({reason or 'numba missing or UAV_GUIDANCE_BACKEND=numpy'})")
        k = _load()
        self.params = params
        self._prm, self._iprm = pack_params(params)
        self._obs = pack_obstacles(obstacles, params.inflation_margin_m)
        self._kernel = k.guidance_kernel_parallel if parallel else k.guidance_kernel
        self.vehicles = np.zeros((k.V_COUNT, n))
        self.live = np.ones(n, dtype=np.bool_)
        self._scal = np.zeros(k.S_COUNT)
        m = self._obs[0].shape[1]
        self._bufs = [k.new_buffers(n, m), k.new_buffers(n, m)]
        self._has_prev = False
        self.commands_f, self.commands_b, self.commands_i, self.vortex = self._bufs[0]

    def reset(self) -> None:
        self._has_prev = False

    def step(self, t_s: float, target_position_m: tuple[float, float],
             target_velocity_m_s: tuple[float, float], wind_m_s: tuple[float, float]) -> None:
        scal = self._scal
        scal[0] = t_s
        scal[1], scal[2] = target_position_m
        scal[3], scal[4] = target_velocity_m_s
        scal[5], scal[6] = wind_m_s
        prev, out = self._bufs
        self._kernel(self._prm, self._iprm, scal, self.vehicles, self.live, *prev,
                     self._has_prev, *self._obs, *out)
        self._bufs = [out, prev]
        self._has_prev = True
        self.commands_f, self.commands_b, self.commands_i, self.vortex = out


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
    m = obs[0].shape[1]
    if parallel is None:
        # (obstacles + segments: an upper bound of the element count, without its numpy call)
        parallel = (PARALLEL_MIN_PAIRS is not None
                    and n * max(m + obs[4].shape[1], 1) >= PARALLEL_MIN_PAIRS)
    tp, tv, wd = inputs.target_position_m, inputs.target_velocity_m_s, inputs.wind_m_s
    scal = np.array([inputs.t_s, tp[0], tp[1], tv[0], tv[1], wd[0], wd[1]], dtype=np.float64)
    vin = np.empty((k.V_COUNT, n))
    vin[k.V_X:k.V_VX] = inputs.position_m.T
    vin[k.V_VX:k.V_PSI] = inputs.ground_velocity_m_s.T
    vin[k.V_PSI] = inputs.heading_rad
    vin[k.V_H] = inputs.altitude_m
    vin[k.V_HT] = inputs.altitude_target_m
    vin[k.V_DT] = inputs.dt_s
    # The state as the previous step's outputs would hold it.
    prev_f = np.zeros((k.O_COUNT, n))
    prev_f[k.O_HD_NEXT] = state.heading_demand_rad
    has_prev = state.valid_prev is not None
    if state.phase_integral_rad_s is not None:
        prev_f[k.O_XI_NEXT] = state.phase_integral_rad_s
    if state.radius_m is not None:
        prev_f[k.O_RAD_NEXT] = state.radius_m
    if state.feedforward_rad_s is not None:
        prev_f[k.O_FF_NEXT] = state.feedforward_rad_s
    prev_f[k.O_CHK_NEXT] = (-np.inf if state.safety_checked_s is None
                            else state.safety_checked_s)
    prev_b = np.zeros((k.B_COUNT, n), dtype=np.bool_)
    prev_b[k.B_HAS_NEXT] = state.has_heading_demand
    if state.valid_prev is not None:
        prev_b[k.B_VALID] = state.valid_prev
    prev_i = np.zeros((k.N_COUNT, n), dtype=np.int64)
    if state.safety_side is not None:
        prev_i[k.N_SIDE_NEXT] = state.safety_side
    vortex_in = np.ascontiguousarray(state.vortex_sense, dtype=np.int8)
    out_f = np.empty((k.O_COUNT, n))
    out_b = np.empty((k.B_COUNT, n), dtype=np.bool_)
    out_i = np.empty((k.N_COUNT, n), dtype=np.int64)
    vortex_out = np.empty((n, m), dtype=np.int8)
    kernel = k.guidance_kernel_parallel if parallel else k.guidance_kernel
    kernel(prm, iprm, scal, vin, np.ascontiguousarray(inputs.live, dtype=np.bool_), prev_f,
           prev_b, prev_i, vortex_in, has_prev, *obs, out_f, out_b, out_i, vortex_out)
    (psi_d, u1, u2, u3, _gvx, _gvy, r, theta, e, v_i, field_speed, hd_next, xi_next,
     radius_next, ff_next, checked_next) = out_f[:k.O_PUBLIC]
    valid, emergency, stagnation, guard, has_next, override = out_b[:k.B_PUBLIC]
    active, reason, side_next = out_i[:k.N_PUBLIC]
    commands = ref.GuidanceCommands(
        valid=valid, heading_rad=psi_d, airspeed_m_s=u1, turn_rate_rad_s=u2,
        climb_rate_m_s=u3, ground_velocity_m_s=out_f[k.O_GVX:k.O_R].T, range_m=r,
        phase_rad=theta, phase_error_rad=e, speed_demand_m_s=v_i, emergency=emergency,
        stagnation=stagnation, target_guard=guard,
        obstacles_active=active.astype(np.intp, copy=False),
        safety_override=override, infeasible=reason != 0,
        infeasible_reason=reason.astype(np.int8), field_speed_m_s=field_speed)
    use_pi = params.phase_controller == "pi"
    new_state = ref.GuidanceState(
        heading_demand_rad=hd_next, has_heading_demand=has_next, vortex_sense=vortex_out,
        phase_integral_rad_s=xi_next if use_pi else None,
        valid_prev=valid.copy() if use_pi else None,
        radius_m=radius_next if use_pi else None,
        feedforward_rad_s=ff_next if (use_pi and params.feedforward) else None,
        safety_side=side_next.astype(np.int8) if params.safety_filter else None,
        safety_checked_s=checked_next if params.safety_filter else None)
    return commands, new_state


def warm_up(*, parallel: bool = True) -> bool:
    """Compile (or load from numba's cache) every kernel variant with a tiny scene, so that
    no compile happens later inside a control loop. Returns whether the backend is in use.
    ``parallel=False`` leaves the prange variant alone (it starts numba's thread pool, which a
    process about to fork should not have)."""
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
        for par in ((False, True) if parallel else (False,)):
            guidance_step(params, obs, ref.GuidanceState.initial(n, obs.count), inputs,
                          parallel=par)
    return True


__all__ = ["BACKEND_ENV", "Stepper", "available", "backend_for", "guidance_step",
           "pack_obstacles", "pack_params", "unsupported_reason", "warm_up"]
