#!/usr/bin/env python3
"""Fleet launcher (thin wrapper): see sim/fleet/launch_cli.py and sim/fleet/launch.py.

    .venv/bin/python scripts/launch_fleet.py configs/paper.yaml --out out/fleet --duration 60
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim.fleet.launch_cli import main

if __name__ == "__main__":
    sys.exit(main())
