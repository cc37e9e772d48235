"""Exploration of formulation B phase keeping (docs/guidance.md 8.4), in a bare target-frame
kinematic sim: relative position z, heading psi, dz/dt = v0 e(psi) - c, c = v_t - W constant,
the heading loop of the companion presets (K_psi 1/s, finite-difference feed-forward, 20 Hz).

Laws: ``weave`` (the tangential relative speed (omega* + K e_i) r demanded, the radial component
the constant airspeed forces taken in or out with a hysteresis ``--band`` on the range, ``--lead``
the turn-aware anticipation; rejected: 53-147 deg), ``B`` (the plain construction (1.8), no phase
keeping) and ``offset`` (the rate-matched orbit (8.1) with B's radius law, ``--g`` its shift,
``--a2`` / ``--gc`` its coefficients, ``--sc`` an extra scale). Vehicles start near the circle,
spaced 2 pi / n with 0.3 rad of noise. Prints the worst neighbour-gap error and the range error
over the last 100 s of 600 s, e.g. ``--law offset --n 5 --k 0.02``."""
from __future__ import annotations

import argparse
import math

import numpy as np

from companion.guidance.lyapunov_field import unit_field
from companion.guidance.phase_keeping import neighbour_gaps_rad, ring_phase_errors


def run(n: int, c: complex, *, v0: float = 20.0, rd: float = 300.0, wmax: float = 0.2,
        margin: float = 2.0, k: float = 0.01, band: float = 20.0, t_end: float = 600.0,
        dt: float = 0.05, kpsi: float = 1.0, lead: float = 1.0, seed: int = 0,
        law: str = "weave", g: float = 1.0, dmax: float = 45.0, a2: float = -0.5,
        gc: float = -0.25, slope_fix: bool = True, sc: float = 1.0) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    th0 = np.arange(n) * 2 * math.pi / n + rng.normal(0, 0.3, n)
    z = (rd + rng.normal(0, 20, n)) * np.exp(1j * th0)
    f = unit_field(z, rd, 1)
    psi = np.angle(f * 20 + c)
    s = np.zeros(n)
    prev = psi.copy()
    steps = int(t_end / dt)
    gaps_err, rerr = [], []
    cn_abs = abs(c)
    q2 = (abs(c) / v0) ** 2
    offset = sc * g * (1 + gc * q2) * 1j * c * rd / v0
    omega_star = max(v0 - cn_abs - margin, 1.0) / rd
    for kstep in range(steps):
        t = kstep * dt
        r = np.abs(z)
        th = np.angle(z)
        e = ring_phase_errors(th)
        f = unit_field(z, rd, 1)
        nrm = -1j * f
        cf = (c * np.conj(f)).real
        cnn = (c * np.conj(nrm)).real
        alpha = -cf + np.sqrt(np.maximum(cf * cf - abs(c) ** 2 + v0 * v0, 0))
        a_b = c + alpha * f
        if law == "B":
            a = a_b
        elif law == "offset":
            zc = z - offset
            rad = sc * np.clip(rd * v0 / np.maximum(v0 + k * rd * e, 1e-6), rd - dmax, rd + dmax)
            ap = np.angle(zc / (c / abs(c)))
            shape = 1 + a2 * q2 * np.cos(2 * ap)
            slope = -2 * a2 * q2 * np.sin(2 * ap)  # R'/R_base
            rad = rad * shape
            fo = unit_field(zc, rad, 1)
            if slope_fix:
                rot = shape - 1j * slope
                fo = fo * rot / np.abs(rot)
            cfo = (c * np.conj(fo)).real
            al = -cfo + np.sqrt(np.maximum(cfo * cfo - abs(c) ** 2 + v0 * v0, 0))
            a = c + al * fo
        else:
            v_i = (omega_star + k * e) * r
            weave = v_i < alpha
            af = np.clip(v_i + cf, -v0, v0)
            q = np.sqrt(np.maximum(v0 * v0 - af * af, 0))
            # latch: entering the weave on the continuous root
            s = np.where(weave & (s == 0), np.where(cnn >= 0, 1.0, -1.0), np.where(weave, s, 0))
            un = s * q - cnn  # lateral relative velocity (outward)
            dr = r - rd
            # turn-aware: radial distance the reversal takes, R (1 - cos chi) ~ as a lead
            chi = np.arccos(np.clip(af / v0, -1, 1))
            reach = lead * (v0 / wmax) * (1 - np.cos(chi)) * 0.5
            out_fix = (dr + reach > band) & (un > 0)
            in_fix = (dr - reach < -band) & (un < 0)
            s = np.where(weave & out_fix, -1.0, s)
            s = np.where(weave & in_fix, 1.0, s)
            a = np.where(weave, af * f + s * q * nrm, a_b)
        psi_d = np.angle(a)
        ff = np.clip(np.angle(np.exp(1j * (psi_d - prev))) / dt, -wmax, wmax) if kstep else 0
        prev = psi_d
        u2 = np.clip(ff + kpsi * np.angle(np.exp(1j * (psi_d - psi))), -wmax, wmax)
        # integrate at dt/2 twice
        for _ in range(2):
            psi = psi + u2 * dt / 2
            z = z + (v0 * np.exp(1j * psi) - c) * dt / 2
        if t >= t_end - 100:
            g = neighbour_gaps_rad(np.sort(np.angle(z)))
            gaps_err.append(np.max(np.abs(g - 2 * math.pi / n)))
            rerr.append(np.max(np.abs(np.abs(z) - rd)))
    return {"gap_err_deg": math.degrees(max(gaps_err)), "range_err_max_m": max(rerr),
            "range_err_mean_m": float(np.mean(rerr))}


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=3)
    p.add_argument("--c", type=float, nargs=2, default=[0.0, 10.0])
    p.add_argument("--law", default="weave")
    p.add_argument("--margin", type=float, default=2.0)
    p.add_argument("--k", type=float, default=0.01)
    p.add_argument("--band", type=float, default=20.0)
    p.add_argument("--lead", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--g", type=float, default=1.0)
    p.add_argument("--dmax", type=float, default=45.0)
    p.add_argument("--a2", type=float, default=-0.5)
    p.add_argument("--gc", type=float, default=-0.25)
    p.add_argument("--sc", type=float, default=1.0)
    a = p.parse_args()
    print(run(a.n, complex(*a.c), law=a.law, margin=a.margin, k=a.k, band=a.band,
              lead=a.lead, seed=a.seed, g=a.g, dmax=a.dmax, a2=a.a2, gc=a.gc, sc=a.sc))
