"""Issue 6's acceptance: the paper scenario in distributed mode, one companion per aircraft,
states over a real mosquitto (password file, per-vehicle ACL), criteria from ground truth.

Runs in lockstep at time scale 5 (3 stubs, 3 companions and the target publisher step
together; the broker is real and the bus ends each step with barriers: docs/lockstep.md);
durations are mission time. The test's own bus clients (monitor, operator) are not members of
the run: what they send or see is timed by holding the run (``at_mission_s``).
"""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.analysis.metrics import RANGE_TOLERANCE_M, compute_metrics, metrics_pass
from companion.bus.client import BACKOFF_MAX_S, BusClient
from companion.bus.messages import OperatorCommand
from companion.bus.topics import Topics
from sim.fleet.broker import MONITOR, OPERATOR
from sim.fleet.lockstep import STEP_MISSION_S
from sim.fleet.processes import ManagedProcess
from sim.fleet.run import FleetRun
from sim.fleet.runs import distributed_fleet, ground_truth_metrics, read_jsonl, read_ticks
from tests.scenarios import paper_mapping

pytestmark = pytest.mark.process

TIME_SCALE = 5.0


def _ticks(run: FleetRun, vehicle: str) -> list[dict[str, Any]]:
    return read_ticks(run.out_dir / f"companion-{vehicle}" / "ticks.jsonl")


def _events(run: FleetRun, vehicle: str) -> list[dict[str, Any]]:
    return read_jsonl(run.out_dir / f"companion-{vehicle}" / "events.jsonl")


def _client(run: FleetRun, user: str, **kwargs: Any) -> BusClient:
    broker = run.broker  # type: ignore[attr-defined]
    if user == OPERATOR:  # signs with the run's operator key (the companions' key file)
        kwargs.setdefault("operator_key", broker.operator_key)
    return BusClient(broker.topics, host=broker.host, port=broker.port, username=user,
                     password=broker.password(user), time_scale=TIME_SCALE,
                     mission_time_s=run.mission_time_s, **kwargs)


def test_paper_scenario_distributed_with_the_target_from_sim_target(tmp_path: Path) -> None:
    """3 stubs, 3 companions, mosquitto and `sim target` (5 m noise, 5 Hz detections): each
    companion guides its own vehicle from its neighbours' published states and its own
    track of the target, and the fleet meets the guidance issue's criteria.

    Over 600 s, the criteria on the last 100 s: the paper's phase keeping (K_v 0.005, ring
    time constant 133 s) settles the gaps only just inside 500 s, and any few-metre
    perturbation of the target (the tracker's 1.8 m / 0.85 m/s steady-state error, or a
    perfect target moved 3 m) changes how the vehicles leave the obstacles; in the kinematic
    simulator 3 of 10 noise seeds then settle at ~477 s and miss 120 +- 20 deg over 400-500 s,
    while all 10 meet it over 500-600 s."""
    mapping = paper_mapping()
    mapping["duration_s"] = 600
    run = asyncio.run(distributed_fleet(mapping, tmp_path, lockstep=True, time_scale=TIME_SCALE,
                                        duration_s=600.0))
    metrics, failures = ground_truth_metrics(run, 600.0)
    assert failures == [], (failures, metrics)
    truth = run.scenario.target
    summaries = {p.vehicle: next(e for e in _events(run, p.vehicle) if e["event"] == "bus summary")
                 for p in run.plans}
    for p in run.plans:
        ticks = [r for r in _ticks(run, p.vehicle) if r["vehicle"] == p.vehicle]
        late = [r for r in ticks if r["t_s"] >= 20.0]
        assert late and all(r["track"]["valid"] for r in late), p.vehicle
        # the track (not the script) is what the guidance used: within a few sigma of truth
        errors = [math.dist((r["target"]["x_m"], r["target"]["y_m"]),
                            (truth.state_at(r["t_s"]).x_m, truth.state_at(r["t_s"]).y_m))
                  for r in late]
        assert float(np.percentile(errors, 95)) < 10.0, (p.vehicle, max(errors))
        sent = sum(r["setpoint"] is not None for r in late)
        assert sent > 0.95 * len(late), (p.vehicle, sent, len(late))
        heard = summaries[p.vehicle]["neighbours"]
        assert sorted(heard) == sorted(q.vehicle for q in run.plans if q is not p)
        for name, n in heard.items():
            # Every state a neighbour published (a local broker, QoS 0, no impairment; in
            # lockstep a step ends once its bus messages are delivered, so none is in flight
            # at the end: measured 6115 of 6115 for each of the six pairs).
            published = summaries[name]["client"]["published"]["state"]
            assert n == published, (p.vehicle, name, n, published)


