"""Compile the numba kernels once (or load them from numba's cache, next to their sources), so
that no first run, test or control loop pays the compile: 1-3 minutes on a 2-core machine.
scripts/setup runs it; a warm cache loads in about a second. Without numba it says so and does
nothing (the numpy reference runs)."""

from __future__ import annotations

import sys
import time

from companion import guidance_fast
from sim.world.scenario import scenario_from_mapping
from sim.world.simulator import simulate

_TINY = {
    "name": "warm", "duration_s": 0.1, "dt_s": 0.02,
    "target": {"start_m": [0, 0], "velocity_m_s": [0, 1]},
    "vehicles": [{"name": "a", "start": {"x_m": 400, "y_m": 0, "heading": 90},
                  "altitude_m": 100}],
    "obstacles": [{"id": "o", "kind": "polygon",
                   "points_m": [[-20, 20], [60, 20], [60, 100], [-20, 100]]}],
    "guidance": {"preset": "paper"},
}


def warm(*, parallel: bool = True) -> bool:
    """Load (or compile) the step and simulator kernels; False when numba is not in use.
    ``parallel=False``: not the prange variant (see ``guidance_fast.warm_up``)."""
    if not guidance_fast.warm_up(parallel=parallel):
        return False
    scn = scenario_from_mapping(_TINY, "warm")
    if guidance_fast.backend_for(scn.guidance) == "numba":
        simulate(scn, backend="numba")
    return True


def main() -> int:
    t0 = time.monotonic()
    if not warm():
        print("warm: numba is not installed: the numpy reference runs", file=sys.stderr)
        return 0
    print(f"warm: numba kernels ready ({time.monotonic() - t0:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
