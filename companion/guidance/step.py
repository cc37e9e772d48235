"""The combined guidance step, batched over vehicles: (state, inputs) -> (commands, state').

Reference: docs/guidance.md section 6 (the per-step algorithm), after Frew et al. 2008 (the
Lyapunov field, formulation A: velocity addition) and Waydo & Murray 2003 (sources). Per
vehicle: relative state, phase keeping (eq. 1.10, or with ``phase_controller="pi"`` the PI
law of guidance.md 12), the unit field (in formulation B with ``orbit_shift_gain`` > 0 about
the rate-matched orbit of guidance.md 8.4), the obstacle-free demand, the windowed sources, the
desired heading psi_d = arg a (with its guards), feed-forward, then the saturated commands
u2 = sat(psi_dot_ff + K_psi wrap(psi_d - psi)) and u3 = sat(K_h (h_d - h)).

There is no Python loop over vehicles or obstacles; a vehicle's memory travels in
``GuidanceState``. The step has no clock: mission time and each dt come in ``GuidanceInputs``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.guidance import lyapunov_field as lgvf
from companion.guidance import phase_control as pic
from companion.guidance import safety as sf
from companion.guidance.arrays import BoolArray, ComplexArray, FloatArray, Int8Array
from companion.guidance.obstacles import ObstacleInfluence, ObstacleSet, evaluate, window_weight
from companion.guidance.params import GuidanceParams
from companion.guidance.phase_keeping import phase_errors, uses_ring

Vec2 = tuple[float, float] | FloatArray
"""A plane vector (x, y): a pair of floats or a (2,) array."""


@dataclass(frozen=True)
class GuidanceInputs:
    """What the guidance needs for one step of a fleet of n vehicles (ENU, SI units).

    Attributes:
        t_s: mission time (s); moves the obstacles.
        position_m: (n, 2) vehicle positions x east, y north.
        ground_velocity_m_s: (n, 2) vehicle ground velocities.
        heading_rad: (n,) air-relative headings psi (from +x, CCW).
        altitude_m: (n,) altitudes h.
        altitude_target_m: (n,) each vehicle's own desired altitude.
        dt_s: (n,) time since each vehicle's previous step, from its own timestamps
            (<= 0 for a first step).
        live: (n,) vehicles with fresh state; only these are guided and phase-spaced.
        target_position_m: (2,) target position estimate.
        target_velocity_m_s: (2,) target velocity estimate.
        wind_m_s: (2,) wind (0 if unknown); ground velocity = air velocity + wind.
    """

    t_s: float
    position_m: FloatArray
    ground_velocity_m_s: FloatArray
    heading_rad: FloatArray
    altitude_m: FloatArray
    altitude_target_m: FloatArray
    dt_s: FloatArray
    live: BoolArray
    target_position_m: Vec2
    target_velocity_m_s: Vec2
    wind_m_s: Vec2

    @property
    def count(self) -> int:
        return int(self.heading_rad.shape[0])


FEEDFORWARD_FILTER_S = 0.5
""""pi": time constant (s) of the first-order low-pass on the finite-difference feed-forward
(guidance.md 12.2, (12.5)); a constant turn rate passes unchanged, the heading loop (1 s) takes
what the filter delays in a transient."""


@dataclass(frozen=True)
class GuidanceState:
    """A fleet's guidance memory between steps."""

    heading_demand_rad: FloatArray
    """Previous desired heading psi_d per vehicle."""
    has_heading_demand: BoolArray
    vortex_sense: Int8Array
    """(n, obstacles) latched vortex sense (+1/-1, 0 = unlatched)."""
    phase_integral_rad_s: FloatArray | None = None
    """"pi" phase controller: integral term xi_i (rad/s); None = zeros (guidance.md 12)."""
    valid_prev: BoolArray | None = None
    """"pi": the vehicles valid at the previous step (a change resets the integrals)."""
    radius_m: FloatArray | None = None
    """"pi": the previous orbit radius r_i per vehicle (None = r_d)."""
    feedforward_rad_s: FloatArray | None = None
    """"pi": the low-passed finite-difference feed-forward per vehicle (None = none yet)."""
    safety_checked_s: FloatArray | None = None
    """Safety filter: mission time of each vehicle's last check (None = never; guidance.md 13)."""
    safety_side: Int8Array | None = None
    """Safety filter: the latched escape side per vehicle (+1 left, -1 right, 0 none; None =
    zeros; guidance.md 13)."""

    @classmethod
    def initial(cls, vehicles: int, obstacles: int) -> GuidanceState:
        return cls(np.zeros(vehicles), np.zeros(vehicles, dtype=bool),
                   np.zeros((vehicles, obstacles), dtype=np.int8))


