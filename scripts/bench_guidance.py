#!/usr/bin/env python3
"""Benchmark of the guidance core and the simulator (prints figures; asserts nothing).

1. One batched guidance step for (vehicles, obstacle elements) = (3, 10), (100, 50),
   (1000, 200) - an element is a circle, a wall segment or a polygon edge - against calling the
   same core one vehicle at a time, in the same run. Floors (issue 2): the batched step at
   (1000, 200) under 20 ms, and >= 10x faster than per-vehicle calls at (100, 50).
2. The paper scenario (configs/paper.yaml): 500 simulated s at dt 0.02 s, floor < 5 s wall
   (>= 100x real time), figures excluded; also the whole run with its files but no figures.

Usage: .venv/bin/python scripts/bench_guidance.py [--repeats N] [--skip-sim]
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from companion.analysis.outputs import write_run_outputs  # noqa: E402
from companion.exit_codes import ExitCode  # noqa: E402
from companion.guidance import (  # noqa: E402
    PAPER,
    GuidanceInputs,
    GuidanceState,
    Obstacle,
    ObstacleSet,
    guidance_step,
)
from sim.world.scenario import load_scenario  # noqa: E402
from sim.world.simulator import simulate  # noqa: E402


def make_obstacles(elements: int, side_m: float, rng: np.random.Generator) -> list[Obstacle]:
    """About 1/4 circles, 1/4 walls, 1/2 polygon edges (80-150 m squares), moving or not."""
    obstacles: list[Obstacle] = []
    count = 0
    kinds = ["circle", "wall", "square", "square"]
    while count < elements:
        kind = kinds[len(obstacles) % 4]
        if kind == "square" and elements - count < 4:
            kind = "circle"
        cx, cy = rng.uniform(-side_m / 2, side_m / 2, 2)
        vel = (0.0, 5.0) if rng.random() < 0.2 else (0.0, 0.0)
        size = rng.uniform(40, 150)
        name = f"o{len(obstacles)}"
        if kind == "circle":
            obstacles.append(Obstacle(name, "circle", ((cx, cy),), radius_m=size,
                                      velocity_m_s=vel))
            count += 1
        elif kind == "wall":
            a = rng.uniform(0, math.pi)
            obstacles.append(Obstacle(name, "wall", ((cx, cy), (cx + 2 * size * math.cos(a),
                                                                cy + 2 * size * math.sin(a))),
                                      velocity_m_s=vel))
            count += 1
        else:
            h = size / 2
            obstacles.append(Obstacle(name, "polygon", ((cx - h, cy - h), (cx + h, cy - h),
                                                        (cx + h, cy + h), (cx - h, cy + h)),
                                      velocity_m_s=vel))
            count += 4
    return obstacles


def make_inputs(n: int, side_m: float, rng: np.random.Generator) -> GuidanceInputs:
    pos = rng.uniform(-side_m / 2, side_m / 2, (n, 2))
    psi = rng.uniform(-math.pi, math.pi, n)
    return GuidanceInputs(
        t_s=12.0, position_m=pos,
        ground_velocity_m_s=20.0 * np.column_stack([np.cos(psi), np.sin(psi)]),
        heading_rad=psi, altitude_m=np.full(n, 100.0), altitude_target_m=np.full(n, 100.0),
        dt_s=np.full(n, 0.05), live=np.ones(n, dtype=bool),
        target_position_m=np.array([0.0, 0.0]), target_velocity_m_s=np.array([0.0, 10.0]),
        wind_m_s=np.array([2.0, -1.0]))


def split(inputs: GuidanceInputs) -> list[GuidanceInputs]:
    """The same fleet as one-vehicle inputs."""
    out = []
    for i in range(inputs.count):
        sl = slice(i, i + 1)
        out.append(GuidanceInputs(
            t_s=inputs.t_s, position_m=inputs.position_m[sl],
            ground_velocity_m_s=inputs.ground_velocity_m_s[sl],
            heading_rad=inputs.heading_rad[sl], altitude_m=inputs.altitude_m[sl],
            altitude_target_m=inputs.altitude_target_m[sl], dt_s=inputs.dt_s[sl],
            live=inputs.live[sl], target_position_m=inputs.target_position_m,
            target_velocity_m_s=inputs.target_velocity_m_s, wind_m_s=inputs.wind_m_s))
    return out


def time_call(fn, min_time_s: float = 0.3, repeats: int = 5) -> float:  # type: ignore[no-untyped-def]
    """Median over ``repeats`` of the mean time per call in a batch of >= min_time_s."""
    fn()
    t0 = time.perf_counter()
    fn()
    once = max(time.perf_counter() - t0, 1e-7)
    number = max(1, int(min_time_s / once))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return statistics.median(samples)


def bench_steps(repeats: int) -> bool:
    params = PAPER.with_changes(vortex_gain=0.3)
    print("Guidance step (median of repeats; s_off window 600 m past a 50 m margin)")
    print(f"{'vehicles':>8} {'elements':>8} {'side km':>7} {'in reach':>8} "
          f"{'batched ms':>10} {'per-vehicle ms':>14} {'speed-up':>8}")
    ok = True
    for n, elements in ((3, 10), (100, 50), (1000, 200)):
        rng = np.random.default_rng(n * 1000 + elements)
        side = 1500.0 * math.sqrt(elements / 10)  # obstacle density held roughly constant
        obstacles = make_obstacles(elements, side, rng)
        obs = ObstacleSet.compile(obstacles)
        assert obs.element_count == elements, obs.element_count
        inputs = make_inputs(n, side, rng)
        state = GuidanceState.initial(n, obs.count)
        p = inputs.position_m[:, 0] + 1j * inputs.position_m[:, 1]
        centers = obs.center0 + obs.velocity * inputs.t_s
        reach = (np.abs(p[:, None] - centers[None, :])
                 < obs.bound_radius_m + params.inflation_margin_m + params.window_off_m)
        batched = time_call(lambda obs=obs, state=state, inputs=inputs:
                            guidance_step(params, obs, state, inputs), repeats=repeats)
        singles = split(inputs)
        one_state = GuidanceState.initial(1, obs.count)

        def per_vehicle(singles: list[GuidanceInputs] = singles, obs: ObstacleSet = obs,
                        one_state: GuidanceState = one_state) -> None:
            for single in singles:
                guidance_step(params, obs, one_state, single)

        looped = time_call(per_vehicle, repeats=repeats)
        print(f"{n:>8} {elements:>8} {side / 1000:>7.1f} {reach.mean():>8.1%} "
              f"{batched * 1e3:>10.3f} {looped * 1e3:>14.3f} {looped / batched:>7.1f}x")
        if (n, elements) == (1000, 200):
            good = batched < 0.020
            ok &= good
            print(f"  floor: batched (1000, 200) < 20 ms: {'PASS' if good else 'FAIL'}")
        if (n, elements) == (100, 50):
            good = looped / batched >= 10
            ok &= good
            print(f"  floor: >= 10x per-vehicle at (100, 50): {'PASS' if good else 'FAIL'}")
    return ok


def bench_simulation(repeats: int) -> bool:
    scn = load_scenario(ROOT / "configs" / "paper.yaml")
    times = []
    result = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = simulate(scn)
        times.append(time.perf_counter() - t0)
    assert result is not None
    best, median = min(times), statistics.median(times)
    print(f"\nPaper scenario: {result.steps} steps of {scn.dt_s} s ({scn.duration_s:.0f} s), "
          f"3 vehicles, {len(scn.obstacles)} obstacles")
    print(f"  simulate: median {median:.2f} s, best {best:.2f} s "
          f"({scn.duration_s / median:.0f}x real time)")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        simulate_and_write = simulate(scn)
        write_run_outputs(tmp, simulate_and_write.trajectory,
                          scn.resolved(simulate_and_write.start_headings_rad),
                          sample_period_s=scn.sample_period_s, figures=False)
        total = time.perf_counter() - t0
    print(f"  with metrics, trajectory.csv and JSON (no figures): {total:.2f} s")
    good = median < 5.0
    print(f"  floor: < 5 s wall (>= 100x real time): {'PASS' if good else 'FAIL'}")
    return good


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-sim", action="store_true")
    args = parser.parse_args()
    print(f"Machine: {platform.machine()}, {platform.processor() or 'cpu'}, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    ok = bench_steps(args.repeats)
    if not args.skip_sim:
        ok &= bench_simulation(max(3, args.repeats // 2))
    print("\nall floors met" if ok else "\nsome floors NOT met")
    return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
