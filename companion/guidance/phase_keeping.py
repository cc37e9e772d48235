"""Phase keeping: space the vehicles around the loiter circle by modulating their speed.

References: Frew, Lawrence & Morris 2008 (two-vehicle speed law); docs/guidance.md 1.6 (the
laws, their time constants and the reading of K_v). With phases mirrored by the orbit sense::

    v_i = v0 + K_v r_d e_i                                                   (eq. 1.10)
    ring:  e_i = 1/2 [ mod2pi(theta'_ahead - theta'_i) - mod2pi(theta'_i - theta'_behind) ]
    chain: e_1 = 0,  e_i = wrap(theta'_{i-1} - theta'_i - spacing)

Ring spaces any n evenly (2 pi / n); chain keeps other spacings. Only live vehicles take part."""

from __future__ import annotations

import math

import numpy as np

from companion.guidance.arrays import BoolArray, FloatArray
from companion.guidance.params import PhaseLaw

TWO_PI = 2.0 * math.pi


def ring_phase_errors(phase_rad: FloatArray) -> FloatArray:
    """Ring gap-balancing errors for phases already mirrored by the orbit sense."""
    n = phase_rad.shape[0]
    if n < 2:
        return np.zeros(n)
    order = np.argsort(phase_rad)
    sorted_phase = phase_rad[order]
    # Sorted differences plus the wrap-around gap: the gaps always sum to 2 pi, even when
    # phases coincide (then the last vehicle sees the whole circle ahead and speeds up).
    # Plain slicing rather than np.diff/np.roll: this runs every step on tiny arrays.
    gap_ahead = np.empty(n)
    np.subtract(sorted_phase[1:], sorted_phase[:-1], out=gap_ahead[:-1])
    gap_ahead[-1] = sorted_phase[0] + TWO_PI - sorted_phase[-1]
    gap_behind = np.empty(n)
    gap_behind[1:] = gap_ahead[:-1]
    gap_behind[0] = gap_ahead[-1]
    errors = np.empty(n)
    errors[order] = 0.5 * (gap_ahead - gap_behind)
    return errors


def chain_phase_errors(phase_rad: FloatArray, spacing_rad: float) -> FloatArray:
    """Leader-follower errors in the given order, for phases mirrored by the orbit sense."""
    n = phase_rad.shape[0]
    errors = np.zeros(n)
    if n >= 2:
        diff = phase_rad[:-1] - phase_rad[1:] - spacing_rad
        errors[1:] = np.arctan2(np.sin(diff), np.cos(diff))
    return errors


def resolve_spacing_rad(spacing_rad: float | None, live_count: int) -> float:
    """The spacing in force: the configured one, or 2 pi / n_live for auto (None)."""
    if spacing_rad is not None:
        return spacing_rad
    return TWO_PI / max(live_count, 1)


def uses_ring(spacing_rad: float | None, live_count: int, law: PhaseLaw) -> bool:
    """Whether ``phase_errors`` applies the ring law for this spacing, live count and law."""
    spacing = resolve_spacing_rad(spacing_rad, live_count)
    return law == "ring" or (law == "auto" and abs(spacing * live_count - TWO_PI) < 1e-6)


def phase_errors(phase_rad: FloatArray, live: BoolArray, orbit_sense: int,
                 spacing_rad: float | None, law: PhaseLaw) -> FloatArray:
    """Phase error of every vehicle (0 for vehicles that are not live).

    Args:
        phase_rad: theta_i about the target (rad), shape (n,).
        live: which vehicles take part, shape (n,).
        orbit_sense: lambda, +1 counter-clockwise.
        spacing_rad: desired neighbour spacing (rad), or None for 2 pi / n_live.
        law: "ring", "chain" or "auto" (ring when the spacing is 2 pi / n_live).
    """
    all_live = bool(live.all())
    n_live = phase_rad.shape[0] if all_live else int(np.count_nonzero(live))
    if n_live < 2:
        return np.zeros(phase_rad.shape[0])
    spacing = resolve_spacing_rad(spacing_rad, n_live)
    use_ring = law == "ring" or (law == "auto" and abs(spacing * n_live - TWO_PI) < 1e-6)
    mirrored = phase_rad * orbit_sense if all_live else phase_rad[live] * orbit_sense
    errors_live = (ring_phase_errors(mirrored) if use_ring
                   else chain_phase_errors(mirrored, spacing))
    if all_live:
        return errors_live
    errors = np.zeros(phase_rad.shape[0])
    errors[live] = errors_live
    return errors


_NETWORK_MAX = 8
"""Up to this many values per row, ``sort_rows`` sorts with a compare-exchange network."""


def sort_rows(a: FloatArray) -> FloatArray:
    """``np.sort(a, axis=-1)``, faster for many short rows without NaN (a fleet's phases at
    every grid time: numpy sorts each row of 3 as a separate call, a few ms per 25 000 rows).

    Odd-even transposition network of np.minimum / np.maximum over whole columns: each output
    is one of the inputs, so the values are those of np.sort (NaN would not sort last: such
    arrays go to np.sort)."""
    n = a.shape[-1]
    if a.ndim != 2 or n < 2 or n > _NETWORK_MAX or a.shape[0] < 64 or np.isnan(a).any():
        out: FloatArray = np.sort(a, axis=-1)
        return out
    cols = [a[:, i] for i in range(n)]
    for sweep in range(n):
        for i in range(sweep % 2, n - 1, 2):
            lo, hi = np.minimum(cols[i], cols[i + 1]), np.maximum(cols[i], cols[i + 1])
            cols[i], cols[i + 1] = lo, hi
    stacked: FloatArray = np.stack(cols, axis=-1)
    return stacked


def neighbour_gaps_rad(phase_rad: FloatArray) -> FloatArray:
    """Gaps between neighbouring phases sorted around the circle (sum 2 pi; 2 pi / n if even).

    The fleet metric of the architecture's metrics contract. Works along the last axis, so a
    (times, n) array gives (times, n) gaps; for n = 1 the gap is 2 pi.
    """
    if phase_rad.shape[-1] == 0:
        return np.zeros(phase_rad.shape)
    s = sort_rows(np.mod(phase_rad, TWO_PI))
    gaps: FloatArray = np.diff(np.concatenate([s, s[..., :1] + TWO_PI], axis=-1), axis=-1)
    return gaps
