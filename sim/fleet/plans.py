"""Port plans: what each stub process of a run is started with.

For vehicle i of the scenario (instance i, sysid i + 1) the stub binds 127.0.0.1:14580+i and
sends to 14540+i (API link), binds 18570+i and sends to 14550 (GCS link): PX4 SITL's scheme
(architecture: Processes and ports). Bases are overridable so that runs can overlap. The plan is
checked whole before anything starts (duplicate sysids, ports clashing within the plan or
already in use, parameters the stub would refuse)."""

from __future__ import annotations

import argparse
import math
import socket
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from companion.guidance import ObstacleSet
from sim.fleet.adapters import (
    ADAPTER_STUBS,
    DEFAULT_ADAPTER,
    PX4_MULTICOPTER_AIRFRAMES,
    vehicle_adapters,
)
from sim.fleet.errors import LaunchError
from sim.fleet.jitter import WALL_JITTER_ALLOWANCE_S, widened_s
from sim.fleet.stub_params import fence_params, stub_param_specs, stub_params
from sim.net import LOOPBACK
from sim.stub.config import (
    API_BIND_BASE,
    API_REMOTE_BASE,
    GCS_BIND_BASE,
    GCS_REMOTE_PORT,
    JSBSIM,
)
from sim.stub.jsbsim_airframe import (
    AIRCRAFT,
    DEFAULT_MODEL,
    ON_GROUND_M,
    shipped_models,
)
from sim.world.scenario import Scenario
from sim.world.simulator import initial_headings


def check_stub_params(plan: StubPlan) -> None:
    """Refuse a parameter the stub would refuse at start (unknown name, out of its range)."""
    try:
        specs = stub_param_specs(plan.autopilot, plan.airframe, plan.sysid, plan.firmware)
    except ValueError as exc:
        raise LaunchError(f"{plan.vehicle}: {exc}") from None
    for name, value in plan.params:
        spec = specs.get(name)
        where = f"{plan.vehicle} ({plan.adapter}: {plan.autopilot} {plan.airframe} stub)"
        if spec is None:
            raise LaunchError(f"{where}: the stub has no parameter {name}")
        if not (math.isfinite(value) and spec.min_value <= value <= spec.max_value):
            raise LaunchError(f"{where}: {name} = {value:g} is outside the stub's range "
                              f"{spec.min_value:g}..{spec.max_value:g} ({spec.description}); "
                              "check the scenario's limits and guidance speeds")


@dataclass(frozen=True)
class PortScheme:
    """UDP ports of instance i: PX4 SITL's by default (the stub's own defaults)."""

    api_bind_base: int = API_BIND_BASE
    api_remote_base: int = API_REMOTE_BASE
    gcs_bind_base: int = GCS_BIND_BASE
    gcs_remote_port: int = GCS_REMOTE_PORT
    gcs: bool = True


@dataclass(frozen=True)
class StubPlan:
    """Everything one stub process is started with."""

    vehicle: str
    instance: int
    sysid: int
    airframe: str
    autopilot: str
    api_bind: int
    api_remote: int
    gcs_bind: int | None
    gcs_remote: int | None
    start: tuple[float, float, float, float]
    """x_m, y_m, h_m, psi_rad (fleet-frame ENU)."""
    log_dir: Path
    params: tuple[tuple[str, float], ...] = ()
    """Autopilot parameters set at start (the scenario's airframe limits)."""
    adapter: str = DEFAULT_ADAPTER
    """The companion's setpoint adapter for this vehicle (``ADAPTER_STUBS``)."""
    firmware: str | None = None
    """The firmware release the stub models (``sim stub --firmware``; None: its default)."""
    model: str | None = None
    """A JSBSim aircraft flies this fixed-wing (``sim stub --airframe jsbsim --model``)."""

    def bind_ports(self) -> list[tuple[int, str]]:
        ports = [(self.api_bind, f"{self.vehicle} API link")]
        if self.gcs_bind is not None:
            ports.append((self.gcs_bind, f"{self.vehicle} GCS link"))
        return ports