@dataclass(frozen=True)
class GuidanceCommands:
    """The step's output per vehicle (ENU, SI units). Every value is finite.

    ``valid`` is False for vehicles that were not live or whose inputs were not finite; their
    commands are placeholders that must not be sent.
    """

    valid: BoolArray
    heading_rad: FloatArray
    """Desired air-relative heading psi_d."""
    airspeed_m_s: FloatArray
    """Commanded airspeed u1, within [v_min, v_max]."""
    turn_rate_rad_s: FloatArray
    """Commanded heading rate u2, within +- omega_max."""
    climb_rate_m_s: FloatArray
    """Commanded climb rate u3, within +- hdot_max."""
    ground_velocity_m_s: FloatArray
    """(n, 2) desired ground velocity u1 (cos psi_d, sin psi_d) + W: the velocity setpoint."""
    range_m: FloatArray
    phase_rad: FloatArray
    phase_error_rad: FloatArray
    speed_demand_m_s: FloatArray
    """v_i from phase keeping."""
    emergency: BoolArray
    """Inside an inflated obstacle boundary: steering out along the normal."""
    stagnation: BoolArray
    target_guard: BoolArray
    obstacles_active: NDArray[np.intp]
    """Number of obstacles with a non-zero window weight."""
    safety_override: BoolArray
    """The safety filter replaced the heading demand by an escape turn (guidance.md 13)."""
    infeasible: BoolArray
    """The limits make the orbit or the avoidance impossible (``infeasible_reason`` says
    which); the commands are the best achievable (guidance.md 13.3)."""
    infeasible_reason: Int8Array
    """Bits of companion.guidance.safety: ORBIT_SPEED 1 (v0 infeasible, v0' flown),
    ORBIT_NONE 2 (no field speed is feasible), AVOIDANCE 4 (no escape keeps out)."""
    field_speed_m_s: FloatArray
    """The field speed v0 flown (v0' when the orbit was infeasible and adapted)."""


def _as_complex(xy: FloatArray) -> ComplexArray:
    out: ComplexArray = xy[..., 0] + 1j * xy[..., 1]
    return out


def _clip(x: FloatArray, lo: float | FloatArray, hi: float | FloatArray) -> FloatArray:
    """np.clip without its wrapper overhead (this runs every step on small arrays)."""
    out: FloatArray = np.minimum(np.maximum(x, lo), hi)
    return out


def _angle(z: ComplexArray) -> FloatArray:
    """np.angle without its wrapper overhead."""
    out: FloatArray = np.arctan2(z.imag, z.real)
    return out


def _wrap(angle: FloatArray) -> FloatArray:
    out: FloatArray = np.arctan2(np.sin(angle), np.cos(angle))
    return out


