"""Numba kernels of the guidance step and of the simulator's loop (issue 18).

A scalar transcription of companion.guidance.step.guidance_step (the reference): the same
formulas in the same order, with loops over vehicles and obstacles instead of numpy calls.
Everything comes in as packed float/int arrays (see ``_pack.py``); outputs are written into
preallocated arrays. Only this module imports numba; it is imported lazily by the package.

Supported: formulation A with the "p" (paper) or "pi" phase controller, ring/chain/auto phase
laws, "paper"/"safe" source modes, the vortex, fleet separation, feed-forward, the target
guard, emergency, stagnation, orbit-speed adaptation, invalid vehicles, and the safety filter
(companion.guidance.safety, guidance.md 13: its due rule, reach prefilter, escapes, latching and
the AVOIDANCE bit; where the reference is vectorised over (vehicle, escape, sample, obstacle
element) the kernel loops). Not here (the wrapper falls back to the numpy reference):
formulation B.
"""

from __future__ import annotations

import cmath
import math
import types

import numpy as np
from numba import njit, prange

# The reference's constants (one definition each); numba freezes them at compile time.
from companion.guidance.obstacles import _ON_BOUNDARY_M, DENSE_LIMIT_ELEMENTS
from companion.guidance.phase_keeping import TWO_PI
from companion.guidance.safety import _OVERSHOOT_RAD, AVOIDANCE, ORBIT_NONE, ORBIT_SPEED
from companion.guidance.step import FEEDFORWARD_FILTER_S

# Float parameters (prm[...]).
P_RD = 0
P_LAM = 1
P_V0 = 2
P_VMIN = 3
P_VMAX = 4
P_WMAX = 5
P_CLIMB = 6
P_KPSI = 7
P_KH = 8
P_KV = 9
P_SPACING = 10  # NaN = auto
P_GUARD = 11
P_STAG = 12
P_Q = 13
P_SAFE_GAIN = 14
P_MARGIN = 15
P_WON = 16
P_WOFF = 17
P_KG = 18
P_SEP_R = 19
P_SEP_S = 20
P_SEP_ON = 21
P_SEP_OFF = 22
P_KI = 23
P_XIMAX = 24
P_EZONE = 25
P_RZONE = 26
P_UMAX = 27
P_GAP = 28
P_SMARGIN = 29
P_RMAX = 30
P_ROFF = 31
P_RON = 32
P_RRATE = 33
P_SF_HORIZON = 34
P_SF_STRAIGHT = 35
P_SF_SAMPLE = 36
P_SF_REACTION = 37
P_SF_BUFFER = 38
P_SF_RELEASE = 39
P_SF_PERIOD = 40
P_COUNT = 41
# Integer parameters (iprm[...]).
I_LAW = 0  # 0 auto, 1 ring, 2 chain
I_PI = 1
I_SAFE = 2
I_FF = 3
I_SEP = 4
I_ADAPT = 5
I_SF = 6  # the safety filter
I_COUNT = 7

_TINY = 1e-300
_TOL = 1e-9


@njit(cache=True, inline="always")
def _clip(x, lo, hi):  # type: ignore[no-untyped-def]
    return min(max(x, lo), hi)


@njit(cache=True, inline="always")
def _wrap(a):  # type: ignore[no-untyped-def]
    return math.atan2(math.sin(a), math.cos(a))


@njit(cache=True, inline="always")
def _window(c, on, off):  # type: ignore[no-untyped-def]
    x = min(max((c - on) * (math.pi / (off - on)), 0.0), math.pi)
    return 0.5 + 0.5 * math.cos(x)


@njit(cache=True, inline="always")
def _unit_field(z, radius, lam):  # type: ignore[no-untyped-def]
    r = abs(z)
    q = complex(r, -(lam * radius))
    return (z * q) / ((r + _TINY) * -q.conjugate())


@njit(cache=True)
def _orbit_field_speed(v0, c_abs, v_min, v_max):  # type: ignore[no-untyped-def]
    lo = v_min + c_abs
    hi = v_max - c_abs
    if lo - _TOL <= v0 <= hi + _TOL:
        return v0, 0
    if lo <= hi + _TOL:
        return min(max(v0, lo), max(hi, lo)), ORBIT_SPEED
    return 0.5 * (v_min + v_max), ORBIT_NONE


@njit(cache=True)
def _uses_ring(spacing_cfg, n_live, law):  # type: ignore[no-untyped-def]
    spacing = TWO_PI / max(n_live, 1) if math.isnan(spacing_cfg) else spacing_cfg
    return law == 1 or (law == 0 and abs(spacing * n_live - TWO_PI) < 1e-6)


