"""Wind from telemetry: W = ground velocity - airspeed (cos psi, sin psi), filtered.

For a fixed-wing aircraft the air velocity points along its heading, so each vehicle's
GLOBAL_POSITION_INT velocity, VFR_HUD airspeed and ATTITUDE heading give one wind sample. The
samples are low-pass filtered per vehicle (time constant ``tau_s``, mission time: turns and
gusts average out) and the fleet estimate is the mean over the vehicles whose estimate has
converged (the wind is assumed uniform over the fleet's area). Multicopters are left out: their
velocity does not follow their heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.mavlink.enums import MavType
from companion.telemetry import TelemetryState

WIND_VEHICLE_TYPES = (int(MavType.FIXED_WING), int(MavType.GENERIC))
"""Vehicles whose air velocity points along the heading: fixed-wings, and the stub's paper
``unicycle`` (which reports MAV_TYPE_GENERIC, being no real airframe)."""


@dataclass
class _VehicleWind:
    """Bias-corrected exponential average: estimate = sum / weight."""

    sum_x: float = 0.0
    sum_y: float = 0.0
    weight: float = 0.0
    """Share of the average that is data rather than the zero start, in [0, 1)."""
    last_boot_s: float | None = None

    def value(self) -> tuple[float, float]:
        return (self.sum_x / self.weight, self.sum_y / self.weight)


@dataclass
class WindEstimator:
    """Fleet wind estimate from each vehicle's telemetry (ENU m/s)."""

    tau_s: float = 10.0
    """Filter time constant (mission s)."""
    min_airspeed_m_s: float = 5.0
    max_wind_m_s: float = 40.0
    converged_weight: float = 0.8
    """An estimate counts once this share of it is data (~1.6 tau of samples)."""
    _vehicles: dict[int, _VehicleWind] = field(default_factory=dict)
    samples: int = 0
    rejected: int = 0

    def update(self, i: int, tel: TelemetryState) -> None:
        """Take vehicle i's newest sample (does nothing until a new position sample)."""
        p = tel.position
        if (p is None or tel.heading_rad is None or tel.airspeed_m_s is None
                or tel.vehicle_type not in WIND_VEHICLE_TYPES):
            return
        st = self._vehicles.setdefault(i, _VehicleWind())
        if st.last_boot_s is not None and p.boot_s <= st.last_boot_s:
            return
        dt = None if st.last_boot_s is None else p.boot_s - st.last_boot_s
        st.last_boot_s = p.boot_s
        if dt is None or tel.airspeed_m_s < self.min_airspeed_m_s:
            return  # the first sample only starts the clock; slow: no heading relation
        wx = p.vx_m_s - tel.airspeed_m_s * math.cos(tel.heading_rad)
        wy = p.vy_m_s - tel.airspeed_m_s * math.sin(tel.heading_rad)
        if not (math.isfinite(wx) and math.isfinite(wy)) or math.hypot(wx, wy) > self.max_wind_m_s:
            self.rejected += 1
            return
        keep = math.exp(-dt / self.tau_s)
        st.sum_x = keep * st.sum_x + (1.0 - keep) * wx
        st.sum_y = keep * st.sum_y + (1.0 - keep) * wy
        st.weight = keep * st.weight + (1.0 - keep)
        self.samples += 1

    def estimate(self) -> tuple[float, float] | None:
        """Mean of the converged vehicles' estimates, or None while none has converged."""
        ready = [v.value() for v in self._vehicles.values()
                 if v.weight >= self.converged_weight]
        if not ready:
            return None
        return (sum(v[0] for v in ready) / len(ready), sum(v[1] for v in ready) / len(ready))


@dataclass
class WindSource:
    """The wind the guidance uses each tick: the configured one, or the running estimate
    (zero until it converges). Shared by the live service and the replay."""

    configured_m_s: tuple[float, float] | None
    estimator: WindEstimator = field(default_factory=WindEstimator)
    current_m_s: tuple[float, float] = (0.0, 0.0)
    source: str = "config"

    def update(self, telemetry: list[TelemetryState]) -> tuple[float, float]:
        if self.configured_m_s is not None:
            self.current_m_s, self.source = self.configured_m_s, "config"
            return self.current_m_s
        for i, tel in enumerate(telemetry):
            self.estimator.update(i, tel)
        estimate = self.estimator.estimate()
        if estimate is None:
            self.current_m_s, self.source = (0.0, 0.0), "none yet"
        else:
            self.current_m_s, self.source = estimate, "estimate"
        return self.current_m_s

    def record(self) -> dict[str, float | str]:
        return {"x_m_s": round(self.current_m_s[0], 3), "y_m_s": round(self.current_m_s[1], 3),
                "source": self.source}