def guidance_step(params: GuidanceParams, obstacles: ObstacleSet, state: GuidanceState,
                  inputs: GuidanceInputs) -> tuple[GuidanceCommands, GuidanceState]:
    """One step of the combined guidance for every vehicle of the fleet."""
    n = inputs.count
    rd, lam = params.standoff_radius_m, params.orbit_sense
    v_min, v_max = params.airspeed_min_m_s, params.airspeed_max_m_s
    w_max = params.turn_rate_max_rad_s

    # Inputs that are not finite make a vehicle invalid; sanitise so nothing NaN propagates.
    # (A sum is non-finite iff a term is: one check per row instead of one per column.)
    pos = np.ascontiguousarray(inputs.position_m, dtype=np.float64)
    vel = np.ascontiguousarray(inputs.ground_velocity_m_s, dtype=np.float64)
    psi, h, h_d, dt = inputs.heading_rad, inputs.altitude_m, inputs.altitude_target_m, inputs.dt_s
    finite_rows: BoolArray = np.isfinite(pos[:, 0] + pos[:, 1] + vel[:, 0] + vel[:, 1] + psi
                                         + h + h_d + dt)
    shared = (*inputs.target_position_m, *inputs.target_velocity_m_s, *inputs.wind_m_s,
              inputs.t_s)
    if not math.isfinite(sum(shared)):
        finite_rows = np.zeros(n, dtype=bool)
        shared = (0.0,) * 7
    if not finite_rows.all():
        good = finite_rows[:, None]
        pos, vel = np.where(good, pos, 0.0), np.where(good, vel, 0.0)
        psi, h, h_d, dt = (np.where(finite_rows, a, 0.0) for a in (psi, h, h_d, dt))
    valid = inputs.live & finite_rows
    p = pos.view(np.complex128)[:, 0]
    v_ground = vel.view(np.complex128)[:, 0]
    p_t = complex(shared[0], shared[1])
    v_t = complex(shared[2], shared[3])
    wind = complex(shared[4], shared[5])
    t_s = float(shared[6])

    # 1. Relative state.
    z_r = p - p_t
    r = np.abs(z_r)
    theta = _angle(z_r)
    guard = r < params.target_guard_radius_m

    # 3. Phase keeping among the valid vehicles (before the field: in formulation B it sets
    # each vehicle's orbit radius). The orbit's feasibility decides the field speed flown.
    e = phase_errors(theta, valid, lam, params.phase_spacing_rad, params.phase_law)
    v0_adapted, orbit_code = sf.orbit_field_speed(
        params.field_speed_m_s, abs(v_t - wind), v_min, v_max, params.formulation)
    v0 = v0_adapted if params.orbit_speed_adapt else params.field_speed_m_s
    use_pi = params.formulation == "A" and params.phase_controller == "pi"
    if use_pi:
        gains = _pi_gains(params)
        n_live = int(np.count_nonzero(valid))
        k_n = pic.ring_gain(n_live, uses_ring(params.phase_spacing_rad, n_live,
                                              params.phase_law))
        xi = (state.phase_integral_rad_s if state.phase_integral_rad_s is not None
              else np.zeros(n))
        rate, rate_raw = pic.rate_demand(gains, k_n, e, xi)
        w0 = v0 / rd
        c_air = v_t - wind
        lo, hi = pic.speed_bounds(lgvf.unit_field(z_r, rd, lam), c_air, v_min, v_max,
                                  params.speed_margin_m_s)
        v_i = pic.speed_demand(rd, w0, rate, lo, hi)
        r_prev = np.where(state.has_heading_demand & valid,
                          state.radius_m if state.radius_m is not None else rd, rd)
        radius: float | FloatArray = np.where(
            valid, pic.radius_demand(gains, rd, w0, rate, v_i, e, r_prev, dt), rd)
    elif params.formulation == "A":
        v_i = _clip(v0 + params.phase_gain_1_s * rd * e, v_min, v_max)
        radius = rd
    else:
        # Angular rate v0 / r_i = v0 / r_d + K_v e  ->  r_i = r_d v0 / (v0 + K_v r_d e).
        v_i = np.full(n, v0)
        dr = params.radius_phase_max_m
        radius = _clip(rd * v0 / np.maximum(v0 + params.radius_phase_gain_1_s * rd * e, 1e-6),
                       rd - dr, rd + dr)

    # 2. Unit field about each vehicle's orbit radius (formulation B with the rate-matched
    # orbit: about the shifted centre, the radius shaped, the field turned along the shape).
    if params.formulation == "B" and params.orbit_shift_gain > 0:
        z_f, radius, tilt = rate_matched_orbit(params, v_t - wind, min(max(v0, v_min), v_max),
                                               z_r, radius)
        f_hat = lgvf.unit_field(z_f, radius, lam) * tilt
    else:
        f_hat = lgvf.unit_field(z_r, radius, lam)
    if use_pi:  # the bounds of (12.3) along the field actually flown
        lo, hi = pic.speed_bounds(f_hat, c_air, v_min, v_max, params.speed_margin_m_s)
        v_i = pic.speed_demand(rd, w0, rate, lo, hi)

    # 4. Obstacle-free demand.
    if params.formulation == "A":  # velocity addition: g0 = v_t + v_i f_hat
        a0 = v_t + v_i * f_hat - wind
        u1 = _clip(np.abs(a0), v_min, v_max)
    else:  # constant airspeed: a = c + alpha f_hat, |a| = u1, c = v_t - W (eq. 1.8)
        c = v_t - wind
        u1 = np.full(n, min(max(v0, v_min), v_max))
        fc = (f_hat * np.conj(c)).real
        alpha = -fc + np.sqrt(np.maximum(fc * fc - abs(c) ** 2 + u1 * u1, 0.0))
        a0 = c + np.maximum(alpha, 0.0) * f_hat

    # 5. Obstacle sources.
    a = a0
    prev_psi_d = np.where(state.has_heading_demand, state.heading_demand_rad, psi)
    emergency: BoolArray = np.zeros(n, dtype=bool)
    escape = np.zeros(n, dtype=np.complex128)
    active_count: NDArray[np.intp] = np.zeros(n, dtype=np.intp)
    vortex = state.vortex_sense
    # The safety filter needs every obstacle it can meet within its horizon: a wider prefilter
    # (pairs beyond window_off_m get zero weight, so the sources are the same).
    reach = (_filter_reach(params, obstacles, abs(wind))
             if params.safety_filter and obstacles.count > 0 else params.window_off_m)
    infl = evaluate(obstacles, p, valid, t_s, params.inflation_margin_m,
                    max(reach, params.window_off_m))
    if infl.any_in_reach:
        w = window_weight(infl.clearance_m, params.window_on_m, params.window_off_m)
        if params.source_mode == "paper":
            q: float | FloatArray = params.source_strength_m_s
        else:
            closing = (float(np.max(v_i[valid], initial=params.field_speed_m_s))
                       + np.abs(v_t - obstacles.velocity) + abs(wind))
            q = params.safe_source_gain * closing
        weight = w * q
        push = weight * infl.source_per_q
        if params.vortex_gain > 0:
            # Latch the sense that follows the obstacle-free demand around the obstacle (ties:
            # the orbit sense); it resets to 0 when the obstacle leaves the window.
            tangent = 1j * infl.normal  # (-n_y, n_x)
            along = np.sign((a0[:, None] * np.conj(tangent)).real)
            along[along == 0] = lam
            latched = state.vortex_sense
            vortex = (np.where(latched == 0, along, latched) * (w > 0)).astype(np.int8)
            a_eq = obstacles.equivalent_radius_m + params.inflation_margin_m
            decay = a_eq / (a_eq + np.maximum(infl.clearance_m, 0.0))
            push = push + (weight * params.vortex_gain * decay * vortex) * tangent
        a = a + push.sum(axis=1)
        active_count = (w > 0).sum(axis=1)
        # Emergency: the deepest penetration decides the escape direction.
        inside = infl.clearance_m <= 0.0
        if inside.any():
            emergency = np.asarray(inside.any(axis=1))
            deepest = np.argmin(infl.clearance_m, axis=1)
            escape = infl.normal[np.arange(n), deepest]
    elif params.vortex_gain > 0 and state.vortex_sense.any():
        vortex = np.zeros_like(state.vortex_sense)
    if params.separation.enabled and n > 1:
        a = a + _separation_push(params, p, valid)

    # 6. Desired heading with the stagnation and target guards.
    stagnation = np.abs(a) < params.stagnation_ratio * u1
    psi_d = np.where(stagnation | guard, prev_psi_d, _angle(a))
    psi_d = np.where(emergency, _angle(escape), psi_d)

    # 7. Feed-forward.
    ff_pi: FloatArray | None = None
    if params.feedforward:
        any_active = bool(active_count.any())
        # Eq. 1.7 holds for velocity addition without obstacles; otherwise (obstacles near,
        # or formulation B) a wrap-aware finite difference of the desired heading.
        use_fd = any_active or params.formulation == "B" or use_pi
        if use_fd:
            safe_dt = np.where(dt > 0, dt, 1.0)
            finite_diff = np.where(state.has_heading_demand & (dt > 0),
                                   _wrap(psi_d - prev_psi_d) / safe_dt, 0.0)
        if use_pi:
            # (12.5) low-passed: psi_d carries the target estimate's noise (a tracked target:
            # 0.4-0.85 m/s of velocity noise), which the difference amplifies 20-fold at 20 Hz;
            # clipped at omega_max that noise biases the mean turn rate low, and the field
            # balances the heading lag outside the circle (4 m, distributed runs).
            prev_ff = state.feedforward_rad_s
            alpha = np.where(dt > 0, dt / (FEEDFORWARD_FILTER_S + np.maximum(dt, 0.0)), 1.0)
            # No time since the last demand (a step without a new sample, a jittery link):
            # hold, since restarting from that step's zero difference biased the turn low.
            ff_pi = finite_diff if prev_ff is None else np.where(
                state.has_heading_demand & (dt > 0) & (dt <= 1.0),
                prev_ff + alpha * (finite_diff - prev_ff),
                np.where(state.has_heading_demand & (dt <= 0), prev_ff, finite_diff))
            ff = ff_pi
        elif params.formulation == "B" or (any_active and active_count.all()):
            ff = finite_diff
        else:
            field_rate = lgvf.field_direction_rate_rad_s(z_r, v_ground - v_t, radius, lam)
            analytic = lgvf.demand_heading_rate_rad_s(v_i, field_rate, a0, f_hat)
            ff = np.where(active_count > 0, finite_diff, analytic) if any_active else analytic
        ff = np.where(emergency | stagnation | guard, 0.0, _clip(ff, -w_max, w_max))
    else:
        ff = np.zeros(n)

    # 8. Commands.
    u2 = _clip(ff + params.heading_gain_1_s * _wrap(psi_d - psi), -w_max, w_max)
    override: BoolArray = np.zeros(n, dtype=bool)
    avoid_infeasible: BoolArray = np.zeros(n, dtype=bool)
    side_next: Int8Array | None = None
    checked_next: FloatArray | None = None
    if params.safety_filter:
        latched = (state.safety_side if state.safety_side is not None
                   else np.zeros(n, dtype=np.int8))
        side_next = np.zeros(n, dtype=np.int8)
        checked = (state.safety_checked_s if state.safety_checked_s is not None
                   else np.full(n, -np.inf))
        # Due: latched (checked every step while an escape may be flown), or the period is
        # over (or time went back: a restart of the mission clock).
        age = t_s - checked
        due = (latched != 0) | ~(age < params.safety_check_period_s) | (age < 0)
        checked_next = np.where(valid & due, t_s, checked)
        if obstacles.count > 0:
            filt = _safety(params, obstacles, infl, reach, t_s, p, psi, v_ground, wind,
                           valid & ~emergency & due, u1, u2, psi_d, latched)
            override, avoid_infeasible, side_next = filt.override, filt.infeasible, filt.side
            if override.any():
                psi_d = np.where(override, filt.heading_rad, psi_d)
                u1 = np.where(override, filt.airspeed_m_s, u1)
                u2 = np.where(override, _clip(params.heading_gain_1_s * _wrap(psi_d - psi),
                                              -w_max, w_max), u2)
    u3 = _clip(params.altitude_gain_1_s * (h_d - h), -params.climb_rate_max_m_s,
                 params.climb_rate_max_m_s)
    g = u1 * np.exp(1j * psi_d) + wind
    ground_velocity = np.empty((n, 2))
    ground_velocity[:, 0] = g.real
    ground_velocity[:, 1] = g.imag

    if not valid.all():  # placeholders for vehicles that must not be commanded
        zero = np.zeros(n)
        psi_d = np.where(valid, psi_d, psi)
        u1 = np.where(valid, u1, v_min)
        u2, u3 = np.where(valid, u2, zero), np.where(valid, u3, zero)
        ground_velocity[~valid] = 0.0
        emergency, stagnation, guard = emergency & valid, stagnation & valid, guard & valid
        active_count = np.where(valid, active_count, 0)
        override, avoid_infeasible = override & valid, avoid_infeasible & valid
    reason = np.where(valid, orbit_code, 0).astype(np.int8)
    if avoid_infeasible.any():
        reason = (reason | np.where(avoid_infeasible, sf.AVOIDANCE, 0)).astype(np.int8)
    commands = GuidanceCommands(
        valid=valid, heading_rad=psi_d, airspeed_m_s=u1, turn_rate_rad_s=u2, climb_rate_m_s=u3,
        ground_velocity_m_s=ground_velocity, range_m=r, phase_rad=theta, phase_error_rad=e,
        speed_demand_m_s=v_i, emergency=emergency, stagnation=stagnation, target_guard=guard,
        obstacles_active=active_count, safety_override=override, infeasible=reason != 0,
        infeasible_reason=reason, field_speed_m_s=np.where(valid, v0, 0.0))
    if use_pi:  # (12.2): integrate, clamp, reset; frozen while an obstacle acts
        off_orbit = np.abs(r - radius) > params.phase_integral_range_zone_m
        freeze = (active_count > 0) | emergency | stagnation | guard | off_orbit | override
        reset = pic.reset_mask(gains, valid, state.valid_prev, state.has_heading_demand, dt)
        xi_next = pic.integral_update(gains, xi, e, rate_raw, dt, freeze, reset)
        radius_next = np.where(valid, radius, rd)
        valid_next: BoolArray | None = valid.copy()
    else:
        xi_next, radius_next, valid_next = None, None, None
    new_state = GuidanceState(
        heading_demand_rad=np.where(valid, psi_d, state.heading_demand_rad),
        has_heading_demand=state.has_heading_demand | valid,
        vortex_sense=vortex,
        phase_integral_rad_s=xi_next,
        valid_prev=valid_next,
        radius_m=radius_next,
        feedforward_rad_s=None if ff_pi is None else np.where(
            valid, ff_pi, 0.0 if state.feedforward_rad_s is None else state.feedforward_rad_s),
        safety_side=side_next,
        safety_checked_s=checked_next,
    )
    return commands, new_state


