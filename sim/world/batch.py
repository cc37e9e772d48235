"""Batched simulation: many runs of one scenario family flown as one fleet of runs x vehicles.

``simulate_batch(scenarios)`` returns, for each scenario, the ``SimulationResult`` that
``simulate(scenario)`` returns (the same trajectory to rounding; tests/test_sweep.py checks the
metrics to 1e-6), but pays the per-step cost of numpy's calls once per batch instead of once
per run. Runs are grouped by what cannot vary inside one guidance step (the obstacles, the
vehicle count, the time step and the guidance parameters that steer the step's branches); inside
a group the guidance parameters that enter only as numbers (``ARRAY_FIELDS``), the target, the
wind and the start states are per-run arrays.

The batched step (``_batch_step``) is the reference ``companion.guidance.step.guidance_step``
restricted to what the paper and its sweeps fly: formulation A with the "p" phase law, no safety
filter, no fleet separation, every vehicle live. It reuses the reference's building blocks
(the Lyapunov field, ``obstacles.evaluate``, the window) and keeps its arithmetic in the same
order; the per-fleet parts (phase errors, the "safe" sources' max v_i, the heading wrap of the
kinematics) are taken per run. A group outside that (another formulation, the PI phase
controller, the safety filter, separation) is flown run by run with ``simulate``.

A backend is any ``BatchBackend``: a function from a list of scenarios to their results in
order: ``numpy_backend`` (the batched reference above) and ``numba_backend`` (the compiled
loop, run by run) here; ``sim sweep --backend`` takes either or a ``module:function``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from companion.analysis.trajectory import Trajectory
from companion.guidance import GuidanceParams, ObstacleSet
from companion.guidance import lyapunov_field as lgvf
from companion.guidance.arrays import BoolArray, ComplexArray, FloatArray, Int8Array
from companion.guidance.obstacles import evaluate, window_weight
from companion.guidance.phase_keeping import TWO_PI, uses_ring
from companion.guidance.safety import ORBIT_NONE, ORBIT_SPEED
from companion.guidance.step import _angle, _clip, _wrap
from companion.targets import ConstantVelocityTarget
from sim.world.kinematics import AirframeLimits
from sim.world.scenario import Scenario, start_arrays
from sim.world.simulator import ProgressCallback, SimulationResult, simulate

BatchBackend = Callable[[Sequence[Scenario]], list[SimulationResult]]
"""Scenarios in, their results out (same order): the plug-in point of ``sim sweep``."""

ARRAY_FIELDS: tuple[str, ...] = (
    "heading_gain_1_s", "altitude_gain_1_s", "phase_gain_1_s", "source_strength_m_s",
    "safe_source_gain", "vortex_gain", "field_speed_m_s", "standoff_radius_m",
    "airspeed_min_m_s", "airspeed_max_m_s", "turn_rate_max_rad_s", "climb_rate_max_m_s",
    "stagnation_ratio", "target_guard_radius_m")
"""Guidance parameters that may differ between the runs of one batch (per-run arrays)."""

_ORBIT_TOL = 1e-9  # companion.guidance.safety._TOL (orbit_field_speed's tolerance)


def batch_supported(params: GuidanceParams) -> bool:
    """Whether the batched step flies these parameters (else the group runs one by one)."""
    return (params.formulation == "A" and params.phase_controller == "p"
            and not params.safety_filter and not params.separation.enabled)


def _group_key(scn: Scenario) -> tuple[Any, ...]:
    g = scn.guidance
    fixed = tuple((f.name, getattr(g, f.name)) for f in fields(g) if f.name not in ARRAY_FIELDS)
    return (len(scn.vehicles), scn.dt_s, scn.duration_s, scn.guidance_period_s, scn.obstacles,
            fixed, g.vortex_gain > 0)


def numpy_backend(scenarios: Sequence[Scenario], progress: ProgressCallback | None = None
                  ) -> list[SimulationResult]:
    """Every scenario's result, the compatible ones flown together (module docstring);
    ``progress`` (optional, as for ``simulate``) gets the fraction of the runs flown."""
    out: list[SimulationResult | None] = [None] * len(scenarios)
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, scn in enumerate(scenarios):
        if (refusal := scn.kinematic_refusal()) is not None:
            raise ValueError(f"{scn.source}: {refusal}")
        groups.setdefault(_group_key(scn), []).append(i)
    done = 0
    total = max(len(scenarios), 1)

    def part(size: int) -> ProgressCallback | None:
        if progress is None:
            return None
        start = done
        return lambda f: progress((start + f * size) / total)
    for idx in groups.values():
        runs = [scenarios[i] for i in idx]
        results: list[SimulationResult] | None = None
        if len(runs) > 1 and batch_supported(runs[0].guidance):
            try:
                results = _simulate_group(runs, part(len(runs)))
            except FloatingPointError:  # a run went non-finite: the reference handles it
                results = None
            done += len(runs) if results is not None else 0
        if results is None:
            results = []
            for s in runs:
                results.append(simulate(s, part(1)))
                done += 1
        for i, res in zip(idx, results, strict=True):
            out[i] = res
    return [r for r in out if r is not None]


simulate_batch: BatchBackend = numpy_backend


def numba_backend(scenarios: Sequence[Scenario], progress: ProgressCallback | None = None
                  ) -> list[SimulationResult]:
    """Every scenario flown run by run by the compiled loop (``simulate(backend="numba")``,
    the kernel of companion.guidance_fast), or by the reference where the kernel does not
    run its parameters. Batching runs buys the kernel nothing (it has no per-call numpy
    overhead to share); a sweep spreads its chunks over processes instead."""
    out = []
    total = max(len(scenarios), 1)
    for i, scn in enumerate(scenarios):
        out.append(simulate(scn))
        if progress is not None:
            progress((i + 1) / total)
    return out


@dataclass(frozen=True)
class _Params:
    """One group's guidance parameters: the shared ones and (n,) arrays of ARRAY_FIELDS."""

    shared: GuidanceParams
    runs: int
    per_run: int
    arr: dict[str, FloatArray]

    def __getattr__(self, name: str) -> Any:
        arr = self.__dict__["arr"]
        if name in arr:
            return arr[name]
        return getattr(self.__dict__["shared"], name)


