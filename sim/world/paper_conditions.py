"""Where a scenario flown with the ``paper`` preset leaves the paper's conditions.

The paper's law is reproduced as published, and published for its own scenario: no wind, a
target at 10 m/s in a straight line, obstacles still or at 5 m/s, r_d 300 m, v0 20 m/s,
airspeed 10-30 m/s, 0.2 rad/s. Outside them it has no margin (guidance.md 10: a 6 m/s wind
carries a vehicle into an obstacle), so ``sim scenario`` says which conditions differ.
"""

from __future__ import annotations

import math

from companion.guidance.params import PAPER
from companion.targets import ConstantVelocityTarget
from sim.world.scenario import Scenario

PAPER_TARGET_SPEED_M_S = 10.0
"""The paper's target speed (m/s), in a straight line."""
PAPER_OBSTACLE_SPEED_MAX_M_S = 5.0
"""The paper's moving obstacle (m/s)."""
_SPEED_KEYS = ("standoff_radius_m", "field_speed_m_s", "airspeed_min_m_s", "airspeed_max_m_s",
               "turn_rate_max_rad_s")
_TOLERANCE = 1e-9


def paper_differences(scn: Scenario) -> list[str]:
    """The paper's conditions ``scn`` differs from, one short phrase each (empty: none)."""
    out: list[str] = []
    wind = math.hypot(*scn.wind_m_s)
    if wind > _TOLERANCE:
        out.append(f"wind {wind:.3g} m/s (the paper's: none)")
    if not isinstance(scn.target, ConstantVelocityTarget):
        out.append(f"a {type(scn.target).__name__} target (the paper's flies straight)")
    else:
        speed = math.hypot(*scn.target.velocity_m_s)
        if abs(speed - PAPER_TARGET_SPEED_M_S) > _TOLERANCE:
            out.append(f"target speed {speed:.3g} m/s (the paper's: 10)")
    for ob in scn.obstacles:
        speed = math.hypot(*ob.velocity_m_s)
        if speed > PAPER_OBSTACLE_SPEED_MAX_M_S + _TOLERANCE:
            out.append(f"obstacle {ob.id!r} at {speed:.3g} m/s (the paper's: at most 5)")
    for key in _SPEED_KEYS:
        value, paper = getattr(scn.guidance, key), getattr(PAPER, key)
        if abs(value - paper) > _TOLERANCE:
            out.append(f"guidance {key} {value:g} (the paper's: {paper:g})")
    for v in scn.vehicles:
        for key in ("airspeed_min_m_s", "airspeed_max_m_s", "turn_rate_max_rad_s"):
            value, paper = getattr(v.limits, key), getattr(PAPER, key)
            if abs(value - paper) > _TOLERANCE:
                out.append(f"{v.name} limits {key} {value:g} (the paper's: {paper:g})")
    return out


def paper_preset_warning(scn: Scenario, prefix: str) -> str | None:
    """The one-line warning for a ``paper``-preset scenario outside the paper's conditions."""
    if scn.guidance_preset != "paper":
        return None
    differences = paper_differences(scn)
    if not differences:
        return None
    return (f"{prefix}: warning: {scn.source}: the paper preset outside the paper's conditions: "
            f"{'; '.join(differences)}; its law has no margin there (docs/guidance.md 10); "
            "phase-pi, the default preset, is made for them")
