"""Trajectory I/O, run metrics and figures, checked against analytically built runs.

The synthetic runs put vehicles exactly on known curves about a moving target, so every
metric has a closed-form value to compare with.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.analysis.clearance import clearance_m, min_clearance_m, obstacles_from_resolved
from companion.analysis.fleet_grid import desired_gaps_deg, fleet_grid, phase_gaps
from companion.analysis.metrics import compute_metrics, metrics_pass, write_metrics_json
from companion.analysis.plots import write_figures
from companion.analysis.trajectory import HEADER, Trajectory
from companion.guidance.geometry import circle_polygon
from companion.guidance.obstacles import Obstacle
from tests.helpers.orbits import orbit_samples

RD_M = 300.0
TAU_S = 40.0
START_ERROR_M = 200.0
OMEGA_RAD_S = 20.0 / RD_M
TARGET_VELOCITY_M_S = (5.0, 2.0)
SETTLE_S = TAU_S * math.log(START_ERROR_M / 15.0)
"""Analytic time at which the range error 200 exp(-t / tau) reaches 15 m."""

PhaseFn = Callable[[np.ndarray], np.ndarray]


def target_xy(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return TARGET_VELOCITY_M_S[0] * t_s, TARGET_VELOCITY_M_S[1] * t_s


def radius_m(t_s: np.ndarray) -> np.ndarray:
    return RD_M + START_ERROR_M * np.exp(-t_s / TAU_S)


def orbit_run(phases: dict[str, PhaseFn], *, duration_s: float = 400.0, dt_s: float = 0.1,
              end_s: dict[str, float] | None = None,
              offset_s: float = 0.033) -> Trajectory:
    """Vehicles on r(t) = r_d + 200 exp(-t/tau) about a moving target, one stub clock each
    (vehicle i samples at i * offset_s + k dt_s)."""
    parts = []
    for i, (name, phase) in enumerate(phases.items()):
        stop = (end_s or {}).get(name, duration_s)
        t = np.arange(i * offset_s, stop + 1e-9, dt_s)
        tx, ty = target_xy(t)
        th = phase(t)
        r = radius_m(t)
        parts.append(orbit_samples(name, t, tx, ty, th, r, OMEGA_RAD_S))
    return Trajectory.concat(parts)


def even_phases() -> dict[str, PhaseFn]:
    """a, b, c at 0/120/240 deg, except that b starts 60 deg ahead and converges (tau 50 s):
    gaps 120 + d, 120 - d, 120 with d = 60 exp(-t/50), within 20 deg from 50 ln 3 s."""
    return {
        "a": lambda t: OMEGA_RAD_S * t,
        "b": lambda t: OMEGA_RAD_S * t + np.radians(120.0 + 60.0 * np.exp(-t / 50.0)),
        "c": lambda t: OMEGA_RAD_S * t + math.radians(240.0),
    }


def resolved(obstacles: list[dict[str, Any]] | None = None,
             spacing: float | str = "auto") -> dict[str, Any]:
    return {"standoff_radius_m": RD_M, "phase_spacing_deg": spacing,
            "obstacles": obstacles or []}


def square(x0: float, y0: float, side: float, oid: str = "sq",
           velocity: tuple[float, float] = (0.0, 0.0)) -> dict[str, Any]:
    return {"id": oid, "kind": "polygon", "velocity_m_s": list(velocity),
            "polygon_m": [[x0, y0], [x0 + side, y0], [x0 + side, y0 + side],
                          [x0, y0 + side]]}


def line_run(duration_s: float = 100.0, dt_s: float = 0.05) -> Trajectory:
    """One vehicle flying along y = 0 at 10 m/s from x = 0, target at the origin."""
    t = np.arange(0.0, duration_s + 1e-9, dt_s)
    n = t.size
    return Trajectory.from_columns(t, ["solo"] * n, 10.0 * t, np.zeros(n), np.full(n, 50.0),
                                   np.zeros(n), np.full(n, 10.0), np.zeros(n), np.zeros(n),
                                   np.zeros(n))


# -- trajectory ------------------------------------------------------------------------------

def test_csv_round_trip_keeps_values_and_empty_targets(tmp_path: Path) -> None:
    traj = orbit_run(even_phases(), duration_s=20.0)
    tx = np.array(traj.target_x_m)
    ty = np.array(traj.target_y_m)
    tx[::7] = np.nan
    ty[::7] = np.nan
    traj = Trajectory.from_columns(traj.t_s, traj.vehicle, traj.x_m, traj.y_m, traj.h_m,
                                   traj.psi_rad, traj.airspeed_m_s, traj.turn_rate_rad_s,
                                   tx, ty)
    path = traj.write_csv(tmp_path / "trajectory.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == HEADER
    assert lines[1].endswith(",,")  # row 0 has no target: two empty trailing fields
    back = Trajectory.read_csv(path)
    assert len(back) == len(traj)
    assert back.vehicle.tolist() == traj.vehicle.tolist()
    np.testing.assert_allclose(back.t_s, traj.t_s, atol=5e-4)
    for name in ("x_m", "y_m", "h_m", "airspeed_m_s"):
        np.testing.assert_allclose(getattr(back, name), getattr(traj, name), atol=5e-5)
    for name in ("psi_rad", "turn_rate_rad_s"):
        np.testing.assert_allclose(getattr(back, name), getattr(traj, name), atol=5e-7)
    assert np.array_equal(np.isnan(back.target_x_m), np.isnan(tx))
    np.testing.assert_allclose(back.target_y_m, ty, atol=5e-5)  # NaN == NaN here


@pytest.mark.parametrize(("line", "needle", "column"), [
    ("1.0,a,abc,0,0,0,0,0,0,0", "not a number", "x_m"),
    ("1.0,a,0,0,0,0,0,0,0", "fields", None),
    ("1.0,,0,0,0,0,0,0,0,0", "empty vehicle", "vehicle"),
    ("1.0,a,0,,0,0,0,0,0,0", "not a number", "y_m"),
    ("1.0,a,0,0,0,nan,0,0,0,0", "finite", "psi_rad"),
    ("1.0,a,0,0,0,0,0,0,5.0,", "empty while", "target_y_m"),
])
def test_read_csv_names_file_line_and_column(tmp_path: Path, line: str, needle: str,
                                             column: str | None) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(f"{HEADER}\n0.0,a,0,0,0,0,0,0,,\n{line}\n0.2,a,0,0,0,0,0,0,0,0\n")
    with pytest.raises(ValueError, match="line 3") as info:
        Trajectory.read_csv(path)
    message = str(info.value)
    assert "bad.csv" in message
    assert needle in message
    if column is not None:
        assert f"column {column}" in message


def test_read_csv_rejects_wrong_header(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("t_s,vehicle,x_m\n0,a,1\n")
    with pytest.raises(ValueError, match=r"t\.csv: line 1: header"):
        Trajectory.read_csv(path)


def test_vehicles_for_vehicle_concat_and_decimate() -> None:
    a = Trajectory.from_columns([2.0, 0.0, 1.0], ["z", "z", "z"], [2, 0, 1], [0, 0, 0],
                                [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0])
    b = Trajectory.from_columns([0.5, 1.5], ["b", "b"], [5, 6], [0, 0], [0, 0], [0, 0],
                                [0, 0], [0, 0])
    assert a.for_vehicle("z").t_s.tolist() == [0.0, 1.0, 2.0]
    assert a.for_vehicle("z").x_m.tolist() == [0.0, 1.0, 2.0]
    merged = Trajectory.concat([a, b])
    assert merged.vehicles() == ["z", "b"]
    assert merged.t_s.tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert merged.vehicle.tolist() == ["z", "b", "z", "b", "z"]
    assert np.isnan(merged.target_x_m).all()

    run = orbit_run(even_phases(), duration_s=30.0)  # 0.1 s samples, per-vehicle offsets
    small = run.decimate(1.0)
    for i, name in enumerate(small.vehicles()):
        t = small.for_vehicle(name).t_s
        assert t.size == 30 if i else 31  # vehicle a samples at exactly 30.0 s as well
        # First sample of each second: less than one sample period after the full second.
        frac = t - np.floor(t + 1e-9)
        assert np.all(frac < 0.1 + 1e-9)
        assert np.all(np.diff(np.floor(t + 1e-9)) == 1)
    with pytest.raises(ValueError, match="period"):
        run.decimate(0.0)


# -- metrics ---------------------------------------------------------------------------------

def test_range_and_phase_metrics_match_the_construction() -> None:
    traj = orbit_run(even_phases())
    m = compute_metrics(traj, resolved())
    assert set(m) == {"vehicles", "fleet", "window", "scenario", "criteria", "verdict",
                      "failing", "failures"}
    assert list(m["vehicles"]) == ["a", "b", "c"]
    for v in m["vehicles"].values():
        # Sampled every 0.1 s: the first sample at or after the analytic crossing.
        assert SETTLE_S <= v["settle_time_s"] <= SETTLE_S + 0.1 + 1e-9
        # Largest error in the last 100 s is at its start, t = 300 s (within a sample).
        assert v["range_error_max_m"] == pytest.approx(
            START_ERROR_M * math.exp(-300.0 / TAU_S), rel=3e-3)
        # The final value is at the last sample, t = 400 s (within a sample).
        assert v["range_error_final_m"] == pytest.approx(
            START_ERROR_M * math.exp(-400.0 / TAU_S), rel=3e-3)
        assert v["max_turn_rate_rad_s"] == pytest.approx(OMEGA_RAD_S)
        assert v["min_clearance_m"] is None  # no obstacles
    fleet = m["fleet"]
    d_end = 60.0 * math.exp(-300.0 / 50.0)  # b's phase offset at the start of the window
    assert fleet["phase_gap_deg"]["min"] == pytest.approx(120.0 - d_end, abs=0.02)
    assert fleet["phase_gap_deg"]["max"] == pytest.approx(120.0 + d_end, abs=0.02)
    assert fleet["phase_gap_error_deg_max"] == pytest.approx(d_end, abs=0.02)
    assert fleet["phase_gap_desired_deg"] == pytest.approx([120.0] * 3)
    grid_dt = 0.1
    assert 50.0 * math.log(3.0) - grid_dt <= fleet["phase_settle_time_s"] \
        <= 50.0 * math.log(3.0) + grid_dt
    # All on one radius r(t): pair distance is the chord 2 r sin(gap / 2), evaluated densely.
    t = np.linspace(0.0, 400.0, 400001)
    th = {k: f(t) for k, f in even_phases().items()}
    r = radius_m(t)
    chord = [2 * r * np.abs(np.sin((th[p] - th[q]) / 2)) for p, q in
             (("a", "b"), ("b", "c"), ("a", "c"))]
    assert fleet["min_vehicle_separation_m"] == pytest.approx(float(np.min(chord)), abs=0.05)
    assert m["criteria"]["range"]["limit"] == 15.0
    assert m["criteria"]["phase"]["limit"] == 20.0
    assert m["window"]["requested_s"] == 100.0
    assert m["window"]["window_s"] == pytest.approx(100.0)
    assert metrics_pass(m) == []
    assert m["verdict"] == "PASS"


def test_range_tolerance_and_never_settling_are_reported() -> None:
    traj = orbit_run(even_phases())
    m = compute_metrics(traj, resolved(), range_tol_m=1.0)
    expected = TAU_S * math.log(START_ERROR_M / 1.0)
    assert expected <= m["vehicles"]["a"]["settle_time_s"] <= expected + 0.1 + 1e-9
    assert m["criteria"]["range"]["limit"] == 1.0
    m = compute_metrics(traj, resolved(), range_tol_m=0.001)  # 200 exp(-10) = 9 mm at the end
    assert m["vehicles"]["a"]["settle_time_s"] is None
    failures = metrics_pass(m)
    assert any(f.startswith("a:") and "never settled" in f for f in failures)
    assert len([f for f in failures if "never settled" in f]) == 3


def test_settle_time_limit_and_turn_rate_failures() -> None:
    traj = orbit_run(even_phases())
    turn = np.array(traj.turn_rate_rad_s)
    turn[np.flatnonzero(traj.vehicle == "c")[50]] = -0.25  # abs() must catch a negative spike
    traj = Trajectory.from_columns(traj.t_s, traj.vehicle, traj.x_m, traj.y_m, traj.h_m,
                                   traj.psi_rad, traj.airspeed_m_s, turn, traj.target_x_m,
                                   traj.target_y_m)
    m = compute_metrics(traj, resolved())
    assert m["vehicles"]["c"]["max_turn_rate_rad_s"] == pytest.approx(0.25)
    failures = metrics_pass(m, settle_time_max_s=100.0)
    assert len(failures) == 4
    assert sum("settle time" in f for f in failures) == 3  # settle ~103.6 s > 100 s
    assert any(f.startswith("c:") and "turn rate" in f for f in failures)


def test_vehicle_lost_mid_run_others_judged_against_auto_spacing() -> None:
    # c stops at 200 s; b then moves from 120 to 180 deg ahead of a over 200-260 s.
    def ramp(t: np.ndarray) -> np.ndarray:
        return np.clip((t - 200.0) / 60.0, 0.0, 1.0)

    phases: dict[str, PhaseFn] = {
        "a": lambda t: OMEGA_RAD_S * t,
        "b": lambda t: OMEGA_RAD_S * t + np.radians(120.0 + 60.0 * ramp(t)),
        "c": lambda t: OMEGA_RAD_S * t + math.radians(240.0),
    }
    traj = orbit_run(phases, end_s={"c": 200.0})
    grid = fleet_grid(traj)
    c = grid.vehicles.index("c")
    assert grid.present[c, grid.t_s < 200.0].all()
    assert not grid.present[c, grid.t_s > 201.0 + 1e-6].any()  # last sample + 1 s hold

    m = compute_metrics(traj, resolved())
    fleet = m["fleet"]
    assert fleet["phase_gap_deg"]["min"] == pytest.approx(180.0, abs=0.01)
    assert fleet["phase_gap_deg"]["max"] == pytest.approx(180.0, abs=0.01)
    assert fleet["phase_gap_desired_deg"] == pytest.approx([180.0, 180.0])
    # After c is gone the gaps are 120 + 60 s and 240 - 60 s against 180: within 20 deg once
    # the ramp s reaches 2/3, at 240 s.
    assert fleet["phase_settle_time_s"] == pytest.approx(240.0, abs=0.11)
    assert m["vehicles"]["c"]["range_error_max_m"] is None  # no samples in the window
    assert m["criteria"]["range"]["vehicles"]["c"]["pass"] is None  # not judged
    assert m["vehicles"]["c"]["settle_time_s"] == pytest.approx(SETTLE_S, abs=0.11)
    assert metrics_pass(m) == []

    # With a fixed 120 deg spacing the two survivors are a chain 120/240 apart, not 180/180.
    m = compute_metrics(traj, resolved(spacing=120.0))
    assert m["fleet"]["phase_gap_error_deg_max"] == pytest.approx(60.0, abs=0.01)
    assert any("phase gaps" in f for f in metrics_pass(m))


def test_chain_spacing_two_vehicles_at_90_deg() -> None:
    phases: dict[str, PhaseFn] = {"lead": lambda t: OMEGA_RAD_S * t,
                                  "wing": lambda t: OMEGA_RAD_S * t - math.radians(90.0)}
    traj = orbit_run(phases, duration_s=300.0)
    m = compute_metrics(traj, resolved(spacing=90.0))
    assert m["fleet"]["phase_gap_deg"]["min"] == pytest.approx(90.0, abs=0.01)
    assert m["fleet"]["phase_gap_deg"]["max"] == pytest.approx(270.0, abs=0.01)
    assert m["fleet"]["phase_gap_error_deg_max"] == pytest.approx(0.0, abs=0.01)
    assert m["fleet"]["phase_gap_desired_deg"] == pytest.approx([90.0, 270.0])
    assert metrics_pass(m) == []
    # The same run judged against auto spacing (180 deg) is 90 deg off.
    m_auto = compute_metrics(traj, resolved())
    assert m_auto["fleet"]["phase_gap_error_deg_max"] == pytest.approx(90.0, abs=0.01)
    assert m_auto["fleet"]["phase_settle_time_s"] is None
    assert any("phase gaps" in f for f in metrics_pass(m_auto))


def test_empty_run_does_not_pass() -> None:
    m = compute_metrics(Trajectory.empty(), resolved())
    assert m["vehicles"] == {}
    assert m["fleet"]["phase_settle_time_s"] is None
    assert metrics_pass(m) == ["run: no vehicle samples"]


def test_desired_gaps() -> None:
    assert desired_gaps_deg(None, 4).tolist() == [90.0] * 4
    assert desired_gaps_deg(120.0, 3).tolist() == [120.0] * 3
    assert desired_gaps_deg(90.0, 2).tolist() == [90.0, 270.0]
    assert desired_gaps_deg(100.0, 3).tolist() == [100.0, 100.0, 160.0]


def test_clearance_static_square_and_wall() -> None:
    traj = line_run()  # x = 0..1000 along y = 0
    obstacles = [square(400.0, 100.0, 200.0, "sq"),
                 {"id": "w", "kind": "wall", "velocity_m_s": [0.0, 0.0],
                  "polygon_m": [[1200.0, -500.0], [1200.0, 500.0]]}]
    m = compute_metrics(traj, resolved(obstacles))
    assert m["vehicles"]["solo"]["min_clearance_m"] == pytest.approx(100.0, abs=1e-9)
    # Without the square the wall 200 m beyond the end of the path is the nearest.
    m = compute_metrics(traj, resolved(obstacles[1:]))
    assert m["vehicles"]["solo"]["min_clearance_m"] == pytest.approx(200.0, abs=1e-9)
    # A path through the square: negative clearance, reported as a failure.
    m = compute_metrics(traj, resolved([square(400.0, -50.0, 200.0)]))
    assert m["vehicles"]["solo"]["min_clearance_m"] == pytest.approx(-50.0, abs=0.5)
    assert any("clearance" in f for f in metrics_pass(m))


def test_clearance_moving_obstacles_use_each_sample_time() -> None:
    traj = line_run()  # vehicle at (10 t, 0)
    # The square's bottom edge descends from y = 300 at 1 m/s: at t = 0 it is 300 m away, but
    # the closest approach is to its bottom-right corner (600, 300 - t) at t = 12600 / 202.
    moving = square(400.0, 300.0, 200.0, "down", velocity=(0.0, -1.0))
    t_star = 12600.0 / 202.0
    expected = math.hypot(10 * t_star - 600.0, 300.0 - t_star)
    m = compute_metrics(traj, resolved([moving]))
    assert m["vehicles"]["solo"]["min_clearance_m"] == pytest.approx(expected, abs=0.01)

    # Circles move too (resolved as the scenario writes them: a polygon plus centre/radius).
    c0, radius = complex(800.0, 400.0), 50.0
    circle = {"id": "disc", "kind": "circle", "velocity_m_s": [0.0, -5.0],
              "center_m": [c0.real, c0.imag], "radius_m": radius,
              "polygon_m": [[p.real, p.imag] for p in circle_polygon(c0, radius, 64)]}
    obstacles = obstacles_from_resolved(resolved([circle, moving]))
    assert [o.kind for o in obstacles] == ["circle", "polygon"]
    assert obstacles[0].points_m == ((800.0, 400.0),)
    # Against the obstacles' own per-time evaluation, at every 50th sample.
    got = clearance_m(obstacles, traj.x_m, traj.y_m, traj.t_s)
    for k in range(0, len(traj), 50):
        p = np.array([complex(traj.x_m[k], traj.y_m[k])])
        want = min(float(o.signed_distance_m(p, float(traj.t_s[k]))[0]) for o in obstacles)
        assert got[k] == pytest.approx(want, abs=1e-9)
    # The pruned minimum used by compute_metrics agrees with the exact per-point one.
    assert min_clearance_m(obstacles, traj.x_m, traj.y_m, traj.t_s) == float(got.min())
    # At t = 80 s the disc's centre (800, 400 - 5t) is where the vehicle is: 50 m inside.
    assert float(got.min()) == pytest.approx(-radius, abs=1e-6)


def test_obstacles_from_resolved_rejects_unknown_kind() -> None:
    with pytest.raises(ValueError, match="blob"):
        obstacles_from_resolved({"obstacles": [{"id": "x", "kind": "blob", "polygon_m": []}]})


def test_phase_gaps_grid_and_json(tmp_path: Path) -> None:
    traj = orbit_run(even_phases(), duration_s=50.0)
    gaps = phase_gaps(fleet_grid(traj), None)
    assert np.all(gaps.count[1:] == 3)
    np.testing.assert_allclose(np.nansum(gaps.gaps_deg[1:], axis=1), 360.0)
    path = write_metrics_json(compute_metrics(traj, resolved()), tmp_path / "metrics.json")
    assert '"phase_settle_time_s"' in path.read_text()


def test_write_figures_creates_three_pngs(tmp_path: Path) -> None:
    phases = even_phases()
    traj = orbit_run(phases, duration_s=120.0, end_s={"c": 90.0})
    obstacles = [square(-900.0, -900.0, 200.0, "static"),
                 square(800.0, 0.0, 100.0, "mover", velocity=(-2.0, 1.0)),
                 {"id": "w", "kind": "wall", "velocity_m_s": [0.0, 0.0],
                  "polygon_m": [[-600.0, 700.0], [-300.0, 800.0], [0.0, 700.0]]},
                 {"id": "disc", "kind": "circle", "velocity_m_s": [0.0, 0.0],
                  "center_m": [900.0, 900.0], "radius_m": 60.0,
                  "polygon_m": [[p.real, p.imag] for p in circle_polygon(900 + 900j, 60.0)]}]
    paths = write_figures(traj, resolved(obstacles), tmp_path / "figs")
    assert [p.name for p in paths] == ["fig_trajectories.png", "fig_range.png",
                                       "fig_phase.png"]
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert len(data) > 10_000  # a drawn figure, not an empty canvas


def test_obstacle_helper_matches_guidance_class() -> None:
    # The metrics must measure with the guidance's own geometry.
    ob = obstacles_from_resolved(resolved([square(0.0, 0.0, 10.0)]))[0]
    assert isinstance(ob, Obstacle)
    assert float(ob.signed_distance_m(np.array([5 + 5j]), 0.0)[0]) == pytest.approx(-5.0)


def test_a_path_through_a_wall_between_samples_is_a_hit() -> None:
    """2 m between samples: a path through a wall never comes nearer than ~1 m to it at a
    sample, yet it went through (the fault matrix's runs did): a negative clearance."""
    wall = Obstacle(id="w", kind="wall", points_m=((0.0, 0.0), (0.0, 100.0)))
    t = np.arange(0.0, 20.0, 0.1)
    through_x = -19.3 + 2.0 * t  # samples at x = ..., -0.1, 0.1, ...
    y = np.full(t.shape, 50.0)
    assert min_clearance_m([wall], through_x, y, t) == pytest.approx(-0.1, abs=1e-6)
    beside_y = np.full(t.shape, 101.0)  # passes 1 m beyond the wall's end: no hit
    assert min_clearance_m([wall], through_x, beside_y, t) > 0.9
    moving = Obstacle(id="m", kind="wall", points_m=((0.0, 0.0), (0.0, 100.0)),
                      velocity_m_s=(0.0, 10.0))
    # the wall moves away north: at t ~ 9.7 s (x = 0) it spans y 97-197, so y = 50 is clear
    assert min_clearance_m([moving], through_x, y, t) > 0
