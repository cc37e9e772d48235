"""companion.config.geo's scalar conversions are pymap3d's, bit for bit."""

from __future__ import annotations

import random

import pymap3d

from companion.config.geo import GeoOrigin, enu2geodetic, geodetic2enu


def _as_floats(values: tuple[object, ...]) -> tuple[float, ...]:
    return tuple(float(v) for v in values)  # type: ignore[arg-type]


def test_conversions_equal_pymap3d_bit_for_bit() -> None:
    rng = random.Random(14)
    for i in range(4000):
        if i % 2:
            lat0, lon0, h0 = rng.uniform(-89, 89), rng.uniform(-180, 180), rng.uniform(-100, 5e3)
        else:
            lat0, lon0, h0 = 47.397742, 8.545594, 488.0
        s = 10 ** rng.uniform(-2, 4.5)
        e, n, u = rng.uniform(-s, s), rng.uniform(-s, s), rng.uniform(-200, 3000)
        ref = _as_floats(pymap3d.enu2geodetic(e, n, u, lat0, lon0, h0))
        assert enu2geodetic(e, n, u, lat0, lon0, h0) == ref, (e, n, u, lat0, lon0, h0)
        back = _as_floats(pymap3d.geodetic2enu(*ref, lat0, lon0, h0))
        assert geodetic2enu(*ref, lat0, lon0, h0) == back, (ref, lat0, lon0, h0)


def test_pymap3d_special_cases_are_pymap3d_s() -> None:
    """On the polar axis pymap3d takes its isclose branches; the port hands those over."""
    pole = GeoOrigin(lat_deg=90.0, lon_deg=0.0, alt_m=0.0)
    assert pole.to_geodetic(0.0, 0.0, 10.0) == _as_floats(
        pymap3d.enu2geodetic(0.0, 0.0, 10.0, 90.0, 0.0, 0.0))
