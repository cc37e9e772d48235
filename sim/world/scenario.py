"""Scenario files: vehicles, target motion, obstacles, wind and guidance parameters.

A scenario YAML is validated by ``ScenarioConfig`` (pydantic; unknown keys are errors) and turned
into a ``Scenario`` of plain dataclasses. Errors name the file, the key path and the reason::

    configs/bad.yaml: vehicles[0].start.x_m: Input should be a valid number

See configs/paper.yaml for a complete, commented example.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from companion.analysis.clearance import obstacle_resolved
from companion.config import (
    ConfigError,
    GeoOrigin,
    GuidanceConfig,
    ObstacleConfig,
    TargetConfig,
    load_yaml_mapping,
    validate,
)
from companion.config.companion import AdapterName
from companion.config.errors import key_path
from companion.config.groups import GroupConfig, group_plans, group_problems
from companion.config.names import VehicleName, rotated_log_clashes
from companion.guidance import GuidanceParams, Obstacle
from companion.guidance.params import DEFAULT_PRESET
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

    @field_validator("heading", mode="before")
    @classmethod
    def _heading(cls, value: object) -> object:
        """One of the two forms, or one line saying which they are (not pydantic's two
        lines, one per member of the union)."""
        if value == "field":
            return value
        if isinstance(value, int | float | str) and not isinstance(value, bool):
            try:
                return float(value)
            except OverflowError:
                raise ValueError("heading must be a finite number of degrees (or field), not "
                                 "an integer this large") from None
            except ValueError:
                pass
        shown = (repr(value) if isinstance(value, str) else "empty" if value is None
                 else f"a {type(value).__name__}")
        raise ValueError(f"heading must be field (along the guidance field at t = 0) or a "
                         f"number of degrees (ENU, 0 = east, 90 = north), not {shown}")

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

    name: VehicleName = Field(description="the vehicle name rule (companion.config.names), "
                                          "shared with the companion's config")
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


class TurbulenceConfig(BaseModel):
    """Atmospheric turbulence (flown by JSBSim aircraft only: ``sim fleet --airframe jsbsim``;
    the kinematic simulator refuses it)."""

    model_config = ConfigDict(extra="forbid")

    severity: Literal["light", "moderate", "severe"] = "light"
    seed: int = Field(0, ge=0, le=2**31 - 1, description="the turbulence's random seed")


class ExpectConfig(BaseModel):
    """Figures a scenario is expected to produce, checked by ``sim suite`` (its "expect"
    column; sim.suite.measure.expectations_verdict); ``sim scenario`` ignores them."""

    model_config = ConfigDict(extra="forbid")

    infeasible: bool | None = Field(None, description="the guidance reports infeasible")
    infeasible_reasons: list[Literal["orbit-speed", "orbit-none", "avoidance"]] | None = Field(
        None, description="exactly these reasons reported (companion.guidance.safety.REASONS)")
    infeasible_first_s_max: float | None = Field(None, ge=0,
                                                 description="reported by this time (s)")
    field_speed_m_s: tuple[float, float] | None = Field(
        None, description="[v0', tolerance]: every field speed flown within tolerance of v0'")
    range_err_m_max: float | None = Field(None, ge=0, description="tight range error at most")
    min_separation_m_min: float | None = Field(None, ge=0)
    min_clearance_m_min: float | None = None
    tight: Literal["PASS", "FAIL"] | None = None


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
    turbulence: TurbulenceConfig | None = Field(
        None, description="turbulence over the steady wind (JSBSim aircraft only)")
    target: TargetConfig | None = Field(
        None, description="the target (required unless groups give one each)")
    groups: list[GroupConfig] | None = Field(
        None, min_length=1, description="several target groups (companion.config.groups): "
                                        "each its target, vehicles and guidance overrides")
    vehicles: list[VehicleConfig] = Field(min_length=1)
    obstacles: list[ObstacleConfig] = Field(default_factory=list)
    guidance: GuidanceConfig = Field(default_factory=GuidanceConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)
    expect: ExpectConfig | None = Field(
        None, description="figures sim suite checks (a degraded scenario's expected result)")

    @model_validator(mode="after")
    def _groups(self) -> ScenarioConfig:
        if self.groups is None:
            if self.target is None:
                raise ValueError("target: required (or groups, each with its target)")
            return self
        if self.target is not None:
            raise ValueError("target: with groups, each group names its own target "
                             "(groups[i].target): remove the top-level target")
        problems = group_problems(self.groups, [v.name for v in self.vehicles],
                                      self.guidance)
        if problems:
            raise ValueError("; ".join(problems))
        return self

    @model_validator(mode="after")
    def _unique(self) -> ScenarioConfig:
        for what, names in (("vehicles", [v.name for v in self.vehicles]),
                            ("obstacles", [o.id for o in self.obstacles])):
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise ValueError(f"{what}: duplicate names {dup}")
        clash = rotated_log_clashes(v.name for v in self.vehicles)
        if clash:
            raise ValueError(f"vehicles: names {', '.join(clash)} would clash with the rotated "
                             f"logs of another vehicle (name.N.tlog): rename them")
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
class ScenarioGroup:
    """One target group of a scenario: its vehicles (indices into Scenario.vehicles), its
    target and its guidance (the file's with the group's overrides)."""

    name: str
    indices: tuple[int, ...]
    target: TargetMotion
    guidance: GuidanceParams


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
    guidance_preset: str = DEFAULT_PRESET
    """The preset the guidance: section named (its keys override it into ``guidance``)."""
    groups: tuple[ScenarioGroup, ...] = ()
    """Several target groups (empty: one, ``target`` and every vehicle); with groups,
    ``target`` and ``guidance`` are the first group's."""
    turbulence: tuple[str, int] | None = None
    """(severity, seed) of the scenario's ``turbulence:`` (JSBSim aircraft only)."""

    def kinematic_refusal(self) -> str | None:
        """Why the kinematic simulator cannot fly this scenario (None: it can)."""
        if self.turbulence is None:
            return None
        return ("turbulence: the kinematic simulator has no turbulence model; fly it with "
                "sim fleet --airframe jsbsim")

    def group_scenarios(self) -> list[tuple[ScenarioGroup, Scenario]]:
        """Each group as a scenario of its own (its vehicles, target and guidance; the
        obstacles, wind and timing shared); one group of everything without groups."""
        if not self.groups:
            whole = ScenarioGroup("fleet", tuple(range(len(self.vehicles))), self.target,
                                  self.guidance)
            return [(whole, self)]
        return [(g, replace(self, name=f"{self.name}/{g.name}", target=g.target,
                            guidance=g.guidance, groups=(),
                            vehicles=tuple(self.vehicles[i] for i in g.indices)))
                for g in self.groups]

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
        groups = {}
        if self.groups:
            groups = {"groups": [{
                "name": g.name, "vehicles": [self.vehicles[i].name for i in g.indices],
                **_target_resolved(g.target),
                "standoff_radius_m": g.guidance.standoff_radius_m,
                "orbit_sense": g.guidance.orbit_sense,
                "phase_spacing_deg": ("auto" if g.guidance.phase_spacing_rad is None
                                      else math.degrees(g.guidance.phase_spacing_rad)),
                "phase_spacing_resolved_deg": math.degrees(
                    resolve_spacing_rad(g.guidance.phase_spacing_rad, len(g.indices)))}
                for g in self.groups]}
        first = self.groups[0].indices if self.groups else range(len(self.vehicles))
        return {
            "name": self.name,
            "source": self.source,
            "duration_s": self.duration_s,
            "dt_s": self.dt_s,
            "guidance_period_s": self.guidance_period_s,
            "origin": self.origin.model_dump(),
            "wind_m_s": list(self.wind_m_s),
            **({} if self.turbulence is None else {"turbulence": {
                "severity": self.turbulence[0], "seed": self.turbulence[1]}}),
            "vehicles": vehicles,
            **_target_resolved(self.target),
            "obstacles": [obstacle_resolved(o) for o in self.obstacles],
            "standoff_radius_m": self.guidance.standoff_radius_m,
            "orbit_sense": self.guidance.orbit_sense,
            "phase_spacing_deg": "auto" if spacing is None else math.degrees(spacing),
            "phase_spacing_resolved_deg": math.degrees(
                resolve_spacing_rad(spacing, len(first))),
            "guidance": {k: (vars(v) if hasattr(v, "__dataclass_fields__") else v)
                         for k, v in vars(self.guidance).items()},
            "sample_period_s": self.sample_period_s,
            **groups,
            **self.extra,
        }


