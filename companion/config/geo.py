"""The fleet frame's geodetic origin and conversions between lat/lon and fleet-frame metres.

The fleet frame is ENU about this origin (architecture: Frames contract). Geodesy by pymap3d,
not hand-written formulas.
"""

from __future__ import annotations

import pymap3d
from pydantic import BaseModel, ConfigDict, Field


class GeoOrigin(BaseModel):
    """Geodetic origin of the fleet frame (WGS-84)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    lat_deg: float = Field(47.397742, ge=-90, le=90)
    lon_deg: float = Field(8.545594, ge=-180, le=180)
    alt_m: float = Field(488.0, description="Altitude above mean sea level (m)")

    def to_enu_m(self, lat_deg: float, lon_deg: float, alt_m: float | None = None
                 ) -> tuple[float, float, float]:
        """Geodetic -> fleet-frame ENU (x east, y north, h up) metres."""
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, self.alt_m if alt_m is None else alt_m,
                                       self.lat_deg, self.lon_deg, self.alt_m)
        return float(e), float(n), float(u)

    def to_geodetic(self, x_m: float, y_m: float, h_m: float = 0.0
                    ) -> tuple[float, float, float]:
        """Fleet-frame ENU metres -> (lat_deg, lon_deg, alt_m MSL)."""
        lat, lon, alt = pymap3d.enu2geodetic(x_m, y_m, h_m, self.lat_deg, self.lon_deg,
                                             self.alt_m)
        return float(lat), float(lon), float(alt)
