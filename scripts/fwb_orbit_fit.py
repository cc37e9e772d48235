"""The rate-matched orbit of formulation B (docs/guidance.md 8.4): its geometric gap error and
peak heading rate, and the Nelder-Mead fit of its shift and shape coefficients.

A path flown exactly along the orbit at constant airspeed v0 (relative velocity along the
orbit's tangent, the construction (1.8)); the gap error is that of n copies of the path shifted
by T / n in time. `python scripts/fwb_orbit_fit.py` prints the table of 8.4;
`--fit Q` fits (g, a_2) at q = Q."""

from __future__ import annotations

import argparse
import math

import numpy as np

V0, RD = 20.0, 300.0


def path_metrics(q: float, g: float, a2: float, g2: float = 0.0, normalise: bool = True,
                 ns: tuple[int, ...] = (3, 5), points: int = 1440) -> tuple[float, float, float,
                                                                            float]:
    """(gap error deg, range min m, range max m, peak heading rate rad/s) of the orbit
    o = i c_hat r_d g q (1 + g2 q^2) / kappa, R = r_d (1 + a2 q^2 cos 2 alpha') / kappa."""
    cm = q * V0
    c = 1j * cm  # c along +y; orbit counter-clockwise
    kappa = 1.0 - a2 * q * q if normalise else 1.0
    o = 1j * (c / cm) * RD * g * q * (1.0 + g2 * q * q) / kappa
    al = np.linspace(0, 2 * np.pi, points, endpoint=False)
    r_shape = RD * (1.0 + a2 * q * q * np.cos(2 * (al - np.pi / 2))) / kappa
    z = o + r_shape * np.exp(1j * al)
    dz = np.roll(z, -1) - np.roll(z, 1)
    tangent = dz / np.abs(dz)
    c_t = (c * np.conj(tangent)).real
    s = -c_t + np.sqrt(np.maximum(V0 ** 2 - (cm ** 2 - c_t ** 2), 0.0))
    dt = np.abs(np.roll(z, -1) - z) / (0.5 * (s + np.roll(s, -1)))
    t = np.concatenate([[0.0], np.cumsum(dt)])
    period = t[-1]
    theta = np.unwrap(np.angle(np.append(z, z[0])))
    dev = theta - (theta[-1] - theta[0]) / period * t
    psi = np.unwrap(np.angle(s * tangent + c))
    psi_dot = np.diff(np.append(psi, psi[0] + 2 * np.pi)) / dt
    tt = np.linspace(0, period, 1500, endpoint=False)
    d0 = np.interp(tt, t, dev)
    worst = 0.0
    for n in ns:
        gap = np.interp((tt + period / n) % period, t, dev) - d0
        worst = max(worst, math.degrees(float(np.abs(gap - gap.mean()).max())))
    r = np.abs(z)
    return worst, float(r.min()), float(r.max()), float(np.abs(psi_dot).max())


def nelder_mead(f, x0: list[float], step: float = 0.05, iters: int = 600) -> np.ndarray:  # type: ignore[no-untyped-def]
    pts = [np.array(x0, float)] + [np.array(x0, float) + step * np.eye(len(x0))[i]
                                   for i in range(len(x0))]
    vals = [f(p) for p in pts]
    for _ in range(iters):
        order = np.argsort(vals)
        pts, vals = [pts[i] for i in order], [vals[i] for i in order]
        cen = np.mean(pts[:-1], axis=0)
        xr = 2 * cen - pts[-1]
        fr = f(xr)
        if fr < vals[0]:
            xe = 3 * cen - 2 * pts[-1]
            fe = f(xe)
            pts[-1], vals[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < vals[-2]:
            pts[-1], vals[-1] = xr, fr
        else:
            xc = 0.5 * (cen + pts[-1])
            fc = f(xc)
            if fc < vals[-1]:
                pts[-1], vals[-1] = xc, fc
            else:
                pts = [pts[0]] + [0.5 * (p + pts[0]) for p in pts[1:]]
                vals = [vals[0]] + [f(p) for p in pts[1:]]
    return pts[int(np.argmin(vals))]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--fit", type=float, default=None, metavar="Q")
    a = p.parse_args()
    if a.fit is not None:
        q = a.fit

        def cost(x: np.ndarray) -> float:
            w, lo, hi, _ = path_metrics(q, x[0], x[1], normalise=False)
            return w + 0.005 * max(hi - RD, RD - lo)

        x = nelder_mead(cost, [1.0, 0.0])
        x = nelder_mead(cost, list(x), step=0.01)
        print(f"q={q}: g={x[0]:.4f} a_2={x[1]:.3f}", path_metrics(q, x[0], x[1], normalise=False))
        return
    for q in (0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.55, 0.6):
        w, lo, hi, pd = path_metrics(q, 1.0, -0.5, -0.25)
        wc, _, _, pdc = path_metrics(q, 1.0, 0.0, 0.0, normalise=False)
        print(f"q={q:.2f}  (8.1): gap {w:5.2f} deg, range {lo:.0f}-{hi:.0f} m, peak heading rate "
              f"{pd:.3f} rad/s | shifted circle: gap {wc:5.2f} deg, {pdc:.3f} rad/s")


if __name__ == "__main__":
    main()