@njit(cache=True)
def _phase_errors(theta, valid, lam, spacing_cfg, law, e):  # type: ignore[no-untyped-def]
    n = theta.shape[0]
    for i in range(n):
        e[i] = 0.0
    idx = np.empty(n, dtype=np.int64)
    k = 0
    for i in range(n):
        if valid[i]:
            idx[k] = i
            k += 1
    if k < 2:
        return
    mirrored = np.empty(k)
    for j in range(k):
        mirrored[j] = theta[idx[j]] * lam
    if _uses_ring(spacing_cfg, k, law):
        order = np.argsort(mirrored, kind="mergesort")
        gap_ahead = np.empty(k)
        for j in range(k - 1):
            gap_ahead[j] = mirrored[order[j + 1]] - mirrored[order[j]]
        gap_ahead[k - 1] = mirrored[order[0]] + TWO_PI - mirrored[order[k - 1]]
        for j in range(k):
            behind = gap_ahead[k - 1] if j == 0 else gap_ahead[j - 1]
            e[idx[order[j]]] = 0.5 * (gap_ahead[j] - behind)
    else:
        spacing = TWO_PI / max(k, 1) if math.isnan(spacing_cfg) else spacing_cfg
        for j in range(1, k):
            diff = mirrored[j - 1] - mirrored[j] - spacing
            e[idx[j]] = math.atan2(math.sin(diff), math.cos(diff))


@njit(cache=True, inline="always")
def _turn_to(psi, target, side):  # type: ignore[no-untyped-def]
    """safety.turn_to: the angle to turn on ``side``; a heading just past is reached."""
    alpha = (side * (target - psi)) % TWO_PI  # float %: Python's, the same as np.mod's
    if alpha > TWO_PI - _OVERSHOOT_RAD:
        alpha -= TWO_PI
    return alpha


@njit(cache=True)
def _clearance_at(x, t_s, margin, center0, ovel, is_circle, circ_r, closed, seg_start,
                  seg_count, seg_a0, seg_b0, seg_ab, seg_inv_len2):  # type: ignore[no-untyped-def]
    """safety.clearance_at for one point at its own mission time (+inf without obstacles)."""
    out = math.inf
    for j in range(center0.shape[0]):
        off = ovel[j] * t_s
        if is_circle[j]:
            d = abs(x - (center0[j] + off)) - (circ_r[j] + margin)
        else:
            s0 = seg_start[j]
            dmin = math.inf
            cross = 0
            for s in range(s0, s0 + seg_count[j]):
                pa = x - (seg_a0[s] + off)
                ab = seg_ab[s]
                tt = min(max((pa * ab.conjugate()).real * seg_inv_len2[s], 0.0), 1.0)
                dist = abs(pa - tt * ab)
                if dist < dmin or s == s0:
                    dmin = dist
                yy = pa.imag
                yb = x.imag - (seg_b0[s] + off).imag
                side = pa.real * ab.imag - yy * ab.real
                if ((yy < 0) != (yb < 0)) and ((side < 0) == (ab.imag > 0)):
                    cross += 1
            d = (-dmin if (closed[j] and cross % 2 == 1) else dmin) - margin
        out = min(out, d)
    return out


@njit(cache=True)
def _escape_clearance(p0, psi0, target, side, speed, wind, turn_rate, tau, straight_s, t0,
                      margin, center0, ovel, is_circle, circ_r, closed, seg_start, seg_count,
                      seg_a0, seg_b0, seg_ab, seg_inv_len2, stop_below):  # type: ignore[no-untyped-def]
    """The smallest clearance along the escape E_side to ``target`` from (p0, psi0) at t0
    (safety.escape_points then clearance_at, at the offsets ``tau``); it stops at the first
    sample below ``stop_below`` (then only "below" is exact: all a pass/fail check needs)."""
    alpha = max(_turn_to(psi0, target, side), 0.0)
    t_turn = alpha / turn_rate
    radius = speed / turn_rate
    e0 = cmath.exp(1j * psi0)
    head = speed * cmath.exp(1j * target)
    best = math.inf
    for k in range(tau.shape[0]):
        tk = min(tau[k], t_turn + straight_s)
        tt = min(tk, t_turn)
        psi_t = psi0 + side * turn_rate * tt
        arc = -1j * side * radius * (cmath.exp(1j * psi_t) - e0)
        pt = p0 + arc + head * (tk - tt) + wind * tk
        c = _clearance_at(pt, t0 + tau[k], margin, center0, ovel, is_circle, circ_r, closed,
                          seg_start, seg_count, seg_a0, seg_b0, seg_ab, seg_inv_len2)
        if c < best or k == 0:
            best = c
        if best < stop_below:
            break
    return best


