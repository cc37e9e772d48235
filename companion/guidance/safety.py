"""The last-line safety filter on the heading demand, and the feasibility of the orbit
(docs/guidance.md section 13).

Escape manoeuvre E_s (s = +1 left, -1 right) from a state (p, psi) at airspeed v: turn at
s omega_max until the air heading reaches psi_esc, the heading whose ground velocity relative
to the threatening obstacle points along its outward normal n, then hold it::

    a = k n - c,  c = W - V_o,  k = n.c + sqrt((n.c)^2 - |c|^2 + v^2),  psi_esc = arg a

Along the turn p(tau) = p + (-i s v / omega)(e^{i psi(tau)} - e^{i psi}) + W tau, then straight.
The filter keeps the nominal command while an escape from the state it reaches after the
reaction time stays out of every inflated obstacle (each at its own position at each sample
time) over the horizon; otherwise it flies the escape that does, latched to its side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.guidance.arrays import BoolArray, ComplexArray, FloatArray, Int8Array, IntArray
from companion.guidance.obstacles import ObstacleSet, ray_crosses

ORBIT_SPEED = 1
"""The orbit is infeasible with v0 under the airspeed limits: a field speed v0' that they
allow is flown instead."""
ORBIT_NONE = 2
"""No field speed keeps the orbit within the airspeed limits: the best achievable is flown."""
AVOIDANCE = 4
"""No escape manoeuvre keeps out of the inflated obstacles over the horizon."""
REASONS: dict[int, str] = {ORBIT_SPEED: "orbit-speed", ORBIT_NONE: "orbit-none",
                           AVOIDANCE: "avoidance"}
"""Bit of ``GuidanceCommands.infeasible_reason`` -> its name in logs and metrics."""

_OVERSHOOT_RAD = 0.2
"""A heading past psi_esc by less than this counts as reached (no second full turn)."""
_TOL = 1e-9


def reason_names(code: int) -> list[str]:
    """The names of the bits set in an ``infeasible_reason`` code."""
    return [name for bit, name in REASONS.items() if code & bit]


def orbit_field_speed(v0: float, c_abs: float, v_min: float, v_max: float,
                      formulation: str) -> tuple[float, int]:
    """The field speed to fly and the orbit's infeasibility code for |c| = |v_t - W|.

    A: the airspeed |v0 f_hat + c| ranges over [v0 - |c|, v0 + |c|] around the orbit, so v0 is
    feasible iff v_min + |c| <= v0 <= v_max - |c|. Otherwise v0' = v0 clipped to that interval
    (code ORBIT_SPEED), or (v_min + v_max) / 2 when it is empty (|c| > (v_max - v_min) / 2,
    code ORBIT_NONE), which halves the worst excess. B (constant airspeed u1): the relative
    velocity can point along f_hat everywhere iff |c| < u1; otherwise ORBIT_NONE (v0 kept).
    """
    if formulation == "B":
        u1 = min(max(v0, v_min), v_max)
        return v0, (ORBIT_NONE if c_abs >= u1 - _TOL else 0)
    lo, hi = v_min + c_abs, v_max - c_abs
    if lo - _TOL <= v0 <= hi + _TOL:
        return v0, 0
    if lo <= hi + _TOL:
        return min(max(v0, lo), max(hi, lo)), ORBIT_SPEED
    return 0.5 * (v_min + v_max), ORBIT_NONE


def clearance_at(obs: ObstacleSet, points: ComplexArray, t_s: FloatArray,
                 margin_m: float) -> FloatArray:
    """Signed distance of each point to the nearest inflated obstacle at the point's own
    mission time (< 0 inside); +inf without obstacles. Dense over (point, element)."""
    out: FloatArray = np.full(points.shape[0], np.inf)
    if obs.count == 0 or points.shape[0] == 0:
        return out
    if obs.has_circles:
        c = obs.circle_index
        centers = obs.center0[c][None, :] + obs.velocity[c][None, :] * t_s[:, None]
        d = np.abs(points[:, None] - centers) - (obs.circle_radius_m[c] + margin_m)[None, :]
        out = np.minimum(out, d.min(axis=1))
    if obs.has_segments:
        moved = obs.velocity[obs.seg_obstacle][None, :] * t_s[:, None]
        seg_a = obs.seg_a0[None, :] + moved
        pa = points[:, None] - seg_a
        pb_y = points.imag[:, None] - (obs.seg_b0[None, :] + moved).imag
        ab = obs.seg_ab[None, :]
        t = np.minimum(np.maximum((pa * np.conj(ab)).real * obs.seg_inv_len2[None, :], 0.0),
                       1.0)
        dist = np.abs(pa - t * ab)
        polys = obs.segment_obstacles
        starts = obs.seg_start[polys]
        dmin = np.minimum.reduceat(dist, starts, axis=1)
        crosses = ray_crosses(pa, pb_y, ab)
        odd = np.add.reduceat(crosses.astype(np.intp), starts, axis=1) % 2 == 1
        inside = obs.closed[polys][None, :] & odd
        signed = np.where(inside, -dmin, dmin) - margin_m
        out = np.minimum(out, signed.min(axis=1))
    return out


def escape_heading(normal: ComplexArray, rel_drift: ComplexArray, speed: FloatArray
                   ) -> FloatArray:
    """psi_esc: the air heading at ``speed`` whose velocity relative to the obstacle
    (air velocity + W - V_o = air velocity + ``rel_drift``) points along ``normal``; the
    normal itself when the speed cannot outrun the drift across it."""
    nc = (normal * np.conj(rel_drift)).real
    disc = nc * nc - (rel_drift * np.conj(rel_drift)).real + speed * speed
    k = nc + np.sqrt(np.maximum(disc, 0.0))
    air = np.where(disc >= 0.0, k * normal - rel_drift, normal)
    out: FloatArray = np.arctan2(air.imag, air.real)
    return out


def turn_to(psi: FloatArray, target: FloatArray, side: FloatArray) -> FloatArray:
    """The angle (rad) to turn on ``side`` from ``psi`` to ``target``, in
    (-_OVERSHOOT_RAD, 2 pi - _OVERSHOOT_RAD]: a heading just past the target is 'reached'."""
    alpha = np.mod(side * (target - psi), 2.0 * np.pi)
    out: FloatArray = np.where(alpha > 2.0 * np.pi - _OVERSHOOT_RAD, alpha - 2.0 * np.pi, alpha)
    return out


def escape_points(p0: ComplexArray, psi0: FloatArray, psi_esc: FloatArray, side: FloatArray,
                  speed: FloatArray, wind: complex, turn_rate: float, tau: FloatArray,
                  straight_s: float = np.inf) -> ComplexArray:
    """(k, K) positions along E_side from (p0, psi0) at the offsets ``tau`` (s); an escape
    ends ``straight_s`` after its turn (later offsets repeat its last point)."""
    alpha = np.maximum(turn_to(psi0, psi_esc, side), 0.0)
    t_turn = (alpha / turn_rate)[:, None]
    tau = np.minimum(tau[None, :], t_turn + straight_s)
    tt = np.minimum(tau, t_turn)
    psi_t = psi0[:, None] + side[:, None] * turn_rate * tt
    radius = (speed / turn_rate)[:, None]
    arc = -1j * side[:, None] * radius * (np.exp(1j * psi_t) - np.exp(1j * psi0)[:, None])
    straight = (speed[:, None] * np.exp(1j * psi_esc)[:, None]) * (tau - tt)
    out: ComplexArray = p0[:, None] + arc + straight + wind * tau
    return out


@dataclass(frozen=True)
class FilterResult:
    """Per vehicle: overridden or not, the heading demand and airspeed to fly when so, the new
    latched side and whether no escape keeps out (avoidance infeasible)."""

    override: BoolArray
    heading_rad: FloatArray
    airspeed_m_s: FloatArray
    side: Int8Array
    infeasible: BoolArray
    best_clearance_m: FloatArray
    """The best escape's smallest clearance over the horizon (m; +inf where not checked)."""