@dataclass
class _State:
    heading_demand_rad: FloatArray
    has_heading_demand: BoolArray
    vortex_sense: Int8Array


@dataclass(frozen=True)
class _Commands:
    heading_rad: FloatArray
    airspeed_m_s: FloatArray
    turn_rate_rad_s: FloatArray
    climb_rate_m_s: FloatArray
    infeasible_reason: Int8Array
    field_speed_m_s: FloatArray
    safety_override: BoolArray


def _phase_errors(theta: FloatArray, lam: int, spacing_rad: float | None, law: str,
                  runs: int, per_run: int) -> FloatArray:
    """companion.guidance.phase_keeping.phase_errors per run (every vehicle live)."""
    n = per_run
    if n < 2:
        return np.zeros(runs * n)
    spacing = spacing_rad if spacing_rad is not None else TWO_PI / n
    mirrored = (theta * lam).reshape(runs, n)
    if uses_ring(spacing_rad, n, law):  # type: ignore[arg-type]
        order = np.argsort(mirrored, axis=1)
        s = np.take_along_axis(mirrored, order, axis=1)
        gap_ahead = np.empty((runs, n))
        np.subtract(s[:, 1:], s[:, :-1], out=gap_ahead[:, :-1])
        gap_ahead[:, -1] = s[:, 0] + TWO_PI - s[:, -1]
        gap_behind = np.empty((runs, n))
        gap_behind[:, 1:] = gap_ahead[:, :-1]
        gap_behind[:, 0] = gap_ahead[:, -1]
        errors = np.empty((runs, n))
        np.put_along_axis(errors, order, 0.5 * (gap_ahead - gap_behind), axis=1)
    else:
        errors = np.zeros((runs, n))
        diff = mirrored[:, :-1] - mirrored[:, 1:] - spacing
        errors[:, 1:] = np.arctan2(np.sin(diff), np.cos(diff))
    out: FloatArray = errors.reshape(-1)
    return out


def _orbit_field_speed(v0: FloatArray, c_abs: FloatArray, v_min: FloatArray,
                       v_max: FloatArray) -> tuple[FloatArray, Int8Array]:
    """companion.guidance.safety.orbit_field_speed (formulation A), elementwise."""
    lo, hi = v_min + c_abs, v_max - c_abs
    feasible = (lo - _ORBIT_TOL <= v0) & (v0 <= hi + _ORBIT_TOL)
    some = lo <= hi + _ORBIT_TOL
    adapted = np.where(feasible, v0, np.where(some, np.minimum(np.maximum(v0, lo),
                                                               np.maximum(hi, lo)),
                                              0.5 * (v_min + v_max)))
    code = np.where(feasible, 0, np.where(some, ORBIT_SPEED, ORBIT_NONE)).astype(np.int8)
    return adapted, code


