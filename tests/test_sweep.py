"""sim sweep (issue 18): the SWEEP.yaml schema and its one-line errors, grid and seeded random
axes, the batched simulation against single runs, resumability and its refusals, the Parquet
columns, and the table against ``sim scenario`` runs of its rows."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.analysis.metrics import compute_metrics
from companion.config import ConfigError
from sim.cli import main as sim_main
from sim.sweep.runner import SweepRefusedError, chunk_path, code_version, read_rows, run_local
from sim.sweep.spec import load_sweep
from sim.world.batch import numpy_backend
from sim.world.scenario import load_scenario_mapping, scenario_from_mapping
from sim.world.simulator import simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.yaml"

METRIC_COLUMNS = ("settle_s", "phase_settle_s", "phase5_s", "final_gaps_deg",
                  "final_range_err_m", "min_clearance_m", "min_separation_m",
                  "max_turn_rate_rad_s", "paper", "tight", "success")


def write_sweep(tmp_path: Path, **changes: object) -> Path:
    data: dict[str, object] = {
        "name": "t", "scenario": str(PAPER), "set": {"duration_s": 6}, "seed": 5,
        "chunk_runs": 3,
        "axes": [{"key": "guidance.phase_gain_1_s", "values": [0.005, 0.01]},
                 {"key": "guidance.source_strength_m_s", "linspace": [18.0, 24.0, 2]}]}
    data.update(changes)
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


@pytest.mark.parametrize(("changes", "expected"), [
    ({"axes": []}, "axes: List should have at least 1 item"),
    ({"axes": [{"key": "guidance.phase_gain_1_s", "values": [1], "uniform": [0, 1]}]},
     "axes[0]: give exactly one of values, linspace, uniform, normal "
     "(got values, uniform)"),
    ({"axes": [{"key": "guidance.no_such_gain", "values": [1.0]}]}, "axes[0]: "
     "guidance.no_such_gain=1.0: guidance.no_such_gain: unknown key"),
    ({"axes": [{"key": "vehicles[7].start.x_m", "values": [1.0]}]},
     "axes[0].key: vehicles[7].start.x_m: no such key in the base scenario"),
    ({"axes": [{"key": "guidance.phase_gain_1_s", "linspace": [0, 1, 0]}]},
     "axes[0]: linspace: [start, stop, count] needs count >= 1"),
    ({"axes": [{"key": "guidance.phase_gain_1_s", "values": [-1.0]}]},
     "axes[0]: guidance.phase_gain_1_s=-1.0: guidance"),
    ({"scenario": "nowhere.yaml"}, "scenario: no such file"),
    ({"bogus": 1}, "bogus: unknown key"),
])
def test_schema_errors_are_one_line_naming_file_and_key(tmp_path: Path, changes: dict[str, object],
                                                        expected: str) -> None:
    path = write_sweep(tmp_path, **changes)
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    lines = info.value.report("sim sweep").splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"sim sweep: {path}: "), lines
    assert expected in lines[0], lines


def test_grid_axes_are_the_product_in_order(tmp_path: Path) -> None:
    runs = load_sweep(write_sweep(tmp_path, repeats=2)).runs()
    assert len(runs) == 8
    assert [r.index for r in runs] == list(range(8))
    pts = [(r.params["guidance.phase_gain_1_s"], r.params["guidance.source_strength_m_s"])
           for r in runs[::2]]
    assert pts == [(0.005, 18.0), (0.005, 24.0), (0.01, 18.0), (0.01, 24.0)]
    assert runs[0].sets == ("guidance.phase_gain_1_s=0.005",
                            "guidance.source_strength_m_s=18.0")


def test_random_axes_are_seeded_per_run(tmp_path: Path) -> None:
    axes = [{"key": "wind.speed_m_s", "uniform": [0.0, 5.0]},
            {"key": "wind.heading_deg", "values": [90.0]},
            {"key": "vehicles[*].start.y_m", "normal": [0.0, 30.0], "offset": True},
            {"key": "target.speed_m_s", "uniform": [5.0, 12.0]}]
    a = load_sweep(write_sweep(tmp_path, axes=axes, repeats=6)).runs()
    b = load_sweep(write_sweep(tmp_path, axes=axes, repeats=6)).runs()
    c = load_sweep(write_sweep(tmp_path, axes=axes, repeats=6, seed=6)).runs()
    assert [r.params for r in a] == [r.params for r in b]
    assert [r.seed for r in a] == [r.seed for r in b]
    assert [r.params for r in a] != [r.params for r in c]
    speeds = [r.params["wind.speed_m_s"] for r in a]
    assert len(set(speeds)) == 6 and all(0 <= s <= 5 for s in speeds)
    sweep = load_sweep(write_sweep(tmp_path, axes=axes, repeats=6))
    base = load_scenario_mapping(PAPER)
    for run in a:
        scn = sweep.scenario(run)
        wind = run.params["wind.speed_m_s"]
        assert scn.wind_m_s[0] == pytest.approx(0.0, abs=1e-9)
        assert scn.wind_m_s[1] == pytest.approx(wind)
        for i, v in enumerate(scn.vehicles):
            assert v.start_y_m == pytest.approx(base["vehicles"][i]["start"]["y_m"]
                                                + run.params[f"vehicles[{i}].start.y_m"])
        vt = scn.target.state_at(0.0)
        assert math.hypot(vt.vx_m_s, vt.vy_m_s) == pytest.approx(
            run.params["target.speed_m_s"])
        assert math.atan2(vt.vy_m_s, vt.vx_m_s) == pytest.approx(math.pi / 2)


def test_obstacle_shift_moves_the_points(tmp_path: Path) -> None:
    axes = [{"key": "obstacles[*].shift_x_m", "values": [10.0]},
            {"key": "obstacles[1].shift_y_m", "values": [-5.0]}]
    sweep = load_sweep(write_sweep(tmp_path, axes=axes))
    scn = sweep.scenario(sweep.runs()[0])
    base = scenario_from_mapping(load_scenario_mapping(PAPER))
    for ob, ob0 in zip(scn.obstacles, base.obstacles, strict=True):
        dy = -5.0 if ob.id == "wall_a" else 0.0
        assert np.allclose(np.array(ob.points_m), np.array(ob0.points_m) + np.array([10.0, dy]))


def _paper(duration_s: float, **guidance: float) -> dict[str, object]:
    data = load_scenario_mapping(PAPER)
    data["duration_s"] = duration_s
    data["guidance"] = {**data["guidance"], **guidance}
    return data


def test_batch_equals_single_runs() -> None:
    """Three runs with different gains, target speed and wind flown as one batch: each run's
    trajectory and metrics equal ``simulate``'s (the obstacles act within the first 40 s)."""
    variants = [_paper(40.0), _paper(40.0, phase_gain_1_s=0.012, source_strength_m_s=26.0,
                                     heading_gain_1_s=15.0),
                _paper(40.0, phase_gain_1_s=0.002, vortex_gain=0.5)]
    variants[1]["target"] = {"start_m": [-400, 0], "velocity_m_s": [2.0, 7.0]}
    variants[2]["wind_m_s"] = [3.0, -1.0]
    scenarios = [scenario_from_mapping(v) for v in variants]
    batch = numpy_backend(scenarios)
    for scn, got in zip(scenarios, batch, strict=True):
        want = simulate(scn)
        for col in ("x_m", "y_m", "h_m", "psi_rad", "airspeed_m_s", "turn_rate_rad_s",
                    "target_x_m", "target_y_m"):
            assert np.max(np.abs(getattr(got.trajectory, col)
                                 - getattr(want.trajectory, col))) <= 1e-6, col
        assert got.start_headings_rad == pytest.approx(want.start_headings_rad, abs=1e-9)
        assert got.guidance_report() == want.guidance_report()
        m_got = compute_metrics(got.trajectory, scn.resolved(got.start_headings_rad))
        m_want = compute_metrics(want.trajectory, scn.resolved(want.start_headings_rad))
        _close(m_got, m_want)


