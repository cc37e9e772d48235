"""Whole runs in lockstep (sim/fleet/lockstep.py): the paper scenario, 3 stubs and one companion
over real UDP. Two lockstep runs give byte-identical outputs; a lockstep run agrees with real-time
runs of the same scenario (slow: three real-time runs take ~4 minutes here)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest

from sim.fleet.run import FleetRun
from sim.fleet.runs import fleet_with_companion, ground_truth_metrics, read_ticks
from tests.scenarios import PAPER_RUN_S, paper_mapping

pytestmark = pytest.mark.process

DURATION_S = PAPER_RUN_S


def _lockstep_run(out: Path) -> FleetRun:
    run = asyncio.run(fleet_with_companion(paper_mapping(), out, time_scale=10.0,
                                           duration_s=DURATION_S, lockstep=True))
    run.write_outputs(figures=False, until_s=DURATION_S)
    return run


@pytest.fixture(scope="module")
def lockstep_pair(paper_run: FleetRun, tmp_path_factory: pytest.TempPathFactory
                  ) -> tuple[FleetRun, FleetRun]:
    """The session's paper run (tests/conftest.py) and a second one like it."""
    return paper_run, _lockstep_run(tmp_path_factory.mktemp("lockstep-b"))


def test_two_lockstep_runs_give_identical_trajectories_and_tick_logs(
        lockstep_pair: tuple[FleetRun, FleetRun]) -> None:
    a, b = lockstep_pair
    for name in ("trajectory.csv", "companion/ticks.jsonl"):
        first, second = (a.out_dir / name).read_bytes(), (b.out_dir / name).read_bytes()
        assert len(first) > 100_000, name
        if first != second:  # (say where: a diff of megabytes would take pytest minutes)
            pairs = zip(first.splitlines(), second.splitlines(), strict=False)
            k, x, y = next(((k, x, y) for k, (x, y) in enumerate(pairs) if x != y),
                           (-1, b"", b""))
            pytest.fail(f"{name} differs between two lockstep runs at line {k + 1}: "
                        f"{x[:300]!r} vs {y[:300]!r} (lengths {len(first)}, {len(second)})")
    ticks = read_ticks(a.out_dir / "companion" / "ticks.jsonl")
    # the companion ran its whole mission in virtual time (its own end, 1 s after the run's)
    assert ticks[-1]["t_s"] >= DURATION_S
    assert sum(r["setpoint"] is not None for r in ticks) > 0.9 * len(ticks)
    metrics, failures = ground_truth_metrics(a, DURATION_S)
    assert failures == [], (failures, metrics["fleet"])


def _figures(metrics: dict[str, Any]) -> dict[str, float]:
    out = {}
    for name, m in metrics["vehicles"].items():
        out[f"{name} settle_time_s"] = m["settle_time_s"]
        out[f"{name} range_error_max_m"] = m["range_error_max_m"]
    gaps = metrics["fleet"]["phase_gap_deg"]
    out["phase_gap_min_deg"], out["phase_gap_max_deg"] = gaps["min"], gaps["max"]
    return out


TOLERANCE = {"settle_time_s": 10.0, "range_error_max_m": 1.0, "deg": 5.0}


@pytest.mark.slow
@pytest.mark.realtime
def test_a_lockstep_run_agrees_with_real_time_runs(
        lockstep_pair: tuple[FleetRun, FleetRun], tmp_path: Path) -> None:
    lock = _figures(ground_truth_metrics(lockstep_pair[0], DURATION_S)[0])
    real = []
    for k in range(3):
        run = asyncio.run(fleet_with_companion(paper_mapping(), tmp_path / f"rt{k}",
                                               time_scale=10.0, duration_s=DURATION_S,
                                               lockstep=False))
        real.append(_figures(ground_truth_metrics(run, DURATION_S)[0]))
    report = {key: (lock[key], [r[key] for r in real]) for key in lock}
    print(json.dumps(report))  # (the figures, with -s: docs/benchmarks.md)
    for key, value in lock.items():
        tol = next(t for suffix, t in TOLERANCE.items() if key.endswith(suffix))
        spread = [r[key] for r in real]
        assert value is not None and None not in spread, report
        assert min(spread) - tol <= value <= max(spread) + tol, (key, report)