def _batch_step(prm: _Params, obstacles: ObstacleSet, state: _State, p: ComplexArray,
                v_ground: ComplexArray, psi: FloatArray, h: FloatArray, h_d: FloatArray,
                dt: FloatArray, p_t: ComplexArray, v_t: ComplexArray, wind: ComplexArray,
                t_s: float) -> tuple[_Commands, _State]:
    """guidance_step (formulation A, "p", no safety filter, no separation, all live) for a
    batch of runs; p_t, v_t and wind are per vehicle (their run's)."""
    n = p.shape[0]
    g = prm.shared
    rd, lam = prm.standoff_radius_m, g.orbit_sense
    v_min, v_max = prm.airspeed_min_m_s, prm.airspeed_max_m_s
    w_max = prm.turn_rate_max_rad_s
    if not bool(np.isfinite(p.real + p.imag + v_ground.real + v_ground.imag + psi + h
                            + h_d + dt).all()):
        raise FloatingPointError("a batched run went non-finite")

    z_r = p - p_t
    r = np.abs(z_r)
    theta = _angle(z_r)
    guard = r < prm.target_guard_radius_m

    e = _phase_errors(theta, lam, g.phase_spacing_rad, g.phase_law, prm.runs, prm.per_run)
    c_abs = np.abs(v_t - wind)
    v0_adapted, orbit_code = _orbit_field_speed(prm.field_speed_m_s, c_abs, v_min, v_max)
    v0 = v0_adapted if g.orbit_speed_adapt else prm.field_speed_m_s
    v_i = _clip(v0 + prm.phase_gain_1_s * rd * e, v_min, v_max)
    radius = rd

    f_hat = lgvf.unit_field(z_r, radius, lam)
    a0 = v_t + v_i * f_hat - wind
    u1 = _clip(np.abs(a0), v_min, v_max)

    a = a0
    prev_psi_d = np.where(state.has_heading_demand, state.heading_demand_rad, psi)
    emergency: BoolArray = np.zeros(n, dtype=bool)
    escape = np.zeros(n, dtype=np.complex128)
    active_count = np.zeros(n, dtype=np.intp)
    vortex = state.vortex_sense
    use_vortex = g.vortex_gain > 0  # the group shares whether (not how much)
    infl = evaluate(obstacles, p, np.ones(n, dtype=bool), t_s, g.inflation_margin_m,
                    g.window_off_m)
    if infl.any_in_reach:
        w = window_weight(infl.clearance_m, g.window_on_m, g.window_off_m)
        if g.source_mode == "paper":
            q: FloatArray = prm.source_strength_m_s[:, None]
        else:
            run_max = np.maximum(v_i.reshape(prm.runs, prm.per_run).max(axis=1),
                                 prm.field_speed_m_s.reshape(prm.runs, prm.per_run)[:, 0])
            closing = (np.repeat(run_max, prm.per_run)[:, None]
                       + np.abs(v_t[:, None] - obstacles.velocity[None, :])
                       + np.abs(wind)[:, None])
            q = prm.safe_source_gain[:, None] * closing
        weight = w * q
        push = weight * infl.source_per_q
        if use_vortex:
            tangent = 1j * infl.normal
            along = np.sign((a0[:, None] * np.conj(tangent)).real)
            along[along == 0] = lam
            latched = state.vortex_sense
            vortex = (np.where(latched == 0, along, latched) * (w > 0)).astype(np.int8)
            a_eq = obstacles.equivalent_radius_m + g.inflation_margin_m
            decay = a_eq / (a_eq + np.maximum(infl.clearance_m, 0.0))
            push = push + (weight * prm.vortex_gain[:, None] * decay * vortex) * tangent
        a = a + push.sum(axis=1)
        active_count = (w > 0).sum(axis=1)
        inside = infl.clearance_m <= 0.0
        if inside.any():
            emergency = np.asarray(inside.any(axis=1))
            deepest = np.argmin(infl.clearance_m, axis=1)
            escape = infl.normal[np.arange(n), deepest]
    elif use_vortex and state.vortex_sense.any():
        vortex = np.zeros_like(state.vortex_sense)

    stagnation = np.abs(a) < prm.stagnation_ratio * u1
    psi_d = np.where(stagnation | guard, prev_psi_d, _angle(a))
    psi_d = np.where(emergency, _angle(escape), psi_d)

    if g.feedforward:
        field_rate = lgvf.field_direction_rate_rad_s(z_r, v_ground - v_t, radius, lam)
        ff = lgvf.demand_heading_rate_rad_s(v_i, field_rate, a0, f_hat)
        if bool(active_count.any()):
            safe_dt = np.where(dt > 0, dt, 1.0)
            finite_diff = np.where(state.has_heading_demand & (dt > 0),
                                   _wrap(psi_d - prev_psi_d) / safe_dt, 0.0)
            ff = np.where(active_count > 0, finite_diff, ff)
        ff = np.where(emergency | stagnation | guard, 0.0, _clip(ff, -w_max, w_max))
    else:
        ff = np.zeros(n)

    u2 = _clip(ff + prm.heading_gain_1_s * _wrap(psi_d - psi), -w_max, w_max)
    u3 = _clip(prm.altitude_gain_1_s * (h_d - h), -prm.climb_rate_max_m_s,
               prm.climb_rate_max_m_s)
    cmds = _Commands(heading_rad=psi_d, airspeed_m_s=u1, turn_rate_rad_s=u2, climb_rate_m_s=u3,
                     infeasible_reason=orbit_code, field_speed_m_s=v0 + 0.0 * u1,
                     safety_override=np.zeros(n, dtype=bool))
    return cmds, _State(psi_d, np.ones(n, dtype=bool), vortex)


