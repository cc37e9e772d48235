"""Shared helpers for tests that run scenarios in the kinematic simulator."""

from __future__ import annotations

import copy
from functools import cache
from pathlib import Path
from typing import Any

from companion.analysis.metrics import compute_metrics, metrics_pass
from sim.world.scenario import Scenario, load_scenario_mapping, scenario_from_mapping
from sim.world.simulator import SimulationResult, simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER_YAML = ROOT / "configs" / "paper.yaml"


@cache
def _paper_mapping() -> dict[str, Any]:
    return load_scenario_mapping(PAPER_YAML)


PAPER_RUN_S = 600.0
"""Mission seconds of the end-to-end paper runs (phase settles by 420-480 s over MAVLink)."""


def paper_mapping() -> dict[str, Any]:
    """A fresh, editable copy of configs/paper.yaml as a mapping."""
    return copy.deepcopy(_paper_mapping())


def run(mapping: dict[str, Any]) -> tuple[Scenario, SimulationResult, dict[str, Any], list[str]]:
    """Simulate a scenario mapping; return it with its metrics and criteria failures."""
    scn = scenario_from_mapping(mapping, "test")
    result = simulate(scn)
    metrics = compute_metrics(result.trajectory, scn.resolved(result.start_headings_rad))
    return scn, result, metrics, metrics_pass(metrics)
