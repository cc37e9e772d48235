"""The fleet frame's geodetic origin and conversions between lat/lon and fleet-frame metres.

The fleet frame is ENU about this origin (architecture: Frames contract). Geodesy is
pymap3d's: ``to_enu_m`` / ``to_geodetic`` run pymap3d 3.2's formulas on Python floats, in
pymap3d's operation order and with numpy's functions where math's round differently, so the
results are bit for bit pymap3d's (tests/test_geo.py) at ~1/20 of the per-call cost (the stub
and the companion convert every position message); the rare inputs that take pymap3d's special
cases (a point on the polar axis or at the earth's centre) go to pymap3d itself.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pymap3d
from pydantic import BaseModel, ConfigDict, Field

# WGS-84 as pymap3d.Ellipsoid.from_name("wgs84") holds it
_A_M = 6378137.0
_B_M = 6356752.31424518
_A2 = _A_M**2
_B2 = _B_M**2
_E_M = math.sqrt(_A2 - _B2)
_E2 = np.float64(_E_M) ** 2  # a numpy scalar's ** (pow), as pymap3d computes it
_BA2 = (_B_M / _A_M) ** 2
_LIM_PI2 = math.pi / 2 - float(np.finfo(np.float64).eps)
# numpy's, not math's: these round differently in math for ~0.1-1.5 % of inputs
_atan = np.arctan
_atan2 = np.arctan2
_hypot = np.hypot
_tan = np.tan


def _geodetic2ecef(lat_rad: float, lon_rad: float, alt_m: float) -> tuple[float, float, float]:
    """pymap3d.ecef.geodetic2ecef (radians in)."""
    clat, slat = math.cos(lat_rad), math.sin(lat_rad)
    n = _A2 / float(_hypot(_A_M * clat, _B_M * slat))
    return ((n + alt_m) * clat * math.cos(lon_rad), (n + alt_m) * clat * math.sin(lon_rad),
            (n * _BA2 + alt_m) * slat)


@lru_cache(maxsize=64)
def _frame(lat0_deg: float, lon0_deg: float, h0_m: float
           ) -> tuple[float, float, float, float, float, float, float]:
    """The origin's ECEF point and the sines and cosines of its latitude and longitude."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    return (*_geodetic2ecef(lat0, lon0, h0_m), math.sin(lat0), math.cos(lat0),
            math.sin(lon0), math.cos(lon0))


def geodetic2enu(lat_deg: float, lon_deg: float, h_m: float, lat0_deg: float, lon0_deg: float,
                 h0_m: float) -> tuple[float, float, float]:
    """pymap3d.geodetic2enu on floats."""
    x0, y0, z0, slat0, clat0, slon0, clon0 = _frame(lat0_deg, lon0_deg, h0_m)
    x1, y1, z1 = _geodetic2ecef(math.radians(lat_deg), math.radians(lon_deg), h_m)
    u, v, w = x1 - x0, y1 - y0, z1 - z0
    t = clon0 * u + slon0 * v
    east = -slon0 * u + clon0 * v
    up = clat0 * t + slat0 * w
    north = -slat0 * t + clat0 * w
    return east, north, up


def enu2geodetic(e_m: float, n_m: float, u_m: float, lat0_deg: float, lon0_deg: float,
                 h0_m: float) -> tuple[float, float, float]:
    """pymap3d.enu2geodetic on floats (pymap3d itself for its special cases)."""
    x0, y0, z0, slat0, clat0, slon0, clon0 = _frame(lat0_deg, lon0_deg, h0_m)
    t = clat0 * u_m - slat0 * n_m
    x = x0 + (clon0 * t - slon0 * e_m)
    y = y0 + (slon0 * t + clon0 * e_m)
    z = z0 + (slat0 * u_m + clat0 * n_m)
    # pymap3d.ecef.ecef2geodetic (You 2000), the array branch's arithmetic on one element
    r = math.sqrt(x * x + y * y + z * z)
    r2e2 = float(np.float64(r) ** 2 - _E2)
    u = math.sqrt(0.5 * r2e2 + 0.5 * float(_hypot(r2e2, 2 * _E_M * z)))
    hxy = float(_hypot(x, y))
    if u <= 1e-8 or hxy <= 1e-8:  # pymap3d's isclose(u, 0) | isclose(hxy, 0) cases
        lat, lon, alt = pymap3d.enu2geodetic(e_m, n_m, u_m, lat0_deg, lon0_deg, h0_m)
        return float(lat), float(lon), float(alt)
    hue = float(_hypot(u, _E_M))
    beta = float(_atan(hue / u * z / hxy))
    cb = math.cos(beta)
    beta += ((_B_M * u - _A_M * hue + _E2) * math.sin(beta)) / (_A_M * hue * 1 / cb - _E2 * cb)
    beta = float(beta)
    lat = float(_atan(_A_M / _B_M * float(_tan(beta))))
    cos_beta = math.cos(beta)
    if beta >= _LIM_PI2:
        lat, cos_beta = math.pi / 2, 0.0
    elif beta <= -_LIM_PI2:
        lat, cos_beta = -math.pi / 2, 0.0
    lon = float(_atan2(y, x))
    alt = float(_hypot(z - _B_M * math.sin(beta), hxy - _A_M * cos_beta))
    if x * x / _A2 + y * y / _A2 + z * z / _B2 < 1:
        alt = -alt
    return math.degrees(lat), math.degrees(lon), alt


class GeoOrigin(BaseModel):
    """Geodetic origin of the fleet frame (WGS-84)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    lat_deg: float = Field(47.397742, ge=-90, le=90)
    lon_deg: float = Field(8.545594, ge=-180, le=180)
    alt_m: float = Field(488.0, description="Altitude above mean sea level (m)")

    def to_enu_m(self, lat_deg: float, lon_deg: float, alt_m: float | None = None
                 ) -> tuple[float, float, float]:
        """Geodetic -> fleet-frame ENU (x east, y north, h up) metres."""
        return geodetic2enu(lat_deg, lon_deg, self.alt_m if alt_m is None else alt_m,
                            self.lat_deg, self.lon_deg, self.alt_m)

    def to_geodetic(self, x_m: float, y_m: float, h_m: float = 0.0
                    ) -> tuple[float, float, float]:
        """Fleet-frame ENU metres -> (lat_deg, lon_deg, alt_m MSL)."""
        return enu2geodetic(x_m, y_m, h_m, self.lat_deg, self.lon_deg, self.alt_m)
