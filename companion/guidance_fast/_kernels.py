"""Numba kernels of the guidance step and of the simulator's loop (issue 18).

A scalar transcription of companion.guidance.step.guidance_step (the reference): the same
formulas in the same order, with loops over vehicles and obstacles instead of numpy calls.
Everything comes in as a few packed 2-D arrays (the row constants below); outputs are written
into preallocated arrays. Only this module imports numba; the package imports it lazily.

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

# The step's packed arrays (rows of 2-D arrays, one column per vehicle): few arguments, because
# each array argument of a call costs (marshalling and reference counts), in Python and in the
# compiled loop alike.
# scal: the shared inputs.
S_T, S_TX, S_TY, S_TVX, S_TVY, S_WX, S_WY, S_COUNT = 0, 1, 2, 3, 4, 5, 6, 7
# vin (V_COUNT, n) float: the vehicles' inputs.
V_X, V_Y, V_VX, V_VY, V_PSI, V_H, V_HT, V_DT, V_COUNT = 0, 1, 2, 3, 4, 5, 6, 7, 8
# out_f (O_COUNT, n) float: commands, diagnostics and the float state (rows up to O_PUBLIC),
# then the step's float temporaries (F_*).
(O_PSI, O_U1, O_U2, O_U3, O_GVX, O_GVY, O_R, O_THETA, O_E, O_VI, O_FS, O_HD_NEXT, O_XI_NEXT,
 O_RAD_NEXT, O_FF_NEXT, O_CHK_NEXT, O_PUBLIC) = range(17)
# out_b (B_COUNT, n) bool (rows up to B_PUBLIC; then a temporary).
(B_VALID, B_EMERGENCY, B_STAGNATION, B_GUARD, B_HAS_NEXT, B_OVERRIDE, B_PUBLIC, B_AVOID,
 B_COUNT) = (0, 1, 2, 3, 4, 5, 6, 6, 7)
# out_i (N_COUNT, n) int64 (rows up to N_PUBLIC; then the phase sort's temporaries).
N_ACTIVE, N_REASON, N_SIDE_NEXT, N_PUBLIC, N_IDX, N_ORDER, N_COUNT = 0, 1, 2, 3, 3, 4, 5
# The step's temporaries: rows of the output arrays above and of one complex array (tmp_c):
# the sanitised inputs (position, ground velocity, heading, altitude and its target, dt), the
# relative position, the unit field, the obstacle-free demand, the orbit radius flown, the raw
# PI rate, the nominal airspeed, the phase sort's rows. Rows indexed in place rather than
# arrays of their own, because every array allocated or viewed costs atomic reference counts
# and an allocation per step (half of a small fleet's step went to them).
C_P, C_VG, C_ZR, C_FHAT, C_A0, C_COUNT = range(6)
(F_PSI, F_H, F_HD, F_DT, F_RADIUS, F_RATE_RAW, F_U1_NOM, F_MIRROR, F_GAP,
 O_COUNT) = range(O_PUBLIC, O_PUBLIC + 10)
_SORT_INSERTION_MAX = 32  # a fleet up to this size sorts its phases in place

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
def _mag(z):  # type: ignore[no-untyped-def]
    """|z| without libm's hypot (the kernel's hot spot at 28 %): metres and m/s here are far
    from overflow, and the result is within an ulp or two of abs(z)."""
    return math.sqrt(z.real * z.real + z.imag * z.imag)


@njit(cache=True, inline="always")
def _arg(y, x):  # type: ignore[no-untyped-def]
    """atan2(y, x) through atan off the imaginary axis: glibc's atan2 was a third of the
    packed scene's step, atan with a division costs 30 % less; the same to an ulp or two."""
    if x > 0.0:
        return math.atan(y / x)
    if x < 0.0:
        return math.atan(y / x) + (math.pi if y >= 0.0 else -math.pi)
    return math.atan2(y, x)  # zeros and NaN exactly as atan2


@njit(cache=True, inline="always")
def _reaches(p, ocx, ofl, j, t, extra_m, valid):  # type: ignore[no-untyped-def]
    """Obstacle j's bounding circle grown by extra_m holds p (a valid vehicle's position):
    the pair is in reach. Squared distances (no hypot); a pair on the boundary has zero
    weight either way."""
    cj = ocx[0, j] + ocx[1, j] * t
    lim = ofl[0, j] + extra_m
    dx = p.real - cj.real
    dy = p.imag - cj.imag
    return valid and dx * dx + dy * dy < lim * lim