def test_a_killed_companion_goes_offline_and_the_others_re_space(tmp_path: Path) -> None:
    """uav2's companion is killed (SIGKILL: no goodbye) at mission time 250 s: the broker
    publishes its last will, the others drop it from the spacing at once and re-space to
    180 +- 20 degrees by the end of a 600 s run. Its vehicle flies on in its autopilot's
    failsafe (Hold), so it is left out of the phase metrics."""
    mapping = paper_mapping()
    mapping["duration_s"] = 600
    statuses: list[tuple[float, str]] = []

    async def kill_uav2(run: FleetRun) -> None:
        monitor = _client(run, MONITOR, subscriptions=[Topics(fleet="fleet").status(2)])
        await monitor.start()
        reader = asyncio.create_task(_collect_status(run, monitor, statuses))
        await run.at_mission_s(250.0)
        await run.kill_process("companion-uav2")
        # Held at 250 s: the broker (not a member of the run) sends the last will meanwhile.
        async with asyncio.timeout(10.0):
            while not any(s == "offline" for _, s in statuses):
                await asyncio.sleep(0.01)
        await run.at_mission_s(300.0)
        reader.cancel()
        await monitor.close()

    run = asyncio.run(distributed_fleet(mapping, tmp_path, lockstep=True, time_scale=TIME_SCALE,
                                        duration_s=600.0, target=None, during=kill_uav2))
    offline = [t for t, s in statuses if s == "offline"]
    assert offline and offline[0] == 250.0, statuses  # (the run held at the kill)
    for name in ("uav1", "uav3"):
        ev = [e for e in _events(run, name) if e["event"] == "neighbour offline"]
        # measured 250.04 s (the will is handed over at a step start after the kill): ~2.5x
        assert ev and ev[0]["sysid"] == 2 and 250.0 <= ev[0]["t_s"] < 250.1, (name, ev)
    traj = run.merged_trajectory(600.0)
    traj = traj.take(traj.vehicle != "uav2")
    resolved = run.scenario.resolved([p.start[3] for p in run.plans])
    metrics = compute_metrics(traj, resolved)
    gaps = metrics["fleet"]["phase_gap_deg"]
    assert sorted(metrics["fleet"]["phase_gap_desired_deg"]) == [180.0, 180.0]
    assert 160.0 <= gaps["min"] <= gaps["max"] <= 200.0, metrics["fleet"]
    # The remaining vehicles meet the paper's criteria (settle time, clearance, turn rate,
    # gaps) and end within the range tolerance.
    assert sorted(metrics["vehicles"]) == ["uav1", "uav3"]
    assert metrics_pass(metrics) == [], metrics
    assert all(m["range_error_max_m"] <= RANGE_TOLERANCE_M
               for m in metrics["vehicles"].values()), metrics["vehicles"]


async def _collect_status(run: FleetRun, client: BusClient,
                          out: list[tuple[float, str]]) -> None:
    async for raw in client.messages():
        if raw.topic.endswith("/status"):
            text = raw.payload.decode()
            out.append((run.mission_time_s(), "offline" if "offline" in text else "online"))


