#!/usr/bin/env python3
"""Step responses of the stub's JSBSim aircraft (sim/stub/jsbsim_airframe.py): course, airspeed
and altitude steps from trimmed level flight, flown through the stub's own demand path (the
navigator's COURSE demand, as PX4's Guided Course and ArduPlane's GUIDED give it), with
rise time (10-90 %), overshoot and 2 %-settling time printed and drawn.

Usage: .venv/bin/python scripts/jsbsim_steps.py [--model J3Cub] [--out docs/jsbsim-steps.png]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from companion.config.geo import GeoOrigin  # noqa: E402
from sim.stub.airframes import Demand, DemandKind  # noqa: E402
from sim.stub.fw_control import CourseLaw  # noqa: E402
from sim.stub.jsbsim_airframe import (  # noqa: E402
    AIRCRAFT,
    JsbsimAirframe,
)

STEP_S = 0.02
SETTLE_BAND = 0.02


def _frame(model: str) -> JsbsimAirframe:
    return JsbsimAirframe(0.0, 0.0, 100.0, 0.0, AIRCRAFT[model].limits(), GeoOrigin(), model=model,
                          step_s=STEP_S,
                          course_law=CourseLaw("px4", math.radians(50.0)))  # PX4 FW_R_LIM


def _metrics(t: list[float], y: list[float], y0: float, y1: float) -> dict[str, float]:
    span = y1 - y0
    frac = [(v - y0) / span for v in y]
    t10 = next((ti for ti, f in zip(t, frac, strict=True) if f >= 0.1), math.nan)
    t90 = next((ti for ti, f in zip(t, frac, strict=True) if f >= 0.9), math.nan)
    overshoot = max(0.0, max(frac) - 1.0) * 100.0
    outside = [ti for ti, f in zip(t, frac, strict=True) if abs(f - 1.0) > SETTLE_BAND]
    settle = outside[-1] if outside else 0.0
    return {"rise_s": t90 - t10, "overshoot_pct": overshoot, "settle_s": settle,
            "final_error": (y[-1] - y1)}


def run(model: str) -> list[tuple[str, str, list[float], list[float], float, float,
                                  dict[str, float], list[float]]]:
    trim, hi = AIRCRAFT[model].airspeed_cruise_m_s, AIRCRAFT[model].airspeed_max_m_s
    base = Demand(DemandKind.COURSE, h_m=100.0, speed_m_s=trim, course_rad=0.0)
    cases = [
        ("course", "deg", base._replace(course_rad=math.radians(-45.0)), 0.0, -45.0,
         lambda f: math.degrees(f.state().psi_rad), 40.0),
        ("airspeed", "m/s", base._replace(speed_m_s=hi), trim, hi,
         lambda f: f.state().airspeed_m_s, 40.0),
        ("altitude", "m", base._replace(h_m=120.0), 100.0, 120.0,
         lambda f: f.state().h_m, 60.0),
    ]
    out = []
    for name, unit, demand, y0, y1, read, seconds in cases:
        frame = _frame(model)
        for _ in range(round(5.0 / STEP_S)):  # settle in level flight first
            frame.step(base, (0.0, 0.0), STEP_S)
        t: list[float] = []
        y: list[float] = []
        roll: list[float] = []
        for k in range(round(seconds / STEP_S)):
            frame.step(demand, (0.0, 0.0), STEP_S)
            t.append((k + 1) * STEP_S)
            y.append(read(frame))
            roll.append(math.degrees(frame.attitude()[0]))
        out.append((name, unit, t, y, y0, y1, _metrics(t, y, y0, y1), roll))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="J3Cub")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "jsbsim-steps.png")
    args = ap.parse_args()
    rows = run(args.model)
    fig = Figure(figsize=(11, 3.4))
    FigureCanvasAgg(fig)
    print(f"{args.model}: steps from trimmed level flight at 100 m (stub demand path, "
          f"{STEP_S * 1000:.0f} ms steps)")
    print(f"{'step':<9} {'from':>7} {'to':>7} {'rise s':>7} {'overshoot %':>12} "
          f"{'settle s':>9} {'final err':>10} {'bank max':>9}")
    for i, (name, unit, t, y, y0, y1, m, roll) in enumerate(rows):
        print(f"{name:<9} {y0:>7.1f} {y1:>7.1f} {m['rise_s']:>7.2f} {m['overshoot_pct']:>12.1f} "
              f"{m['settle_s']:>9.1f} {m['final_error']:>10.2f} {max(map(abs, roll)):>9.1f}"
              f"  ({unit}; bank deg)")
        ax = fig.add_subplot(1, 3, i + 1)
        ax.plot(t, y, label=name)
        ax.axhline(y1, color="grey", lw=0.8, ls="--", label="demand")
        if name == "course":
            ax2 = ax.twinx()
            ax2.plot(t, roll, color="tab:orange", lw=0.8)
            ax2.set_ylabel("roll (deg)", color="tab:orange")
        ax.set_title(f"{name} step: rise {m['rise_s']:.1f} s, overshoot "
                     f"{m['overshoot_pct']:.0f} %", fontsize=9)
        ax.set_xlabel("s")
        ax.set_ylabel(f"{name} ({unit})")
    fig.suptitle(f"JSBSim {args.model} in the stub: step responses", fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"figure: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
