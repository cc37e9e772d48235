"""Write configs/swarm-200.yaml: 20 target groups of 10 vehicles on a 5 x 4 grid of targets
2 km apart (the 300 m circles 1.4 km apart: the groups never meet), every vehicle starting on
its group's circle at its spaced phase (360 / 10 = 36 degrees), heading along the field. The
acceptance run checks holding at scale, not acquiring (tests/test_groups.py).

    python scripts/make_swarm_scenario.py [--groups-x 5 --groups-y 4 --per-group 10] [OUT]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", default="configs/swarm-200.yaml")
    ap.add_argument("--groups-x", type=int, default=5)
    ap.add_argument("--groups-y", type=int, default=4)
    ap.add_argument("--per-group", type=int, default=10)
    ap.add_argument("--spacing-m", type=float, default=2000.0)
    ap.add_argument("--radius-m", type=float, default=300.0)
    ap.add_argument("--speed-m-s", type=float, default=5.0)
    ap.add_argument("--duration-s", type=float, default=120.0)
    args = ap.parse_args()
    gx, gy, k = args.groups_x, args.groups_y, args.per_group
    lines = [HEADER.format(n=gx * gy * k, g=gx * gy, k=k, gx=gx, gy=gy,
                           spacing=args.spacing_m, speed=args.speed_m_s, r=args.radius_m,
                           duration=args.duration_s)]
    vehicles: list[str] = ["vehicles:"]
    groups: list[str] = ["groups:"]
    for j in range(gy):
        for i in range(gx):
            g = j * gx + i
            cx = (i - (gx - 1) / 2) * args.spacing_m
            cy = (j - (gy - 1) / 2) * args.spacing_m
            vx = args.speed_m_s if j % 2 else 0.0
            names = [f"g{g:02d}u{m}" for m in range(k)]
            offset = 7.0 * g  # groups do not all start in phase
            for m, name in enumerate(names):
                phase = math.radians(offset + 360.0 * m / k)
                x = cx + args.radius_m * math.cos(phase)
                y = cy + args.radius_m * math.sin(phase)
                vehicles.append(f"  - {{name: {name}, start: {{x_m: {x:.1f}, y_m: {y:.1f}, "
                                f"heading: field}}, altitude_m: {100 + 10 * (m % 3)}}}")
            groups.append(f"  - name: g{g:02d}")
            groups.append(f"    target: {{start_m: [{cx:g}, {cy:g}], velocity_m_s: [{vx:g}, 0]}}")
            groups.append(f"    vehicles: [{', '.join(names)}]")
    text = "\n".join([*lines, *vehicles, *groups]) + "\n"
    Path(args.out).write_text(text, encoding="utf-8")
    print(f"wrote {args.out}: {gx * gy} groups of {k}")


if __name__ == "__main__":
    main()
