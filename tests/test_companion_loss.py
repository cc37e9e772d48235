"""When the companion dies (issue 12 defect 3): the companion process is SIGKILLed (by its pid)
in flight on every adapter, and each stub does what its firmware does (runs in lockstep: the
kill at mission time 10 s exactly).

- Course paths (px4-fw-course: PX4 Guided Course; ardupilot-plane: GUIDED heading): nothing
  times out on the autopilot, the aircraft flies its last course until the autopilot's own
  fence stops it. Their fence is set tight (500 m about home) so that they reach it within the
  run; the breach action is Return (PX4 GF_ACTION 3) / RTL (ArduPlane FENCE_ACTION 1).
- Stream paths: the autopilot's loss failsafe ends them inside the launcher's (mission-wide)
  fence: PX4 offboard loss after COM_OF_LOSS_T -> COM_OBL_RC_ACT 5 Hold (px4-multicopter,
  px4-fw-offboard); ArduCopter GUID_TIMEOUT -> stops, stays in GUIDED (ardupilot-copter).

The measure, from each stub's truth.csv: no vehicle ever goes further past its fence than the
fence margin (ArduPilot FENCE_MARGIN 2 m, PX4 none) plus what the breach action's turn needs.
That turn: at the breach the aircraft may be heading straight out at up to its maximum
airspeed V (30 m/s) and turns back at most at the stub's turn-rate limit w (SIM_FW_TURN_RMAX
0.2 rad/s), on a circle of radius r = V / w = 150 m tangent to its track at the breach point.
No point of that circle is further from home than sqrt(R^2 + r^2) + r (R: the fence radius),
i.e. at most sqrt(R^2 + r^2) + r - R past the fence (168 m at R = 500 m); plus one physics
step (0.02 s) of flight before the breach is seen. The wind is zero.
Each vehicle ends in the fence action's mode (course paths) or its loss failsafe's mode.
"""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.analysis.trajectory import Trajectory
from sim.fleet.run import FleetRun
from sim.fleet.runs import fleet_with_companion, read_jsonl
from sim.stub.build import make_personality
from sim.stub.modes import NavMode
from sim.world.scenario import load_scenario_mapping
from tests.scenarios import ROOT, paper_mapping

pytestmark = pytest.mark.process

TIME_SCALE = 10.0
KILL_S = 10.0
"""Mission time of the SIGKILL (every vehicle engaged by then)."""
RUN_S = 130.0
"""Long enough for a course path at 10 m/s to cross a 500 m fence from anywhere inside."""
TIGHT_FENCE_M = 500.0
AIRSPEED_MAX_M_S = 30.0
TURN_RATE_MAX_RAD_S = 0.2
STEP_S = 0.02
FENCE_MARGIN_M = {"px4": 0.0, "ardupilot": 2.0}
COURSE_PATHS = ("px4-fw-course", "ardupilot-plane")


def _turn_excess_m(radius_m: float) -> float:
    r = AIRSPEED_MAX_M_S / TURN_RATE_MAX_RAD_S
    return math.hypot(radius_m, r) + r - radius_m + AIRSPEED_MAX_M_S * STEP_S


def _tight_fence(autopilot: str) -> list[str]:
    name = "GF_MAX_HOR_DIST" if autopilot == "px4" else "FENCE_RADIUS"
    return [f"--param={name}={TIGHT_FENCE_M!r}"]


async def _kill_companion_at(run: FleetRun, t_s: float) -> None:
    await run.at_mission_s(t_s)
    events = run.out_dir / "companion" / "events.jsonl"
    engaged = {e["vehicle"] for e in (read_jsonl(events) if events.exists() else [])
               if e.get("event") == "offboard confirmed"}
    assert engaged == {p.vehicle for p in run.plans}, f"not all engaged at {t_s} s: {engaged}"
    await run.kill_process("companion")  # SIGKILL by pid: no clean shutdown, no end-of-mission hold


