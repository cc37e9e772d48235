"""Write configs/swarm-200.yaml: 20 target groups of 10 vehicles on a 5 x 4 grid of targets
2 km apart (the 300 m circles 1.4 km apart: the groups never meet), every vehicle starting on
its group's circle at its spaced phase (360 / 10 = 36 degrees), heading along the field. The
acceptance run checks holding at scale, not acquiring (tests/test_groups.py). The text is
sim.world.swarm's.

    python scripts/make_swarm_scenario.py [--groups-x 5 --groups-y 4 --per-group 10] [OUT]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim.world.swarm import swarm_text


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
    text = swarm_text(args.groups_x, args.groups_y, args.per_group, spacing_m=args.spacing_m,
                      radius_m=args.radius_m, speed_m_s=args.speed_m_s,
                      duration_s=args.duration_s)
    Path(args.out).write_text(text, encoding="utf-8")
    print(f"wrote {args.out}: {args.groups_x * args.groups_y} groups of {args.per_group}")


if __name__ == "__main__":
    main()
