"""A vehicle on a serial link (a pseudo-terminal bridged to a UDP stub) is guided like one on
UDP (issue 4's acceptance).

Real time (in the default tier's real-time set): lockstep counts datagrams on the run's UDP
sockets, and a serial link has none. The bridge (`sim.serial_bridge`) is not a participant and
the companion's end of the pseudo-terminal is no socket of the step rule, so in lockstep the
companion would report a step done before the bytes of that step had crossed the bridge, and
read them at some later step: neither deterministic nor a model of a serial link."""

from __future__ import annotations

import asyncio
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from sim.fleet.companion_config import companion_config_mapping, companion_process
from sim.fleet.plans import PortScheme, plan_stubs, widen_for_time_scale
from sim.fleet.ports import free_port_bases
from sim.fleet.processes import ManagedProcess
from sim.fleet.run import FleetRun
from sim.fleet.runs import read_jsonl, read_ticks
from sim.net import LOOPBACK
from sim.world.scenario import scenario_from_mapping
from tests.scenarios import paper_mapping

pytestmark = pytest.mark.process

TIME_SCALE = 10.0
DURATION_S = 150.0


async def _run(out: Path) -> FleetRun:
    mapping = paper_mapping()
    mapping["obstacles"] = []
    mapping["vehicles"] = mapping["vehicles"][1:]  # uav2 (UDP) and uav3 (serial)
    scn = scenario_from_mapping(mapping, "test")
    bases = free_port_bases(2)
    plans = widen_for_time_scale(
        plan_stubs(scn, out, PortScheme(bases[0], bases[1], bases[2], bases[3], gcs=False)),
        TIME_SCALE)
    run = FleetRun(scn, out, plans, epoch_utc=time.time() + 3.0, time_scale=TIME_SCALE)
    serial_plan = plans[1]
    bridge = ManagedProcess(
        "serial-bridge", [sys.executable, "-m", "sim.serial_bridge",
                          "--udp-remote", f"{LOOPBACK}:{serial_plan.api_bind}",
                          "--udp-bind", f"{LOOPBACK}:{serial_plan.api_remote}"],
        out / "bridge", ready_prefix="READY")
    run.add_process(bridge)
    await run.start(ready_timeout_s=60)
    try:
        device = (bridge.ready_line or "").split(" ", 1)[1]
        cfg = companion_config_mapping(scn, plans, epoch_utc=run.epoch_utc,
                                       time_scale=TIME_SCALE, duration_s=DURATION_S + 1,
                                       scenario_source=mapping)
        cfg["vehicles"][1]["link"] = f"serial://{device}:921600"
        (out / "companion.yaml").write_text(yaml.safe_dump(cfg), encoding="utf-8")
        companion = companion_process(out / "companion.yaml", out / "companion")
        run.add_process(companion)
        await companion.start()
        await run.run_until(DURATION_S)
    finally:
        await run.stop()
    return run


def test_serial_vehicle_is_guided_like_the_udp_one(tmp_path: Path) -> None:
    run = asyncio.run(_run(tmp_path))
    cfg = yaml.safe_load((tmp_path / "companion.yaml").read_text())
    assert cfg["vehicles"][1]["link"].startswith("serial:///dev/pts/")
    ticks = read_ticks(tmp_path / "companion" / "ticks.jsonl")
    sent = {v: sum(1 for r in ticks if r["vehicle"] == v and r["setpoint"] is not None)
            for v in ("uav2", "uav3")}
    assert sent["uav3"] > 0.9 * DURATION_S * 20 * 0.9
    assert abs(sent["uav3"] - sent["uav2"]) < 0.05 * sent["uav2"]
    # From its offboard confirmation on, each vehicle stays in offboard. (The confirmation's
    # mission time is not a fixed number: at time scale 10 the pre-flight parameter reads take
    # a few mission seconds of wall-clock round trips, more on a loaded machine.)
    events = read_jsonl(tmp_path / "companion" / "events.jsonl")
    confirmed: dict[str, float] = {}
    for e in events:  # the first confirmation: a later one would mean it had dropped out
        if e["event"] == "offboard confirmed":
            confirmed.setdefault(e["vehicle"], e["t_s"])
    assert set(confirmed) == {"uav2", "uav3"}, confirmed
    phases = {v: {r["lifecycle"] for r in ticks
                  if r["vehicle"] == v and confirmed[v] < r["t_s"] <= DURATION_S}
              for v in ("uav2", "uav3")}
    assert phases["uav3"] == phases["uav2"] == {"offboard"}
    # Ground truth: both on the circle (300 +- 15 m) over the last 50 s.
    traj = run.merged_trajectory(DURATION_S)
    for v in ("uav2", "uav3"):
        rows = traj.for_vehicle(v)
        late = rows.t_s > DURATION_S - 50
        r = np.hypot(rows.x_m[late] - rows.target_x_m[late], rows.y_m[late] - rows.target_y_m[late])
        assert late.any() and np.all(np.abs(r - 300.0) < 15.0), (v, r.min(), r.max())