def rate_matched_orbit(params: GuidanceParams, c_air: complex, airspeed_m_s: float,
                       z_r: ComplexArray, radius: float | FloatArray
                       ) -> tuple[ComplexArray, FloatArray, ComplexArray]:
    """Formulation B's rate-matched orbit (guidance.md 8.4): the positions relative to its
    shifted centre, each vehicle's shaped radius and the unit rotation that turns the circle's
    field along the shape.

    With c = v_t - W and q = |c| / v0 (clipped to ``orbit_shift_ratio_max``) the centre is
    o = i lambda c_hat r_d g q (1 + g_2 q^2) / kappa and the radius about it
    R = r_i (1 + a_2 q^2 cos 2 alpha') / kappa, with alpha' = arg((z - o) / c_hat) and
    kappa = 1 - a_2 q^2: the range is r_d (1 -+ g q ...) at the slow and the fast point, where
    the relative speed is v0 -+ |c|, so that the angular rate about the target is about the
    same all round (exactly at those two points for a_2 = 0, g = 1)."""
    rd, lam = params.standoff_radius_m, params.orbit_sense
    size = abs(c_air)
    q = min(size / max(airspeed_m_s, 1e-9), params.orbit_shift_ratio_max)
    c_hat = c_air / size if size > 1e-9 else 1.0 + 0j
    q2 = q * q
    a2 = params.orbit_shape_q2 * q2
    kappa = 1.0 - a2
    centre = 1j * lam * c_hat * (rd * params.orbit_shift_gain * q
                                 * (1.0 + params.orbit_shift_q2 * q2) / kappa)
    z_f: ComplexArray = z_r - centre
    two_alpha = 2.0 * _angle(z_f * np.conj(c_hat))
    shape = (1.0 + a2 * np.cos(two_alpha)) / kappa
    slope = -2.0 * a2 * np.sin(two_alpha) / kappa  # d shape / d alpha'
    # The circle's field is tangent to the circle; the shaped orbit's tangent is turned from
    # it by atan(R' / R) towards the outside, for either orbit sense.
    turn: ComplexArray = shape - 1j * slope
    tilt: ComplexArray = turn / np.abs(turn)
    shaped: FloatArray = radius * shape
    return z_f, shaped, tilt


