"""The fleet's geofence in a config: a polygon (fleet-frame metres or lat/lon) and an altitude band.

Example (YAML)::

    geofence:
      polygon_m: [[-2000, -2000], [2000, -2000], [2000, 2000], [-2000, 2000]]
      alt_min_m: 50      # fleet frame: metres above the origin's altitude
      alt_max_m: 200
      margin_m: 50       # the band inside the edge where clamping starts

``polygon_deg`` ([lat, lon] pairs) instead of ``polygon_m`` is converted about the fleet origin.
The rule is in ``companion.geofence``.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

from companion.config.geo import GeoOrigin
from companion.geofence import Geofence

Point = tuple[float, float]


class GeofenceConfig(BaseModel):
    """A polygon (either winding, simple) and an altitude band for the whole fleet."""

    model_config = ConfigDict(extra="forbid")

    polygon_m: list[Point] | None = Field(None, description="[[x, y], ...] fleet-frame ENU m")
    polygon_deg: list[Point] | None = Field(None, description="[[lat, lon], ...] degrees")
    alt_min_m: float = Field(description="band floor, metres above the origin's altitude")
    alt_max_m: float = Field(description="band ceiling, metres above the origin's altitude")
    margin_m: float = Field(50.0, ge=0, description="clamping starts this far inside the edge")
    alt_tau_s: float = Field(2.0, gt=0, description="climb limited to (room left) / alt_tau_s")

    @model_validator(mode="after")
    def _shape(self) -> GeofenceConfig:
        if (self.polygon_m is None) == (self.polygon_deg is None):
            raise ValueError("geofence needs exactly one of polygon_m or polygon_deg")
        if not self.alt_min_m < self.alt_max_m:
            raise ValueError(f"alt_max_m must be above alt_min_m ({self.alt_min_m})")
        for lat, lon in self.polygon_deg or []:
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise ValueError(f"polygon_deg: [{lat}, {lon}] is not a [lat, lon] pair")
        # Check the polygon now: lat/lon about its own first point (simplicity and area do not
        # depend on where the origin is, for a fence of a few km).
        origin = GeoOrigin() if self.polygon_deg is None or not self.polygon_deg else \
            GeoOrigin(lat_deg=self.polygon_deg[0][0], lon_deg=self.polygon_deg[0][1])
        try:
            self.to_geofence(origin)
        except ValueError as exc:
            if self.polygon_deg is not None:
                raise ValueError(str(exc).replace("polygon_m", "polygon_deg")) from None
            raise
        return self

    def to_geofence(self, origin: GeoOrigin) -> Geofence:
        """The Geofence, with ``polygon_deg`` converted about ``origin``."""
        if self.polygon_m is not None:
            points = [(float(x), float(y)) for x, y in self.polygon_m]
        else:
            points = [origin.to_enu_m(lat, lon)[:2] for lat, lon in self.polygon_deg or []]
        return Geofence(points, self.alt_min_m, self.alt_max_m, self.margin_m, self.alt_tau_s)
