"""companion.backoff: the reconnect backoff both links use (bounds, growth, cap, reset, and a
jitter that is deterministic per seed and differs between seeds)."""

from __future__ import annotations

import random

import pytest

from companion.backoff import Backoff
from companion.bus.client import BACKOFF_INITIAL_S, BACKOFF_MAX_S
from companion.mavlink.stream import RECONNECT_MAX_WALL_S, RECONNECT_MIN_WALL_S


def _delays(b: Backoff, n: int) -> list[float]:
    return [b.next_delay_s() for _ in range(n)]


@pytest.mark.parametrize(("lo", "hi"), [(RECONNECT_MIN_WALL_S, RECONNECT_MAX_WALL_S),
                                        (BACKOFF_INITIAL_S, BACKOFF_MAX_S)])
def test_every_delay_stays_within_the_jittered_base_and_the_cap(lo: float, hi: float) -> None:
    b = Backoff(lo, hi, seed="udp:127.0.0.1:14550")
    for _ in range(200):
        base = b.base_s
        d = b.next_delay_s()
        assert (1.0 - b.jitter) * base <= d <= base <= hi
        assert d >= (1.0 - b.jitter) * lo


def test_the_base_doubles_up_to_the_cap_and_stays_there() -> None:
    b = Backoff(0.5, 5.0, seed="x")
    bases = []
    for _ in range(8):
        bases.append(b.base_s)
        b.next_delay_s()
    assert bases == [0.5, 1.0, 2.0, 4.0, 5.0, 5.0, 5.0, 5.0]


def test_without_jitter_the_delays_are_the_plain_exponential_backoff() -> None:
    assert _delays(Backoff(0.1, 2.0, seed=1, jitter=0.0), 7) == pytest.approx(
        [0.1, 0.2, 0.4, 0.8, 1.6, 2.0, 2.0])


def test_reset_goes_back_to_the_minimum() -> None:
    b = Backoff(0.5, 5.0, seed="x")
    _delays(b, 6)
    assert b.base_s == 5.0
    b.reset()
    assert b.base_s == 0.5
    assert 0.5 * (1.0 - b.jitter) <= b.next_delay_s() <= 0.5


def test_the_same_seed_gives_the_same_delays() -> None:
    seed = "tcp:127.0.0.1:5760"
    assert _delays(Backoff(0.5, 5.0, seed=seed), 20) == _delays(Backoff(0.5, 5.0, seed=seed), 20)


def test_different_seeds_give_different_delays() -> None:
    a = _delays(Backoff(0.5, 5.0, seed="tcp:127.0.0.1:5760"), 20)
    b = _delays(Backoff(0.5, 5.0, seed="tcp:127.0.0.1:5761"), 20)
    assert a != b


def test_the_jitter_does_not_touch_the_global_generator() -> None:
    random.seed(7)
    expected = random.random()
    random.seed(7)
    _delays(Backoff(0.5, 5.0, seed="x"), 10)
    assert random.random() == expected


@pytest.mark.parametrize(("lo", "hi", "kw"), [(0.0, 1.0, {}), (2.0, 1.0, {}),
                                             (0.1, float("inf"), {}), (0.1, 1.0, {"factor": 0.5}),
                                             (0.1, 1.0, {"jitter": 1.0})])
def test_bad_parameters_are_refused(lo: float, hi: float, kw: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        Backoff(lo, hi, seed="x", **kw)