def _filter_setup(params: GuidanceParams) -> sf.FilterSetup:
    return sf.FilterSetup(
        horizon_s=params.safety_horizon_s, straight_s=params.safety_straight_s,
        sample_s=params.safety_sample_s,
        reaction_s=params.safety_reaction_s, buffer_m=params.safety_buffer_m,
        release_m=params.safety_release_m, margin_m=params.inflation_margin_m,
        turn_rate_max_rad_s=params.turn_rate_max_rad_s,
        airspeed_min_m_s=params.airspeed_min_m_s, airspeed_max_m_s=params.airspeed_max_m_s,
        orbit_sense=params.orbit_sense)


def _filter_reach(params: GuidanceParams, obstacles: ObstacleSet, wind_m_s: float) -> float:
    speed_max = float(np.max(np.abs(obstacles.velocity), initial=0.0))
    return sf.horizon_reach_m(_filter_setup(params), speed_max, wind_m_s)


def _safety(params: GuidanceParams, obstacles: ObstacleSet, near: ObstacleInfluence,
            reach: float, t_s: float, p: ComplexArray, psi: FloatArray, v_ground: ComplexArray,
            wind: complex, eligible: BoolArray, u1: FloatArray, u2: FloatArray,
            psi_d: FloatArray, latched: Int8Array) -> sf.FilterResult:
    """The safety filter (guidance.md 13) for the vehicles that an obstacle can reach within
    the horizon; the nearest obstacle's outward normal sets each one's escape heading."""
    setup = _filter_setup(params)
    n = p.shape[0]
    if not near.any_in_reach:
        return sf.safety_filter(setup, obstacles, t_s, p, psi, v_ground, wind,
                                np.zeros(n, dtype=bool), np.zeros(n, dtype=np.complex128),
                                np.zeros(n, dtype=np.complex128), u1, u2, psi_d, latched)
    j = np.argmin(near.clearance_m, axis=1)
    rows = np.arange(n)
    nearest = near.clearance_m[rows, j]
    check = eligible & (nearest < reach)
    return sf.safety_filter(setup, obstacles, t_s, p, psi, v_ground, wind, check,
                            near.normal[rows, j], obstacles.velocity[j], u1, u2, psi_d,
                            latched)


