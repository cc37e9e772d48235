"""The swarm scenario: gx x gy target groups of k vehicles on a grid of targets, every vehicle
starting on its group's circle at its spaced phase, heading along the field (configs/swarm-200.yaml
is 5 x 4 x 10; scripts/make_swarm_scenario.py writes it, scripts/bench_companion.py and the scale
tests cut it to their sizes). Such a run checks holding at scale, not acquiring."""

from __future__ import annotations

import math
from typing import Any

import yaml

HEADER = """\
# A swarm of {n} vehicles in {g} target groups of {k} (written by
# scripts/make_swarm_scenario.py; regenerate rather than edit). Targets on a {gx} x {gy} grid
# {spacing:g} m apart, every other row moving east at {speed:g} m/s (the same velocity: the
# grid keeps its spacing); every vehicle starts on its group's {r:g} m circle at its spaced
# phase (360 / {k} degrees), heading along the guidance field: the run checks holding at
# scale, not acquiring. Phase keeping runs within each group; there are no obstacles.
name: swarm-200
duration_s: {duration:g}
dt_s: 0.025
guidance_period_s: 0.05   # a 20 Hz companion loop
origin: {{lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}}
wind_m_s: [0, 0]
guidance:
  preset: phase-pi
  standoff_radius_m: {r:g}
  phase_spacing_deg: auto
output:
  sample_period_s: 1.0
"""


def swarm_text(gx: int = 5, gy: int = 4, k: int = 10, *, spacing_m: float = 2000.0,
               radius_m: float = 300.0, speed_m_s: float = 5.0,
               duration_s: float = 120.0) -> str:
    """The scenario file of gx x gy groups of k vehicles (see the module docstring)."""
    lines = [HEADER.format(n=gx * gy * k, g=gx * gy, k=k, gx=gx, gy=gy, spacing=spacing_m,
                           speed=speed_m_s, r=radius_m, duration=duration_s)]
    vehicles: list[str] = ["vehicles:"]
    groups: list[str] = ["groups:"]
    for j in range(gy):
        for i in range(gx):
            g = j * gx + i
            cx = (i - (gx - 1) / 2) * spacing_m
            cy = (j - (gy - 1) / 2) * spacing_m
            vx = speed_m_s if j % 2 else 0.0
            names = [f"g{g:02d}u{m}" for m in range(k)]
            offset = 7.0 * g  # groups do not all start in phase
            for m, name in enumerate(names):
                phase = math.radians(offset + 360.0 * m / k)
                x = cx + radius_m * math.cos(phase)
                y = cy + radius_m * math.sin(phase)
                vehicles.append(f"  - {{name: {name}, start: {{x_m: {x:.1f}, y_m: {y:.1f}, "
                                f"heading: field}}, altitude_m: {100 + 10 * (m % 3)}}}")
            groups.append(f"  - name: g{g:02d}")
            groups.append(f"    target: {{start_m: [{cx:g}, {cy:g}], velocity_m_s: [{vx:g}, 0]}}")
            groups.append(f"    vehicles: [{', '.join(names)}]")
    return "\n".join([*lines, *vehicles, *groups]) + "\n"




def swarm_layout(n: int) -> tuple[int, int, int]:
    """(groups along x, groups along y, vehicles per group) for n vehicles: groups of 10 when
    n is a multiple of 10, of 5 when of 5 (above 10), else one group of n."""
    k = 10 if n % 10 == 0 else 5 if n % 5 == 0 and n > 10 else n
    groups = n // k
    gx = min(5, groups)
    while groups % gx:
        gx -= 1
    return gx, groups // gx, k


def swarm_mapping(n: int, duration_s: float) -> dict[str, Any]:
    """The swarm scenario of n vehicles (``swarm_layout``) as a scenario mapping."""
    gx, gy, k = swarm_layout(n)
    data: dict[str, Any] = yaml.safe_load(swarm_text(gx, gy, k, duration_s=duration_s))
    data["name"] = f"swarm-{n}"
    return data
