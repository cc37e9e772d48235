"""Issue 5's acceptance: the same guidance through real autopilots' command paths, end to end
over UDP against the stub personalities, criteria measured from the stubs' ground truth.

Each run is the paper scenario (or a stated variant) at time scale 10 in lockstep: three stubs
with the adapter's personality (sim.fleet.adapters.ADAPTER_STUBS) and one companion guiding them.
"""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import pytest

from companion.analysis.metrics import RANGE_TOLERANCE_M
from sim.fleet.run import FleetRun
from sim.fleet.runs import fleet_with_companion, ground_truth_metrics, read_jsonl, read_ticks
from tests.scenarios import ROOT, paper_mapping

pytestmark = pytest.mark.process

TIME_SCALE = 10.0


PAPER_RUN_S = 600.0
"""The paper scenario over MAVLink: the fleet starts 5-18 s late (parameter reads, the
pre-stream) and the companion preset's ground-frame-safe sources detour further, so phase
keeping settles by 420-480 s; the criteria window is the last 100 s."""


def _run(mapping: dict[str, Any], out: Path, adapter: str | dict[str, str] | None,
         duration_s: float = 500.0, **kwargs: Any) -> FleetRun:
    return asyncio.run(fleet_with_companion(mapping, out, lockstep=True, time_scale=TIME_SCALE,
                                            duration_s=duration_s, adapter=adapter, **kwargs))


def _events(run: FleetRun) -> list[dict[str, Any]]:
    return read_jsonl(run.out_dir / "companion" / "events.jsonl")


def _ticks(run: FleetRun) -> list[dict[str, Any]]:
    return read_ticks(run.out_dir / "companion" / "ticks.jsonl")


def _summary(run: FleetRun, vehicle: str) -> dict[str, Any]:
    plan = next(p for p in run.plans if p.vehicle == vehicle)
    return dict(json.loads((plan.log_dir / "summary.json").read_text(encoding="utf-8")))


def _assert_no_refusals(run: FleetRun) -> None:
    bad = [e for e in _events(run) if e["event"].endswith(("DENIED", "FAILED",
                                                            "UNSUPPORTED"))]
    assert bad == [], bad[:5]


@pytest.mark.parametrize("adapter", ["px4-fw-course", "ardupilot-plane"])
def test_paper_scenario_through_course_commands(adapter: str, tmp_path: Path) -> None:
    """Course, airspeed and altitude commands (PX4 Guided Course; ArduPlane GUIDED) with the
    stubs' airspeed limits at 10-30 m/s: the guidance issue's criteria hold."""
    run = _run(paper_mapping(), tmp_path, adapter, duration_s=PAPER_RUN_S)
    metrics, failures = ground_truth_metrics(run, PAPER_RUN_S)
    assert failures == [], (failures, metrics)
    for p in run.plans:
        assert p.adapter == adapter
    ticks = _ticks(run)
    modes = {tuple(r["mode"]) for r in ticks if r["lifecycle"] == "offboard"}
    # PX4 Guided Course is AUTO sub 19 (11 is EXTERNAL1), found in the stub's AVAILABLE_MODES
    assert modes == ({(4, 19)} if adapter == "px4-fw-course" else {(15, 0)})
    sent = [r["setpoint"] for r in ticks if r["setpoint"] is not None]
    assert len(sent) > 0.9 * len(ticks)
    # Airspeed commands stayed within the autopilot's limits that pre-flight read.
    assert all(10.0 - 1e-6 <= s["airspeed_m_s"] <= 30.0 + 1e-6 for s in sent)
    pre = [e for e in _events(run) if e["event"] == "preflight"]
    assert len(pre) == 3 and all(e["airspeed_commands_m_s"] == [10.0, 30.0] for e in pre)
    assert all(e["mode_source"] == "discovered" for e in pre), pre[0]
    _assert_no_refusals(run)


AIRSPEED_RUN_S = 120.0