def _pi_gains(params: GuidanceParams) -> pic.PhaseControlGains:
    return pic.PhaseControlGains(
        proportional_1_s=params.phase_gain_1_s,
        integral_1_s2=params.phase_integral_gain_1_s2,
        integral_max_rad_s=params.phase_integral_max_rad_s,
        rate_max_rad_s=params.phase_rate_max_rad_s,
        integral_zone_rad=params.phase_integral_zone_rad,
        integral_range_zone_m=params.phase_integral_range_zone_m,
        reset_gap_s=params.phase_reset_gap_s,
        speed_margin_m_s=params.speed_margin_m_s,
        radius_max_m=params.radius_assist_max_m,
        radius_phase_off_rad=params.radius_assist_phase_off_rad,
        radius_phase_on_rad=params.radius_assist_phase_on_rad,
        radius_rate_max_m_s=params.radius_assist_rate_m_s)


def _separation_push(params: GuidanceParams, p: ComplexArray, valid: BoolArray) -> ComplexArray:
    """Short-range sources on the other fleet members (dense pairs; small fleets)."""
    sep = params.separation
    rel = p[:, None] - p[None, :]
    d = np.abs(rel)
    pair = valid[:, None] & valid[None, :] & ~np.eye(p.shape[0], dtype=bool)
    clearance = d - sep.radius_m
    w = np.where(pair, window_weight(clearance, sep.window_on_m, sep.window_off_m), 0.0)
    safe_d = np.where(d > 1e-9, d, 1.0)
    n_hat = np.where(d > 1e-9, rel / safe_d, 0.0)
    mag = sep.strength_m_s * sep.radius_m / np.maximum(d, sep.radius_m * 0.1 + 1e-9)
    out: ComplexArray = (w * mag * n_hat).sum(axis=1)
    return out