@njit(cache=True, inline="always")
def _unit_field(z, radius, lam):  # type: ignore[no-untyped-def]
    r = _mag(z)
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
def _phase_errors(out_f, out_b, out_i, lam, spacing_cfg, law):  # type: ignore[no-untyped-def]
    """phase_keeping.phase_errors into row O_E (rows O_THETA, B_VALID in; F_MIRROR, F_GAP,
    N_IDX, N_ORDER as scratch)."""
    n = out_f.shape[1]
    for i in range(n):
        out_f[O_E, i] = 0.0
    k = 0
    for i in range(n):
        if out_b[B_VALID, i]:
            out_i[N_IDX, k] = i
            k += 1
    if k < 2:
        return
    for j in range(k):
        out_f[F_MIRROR, j] = out_f[O_THETA, out_i[N_IDX, j]] * lam
    if _uses_ring(spacing_cfg, k, law):
        # A stable argsort of the mirrored phases (numpy's mergesort, the reference's order).
        if k <= _SORT_INSERTION_MAX:
            for j in range(k):
                o = j
                v = out_f[F_MIRROR, j]
                while o > 0 and out_f[F_MIRROR, out_i[N_ORDER, o - 1]] > v:
                    out_i[N_ORDER, o] = out_i[N_ORDER, o - 1]
                    o -= 1
                out_i[N_ORDER, o] = j
        else:
            order = np.argsort(out_f[F_MIRROR, :k], kind="mergesort")
            for j in range(k):
                out_i[N_ORDER, j] = order[j]
        for j in range(k - 1):
            out_f[F_GAP, j] = (out_f[F_MIRROR, out_i[N_ORDER, j + 1]]
                               - out_f[F_MIRROR, out_i[N_ORDER, j]])
        out_f[F_GAP, k - 1] = (out_f[F_MIRROR, out_i[N_ORDER, 0]] + TWO_PI
                               - out_f[F_MIRROR, out_i[N_ORDER, k - 1]])
        for j in range(k):
            behind = out_f[F_GAP, k - 1] if j == 0 else out_f[F_GAP, j - 1]
            out_f[O_E, out_i[N_IDX, out_i[N_ORDER, j]]] = 0.5 * (out_f[F_GAP, j] - behind)
    else:
        spacing = TWO_PI / max(k, 1) if math.isnan(spacing_cfg) else spacing_cfg
        for j in range(1, k):
            diff = out_f[F_MIRROR, j - 1] - out_f[F_MIRROR, j] - spacing
            out_f[O_E, out_i[N_IDX, j]] = math.atan2(math.sin(diff), math.cos(diff))


@njit(cache=True, inline="always")
def _turn_to(psi, target, side):  # type: ignore[no-untyped-def]
    """safety.turn_to: the angle to turn on ``side``; a heading just past is reached."""
    alpha = (side * (target - psi)) % TWO_PI  # float %: Python's, the same as np.mod's
    if alpha > TWO_PI - _OVERSHOOT_RAD:
        alpha -= TWO_PI
    return alpha


@njit(cache=True)
def _clearance_at(x, t_s, margin, ocx, ofl, obo, oin, scx, sfl):  # type: ignore[no-untyped-def]
    """safety.clearance_at for one point at its own mission time (+inf without obstacles)."""
    out = math.inf
    for j in range(ocx.shape[1]):
        off = ocx[1, j] * t_s
        if obo[0, j]:
            rel = x - (ocx[0, j] + off)
            d = math.sqrt(rel.real * rel.real + rel.imag * rel.imag) - (ofl[2, j] + margin)
        else:
            s0 = oin[0, j]
            dmin = math.inf
            cross = 0
            for s in range(s0, s0 + oin[1, j]):
                pa = x - (scx[0, s] + off)
                ab = scx[2, s]
                tt = min(max((pa * ab.conjugate()).real * sfl[0, s], 0.0), 1.0)
                fn = pa - tt * ab
                dist2 = fn.real * fn.real + fn.imag * fn.imag
                if dist2 < dmin or s == s0:
                    dmin = dist2  # squared until the end (no hypot per segment)
                yy = pa.imag
                yb = x.imag - (scx[1, s] + off).imag
                side = pa.real * ab.imag - yy * ab.real
                if ((yy < 0) != (yb < 0)) and ((side < 0) == (ab.imag > 0)):
                    cross += 1
            dmin = math.sqrt(dmin)
            d = (-dmin if (obo[1, j] and cross % 2 == 1) else dmin) - margin
        out = min(out, d)
    return out


