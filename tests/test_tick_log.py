"""companion.tick_log: the v2 columnar tick line holds every v1 record exactly, and the one
reader gives the same per-vehicle records from v1, v2, mixed and rotated files."""

from __future__ import annotations

import copy
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.analysis.companion_log import trajectory_from_ticks
from companion.config.companion import CompanionConfig
from companion.config.geo import GeoOrigin
from companion.fleet.fleet_guidance import (
    FleetGuidance,
    TickResult,
    _rounded,
    tick_columns,
    tick_record,
)
from companion.fleet.service import FleetService
from companion.geofence import FenceResult
from companion.guidance import COMPANION_20HZ, ObstacleSet
from companion.logs import JsonlError, JsonlLog, Rotation, json_line, rotated_set
from companion.targets import TargetEstimate, TargetState
from companion.telemetry import PositionSample, TelemetryState
from companion.tick_log import columns_line, expand, read_ticks, tick_line
from sim.fleet.ports import free_udp_port

# a record as FleetService._tick writes it (from a lockstep paper run)
REAL = json.loads(
    '{"state":{"x_m":969.9106,"y_m":1079.2359,"h_m":99.9999,"psi_rad":2.8354},'
    '"state_age_s":0.025,"target":{"x_m":-400.0,"y_m":167.0,"vx_m_s":0.0,"vy_m_s":10.0},'
    '"phase_rad":0.5875,"range_m":1645.8522,"phase_error_rad":2.1533,'
    '"desired_heading_rad":2.836,"airspeed_m_s":28.1067,"turn_rate_rad_s":-0.0235,'
    '"climb_rate_m_s":0.0,"flags":{"emergency":false,"stagnation":false,"target_guard":false,'
    '"obstacles_active":1,"safety_override":false,"infeasible":false,'
    '"infeasible_reasons":[]},"field_speed_m_s":20.0,"vehicle":"uav1","t_s":16.7,'
    '"wall_s":1767225616.7,"sysid":1,"setpoint":{"type_mask":1479,"frame":"LOCAL_NED",'
    '"vx_north_m_s":8.4561,"vy_east_m_s":-26.8045,"vz_down_m_s":-0.0,'
    '"yaw_rate_rad_s":0.02352},"lifecycle":"offboard","mode":[6,0],"armed":true,'
    '"commandable":true,"blocked":null,"watchdog":{"telemetry_stale":false,'
    '"target_stale":false},"wind":{"x_m_s":0.0,"y_m_s":0.0,"source":"config"}}')


def _tick(t_s: float, n: int) -> list[dict[str, Any]]:
    """n vehicles at one tick, with what varies between vehicles in a real fleet."""
    out = []
    for i in range(n):
        r = copy.deepcopy(REAL)
        r.update(vehicle=f"uav{i + 1}", sysid=i + 1, t_s=t_s, wall_s=1767225600.0 + t_s)
        r["state"]["x_m"] += 10.0 * i + t_s
        r["flags"]["obstacles_active"] = i % 3
        r["fence"] = {"clamped": i == 1, "outside": False, "distance_m": 12.5 * i}
        r["track"] = {"x_m": 1.0, "cov": [[1.0, 0.0], [0.0, 1.0]], "age_s": None}
        if i % 2:
            r["group"] = "north"  # (outside a group the key is absent)
        if i == 1:
            r["state"] = None  # stale telemetry
            r["setpoint"] = None
            r["flags"]["infeasible_reasons"] = ["orbit_speed"]
        if i == 2:
            r["setpoint"] = {"dry_run": True, "x.y": 1}  # another adapter's keys, a dotted key
            r["blocked"] = "disarmed"
            del r["watchdog"]["target_stale"]  # a key one vehicle lacks
            r["wind"] = {}
        out.append(r)
    return out


def _ticks(count: int, n: int) -> list[list[dict[str, Any]]]:
    return [_tick(round(0.05 * k, 4), n) for k in range(count)]


