"""Scenario files: vehicles, target motion, obstacles, wind and guidance parameters.

A scenario YAML is validated by ``ScenarioConfig`` (pydantic; unknown keys are errors) and turned
into a ``Scenario`` of plain dataclasses. Errors name the file, the key path and the reason::

    configs/bad.yaml: vehicles[0].start.x_m: Input should be a valid number

See configs/paper.yaml for a complete, commented example.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from companion.analysis.metrics import obstacle_resolved
from companion.config import (
    GeoOrigin,
    GuidanceConfig,
    ObstacleConfig,
    TargetConfig,
    load_yaml_mapping,
    validate,
)
from companion.config.companion import AdapterName
from companion.guidance import GuidanceParams, Obstacle
from companion.guidance.phase_keeping import resolve_spacing_rad
from companion.targets import ManeuverTarget, TargetMotion, WaypointTarget
from sim.world.kinematics import AirframeLimits

Point = tuple[float, float]


class StartConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    x_m: float | None = None
    y_m: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    h_m: float | None = Field(None, description="Start altitude; default the vehicle's altitude_m")
    heading: Literal["field"] | float = Field(
        "field", description='"field": along the guidance field at t = 0; or degrees ENU')

    @model_validator(mode="after")
    def _where(self) -> StartConfig:
        metres = self.x_m is not None and self.y_m is not None
        degrees = self.lat_deg is not None and self.lon_deg is not None
        if metres == degrees:
            raise ValueError("give either x_m and y_m, or lat_deg and lon_deg")
        return self


class LimitsConfig(BaseModel):
    """The airframe's physical limits (what the simulator clips to)."""

    model_config = ConfigDict(extra="forbid")

    airspeed_min_m_s: float = Field(10.0, ge=0)
    airspeed_max_m_s: float = Field(30.0, gt=0)
    turn_rate_max_rad_s: float = Field(0.2, gt=0)
    climb_rate_max_m_s: float = Field(5.0, gt=0)

    @model_validator(mode="after")
    def _order(self) -> LimitsConfig:
        if self.airspeed_min_m_s > self.airspeed_max_m_s:
            raise ValueError("airspeed_min_m_s must be <= airspeed_max_m_s")
        return self


class VehicleConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1)
    start: StartConfig
    altitude_m: float = Field(100.0, description="The vehicle's own desired altitude (m)")
    limits: LimitsConfig = Field(default_factory=LimitsConfig)
    adapter: AdapterName | None = Field(
        None, description="the companion's setpoint adapter (companion config "
                          "vehicles[i].adapter), and so the stub's personality, when this "
                          "scenario is flown over MAVLink; default the launcher's")


class OutputConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    sample_period_s: float = Field(0.1, gt=0, description="trajectory.csv sample period")


class ScenarioConfig(BaseModel):
    """The whole scenario file."""

    model_config = ConfigDict(extra="forbid")

    name: str = "scenario"
    duration_s: float = Field(500.0, gt=0)
    dt_s: float = Field(0.02, gt=0, le=1.0)
    guidance_period_s: float | None = Field(
        None, gt=0, le=1.0, description="guidance step period (commands held in between, as a "
                                         "companion loop does); default every dt_s")
    origin: GeoOrigin = Field(default_factory=GeoOrigin)
    wind_m_s: Point = (0.0, 0.0)
    target: TargetConfig
    vehicles: list[VehicleConfig] = Field(min_length=1)
    obstacles: list[ObstacleConfig] = Field(default_factory=list)
    guidance: GuidanceConfig = Field(default_factory=GuidanceConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)

    @model_validator(mode="after")
    def _unique(self) -> ScenarioConfig:
        for what, names in (("vehicles", [v.name for v in self.vehicles]),
                            ("obstacles", [o.id for o in self.obstacles])):
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise ValueError(f"{what}: duplicate names {dup}")
        if not all(math.isfinite(c) for c in self.wind_m_s):
            raise ValueError("wind_m_s must be finite")
        if self.guidance_period_s is not None:
            ratio = self.guidance_period_s / self.dt_s
            if abs(ratio - round(ratio)) > 1e-6:
                raise ValueError("guidance_period_s must be a whole multiple of dt_s")
        return self


@dataclass(frozen=True)
class VehicleSpec:
    name: str
    start_x_m: float
    start_y_m: float
    start_h_m: float
    start_heading_rad: float | None
    """None = along the guidance field at t = 0."""
    altitude_m: float
    limits: AirframeLimits
    adapter: str | None = None
    """The vehicle's setpoint adapter when flown over MAVLink (None: the launcher's default);
    the kinematic simulator ignores it."""