@njit(cache=True)
def _escape_clearance(p0, psi0, target, side, speed, wind, turn_rate, n_tau, tau_step,
                      straight_s, t0,
                      margin, ocx, ofl, obo, oin, scx, sfl, stop_below):  # type: ignore[no-untyped-def]
    """The smallest clearance along the escape E_side to ``target`` from (p0, psi0) at t0
    (safety.escape_points then clearance_at, at the offsets ``tau``); it stops at the first
    sample below ``stop_below`` (then only "below" is exact: all a pass/fail check needs)."""
    alpha = max(_turn_to(psi0, target, side), 0.0)
    t_turn = alpha / turn_rate
    radius = speed / turn_rate
    e0 = cmath.exp(1j * psi0)
    head = speed * cmath.exp(1j * target)
    best = math.inf
    for k in range(n_tau):
        tau_k = k * tau_step
        tk = min(tau_k, t_turn + straight_s)
        tt = min(tk, t_turn)
        psi_t = psi0 + side * turn_rate * tt
        arc = -1j * side * radius * (cmath.exp(1j * psi_t) - e0)
        pt = p0 + arc + head * (tk - tt) + wind * tk
        c = _clearance_at(pt, t0 + tau_k, margin, ocx, ofl, obo, oin, scx, sfl)
        if c < best or k == 0:
            best = c
        if best < stop_below:
            break
    return best