def _as_logged(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [json.loads(json_line(r)) for r in records]


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_a_v2_line_expands_to_the_v1_records(n: int) -> None:
    records = _tick(1.25, n)
    line = json.loads(json_line(tick_line(records)))
    assert line["v"] == 2 and line["t_s"] == 1.25 and line["vehicles"][0] == "uav1"
    assert expand(line) == _as_logged(records)
    # byte for byte (the sign of a zero too), keys sorted
    assert [json.dumps(r, sort_keys=True) for r in expand(line)] \
        == [json.dumps(r, sort_keys=True) for r in _as_logged(records)]


def test_signed_zeros_keep_their_sign() -> None:
    records = _tick(0.0, 2)
    records[1]["setpoint"] = dict(records[0]["setpoint"], vz_down_m_s=0.0)
    line = json.loads(json_line(tick_line(records)))
    assert "setpoint.vz_down_m_s" in line["cols"]
    assert [json.dumps(r, sort_keys=True) for r in expand(line)] \
        == [json.dumps(r, sort_keys=True) for r in _as_logged(records)]


def test_non_finite_values_are_null_in_both_versions() -> None:
    records = _tick(0.0, 3)
    records[0]["range_m"] = math.nan
    records[2]["state"]["h_m"] = math.inf
    assert expand(json.loads(json_line(tick_line(records)))) == _as_logged(records)


def _write(path: Path, ticks: list[list[dict[str, Any]]], version: int,
           rotation: Rotation | None = None) -> None:
    log = JsonlLog(path, rotation=rotation)
    for records in ticks:
        if version == 1:
            for r in records:
                log.write(r)
        else:
            log.write(tick_line(records))
    log.close()


def test_v1_v2_mixed_and_rotated_files_read_to_the_same_records(tmp_path: Path) -> None:
    ticks = _ticks(60, 3)
    expected = _as_logged([r for records in ticks for r in records])
    _write(tmp_path / "v1" / "ticks.jsonl", ticks, 1)
    _write(tmp_path / "v2" / "ticks.jsonl", ticks, 2)
    # a restart that upgraded the companion: the same file, v1 lines then v2 lines
    _write(tmp_path / "mixed" / "ticks.jsonl", ticks[:25], 1)
    _write(tmp_path / "mixed" / "ticks.jsonl", ticks[25:], 2)
    # rotated: ticks.N.jsonl ... ticks.jsonl, read oldest first (mixed versions too)
    rotated = tmp_path / "rotated" / "ticks.jsonl"
    _write(rotated, ticks[:20], 1, Rotation(max_bytes=4000, files=100))
    _write(rotated, ticks[20:], 2, Rotation(max_bytes=4000, files=100))
    assert len(rotated_set(rotated)) > 5
    for kind in ("v1", "v2", "mixed", "rotated"):
        assert list(read_ticks(tmp_path / kind / "ticks.jsonl")) == expected, kind
    plain = trajectory_from_ticks(tmp_path / "v1" / "ticks.jsonl")
    for kind in ("v2", "mixed", "rotated"):
        other = trajectory_from_ticks(tmp_path / kind / "ticks.jsonl")
        assert other.t_s.tolist() == plain.t_s.tolist(), kind
        assert other.x_m.tolist() == plain.x_m.tolist(), kind
    v1_bytes = (tmp_path / "v1" / "ticks.jsonl").stat().st_size
    assert (tmp_path / "v2" / "ticks.jsonl").stat().st_size < 0.8 * v1_bytes


def test_a_torn_line_and_an_unknown_version(tmp_path: Path) -> None:
    path = tmp_path / "ticks.jsonl"
    _write(path, _ticks(3, 2), 2)
    with path.open("a", encoding="utf-8") as f:
        f.write('{"v": 2, "vehic\n')  # a killed writer's last line
    assert len(list(read_ticks(path, skip_bad=True))) == 6
    with pytest.raises(JsonlError, match="line 4"):
        list(read_ticks(path))
    with path.open("a", encoding="utf-8") as f:
        f.write('{"v": 9, "vehicles": []}\n')
    with pytest.raises(JsonlError, match="format 9 unknown"):
        list(read_ticks(path, skip_bad=True))


def _vehicle(sysid: int, x: float, y: float, arrival_s: float) -> TelemetryState:
    tel = TelemetryState(sysid, GeoOrigin())
    tel.position = PositionSample(x, y, 100.0 + sysid, 0.0, 20.0, 0.0, arrival_s, arrival_s)
    tel.heading_rad = math.pi / 2 - 0.1 * sysid
    tel.heading_arrival_s = arrival_s
    return tel


def _results() -> list[TickResult]:
    target = TargetEstimate(TargetState(5.0, -3.0, 1.0, 2.0), 10.0)
    guidance = FleetGuidance(COMPANION_20HZ, ObstacleSet.empty(), [100.0] * 4, 0.5, 2.0)
    fleet = [_vehicle(1, 300, 0, 9.99), _vehicle(2, -300, 0, 9.99), _vehicle(3, 0, 300, 9.0),
             _vehicle(4, 1e6, 1e6, 9.99)]
    live = guidance.tick(10.0, 10.0, 1.0, fleet, target, [True] * 4)
    stale = guidance.tick(20.0, 20.0, 1.0, fleet, target, [True] * 4)
    assert not any(stale.fresh)  # (every state null)
    n = 4
    fence = FenceResult(np.zeros((n, 2)), np.zeros(n), np.array([True, False, False, True]),
                        np.zeros(n, bool), np.zeros(n, bool), np.array([False, True] * 2),
                        np.array([12.34567, -1.0, math.nan, 3.0]))
    groups = replace(live, fence=fence, vehicle_targets=tuple(
        TargetState(float(i), 0.0, 0.0, 0.0) for i in range(n)),
        vehicle_target_stale=(False, True, False, False))
    return [live, stale, groups]


@pytest.mark.parametrize("k", [0, 1, 2])
def test_the_columns_of_a_tick_are_its_tick_records(k: int) -> None:
    """What the service writes (tick_columns, no dict per vehicle) reads back as tick_record."""
    result = _results()[k]
    names = [f"uav{i + 1}" for i in range(4)]
    columns, none = tick_columns(result, 4)
    line = json.loads(json_line(columns_line(names, columns, none)))
    assert expand(line) == _as_logged([tick_record(result, i, names[i]) for i in range(4)])
    if k == 0:
        assert not result.fresh[2] and result.fresh[0]  # (one stale vehicle: state null)
    # a bus's neighbours come after the own vehicles: only the first n are logged
    assert expand(json.loads(json_line(columns_line(names[:2], *tick_columns(result, 2))))) \
        == _as_logged([tick_record(result, i, names[i]) for i in range(2)])


def _service_ticks(folder: Path, tick_format: int) -> list[dict[str, Any]]:
    config = CompanionConfig.model_validate({
        "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]},
        "vehicles": [{"name": f"uav{i}", "link": f"udpin://127.0.0.1:{free_udp_port()}",
                      "sysid": i} for i in (1, 2, 3)],
        "logging": {"tick_format": tick_format}})
    service = FleetService(config, dry_run=False, log_dir=folder, source="test")
    service._claim_log_dir()
    service._open_logs()
    try:
        for k in range(20):
            service._tick(k * 0.05)
        service._close_logs()
    finally:
        assert service._lock is not None
        service._lock.release()
    assert json.loads((folder / "companion.json").read_text())["tick_format"] == tick_format
    lines = (folder / "ticks.jsonl").read_text(encoding="utf-8").splitlines()
    assert len(lines) == 20 * (3 if tick_format == 1 else 1)
    return [{k: v for k, v in r.items() if k != "wall_s"}
            for r in read_ticks(folder / "ticks.jsonl")]


def test_the_service_writes_one_line_per_tick_and_format_1_on_request(tmp_path: Path) -> None:
    v1 = _service_ticks(tmp_path / "v1", 1)
    v2 = _service_ticks(tmp_path / "v2", 2)
    assert len(v2) == 60 and v2 == v1


def test_the_vectorised_rounding_is_pythons_round() -> None:
    rng = np.random.default_rng(7)
    values = np.concatenate([
        rng.normal(0.0, scale, 20_000) for scale in (1e-3, 1.0, 1e3, 1e6)] + [
        (rng.integers(-10**6, 10**6, 2_000) + 0.5) / 1e4,  # halves at the 5th decimal
        np.array([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, 0.03125, 5e-5, -5e-5])])
    got = _rounded(values, values.size)
    expected = [round(float(x), 4) if math.isfinite(x) else None for x in values]
    assert [None if x is None else (x, math.copysign(1.0, x)) for x in got] \
        == [None if x is None else (x, math.copysign(1.0, x)) for x in expected]