@pytest.mark.parametrize(("firmware", "names"), [
    (None, ["AIRSPEED_MIN", "AIRSPEED_MAX", "AIRSPEED_CRUISE"]),
    ("4.4.4", ["ARSPD_FBW_MIN", "ARSPD_FBW_MAX", "TRIM_ARSPD_CM"]),
])
def test_ardupilot_plane_airspeed_clamped_below_the_guidance_maximum(
        firmware: str | None, names: list[str], tmp_path: Path) -> None:
    """ArduPlane's AIRSPEED_MAX (ARSPD_FBW_MAX before 4.5) at 24 m/s, below the guidance's
    30: the pre-flight reads the limits under that release's names, every airspeed command
    is clamped to them, none is refused, and the stubs received no refuse-and-resend loop
    (an unclamped 30 m/s would be FAILED by ModeGuided::handle_change_airspeed)."""
    mapping = paper_mapping()
    for v in mapping["vehicles"]:
        v["limits"] = {"airspeed_max_m_s": 24.0}
    run = _run(mapping, tmp_path, "ardupilot-plane", duration_s=AIRSPEED_RUN_S,
               firmwares={"ardupilot": firmware} if firmware else None)
    pre = [e for e in _events(run) if e["event"] == "preflight"]
    assert len(pre) == 3
    assert all(e["airspeed_commands_m_s"] == [10.0, 24.0] for e in pre)
    assert all(e["airspeed_params"] == names for e in pre)
    sent = [r["setpoint"] for r in _ticks(run) if r["setpoint"] is not None]
    assert max(s["airspeed_m_s"] for s in sent) == pytest.approx(24.0)
    _assert_no_refusals(run)
    change_speed = str(43000)  # MAV_CMD_GUIDED_CHANGE_SPEED
    for p in run.plans:
        counts = _summary(run, p.vehicle)["commands_by_id"][change_speed]
        assert set(counts) == {"ACCEPTED"}, counts
        # at most one per minimum interval (0.5 s), never one per tick (20 Hz)
        assert sum(counts.values()) <= AIRSPEED_RUN_S / 0.5, counts


def test_px4_fixed_wing_offboard_carrot_holds_the_standoff(tmp_path: Path) -> None:
    """Position-only offboard (type_mask 3576), constant airspeed (formulation B) on the
    circle (``orbit_shift_gain: 0``; the default rate-matched orbit trades the standoff for the
    gaps and is flown by tests/test_suite_mavlink.py). With the paper's 10 m/s target the
    relative speed swings 10-30 m/s around the orbit, so phase cannot be held by the radius
    alone: radius authority 10 m keeps every vehicle within 15 m of 300 m, and the phase
    spread reached is printed (docs/benchmarks.md records it)."""
    mapping = paper_mapping()
    mapping["guidance"]["radius_phase_max_m"] = 10
    mapping["guidance"]["orbit_shift_gain"] = 0.0
    run = _run(mapping, tmp_path, "px4-fw-offboard", duration_s=PAPER_RUN_S)
    metrics, _ = ground_truth_metrics(run, PAPER_RUN_S)
    for name, m in metrics["vehicles"].items():
        assert m["settle_time_s"] is not None, (name, m)
        assert m["range_error_max_m"] < 15.0, (name, m)
        assert m["min_clearance_m"] > 0, (name, m)
    gaps = metrics["fleet"]["phase_gap_deg"]
    print(f"px4-fw-offboard, paper scenario: phase gaps {gaps['min']:.0f}-{gaps['max']:.0f} "
          "deg over 500-600 s; settle times "
          + ", ".join(f"{m['settle_time_s']:.0f}" for m in metrics["vehicles"].values()))
    ticks = _ticks(run)
    sent = [r["setpoint"] for r in ticks if r["setpoint"] is not None]
    assert sent and all(s["type_mask"] == 3576 for s in sent)
    assert all(s["carrot_m"] >= 2 * 20.0 / 0.2 - 1e-6 for s in sent)  # >= 2 R_min
    assert any("formulation B" in line for line in
               (run.process("companion").log_dir / "err.log").read_text().splitlines())
    for p in run.plans:  # the stub took position setpoints, never the loiter type
        counts = _summary(run, p.vehicle).get("rejected_by_reason", {})
        assert not any("fw" in k for k in counts), counts


def test_px4_fixed_wing_offboard_keeps_phase_with_a_slow_target(tmp_path: Path) -> None:
    """The carrot path on the circle with the paper's radius gain (``orbit_shift_gain: 0``,
    ``radius_phase_gain_1_s: 0.005``: formulation B as it was before the rate-matched orbit)
    with the target at 3 m/s meets the paper's criteria, the 15 m standoff among them (the
    companion presets' gain 0.02 moves the radius 20 m here; their rate-matched orbit would
    sit up to r_d |v_t| / v0 = 45 m off it by design, guidance.md 8.4). Without the paper's
    obstacles: a 3 m/s target stays among them for the whole run (it reaches y = 1500 m by
    500 s), so the circle keeps crossing them and even the kinematic simulator's formulation
    A misses the criteria there (final range errors 100-340 m)."""
    mapping = paper_mapping()
    mapping["obstacles"] = []
    mapping["target"]["velocity_m_s"] = [0, 3]
    mapping["guidance"]["orbit_shift_gain"] = 0.0
    mapping["guidance"]["radius_phase_gain_1_s"] = 0.005
    run = _run(mapping, tmp_path, "px4-fw-offboard")
    metrics, failures = ground_truth_metrics(run, 500.0)
    assert failures == [], (failures, metrics)


