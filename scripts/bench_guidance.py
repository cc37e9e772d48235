#!/usr/bin/env python3
"""Benchmark of the guidance core and the simulator (prints figures and PASS/FAIL per target).

Every target is judged against baselines measured in the same run:

1. One guidance step for (vehicles, obstacle elements) = (3, 10), (100, 50), (1000, 200) - an
   element is a circle, a wall segment or a polygon edge: the numpy reference batched, the
   reference one vehicle at a time, and the compiled backend (companion.guidance_fast).
   Floors (issue 2): the reference at (1000, 200) under 20 ms, >= 10x per-vehicle at (100, 50).
2. Issue 18 (compiled backend), on the paper scenario (configs/paper.yaml, 500 s at 0.02 s):
   - the baseline: a scalar-Python simulator of the obstacle-free paper scenario (below);
   - simulate() WITH the obstacles on the compiled loop: <= 0.25 s (>= 2000x real time) and
     >= 1.2x faster than the scalar baseline; the numpy reference loop for comparison;
   - one step at (3 vehicles, 5 obstacles) <= 10 us (a Python call of the prepared step,
     guidance_fast.Stepper, and inside the compiled loop; guidance_step with the reference's
     dataclasses is printed beside);
   - one step at (1000, 200) on a packed scene (every vehicle-obstacle pair in reach)
     <= 8 ms;
   - the whole `sim scenario configs/paper.yaml` command, figures included, < 2 s wall with a
     warm kernel cache; --cold also times a first compile into an empty cache;
   - --memory: 1000 vehicles, 200 elements, 500 s, trajectory decimated to the output
     period: peak RSS < 2 GB.

CPU times are printed beside wall times: on a shared machine the wall clock also measures the
neighbours.

Usage: .venv/bin/python scripts/bench_guidance.py [--repeats N] [--skip-sim] [--cold] [--memory]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import companion.guidance_fast as gf  # noqa: E402
from companion.analysis.outputs import write_run_outputs  # noqa: E402
from companion.exit_codes import ExitCode  # noqa: E402
from companion.guidance import (  # noqa: E402
    PAPER,
    GuidanceInputs,
    GuidanceParams,
    GuidanceState,
    Obstacle,
    ObstacleSet,
    guidance_step,
)
from sim.world.scenario import Scenario, load_scenario  # noqa: E402
from sim.world.simulator import initial_headings, simulate  # noqa: E402


def _children_cpu_s() -> float:
    """User + system CPU of the waited-for child processes so far (theirs included)."""
    import resource  # noqa: PLC0415 (POSIX only, like the rest of this benchmark)

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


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


RESULTS: list[tuple[str, bool, str]] = []


def target(name: str, good: bool, detail: str) -> bool:
    RESULTS.append((name, good, detail))
    print(f"  target: {name}: {detail}: {'PASS' if good else 'FAIL'}")
    return good


def bench_steps(repeats: int) -> bool:
    params = PAPER.with_changes(vortex_gain=0.3)
    print("Guidance step (median of repeats; s_off window 600 m past a 50 m margin)")
    print(f"{'vehicles':>8} {'elements':>8} {'side km':>7} {'in reach':>8} "
          f"{'numpy ms':>10} {'per-vehicle ms':>14} {'speed-up':>8} {'numba ms':>9} "
          f"{'vs numpy':>8}")
    ok = True
    for n, elements in ((3, 10), (100, 50), (1000, 200)):
        rng = np.random.default_rng(n * 1000 + elements)
        side = 1500.0 * math.sqrt(elements / 10)  # obstacle density held roughly constant
        obstacles = make_obstacles(elements, side, rng)
        obs = ObstacleSet.compile(obstacles)
        assert obs.element_count == elements, obs.element_count
        inputs = make_inputs(n, side, rng)
        state = GuidanceState.initial(n, obs.count)
        batched = time_call(lambda obs=obs, state=state, inputs=inputs:
                            guidance_step(params, obs, state, inputs), repeats=repeats)
        fast = time_call(lambda obs=obs, state=state, inputs=inputs:
                         gf.guidance_step(params, obs, state, inputs), repeats=repeats)
        singles = split(inputs)
        one_state = GuidanceState.initial(1, obs.count)

        def per_vehicle(singles: list[GuidanceInputs] = singles, obs: ObstacleSet = obs,
                        one_state: GuidanceState = one_state) -> None:
            for single in singles:
                guidance_step(params, obs, one_state, single)

        looped = time_call(per_vehicle, repeats=repeats)
        print(f"{n:>8} {elements:>8} {side / 1000:>7.1f} {in_reach(params, obs, inputs):>8.1%} "
              f"{batched * 1e3:>10.3f} {looped * 1e3:>14.3f} {looped / batched:>7.1f}x "
              f"{fast * 1e3:>9.4f} {batched / fast:>7.1f}x")
        if (n, elements) == (1000, 200):
            good = batched < 0.020
            ok &= good
            print(f"  floor: numpy (1000, 200) < 20 ms: {'PASS' if good else 'FAIL'}")
        if (n, elements) == (100, 50):
            good = looped / batched >= 10
            ok &= good
            print(f"  floor: >= 10x per-vehicle at (100, 50): {'PASS' if good else 'FAIL'}")
    return ok


def in_reach(params: GuidanceParams, obs: ObstacleSet, inputs: GuidanceInputs) -> float:
    p = inputs.position_m[:, 0] + 1j * inputs.position_m[:, 1]
    centers = obs.center0 + obs.velocity * inputs.t_s
    reach = (np.abs(p[:, None] - centers[None, :])
             < obs.bound_radius_m + params.inflation_margin_m + params.window_off_m)
    return float(reach.mean())


def scalar_reference_simulation(scn: Scenario, psi0: list[float]) -> list[tuple[float, float]]:
    """The obstacle-free paper scenario in plain scalar Python (the issue's baseline): the
    same guidance (formulation A, the paper's phase law on a ring, the analytic feed-forward,
    the guards) and the same Euler kinematics as simulate(), one vehicle at a time with
    complex numbers and the math module. Returns the final positions."""
    g = scn.guidance
    rd, lam, v0 = g.standoff_radius_m, g.orbit_sense, g.field_speed_m_s
    v_min, v_max, w_max = g.airspeed_min_m_s, g.airspeed_max_m_s, g.turn_rate_max_rad_s
    k_psi, k_v, k_h, climb = (g.heading_gain_1_s, g.phase_gain_1_s, g.altitude_gain_1_s,
                              g.climb_rate_max_m_s)
    guard_r, stag = g.target_guard_radius_m, g.stagnation_ratio
    lims = [v.limits for v in scn.vehicles]
    wind = complex(*scn.wind_m_s)
    t0 = scn.target.state_at(0.0)
    p_t0, v_t = complex(t0.x_m, t0.y_m), complex(t0.vx_m_s, t0.vy_m_s)
    pos = [complex(v.start_x_m, v.start_y_m) for v in scn.vehicles]
    h = [float(v.start_h_m) for v in scn.vehicles]
    h_d = [float(v.altitude_m) for v in scn.vehicles]
    psi = list(psi0)
    n = len(pos)
    u1s = [v0] * n
    vel = [u1s[i] * complex(math.cos(psi[i]), math.sin(psi[i])) + wind for i in range(n)]
    prev = [0.0] * n
    has = [False] * n
    dt = scn.dt_s
    two_pi = 2.0 * math.pi
    steps = round(scn.duration_s / dt)
    for k in range(steps + 1):
        p_t = p_t0 + v_t * (k * dt)
        z = [pos[i] - p_t for i in range(n)]
        theta = [math.atan2(zi.imag, zi.real) * lam for zi in z]
        order = sorted(range(n), key=theta.__getitem__)
        e = [0.0] * n
        if n >= 2:
            for j in range(n):
                a, b, c = order[j - 1], order[j], order[(j + 1) % n]
                ahead = theta[c] - theta[b] + (two_pi if j == n - 1 else 0.0)
                behind = theta[b] - theta[a] + (two_pi if j == 0 else 0.0)
                e[b] = 0.5 * (ahead - behind)
        if k == steps:
            break
        for i in range(n):
            zi = z[i]
            r = abs(zi)
            v_i = min(max(v0 + k_v * rd * e[i], v_min), v_max)
            q = complex(r, -lam * rd)
            f = (zi * q) / ((r + 1e-300) * -q.conjugate())
            a0 = v_t + v_i * f - wind
            u1 = min(max(abs(a0), v_min), v_max)
            prev_psi = prev[i] if has[i] else psi[i]
            guard = r < guard_r
            stagnant = abs(a0) < stag * u1
            psi_d = prev_psi if (guard or stagnant) else math.atan2(a0.imag, a0.real)
            ff = 0.0
            if not (guard or stagnant):
                rel_v = vel[i] - v_t
                r2 = (zi * zi.conjugate()).real + 1e-300
                cross = zi.conjugate() * rel_v
                rate = cross.imag / r2 + lam * 2.0 * rd * (cross.real / math.sqrt(r2)) / (
                    r2 + rd * rd)
                a2 = (a0 * a0.conjugate()).real + 1e-300
                ff = v_i * rate * (a0 * f.conjugate()).real / a2
                ff = min(max(ff, -w_max), w_max)
            err = psi_d - psi[i]
            u2 = min(max(ff + k_psi * math.atan2(math.sin(err), math.cos(err)), -w_max), w_max)
            u3 = min(max(k_h * (h_d[i] - h[i]), -climb), climb)
            prev[i], has[i] = psi_d, True
            lim = lims[i]
            u1 = min(max(u1, lim.airspeed_min_m_s), lim.airspeed_max_m_s)
            u2 = min(max(u2, -lim.turn_rate_max_rad_s), lim.turn_rate_max_rad_s)
            u3 = min(max(u3, -lim.climb_rate_max_m_s), lim.climb_rate_max_m_s)
            g_v = u1 * complex(math.cos(psi[i]), math.sin(psi[i])) + wind
            pos[i] += g_v * dt
            h[i] += u3 * dt
            s = psi[i] + u2 * dt
            psi[i] = math.atan2(math.sin(s), math.cos(s)) if abs(s) > math.pi else s
            vel[i] = u1 * complex(math.cos(psi[i]), math.sin(psi[i])) + wind
    return [(p.real, p.imag) for p in pos]


def stepper_for(params: GuidanceParams, obs: ObstacleSet, inputs: GuidanceInputs, *,
                parallel: bool = False) -> gf.Stepper:
    """A compiled Stepper holding ``inputs`` (its buffers filled once, as a caller's loop
    would fill them in place)."""
    st = gf.Stepper(params, obs, inputs.count, parallel=parallel)
    k = gf._load()
    v = st.vehicles
    v[k.V_X], v[k.V_Y] = inputs.position_m[:, 0], inputs.position_m[:, 1]
    v[k.V_VX], v[k.V_VY] = inputs.ground_velocity_m_s[:, 0], inputs.ground_velocity_m_s[:, 1]
    v[k.V_PSI], v[k.V_H] = inputs.heading_rad, inputs.altitude_m
    v[k.V_HT], v[k.V_DT] = inputs.altitude_target_m, inputs.dt_s
    st.live[:] = inputs.live
    return st


def timed(fn, repeats: int) -> tuple[float, float, object]:  # type: ignore[no-untyped-def]
    """(median wall s, median CPU s, last result) over ``repeats`` calls."""
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus), out


def bench_simulation(repeats: int, cold: bool, memory: bool) -> bool:
    scn = load_scenario(ROOT / "configs" / "paper.yaml")
    free = replace(scn, obstacles=())
    print(f"\nPaper scenario: {round(scn.duration_s / scn.dt_s)} steps of {scn.dt_s} s "
          f"({scn.duration_s:.0f} s), 3 vehicles, {len(scn.obstacles)} obstacles; "
          f"backend for its params: {gf.backend_for(scn.guidance)}")
    ok = True
    gf.warm_up()
    simulate(scn)  # loads the simulator kernel from the cache (or compiles it)

    psi_free = [float(v) for v in initial_headings(free, ObstacleSet.empty())]
    s_wall, s_cpu, s_end = timed(lambda: scalar_reference_simulation(free, psi_free), repeats)
    ref_free = simulate(free, backend="numpy")
    last = ref_free.trajectory
    end_ref = [(float(np.asarray(last.x_m)[-3 + i]), float(np.asarray(last.y_m)[-3 + i]))
               for i in range(3)]
    dev = max(math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(s_end, end_ref,  # type: ignore[arg-type]
                                                                    strict=True))
    print(f"  scalar-Python reference, obstacle-free: {s_wall:.3f} s wall, {s_cpu:.3f} s CPU "
          f"({scn.duration_s / s_wall:.0f}x real time); final positions within {dev:.1e} m "
          f"of the numpy reference simulate()")
    n_wall, n_cpu, _ = timed(lambda: simulate(scn, backend="numpy"), 1)
    print(f"  numpy reference simulate(), with obstacles: {n_wall:.2f} s wall, {n_cpu:.2f} s CPU "
          f"({scn.duration_s / n_wall:.0f}x real time)")
    f_wall, f_cpu, _ = timed(lambda: simulate(scn, backend="numba"), max(repeats, 3))
    print(f"  compiled simulate(), with obstacles: {f_wall:.3f} s wall, {f_cpu:.3f} s CPU "
          f"({scn.duration_s / f_wall:.0f}x real time; {n_wall / f_wall:.0f}x the numpy loop)")
    ff_wall, _, _ = timed(lambda: simulate(free, backend="numba"), max(repeats, 3))
    print(f"  compiled simulate(), obstacle-free: {ff_wall:.3f} s wall")
    ok &= target("simulation loop with obstacles <= 0.25 s (>= 2000x real time)",
                 f_wall <= 0.25, f"{f_wall:.3f} s wall, {scn.duration_s / f_wall:.0f}x "
                 f"(CPU {f_cpu:.3f} s)")
    ok &= target(">= 1.2x the scalar obstacle-free baseline", s_wall / f_wall >= 1.2,
                 f"{s_wall / f_wall:.2f}x (CPU {s_cpu / f_cpu:.2f}x)")

    # One step at (3, 5): the paper's fleet at its starts among its obstacles.
    obs = ObstacleSet.compile(scn.obstacles)
    pos = np.array([[v.start_x_m, v.start_y_m] for v in scn.vehicles])
    psi = np.array(psi_free)
    inputs = GuidanceInputs(
        t_s=0.0, position_m=pos,
        ground_velocity_m_s=20.0 * np.column_stack([np.cos(psi), np.sin(psi)]),
        heading_rad=psi, altitude_m=np.full(3, 100.0), altitude_target_m=np.full(3, 100.0),
        dt_s=np.full(3, scn.dt_s), live=np.ones(3, dtype=bool), target_position_m=(-400.0, 0.0),
        target_velocity_m_s=(0.0, 10.0), wind_m_s=(0.0, 0.0))
    state = GuidanceState.initial(3, obs.count)
    t_ref = time_call(lambda: guidance_step(scn.guidance, obs, state, inputs))
    t_wrap = time_call(lambda: gf.guidance_step(scn.guidance, obs, state, inputs))
    stepper = stepper_for(scn.guidance, obs, inputs)
    tp, tv, wd = inputs.target_position_m, inputs.target_velocity_m_s, inputs.wind_m_s
    t_fast = time_call(lambda: stepper.step(0.0, tp, tv, wd))
    in_loop = f_wall / round(scn.duration_s / scn.dt_s)
    print(f"  one step (3, 5): numpy {t_ref * 1e6:.1f} us; compiled: guidance_fast.Stepper.step "
          f"{t_fast * 1e6:.1f} us (a Python call, buffers allocated once), guidance_step "
          f"{t_wrap * 1e6:.1f} us (the reference's dataclasses packed and unpacked each call), "
          f"inside the compiled loop {in_loop * 1e6:.1f} us (kinematics and recording "
          f"included)")
    ok &= target("one step at (3, 5) <= 10 us (Python call: Stepper.step)", t_fast <= 10e-6,
                 f"{t_fast * 1e6:.1f} us (guidance_step with dataclasses: {t_wrap * 1e6:.1f} us)")
    ok &= target("one step at (3, 5) <= 10 us (inside the compiled loop)", in_loop <= 10e-6,
                 f"{in_loop * 1e6:.1f} us")

    # (1000, 200) packed: every vehicle within the window of every obstacle.
    rng = np.random.default_rng(18)
    params = PAPER.with_changes(vortex_gain=0.3)
    side = 400.0
    pobs = ObstacleSet.compile(make_obstacles(200, side, rng))
    pin = make_inputs(1000, side, rng)
    frac = in_reach(params, pobs, pin)
    pstate = GuidanceState.initial(1000, pobs.count)
    p_ref = time_call(lambda: guidance_step(params, pobs, pstate, pin), repeats=3)
    one = stepper_for(params, pobs, pin)
    par = stepper_for(params, pobs, pin, parallel=True)
    ptp, ptv, pwd = pin.target_position_m, pin.target_velocity_m_s, pin.wind_m_s
    p_one = time_call(lambda: one.step(0.0, ptp, ptv, pwd), repeats=3)
    p_par = time_call(lambda: par.step(0.0, ptp, ptv, pwd), repeats=3)
    p_fast = min(p_par, p_one)
    print(f"  one step (1000, 200) packed ({frac:.0%} of pairs in reach): numpy "
          f"{p_ref * 1e3:.2f} ms, compiled {p_one * 1e3:.2f} ms on one core, "
          f"{p_par * 1e3:.2f} ms parallel on {os.cpu_count()} cores")
    ok &= target("one step at (1000, 200) packed <= 8 ms", p_fast <= 8e-3,
                 f"{p_fast * 1e3:.2f} ms")

    # The whole command, figures included.
    cmd = [sys.executable, "-m", "sim.cli", "scenario", str(ROOT / "configs" / "paper.yaml"),
           "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    walls, cpus = [], []
    for _ in range(3):
        with tempfile.TemporaryDirectory() as tmp:
            c0 = _children_cpu_s()
            t0 = time.perf_counter()
            subprocess.run([*cmd, "--out", tmp], env=env, check=False,
                           stdout=subprocess.DEVNULL)
            walls.append(time.perf_counter() - t0)
            cpus.append(_children_cpu_s() - c0)
    whole = statistics.median(walls)
    ok &= target("`sim scenario` paper, figures included, warm kernel cache < 2 s",
                 whole < 2.0, f"{whole:.2f} s wall (median of 3; CPU "
                 f"{statistics.median(cpus):.2f} s, the figure worker's included)")
    if cold:
        with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as cache:
            t0 = time.perf_counter()
            subprocess.run([*cmd, "--out", tmp], env={**env, "NUMBA_CACHE_DIR": cache},
                           check=False, stdout=subprocess.DEVNULL)
            print(f"  cold: the same command into an empty kernel cache (first compile): "
                  f"{time.perf_counter() - t0:.1f} s wall")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = simulate(scn)
        write_run_outputs(tmp, res.trajectory, scn.resolved(res.start_headings_rad),
                          sample_period_s=scn.sample_period_s, figures=False)
        print(f"  in-process: simulate + metrics, trajectory.csv and JSON (no figures): "
              f"{time.perf_counter() - t0:.2f} s")
    if memory:
        ok &= bench_memory()
    return ok


MEMORY_CHILD = r"""
import math, resource, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1] + "/scripts")
from dataclasses import replace
from bench_guidance import make_obstacles
from sim.world.scenario import load_scenario
from sim.world.simulator import simulate
from companion.guidance import ObstacleSet
scn = load_scenario(sys.argv[1] + "/configs/paper.yaml")
rng = np.random.default_rng(1000)
side = 1500.0 * math.sqrt(200 / 10)
obstacles = tuple(make_obstacles(200, side, rng))
vehicles = tuple(replace(scn.vehicles[i % 3], name=f"uav{i}", start_x_m=float(x),
                         start_y_m=float(y))
                 for i, (x, y) in enumerate(rng.uniform(-side / 2, side / 2, (1000, 2))))