def _close(a: object, b: object, path: str = "") -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, abs=1e-6, rel=0), path
    else:
        assert a == b, path


def test_resumable_and_refuses_a_changed_sweep(tmp_path: Path) -> None:
    path = write_sweep(tmp_path)
    out = tmp_path / "out"
    first = run_local(load_sweep(path), out)
    assert (first["runs"], first["chunks"], first["flown_chunks"]) == (4, 2, 2)
    again = run_local(load_sweep(path), out)
    assert again["flown_chunks"] == 0
    assert [r["run"] for r in again["rows"]] == [0, 1, 2, 3]
    chunk_path(out, 1).unlink()
    third = run_local(load_sweep(path), out)
    assert third["flown_chunks"] == 1
    assert [r["run"] for r in third["rows"]] == [0, 1, 2, 3]
    for a, b in zip(first["rows"], third["rows"], strict=True):
        assert a["settle_s"] == b["settle_s"] and a["final_range_err_m"] == b["final_range_err_m"]
    manifest = json.loads((out / "sweep.json").read_text())
    assert manifest["code_version"] == code_version()
    path.write_text(path.read_text() + "# edited\n")
    with pytest.raises(SweepRefusedError, match=r"another SWEEP\.yaml"):
        run_local(load_sweep(path), out)
    manifest["sweep_sha256"] = load_sweep(path).sha256
    manifest["code_version"] = "0" * 12
    (out / "sweep.json").write_text(json.dumps(manifest))
    with pytest.raises(SweepRefusedError, match="code version 000000000000"):
        run_local(load_sweep(path), out)
    forced = run_local(load_sweep(path), out, force=True)
    assert forced["flown_chunks"] == 2
    other = tmp_path / "other"
    other.mkdir()
    (other / "x.txt").write_text("x")
    with pytest.raises(SweepRefusedError, match="holds other files"):
        run_local(load_sweep(path), other)


