"""A distributed run: one companion per aircraft, a Mosquitto broker, a target publisher.

Used by the fleet launcher (``sim fleet --distributed``, ``scripts/demo --distributed``) and
by the tests. To a :class:`~sim.fleet.run.FleetRun` of stubs it adds, in start order:

1. ``broker``: Debian's mosquitto on a free 127.0.0.1 port, with a password per user and the
   fleet's ACL (sim.fleet.broker: ``uav<sysid>`` writes only its own vehicle's topics, ``operator``
   the commands, ``target`` the track);
2. ``companion-<name>`` per vehicle: the same generated config as the single-process
   companion (``companion_config_mapping``) cut to that one vehicle, plus a ``bus`` section
   (its user and password file, neighbour timeout widened for the time scale like the other
   watchdogs) and, with a target publisher, ``bus.target_from_bus`` instead of the script;
3. ``target``: ``sim target`` publishing noisy detections of the scenario's target.

Every process is ended by its pid with the run; passwords are written to files (0600) under
the run folder and never logged.
"""

from __future__ import annotations

import copy
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from companion.bus.topics import Topics
from sim.fleet.broker import TARGET, Mosquitto, find_executable, vehicle_user
from sim.fleet.companion_config import (
    check_companion_config,
    companion_config_mapping,
    companion_process,
)
from sim.fleet.errors import LaunchError
from sim.fleet.jitter import WALL_JITTER_ALLOWANCE_S, widened_s
from sim.fleet.plans import StubPlan
from sim.fleet.processes import ManagedProcess
from sim.fleet.run import FleetRun


@dataclass(frozen=True)
class TargetPublisher:
    """What ``sim target`` publishes: detection rate (Hz), noise (m, 1-sigma per axis)."""

    rate_hz: float = 5.0
    noise_m: float = 5.0
    seed: int = 1
    extra: tuple[str, ...] = ()


def _secret(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text + "\n", encoding="utf-8")
    path.chmod(0o600)
    return path


def broker_for(run: FleetRun, fleet: str) -> Mosquitto:
    """The run's broker (files written, not started)."""
    broker = Mosquitto(run.out_dir / "broker", topics=Topics(fleet=fleet),
                       sysids=[p.sysid for p in run.plans])
    broker.write_files()
    return broker


def broker_process(broker: Mosquitto) -> ManagedProcess:
    if broker.executable is None:
        raise FileNotFoundError("mosquitto not found (Debian: apt-get install mosquitto)")
    return ManagedProcess("broker", [str(broker.executable), "-c", str(broker.conf_path)],
                          broker.workdir / "process", participant=False)


def vehicle_mapping(base: dict[str, Any], vehicle: dict[str, Any], *, url: str, fleet: str,
                    user: str, password_file: str, operator_key_file: str,
                    jitter_scale: float, target_from_bus: bool) -> dict[str, Any]:
    """One vehicle's companion config of a distributed run: ``base`` (the fleet's generated
    config) cut to ``vehicle``, with its ``bus`` section."""
    mapping = copy.deepcopy(base)
    mapping["vehicles"] = [vehicle]
    mapping["bus"] = {
        "url": url, "fleet": fleet, "username": user, "password_file": password_file,
        # the operator's tools sign with the same key (broker.operator_key)
        "operator_key_file": operator_key_file,
        # covers the machine's wall-clock stalls at this time scale, as the others
        "neighbour_timeout_s": widened_s(2.0, jitter_scale),
        "target_max_age_s": widened_s(5.0, jitter_scale, 2 * WALL_JITTER_ALLOWANCE_S),
        "target_from_bus": target_from_bus,
        "drift_warn_s": widened_s(0.5, jitter_scale),
    }
    if target_from_bus:
        mapping.pop("target", None)
    return mapping