@njit(cache=True)
def _safety_filter(prm, t, p, psi, vg, wind, lat, normal, threat_v, u1n, u2n, psi_nom, tau,
                   center0, ovel, is_circle, circ_r, closed, seg_start, seg_count, seg_a0,
                   seg_b0, seg_ab, seg_inv_len2):  # type: ignore[no-untyped-def]
    """safety.safety_filter for one checked vehicle: (override, heading, airspeed, side,
    infeasible)."""
    w = prm[P_WMAX]
    margin = prm[P_MARGIN]
    straight = prm[P_SF_STRAIGHT]
    drift = wind - threat_v
    v_air = abs(vg - wind)
    speed = min(max(v_air, abs(drift) + 5.0, prm[P_VMIN]), prm[P_VMAX])
    # safety.escape_heading
    nc = (normal * drift.conjugate()).real
    disc = nc * nc - (drift * drift.conjugate()).real + speed * speed
    kk = nc + math.sqrt(max(disc, 0.0))
    air = kk * normal - drift if disc >= 0.0 else normal
    target0 = psi_nom
    target1 = math.atan2(air.imag, air.real)
    tr = prm[P_SF_REACTION]
    if tr > 0:
        psi_r = psi + u2n * tr
        if abs(u2n) < 1e-9:
            arc = u1n * tr * cmath.exp(1j * psi)
        else:
            arc = -1j * (u1n / u2n) * (cmath.exp(1j * psi_r) - cmath.exp(1j * psi))
        p_r = p + arc + wind * tr
    else:
        psi_r = psi
        p_r = p
    need = prm[P_SF_BUFFER] + (prm[P_SF_RELEASE] if lat != 0 else 0.0)
    t_r = t + tr
    # The nominal command stands as soon as one escape after the reaction keeps ``need``
    # (the reference takes the best of the psi_d pair, then of the psi_esc pair: the same
    # decision; only the decision is used).
    for c in range(2):
        tgt = target0 if c == 0 else target1
        for s in (1.0, -1.0):
            v = _escape_clearance(p_r, psi_r, tgt, s, speed, wind, w, tau, straight, t_r,
                                  margin, center0, ovel, is_circle, circ_r, closed, seg_start,
                                  seg_count, seg_a0, seg_b0, seg_ab, seg_inv_len2, need)
            if not v < need:
                return False, psi, u1n, 0, False
    # Act: the best escape from now; columns (psi_d, L), (psi_d, R), (psi_esc, L), (psi_esc, R).
    now = np.empty(4)
    for col in range(4):
        tgt = target0 if col < 2 else target1
        s = 1.0 if col % 2 == 0 else -1.0
        now[col] = _escape_clearance(p, psi, tgt, s, speed, wind, w, tau, straight, t, margin,
                                     center0, ovel, is_circle, circ_r, closed, seg_start,
                                     seg_count, seg_a0, seg_b0, seg_ab, seg_inv_len2,
                                     -math.inf)
    cand = 0
    for col in range(1, 4):
        if now[col] > now[cand]:
            cand = col
    best_now = now[cand]
    side = 1.0 if cand % 2 == 0 else -1.0
    target = target0 if cand // 2 == 0 else target1
    # Keep a latched side while one of its escapes still clears the buffer (no chatter).
    if lat > 0:
        lat_best = max(now[0], now[2])
        lat_cand = 0 if now[0] >= now[2] else 2
    else:
        lat_best = max(now[1], now[3])
        lat_cand = 1 if now[1] >= now[3] else 3
    if lat != 0 and lat_best >= prm[P_SF_BUFFER]:
        side = float(lat)
        target = target0 if lat_cand // 2 == 0 else target1
    remaining = _turn_to(psi, target, side)
    demand = psi + side * min(remaining, 0.5 * math.pi)
    heading = math.atan2(math.sin(demand), math.cos(demand))
    return True, heading, speed, int(side), best_now < 0.0


