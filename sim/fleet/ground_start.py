"""The plans of a ground-start run: every stub on the ground, disarmed, at its home (a
fixed-wing's runway behind its scenario start by its climb-out), its fence about that home.
The takeoffs themselves: the ground operator (sim.fleet.ground), run by ``FleetRun``."""

from __future__ import annotations

import math
from dataclasses import replace

from companion.fleet.preflight import autopilot_cruise_m_s
from sim.fleet.plans import StubPlan, check_stub_params
from sim.fleet.stub_params import fence_params
from sim.world.scenario import Scenario


def climb_out_m(plan: StubPlan, altitude_m: float) -> float:
    """How far a fixed-wing's takeoff carries it along its heading to ``altitude_m``: cruise
    airspeed over the climb rate (PX4 FW_AIRSPD_TRIM / FW_T_CLMB_MAX, ArduPlane AIRSPEED_CRUISE
    or TRIM_ARSPD_CM / TECS_CLMB_MAX); 0 for a multicopter, which climbs in place."""
    if plan.airframe == "multicopter":
        return 0.0
    params = dict(plan.params)
    px4 = plan.autopilot == "px4"
    cruise = autopilot_cruise_m_s(params)  # any release's name (ArduPlane renamed it in 4.5)
    # the stubs' defaults: PX4 FW_AIRSPD_TRIM 15 m/s, ArduPlane AIRSPEED_CRUISE 12 m/s
    speed = cruise[1] if cruise is not None else (15.0 if px4 else 12.0)
    climb = params.get("FW_T_CLMB_MAX" if px4 else "TECS_CLMB_MAX", 5.0)
    return speed * altitude_m / max(climb, 0.1)


def vehicle_altitudes(scn: Scenario) -> dict[str, float]:
    """Each vehicle's altitude (m above home): where a ground start takes it."""
    return {v.name: v.altitude_m for v in scn.vehicles}


def for_ground_start(plans: list[StubPlan], scn: Scenario,
                     mission_s: float | None = None) -> list[StubPlan]:
    """The plans of a ground-start run: every stub on the ground, disarmed, at its home; a
    fixed-wing's home (its runway) lies behind its scenario start by its climb-out, so that
    the takeoff ends at the start; its fence is centred on that home (``fence_params``); an
    ArduPlane's takeoff altitude (TKOFF_ALT) is the vehicle's altitude."""
    specs = {v.name: v for v in scn.vehicles}
    out = []
    for p in plans:
        v = specs[p.vehicle]
        x, y, _h, psi = p.start
        back = climb_out_m(p, v.altitude_m)
        home = replace(v, start_x_m=x - back * math.cos(psi), start_y_m=y - back * math.sin(psi),
                       start_h_m=0.0)
        fence = dict(fence_params(p.autopilot, v, scn))
        params = (*(kv for kv in p.params if kv[0] not in fence),
                  *fence_params(p.autopilot, home, scn, mission_s))
        if p.autopilot == "ardupilot" and p.airframe == "fixed-wing":
            params = (*params, ("TKOFF_ALT", float(round(v.altitude_m))))
        plan = replace(p, start=(home.start_x_m, home.start_y_m, 0.0, psi), params=params)
        check_stub_params(plan)
        out.append(plan)
    return out