def check_distributed(base: dict[str, Any], plans: list[StubPlan], out_dir: Path, *,
                      jitter_scale: float, fleet: str = "fleet",
                      target: TargetPublisher | None = TargetPublisher()) -> None:
    """What ``add_distributed`` will need, checked before anything is written or started:
    mosquitto installed, and each vehicle's companion config valid (with a stand-in broker
    port; the real one is drawn at start). Raises LaunchError."""
    if find_executable("mosquitto") is None:
        raise LaunchError("--distributed needs mosquitto, which is not installed (Debian: "
                          "apt-get install mosquitto)")
    for vehicle, plan in zip(base["vehicles"], plans, strict=True):
        user = vehicle_user(plan.sysid)
        mapping = vehicle_mapping(
            base, vehicle, url="mqtt://127.0.0.1:1883", fleet=fleet, user=user,
            password_file=str(out_dir / "credentials" / f"{user}.password"),
            operator_key_file=str(out_dir / "broker" / "operator.key"),
            jitter_scale=jitter_scale, target_from_bus=target is not None)
        check_companion_config(mapping, str(out_dir / f"companion-{plan.vehicle}" /
                                            "companion.yaml"))


def add_distributed(run: FleetRun, plans: list[StubPlan], *, scenario_source: dict[str, Any],
                    duration_s: float | None, fleet: str = "fleet",
                    target: TargetPublisher | None = TargetPublisher(),
                    edit_companion: Any = None) -> Mosquitto:
    """Add the broker, one companion per vehicle and the target publisher to ``run``; each
    companion's config is validated before it is written (LaunchError: nothing started)."""
    broker = broker_for(run, fleet)
    run.add_process(broker_process(broker))
    secrets_dir = run.out_dir / "credentials"
    base = companion_config_mapping(
        run.scenario, plans, epoch_utc=run.epoch_utc, time_scale=run.time_scale,
        duration_s=None if duration_s is None else duration_s + 1.0,
        scenario_source=scenario_source, jitter_scale=run.jitter_scale)
    for vehicle, plan in zip(base["vehicles"], plans, strict=True):
        user = vehicle_user(plan.sysid)
        mapping = vehicle_mapping(
            base, vehicle, url=f"mqtt://{broker.host}:{broker.port}", fleet=fleet, user=user,
            password_file=str(_secret(secrets_dir / f"{user}.password",
                                      broker.password(user))),
            operator_key_file=str(broker.operator_key_path), jitter_scale=run.jitter_scale,
            target_from_bus=target is not None)
        if edit_companion is not None:
            edit_companion(mapping)
        folder = run.out_dir / f"companion-{plan.vehicle}"  # its log folder (new: one run)
        cfg = run.out_dir / f"companion-{plan.vehicle}.yaml"
        check_companion_config(mapping, str(cfg))
        cfg.write_text(yaml.safe_dump(mapping, sort_keys=False), encoding="utf-8")
        proc = companion_process(cfg, folder)
        proc.name = f"companion-{plan.vehicle}"
        run.add_process(proc)
    if target is not None:
        scenario_path = run.out_dir / "scenario.yaml"
        scenario_path.write_text(yaml.safe_dump(scenario_source, sort_keys=False),
                                 encoding="utf-8")
        argv = [sys.executable, "-m", "sim.cli", "target", str(scenario_path),
                "--broker", f"mqtt://{broker.host}:{broker.port}", "--fleet", fleet,
                "--username", TARGET, "--password-file",
                str(_secret(secrets_dir / "target.password", broker.password(TARGET))),
                f"--epoch={run.epoch_utc!r}", f"--time-scale={run.time_scale!r}",
                f"--rate={target.rate_hz!r}", f"--noise-m={target.noise_m!r}",
                f"--seed={target.seed}", "--truth", str(run.out_dir / "target-truth.csv"),
                *target.extra]
        if duration_s is not None:
            argv.append(f"--duration={duration_s + 1.0!r}")
        run.add_process(ManagedProcess("target", argv, run.out_dir / "target"))
    return broker




__all__ = ["TargetPublisher", "add_distributed", "broker_for", "broker_process",
           "check_distributed", "vehicle_mapping"]
