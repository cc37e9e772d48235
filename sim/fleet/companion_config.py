"""The companion of a launched fleet: its generated config (links on each stub's API remote
port, the scenario's target, obstacles, wind, guidance and watchdogs widened for the time
scale) and its process, with ``--engage`` as an operator starts it and without it as systemd
restarts it."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from companion.config import ConfigError, validate
from companion.config.companion import CompanionConfig
from companion.guidance.params import DEFAULT_PRESET, LOOP_PRESETS
from companion.targets import TargetMotion
from sim.fleet.errors import LaunchError
from sim.fleet.jitter import WALL_JITTER_ALLOWANCE_S, widened_s
from sim.fleet.plans import StubPlan
from sim.fleet.processes import ManagedProcess
from sim.net import LOOPBACK
from sim.world.scenario import Scenario

COMPANION_PRESET = DEFAULT_PRESET
"""The guidance preset of a launched companion when the scenario's is not made for its 20 Hz
loop (``paper``, whose K_r = 20 needs a 0.02 s step)."""


def scenario_preset(scenario_source: dict[str, Any] | None) -> str:
    """The preset a scenario's guidance: section names (the default when it names none)."""
    section = (scenario_source or {}).get("guidance") or {}
    preset = section.get("preset", DEFAULT_PRESET) if isinstance(section, dict) else None
    return preset if isinstance(preset, str) else DEFAULT_PRESET


def companion_preset(scenario_source: dict[str, Any] | None) -> str:
    """The preset a launched companion flies: the scenario's when it is a loop preset."""
    preset = scenario_preset(scenario_source)
    return preset if preset in LOOP_PRESETS else COMPANION_PRESET


def preset_switch(scenario_source: dict[str, Any] | None) -> str | None:
    """What the launcher says when the companion flies another preset than the scenario's."""
    preset = scenario_preset(scenario_source)
    flown = companion_preset(scenario_source)
    if preset == flown:
        return None
    return (f"companion: guidance preset {flown} instead of the scenario's {preset} "
            "(the companion's 20 Hz loop: heading gain 1/s, obstacle sources sized to the "
            "closing speed); the scenario's other guidance keys still apply "
            f"(companion params --preset {flown})")


def companion_config_mapping(scn: Scenario, plans: Sequence[StubPlan], *, epoch_utc: float,
                             time_scale: float, duration_s: float | None,
                             scenario_source: dict[str, Any] | None = None,
                             jitter_scale: float | None = None) -> dict[str, Any]:
    """A companion config that guides the planned stubs through the scenario (one process for
    the whole fleet): links on each stub's API remote port, the scenario's target, obstacles,
    wind and guidance overrides on the 20 Hz companion preset."""
    guidance = dict((scenario_source or {}).get("guidance", {}))
    guidance["preset"] = companion_preset(scenario_source)
    raw = scenario_source or {}
    return {
        "mission": {"epoch": repr(epoch_utc), "time_scale": time_scale,
                    **({} if duration_s is None else {"duration_s": duration_s})},
        "origin": scn.origin.model_dump(),
        "vehicles": [{"name": p.vehicle, "link": f"udpin://{LOOPBACK}:{p.api_remote}",
                      "sysid": p.sysid, "adapter": p.adapter, "altitude_m": v.altitude_m,
                      "stub": True}
                     for p, v in zip(plans, scn.vehicles, strict=True)],
        "guidance": guidance,
        **_targets(scn, raw),
        "obstacles": raw.get("obstacles", []),
        "wind_m_s": list(scn.wind_m_s),  # known; drop the key to have it estimated
        "offboard": {"resume": "after-own-loss"},
        # Mission-time watchdogs that still cover the machine's wall-clock jitter at this
        # time scale (the defaults, 0.5 s and 3 s, at time scale 1 and in lockstep, where a
        # stall of the machine stops virtual time too: jitter_scale 1).
        "watchdogs": {"telemetry_timeout_s": widened_s(0.5, jitter := (
                          time_scale if jitter_scale is None else jitter_scale)),
                      "heartbeat_timeout_s": widened_s(3.0, jitter, 2.0),
                      "target_timeout_s": widened_s(2.0, jitter),
                      # the course paths' hold watchdog plays COM_OF_LOSS_T's part
                      "command_hold_s": widened_s(1.0, jitter,
                                                  1.2 * WALL_JITTER_ALLOWANCE_S)},
        "end_of_mission": "hold",
    }


def _target_of(motion: TargetMotion) -> dict[str, Any]:
    start = motion.start_state
    return {"start_m": [start.x_m, start.y_m], "velocity_m_s": [start.vx_m_s, start.vy_m_s]}


def _targets(scn: Scenario, raw: dict[str, Any]) -> dict[str, Any]:
    """The scenario's ``target``, or its ``groups`` (the same keys in both files)."""
    if scn.groups:
        if "groups" in raw:
            return {"groups": raw["groups"]}
        return {"groups": [{"name": g.name, "target": _target_of(g.target),
                            "vehicles": [scn.vehicles[i].name for i in g.indices],
                            "standoff_radius_m": g.guidance.standoff_radius_m,
                            "orbit_sense": "ccw" if g.guidance.orbit_sense > 0 else "cw"}
                           for g in scn.groups]}
    return {"target": raw.get("target", _target_of(scn.target))}


def check_companion_config(mapping: dict[str, Any], where: str) -> None:
    """Validate a generated companion config with the companion's own loader before anything
    starts: a LaunchError naming ``where`` (the file it would be written to), one line per
    problem, when the companion would refuse it."""
    try:
        validate(CompanionConfig, mapping, where)
    except ConfigError as exc:
        raise LaunchError("\n".join(
            f"the companion would refuse {line}" for line in exc.lines())) from None


def companion_process(config_path: Path, log_dir: Path, *, dry_run: bool = False,
                      engage: bool = True) -> ManagedProcess:
    """``companion run`` on the launched fleet; ``engage``: as an operator who starts a
    fleet, engage every vehicle (a restart by ``FleetRun.restart_process`` does not: it
    plays systemd, which restarts the unit's command line)."""
    argv = [sys.executable, "-m", "companion.cli", "run", "--config", str(config_path),
            "--log", str(log_dir)]
    if dry_run:
        argv.append("--dry-run")
    if engage:
        argv += [ENGAGE_ARG, "all"]
    # (its stdout and stderr beside its log folder, not in it: the companion takes only an
    # empty or new --log folder)
    return ManagedProcess("companion", argv, process_log_dir(log_dir))


def process_log_dir(log_dir: Path) -> Path:
    """Where a companion process's stdout and stderr go: ``<log folder>-process``."""
    return log_dir.parent / f"{log_dir.name}-process"


ENGAGE_ARG = "--engage"
RESUME_ARG = "--resume"


def as_restarted(argv: Sequence[str]) -> list[str]:
    """The command line a service unit restarts: without ``--engage X``, with ``--resume``
    (the restarted process carries on the run in the same log folder)."""
    out = without_engage(argv)
    return out if RESUME_ARG in out else [*out, RESUME_ARG]


def without_engage(argv: Sequence[str]) -> list[str]:
    """A command line without its ``--engage X`` options (what a service unit restarts)."""
    out: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
        elif arg == ENGAGE_ARG:
            skip = True
        else:
            out.append(arg)
    return out