def _target_resolved(target: TargetMotion) -> dict[str, Any]:
    t0 = target.start_state
    return {"target": {
        "start_m": [t0.x_m, t0.y_m], "velocity_m_s": [t0.vx_m_s, t0.vy_m_s],
        "motion": type(target).__name__,
        **({"waypoints_m": [list(p) for p in target.waypoints_m],
            "speed_m_s": target.speed_m_s} if isinstance(target, WaypointTarget) else {}),
        **({"legs": [vars(leg).copy() for leg in target.legs]}
           if isinstance(target, ManeuverTarget) else {})}}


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
    groups = tuple(
        ScenarioGroup(plan.name, plan.indices, plan.target.to_motion(origin),
                      plan.guidance.to_params())
        for plan in group_plans(cfg.groups, [v.name for v in cfg.vehicles], cfg.guidance,
                                cfg.target)
        if plan.target is not None) if cfg.groups else ()
    target = groups[0].target if groups else None
    if target is None:
        assert cfg.target is not None  # validated: a target or groups
        target = cfg.target.to_motion(origin)
    return Scenario(
        name=cfg.name, duration_s=cfg.duration_s, dt_s=cfg.dt_s,
        guidance_period_s=cfg.guidance_period_s or cfg.dt_s, origin=origin,
        wind_m_s=(float(cfg.wind_m_s[0]), float(cfg.wind_m_s[1])),
        target=target, vehicles=tuple(vehicles),
        obstacles=tuple(o.to_obstacle(origin) for o in cfg.obstacles),
        guidance=groups[0].guidance if groups else cfg.guidance.to_params(),
        sample_period_s=cfg.output.sample_period_s,
        source=source, guidance_preset=cfg.guidance.preset, groups=groups,
        turbulence=(None if cfg.turbulence is None
                    else (cfg.turbulence.severity, cfg.turbulence.seed)))