@njit(cache=True)
def _safety_filter(prm, t, p, psi, vg, wind, lat, normal, threat_v, u1n, u2n, psi_nom, n_tau,
                   tau_step,
                   ocx, ofl, obo, oin, scx, sfl):  # type: ignore[no-untyped-def]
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
            v = _escape_clearance(p_r, psi_r, tgt, s, speed, wind, w, n_tau, tau_step, straight,
                                  t_r,
                                  margin, ocx, ofl, obo, oin, scx, sfl, need)
            if not v < need:
                return False, psi, u1n, 0, False
    # Act: the best escape from now; columns (psi_d, L), (psi_d, R), (psi_esc, L), (psi_esc, R).
    now = np.empty(4)
    for col in range(4):
        tgt = target0 if col < 2 else target1
        s = 1.0 if col % 2 == 0 else -1.0
        now[col] = _escape_clearance(p, psi, tgt, s, speed, wind, w, n_tau, tau_step, straight, t,
                                     margin,
                                     ocx, ofl, obo, oin, scx, sfl,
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


def _guidance(prm, iprm, scal, vin, live, prev_f, prev_b, prev_i, vortex_in, has_prev,
              ocx, ofl, obo, oin, scx, sfl, out_f, out_b, out_i, vortex_out):  # type: ignore[no-untyped-def]
    """One guidance step (see the module docstring and the row constants); every output row
    is overwritten. The state comes in as the previous step's outputs (``prev_*``, read only
    where ``has_prev``): a caller double-buffers two output sets and swaps them."""
    t_s = scal[S_T]
    has_valid_prev = has_radius_prev = has_ff_prev = has_prev
    n = vin.shape[1]
    m = ocx.shape[1]
    rd = prm[P_RD]
    lam = prm[P_LAM]
    v_min, v_max = prm[P_VMIN], prm[P_VMAX]
    use_pi = iprm[I_PI] != 0

    # Sanitise.
    shared_sum = 0.0
    for k in range(S_COUNT):
        shared_sum += scal[k]
    shared_ok = math.isfinite(shared_sum)
    if shared_ok:
        p_t = complex(scal[S_TX], scal[S_TY])
        v_t = complex(scal[S_TVX], scal[S_TVY])
        wind = complex(scal[S_WX], scal[S_WY])
        t = t_s
    else:
        p_t = complex(0.0, 0.0)
        v_t = complex(0.0, 0.0)
        wind = complex(0.0, 0.0)
        t = 0.0
    tmp_c = np.empty((C_COUNT, n), dtype=np.complex128)
    out_f[F_RATE_RAW, :] = 0.0
    n_live = 0
    for i in range(n):
        s = (vin[V_X, i] + vin[V_Y, i] + vin[V_VX, i] + vin[V_VY, i] + vin[V_PSI, i] + vin[V_H, i]
             + vin[V_HT, i] + vin[V_DT, i])
        fin = shared_ok and math.isfinite(s)
        if fin:
            tmp_c[C_P, i] = complex(vin[V_X, i], vin[V_Y, i])
            tmp_c[C_VG, i] = complex(vin[V_VX, i], vin[V_VY, i])
            out_f[F_PSI, i] = vin[V_PSI, i]
            out_f[F_H, i] = vin[V_H, i]
            out_f[F_HD, i] = vin[V_HT, i]
            out_f[F_DT, i] = vin[V_DT, i]
        else:
            tmp_c[C_P, i] = 0.0
            tmp_c[C_VG, i] = 0.0
            out_f[F_PSI, i] = 0.0
            out_f[F_H, i] = 0.0
            out_f[F_HD, i] = 0.0
            out_f[F_DT, i] = 0.0
        out_b[B_VALID, i] = live[i] and fin
        if out_b[B_VALID, i]:
            n_live += 1

    for i in range(n):
        tmp_c[C_ZR, i] = tmp_c[C_P, i] - p_t
        out_f[O_R, i] = _mag(tmp_c[C_ZR, i])
        out_f[O_THETA, i] = math.atan2(tmp_c[C_ZR, i].imag, tmp_c[C_ZR, i].real)
        out_b[B_GUARD, i] = out_f[O_R, i] < prm[P_GUARD]

    _phase_errors(out_f, out_b, out_i, lam, prm[P_SPACING], iprm[I_LAW])
    c_air = v_t - wind
    v0_adapted, orbit_code = _orbit_field_speed(prm[P_V0], abs(c_air), v_min, v_max)
    v0 = v0_adapted if iprm[I_ADAPT] else prm[P_V0]

    # Phase control, field, obstacle-free demand.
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
            raw = k_n * (prm[P_KV] * out_f[O_E, i] + prev_f[O_XI_NEXT, i])
            out_f[F_RATE_RAW, i] = raw
            rate = min(max(raw, -u_max), u_max)
            fh = _unit_field(tmp_c[C_ZR, i], rd, lam)
            fc = (fh * c_air.conjugate()).real
            q = max(c2 - fc * fc, 0.0)
            lo = -fc + math.sqrt(max(vlo2 - q, 0.0))
            hi = max(-fc + math.sqrt(max(vhi2 - q, 0.0)), 0.0)
            vi = min(max(rd * (w0 + rate), lo), hi)
            if out_b[B_VALID, i]:
                r_prev = (prev_f[O_RAD_NEXT, i] if (prev_b[B_HAS_NEXT, i] and has_radius_prev)
                          else rd)
                if prm[P_RMAX] <= 0:
                    rad = rd
                else:
                    want = vi / max(w0 + rate, 1e-6 * w0)
                    span = max(prm[P_RON] - prm[P_ROFF], 1e-9)
                    sigma = min(max((abs(out_f[O_E, i]) - prm[P_ROFF]) / span, 0.0), 1.0)
                    target_r = rd + sigma * min(max(want - rd, -prm[P_RMAX]), prm[P_RMAX])
                    step = prm[P_RRATE] * max(out_f[F_DT, i], 0.0)
                    rad = min(max(target_r, r_prev - step), r_prev + step)
            else:
                rad = rd
            out_f[F_RADIUS, i] = rad
            fh = _unit_field(tmp_c[C_ZR, i], rad, lam)
            tmp_c[C_FHAT, i] = fh
            fc = (fh * c_air.conjugate()).real
            q = max(c2 - fc * fc, 0.0)
            lo = -fc + math.sqrt(max(vlo2 - q, 0.0))
            hi = max(-fc + math.sqrt(max(vhi2 - q, 0.0)), 0.0)
            out_f[O_VI, i] = min(max(rd * (w0 + rate), lo), hi)
    else:
        for i in range(n):
            out_f[O_VI, i] = _clip(v0 + prm[P_KV] * rd * out_f[O_E, i], v_min, v_max)
            out_f[F_RADIUS, i] = rd
            tmp_c[C_FHAT, i] = _unit_field(tmp_c[C_ZR, i], rd, lam)
    for i in range(n):
        tmp_c[C_A0, i] = v_t + out_f[O_VI, i] * tmp_c[C_FHAT, i] - wind
        out_f[F_U1_NOM, i] = _clip(_mag(tmp_c[C_A0, i]), v_min, v_max)

    # Obstacles: which pairs are in reach (bounding circles), the fleet-wide flags.
    any_in_reach = False
    # The safety filter needs every obstacle it can meet within its horizon: a wider prefilter
    # (pairs beyond window_off_m get zero weight, so the sources are the same).
    b_sf = iprm[I_SF] != 0
    sf_reach = prm[P_WOFF]
    if b_sf and m > 0:
        o_speed = 0.0
        for j in range(m):
            o_speed = max(o_speed, abs(ocx[1, j]))
        sf_reach = (v_max + o_speed + abs(wind)) * (prm[P_SF_HORIZON] + prm[P_SF_REACTION])
    reach_m = max(sf_reach, prm[P_WOFF])
    # The escape samples k * dt_s, k < n_tau: np.arange(0, horizon + dt_s / 2, dt_s) of the
    # reference without its allocation.
    tau_step = prm[P_SF_SAMPLE]
    n_tau = math.ceil((prm[P_SF_HORIZON] + 0.5 * tau_step) / tau_step) if b_sf else 0
    for i in range(n):
        out_b[B_AVOID, i] = False
    for j in range(m):
        for i in range(n):
            if _reaches(tmp_c[C_P, i], ocx, ofl, j, t, prm[P_MARGIN] + reach_m,
                        out_b[B_VALID, i]):
                any_in_reach = True
                break
        if any_in_reach:
            break
    dense = n * scx.shape[1] <= DENSE_LIMIT_ELEMENTS
    v_max_valid = prm[P_V0]
    for i in range(n):
        if out_b[B_VALID, i] and out_f[O_VI, i] > v_max_valid:
            v_max_valid = out_f[O_VI, i]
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
        bp = tmp_c[C_P, i]
        ba0 = tmp_c[C_A0, i]
        bu1 = out_f[F_U1_NOM, i]
        ba = ba0
        b_prev = prev_f[O_HD_NEXT, i] if prev_b[B_HAS_NEXT, i] else out_f[F_PSI, i]
        b_em = False
        b_escape = complex(0.0, 0.0)
        b_active = 0
        b_deep_c = math.inf
        b_deep_n = complex(0.0, 0.0)
        b_deep_j = 0
        if any_in_reach:
            for j in range(m):
                b_reach = _reaches(bp, ocx, ofl, j, t, prm[P_MARGIN] + reach_m,
                                   out_b[B_VALID, i])
                if not b_reach and (out_b[B_VALID, i] or not (obo[0, j] or dense)):
                    # Out of reach: the reference skips the pair or gives it zero weight.
                    vortex_out[i, j] = 0 if b_kg > 0 else vortex_in[i, j]
                    if j == 0:
                        b_deep_c = math.inf
                        b_deep_n = complex(0.0, 0.0)
                    continue
                bc = math.inf
                bn = complex(0.0, 0.0)
                bs = complex(0.0, 0.0)
                b_off = ocx[1, j] * t
                if obo[0, j]:
                    b_rel = bp - (ocx[0, j] + b_off)
                    b_d = math.sqrt(b_rel.real * b_rel.real + b_rel.imag * b_rel.imag)
                    b_ar = ofl[2, j] + b_margin
                    b_dm = max(b_d, _ON_BOUNDARY_M)
                    bn = b_rel / b_dm if b_d > _ON_BOUNDARY_M else complex(1.0, 0.0)
                    bc = b_d - b_ar
                    bs = (b_ar / b_dm) * bn
                elif dense or b_reach:
                    s0 = oin[0, j]
                    b_dmin = math.inf
                    b_near = complex(0.0, 0.0)
                    b_away = complex(0.0, 0.0)
                    b_cross = 0
                    b_tw = complex(0.0, 0.0)
                    for s in range(s0, s0 + oin[1, j]):
                        pa = bp - (scx[0, s] + b_off)
                        ab = scx[2, s]
                        tt = min(max((pa * ab.conjugate()).real * sfl[0, s], 0.0), 1.0)
                        fn = pa - tt * ab
                        dist = fn.real * fn.real + fn.imag * fn.imag  # squared (see below)
                        zeta = pa * scx[3, s] + 1e-9j
                        # log(zeta / (zeta - L)) without the division and the hypots of
                        # cmath.log: 0.5 log(|zeta|^2 / |zeta - L|^2) + i arg(zeta conj(zeta - L))
                        zl = zeta - sfl[1, s]
                        w = zeta * zl.conjugate()
                        b_tw += scx[4, s] * complex(
                            0.5 * math.log((zeta.real * zeta.real + zeta.imag * zeta.imag)
                                           / (zl.real * zl.real + zl.imag * zl.imag)),
                            _arg(w.imag, w.real))
                        # obstacles.ray_crosses: p.y - B.y from absolute coordinates
                        yy = pa.imag
                        yb = bp.imag - (scx[1, s] + b_off).imag
                        side = pa.real * ab.imag - yy * ab.real
                        if ((yy < 0) != (yb < 0)) and ((side < 0) == (ab.imag > 0)):
                            b_cross += 1
                        if dist < b_dmin or s == s0:
                            b_dmin = dist
                            b_near = fn
                            b_away = scx[5, s]
                    b_dmin = math.sqrt(b_dmin)
                    b_sign = -1.0 if (obo[1, j] and b_cross % 2 == 1) else 1.0
                    b_nh = b_near / max(b_dmin, 1e-300) if b_dmin > _ON_BOUNDARY_M else b_away
                    bc = b_sign * b_dmin - b_margin
                    bn = b_sign * b_nh
                    bs = b_tw.conjugate()
                bw = _window(bc, b_won, b_woff)
                if b_safe:
                    b_cv = v_t - ocx[1, j]
                    bq = prm[P_SAFE_GAIN] * (v_max_valid + b_wind_abs + math.sqrt(
                        b_cv.real * b_cv.real + b_cv.imag * b_cv.imag))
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
                    b_aeq = ofl[1, j] + b_margin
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
                if kk == i or not (out_b[B_VALID, i] and out_b[B_VALID, kk]):
                    continue
                b_rel2 = bp - tmp_c[C_P, kk]
                b_d2 = _mag(b_rel2)
                b_w2 = _window(b_d2 - sep_r, prm[P_SEP_ON], prm[P_SEP_OFF])
                b_n2 = b_rel2 / b_d2 if b_d2 > 1e-9 else complex(0.0, 0.0)
                b_mag = sep_s * sep_r / max(b_d2, sep_r * 0.1 + 1e-9)
                b_acc += b_w2 * b_mag * b_n2
            ba += b_acc

        # 6. Desired heading.
        b_stag = _mag(ba) < prm[P_STAG] * bu1
        if b_stag or out_b[B_GUARD, i]:  # noqa: SIM108
            b_psi_d = b_prev
        else:
            b_psi_d = math.atan2(ba.imag, ba.real)
        if b_em:
            b_psi_d = math.atan2(b_escape.imag, b_escape.real)

        # 7. Feed-forward.
        b_ffv = 0.0
        if b_ff:
            b_dt = out_f[F_DT, i]
            b_sdt = b_dt if b_dt > 0 else 1.0
            if prev_b[B_HAS_NEXT, i] and b_dt > 0:  # noqa: SIM108
                b_fd = _wrap(b_psi_d - b_prev) / b_sdt
            else:
                b_fd = 0.0
            if use_pi:
                b_alpha = b_dt / (FEEDFORWARD_FILTER_S + max(b_dt, 0.0)) if b_dt > 0 else 1.0
                if has_ff_prev and prev_b[B_HAS_NEXT, i] and b_dt > 0 and b_dt <= 1.0:
                    b_pi = prev_f[O_FF_NEXT, i] + b_alpha * (b_fd - prev_f[O_FF_NEXT, i])
                elif has_ff_prev and prev_b[B_HAS_NEXT, i] and b_dt <= 0:
                    # no time since the last demand: held (guidance.md 12.2)
                    b_pi = prev_f[O_FF_NEXT, i]
                else:
                    b_pi = b_fd
                out_f[O_FF_NEXT, i] = b_pi
                b_ffv = b_pi
            elif b_active > 0:
                b_ffv = b_fd
            else:
                bz = tmp_c[C_ZR, i]
                b_rv = tmp_c[C_VG, i] - v_t
                b_rad = out_f[F_RADIUS, i]
                b_r2 = (bz * bz.conjugate()).real + _TINY
                b_cr = bz.conjugate() * b_rv
                b_rate = b_cr.imag / b_r2 + lam * 2.0 * b_rad * (b_cr.real / math.sqrt(b_r2)) / (
                    b_r2 + b_rad ** 2)
                b_fh = tmp_c[C_FHAT, i]
                b_a2 = (ba0 * ba0.conjugate()).real + _TINY
                b_d3 = (ba0 * b_fh.conjugate()).real
                b_ffv = out_f[O_VI, i] * b_rate * b_d3 / b_a2
            if b_em or b_stag or out_b[B_GUARD, i]:  # noqa: SIM108
                b_ffv = 0.0
            else:
                b_ffv = _clip(b_ffv, -b_wmax, b_wmax)
        b_u2 = _clip(b_ffv + prm[P_KPSI] * _wrap(b_psi_d - out_f[F_PSI, i]), -b_wmax, b_wmax)
        # 8. The safety filter (guidance.md 13) on the nominal command.
        b_over = False
        if b_sf:
            b_lat = prev_i[N_SIDE_NEXT, i]
            b_chk = prev_f[O_CHK_NEXT, i]
            b_age = t - b_chk
            # Due: latched, or the check period is over (or time went back).
            b_due = b_lat != 0 or not (b_age < prm[P_SF_PERIOD]) or b_age < 0
            out_f[O_CHK_NEXT, i] = t if (out_b[B_VALID, i] and b_due) else b_chk
            b_side = 0
            if (m > 0 and out_b[B_VALID, i] and not b_em and b_due and any_in_reach
                    and b_deep_c < sf_reach):
                b_over, b_head, b_speed, b_side, b_inf = _safety_filter(
                    prm, t, bp, out_f[F_PSI, i], tmp_c[C_VG, i], wind, b_lat, b_deep_n,
                    ocx[1, b_deep_j], bu1,
                    b_u2, b_psi_d, n_tau, tau_step, ocx, ofl, obo, oin, scx, sfl)
                if b_over:
                    out_b[B_AVOID, i] = b_inf
                    b_psi_d = b_head
                    bu1 = b_speed
                    b_u2 = _clip(prm[P_KPSI] * _wrap(b_psi_d - out_f[F_PSI, i]), -b_wmax, b_wmax)
            out_i[N_SIDE_NEXT, i] = b_side
        else:
            out_i[N_SIDE_NEXT, i] = 0
            out_f[O_CHK_NEXT, i] = prev_f[O_CHK_NEXT, i]
        out_b[B_OVERRIDE, i] = b_over
        out_f[O_PSI, i] = b_psi_d
        out_f[O_U1, i] = bu1
        out_f[O_U2, i] = b_u2
        out_b[B_EMERGENCY, i] = b_em
        out_b[B_STAGNATION, i] = b_stag
        out_i[N_ACTIVE, i] = b_active

    # 8. Commands, placeholders, the new state.
    live_changed = not has_valid_prev
    if use_pi and has_valid_prev:
        for i in range(n):
            if out_b[B_VALID, i] != prev_b[B_VALID, i]:
                live_changed = True
                break
    climb = prm[P_CLIMB]
    for i in range(n):
        out_f[O_U3, i] = _clip(prm[P_KH] * (out_f[F_HD, i] - out_f[F_H, i]), -climb, climb)
        if out_b[B_VALID, i]:
            g = out_f[O_U1, i] * cmath.exp(1j * out_f[O_PSI, i]) + wind
            out_f[O_GVX, i] = g.real
            out_f[O_GVY, i] = g.imag
            out_i[N_REASON, i] = (orbit_code | AVOIDANCE) if out_b[B_AVOID, i] else orbit_code
            out_f[O_FS, i] = v0
            out_f[O_HD_NEXT, i] = out_f[O_PSI, i]
        else:
            out_f[O_PSI, i] = out_f[F_PSI, i]
            out_f[O_U1, i] = v_min
            out_f[O_U2, i] = 0.0
            out_f[O_U3, i] = 0.0
            out_f[O_GVX, i] = 0.0
            out_f[O_GVY, i] = 0.0
            out_b[B_EMERGENCY, i] = False
            out_b[B_STAGNATION, i] = False
            out_b[B_GUARD, i] = False
            out_i[N_ACTIVE, i] = 0
            out_i[N_REASON, i] = 0
            out_f[O_FS, i] = 0.0
            out_f[O_HD_NEXT, i] = prev_f[O_HD_NEXT, i]
            out_f[O_FF_NEXT, i] = prev_f[O_FF_NEXT, i] if has_ff_prev else 0.0
        out_b[B_HAS_NEXT, i] = prev_b[B_HAS_NEXT, i] or out_b[B_VALID, i]
        if use_pi:
            off_orbit = abs(out_f[O_R, i] - out_f[F_RADIUS, i]) > prm[P_RZONE]
            freeze = (out_i[N_ACTIVE, i] > 0 or out_b[B_EMERGENCY, i] or out_b[B_STAGNATION, i]
                      or out_b[B_GUARD, i] or off_orbit
                      or out_b[B_OVERRIDE, i])
            dti = out_f[F_DT, i]
            reset = (live_changed or dti <= 0 or dti > prm[P_GAP] or not prev_b[B_HAS_NEXT, i]
                     or not out_b[B_VALID, i])
            if reset:
                out_f[O_XI_NEXT, i] = 0.0
            else:
                raw = out_f[F_RATE_RAW, i]
                sgn_e = 1 if out_f[O_E, i] > 0 else (-1 if out_f[O_E, i] < 0 else 0)
                sgn_r = 1 if raw > 0 else (-1 if raw < 0 else 0)
                sat_out = abs(raw) >= prm[P_UMAX] and sgn_e == sgn_r
                grow = ((not sat_out) and (not freeze) and dti > 0
                        and abs(out_f[O_E, i]) <= prm[P_EZONE])
                step = prm[P_KI] * out_f[O_E, i] * max(dti, 0.0) if grow else 0.0
                lim = prm[P_XIMAX]
                out_f[O_XI_NEXT, i] = min(max(prev_f[O_XI_NEXT, i] + step, -lim), lim)
            out_f[O_RAD_NEXT, i] = out_f[F_RADIUS, i] if out_b[B_VALID, i] else rd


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
def new_buffers(n, m):  # type: ignore[no-untyped-def]
    """One set of the step's outputs (the state a next step reads): zeros, except the safety
    check time at -inf (never checked)."""
    out_f = np.zeros((O_COUNT, n))
    for i in range(n):
        out_f[O_CHK_NEXT, i] = -np.inf
    return (out_f, np.zeros((B_COUNT, n), dtype=np.bool_), np.zeros((N_COUNT, n), dtype=np.int64),
            np.zeros((n, m), dtype=np.int8))


@njit(cache=True)
def simulate_kernel(prm, iprm, every, dt, steps, targets, wind_xy, pos, psi, h, airspeed,
                    h_target, lim_vmin, lim_vmax, lim_wmax, lim_climb,
                    ocx, ofl, obo, oin, scx, sfl, record_every,
                    x_out, y_out, h_out, psi_out, airspeed_out, turn_out, reason_out,
                    override_out, v0_out):  # type: ignore[no-untyped-def]
    """The simulator's loop (sim.world.simulator.simulate) with the guidance kernel: row k of
    the outputs is step k * record_every. ``pos`` (n, 2), ``psi``, ``h``, ``airspeed`` are the
    fleet's state (updated in place); ``targets`` (rows, 4) the target state at every step."""
    n = psi.shape[0]
    m = ocx.shape[1]
    vin = np.zeros((V_COUNT, n))
    scal = np.zeros(S_COUNT)
    scal[S_WX] = wind_xy[0]
    scal[S_WY] = wind_xy[1]
    for i in range(n):
        vin[V_HT, i] = h_target[i]
    live = np.ones(n, dtype=np.bool_)
    # Two output sets, swapped every step: the last one is the next step's state.
    fa, ba, ia, va = new_buffers(n, m)
    fb, bb, ib, vb = new_buffers(n, m)
    has_prev = False
    turn = np.zeros(n)
    rows = steps + 1
    for k in range(rows):
        t = k * dt
        if k % every == 0:
            scal[S_T] = t
            for c in range(4):
                scal[S_TX + c] = targets[k, c]
            for i in range(n):
                vin[V_X, i] = pos[i, 0]
                vin[V_Y, i] = pos[i, 1]
                vin[V_VX, i] = airspeed[i] * math.cos(psi[i]) + wind_xy[0]
                vin[V_VY, i] = airspeed[i] * math.sin(psi[i]) + wind_xy[1]
                vin[V_PSI, i] = psi[i]
                vin[V_H, i] = h[i]
                vin[V_DT, i] = 0.0 if k == 0 else dt * every
            guidance_kernel(prm, iprm, scal, vin, live, fa, ba, ia, va, has_prev,
                            ocx, ofl, obo, oin, scx, sfl, fb, bb, ib, vb)
            fa, fb = fb, fa
            ba, bb = bb, ba
            ia, ib = ib, ia
            va, vb = vb, va
            has_prev = True
        # fa, ba, ia: the commands in force (the last step's outputs).
        rec = k % record_every == 0
        row = k // record_every
        if rec:
            for i in range(n):
                x_out[row, i] = pos[i, 0]
                y_out[row, i] = pos[i, 1]
                h_out[row, i] = h[i]
                psi_out[row, i] = psi[i]
                reason_out[row, i] = ia[N_REASON, i]
                override_out[row, i] = ba[B_OVERRIDE, i]
                v0_out[row, i] = fa[O_FS, i]
        if k < steps:
            wrap = False
            for i in range(n):
                a = min(max(fa[O_U1, i], lim_vmin[i]), lim_vmax[i])
                w = min(max(fa[O_U2, i], -lim_wmax[i]), lim_wmax[i])
                c = min(max(fa[O_U3, i], -lim_climb[i]), lim_climb[i])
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
            if wrap:
                for i in range(n):
                    psi[i] = math.atan2(math.sin(psi[i]), math.cos(psi[i]))
        if rec:
            for i in range(n):
                airspeed_out[row, i] = airspeed[i]
                turn_out[row, i] = turn[i]
