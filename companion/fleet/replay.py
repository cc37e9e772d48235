"""Replay: feed a recorded log folder's tlogs through the same guidance, log what it would
have commanded, and compare with the setpoints that were sent.

The log folder of ``companion run --log DIR`` holds ``companion.json`` (epoch, time scale,
config), one tlog per vehicle (both directions, wall-clock stamps) and ``ticks.jsonl`` (each
tick's mission time and wall time). The replay runs FleetGuidance at the recorded ticks, with
each vehicle's telemetry as it had arrived by then, so it reproduces the live computation.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.adapters import VehicleContext, VelocityYawRate
from companion.analysis.companion_log import SIDECAR, TICKS
from companion.config import ConfigError, validate
from companion.config.companion import CompanionConfig
from companion.estimation.wind import WindSource
from companion.exit_codes import ExitCode
from companion.fleet.fleet_guidance import tick_record
from companion.fleet.groups import fleet_groups, group_target_states
from companion.guidance import ObstacleSet
from companion.logs import FolderInUseError, JsonlLog, prepare_output_folder
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.enums import COMPANION_COMPID
from companion.mavlink.tlog import read_tlog_set
from companion.targets import TargetEstimate
from companion.telemetry import HEARTBEAT_REORDER_WINDOW_S, TelemetryState
from companion.tick_log import read_ticks
from companion.vehicle.lifecycle import NOT_COMMANDABLE

log = logging.getLogger("companion.replay")  # (its name before the move: logs unchanged)



@dataclass
class ReplayReport:
    ticks: int
    compared: int
    max_velocity_diff_m_s: float
    max_yaw_rate_diff_rad_s: float




def _ticks(path: Path) -> tuple[list[tuple[float, float]], set[tuple[float, str]],
                                set[tuple[float, str]]]:
    """(mission t_s, wall_s) of every recorded tick in order, the (t_s, vehicle) pairs at
    which a setpoint was actually sent, and those at which the vehicle was not commandable
    (its lifecycle had ended guidance for it: it left the live phase spacing)."""
    seen: dict[float, float] = {}
    sent: set[tuple[float, str]] = set()
    idle: set[tuple[float, str]] = set()
    if not path.exists():
        raise FileNotFoundError(path)
    for rec in read_ticks(path):  # a rotated set in order, either format; not JSON: ValueError
        if "wall_s" in rec:
            seen.setdefault(rec["t_s"], rec["wall_s"])
            sp = rec.get("setpoint")
            if sp and not sp.get("dry_run"):
                sent.add((rec["t_s"], rec["vehicle"]))
            # what the live tick fed the guidance; logs before that field: the phase
            if not rec.get("commandable", rec.get("lifecycle") not in NOT_COMMANDABLE):
                idle.add((rec["t_s"], rec["vehicle"]))
    return sorted(seen.items()), sent, idle


def replay(config: CompanionConfig, log_dir: Path, out: JsonlLog | None = None
           ) -> ReplayReport:
    sidecar = json.loads((log_dir / SIDECAR).read_text(encoding="utf-8"))
    time_scale = float(sidecar["time_scale"])
    names = [v.name for v in config.vehicles]
    streams: list[list[tuple[float, MAVLinkMessage]]] = []
    for entry in sidecar["vehicles"]:
        tlog = entry.get("tlog")
        streams.append(list(read_tlog_set(log_dir / tlog)) if tlog else [])
    telemetry = [TelemetryState(v.sysid, config.origin) for v in config.vehicles]
    for t in telemetry:  # as the live sessions had it
        t.reorder_window_s = HEARTBEAT_REORDER_WINDOW_S / config.mission.time_scale
    groups = fleet_groups(config)
    adapters = groups.adapters
    encoder = MavlinkCodec(1, COMPANION_COMPID).encoder
    guidance = groups.guidance(
        config, ObstacleSet.compile([o.to_obstacle(config.origin) for o in config.obstacles]),
        config.watchdogs.target_timeout_s, [v.altitude_m for v in config.vehicles])
    wind = WindSource(config.wind_m_s)
    if any(target is None for target in groups.targets):
        raise ValueError("the recording tracked its target from the bus; replay needs a "
                         "scripted target")
    cursor = [0] * len(streams)
    # The setpoints that were sent, per vehicle: (wall time, vx, vy, vz, yaw_rate).
    sent: list[list[tuple[float, float, float, float, float]]] = [[] for _ in streams]
    for i, stream in enumerate(streams):
        for stamp, msg in stream:
            if (msg.get_srcComponent() == COMPANION_COMPID
                    and msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"):
                sent[i].append((stamp, msg.vx, msg.vy, msg.vz, msg.yaw_rate))
    sent_cursor = [0] * len(streams)
    # A tick's setpoint goes out during the tick: within half a period (wall) of its start.
    window_wall_s = 0.5 / config.rates.guidance_hz / time_scale
    report = ReplayReport(0, 0, 0.0, 0.0)
    ticks, sent_at, idle_at = _ticks(log_dir / TICKS)
    for t_s, wall_s in ticks:
        for i, stream in enumerate(streams):
            while cursor[i] < len(stream) and stream[cursor[i]][0] <= wall_s:
                stamp, msg = stream[cursor[i]]
                if msg.get_srcComponent() != COMPANION_COMPID:
                    telemetry[i].update(msg, stamp)
                cursor[i] += 1
        result = guidance.tick(t_s, wall_s, time_scale, telemetry,
                               [TargetEstimate(state, t_s) for state in
                                group_target_states(groups.targets, t_s)],
                               [(t_s, name) not in idle_at for name in names],
                               wind.update(telemetry))
        report.ticks += 1
        for i, name in enumerate(names):
            sp = result.setpoints[i]
            described = None if sp is None else adapters[i].output(sp, VehicleContext(
                t_s, encoder, config.vehicles[i].sysid, 0, telemetry[i], config.origin.alt_m,
                in_control_mode=False)).record
            # The live setpoint of this tick is the first one sent at or after the tick.
            # (tlog stamps are floored to 4 us; a previous tick may end just before this one)
            while sent_cursor[i] < len(sent[i]) and sent[i][sent_cursor[i]][0] < wall_s - 5e-6:
                sent_cursor[i] += 1
            if (described is not None and (t_s, name) in sent_at
                    and isinstance(adapters[i], VelocityYawRate)
                    and sent_cursor[i] < len(sent[i])):
                stamp, vx, vy, vz, yaw_rate = sent[i][sent_cursor[i]]
                if stamp - wall_s < window_wall_s:
                    dv = math.dist((vx, vy, vz), (described["vx_north_m_s"],
                                                  described["vy_east_m_s"],
                                                  described["vz_down_m_s"]))
                    dr = abs(yaw_rate - described["yaw_rate_rad_s"])
                    report.compared += 1
                    report.max_velocity_diff_m_s = max(report.max_velocity_diff_m_s, dv)
                    report.max_yaw_rate_diff_rad_s = max(report.max_yaw_rate_diff_rad_s, dr)
            if out is not None:
                record: dict[str, Any] = tick_record(result, i, name)
                record.update({"t_s": t_s, "setpoint": described, "replay": True})
                out.write(record)
    return report


WHAT_IF_SECTION = "guidance"
"""The one config section a replay's ``--config`` may change (a what-if of the guidance)."""

