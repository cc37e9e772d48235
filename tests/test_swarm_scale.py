"""Swarm scale: one companion process guides a swarm against one stub host process.

- 200 vehicles in 20 groups of 10 (configs/swarm-200.yaml: every vehicle starting on its
  group's circle, spaced, so this checks holding at scale, not acquiring), 120 s over real UDP:
  in lockstep in the default tier, at time scale 1 in the slow tier; the standoff criterion on
  every vehicle and the phase criterion on every group, from the stubs' ground truth.
- Isolation: in a real-time run of 50 vehicles, one vehicle's link is flooded (garbage and
  other systems' frames, thousands of datagrams a second): the other 49 vehicles' setpoints
  keep their schedule and their interval spread, compared with the same run before the flood.
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.tlog import read_tlog
from sim.fleet.run import FleetRun
from sim.fleet.runs import fleet_with_companion, ground_truth_metrics, read_jsonl, read_ticks
from sim.world.swarm import swarm_mapping
from tests.scenarios import ROOT

pytestmark = pytest.mark.process

SWARM = ROOT / "configs" / "swarm-200.yaml"
SWARM_RUN_S = 120.0


def _assert_swarm_holds(run: FleetRun) -> None:
    metrics, failures = ground_truth_metrics(run, SWARM_RUN_S)
    assert failures == [], failures[:10]
    groups = metrics["fleet"]["groups"]
    assert len(groups) == 20
    for name, g in groups.items():
        assert g["phase_gap_error_deg_max"] < 20.0, (name, g)
    assert len(metrics["vehicles"]) == 200
    for name, m in metrics["vehicles"].items():
        assert m["range_error_max_m"] < 15.0, (name, m)
    ticks = read_ticks(run.out_dir / "companion" / "ticks.jsonl")
    sent: dict[str, int] = {}
    for r in ticks:
        if r["setpoint"] is not None:
            sent[r["vehicle"]] = sent.get(r["vehicle"], 0) + 1
    assert len(sent) == 200
    # Every vehicle guided from its start to the end (20 Hz from mission time ~0).
    assert min(sent.values()) > 0.95 * SWARM_RUN_S * 20, sorted(sent.items(),
                                                              key=lambda kv: kv[1])[:5]


def _all_at_once(cfg: dict[str, Any]) -> None:
    # Every vehicle's start-up at once (the default 32 at a time takes seven rounds of about
    # 3 s here: the unicycle stub lacks MPC_XY_VEL_MAX, read in three 1 s rounds), so that the
    # vehicles are guided before the targets have moved far from where the scenario spaced
    # them (this checks holding, not acquiring).
    cfg.setdefault("preflight", {})["concurrency"] = len(cfg["vehicles"])


def _swarm_run(out: Path, *, lockstep: bool, lead_s: float) -> FleetRun:
    data = yaml.safe_load(SWARM.read_text(encoding="utf-8"))
    return asyncio.run(fleet_with_companion(data, out, lockstep=lockstep, time_scale=1.0,
                                            duration_s=SWARM_RUN_S, host_stubs=True,
                                            lead_s=lead_s, edit_companion=_all_at_once))


def test_200_vehicles_in_20_groups_hold_in_lockstep(tmp_path: Path) -> None:
    _assert_swarm_holds(_swarm_run(tmp_path, lockstep=True, lead_s=8.0))
    assert json.loads((tmp_path / "stub-host" / "vehicles.json").read_text("utf-8"))


@pytest.mark.slow
@pytest.mark.realtime
def test_200_vehicles_in_20_groups_hold_in_real_time(tmp_path: Path) -> None:
    _assert_swarm_holds(_swarm_run(tmp_path, lockstep=False, lead_s=12.0))


FLOOD_N = 50
FLOODED = "g00u6"
FLOOD_FROM_S, FLOOD_UNTIL_S, FLOOD_RUN_S = 14.0, 34.0, 38.0
BEFORE_FROM_S = 6.0
FLOOD_RATE_HZ = 5000.0
"""Datagrams a second on the flooded port (about what a misconfigured router forwarding a busy
network's traffic sends; at 20k/s the sender alone took a core of this 2-core machine)."""


def _flood_datagrams() -> list[bytes]:
    other = MavlinkCodec(77, 1)
    frames = [other.pack(other.encoder.heartbeat_encode(1, 12, 0, 0, 4)),
              other.pack(other.encoder.global_position_int_encode(
                  1000, 473000000, 85000000, 600_000, 100_000, 1500, 0, 0, 9000))]
    garbage = [bytes((k * 37 + j) % 256 for j in range(40 + k)) for k in range(8)]
    return frames + garbage + [frames[0][:-3] + b"\x00\x00\x00"]  # a bad CRC too


def test_a_flooded_link_does_not_delay_the_other_vehicles(tmp_path: Path) -> None:
    data = swarm_mapping(FLOOD_N, FLOOD_RUN_S)
    stop = threading.Event()
    sent_count = [0]

    def flood(port: int) -> None:
        datagrams = _flood_datagrams()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            t0 = time.monotonic()
            k = 0
            while not stop.is_set():
                due = t0 + k / FLOOD_RATE_HZ
                now = time.monotonic()
                if due > now:
                    time.sleep(min(due - now, 0.002))
                    continue
                for _ in range(20):  # a batch between clock reads
                    s.sendto(datagrams[k % len(datagrams)], ("127.0.0.1", port))
                    k += 1
                sent_count[0] = k

    async def during(run: FleetRun) -> None:
        port = next(p.api_remote for p in run.plans if p.vehicle == FLOODED)
        await run.at_mission_s(FLOOD_FROM_S)
        thread = threading.Thread(target=flood, args=(port,), daemon=True)
        thread.start()
        await run.at_mission_s(FLOOD_UNTIL_S)
        stop.set()
        thread.join(5.0)

    run = asyncio.run(fleet_with_companion(data, tmp_path, lockstep=False, time_scale=1.0,
                                           duration_s=FLOOD_RUN_S, host_stubs=True,
                                           lead_s=6.0, during=during,
                                           edit_companion=_all_at_once))
    assert sent_count[0] > 0.8 * FLOOD_RATE_HZ * (FLOOD_UNTIL_S - FLOOD_FROM_S)
    log = tmp_path / "companion"
    summaries = {e["vehicle"]: e for e in read_jsonl(log / "events.jsonl")
                 if e["event"] == "link summary"}
    flooded = summaries[FLOODED]
    assert sum(flooded["rejects"].values()) + flooded["foreign_frames"] > 0.5 * sent_count[0]
    epoch = run.epoch_utc
    before: list[np.ndarray] = []
    during_flood: list[np.ndarray] = []
    for p in run.plans:
        if p.vehicle == FLOODED:
            continue
        sends = np.array([t - epoch for t, m in read_tlog(log / f"{p.vehicle}.tlog")
                          if m.get_srcComponent() == 191
                          and m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"])
        for lo, hi, into in ((BEFORE_FROM_S, FLOOD_FROM_S, before),
                             (FLOOD_FROM_S + 0.5, FLOOD_UNTIL_S, during_flood)):
            inside = sends[(sends >= lo) & (sends < hi)]
            # the schedule: 20 Hz, a skipped tick at most now and then
            assert len(inside) >= 0.97 * (hi - lo) * 20, (p.vehicle, lo, hi, len(inside))
            into.append(np.diff(inside))
    base = np.concatenate(before)
    flooded_s = np.concatenate(during_flood)
    p99_before, p99_flood = np.percentile(base, 99), np.percentile(flooded_s, 99)
    assert p99_flood <= p99_before + 0.005, (p99_before, p99_flood)
    assert np.median(flooded_s) == pytest.approx(0.05, abs=0.002)
    # the flooded vehicle itself stayed guided (its autopilot's frames still came through)
    ticks = read_ticks(log / "ticks.jsonl")
    mine = [r for r in ticks if r["vehicle"] == FLOODED and FLOOD_FROM_S < r["t_s"] < FLOOD_UNTIL_S]
    assert sum(r["setpoint"] is not None for r in mine) >= 0.97 * len(mine) > 0