def test_the_broker_restarting_mid_flight(tmp_path: Path) -> None:
    """The broker stopped for 3 s (mission) at 200 s and started again on its port: every
    companion flies on while its data is fresh (the target predicted from its track),
    reconnects and resumes publishing within one capped reconnect delay of the broker's
    return, and the run still meets the criteria."""
    back_s = 203.0
    first_after: dict[int, float] = {}

    async def restart_broker(run: FleetRun) -> None:
        await run.at_mission_s(200.0)
        old = run.process("broker")
        await run.end_process("broker")
        await run.at_mission_s(back_s)
        new = ManagedProcess("broker", list(old.argv), old.log_dir)
        await new.start()
        run.processes[run.processes.index(old)] = new
        broker = run.broker  # type: ignore[attr-defined]
        monitor = _client(run, MONITOR, subscriptions=[broker.topics.all_states()])
        await monitor.start()
        assert await monitor.wait_connected(10.0)
        run.release()
        try:
            async with asyncio.timeout(30.0):  # (wall: a bound that only prevents a hang)
                async for raw in monitor.messages():
                    sysid = int(raw.topic.split("/")[-2])
                    # the state's own mission time (its companion's lockstep clock)
                    first_after.setdefault(sysid, float(json.loads(raw.payload)["t_s"]))
                    if len(first_after) == len(run.plans):
                        break
        except TimeoutError:
            pass
        await monitor.close()

    mapping = paper_mapping()
    mapping["duration_s"] = 600  # as the test above: the target is tracked from the bus
    run = asyncio.run(distributed_fleet(mapping, tmp_path, lockstep=True, time_scale=TIME_SCALE,
                                        duration_s=600.0, during=restart_broker))
    assert sorted(first_after) == [p.sysid for p in run.plans], first_after
    recover_s = {s: t - back_s for s, t in first_after.items()}
    # A companion retries at most BACKOFF_MAX_S apart (the jittered backoff: each delay in
    # [0.75, 1] of its base, companion/backoff.py), so its first attempt after the return comes
    # within one capped delay, and its next state within one publish period (state_hz 10) and
    # a lockstep step after that. Both are virtual (wall) seconds, TIME_SCALE mission s each.
    # Measured 1.4-1.8 mission s: the jittered schedule puts the last failed attempt just
    # before 203 s, and the next comes one doubled delay later (0.16-0.21 s before the jitter).
    bound_s = TIME_SCALE * (BACKOFF_MAX_S + 0.1) + STEP_MISSION_S
    assert all(0.0 < r <= bound_s for r in recover_s.values()), (recover_s, bound_s)
    metrics, failures = ground_truth_metrics(run, 600.0)
    assert failures == [], (failures, metrics)
    for p in run.plans:
        summary = next(e for e in _events(run, p.vehicle) if e["event"] == "bus summary")
        assert summary["client"]["connects"] == 2, summary["client"]
        ticks = [r for r in _ticks(run, p.vehicle) if r["vehicle"] == p.vehicle]
        during = [r for r in ticks if 200.0 <= r["t_s"] <= 203.0]
        # flying on through the outage: setpoints kept going from fresh data
        assert during and all(r["setpoint"] is not None for r in during), p.vehicle


def test_operator_commands_change_the_radius_and_the_orbit_sense(tmp_path: Path) -> None:
    """An operator (the only user the ACL lets publish cmd) sets the standoff radius to
    400 m at 200 s, then the orbit sense to clockwise at 350 s: the fleet converges to each."""
    mapping = paper_mapping()
    mapping["obstacles"] = []
    mapping["duration_s"] = 600

    async def operate(run: FleetRun) -> None:
        # signed with the run's operator key (the companions' bus.operator_key_file)
        op = _client(run, OPERATOR)
        await op.start()
        assert await op.wait_connected(10.0)
        await run.at_mission_s(200.0)
        fleet = run.broker.topics.fleet  # type: ignore[attr-defined]
        assert await op.publish_cmd(OperatorCommand(
            v=1, fleet=fleet, to="fleet", seq=1, t_s=run.mission_time_s(),
            cmd="set_standoff_radius", value=400.0))
        await run.at_mission_s(350.0)
        assert await op.publish_cmd(OperatorCommand(
            v=1, fleet=fleet, to="fleet", seq=2, t_s=run.mission_time_s(),
            cmd="set_orbit_sense", value=-1))
        await op.close()

    run = asyncio.run(distributed_fleet(mapping, tmp_path, lockstep=True, time_scale=TIME_SCALE,
                                        duration_s=600.0, target=None, during=operate))
    for p in run.plans:
        applied = [e for e in _events(run, p.vehicle) if e["event"] == "operator command"]
        assert [e["cmd"] for e in applied] == ["set_standoff_radius", "set_orbit_sense"]
    traj = run.merged_trajectory(600.0)
    rng = np.hypot(traj.x_m - traj.target_x_m, traj.y_m - traj.target_y_m)
    before = (traj.t_s >= 300.0) & (traj.t_s <= 350.0)
    end = traj.t_s >= 500.0
    assert np.all(np.abs(rng[before] - 400.0) < 15.0), np.abs(rng[before] - 400.0).max()
    assert np.all(np.abs(rng[end] - 400.0) < 15.0), np.abs(rng[end] - 400.0).max()
    for name in traj.vehicles():
        v = traj.for_vehicle(name)
        theta = np.unwrap(np.arctan2(v.y_m - v.target_y_m, v.x_m - v.target_x_m))
        early = (v.t_s >= 250.0) & (v.t_s <= 350.0)
        late = v.t_s >= 500.0
        assert np.polyfit(v.t_s[early], theta[early], 1)[0] > 0, name  # counter-clockwise
        assert np.polyfit(v.t_s[late], theta[late], 1)[0] < 0, name    # clockwise
    resolved = run.scenario.resolved([p.start[3] for p in run.plans])
    resolved["standoff_radius_m"] = 400.0
    gaps = compute_metrics(traj.take(traj.t_s <= 600.0), resolved)["fleet"]["phase_gap_deg"]
    assert 100.0 <= gaps["min"] <= gaps["max"] <= 140.0, gaps
