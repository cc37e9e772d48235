"""The target groups of a companion config resolved for a run (the live service and the
replay build the same): per group its guidance parameters (with its vehicles' adapters, as
``fleet_params`` resolves them), its scripted target, and one GroupedGuidance over them.
A config without ``groups`` is one group of every vehicle (companion.config.groups)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.adapters import fleet_params, make_adapter
from companion.adapters.base import SetpointAdapter
from companion.config.companion import CompanionConfig
from companion.config.groups import GroupPlan
from companion.fleet.fleet_guidance import FleetGuidance, GroupedGuidance, GuidanceGroup
from companion.guidance import GuidanceParams, ObstacleSet
from companion.targets import TargetMotion, TargetState


@dataclass(frozen=True)
class FleetGroups:
    plans: list[GroupPlan]
    params: list[GuidanceParams]
    """Per group, resolved for its vehicles' adapters."""
    adapters: list[SetpointAdapter]
    """Per vehicle (the file's order)."""
    vehicle_params: list[GuidanceParams]
    """Per vehicle: its group's parameters."""
    targets: list[TargetMotion | None]
    """Per group: its scripted target (None: the bus's track)."""
    formulation_note: str | None

    @property
    def grouped(self) -> bool:
        return len(self.plans) > 1

    def guidance(self, config: CompanionConfig, obstacles: ObstacleSet,
                 target_timeout_s: float, altitudes_m: list[float]) -> GroupedGuidance:
        """The guidance of these groups. ``altitudes_m``: the file's vehicles, then any bus
        neighbours' slots (one group only)."""
        fence = (None if config.geofence is None
                 else config.geofence.to_geofence(config.origin))
        timeout = config.watchdogs.telemetry_timeout_s
        if not self.grouped:
            return GroupedGuidance([GuidanceGroup(
                self.plans[0].name, tuple(range(len(altitudes_m))),
                FleetGuidance(self.params[0], obstacles, altitudes_m, timeout,
                              target_timeout_s, geofence=fence))])
        return GroupedGuidance([GuidanceGroup(plan.name, plan.indices, FleetGuidance(
            params, obstacles, [altitudes_m[i] for i in plan.indices], timeout,
            target_timeout_s, geofence=fence))
            for plan, params in zip(self.plans, self.params, strict=True)])


def fleet_groups(config: CompanionConfig) -> FleetGroups:
    plans = config.group_plans()
    base = [plan.guidance.to_params() for plan in plans]
    n = len(config.vehicles)
    adapters: list[SetpointAdapter | None] = [None] * n
    for plan, given in zip(plans, base, strict=True):
        for i in plan.indices:
            adapters[i] = make_adapter(config.vehicles[i].adapter, given.turn_rate_max_rad_s)
    made = [a for a in adapters if a is not None]
    assert len(made) == n  # the groups partition the vehicles (validated)
    resolved = [fleet_params(given, [made[i] for i in plan.indices])
                for plan, given in zip(plans, base, strict=True)]
    params = [p for p, _ in resolved]
    vehicle_params = [params[0]] * n
    for plan, p in zip(plans, params, strict=True):
        for i in plan.indices:
            vehicle_params[i] = p
    notes = list(dict.fromkeys(note for _, note in resolved if note is not None))
    return FleetGroups(plans, params, made, vehicle_params,
                       [None if plan.target is None else plan.target.to_motion(config.origin)
                        for plan in plans],
                       "; ".join(notes) if notes else None)


def group_target_states(targets: list[TargetMotion | None], t_s: float) -> list[TargetState]:
    """Every group's scripted target at ``t_s`` (groups always have one)."""
    out = []
    for motion in targets:
        if motion is None:
            raise ValueError("a target group without a scripted target")
        out.append(motion.state_at(t_s))
    return out
