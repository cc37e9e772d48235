"""Phase keeping: ring gap-balancing, the leader-follower chain, spacing auto, gaps."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from companion.guidance.phase_keeping import (
    chain_phase_errors,
    neighbour_gaps_rad,
    phase_errors,
    resolve_spacing_rad,
    ring_phase_errors,
)

# Distinct phases: with ties, which of two coincident vehicles speeds up depends on order.
phases = st.lists(st.floats(-math.pi, math.pi), min_size=2, max_size=8).filter(
    lambda t: np.min(np.diff(np.sort(t))) > 1e-6)


def test_even_spacing_has_zero_error() -> None:
    for n in (2, 3, 4, 7):
        theta = np.linspace(-math.pi, math.pi, n, endpoint=False) + 0.3
        assert np.allclose(ring_phase_errors(theta), 0.0, atol=1e-12)


def test_ring_error_signs_speed_up_the_vehicle_with_more_room_ahead() -> None:
    # Three vehicles at 0, 100, 220 deg (CCW travel): gaps ahead 100, 120, 140.
    theta = np.radians([0.0, 100.0, 220.0])
    e = np.degrees(ring_phase_errors(theta))
    assert np.allclose(e, [0.5 * (100 - 140), 0.5 * (120 - 100), 0.5 * (140 - 120)])


@given(phases, st.randoms())
def test_ring_law_is_permutation_invariant_and_sums_to_zero(theta: list[float], rnd) -> None:  # type: ignore[no-untyped-def]
    arr = np.array(theta)
    perm = np.array(rnd.sample(range(len(theta)), len(theta)))
    e = ring_phase_errors(arr)
    assert np.allclose(ring_phase_errors(arr[perm]), e[perm])
    assert abs(e.sum()) < 1e-9  # the law only redistributes speed
    assert np.isclose(neighbour_gaps_rad(arr).sum(), 2 * math.pi)


def test_coincident_phases_are_broken_up() -> None:
    e = ring_phase_errors(np.zeros(3))
    assert np.count_nonzero(e) > 0


def test_chain_law_follower_keeps_the_spacing_behind_its_leader() -> None:
    spacing = math.radians(90)
    e = chain_phase_errors(np.radians([100.0, 0.0]), spacing)  # follower 10 deg too far back
    assert e[0] == 0
    assert np.isclose(math.degrees(e[1]), 10.0)


def test_auto_spacing_counts_live_vehicles_only() -> None:
    theta = np.radians([0.0, 90.0, 200.0])
    live = np.array([True, False, True])
    e = phase_errors(theta, live, 1, None, "auto")
    assert e[1] == 0.0
    assert np.isclose(resolve_spacing_rad(None, 2), math.pi)
    # Two live vehicles 200 deg apart: the ring law pulls them to 180.
    assert np.allclose(np.degrees(e[[0, 2]]), [0.5 * (200 - 160), 0.5 * (160 - 200)])


def test_clockwise_orbit_mirrors_the_errors() -> None:
    theta = np.radians([0.0, 100.0, 220.0])
    live = np.ones(3, dtype=bool)
    ccw = phase_errors(theta, live, 1, None, "auto")
    cw = phase_errors(-theta, live, -1, None, "auto")
    assert np.allclose(ccw, cw)


def test_explicit_spacing_other_than_even_uses_the_chain() -> None:
    theta = np.radians([90.0, 0.0])
    e = phase_errors(theta, np.ones(2, dtype=bool), 1, math.radians(90), "auto")
    assert np.allclose(e, 0.0)
    e_ring = phase_errors(theta, np.ones(2, dtype=bool), 1, math.radians(90), "ring")
    assert not np.allclose(e_ring, 0.0)


def test_neighbour_gaps_work_along_the_last_axis() -> None:
    t = np.radians([[0.0, 120.0, 240.0], [10.0, 20.0, 30.0]])
    gaps = np.degrees(neighbour_gaps_rad(t))
    assert np.allclose(gaps[0], 120.0)
    assert np.allclose(gaps[1], [10.0, 10.0, 340.0])