def share_links(plans: Sequence[StubPlan]) -> list[StubPlan]:
    """The plans on one shared link (``sim fleet --shared-link``): every vehicle binds the
    first one's API and GCS ports and sends to its API remote, so that the stub host holds one
    socket of each kind and the companion one ``udpin`` link for all (routed by sysid)."""
    first = plans[0]
    return [replace(p, api_bind=first.api_bind, api_remote=first.api_remote,
                    gcs_bind=first.gcs_bind) for p in plans]


def links_shared(plans: Sequence[StubPlan]) -> bool:
    """Whether the plans are on one shared link (``share_links``), with two vehicles or more."""
    return len(plans) > 1 and len({(p.api_bind, p.api_remote, p.gcs_bind) for p in plans}) == 1


def plan_stubs(scn: Scenario, out_dir: Path, ports: PortScheme = PortScheme(), *,
               adapter: str | None = None, adapters: Mapping[str, str] | None = None,
               airframe: str | None = None, first_instance: int = 0,
               sysids: Sequence[int] | None = None,
               firmwares: Mapping[str, str] | None = None,
               mission_s: float | None = None,
               jsbsim_model: str = DEFAULT_MODEL) -> list[StubPlan]:
    """One stub per scenario vehicle, instance ``first_instance + i``, with the personality of
    the vehicle's adapter (``vehicle_adapters``: ``adapters`` per vehicle name > the scenario's
    key > ``adapter`` > px4-multicopter). ``airframe`` (unicycle or multicopter) is the stub
    airframe of px4-multicopter vehicles (``jsbsim``: every vehicle, all fixed-wing, flies the
    JSBSim aircraft ``jsbsim_model``); ``firmwares`` (autopilot -> release) the releases
    the stubs model (parameter names follow them). Raises LaunchError for unknown names and
    for limits the stub would refuse."""
    chosen = vehicle_adapters(scn, adapter, adapters)
    model = None
    if scn.turbulence is not None and airframe != JSBSIM:
        raise LaunchError("turbulence: only JSBSim aircraft fly it (--airframe jsbsim); the "
                          "kinematic stubs have no turbulence model")
    if airframe == JSBSIM:
        model = jsbsim_model
        check_jsbsim_fleet(scn, chosen, model)
        airframe = None
    if airframe is not None:
        if airframe not in PX4_MULTICOPTER_AIRFRAMES:
            raise LaunchError(f"--airframe {airframe}: the px4-multicopter stub flies "
                              f"{' or '.join(PX4_MULTICOPTER_AIRFRAMES)}")
        if "px4-multicopter" not in chosen:
            raise LaunchError(f"--airframe {airframe}: no vehicle has the px4-multicopter "
                              "adapter (the airframe of the others follows their adapter)")
    headings = initial_headings(scn, ObstacleSet.compile(scn.obstacles))
    plans = []
    for k, (v, name) in enumerate(zip(scn.vehicles, chosen, strict=True)):
        i = first_instance + k
        sysid = i + 1 if sysids is None else int(sysids[k])
        stub = ADAPTER_STUBS[name]
        frame = (airframe if name == "px4-multicopter" and airframe is not None
                 else stub.airframe)
        firmware = (firmwares or {}).get(stub.autopilot)
        plan = StubPlan(
            vehicle=v.name, instance=i, sysid=sysid, airframe=frame, autopilot=stub.autopilot,
            api_bind=ports.api_bind_base + i, api_remote=ports.api_remote_base + i,
            gcs_bind=ports.gcs_bind_base + i if ports.gcs else None,
            gcs_remote=ports.gcs_remote_port if ports.gcs else None,
            start=(v.start_x_m, v.start_y_m, v.start_h_m, float(headings[k])),
            log_dir=out_dir / f"stub-{sysid}",
            params=(*stub_params(stub.autopilot, frame, v, scn, firmware),
                    *fence_params(stub.autopilot, v, scn, mission_s)), adapter=name,
            firmware=firmware, model=model)
        check_stub_params(plan)
        plans.append(plan)
    return plans