def _targets(runs: Sequence[Scenario], per_run: int) -> Callable[[float], tuple[
        ComplexArray, ComplexArray]]:
    """Per vehicle, its run's target position and velocity at time t (vectorised for
    constant-velocity targets, else one state_at per distinct target)."""
    motions = [s.target for s in runs]
    if all(isinstance(m, ConstantVelocityTarget) for m in motions):
        x0 = np.repeat([m.start_m[0] for m in motions], per_run)  # type: ignore[union-attr]
        y0 = np.repeat([m.start_m[1] for m in motions], per_run)  # type: ignore[union-attr]
        vx = np.repeat([m.velocity_m_s[0] for m in motions], per_run)  # type: ignore[union-attr]
        vy = np.repeat([m.velocity_m_s[1] for m in motions], per_run)  # type: ignore[union-attr]
        v = vx + 1j * vy

        def cv(t_s: float) -> tuple[ComplexArray, ComplexArray]:
            t = max(t_s, 0.0)
            return (x0 + vx * t) + 1j * (y0 + vy * t), v
        return cv
    unique: list[Any] = []
    which = []
    for m in motions:
        for j, u in enumerate(unique):
            if u is m or u == m:
                which.append(j)
                break
        else:
            unique.append(m)
            which.append(len(unique) - 1)
    index = np.repeat(np.array(which, dtype=np.intp), per_run)

    def general(t_s: float) -> tuple[ComplexArray, ComplexArray]:
        states = [u.state_at(t_s) for u in unique]
        pos = np.array([complex(s.x_m, s.y_m) for s in states])
        vel = np.array([complex(s.vx_m_s, s.vy_m_s) for s in states])
        return pos[index], vel[index]
    return general