big = replace(scn, vehicles=vehicles, obstacles=obstacles)
t0 = time.perf_counter()
res = simulate(big, record_period_s=big.sample_period_s)
wall = time.perf_counter() - t0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(f"{wall:.1f} {rss:.0f} {res.trajectory.x_m.shape[0]}")
"""


def bench_memory() -> bool:
    out = subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(ROOT)], capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, check=False)
    if out.returncode != 0:
        print(out.stderr[-2000:])
        return target("1000 vehicles, 200 elements, 500 s: RSS < 2 GB", False, "run failed")
    wall, rss, rows = out.stdout.split()[-3:]
    return target("1000 vehicles, 200 elements, 500 s, decimated to 0.1 s: RSS < 2 GB",
                  float(rss) < 2048, f"peak RSS {float(rss):.0f} MiB ({rows} trajectory rows, "
                  f"{float(wall):.0f} s wall)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-sim", action="store_true")
    parser.add_argument("--cold", action="store_true",
                        help="also time a first compile of the kernels into an empty cache")
    parser.add_argument("--memory", action="store_true",
                        help="also run the 1000-vehicle, 200-element, 500 s memory target")
    args = parser.parse_args()
    print(f"Machine: {platform.machine()}, {platform.processor() or 'cpu'}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}, "
          f"compiled backend: {'yes' if gf.available() else 'no'}; load average "
          f"{os.getloadavg()[0]:.1f}")
    gf.warm_up()
    ok = bench_steps(args.repeats)
    if not args.skip_sim:
        ok &= bench_simulation(max(3, args.repeats // 2), args.cold, args.memory)
    print("\nall floors and targets met" if ok else "\nsome floors or targets NOT met")
    for name, good, detail in RESULTS:
        print(f"  {'PASS' if good else 'FAIL'}  {name}: {detail}")
    return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