def check_jsbsim_fleet(scn: Scenario, adapters: Sequence[str], model: str) -> None:
    """Refuse a JSBSim fleet the aircraft cannot fly: a vehicle whose adapter is no
    fixed-wing's, a start on the ground, airspeed limits outside the aircraft's (its stall
    margin: AIRCRAFT); every problem one line of the LaunchError."""
    try:
        shipped = shipped_models()
    except ValueError as exc:
        raise LaunchError(f"--airframe jsbsim: {exc}") from exc
    if model not in shipped:
        raise LaunchError(f"--model {model}: not an aircraft the jsbsim package ships")
    spec = AIRCRAFT.get(model)
    if spec is None:
        raise LaunchError(f"--model {model}: no airspeeds and climb limit for it yet (flown: "
                          f"{', '.join(AIRCRAFT)})")
    problems = []
    for v, name in zip(scn.vehicles, adapters, strict=True):
        if ADAPTER_STUBS[name].airframe != "fixed-wing":
            problems.append(f"{v.name}: adapter {name} flies no fixed-wing; --airframe jsbsim "
                            "needs px4-fw-course, px4-fw-offboard or ardupilot-plane")
        if v.start_h_m <= ON_GROUND_M:
            problems.append(f"{v.name}: starts on the ground (altitude_m {v.start_h_m:g}); a "
                            "JSBSim aircraft starts in the air")
        if v.limits.climb_rate_max_m_s > spec.climb_max_m_s:
            problems.append(f"{v.name}: limits.climb_rate_max_m_s {v.limits.climb_rate_max_m_s:g}"
                            f" is more than {model} climbs ({spec.climb_max_m_s:g} m/s)")
        if not (spec.airspeed_min_m_s <= v.limits.airspeed_min_m_s
                and v.limits.airspeed_max_m_s <= spec.airspeed_max_m_s):
            problems.append(f"{v.name}: limits.airspeed {v.limits.airspeed_min_m_s:g}.."
                            f"{v.limits.airspeed_max_m_s:g} m/s is outside {model}'s "
                            f"{spec.airspeed_min_m_s:g}..{spec.airspeed_max_m_s:g} "
                            "(e.g. configs/paper-jsbsim.yaml)")
    if problems:
        raise LaunchError("\n".join(problems))


def widen_for_time_scale(plans: list[StubPlan], time_scale: float) -> list[StubPlan]:
    """The PX4 stubs' offboard-loss timeout (COM_OF_LOSS_T, default 1 s) widened for a run at
    ``time_scale`` (see WALL_JITTER_ALLOWANCE_S); unchanged at time scale 1. ArduPilot stubs
    keep GUID_TIMEOUT at its default (3 s): the companion must never let it fire while its
    guidance is fresh."""
    loss_s = widened_s(1.0, time_scale, 1.2 * WALL_JITTER_ALLOWANCE_S)
    if loss_s == 1.0:
        return plans
    return [replace(p, params=(*p.params, ("COM_OF_LOSS_T", loss_s)))
            if p.autopilot == "px4" else p for p in plans]


def check_plans(plans: Sequence[StubPlan], *, companion_binds: bool = False) -> None:
    """Refuse duplicate sysids and clashing, out-of-range or occupied ports, before anything
    starts; every problem is one line of the LaunchError. ``companion_binds``: a companion of
    the run binds each stub's API remote port (its ``udpin://`` link), so those are checked
    too."""
    problems: list[str] = []
    seen: dict[int, str] = {}
    for p in plans:
        if not 1 <= p.sysid <= 254:
            problems.append(f"{p.vehicle}: sysid {p.sysid} is outside 1..254")
        if p.sysid in seen:
            problems.append(f"{p.vehicle}: sysid {p.sysid} is already used by {seen[p.sysid]}")
        seen.setdefault(p.sysid, p.vehicle)
    claimed: dict[int, str] = {}
    shared = links_shared(plans)
    for k, p in enumerate(plans):
        if shared and k > 0:
            continue  # (one socket of each kind for all: the first plan's)
        ports = p.bind_ports()
        if companion_binds:
            ports.append((p.api_remote, f"the companion's {p.vehicle} link"))
        for port, what in ports:
            if not 1 <= port <= 65535:
                problems.append(f"{what}: port {port} is out of range (1..65535)")
            elif port in claimed:
                problems.append(f"{what}: port {port} is also planned for {claimed[port]}")
            else:
                claimed[port] = what
        remotes = [] if companion_binds else [(p.api_remote, f"{p.vehicle} API link")]
        if p.gcs_remote is not None:
            remotes.append((p.gcs_remote, f"{p.vehicle} GCS link"))
        problems += [f"{what}: remote port {port} is out of range (1..65535)"
                     for port, what in remotes if not 1 <= port <= 65535]
    # PX4's scheme puts vehicle 11's API remote (14540 + 10) on the GCS port (14550): that
    # vehicle's link would receive every stub's ground-station traffic.
    gcs_remotes = {p.gcs_remote for p in plans if p.gcs_remote is not None}
    for p in plans:
        if p.api_remote in gcs_remotes:
            problems.append(f"{p.vehicle} API link: remote port {p.api_remote} is also the "
                            f"stubs' GCS remote port: use --no-gcs, --gcs-remote-port or "
                            f"--api-remote-base")
    for port, what in claimed.items():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((LOOPBACK, port))
            except OSError as exc:
                problems.append(f"{what}: UDP port {LOOPBACK}:{port} is in use "
                                f"({exc.strerror or exc})")
    if problems:
        raise LaunchError("\n".join(dict.fromkeys(problems)))