@dataclass(frozen=True)
class Scenario:
    """A validated scenario in the fleet frame (ENU metres, mission seconds)."""

    name: str
    duration_s: float
    dt_s: float
    guidance_period_s: float
    origin: GeoOrigin
    wind_m_s: Point
    target: TargetMotion
    vehicles: tuple[VehicleSpec, ...]
    obstacles: tuple[Obstacle, ...]
    guidance: GuidanceParams
    sample_period_s: float
    source: str = "<memory>"
    extra: dict[str, Any] = field(default_factory=dict)

    def resolved(self, start_headings_rad: list[float] | None = None) -> dict[str, Any]:
        """The scenario as run (the ``scenario.resolved.json`` contract)."""
        spacing = self.guidance.phase_spacing_rad
        vehicles = []
        for i, v in enumerate(self.vehicles):
            heading = (start_headings_rad[i] if start_headings_rad is not None
                       else v.start_heading_rad)
            lat, lon, alt = self.origin.to_geodetic(v.start_x_m, v.start_y_m, v.start_h_m)
            vehicles.append({
                "name": v.name,
                "start": {"x_m": v.start_x_m, "y_m": v.start_y_m, "h_m": v.start_h_m,
                          "psi_rad": heading, "lat_deg": lat, "lon_deg": lon, "alt_m": alt},
                "altitude_m": v.altitude_m,
                "limits": vars(v.limits).copy(),
            })
        t0 = self.target.start_state
        return {
            "name": self.name,
            "source": self.source,
            "duration_s": self.duration_s,
            "dt_s": self.dt_s,
            "guidance_period_s": self.guidance_period_s,
            "origin": self.origin.model_dump(),
            "wind_m_s": list(self.wind_m_s),
            "vehicles": vehicles,
            "target": {"start_m": [t0.x_m, t0.y_m], "velocity_m_s": [t0.vx_m_s, t0.vy_m_s],
                       "motion": type(self.target).__name__,
                       **({"waypoints_m": [list(p) for p in self.target.waypoints_m],
                           "speed_m_s": self.target.speed_m_s}
                          if isinstance(self.target, WaypointTarget) else {}),
                       **({"legs": [vars(leg).copy() for leg in self.target.legs]}
                          if isinstance(self.target, ManeuverTarget) else {})},
            "obstacles": [obstacle_resolved(o) for o in self.obstacles],
            "standoff_radius_m": self.guidance.standoff_radius_m,
            "orbit_sense": self.guidance.orbit_sense,
            "phase_spacing_deg": "auto" if spacing is None else math.degrees(spacing),
            "phase_spacing_resolved_deg": math.degrees(
                resolve_spacing_rad(spacing, len(self.vehicles))),
            "guidance": {k: (vars(v) if hasattr(v, "__dataclass_fields__") else v)
                         for k, v in vars(self.guidance).items()},
            "sample_period_s": self.sample_period_s,
            **self.extra,
        }


def scenario_from_config(cfg: ScenarioConfig, source: str = "<memory>") -> Scenario:
    origin = cfg.origin
    vehicles = []
    for v in cfg.vehicles:
        s = v.start
        if s.x_m is not None and s.y_m is not None:
            x, y = s.x_m, s.y_m
        else:
            assert s.lat_deg is not None and s.lon_deg is not None
            x, y, _ = origin.to_enu_m(s.lat_deg, s.lon_deg)
        heading = None if s.heading == "field" else math.radians(float(s.heading))
        vehicles.append(VehicleSpec(
            name=v.name, start_x_m=float(x), start_y_m=float(y),
            start_h_m=float(v.altitude_m if s.h_m is None else s.h_m),
            start_heading_rad=heading, altitude_m=v.altitude_m,
            limits=AirframeLimits(**v.limits.model_dump()), adapter=v.adapter))
    return Scenario(
        name=cfg.name, duration_s=cfg.duration_s, dt_s=cfg.dt_s,
        guidance_period_s=cfg.guidance_period_s or cfg.dt_s, origin=origin,
        wind_m_s=(float(cfg.wind_m_s[0]), float(cfg.wind_m_s[1])),
        target=cfg.target.to_motion(origin), vehicles=tuple(vehicles),
        obstacles=tuple(o.to_obstacle(origin) for o in cfg.obstacles),
        guidance=cfg.guidance.to_params(), sample_period_s=cfg.output.sample_period_s,
        source=source)


def scenario_from_mapping(data: dict[str, Any], source: str = "<memory>") -> Scenario:
    """Validate a scenario given as a mapping (e.g. a loaded YAML, edited by a test)."""
    return scenario_from_config(validate(ScenarioConfig, data, source), source)


def load_scenario_mapping(path: str | Path) -> dict[str, Any]:
    return load_yaml_mapping(path)


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario YAML; raises ConfigError naming file, key and reason."""
    return scenario_from_mapping(load_yaml_mapping(path), str(path))


def start_arrays(scn: Scenario) -> dict[str, np.ndarray]:
    """Vehicles' start states as arrays (headings NaN where "field")."""
    return {
        "x_m": np.array([v.start_x_m for v in scn.vehicles]),
        "y_m": np.array([v.start_y_m for v in scn.vehicles]),
        "h_m": np.array([v.start_h_m for v in scn.vehicles]),
        "heading_rad": np.array([np.nan if v.start_heading_rad is None else v.start_heading_rad
                                 for v in scn.vehicles]),
        "altitude_m": np.array([v.altitude_m for v in scn.vehicles]),
    }
