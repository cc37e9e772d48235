"""``sim suite``: two tiny scenarios flown with two presets in two processes (the table, the
files, suite.json, the exit codes of --require, bad arguments), and the suite's disturbance and
range judging on synthetic trajectories."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from companion.analysis.trajectory import Trajectory
from sim.cli import main as sim_main
from sim.suite.cli import COLUMNS
from sim.suite.measure import (
    RANGE_TRANSIENT_S,
    expectations_verdict,
    last_disturbance_s,
    obstacle_active,
    scenario_for,
    separation_verdict,
    tight_measures,
)
from tests.scenarios import ROOT

ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}


def _on_orbit(duration_s: float, name: str, **extra: Any) -> dict[str, Any]:
    """Three vehicles evenly spaced on the 300 m orbit of a stationary target."""
    vehicles = [{"name": f"uav{k + 1}",
                 "start": {"x_m": round(300 * math.cos(math.radians(120 * k)), 3),
                           "y_m": round(300 * math.sin(math.radians(120 * k)), 3),
                           "heading": "field"},
                 "altitude_m": 100 + 10 * k} for k in range(3)]
    return {"name": name, "duration_s": duration_s, "dt_s": 0.05, "origin": ORIGIN,
            "wind_m_s": [0, 0], "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]},
            "vehicles": vehicles, "guidance": {"phase_spacing_deg": "auto"},
            "output": {"sample_period_s": 0.5}, **extra}


@pytest.fixture(scope="module")
def suite_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """a_steady: 200 s on the orbit (paper PASS; tight PASS: judged from 150 s on);
    b_short: 60 s (paper TOO SHORT; tight FAIL: no sample 150 s after the start)."""
    folder = tmp_path_factory.mktemp("suite")
    (folder / "a_steady.yaml").write_text(yaml.safe_dump(_on_orbit(200, "a")))
    (folder / "b_short.yaml").write_text(yaml.safe_dump(_on_orbit(60, "b")))
    (folder / "notes.txt").write_text("not a scenario\n")
    return folder


def _suite(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sim.cli", "suite", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, check=False)


@pytest.fixture(scope="module")
def default_run(suite_dir: Path, tmp_path_factory: pytest.TempPathFactory
                ) -> tuple[subprocess.CompletedProcess[str], Path]:
    out = tmp_path_factory.mktemp("out")
    return _suite(str(suite_dir), "--out", str(out), "--jobs", "2"), out


@pytest.mark.process
def test_the_table_has_a_row_per_scenario_and_preset(
        default_run: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    proc, _ = default_run
    assert proc.returncode == 0, proc.stderr  # --require none: every row ran
    lines = proc.stdout.splitlines()
    assert lines[0] == "| " + " | ".join(COLUMNS) + " |"
    for column in ("settle s", "phase5 s", "final gaps deg", "final range err m", "min clear m",
                   "min sep m", "max turn rad/s", "paper", "tight"):
        assert column in COLUMNS
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]
            if line.startswith("| ")]
    assert [(r[0], r[1]) for r in rows] == [
        ("a_steady", "companion-20hz"), ("a_steady", "phase-pi"),
        ("b_short", "companion-20hz"), ("b_short", "phase-pi")]
    assert all(len(r) == len(COLUMNS) for r in rows)
    paper, tight, expect = (COLUMNS.index(c) for c in ("paper", "tight", "expect"))
    assert [r[paper] for r in rows] == ["PASS", "PASS", "TOO SHORT", "TOO SHORT"]
    assert [r[tight] for r in rows[:2]] == ["PASS", "PASS"]
    assert all(r[tight] == "FAIL (range (no sample to judge))" for r in rows[2:])
    assert [r[expect] for r in rows] == ["-"] * 4  # no expect: mapping
    assert [r[COLUMNS.index("infeasible")] for r in rows] == ["-"] * 4
    assert rows[0][5] == "120/120/120"  # final gaps
    assert "4 rows in" in lines[-1] and "2 processes" in lines[-1]
    assert "[4/4]" in proc.stderr


@pytest.mark.process
def test_suite_json_and_the_run_files(
        default_run: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    proc, out = default_run
    assert proc.returncode == 0, proc.stderr
    suite = json.loads((out / "suite.json").read_text())
    assert suite["presets"] == ["companion-20hz", "phase-pi"] and suite["jobs"] == 2
    assert suite["criteria"]["range_transient_s"] == RANGE_TRANSIENT_S
    assert suite["passed"] is True and suite["require"] == "none"
    assert len(suite["rows"]) == 4
    row = suite["rows"][1]
    assert (row["scenario"], row["preset"]) == ("a_steady", "phase-pi")
    assert row["dist_s"] == 0.0 and row["range_from_s"] == RANGE_TRANSIENT_S
    assert row["range_err_m"] is not None and row["range_err_m"] <= 2.0
    assert row["phase5_s"] == 0.0 and row["phase_ok"] is True
    assert row["min_clearance_m"] is None and row["min_separation_m"] > 500
    run = out / "a_steady" / "phase-pi"
    assert sorted(p.name for p in run.iterdir()) == [
        "metrics.json", "scenario.resolved.json", "trajectory.csv"]
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["verdict"] == row["paper"] == "PASS"
    resolved = json.loads((run / "scenario.resolved.json").read_text())
    assert resolved["guidance"]["phase_controller"] == "pi"
    csv_rows = (run / "trajectory.csv").read_text().count("\n") - 1
    assert csv_rows == 3 * (200 / 0.5 + 1)  # decimated to the scenario's 0.5 s


@pytest.mark.process
def test_require_sets_the_exit_code(suite_dir: Path, tmp_path: Path) -> None:
    tight = _suite(str(suite_dir), "--out", str(tmp_path / "t"), "--only", "a_",
                   "--preset", "phase-pi", "--require", "tight", "--jobs", "1")
    assert tight.returncode == 0, tight.stderr
    assert len([ln for ln in tight.stdout.splitlines() if ln.startswith("| a_steady")]) == 1
    paper = _suite(str(suite_dir), "--out", str(tmp_path / "p"), "--only", "b",
                   "--preset", "paper", "--require", "paper")
    assert paper.returncode == 1, paper.stderr
    assert json.loads((tmp_path / "p" / "suite.json").read_text())["passed"] is False


@pytest.mark.process
def test_a_bad_dir_is_one_line_and_exit_2(tmp_path: Path) -> None:
    proc = _suite(str(tmp_path / "nope"), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [f"sim suite: {tmp_path / 'nope'}: not a folder"]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["{dir}", "--out", "{out}", "--only", "zz"], "no scenario (*.yaml) matching --only zz"),
    (["{dir}", "--out", "{out}", "--preset", "fast"], "invalid choice: 'fast'"),
    (["{dir}", "--out", "{out}", "--jobs", "0"], "must be at least 1"),
    (["{dir}", "--out", "{out}", "--require", "all"], "invalid choice: 'all'"),
    (["{dir}"], "--out"),
])
def test_bad_arguments_are_one_line_and_exit_2(suite_dir: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str],
                                               args: list[str], message: str) -> None:
    filled = [a.format(out=tmp_path / "o", dir=suite_dir) for a in args]
    try:
        rc = sim_main(["suite", *filled])
    except SystemExit as exc:  # argparse's usage errors
        rc = exc.code  # type: ignore[assignment]
    assert rc == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("sim suite: ") and message in lines[0]
    assert not (tmp_path / "o").exists()


def test_a_used_out_is_refused_before_any_run(suite_dir: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """One run, one folder: an OUT holding an earlier suite's files is refused (one line,
    exit 2, nothing touched) unless --force."""
    out = tmp_path / "o"
    out.mkdir()
    (out / "suite.json").write_text("{}\n", encoding="utf-8")
    assert sim_main(["suite", str(suite_dir), "--out", str(out)]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"sim suite: --out {out}: not empty")
    assert "--force" in lines[0]
    assert sorted(p.name for p in out.iterdir()) == ["suite.json"]


@pytest.mark.process
def test_a_bad_scenario_file_is_reported_before_any_run(tmp_path: Path) -> None:
    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "x.yaml").write_text(yaml.safe_dump({**_on_orbit(60, "x"), "wind": [0, 0]}))
    proc = _suite(str(folder), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert lines and all(line.startswith("sim suite: ") for line in lines)
    assert "wind" in proc.stderr and not (tmp_path / "o").exists()


# -- the judging, on synthetic trajectories (in process) -------------------------------------

def _circle_traj(scn_t: np.ndarray, radius: np.ndarray, n: int = 3) -> Trajectory:
    """n vehicles evenly spaced about the origin at ``radius`` (per time), target at rest."""
    t = np.repeat(scn_t, n)
    k = np.tile(np.arange(n), len(scn_t))
    ang = 2 * np.pi * k / n + 0.01 * t
    r = np.repeat(radius, n)
    zeros = np.zeros(len(t))
    return Trajectory.from_columns(t, [f"uav{i + 1}" for i in k], r * np.cos(ang),
                                   r * np.sin(ang), zeros + 100, zeros, zeros + 20, zeros,
                                   zeros, zeros)


def test_the_last_disturbance_is_the_last_leg_change_or_obstacle_window(tmp_path: Path) -> None:
    legs = {"start_m": [0, 0], "velocity_m_s": [0, 10],
            "legs": [{"duration_s": 100}, {"duration_s": 50, "speed_m_s": 0},
                     {"duration_s": 250, "speed_m_s": 10}]}
    path = tmp_path / "legs.yaml"
    path.write_text(yaml.safe_dump(_on_orbit(400, "legs", target=legs)))
    scn = scenario_for(path, "phase-pi")
    t = np.arange(0.0, 400.0, 1.0)
    traj = _circle_traj(t, np.full(len(t), 300.0))
    resolved = scn.resolved()
    active = obstacle_active(scn, traj, resolved)
    assert not active.any() and last_disturbance_s(scn, traj, active) == 150.0

    # A 40 m disc moving east at 10 m/s from 600 m east of the target: a vehicle is in its
    # source window while its clearance is below inflation 50 + window_off 600 m, which the
    # vehicle nearest to it (from 300 m east, turning at 0.01 rad/s) leaves at about 36.5 s.
    disc = [{"id": "d", "kind": "circle", "center_m": [600, 0], "radius_m": 40,
             "velocity_m_s": [10, 0]}]
    path.write_text(yaml.safe_dump(_on_orbit(400, "disc", obstacles=disc)))
    scn = scenario_for(path, "phase-pi")
    active = obstacle_active(scn, traj, scn.resolved())
    dist = last_disturbance_s(scn, traj, active)
    assert active[0] and 36 <= dist <= 37
    assert dist == float(traj.t_s[active].max())


def test_range_is_judged_from_the_later_of_phase_settle_and_disturbance_plus_transient(
        tmp_path: Path) -> None:
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(_on_orbit(400, "s")))
    scn = scenario_for(path, "phase-pi")
    t = np.arange(0.0, 400.0, 0.5)
    # Evenly spaced from the start (phase5 0 s); 10 m off the orbit until 120 s, 1 m after.
    radius = np.where(t < 120, 310.0, 301.0)
    got = tight_measures(scn, _circle_traj(t, radius), scn.resolved())
    assert got["phase5_s"] == 0.0 and got["dist_s"] == 0.0
    assert got["range_from_s"] == RANGE_TRANSIENT_S
    assert got["range_err_m"] == pytest.approx(1.0) and got["tight"] == "PASS"
    assert got["range_last_out_s"] == pytest.approx(119.5)
    # The range still 10 m off after the transient: FAIL on range.
    radius = np.where(t < 200, 310.0, 301.0)
    got = tight_measures(scn, _circle_traj(t, radius), scn.resolved())
    assert got["range_err_m"] == pytest.approx(10.0)
    assert got["tight"] == "FAIL" and got["tight_failing"] == ["range"]


def test_the_tight_verdict_needs_the_minimum_separation() -> None:
    tight = {"tight": "PASS", "tight_failing": []}
    assert separation_verdict(tight, 50.0, 50.0, 3)["tight"] == "PASS"
    closer = separation_verdict(tight, 49.9, 50.0, 3)
    assert closer["tight"] == "FAIL" and closer["tight_failing"] == ["separation"]
    assert separation_verdict(tight, None, 50.0, 1) == {**tight, "separation_ok": None}
    failing = separation_verdict({"tight": "FAIL", "tight_failing": ["phase"]}, 10.0, 50.0, 2)
    assert failing["tight_failing"] == ["phase", "separation"]


def test_expected_figures_are_checked_one_by_one() -> None:
    metrics = {"fleet": {"min_vehicle_separation_m": 80.0},
               "vehicles": {"uav1": {"min_clearance_m": None}}}
    report = {"infeasible": True, "infeasible_first_s": 0.0,
              "infeasible_reasons": ["orbit-none"],
              "vehicles": {"uav1": {"field_speed_m_s": {"min": 20.0, "max": 20.0}}}}
    tight = {"tight": "FAIL", "range_err_m": 58.0}
    expect = {"infeasible": True, "infeasible_reasons": ["orbit-none"],
              "infeasible_first_s_max": 0.0, "field_speed_m_s": [20.0, 0.001],
              "range_err_m_max": 100, "min_separation_m_min": 50, "tight": "FAIL"}
    assert expectations_verdict(expect, metrics, report, tight) == {
        "expect": "PASS", "expect_failing": []}
    assert expectations_verdict(None, metrics, report, tight)["expect"] is None
    wrong = {**expect, "infeasible_reasons": ["orbit-speed"], "field_speed_m_s": [18.0, 0.5],
             "range_err_m_max": 50, "min_separation_m_min": 90, "tight": "PASS"}
    got = expectations_verdict(wrong, metrics, report, tight)
    assert got["expect"] == "FAIL"
    assert got["expect_failing"] == ["infeasible_reasons", "field_speed", "range_err_m",
                                     "min_separation_m", "tight"]
    silent = {**report, "infeasible": False, "infeasible_first_s": None}
    assert expectations_verdict(expect, metrics, silent, tight)["expect_failing"] == [
        "infeasible", "infeasible_first_s"]