def test_unknown_wind_on_the_course_path(tmp_path: Path) -> None:
    """5 m/s towards -x that the companion is not told about: it estimates the wind from
    ground velocity, VFR_HUD airspeed and heading (within 1 m/s after 60 s), and the fleet on
    px4-fw-course still meets the standoff and phase criteria.

    Without the paper's obstacles, as the guidance issue's own wind test: with them and this
    wind the kinematic simulator itself, told the wind, ends at 95-161 deg over 400-500 s
    (the 10-30 m/s airspeed envelope leaves phase keeping no margin upwind), so the
    criterion would hinge on how the vehicles happen to leave the obstacles."""
    mapping = paper_mapping()
    mapping["obstacles"] = []
    mapping["wind_m_s"] = [-5.0, 0.0]

    def edit(cfg: dict[str, Any]) -> None:
        del cfg["wind_m_s"]

    run = _run(mapping, tmp_path, "px4-fw-course", edit_companion=edit)
    late = [r["wind"] for r in _ticks(run) if r["t_s"] >= 60.0]
    assert late and all(w["source"] == "estimate" for w in late)
    worst = max(math.dist((w["x_m_s"], w["y_m_s"]), (-5.0, 0.0)) for w in late)
    assert worst < 1.0, worst
    metrics, failures = ground_truth_metrics(run, 500.0)
    assert failures == [], (failures, metrics)


def test_ardupilot_copter_guid_timeout_never_fires_while_fresh(tmp_path: Path) -> None:
    """ArduCopter GUIDED velocity: the stream goes out every tick (20 Hz), well inside
    GUID_TIMEOUT (3 s), so the stub never stops a vehicle for want of a target while the
    companion's data is fresh; the vehicles settle on the circle. (The stub's own stop after
    GUID_TIMEOUT is shown by tests/test_stub_personalities.py.)"""
    mapping = paper_mapping()
    mapping["obstacles"] = []
    run = _run(mapping, tmp_path, "ardupilot-copter", duration_s=300.0)
    ticks = _ticks(run)
    # A fault-free run: the companion's data is fresh throughout, so GUID_TIMEOUT never fires.
    stale = [(r["vehicle"], r["t_s"]) for r in ticks
             if r["watchdog"]["telemetry_stale"] and r["t_s"] > 0]
    assert stale == [], stale[:20]
    for p in run.plans:
        summary = _summary(run, p.vehicle)
        assert summary["guided_timeouts"] == 0, (p.vehicle, summary["guided_timeout_t_s"])
    assert {tuple(r["mode"]) for r in ticks if r["lifecycle"] == "offboard"} == {(4, 0)}
    metrics, failures = ground_truth_metrics(run, 300.0)
    # Every vehicle's criteria (settle time, clearance, turn rate) and final range error; the
    # fleet's phase gaps are not claimed at 300 s (the paper's phase settles at 420-480 s).
    assert [f for f in failures if not f.startswith("fleet:")] == [], (failures, metrics)
    for name, m in metrics["vehicles"].items():
        assert m["range_error_max_m"] <= RANGE_TOLERANCE_M, (name, m)


def test_mixed_fleet_converges(tmp_path: Path) -> None:
    """configs/mixed-fleet.yaml: PX4 multicopter, PX4 Guided Course, ArduCopter GUIDED and
    ArduPlane GUIDED in one fleet, 90 degrees apart, meet the criteria."""
    from sim.world.scenario import load_scenario_mapping  # noqa: PLC0415

    mapping = load_scenario_mapping(ROOT / "configs" / "mixed-fleet.yaml")
    duration = float(mapping["duration_s"])
    # Guided from mission time 0, as the scenario says (in real time a loaded machine's process
    # start-up used to engage the fleet at 2-3.5 s instead; in lockstep start-up takes no
    # mission time, so the default lead covers the pre-flight).
    run = _run(mapping, tmp_path, None, duration_s=duration)
    assert sorted(p.adapter for p in run.plans) == sorted(
        ["px4-multicopter", "px4-fw-course", "ardupilot-copter", "ardupilot-plane"])
    engaged = {e["vehicle"]: e["t_s"] for e in reversed(_events(run))
               if e["event"] == "offboard confirmed"}
    assert len(engaged) == 4 and max(engaged.values()) <= 0.0, engaged
    metrics, failures = ground_truth_metrics(run, duration)
    assert failures == [], (failures, metrics)
    _assert_no_refusals(run)