def _guidance(prm, iprm, t_s, target, wind_xy, pos, vel, psi_in, h_in, hd_in,
                    dt_in, live,
                    center0, ovel, bound, eqr, is_circle, circ_r, closed, seg_start, seg_count,
                    seg_a0, seg_b0, seg_ab, seg_inv_len2, seg_len, seg_rot, seg_coef, seg_away,
                    hd_prev, has_hd, vortex_in, xi_in, valid_prev, has_valid_prev, radius_prev,
                    has_radius_prev, ff_prev, has_ff_prev, side_in, checked_in,
                    valid, psi_d, u1, u2, u3, gvel, r_out, theta, e, v_i, emergency, stagnation,
                    guard, active, reason, field_speed,
                    hd_next, has_hd_next, vortex_out, xi_next, radius_next,
                    ff_next, override, side_next, checked_next):  # type: ignore[no-untyped-def]
    """One guidance step (see the module docstring); every output array is overwritten."""
    n = psi_in.shape[0]
    m = center0.shape[0]
    rd = prm[P_RD]
    lam = prm[P_LAM]
    v_min, v_max = prm[P_VMIN], prm[P_VMAX]
    use_pi = iprm[I_PI] != 0

    # Sanitise.
    shared_sum = 0.0 + target[0] + target[1] + target[2] + target[3] + wind_xy[0] + wind_xy[1]
    shared_sum += t_s
    shared_ok = math.isfinite(shared_sum)
    if shared_ok:
        p_t = complex(target[0], target[1])
        v_t = complex(target[2], target[3])
        wind = complex(wind_xy[0], wind_xy[1])
        t = t_s
    else:
        p_t = complex(0.0, 0.0)
        v_t = complex(0.0, 0.0)
        wind = complex(0.0, 0.0)
        t = 0.0
    p = np.empty(n, dtype=np.complex128)
    vg = np.empty(n, dtype=np.complex128)
    psi = np.empty(n)
    h = np.empty(n)
    hd = np.empty(n)
    dt = np.empty(n)
    n_live = 0
    for i in range(n):
        s = (pos[i, 0] + pos[i, 1] + vel[i, 0] + vel[i, 1] + psi_in[i] + h_in[i] + hd_in[i]
             + dt_in[i])
        fin = shared_ok and math.isfinite(s)
        if fin:
            p[i] = complex(pos[i, 0], pos[i, 1])
            vg[i] = complex(vel[i, 0], vel[i, 1])
            psi[i] = psi_in[i]
            h[i] = h_in[i]
            hd[i] = hd_in[i]
            dt[i] = dt_in[i]
        else:
            p[i] = 0.0
            vg[i] = 0.0
            psi[i] = 0.0
            h[i] = 0.0
            hd[i] = 0.0
            dt[i] = 0.0
        valid[i] = live[i] and fin
        if valid[i]:
            n_live += 1

    z_r = np.empty(n, dtype=np.complex128)
    for i in range(n):
        z_r[i] = p[i] - p_t
        r_out[i] = abs(z_r[i])
        theta[i] = math.atan2(z_r[i].imag, z_r[i].real)
        guard[i] = r_out[i] < prm[P_GUARD]

    _phase_errors(theta, valid, lam, prm[P_SPACING], iprm[I_LAW], e)
    c_air = v_t - wind
    v0_adapted, orbit_code = _orbit_field_speed(prm[P_V0], abs(c_air), v_min, v_max)
    v0 = v0_adapted if iprm[I_ADAPT] else prm[P_V0]

    # Phase control, field, obstacle-free demand.
    f_hat = np.empty(n, dtype=np.complex128)
    radius = np.empty(n)
    a0 = np.empty(n, dtype=np.complex128)
    rate_raw = np.zeros(n)
    if use_pi:
        k_n = 1.0
        if _uses_ring(prm[P_SPACING], n_live, iprm[I_LAW]) and n_live >= 2:
            k_n = 0.5 if n_live == 2 else 1.0 / (1.0 - math.cos(TWO_PI / n_live))
        w0 = v0 / rd
        u_max = prm[P_UMAX]
        vlo2 = (v_min + prm[P_SMARGIN]) ** 2
        vhi2 = (v_max - prm[P_SMARGIN]) ** 2
        c2 = abs(c_air) ** 2
        for i in range(n):
            raw = k_n * (prm[P_KV] * e[i] + xi_in[i])
            rate_raw[i] = raw
            rate = min(max(raw, -u_max), u_max)
            fh = _unit_field(z_r[i], rd, lam)
            fc = (fh * c_air.conjugate()).real
            q = max(c2 - fc * fc, 0.0)
            lo = -fc + math.sqrt(max(vlo2 - q, 0.0))
            hi = max(-fc + math.sqrt(max(vhi2 - q, 0.0)), 0.0)
            vi = min(max(rd * (w0 + rate), lo), hi)
            if valid[i]:
                r_prev = radius_prev[i] if (has_hd[i] and has_radius_prev) else rd
                if prm[P_RMAX] <= 0:
                    rad = rd
                else:
                    want = vi / max(w0 + rate, 1e-6 * w0)
                    span = max(prm[P_RON] - prm[P_ROFF], 1e-9)
                    sigma = min(max((abs(e[i]) - prm[P_ROFF]) / span, 0.0), 1.0)
                    target_r = rd + sigma * min(max(want - rd, -prm[P_RMAX]), prm[P_RMAX])
                    step = prm[P_RRATE] * max(dt[i], 0.0)
                    rad = min(max(target_r, r_prev - step), r_prev + step)
            else:
                rad = rd
            radius[i] = rad
            fh = _unit_field(z_r[i], rad, lam)
            f_hat[i] = fh
            fc = (fh * c_air.conjugate()).real
            q = max(c2 - fc * fc, 0.0)
            lo = -fc + math.sqrt(max(vlo2 - q, 0.0))
            hi = max(-fc + math.sqrt(max(vhi2 - q, 0.0)), 0.0)
            v_i[i] = min(max(rd * (w0 + rate), lo), hi)
    else:
        for i in range(n):
            v_i[i] = _clip(v0 + prm[P_KV] * rd * e[i], v_min, v_max)
            radius[i] = rd
            f_hat[i] = _unit_field(z_r[i], rd, lam)
    u1_nom = np.empty(n)
    for i in range(n):
        a0[i] = v_t + v_i[i] * f_hat[i] - wind
        u1_nom[i] = _clip(abs(a0[i]), v_min, v_max)

    # Obstacles: which pairs are in reach (bounding circles), the fleet-wide flags.
    reach = np.zeros((n, m), dtype=np.bool_)
    any_in_reach = False
    # The safety filter needs every obstacle it can meet within its horizon: a wider prefilter
    # (pairs beyond window_off_m get zero weight, so the sources are the same).
    b_sf = iprm[I_SF] != 0
    sf_reach = prm[P_WOFF]
    if b_sf and m > 0:
        o_speed = 0.0
        for j in range(m):
            o_speed = max(o_speed, abs(ovel[j]))
        sf_reach = (v_max + o_speed + abs(wind)) * (prm[P_SF_HORIZON] + prm[P_SF_REACTION])
    reach_m = max(sf_reach, prm[P_WOFF])
    if b_sf:
        sf_tau = np.arange(0.0, prm[P_SF_HORIZON] + 0.5 * prm[P_SF_SAMPLE], prm[P_SF_SAMPLE])
    else:
        sf_tau = np.zeros(0)
    avoid = np.zeros(n, dtype=np.bool_)
    for j in range(m):
        cj = center0[j] + ovel[j] * t
        lim = bound[j] + (prm[P_MARGIN] + reach_m)
        lim2 = lim * lim
        for i in range(n):
            dx = p[i].real - cj.real
            dy = p[i].imag - cj.imag
            # Squared distances (no hypot); a pair on the boundary has zero weight either way.
            if valid[i] and dx * dx + dy * dy < lim2:
                reach[i, j] = True
                any_in_reach = True
    dense = n * seg_a0.shape[0] <= DENSE_LIMIT_ELEMENTS
    v_max_valid = prm[P_V0]
    for i in range(n):
        if valid[i] and v_i[i] > v_max_valid:
            v_max_valid = v_i[i]
    # Steps 5-7 per vehicle (independent: a prange loop in the parallel variant).
    b_margin = prm[P_MARGIN]
    b_won = prm[P_WON]
    b_woff = prm[P_WOFF]
    b_kg = prm[P_KG]
    b_wmax = prm[P_WMAX]
    b_safe = iprm[I_SAFE] != 0
    b_sep = iprm[I_SEP] != 0 and n > 1
    b_ff = iprm[I_FF] != 0
    b_wind_abs = abs(wind)
    for i in prange(n):
        bp = p[i]
        ba0 = a0[i]
        bu1 = u1_nom[i]
        ba = ba0
        b_prev = hd_prev[i] if has_hd[i] else psi[i]
        b_em = False
        b_escape = complex(0.0, 0.0)
        b_active = 0
        b_deep_c = math.inf
        b_deep_n = complex(0.0, 0.0)
        b_deep_j = 0
        if any_in_reach:
            for j in range(m):
                if not reach[i, j] and (valid[i] or not (is_circle[j] or dense)):
                    # Out of reach: the reference skips the pair or gives it zero weight.
                    vortex_out[i, j] = 0 if b_kg > 0 else vortex_in[i, j]
                    if j == 0:
                        b_deep_c = math.inf
                        b_deep_n = complex(0.0, 0.0)
                    continue
                bc = math.inf
                bn = complex(0.0, 0.0)
                bs = complex(0.0, 0.0)
                b_off = ovel[j] * t
                if is_circle[j]:
                    b_rel = bp - (center0[j] + b_off)
                    b_d = abs(b_rel)
                    b_ar = circ_r[j] + b_margin
                    b_dm = max(b_d, _ON_BOUNDARY_M)
                    bn = b_rel / b_dm if b_d > _ON_BOUNDARY_M else complex(1.0, 0.0)
                    bc = b_d - b_ar
                    bs = (b_ar / b_dm) * bn
                elif dense or reach[i, j]:
                    s0 = seg_start[j]
                    b_dmin = math.inf
                    b_near = complex(0.0, 0.0)
                    b_away = complex(0.0, 0.0)
                    b_cross = 0
                    b_tw = complex(0.0, 0.0)
                    for s in range(s0, s0 + seg_count[j]):
                        pa = bp - (seg_a0[s] + b_off)
                        ab = seg_ab[s]
                        tt = min(max((pa * ab.conjugate()).real * seg_inv_len2[s], 0.0), 1.0)
                        fn = pa - tt * ab
                        dist = abs(fn)
                        zeta = pa * seg_rot[s] + 1e-9j
                        b_tw += seg_coef[s] * cmath.log(zeta / (zeta - seg_len[s]))
                        # obstacles.ray_crosses: p.y - B.y from absolute coordinates
                        yy = pa.imag
                        yb = bp.imag - (seg_b0[s] + b_off).imag
                        side = pa.real * ab.imag - yy * ab.real
                        if ((yy < 0) != (yb < 0)) and ((side < 0) == (ab.imag > 0)):
                            b_cross += 1
                        if dist < b_dmin or s == s0:
                            b_dmin = dist
                            b_near = fn
                            b_away = seg_away[s]
                    b_sign = -1.0 if (closed[j] and b_cross % 2 == 1) else 1.0
                    b_nh = b_near / max(b_dmin, 1e-300) if b_dmin > _ON_BOUNDARY_M else b_away
                    bc = b_sign * b_dmin - b_margin
                    bn = b_sign * b_nh
                    bs = b_tw.conjugate()
                bw = _window(bc, b_won, b_woff)
                if b_safe:
                    bq = prm[P_SAFE_GAIN] * (v_max_valid + abs(v_t - ovel[j]) + b_wind_abs)
                else:
                    bq = prm[P_Q]
                b_weight = bw * bq
                b_push = b_weight * bs
                if b_kg > 0:
                    b_tan = 1j * bn
                    b_dot = (ba0 * b_tan.conjugate()).real
                    b_along = 1 if b_dot > 0 else (-1 if b_dot < 0 else 0)
                    if b_along == 0:
                        b_along = int(lam)
                    b_lat = vortex_in[i, j]
                    b_sense = b_along if b_lat == 0 else int(b_lat)
                    if not bw > 0:
                        b_sense = 0
                    vortex_out[i, j] = b_sense
                    b_aeq = eqr[j] + b_margin
                    b_decay = b_aeq / (b_aeq + max(bc, 0.0))
                    b_push = b_push + (b_weight * b_kg * b_decay * b_sense) * b_tan
                else:
                    vortex_out[i, j] = vortex_in[i, j]
                ba += b_push
                if bw > 0:
                    b_active += 1
                if bc <= 0.0:
                    b_em = True
                if bc < b_deep_c or j == 0:
                    b_deep_c = bc
                    b_deep_n = bn
                    b_deep_j = j
            b_escape = b_deep_n
        else:
            for j in range(m):
                vortex_out[i, j] = 0 if b_kg > 0 else vortex_in[i, j]
        if b_sep:
            sep_r = prm[P_SEP_R]
            sep_s = prm[P_SEP_S]
            b_acc = complex(0.0, 0.0)
            for kk in range(n):
                if kk == i or not (valid[i] and valid[kk]):
                    continue
                b_rel2 = bp - p[kk]
                b_d2 = abs(b_rel2)
                b_w2 = _window(b_d2 - sep_r, prm[P_SEP_ON], prm[P_SEP_OFF])
                b_n2 = b_rel2 / b_d2 if b_d2 > 1e-9 else complex(0.0, 0.0)
                b_mag = sep_s * sep_r / max(b_d2, sep_r * 0.1 + 1e-9)
                b_acc += b_w2 * b_mag * b_n2
            ba += b_acc

        # 6. Desired heading.
        b_stag = abs(ba) < prm[P_STAG] * bu1
        if b_stag or guard[i]:  # noqa: SIM108
            b_psi_d = b_prev
        else:
            b_psi_d = math.atan2(ba.imag, ba.real)
        if b_em:
            b_psi_d = math.atan2(b_escape.imag, b_escape.real)

        # 7. Feed-forward.
        b_ffv = 0.0
        if b_ff:
            b_dt = dt[i]
            b_sdt = b_dt if b_dt > 0 else 1.0
            if has_hd[i] and b_dt > 0:  # noqa: SIM108
                b_fd = _wrap(b_psi_d - b_prev) / b_sdt
            else:
                b_fd = 0.0
            if use_pi:
                b_alpha = b_dt / (FEEDFORWARD_FILTER_S + max(b_dt, 0.0)) if b_dt > 0 else 1.0
                if has_ff_prev and has_hd[i] and b_dt > 0 and b_dt <= 1.0:
                    b_pi = ff_prev[i] + b_alpha * (b_fd - ff_prev[i])
                elif has_ff_prev and has_hd[i] and b_dt <= 0:
                    b_pi = ff_prev[i]  # no time since the last demand: held (guidance.md 12.2)
                else:
                    b_pi = b_fd
                ff_next[i] = b_pi
                b_ffv = b_pi
            elif b_active > 0:
                b_ffv = b_fd
            else:
                bz = z_r[i]
                b_rv = vg[i] - v_t
                b_rad = radius[i]
                b_r2 = (bz * bz.conjugate()).real + _TINY
                b_cr = bz.conjugate() * b_rv
                b_rate = b_cr.imag / b_r2 + lam * 2.0 * b_rad * (b_cr.real / math.sqrt(b_r2)) / (
                    b_r2 + b_rad ** 2)
                b_fh = f_hat[i]
                b_a2 = (ba0 * ba0.conjugate()).real + _TINY
                b_d3 = (ba0 * b_fh.conjugate()).real
                b_ffv = v_i[i] * b_rate * b_d3 / b_a2
            if b_em or b_stag or guard[i]:  # noqa: SIM108
                b_ffv = 0.0
            else:
                b_ffv = _clip(b_ffv, -b_wmax, b_wmax)
        b_u2 = _clip(b_ffv + prm[P_KPSI] * _wrap(b_psi_d - psi[i]), -b_wmax, b_wmax)
        # 8. The safety filter (guidance.md 13) on the nominal command.
        b_over = False
        if b_sf:
            b_lat = side_in[i]
            b_chk = checked_in[i]
            b_age = t - b_chk
            # Due: latched, or the check period is over (or time went back).
            b_due = b_lat != 0 or not (b_age < prm[P_SF_PERIOD]) or b_age < 0
            checked_next[i] = t if (valid[i] and b_due) else b_chk
            b_side = 0
            if (m > 0 and valid[i] and not b_em and b_due and any_in_reach
                    and b_deep_c < sf_reach):
                b_over, b_head, b_speed, b_side, b_inf = _safety_filter(
                    prm, t, bp, psi[i], vg[i], wind, b_lat, b_deep_n, ovel[b_deep_j], bu1,
                    b_u2, b_psi_d, sf_tau, center0, ovel, is_circle, circ_r, closed,
                    seg_start, seg_count, seg_a0, seg_b0, seg_ab, seg_inv_len2)
                if b_over:
                    avoid[i] = b_inf
                    b_psi_d = b_head
                    bu1 = b_speed
                    b_u2 = _clip(prm[P_KPSI] * _wrap(b_psi_d - psi[i]), -b_wmax, b_wmax)
            side_next[i] = b_side
        else:
            side_next[i] = 0
            checked_next[i] = checked_in[i]
        override[i] = b_over
        psi_d[i] = b_psi_d
        u1[i] = bu1
        u2[i] = b_u2
        emergency[i] = b_em
        stagnation[i] = b_stag
        active[i] = b_active

    # 8. Commands, placeholders, the new state.
    live_changed = not has_valid_prev
    if use_pi and has_valid_prev:
        for i in range(n):
            if valid[i] != valid_prev[i]:
                live_changed = True
                break
    climb = prm[P_CLIMB]
    for i in range(n):
        u3[i] = _clip(prm[P_KH] * (hd[i] - h[i]), -climb, climb)
        if valid[i]:
            g = u1[i] * cmath.exp(1j * psi_d[i]) + wind
            gvel[i, 0] = g.real
            gvel[i, 1] = g.imag
            reason[i] = (orbit_code | AVOIDANCE) if avoid[i] else orbit_code
            field_speed[i] = v0
            hd_next[i] = psi_d[i]
        else:
            psi_d[i] = psi[i]
            u1[i] = v_min
            u2[i] = 0.0
            u3[i] = 0.0
            gvel[i, 0] = 0.0
            gvel[i, 1] = 0.0
            emergency[i] = False
            stagnation[i] = False
            guard[i] = False
            active[i] = 0
            reason[i] = 0
            field_speed[i] = 0.0
            hd_next[i] = hd_prev[i]
            ff_next[i] = ff_prev[i] if has_ff_prev else 0.0
        has_hd_next[i] = has_hd[i] or valid[i]
        if use_pi:
            off_orbit = abs(r_out[i] - radius[i]) > prm[P_RZONE]
            freeze = (active[i] > 0 or emergency[i] or stagnation[i] or guard[i] or off_orbit
                      or override[i])
            dti = dt[i]
            reset = (live_changed or dti <= 0 or dti > prm[P_GAP] or not has_hd[i]
                     or not valid[i])
            if reset:
                xi_next[i] = 0.0
            else:
                raw = rate_raw[i]
                sgn_e = 1 if e[i] > 0 else (-1 if e[i] < 0 else 0)
                sgn_r = 1 if raw > 0 else (-1 if raw < 0 else 0)
                sat_out = abs(raw) >= prm[P_UMAX] and sgn_e == sgn_r
                grow = (not sat_out) and (not freeze) and dti > 0 and abs(e[i]) <= prm[P_EZONE]
                step = prm[P_KI] * e[i] * max(dti, 0.0) if grow else 0.0
                lim = prm[P_XIMAX]
                xi_next[i] = min(max(xi_in[i] + step, -lim), lim)
            radius_next[i] = radius[i] if valid[i] else rd