def _fly(mapping: dict[str, Any], out: Path) -> FleetRun:
    adapters = {v["name"]: v["adapter"] for v in mapping["vehicles"]}
    extra = {}
    for name, adapter in adapters.items():
        autopilot = "px4" if adapter.startswith("px4") else "ardupilot"
        args = ["--param=COM_OBL_RC_ACT=5"] if autopilot == "px4" else []
        if adapter in COURSE_PATHS:
            args += _tight_fence(autopilot)
        extra[name] = args
    return asyncio.run(fleet_with_companion(
        mapping, out, lockstep=True, time_scale=TIME_SCALE, duration_s=RUN_S,
        stub_extra_by_vehicle=extra, during=lambda run: _kill_companion_at(run, KILL_S)))


def _check(run: FleetRun) -> dict[str, str]:
    ended: dict[str, str] = {}
    for plan in run.plans:
        summary = json.loads((plan.log_dir / "summary.json").read_text(encoding="utf-8"))
        truth = Trajectory.read_csv(plan.log_dir / "truth.csv")
        radius = (TIGHT_FENCE_M if plan.adapter in COURSE_PATHS
                  else dict(plan.params)["GF_MAX_HOR_DIST" if plan.autopilot == "px4"
                                         else "FENCE_RADIUS"])
        home_x, home_y = plan.start[0], plan.start[1]
        excess = np.hypot(truth.x_m - home_x, truth.y_m - home_y) - radius
        allowed = FENCE_MARGIN_M[plan.autopilot] + _turn_excess_m(radius)
        assert float(excess.max()) <= allowed, (plan.vehicle, float(excess.max()), allowed)
        personality = make_personality(plan.autopilot, plan.airframe)
        final = summary["final_state"]
        kinds = [e["kind"] for e in summary["failsafe_events"]]
        if plan.adapter in COURSE_PATHS:
            breaches = summary["fence_breach_t_s"]
            assert breaches and breaches[0] > KILL_S, (plan.vehicle, breaches)
            assert kinds[:1] == ["geofence"], (plan.vehicle, kinds)
            assert final["mode"] == personality.mode_name(NavMode.RETURN), (plan.vehicle, final)
            back = truth.t_s > breaches[0] + 60.0  # then it flies home, inside again
            assert float(excess[back].max()) < 0.0, plan.vehicle
        elif plan.adapter == "ardupilot-copter":
            assert summary["guided_timeouts"] >= 1 and kinds == [], (plan.vehicle, summary)
            assert final["mode"] == personality.mode_name(NavMode.GUIDED)
        else:
            assert kinds == ["offboard_loss"], (plan.vehicle, kinds)
            assert final["mode"] == personality.mode_name(NavMode.HOLD), (plan.vehicle, final)
        assert final["armed"] and final["finite"], (plan.vehicle, final)
        ended[plan.vehicle] = final["mode"]
    return ended


def test_companion_killed_on_every_velocity_and_course_path(tmp_path: Path) -> None:
    """configs/mixed-fleet.yaml without obstacles: px4-multicopter, px4-fw-course,
    ardupilot-copter and ardupilot-plane under one companion, which is SIGKILLed."""
    mapping = load_scenario_mapping(ROOT / "configs" / "mixed-fleet.yaml")
    mapping["obstacles"] = []
    ended = _check(_fly(mapping, tmp_path))
    assert ended == {"uav1": "LOITER", "uav2": "RTL", "uav3": "GUIDED", "uav4": "RTL"}, ended


def test_companion_killed_on_the_fixed_wing_offboard_path(tmp_path: Path) -> None:
    """px4-fw-offboard flies formulation B, so it cannot share the fleet above."""
    mapping = paper_mapping()
    mapping["obstacles"] = []
    mapping["vehicles"] = [{**mapping["vehicles"][0], "adapter": "px4-fw-offboard"}]
    assert _check(_fly(mapping, tmp_path)) == {"uav1": "LOITER"}