REPLAY_RECORD = "replay.json"
"""In the replay's ``--out``: which recording, which config, what it changed, the report."""


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """A config dump as {dotted key path: leaf value} (list items as ``key[i]``)."""
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out |= _flatten(v, f"{prefix}.{k}" if prefix else str(k))
        return out or {prefix: {}}
    if isinstance(value, list):
        out = {}
        for k, v in enumerate(value):
            out |= _flatten(v, f"{prefix}[{k}]")
        return out or {prefix: []}
    return {prefix: value}


def config_differences(recorded: CompanionConfig, given: CompanionConfig
                       ) -> dict[str, dict[str, Any]]:
    """Every key whose value differs between the two configs: {path: {recorded, given}}
    (a key only one of them has: None on the other side)."""
    a = _flatten(json.loads(recorded.model_dump_json()))
    b = _flatten(json.loads(given.model_dump_json()))
    return {k: {"recorded": a.get(k), "given": b.get(k)}
            for k in sorted(a.keys() | b.keys()) if a.get(k) != b.get(k)}


def _inside(path: Path, folder: Path) -> bool:
    p, f = path.resolve(), folder.resolve()
    return p == f or f in p.parents


def replay_logs(log_dir: Path, out_dir: Path, *, config: CompanionConfig | None = None,
                config_source: str | None = None, force: bool = False) -> int:
    """``companion run --replay LOGDIR --out DIR [--config FILE] [--force]``: returns an exit
    code. The recording's own config (its sidecar's) is replayed; a ``config`` that differs
    from it only in its ``guidance:`` section is a what-if (that guidance, on the recorded
    vehicles, links and ticks); one that differs anywhere else is refused. Everything goes to
    ``out_dir`` (one run, one folder: never inside the recording, refused when it holds an
    earlier run's files unless ``force``): replay.jsonl (what the guidance would have
    commanded, per tick and vehicle) and replay.json (the recording, the config used, the
    what-if differences and the report). The recording is only read."""
    try:
        sidecar = json.loads((log_dir / SIDECAR).read_text(encoding="utf-8"))
        recorded = validate(CompanionConfig, sidecar.get("config"), str(log_dir / SIDECAR))
    except (OSError, json.JSONDecodeError) as exc:
        log.error("%s: cannot read the recording: %s", log_dir, exc)
        return ExitCode.USAGE
    except ConfigError as exc:
        log.error("%s", exc)
        return ExitCode.USAGE
    used, what_if = recorded, {}
    if config is not None:
        differences = config_differences(recorded, config)
        refused = [k for k in differences if k.split(".")[0] != WHAT_IF_SECTION]
        if refused:
            more = f" and {len(refused) - 4} more" if len(refused) > 4 else ""
            log.error("%s: differs from the recording's config (%s) in %s%s; a replay's "
                      "--config may change only its %s: section (a what-if); leave --config "
                      "out to replay the recording as it was", config_source or "--config",
                      log_dir / SIDECAR, ", ".join(refused[:4]), more, WHAT_IF_SECTION)
            return ExitCode.USAGE
        what_if = differences
        used = recorded.model_copy(update={WHAT_IF_SECTION: config.guidance})
    if _inside(out_dir, log_dir):
        log.error("--out %s: inside the recording %s; a replay never writes into it",
                  out_dir, log_dir)
        return ExitCode.USAGE
    try:
        prepare_output_folder(out_dir, force=force, option="--out")
    except FolderInUseError as exc:
        log.error("%s", exc)
        return ExitCode.USAGE
    except OSError as exc:
        log.error("--out %s: cannot use the folder: %s", out_dir, exc.strerror or exc)
        return ExitCode.USAGE
    if what_if:
        log.info("what-if replay", extra={"fields": {"config": config_source,
                                                     "changed": ",".join(what_if)}})
    out = JsonlLog(out_dir / "replay.jsonl", rotation=used.logging.rotation())
    try:
        report = replay(used, log_dir, out)
    except (ValueError, OSError) as exc:
        log.error("%s: %s", log_dir, exc)
        return ExitCode.USAGE
    finally:
        out.close()
    (out_dir / REPLAY_RECORD).write_text(json.dumps({
        "recording": str(log_dir),
        "config": (f"{log_dir / SIDECAR} (the recording's)" if config is None
                   else config_source),
        "what_if": what_if, "report": vars(report)}, indent=1) + "\n", encoding="utf-8")
    log.info("replay done", extra={"fields": vars(report)})
    print(json.dumps(vars(report)))
    return ExitCode.OK