def _variant(fn, name, **flags):  # type: ignore[no-untyped-def]
    """A compiled copy of ``fn`` under its own name (its own entry in numba's cache)."""
    clone = types.FunctionType(fn.__code__, fn.__globals__, name, fn.__defaults__,
                               fn.__closure__)
    clone.__qualname__ = name
    clone.__module__ = fn.__module__
    clone.__doc__ = fn.__doc__
    return njit(cache=True, **flags)(clone)


guidance_kernel = _variant(_guidance, "guidance_kernel")
"""The step, one core (the simulator's loop, small fleets)."""
guidance_kernel_parallel = _variant(_guidance, "guidance_kernel_parallel", parallel=True)
"""The step with its vehicles spread over the cores (large fleets)."""


@njit(cache=True)
def simulate_kernel(prm, iprm, every, dt, steps, targets, wind_xy, pos, psi, h, airspeed,
                    h_target, lim_vmin, lim_vmax, lim_wmax, lim_climb,
                    center0, ovel, bound, eqr, is_circle, circ_r, closed, seg_start, seg_count,
                    seg_a0, seg_b0, seg_ab, seg_inv_len2, seg_len, seg_rot, seg_coef, seg_away,
                    record_every,
                    x_out, y_out, h_out, psi_out, airspeed_out, turn_out, reason_out,
                    override_out, v0_out):  # type: ignore[no-untyped-def]
    """The simulator's loop (sim.world.simulator.simulate) with the guidance kernel: row k of
    the outputs is step k * record_every. ``pos``, ``psi``, ``h``, ``airspeed`` are the fleet's
    state (updated in place); ``targets`` (rows, 4) the target state at every step."""
    n = psi.shape[0]
    m = center0.shape[0]
    vel = np.empty((n, 2))
    for i in range(n):
        vel[i, 0] = airspeed[i] * math.cos(psi[i]) + wind_xy[0]
        vel[i, 1] = airspeed[i] * math.sin(psi[i]) + wind_xy[1]
    live = np.ones(n, dtype=np.bool_)
    dt_first = np.zeros(n)
    dt_next = np.full(n, dt * every)
    # Guidance state (double-buffered) and outputs.
    hd_a, hd_b = np.zeros(n), np.zeros(n)
    has_a, has_b = np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.bool_)
    vx_a = np.zeros((n, m), dtype=np.int8)
    vx_b = np.zeros((n, m), dtype=np.int8)
    xi_a, xi_b = np.zeros(n), np.zeros(n)
    vp_a = np.zeros(n, dtype=np.bool_)
    rad_a, rad_b = np.zeros(n), np.zeros(n)
    ff_a, ff_b = np.zeros(n), np.zeros(n)
    side_a = np.zeros(n, dtype=np.int8)
    side_b = np.zeros(n, dtype=np.int8)
    chk_a, chk_b = np.full(n, -np.inf), np.full(n, -np.inf)
    override = np.zeros(n, dtype=np.bool_)
    has_prev = False
    valid = np.zeros(n, dtype=np.bool_)
    psi_d, u1, u2, u3 = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    gvel = np.zeros((n, 2))
    r_o, th, e, v_i = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    emergency = np.zeros(n, dtype=np.bool_)
    stagnation = np.zeros(n, dtype=np.bool_)
    guard = np.zeros(n, dtype=np.bool_)
    active = np.zeros(n, dtype=np.int64)
    reason = np.zeros(n, dtype=np.int8)
    fs = np.zeros(n)
    turn = np.zeros(n)
    rows = steps + 1
    for k in range(rows):
        t = k * dt
        if k % every == 0:
            dt_k = dt_first if k == 0 else dt_next
            tgt_k = targets[k]
            guidance_kernel(prm, iprm, t, tgt_k, wind_xy, pos, vel, psi, h,
                            h_target, dt_k, live,
                            center0, ovel, bound, eqr, is_circle, circ_r, closed, seg_start,
                            seg_count, seg_a0, seg_b0, seg_ab, seg_inv_len2, seg_len, seg_rot,
                            seg_coef, seg_away, hd_a, has_a, vx_a, xi_a, vp_a, has_prev, rad_a,
                            has_prev, ff_a, has_prev, side_a, chk_a,
                            valid, psi_d, u1, u2, u3, gvel, r_o, th, e, v_i, emergency,
                            stagnation, guard, active, reason, fs,
                            hd_b, has_b, vx_b, xi_b, rad_b, ff_b, override, side_b, chk_b)
            hd_a, hd_b = hd_b, hd_a
            has_a, has_b = has_b, has_a
            vx_a, vx_b = vx_b, vx_a
            xi_a, xi_b = xi_b, xi_a
            rad_a, rad_b = rad_b, rad_a
            ff_a, ff_b = ff_b, ff_a
            side_a, side_b = side_b, side_a
            chk_a, chk_b = chk_b, chk_a
            vp_a[:] = valid
            has_prev = True
        rec = k % record_every == 0
        row = k // record_every
        if rec:
            for i in range(n):
                x_out[row, i] = pos[i, 0]
                y_out[row, i] = pos[i, 1]
                h_out[row, i] = h[i]
                psi_out[row, i] = psi[i]
                reason_out[row, i] = reason[i]
                override_out[row, i] = override[i]
                v0_out[row, i] = fs[i]
        if k < steps:
            wrap = False
            for i in range(n):
                a = min(max(u1[i], lim_vmin[i]), lim_vmax[i])
                w = min(max(u2[i], -lim_wmax[i]), lim_wmax[i])
                c = min(max(u3[i], -lim_climb[i]), lim_climb[i])
                airspeed[i] = a
                turn[i] = w
                gx = a * math.cos(psi[i]) + wind_xy[0]
                gy = a * math.sin(psi[i]) + wind_xy[1]
                pos[i, 0] += gx * dt
                pos[i, 1] += gy * dt
                h[i] += c * dt
                psi[i] = psi[i] + w * dt
                if abs(psi[i]) > math.pi:
                    wrap = True
            for i in range(n):
                if wrap:
                    psi[i] = math.atan2(math.sin(psi[i]), math.cos(psi[i]))
                vel[i, 0] = airspeed[i] * math.cos(psi[i]) + wind_xy[0]
                vel[i, 1] = airspeed[i] * math.sin(psi[i]) + wind_xy[1]
        if rec:
            for i in range(n):
                airspeed_out[row, i] = airspeed[i]
                turn_out[row, i] = turn[i]