def stub_argv(plan: StubPlan, scn: Scenario, *, epoch_utc: float, time_scale: float,
              frozen: bool, extra: Sequence[str] = ()) -> list[str]:
    o = scn.origin
    x, y, h, psi = plan.start
    argv = [sys.executable, "-m", "sim.stub", "--instance", str(plan.instance),
            "--sysid", str(plan.sysid), "--autopilot", plan.autopilot,
            "--airframe", plan.airframe if plan.model is None else JSBSIM,
            f"--name={plan.vehicle}",
            "--api-bind", f"{LOOPBACK}:{plan.api_bind}",
            "--api-remote", f"{LOOPBACK}:{plan.api_remote}",
            # "--opt=value": a value may start with "-" (a negative coordinate)
            f"--start={x!r},{y!r},{h!r},{psi!r}",
            f"--origin={o.lat_deg!r},{o.lon_deg!r},{o.alt_m!r}",
            f"--epoch={epoch_utc!r}", f"--time-scale={time_scale!r}",
            f"--wind={scn.wind_m_s[0]!r},{scn.wind_m_s[1]!r}",
            "--log", str(plan.log_dir)]
    if plan.gcs_bind is None:
        argv.append("--no-gcs")
    else:
        argv += ["--gcs-bind", f"{LOOPBACK}:{plan.gcs_bind}",
                 "--gcs-remote", f"{LOOPBACK}:{plan.gcs_remote}"]
    if plan.firmware is not None:
        argv.append(f"--firmware={plan.firmware}")
    if plan.model is not None:
        argv.append(f"--model={plan.model}")
        if scn.turbulence is not None:  # each aircraft its own gusts: seed + instance
            seed = (scn.turbulence[1] + plan.instance) % 2**31
            argv.append(f"--turbulence={scn.turbulence[0]}:{seed}")
    if frozen:
        argv.append("--frozen-until-offboard")
    for name, value in plan.params:
        argv.append(f"--param={name}={value!r}")
    return argv + list(extra)


HOST_DIR = "stub-host"
"""A ``--host-stubs`` run's host process: its out.log, err.log and vehicles.json."""


def host_entry(argv: Sequence[str]) -> dict[str, Any]:
    """One stub's options (its command line after ``-m sim.stub``) as an entry of a host's
    ``--vehicles`` file (``sim stub --vehicles``), values as text: the host parses them as
    the stub would, so each vehicle's config is the one its own process would have had."""
    from sim.stub.cli import add_arguments  # noqa: PLC0415 (only a host run needs it)

    parser = argparse.ArgumentParser(add_help=False)
    add_arguments(parser)
    actions = {opt: a for a in parser._actions for opt in a.option_strings}
    entry: dict[str, Any] = {}
    k = 0
    while k < len(argv):
        token = argv[k]
        opt, sep, value = token.partition("=")
        action = actions.get(opt)
        if action is None:
            raise LaunchError(f"--host-stubs: the host cannot take the stub option {token!r}")
        key = opt[2:]
        if action.nargs == 0:
            entry[key] = True
            k += 1
            continue
        if not sep:
            value = argv[k + 1]
            k += 1
        k += 1
        if isinstance(action, argparse._AppendAction):
            entry.setdefault(key, []).append(value)
        else:
            entry[key] = value
    return entry