def test_parquet_columns(tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    path = write_sweep(tmp_path, axes=[{"key": "guidance.phase_gain_1_s", "values": [0.005]},
                                       {"key": "wind.speed_m_s", "uniform": [0.0, 2.0]}],
                       repeats=2)
    out = tmp_path / "out"
    summary = run_local(load_sweep(path), out)
    table = pq.read_table(out / "runs.parquet")
    names = set(table.schema.names)
    for col in ("run", "seed", "code_version", "sweep", "backend", "set",
                "param:guidance.phase_gain_1_s", "param:wind.speed_m_s", *METRIC_COLUMNS):
        assert col in names, col
    rows = table.to_pylist()
    assert [r["run"] for r in rows] == [0, 1]
    assert {r["code_version"] for r in rows} == {summary["code"]}
    assert rows[0]["seed"] != rows[1]["seed"]
    assert rows == read_rows([out / "runs.parquet"])


def test_table_agrees_with_sim_scenario(tmp_path: Path) -> None:
    """The acceptance check on a short sweep: three rows against ``sim scenario`` runs made
    from the rows' --set edits (the same metrics to 1e-6)."""
    path = write_sweep(tmp_path, set={"duration_s": 30},
                       axes=[{"key": "guidance.phase_gain_1_s", "values": [0.003, 0.012]},
                             {"key": "guidance.source_strength_m_s", "values": [19.0, 28.0]},
                             {"key": "wind.speed_m_s", "uniform": [0.0, 3.0]}], chunk_runs=4)
    out = tmp_path / "out"
    assert sim_main(["sweep", str(path), "--out", str(out), "--quiet", "--no-figures"]) == 0
    rows = read_rows([out / "runs.parquet"])
    assert len(rows) == 4
    for row in rows[:3]:
        run_dir = tmp_path / f"single{row['run']}"
        args = ["scenario", str(PAPER), "--out", str(run_dir), "--quiet", "--no-figures",
                "--set", "duration_s=30"]
        for s in row["set"]:
            args += ["--set", s]
        assert sim_main(args) == 0
        metrics = json.loads((run_dir / "metrics.json").read_text())
        vehicles = metrics["vehicles"].values()
        settles = [v["settle_time_s"] for v in vehicles]
        want = {
            "settle_s": None if None in settles else max(settles),
            "phase_settle_s": metrics["fleet"]["phase_settle_time_s"],
            "final_range_err_m": max(v["range_error_final_m"] for v in vehicles),
            "min_clearance_m": min(v["min_clearance_m"] for v in vehicles),
            "min_separation_m": metrics["fleet"]["min_vehicle_separation_m"],
            "max_turn_rate_rad_s": max(v["max_turn_rate_rad_s"] for v in vehicles),
            "final_gaps_deg": metrics["fleet"]["phase_gap_final_deg"],
            "paper": metrics["verdict"],
        }
        for key, value in want.items():
            _close(row[key], value, key)


def test_groups_the_batch_cannot_fly_run_one_by_one() -> None:
    """The PI phase controller (not in the batched step) and runs whose obstacles differ go
    through ``simulate``; the result order is the input order."""
    pi = _paper(8.0)
    pi["guidance"] = {"preset": "phase-pi"}
    moved = _paper(8.0)
    moved["obstacles"] = [dict(o) for o in moved["obstacles"]]  # type: ignore[union-attr]
    moved["obstacles"][1]["points_m"] = [[-160, 360], [40, 360]]  # type: ignore[index]
    scenarios = [scenario_from_mapping(v) for v in (pi, _paper(8.0), pi, moved)]
    for scn, got in zip(scenarios, numpy_backend(scenarios), strict=True):
        want = simulate(scn)
        assert np.array_equal(got.trajectory.x_m, want.trajectory.x_m)
        assert np.array_equal(got.trajectory.psi_rad, want.trajectory.psi_rad)


def test_cli_refusals_are_one_line_and_exit_2(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    bad = write_sweep(tmp_path, axes=[{"key": "guidance.phase_gain_1_s"}])
    assert sim_main(["sweep", str(bad), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"sim sweep: {bad}: axes[0]: "), err
    good = write_sweep(tmp_path)
    out = tmp_path / "held"
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps({"sweep_sha256": "0" * 64, "source": "x.yaml",
                                                "code_version": code_version()}))
    assert sim_main(["sweep", str(good), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "holds a sweep of another SWEEP.yaml" in err[0], err
    assert sim_main(["sweep", str(good), "--out", str(out), "--quiet",
                     "--backend", "nowhere"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("sim sweep: --backend nowhere: "), err


def test_offset_needs_a_number_in_the_base(tmp_path: Path) -> None:
    path = write_sweep(tmp_path, axes=[{"key": "guidance.phase_gain_1_s", "values": [0.1],
                                        "offset": True}])
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    assert info.value.report("sim sweep") == (
        f"sim sweep: {path}: axes: guidance.phase_gain_1_s: offset needs a number in the base "
        "scenario")


def test_worker_processes_and_backends_give_the_same_table(tmp_path: Path) -> None:
    """--jobs 2 (forked workers) writes the table one process writes; the compiled backend
    (the default where numba is installed) and the numpy one agree on the metrics to 1e-6."""
    gf = pytest.importorskip("companion.guidance_fast")
    path = write_sweep(tmp_path, chunk_runs=1, set={"duration_s": 20})
    one = run_local(load_sweep(path), tmp_path / "one", jobs=1)
    two = run_local(load_sweep(path), tmp_path / "two", jobs=2)
    assert (one["jobs"], two["jobs"]) == (1, 2)
    assert one["backend"] == two["backend"] == ("numba" if gf.available() else "numpy")
    assert one["rows"] == two["rows"]
    ref = run_local(load_sweep(path), tmp_path / "ref", jobs=1, backend="numpy")
    for a, b in zip(one["rows"], ref["rows"], strict=True):
        for key in METRIC_COLUMNS:
            _close(a[key], b[key], key)
