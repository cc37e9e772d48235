"""Target groups: several targets in one file, each with its own vehicles.

A config (the companion's) or a scenario (the simulator's) without ``groups`` is one group:
the top-level ``target`` and every vehicle. With ``groups``, each group names its target (a
scripted target, the same keys as the top-level ``target``), its vehicles (by name, each
vehicle in exactly one group) and optionally its own standoff radius, orbit sense and any
other guidance key over the file's ``guidance`` section. Phase keeping runs within a group
(spacing 360 / n of the group's live vehicles); obstacles are shared by every group.

Example (YAML)::

    groups:
      - name: north
        target: {start_m: [0, 1500], velocity_m_s: [0, 0]}
        vehicles: [uav1, uav2, uav3]
      - name: south
        target: {start_m: [0, -1500], velocity_m_s: [5, 0]}
        vehicles: [uav4, uav5]
        standoff_radius_m: 250
        orbit_sense: cw
        guidance: {phase_gain_1_s: 0.2}
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from companion.config.guidance import GuidanceConfig
from companion.config.names import VEHICLE_NAME_RULE, VehicleName
from companion.config.target import TargetConfig

GroupName = VehicleName
"""A group name follows the vehicle-name rule (it names the group in logs and metrics)."""


class GroupConfig(BaseModel):
    """One target group: its target, its vehicles and its guidance overrides."""

    model_config = ConfigDict(extra="forbid")

    name: GroupName = Field(description="group name: " + VEHICLE_NAME_RULE)
    target: TargetConfig | None = Field(
        None, description="this group's scripted target (the keys of the top-level target)")
    vehicles: list[VehicleName] = Field(
        min_length=1, description="names of this group's vehicles (each in one group only)")
    standoff_radius_m: float | None = Field(
        None, gt=0, description="this group's circle radius (default the guidance section's)")
    orbit_sense: Literal["ccw", "cw", 1, -1] | None = Field(
        None, description="this group's orbit sense (default the guidance section's)")
    guidance: GuidanceConfig | None = Field(
        None, description="guidance keys over the file's guidance section for this group "
                          "(a preset given here replaces the file's preset)")

    def guidance_config(self, base: GuidanceConfig) -> GuidanceConfig:
        """The file's ``guidance`` with this group's overrides (keys given here win)."""
        merged = base.model_dump(exclude_unset=True)
        if self.guidance is not None:
            merged.update(self.guidance.model_dump(exclude_unset=True))
        if self.standoff_radius_m is not None:
            merged["standoff_radius_m"] = self.standoff_radius_m
        if self.orbit_sense is not None:
            merged["orbit_sense"] = self.orbit_sense
        return GuidanceConfig.model_validate(merged)

    @model_validator(mode="after")
    def _unique_vehicles(self) -> GroupConfig:
        dup = sorted({v for v in self.vehicles if self.vehicles.count(v) > 1})
        if dup:
            raise ValueError(f"vehicles: listed twice: {', '.join(dup)}")
        return self


def group_problems(groups: Sequence[GroupConfig], vehicle_names: Sequence[str],
                   guidance: GuidanceConfig | None = None, *,
                   target_required: bool = True) -> list[str]:
    """Why ``groups`` do not partition the file's vehicles (one line each, naming the key):
    a repeated group name, an unknown vehicle, a vehicle in two groups, a vehicle in none, a
    group without a target (when ``target_required``), a group whose guidance keys do not go
    with the file's ``guidance`` section."""
    problems: list[str] = []
    names = [g.name for g in groups]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        problems.append(f"groups: names must be unique, repeated: {', '.join(dup)}")
    known = set(vehicle_names)
    owner: dict[str, int] = {}
    for i, g in enumerate(groups):
        if guidance is not None:
            try:  # the group's keys over the file's: consistent together too
                g.guidance_config(guidance)
            except ValidationError as exc:
                reasons = "; ".join(e["msg"].removeprefix("Value error, ")
                                    for e in exc.errors())
                problems.append(f"groups[{i}]: its guidance over the file's guidance section: "
                                f"{reasons}")
        if target_required and g.target is None:
            problems.append(f"groups[{i}].target: required (group {g.name} has no target)")
        for v in g.vehicles:
            if v not in known:
                problems.append(f"groups[{i}].vehicles: unknown vehicle {v} (not in vehicles)")
            elif v in owner:
                problems.append(f"groups[{i}].vehicles: {v} is already in group "
                                f"{groups[owner[v]].name} (groups[{owner[v]}]): a vehicle "
                                f"belongs to one group")
            else:
                owner[v] = i
    missing = [v for v in vehicle_names if v not in owner]
    if missing:
        shown = ", ".join(missing[:10]) + (f" (and {len(missing) - 10} more)"
                                           if len(missing) > 10 else "")
        problems.append(f"groups: every vehicle must be in a group; in none: {shown}")
    return problems


@dataclass(frozen=True)
class GroupPlan:
    """A group resolved against the file: its vehicles' indices (in the file's vehicle order),
    its guidance section and its target section (None: the bus's track)."""

    name: str
    indices: tuple[int, ...]
    guidance: GuidanceConfig
    target: TargetConfig | None


def group_plans(groups: Sequence[GroupConfig] | None, vehicle_names: Sequence[str],
                guidance: GuidanceConfig, target: TargetConfig | None) -> list[GroupPlan]:
    """The groups of a validated file; without ``groups``: one group named ``fleet`` of
    every vehicle, the top-level target and guidance."""
    if not groups:
        return [GroupPlan("fleet", tuple(range(len(vehicle_names))), guidance, target)]
    index = {name: i for i, name in enumerate(vehicle_names)}
    return [GroupPlan(g.name, tuple(sorted(index[v] for v in g.vehicles)),
                      g.guidance_config(guidance), g.target) for g in groups]
