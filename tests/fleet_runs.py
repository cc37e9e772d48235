"""Running stubs and a companion together in a test: sim.runs (shared with the fault matrix)."""

from sim.runs import (
    distributed_fleet,
    fleet_with_companion,
    fly,
    ground_truth_metrics,
    planned_run,
    read_jsonl,
    run_digest,
)

__all__ = ["distributed_fleet", "fleet_with_companion", "fly", "ground_truth_metrics",
           "planned_run", "read_jsonl", "run_digest"]
