"""Honest results (issue 16): every figure of the run summary and metrics.json named for what
it is, every criterion part of the verdict, the window clipped to the run, and the verdict
written into metrics.json.

Each of the issue's failing situations is a test here: a "final |r - r_d|" that was the maximum
over the last 100 s (21.23 m printed, 2.6 m at the end); a PASS at 21 m against the 15 m range
tolerance; a 60 s fleet run judged on a 100 s window, its start error (699.67 m) printed as
"final"; a metrics.json with the tolerances but no verdict. Built trajectories give the exact
numbers; ``sim scenario`` and the fleet launcher (short runs, in subprocesses) show the CLIs
print and write the same.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.analysis.metrics import (
    RANGE_TOLERANCE_M,
    compute_metrics,
    judge_metrics,
    metrics_pass,
    write_metrics_json,
)
from companion.analysis.outputs import summary_lines, write_run_outputs
from companion.analysis.trajectory import Trajectory
from sim.faults.results import TABLE_HEADER, FaultResult, table_row
from sim.fleet.ports import free_port_bases
from tests.helpers.orbits import orbit_samples
from tests.scenarios import PAPER_YAML, ROOT

RD_M = 300.0
OMEGA_RAD_S = 20.0 / RD_M
CRITERIA = {"length", "settle", "range", "clearance", "turn_rate", "phase"}


def resolved() -> dict[str, Any]:
    return {"standoff_radius_m": RD_M, "phase_spacing_deg": "auto", "obstacles": []}


def decaying_run(error_m: Any, *, duration_s: float, names: tuple[str, ...] = ("a", "b", "c"),
                 dt_s: float = 0.1) -> Trajectory:
    """Vehicles evenly spaced on r(t) = r_d + error_m(t) about a target moving at (5, 2) m/s."""
    parts = []
    for i, name in enumerate(names):
        t = np.arange(0.0, duration_s + 1e-9, dt_s)
        tx, ty = 5.0 * t, 2.0 * t
        th = OMEGA_RAD_S * t + 2 * math.pi * i / len(names)
        r = RD_M + error_m(t)
        parts.append(orbit_samples(name, t, tx, ty, th, r, OMEGA_RAD_S))
    return Trajectory.concat(parts)


# The issue's run: 21.23 m at the start of the last 100 s, 2.6 m at the end (t = 300 s).
TAU_S = 100.0 / math.log(21.23 / 2.6)
E0_M = 21.23 * math.exp(200.0 / TAU_S)
SETTLE_S = TAU_S * math.log(E0_M / RANGE_TOLERANCE_M)  # about 216 s: within 300 s


def issue_run() -> Trajectory:
    return decaying_run(lambda t: E0_M * np.exp(-t / TAU_S), duration_s=300.0)


def test_the_final_error_and_the_max_over_the_window_are_distinct_figures() -> None:
    m = compute_metrics(issue_run(), resolved())
    for v in m["vehicles"].values():
        assert v["range_error_max_m"] == pytest.approx(21.23, abs=0.01)
        assert v["range_error_final_m"] == pytest.approx(2.6, abs=0.01)
        assert "final_range_error_m" not in v  # the old, misnamed key
    lines = "\n".join(summary_lines(m))
    assert "|r - r_d| final 2.60 m, max over the last 100 s 21.23 m" in lines
    assert "final |r - r_d| 21.23" not in lines


def test_the_range_error_is_part_of_the_verdict() -> None:
    """Settled by about 216 s (the old criteria's only range check): PASS before, at 21 m
    against the 15 m tolerance."""
    m = compute_metrics(issue_run(), resolved())
    assert all(v["settle_time_s"] == pytest.approx(SETTLE_S, abs=0.11)
               for v in m["vehicles"].values())
    assert m["verdict"] == "FAIL"
    assert m["failing"] == ["range"]
    rng = m["criteria"]["range"]
    assert rng["pass"] is False and rng["limit"] == RANGE_TOLERANCE_M
    assert rng["value"] == pytest.approx(21.23, abs=0.01)
    assert rng["what"] == "max |r - r_d| over the last 100 s (m)"
    assert all(r["pass"] is False for r in rng["vehicles"].values())
    assert m["criteria"]["settle"]["pass"] is True
    failures = metrics_pass(m)
    assert len(failures) == 3 and all("max |r - r_d| over the last 100 s 21.23 m > 15 m" in f
                                      for f in failures), failures
    lines = summary_lines(m)
    assert "  verdict: FAIL (range)" in lines
    assert any(line.startswith("    FAIL  range: ") for line in lines)


def test_a_run_shorter_than_the_window_is_judged_on_the_run_and_is_too_short() -> None:
    """The 60 s fleet run: its start error (699.67 m) is the max over the last 60 s, not the
    final error, and the run is too short to judge."""
    start_m = 699.67
    traj = decaying_run(lambda t: start_m * np.exp(-t / 20.0), duration_s=60.0)
    m = compute_metrics(traj, resolved())
    assert m["window"] == {"window_s": 60.0, "requested_s": 100.0, "start_s": 0.0,
                           "end_s": 60.0, "run_start_s": 0.0, "run_s": 60.0}
    for v in m["vehicles"].values():
        assert v["range_error_max_m"] == pytest.approx(start_m, abs=1e-6)
        assert v["range_error_final_m"] == pytest.approx(start_m * math.exp(-3.0), abs=1e-6)
    assert m["verdict"] == "TOO SHORT"
    assert m["criteria"]["length"] == {
        "what": "run length, first to last sample (s): at least the 100 s window",
        "limit": 100.0, "value": 60.0, "pass": False}
    assert m["criteria"]["range"]["what"] == "max |r - r_d| over the last 60 s (m)"
    failures = metrics_pass(m)
    assert failures[0] == "run: 60.0 s long, shorter than the 100 s window: too short to judge"
    lines = summary_lines(m)
    text = "\n".join(lines)
    assert "max over the last 60 s 699.67 m" in text
    assert "|r - r_d| final 34.83 m" in text
    assert ("  criteria: judged over the last 60 s of the 60.0 s run (the window is 100 s: "
            "clipped to the run)") in lines
    verdict = next(line for line in lines if line.startswith("  verdict:"))
    assert verdict.startswith("  verdict: TOO SHORT to judge: the run is 60.0 s, the criteria "
                              "need 100 s; failing over the 60 s it has: settle, range")
    assert "PASS" not in verdict


def test_a_short_run_never_passes_however_good_it_looks() -> None:
    on_circle = decaying_run(np.zeros_like, duration_s=60.0)
    m = compute_metrics(on_circle, resolved())
    assert m["verdict"] == "TOO SHORT"
    assert m["failing"] == ["length"]  # every other criterion holds over the 60 s
    assert metrics_pass(m) == [
        "run: 60.0 s long, shorter than the 100 s window: too short to judge"]
    assert "  verdict: TOO SHORT to judge: the run is 60.0 s, the criteria need 100 s" \
        in summary_lines(m)
    # A run exactly as long as the window can be judged.
    m = compute_metrics(decaying_run(np.zeros_like, duration_s=100.0), resolved())
    assert m["verdict"] == "PASS" and metrics_pass(m) == [] and m["failing"] == []
    assert m["window"]["window_s"] == pytest.approx(100.0)
    # A longer window needs a longer run: the window is a parameter, and is recorded.
    m = compute_metrics(decaying_run(np.zeros_like, duration_s=100.0), resolved(),
                        window_s=150.0)
    assert m["verdict"] == "TOO SHORT" and m["window"]["requested_s"] == 150.0
    with pytest.raises(ValueError, match="window"):
        compute_metrics(on_circle, resolved(), window_s=0.0)


def test_metrics_json_records_each_criterion_and_the_verdict(tmp_path: Path) -> None:
    outputs = write_run_outputs(tmp_path, issue_run(), resolved(), figures=False)
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written == outputs.metrics
    assert outputs.verdict == written["verdict"] == "FAIL"
    assert outputs.failures == written["failures"]
    assert set(written["criteria"]) == CRITERIA
    for name, c in written["criteria"].items():
        assert {"what", "limit", "value", "pass"} <= set(c), name
        assert c["pass"] in (True, False, None), name
    assert written["criteria"]["clearance"]["pass"] is None  # no obstacles: not judged
    assert written["criteria"]["clearance"]["note"] == "no obstacles"
    assert written["criteria"]["turn_rate"]["limit"] == 0.2
    assert written["criteria"]["settle"]["limit"] == 300.0
    assert written["criteria"]["phase"]["pass"] is True
    assert written["scenario"] == {"standoff_radius_m": RD_M, "phase_spacing_deg": "auto"}
    # The phase figures too: over the window and final, distinct keys.
    fleet = written["fleet"]
    assert fleet["phase_gap_final_deg"] == pytest.approx([120.0] * 3, abs=1e-6)
    assert fleet["phase_gap_error_deg_final"] == pytest.approx(0.0, abs=1e-6)


def test_judged_again_against_other_bounds() -> None:
    """sim faults judges one-off faults without the settle bound: the range criterion stays."""
    m = compute_metrics(issue_run(), resolved())
    loose = judge_metrics(m, settle_time_max_s=math.inf)
    assert loose["criteria"]["settle"]["limit"] is None  # no bound: strict JSON has no inf
    assert loose["verdict"] == "FAIL" and loose["failing"] == ["range"]
    strict = judge_metrics(m, settle_time_max_s=100.0)
    assert strict["failing"] == ["settle", "range"]
    assert sum("settle time" in f for f in strict["failures"]) == 3
    assert metrics_pass(strict) == strict["failures"]  # its own bounds, recorded in it
    assert judge_metrics(loose)["criteria"]["settle"]["limit"] is None
    assert m["verdict"] == "FAIL" and m["failing"] == ["range"]  # not changed in place


def test_empty_run_fails_rather_than_being_too_short(tmp_path: Path) -> None:
    m = compute_metrics(Trajectory.empty(), resolved())
    assert m["verdict"] == "FAIL" and m["failures"] == ["run: no vehicle samples"]
    assert m["window"]["start_s"] is None and m["window"]["window_s"] == 0.0
    write_metrics_json(m, tmp_path / "metrics.json")  # strict JSON


def test_a_fault_row_names_both_range_figures_and_its_verdict() -> None:
    row = FaultResult(fault="loss-10", what="", passed=False, failures=["x"],
                      settle_s={"uav1": 150.0}, range_error_max_m={"uav1": 21.2},
                      range_error_final_m={"uav1": 2.6}, phase_gap_deg=(115.0, 125.0),
                      phase_gap_desired_deg=[120.0], min_clearance_m=90.0,
                      metrics_verdict="FAIL")
    assert "| max range error, last 100 s (m) | final range error (m) |" in TABLE_HEADER
    assert "| phase gaps, last 100 s (deg) |" in TABLE_HEADER
    assert table_row(row).startswith("| loss-10 | FAIL | 150 | 21.2 | 2.6 | 115-125 |")
    short = FaultResult(**{**row.__dict__, "metrics_verdict": "TOO SHORT"})
    assert short.verdict == "TOO SHORT"
    assert TABLE_HEADER.count("|") == table_row(row).count("|")


# -- the CLIs ----------------------------------------------------------------------------------

def _scenario(out: Path, *sets: str) -> tuple[subprocess.CompletedProcess[str], dict[str, Any]]:
    args = [sys.executable, "-m", "sim.cli", "scenario", str(PAPER_YAML), "--out", str(out),
            "--no-figures", "--set", "dt_s=0.05", "--set", "obstacles=[]"]
    for s in sets:
        args += ["--set", s]
    proc = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=120,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    return proc, json.loads((out / "metrics.json").read_text())


def _verdict_line(stdout: str) -> str:
    return next(line for line in stdout.splitlines() if line.startswith("  verdict:"))


@pytest.mark.process
def test_sim_scenario_a_60_s_fleet_run_is_too_short(tmp_path: Path) -> None:
    proc, m = _scenario(tmp_path / "run", "duration_s=60")
    assert m["verdict"] == "TOO SHORT"
    assert m["window"]["window_s"] == pytest.approx(60.0)
    assert m["window"]["requested_s"] == 100.0
    assert _verdict_line(proc.stdout).startswith("  verdict: TOO SHORT to judge: the run is "
                                                 "60.0 s, the criteria need 100 s")
    for name, v in m["vehicles"].items():
        assert v["range_error_final_m"] < v["range_error_max_m"], name
        assert (f"|r - r_d| final {v['range_error_final_m']:.2f} m, "
                f"max over the last 60 s {v['range_error_max_m']:.2f} m") in proc.stdout
    assert "over the last 100 s" not in proc.stdout


@pytest.mark.process
def test_sim_scenario_a_settled_vehicle_fails_on_its_range_error(tmp_path: Path) -> None:
    """One vehicle (no phase to keep), settled at about 41 s, so the old criteria said PASS;
    over 30-130 s it was up to 31 m off the circle, and 0.2 m at the end."""
    proc, m = _scenario(tmp_path / "run", "duration_s=130",
                        "vehicles=[{name: uav2, start: {x_m: 30, y_m: -200, heading: field},"
                        " altitude_m: 110}]")
    v = m["vehicles"]["uav2"]
    assert v["settle_time_s"] < 300.0
    assert v["range_error_max_m"] > RANGE_TOLERANCE_M > 1.0 > v["range_error_final_m"]
    assert m["verdict"] == "FAIL" and m["failing"] == ["range"]
    assert m["criteria"]["phase"]["pass"] is None  # one vehicle: nothing to space
    assert _verdict_line(proc.stdout) == "  verdict: FAIL (range)"
    assert (f"|r - r_d| final {v['range_error_final_m']:.2f} m, max over the last 100 s "
            f"{v['range_error_max_m']:.2f} m") in proc.stdout


@pytest.mark.process
def test_sim_scenario_a_vehicle_on_the_circle_passes(tmp_path: Path) -> None:
    proc, m = _scenario(tmp_path / "run", "duration_s=110",
                        "vehicles=[{name: uav1, start: {x_m: -100, y_m: 0, heading: 90},"
                        " altitude_m: 110}]")
    assert m["verdict"] == "PASS" and m["failures"] == []
    assert {c["pass"] for c in m["criteria"].values()} == {True, None}
    assert _verdict_line(proc.stdout) == "  verdict: PASS"


@pytest.mark.process
def test_fleet_launcher_short_run_is_too_short(tmp_path: Path) -> None:
    """The launcher (stubs' ground truth, real UDP) writes and prints the same: a 6 s mission
    is too short to judge, whatever its figures."""
    bases = free_port_bases(3)
    sink = []
    for i in range(3):  # somewhere for each stub's API link to send to
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", bases[1] + i))
        sink.append(s)
    try:
        proc = subprocess.run(
            [sys.executable, "scripts/launch_fleet.py", str(PAPER_YAML), "--out",
             str(tmp_path / "run"), "--api-bind-base", str(bases[0]),
             "--api-remote-base", str(bases[1]), "--gcs-bind-base", str(bases[2]),
             "--gcs-remote-port", str(bases[3]), "--lead", "5", "--no-figures",
             "--duration", "6", "--time-scale", "3"],
            cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    finally:
        for s in sink:
            s.close()
    assert proc.returncode == 0, proc.stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["verdict"] == "TOO SHORT"
    assert m["window"]["window_s"] == pytest.approx(m["window"]["run_s"])
    assert m["window"]["run_s"] <= 6.0 + 1e-6
    assert _verdict_line(proc.stdout).startswith("  verdict: TOO SHORT to judge")
    assert set(m["criteria"]) == CRITERIA