def _simulate_group(runs: Sequence[Scenario], progress: ProgressCallback | None = None
                    ) -> list[SimulationResult]:
    """sim.world.simulator.simulate for runs that share a group key, flown together."""
    first = runs[0]
    nv = len(first.vehicles)
    nr = len(runs)
    n = nr * nv
    prm = _Params(first.guidance, nr, nv,
                  {f: np.repeat(np.array([float(getattr(s.guidance, f)) for s in runs]), nv)
                   for f in ARRAY_FIELDS})
    obstacles = ObstacleSet.compile(first.obstacles)
    starts = [start_arrays(s) for s in runs]
    sx = np.concatenate([s["x_m"] for s in starts])
    sy = np.concatenate([s["y_m"] for s in starts])
    sh = np.concatenate([s["h_m"] for s in starts])
    configured = np.concatenate([s["heading_rad"] for s in starts])
    h_target = np.concatenate([s["altitude_m"] for s in starts])
    limits = AirframeLimits.stacked([v.limits for s in runs for v in s.vehicles])
    wx = np.repeat([s.wind_m_s[0] for s in runs], nv).astype(float)
    wy = np.repeat([s.wind_m_s[1] for s in runs], nv).astype(float)
    wind = wx + 1j * wy
    target_at = _targets(runs, nv)

    # Start headings (sim.world.simulator.initial_headings): along the field at t = 0.
    v0 = prm.field_speed_m_s
    psi_init = np.zeros(n)
    pos0 = sx + 1j * sy
    gv0 = (v0 * np.cos(psi_init) + wx) + 1j * (v0 * np.sin(psi_init) + wy)
    p_t, v_t = target_at(0.0)
    init_state = _State(np.zeros(n), np.zeros(n, dtype=bool),
                        np.zeros((n, obstacles.count), dtype=np.int8))
    cmds0, _ = _batch_step(prm, obstacles, init_state, pos0, gv0, psi_init, sh, h_target,
                           np.zeros(n), p_t, v_t, wind, 0.0)
    psi0 = np.where(np.isnan(configured), cmds0.heading_rad, configured)

    # The fleet (sim.world.kinematics.UnicycleFleet, the heading wrapped per run).
    px, py, h, psi = sx.astype(float).copy(), sy.astype(float).copy(), sh.copy(), psi0.copy()
    u1_now = v0.copy()
    gx = u1_now * np.cos(psi) + wx
    gy = u1_now * np.sin(psi) + wy
    turn_now = np.zeros(n)

    dt = first.dt_s
    steps = round(first.duration_s / dt)
    every = max(round(first.guidance_period_s / dt), 1)
    dt_first, dt_next = np.zeros(n), np.full(n, dt * every)
    state = _State(np.zeros(n), np.zeros(n, dtype=bool),
                   np.zeros((n, obstacles.count), dtype=np.int8))
    rows = steps + 1
    rec = {k: np.empty((rows, n)) for k in ("x", "y", "h", "psi", "airspeed", "turn")}
    tgt = np.empty((rows, nr), dtype=np.complex128)
    reason = np.empty((rows, n), dtype=np.int8)
    override = np.zeros((rows, n), dtype=bool)
    v0_flown = np.empty((rows, n))
    cmds = cmds0
    report_every = max(rows // 50, 1)
    for k in range(rows):
        t = k * dt
        if progress is not None and k % report_every == 0:
            progress(k / rows)
        p_t, v_t = target_at(t)
        if k % every == 0:
            cmds, state = _batch_step(prm, obstacles, state, px + 1j * py, gx + 1j * gy, psi,
                                      h, h_target, dt_first if k == 0 else dt_next, p_t, v_t,
                                      wind, t)
        rec["x"][k] = px
        rec["y"][k] = py
        rec["h"][k] = h
        rec["psi"][k] = psi
        tgt[k] = p_t[::nv]
        reason[k] = cmds.infeasible_reason
        v0_flown[k] = cmds.field_speed_m_s
        if k < steps:
            u1 = np.minimum(np.maximum(cmds.airspeed_m_s, limits.airspeed_min_m_s),
                            limits.airspeed_max_m_s)
            u2 = np.minimum(np.maximum(cmds.turn_rate_rad_s, -limits.turn_rate_max_rad_s),
                            limits.turn_rate_max_rad_s)
            u3 = np.minimum(np.maximum(cmds.climb_rate_m_s, -limits.climb_rate_max_m_s),
                            limits.climb_rate_max_m_s)
            u1_now = u1
            gx = u1 * np.cos(psi) + wx
            gy = u1 * np.sin(psi) + wy
            px = px + gx * dt
            py = py + gy * dt
            h = h + u3 * dt
            new_psi = psi + u2 * dt
            over = (np.abs(new_psi) > np.pi).reshape(nr, nv).any(axis=1)
            if over.any():
                wrap_rows = np.repeat(over, nv)
                new_psi = np.where(wrap_rows, np.arctan2(np.sin(new_psi), np.cos(new_psi)),
                                   new_psi)
            psi = new_psi
            turn_now = u2
            gx = u1 * np.cos(psi) + wx
            gy = u1 * np.sin(psi) + wy
        rec["airspeed"][k] = u1_now
        rec["turn"][k] = turn_now

    t_s = np.arange(rows) * dt
    out = []
    for i, scn in enumerate(runs):
        cols = slice(i * nv, (i + 1) * nv)
        names = np.array([v.name for v in scn.vehicles], dtype=object)

        def col(key: str, c: slice = cols) -> FloatArray:
            return rec[key][:, c].ravel()
        traj = Trajectory.from_columns(
            t_s=np.repeat(t_s, nv), vehicle=np.tile(names, rows),
            x_m=col("x"), y_m=col("y"), h_m=col("h"), psi_rad=col("psi"),
            airspeed_m_s=col("airspeed"), turn_rate_rad_s=col("turn"),
            target_x_m=np.repeat(tgt[:, i].real, nv), target_y_m=np.repeat(tgt[:, i].imag, nv))
        out.append(SimulationResult(
            traj, [math.remainder(float(p), TWO_PI) for p in psi0[cols]], steps,
            reason[:, cols].copy(), override[:, cols].copy(), v0_flown[:, cols].copy(),
            tuple(str(v.name) for v in scn.vehicles), dt))
    return out