def scenario_from_mapping(data: dict[str, Any], source: str = "<memory>") -> Scenario:
    """Validate a scenario given as a mapping (e.g. a loaded YAML, edited by a test)."""
    return scenario_from_config(validate(ScenarioConfig, data, source), source)


def load_scenario_mapping(path: str | Path) -> dict[str, Any]:
    return load_yaml_mapping(path)


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario YAML; raises ConfigError naming file, key and reason."""
    return scenario_from_mapping(load_yaml_mapping(path), str(path))


def _override_parts(assignment: str) -> tuple[str, list[str | int], Any]:
    """``a.b[2].c=VALUE`` -> (the key as written, its parts, VALUE parsed as YAML); a bad
    assignment is a ConfigError naming the ``--set``."""
    where = f"--set {assignment!r}"
    key, sep, raw = assignment.partition("=")
    if not sep or not key.strip():
        raise ConfigError(where, ["expected KEY=VALUE (a dotted key path, a YAML value)"])
    parts: list[str | int] = []
    for token in key.strip().replace("]", "").split("."):
        name, *indices = token.split("[")
        if name:
            parts.append(name)
        for index in indices:
            try:
                parts.append(int(index))
            except ValueError:
                raise ConfigError(where, [f"{key}: the index {index!r} is not a whole "
                                          "number"]) from None
    if not parts:
        raise ConfigError(where, ["expected KEY=VALUE (a dotted key path, a YAML value)"])
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at column {mark.column + 1}" if mark is not None else ""
        reason = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(where, [f"the value is not valid YAML{at}: {reason}"]) from None
    except (RecursionError, ValueError, TypeError, OverflowError) as exc:
        reason = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)
        raise ConfigError(where, [f"the value is not valid YAML: {reason}"]) from None
    return key.strip(), parts, value


def apply_override(data: dict[str, Any], assignment: str) -> tuple[int | str, ...]:
    """Set ``a.b[2].c=VALUE`` (VALUE parsed as YAML) in a nested mapping; ``vehicles[3]=...``
    on a list of three adds a fourth. Returns the key path set. A bad assignment (no ``=``,
    bad YAML, a path that is not in ``data``) is a ConfigError naming the ``--set``."""
    key, parts, value = _override_parts(assignment)
    where = f"--set {assignment!r}"
    node: Any = data
    for part in parts[:-1]:
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            raise ConfigError(where, [f"{key}: no such key {part!r}"]) from None
    try:
        if isinstance(node, list) and parts[-1] == len(node):
            node.append(value)  # vehicles[3]=... adds a fourth vehicle
        else:
            node[parts[-1]] = value
    except (IndexError, TypeError):
        raise ConfigError(where, [f"{key}: cannot set {parts[-1]!r}"]) from None
    return tuple(parts)


def load_scenario_with_overrides(path: str | Path, overrides: Sequence[str] = ()
                                 ) -> tuple[dict[str, Any], Scenario]:
    """The scenario file with each ``--set KEY=VALUE`` applied (in order), validated: the
    mapping as edited and the scenario. A problem at or under a key that a ``--set`` set
    names that ``--set`` (the last one to set it), not the file."""
    data = load_yaml_mapping(path)
    keys: list[tuple[tuple[int | str, ...], str]] = []
    for assignment in overrides:
        keys.append((apply_override(data, assignment), f"--set {assignment!r}"))
    try:
        return data, scenario_from_mapping(data, str(path))
    except ConfigError as exc:
        if not keys:
            raise
        paths = [(key_path(k), where) for k, where in keys]
        sources = []
        for problem in exc.problems:
            owner = exc.source
            for written, where in paths:
                if problem.startswith((f"{written}:", f"{written}.", f"{written}[")):
                    owner = where
            sources.append(owner)
        raise ConfigError(exc.source, exc.problems, sources=sources) from None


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