@dataclass(frozen=True)
class FilterSetup:
    """What the filter needs of the step (all per vehicle, shape (n,), unless noted)."""

    horizon_s: float
    straight_s: float
    sample_s: float
    reaction_s: float
    buffer_m: float
    release_m: float
    margin_m: float
    turn_rate_max_rad_s: float
    airspeed_min_m_s: float
    airspeed_max_m_s: float
    orbit_sense: int


def safety_filter(setup: FilterSetup, obs: ObstacleSet, t_s: float, p: ComplexArray,
                  psi: FloatArray, v_ground: ComplexArray, wind: complex, check: BoolArray,
                  threat: ComplexArray, threat_velocity: ComplexArray, u1_nominal: FloatArray,
                  u2_nominal: FloatArray, psi_nominal: FloatArray, latched: Int8Array
                  ) -> FilterResult:
    """The filter for the vehicles in ``check`` (others: no override, unlatched).

    ``threat`` is the outward normal of each vehicle's nearest obstacle and
    ``threat_velocity`` that obstacle's velocity; ``psi_nominal`` the nominal heading demand.
    The escapes are four: turn left or right to the nominal demand's heading, or to psi_esc,
    then hold it. The nominal command stands while one of them, from the state it reaches
    after the reaction time, keeps the buffer; otherwise the best of them from now is flown.
    """
    n = p.shape[0]
    w = setup.turn_rate_max_rad_s
    override = np.zeros(n, dtype=bool)
    heading = psi.copy()
    airspeed = u1_nominal.copy()
    side_out = np.zeros(n, dtype=np.int8)
    infeasible = np.zeros(n, dtype=bool)
    best_out = np.full(n, np.inf)
    idx = np.flatnonzero(check)
    if idx.size == 0:
        return FilterResult(override, heading, airspeed, side_out, infeasible, best_out)
    tau = np.arange(0.0, setup.horizon_s + 0.5 * setup.sample_s, setup.sample_s)
    drift = wind - threat_velocity[idx]
    v_air = np.abs(v_ground[idx] - wind)
    speed = np.minimum(np.maximum(np.maximum(v_air, np.abs(drift) + 5.0),
                                  setup.airspeed_min_m_s), setup.airspeed_max_m_s)
    # Candidate final headings: the nominal demand's, and away from the nearest obstacle.
    targets = np.stack([psi_nominal[idx], escape_heading(threat[idx], drift, speed)], axis=1)
    sides = np.array([1.0, -1.0])

    def clearances(rows: IntArray, p0: ComplexArray, psi0: FloatArray, t0: float,
                   which: list[int]) -> FloatArray:
        """(len(rows), 2 len(which)) the smallest clearance along each escape: for each
        candidate heading in ``which``, turning left then right."""
        pts = np.stack([escape_points(p0, psi0, targets[rows, c], np.full(rows.size, s),
                                      speed[rows], wind, w, tau, setup.straight_s)
                        for c in which for s in sides], axis=1)
        times = np.broadcast_to(t0 + tau, pts.shape)
        cl = clearance_at(obs, pts.ravel(), np.ascontiguousarray(times).ravel(),
                          setup.margin_m)
        out: FloatArray = cl.reshape(pts.shape).min(axis=2)
        return out

    # The nominal command held for the reaction time (a constant-rate arc), then escapes.
    tr = setup.reaction_s
    u1n, u2n = u1_nominal[idx], u2_nominal[idx]
    psi_i = psi[idx]
    if tr > 0:
        psi_r = psi_i + u2n * tr
        small = np.abs(u2n) < 1e-9
        safe_u2 = np.where(small, 1.0, u2n)
        arc = np.where(small, u1n * tr * np.exp(1j * psi_i),
                       -1j * (u1n / safe_u2) * (np.exp(1j * psi_r) - np.exp(1j * psi_i)))
        p_r = p[idx] + arc + wind * tr
    else:
        psi_r, p_r = psi_i, p[idx]
    lat = latched[idx]
    need = setup.buffer_m + np.where(lat != 0, setup.release_m, 0.0)
    every = np.arange(idx.size)
    best_after = clearances(every, p_r, psi_r, t_s + tr, [0]).max(axis=1)
    more = np.flatnonzero(best_after < need)  # only these need the other candidates
    if more.size:
        best_after[more] = np.maximum(best_after[more], clearances(
            more, p_r[more], psi_r[more], t_s + tr, [1]).max(axis=1))
    best_out[idx] = best_after
    act = np.flatnonzero(best_after < need)
    if act.size:
        now = clearances(act, p[idx][act], psi_i[act], t_s, [0, 1])  # (a, 4)
        cand = np.argmax(now, axis=1)
        best_now = now[np.arange(act.size), cand]
        side = np.where(cand % 2 == 0, 1.0, -1.0)
        target = targets[act, cand // 2]
        # Keep a latched side while one of its escapes still clears the buffer (no chatter).
        lat_a = lat[act]
        lat_best = np.where(lat_a > 0, np.maximum(now[:, 0], now[:, 2]),
                            np.maximum(now[:, 1], now[:, 3]))
        lat_cand = np.where(lat_a > 0, np.where(now[:, 0] >= now[:, 2], 0, 2),
                            np.where(now[:, 1] >= now[:, 3], 1, 3))
        keep = (lat_a != 0) & (lat_best >= setup.buffer_m)
        side = np.where(keep, lat_a.astype(float), side)
        target = np.where(keep, targets[act, lat_cand // 2], target)
        remaining = turn_to(psi_i[act], target, side)
        demand = psi_i[act] + side * np.minimum(remaining, 0.5 * np.pi)
        sel = idx[act]
        override[sel] = True
        heading[sel] = np.arctan2(np.sin(demand), np.cos(demand))
        airspeed[sel] = speed[act]
        side_out[sel] = side.astype(np.int8)
        infeasible[sel] = best_now < 0.0
        best_out[sel] = best_now
    return FilterResult(override, heading, airspeed, side_out, infeasible, best_out)


def horizon_reach_m(setup: FilterSetup, obstacle_speed_max_m_s: float, wind_m_s: float) -> float:
    """How far (m) from an inflated boundary a vehicle can reach it within the horizon."""
    return (setup.airspeed_max_m_s + obstacle_speed_max_m_s + wind_m_s) * (
        setup.horizon_s + setup.reaction_s)


__all__ = ["AVOIDANCE", "ORBIT_NONE", "ORBIT_SPEED", "REASONS", "FilterResult", "FilterSetup",
           "clearance_at", "escape_heading", "escape_points", "horizon_reach_m",
           "orbit_field_speed", "reason_names", "safety_filter", "turn_to"]

