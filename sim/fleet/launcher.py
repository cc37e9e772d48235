"""Fleet launcher: N stub autopilots on PX4 SITL's ports, started from a scenario.

For vehicle i of the scenario (instance i, sysid i + 1) the stub binds 127.0.0.1:14580+i and
sends to 14540+i (API link), binds 18570+i and sends to 14550 (GCS link): PX4 SITL's scheme
(architecture: Processes and ports). Bases are overridable so that runs can overlap.

The launcher checks the whole plan before it starts anything (duplicate sysids, ports clashing
within the plan or already in use), gives every process the same mission epoch (UTC) and time
scale, keeps each stub's logs in DIR/stub-<sysid>/, ends every process it started by its pid,
and with a duration writes the merged DIR/trajectory.csv (target columns from the scenario's
true target), scenario.resolved.json and metrics.json. More processes (companions, a broker, a
target publisher) join a run through ``FleetRun.add_process``.

Each vehicle flies one companion setpoint adapter (companion config ``vehicles[i].adapter``),
and its stub gets the matching autopilot personality (``ADAPTER_STUBS``). Which adapter: the
launcher's per-vehicle choice, else the scenario vehicle's ``adapter`` key, else the launcher's
default, else px4-multicopter. The stub starts with the scenario's airframe limits written in
that personality's own parameter names and units (``stub_params``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
import socket
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from companion.analysis.outputs import RunOutputs, summary_lines, write_run_outputs
from companion.analysis.trajectory import Trajectory
from companion.guidance import ObstacleSet
from companion.preflight import autopilot_cruise_m_s
from sim.fleet.lockstep import LOCKSTEP_EPOCH_UTC, STEP_MISSION_S, Authority
from sim.fleet.processes import ManagedProcess, ProcessFailedError
from sim.net import LOOPBACK
from sim.stub.ardupilot import plane_airspeed_param_names
from sim.stub.config import API_BIND_BASE, API_REMOTE_BASE, GCS_BIND_BASE, GCS_REMOTE_PORT
from sim.stub.params import ParamSpec
from sim.stub.server import make_personality
from sim.world.scenario import Scenario, VehicleSpec
from sim.world.simulator import initial_headings

WALL_JITTER_ALLOWANCE_S = 0.3
"""Wall-clock hiccups an accelerated run must ride through. This 2-core VM stalls every
process for 30-190 ms a few times a minute even when idle (a sleep of 2 ms measured); at time
scale K that is K times as long in mission time, so the run's mission-time timeouts are
widened to cover this much wall time (at K = 1 the defaults already do)."""


def widened_s(default_mission_s: float, time_scale: float,
              allowance_wall_s: float = WALL_JITTER_ALLOWANCE_S) -> float:
    """A mission-time timeout that still covers ``allowance_wall_s`` of wall-clock jitter."""
    return max(default_mission_s, allowance_wall_s * time_scale)


class LaunchError(ValueError):
    """The fleet cannot be started as planned (nothing was started)."""


@dataclass(frozen=True)
class StubPersonality:
    """The stub's ``--autopilot`` and ``--airframe`` for one setpoint adapter."""

    autopilot: str
    airframe: str


DEFAULT_ADAPTER = "px4-multicopter"
ADAPTER_STUBS: dict[str, StubPersonality] = {
    # PX4 velocity + yaw rate: the paper's unicycle by default (``--airframe multicopter``
    # for the stub's multicopter model)
    "px4-multicopter": StubPersonality("px4", "unicycle"),
    "px4-fw-course": StubPersonality("px4", "fixed-wing"),    # Guided Course commands
    "px4-fw-offboard": StubPersonality("px4", "fixed-wing"),  # position-only offboard
    "ardupilot-copter": StubPersonality("ardupilot", "multicopter"),  # GUIDED velocity
    "ardupilot-plane": StubPersonality("ardupilot", "fixed-wing"),    # GUIDED_CHANGE_*
}
"""Setpoint adapter -> the stub personality it is flown against (keys: ``AdapterName``)."""
PX4_MULTICOPTER_AIRFRAMES = ("unicycle", "multicopter")
"""Airframes the launcher may give a px4-multicopter vehicle's stub."""


def _check_adapter(name: str, what: str) -> str:
    if name not in ADAPTER_STUBS:
        raise LaunchError(f"{what}: unknown adapter {name!r} "
                          f"(known: {', '.join(ADAPTER_STUBS)})")
    return name


def vehicle_adapters(scn: Scenario, default: str | None = None,
                     per_vehicle: Mapping[str, str] | None = None) -> list[str]:
    """Every vehicle's adapter: ``per_vehicle[name]``, else the scenario vehicle's ``adapter``
    key, else ``default``, else px4-multicopter. Unknown names (adapters, vehicles) are
    LaunchErrors."""
    per_vehicle = dict(per_vehicle or {})
    names = [v.name for v in scn.vehicles]
    for n, a in per_vehicle.items():
        if n not in names:
            raise LaunchError(f"--adapter {n}={a}: no vehicle {n!r} in the scenario "
                              f"(vehicles: {', '.join(names)})")
        _check_adapter(a, f"--adapter {n}={a}")
    if default is not None:
        _check_adapter(default, f"--adapter {default}")
    return [per_vehicle.get(v.name) or v.adapter or default or DEFAULT_ADAPTER
            for v in scn.vehicles]


def _cm(value_m: float) -> float:
    return float(round(value_m * 100.0))


PX4_FLEET_PARAMS = (("COM_OBL_RC_ACT", 5.0),)
"""What an operator of a companion-only PX4 fleet sets (no RC): offboard loss -> Hold instead
of PX4's shipped 0 Position, a stick mode nobody flies (the pre-flight warns about 0-2)."""


def stub_params(autopilot: str, airframe: str, v: VehicleSpec, scn: Scenario,
                firmware: str | None = None) -> tuple[tuple[str, float], ...]:
    """The scenario's airframe limits as the stub personality's start parameters (its names
    in that firmware release, None: the stub's default; its units), and the failsafe settings
    an operator would make (``PX4_FLEET_PARAMS``). Fixed-wing cruise is the guidance's field
    speed, as the simulator starts."""
    lim = v.limits
    field_speed = float(scn.guidance.field_speed_m_s)
    climb = float(lim.climb_rate_max_m_s)
    if autopilot == "px4" and airframe in ("unicycle", "fixed-wing"):
        return (*PX4_FLEET_PARAMS, ("FW_AIRSPD_MIN", float(lim.airspeed_min_m_s)),
                ("FW_AIRSPD_MAX", float(lim.airspeed_max_m_s)),
                ("FW_AIRSPD_TRIM", field_speed),
                ("SIM_FW_TURN_RMAX", float(lim.turn_rate_max_rad_s)),
                ("FW_T_CLMB_MAX", climb))
    # A multicopter follows the velocity setpoint itself: allow every ground speed the
    # guidance can ask for (its airspeed bound plus the wind).
    top = max(lim.airspeed_max_m_s, scn.guidance.airspeed_max_m_s) + math.hypot(*scn.wind_m_s)
    if autopilot == "px4" and airframe == "multicopter":
        return (*PX4_FLEET_PARAMS, ("MPC_XY_VEL_MAX", float(top)),
                ("MPC_XY_CRUISE", field_speed),
                ("MPC_Z_VEL_MAX_UP", climb),
                ("MPC_Z_VEL_MAX_DN", climb),
                ("MPC_YAWRAUTO_MAX", math.degrees(lim.turn_rate_max_rad_s)))  # deg/s
    if autopilot == "ardupilot" and airframe == "fixed-wing":
        lo_name, hi_name, cruise_name = plane_airspeed_param_names(
            make_personality(autopilot, airframe, firmware).firmware)
        # the min/max are whole m/s (AP_Int16): rounded inwards, so that the autopilot never
        # allows an airspeed the airframe cannot fly. Cruise: m/s, or cm/s before 4.5.
        cruise = _cm(field_speed) if cruise_name == "TRIM_ARSPD_CM" else field_speed
        return ((lo_name, float(math.ceil(lim.airspeed_min_m_s - 1e-9))),
                (hi_name, float(math.floor(lim.airspeed_max_m_s + 1e-9))),
                (cruise_name, cruise),
                ("SIM_FW_TURN_RMAX", float(lim.turn_rate_max_rad_s)),  # rad/s
                ("TECS_CLMB_MAX", climb))                              # m/s
    if autopilot == "ardupilot" and airframe == "multicopter":
        # ArduCopter caps GUIDED velocity targets by no parameter (lean angle and drag do):
        # the stub's SIM_MC_VEL_MAX stands in for that airframe limit.
        return (("SIM_MC_VEL_MAX", float(top)),       # m/s
                ("WPNAV_SPEED", _cm(field_speed)),    # cm/s: the stub's cruise speed
                ("WPNAV_SPEED_UP", _cm(climb)),       # cm/s
                ("WPNAV_SPEED_DN", _cm(climb)))       # cm/s
    raise LaunchError(f"no stub personality {autopilot}/{airframe}")


FENCE_AREA_MARGIN_M = 500.0
"""How far the launcher's fence reaches beyond the mission area (the target's track over the
scenario's duration plus the standoff radius): the approach's detours and loiter turns."""
FENCE_CEILING_MARGIN_M = 50.0
"""The max-altitude fence above the highest altitude the vehicle is given."""
FENCE_SAMPLE_S = 1.0
FENCE_RADIUS_MAX_M = 10000.0
"""The largest circle either firmware takes (PX4 GF_MAX_HOR_DIST, ArduPilot FENCE_RADIUS)."""


def fence_radius_m(v: VehicleSpec, scn: Scenario, mission_s: float | None = None) -> float:
    """A circle about the vehicle's home (its start) covering the whole mission area: the
    target's track over the scenario's duration, or ``mission_s`` when the run is longer.
    At most FENCE_RADIUS_MAX_M: a mission reaching further is ended there by the fence."""
    far = 0.0
    duration = max(scn.duration_s, mission_s or 0.0)
    steps = max(1, math.ceil(duration / FENCE_SAMPLE_S))
    for k in range(steps + 1):
        t = scn.target.state_at(k * duration / steps)
        far = max(far, math.hypot(t.x_m - v.start_x_m, t.y_m - v.start_y_m))
    return min(math.ceil(far + float(scn.guidance.standoff_radius_m) + FENCE_AREA_MARGIN_M),
               FENCE_RADIUS_MAX_M)


def fence_params(autopilot: str, v: VehicleSpec, scn: Scenario, mission_s: float | None = None
                 ) -> tuple[tuple[str, float], ...]:
    """The autopilot's own fence, set as an operator would before flying the mission: a
    circle about home over the mission area and a ceiling, breach action Return (PX4
    GF_ACTION 3) / RTL (ArduPilot FENCE_ACTION 1, FENCE_TYPE 3 = max altitude + circle). On a
    course path it is what ends the flight if the companion dies (companion.preflight)."""
    radius = float(fence_radius_m(v, scn, mission_s))
    ceiling = float(math.ceil(max(v.altitude_m, v.start_h_m) + FENCE_CEILING_MARGIN_M))
    if autopilot == "px4":
        return (("GF_ACTION", 3.0), ("GF_MAX_HOR_DIST", radius), ("GF_MAX_VER_DIST", ceiling))
    return (("FENCE_ENABLE", 1.0), ("FENCE_TYPE", 3.0), ("FENCE_ACTION", 1.0),
            ("FENCE_RADIUS", radius), ("FENCE_ALT_MAX", ceiling))


def _stub_param_specs(autopilot: str, airframe: str, sysid: int,
                      firmware: str | None = None) -> dict[str, ParamSpec]:
    personality = make_personality(autopilot, airframe, firmware)
    return {s.name: s for s in personality.param_specs(airframe, sysid)}


def check_stub_params(plan: StubPlan) -> None:
    """Refuse a parameter the stub would refuse at start (unknown name, out of its range)."""
    try:
        specs = _stub_param_specs(plan.autopilot, plan.airframe, plan.sysid, plan.firmware)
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

    def bind_ports(self) -> list[tuple[int, str]]:
        ports = [(self.api_bind, f"{self.vehicle} API link")]
        if self.gcs_bind is not None:
            ports.append((self.gcs_bind, f"{self.vehicle} GCS link"))
        return ports


def plan_stubs(scn: Scenario, out_dir: Path, ports: PortScheme = PortScheme(), *,
               adapter: str | None = None, adapters: Mapping[str, str] | None = None,
               airframe: str | None = None, first_instance: int = 0,
               sysids: Sequence[int] | None = None,
               firmwares: Mapping[str, str] | None = None,
               mission_s: float | None = None) -> list[StubPlan]:
    """One stub per scenario vehicle, instance ``first_instance + i``, with the personality of
    the vehicle's adapter (``vehicle_adapters``: ``adapters`` per vehicle name > the scenario's
    key > ``adapter`` > px4-multicopter). ``airframe`` (unicycle or multicopter) is the stub
    airframe of px4-multicopter vehicles; ``firmwares`` (autopilot -> release) the releases
    the stubs model (parameter names follow them). Raises LaunchError for unknown names and
    for limits the stub would refuse."""
    chosen = vehicle_adapters(scn, adapter, adapters)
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
            firmware=firmware)
        check_stub_params(plan)
        plans.append(plan)
    return plans


def climb_out_m(plan: StubPlan, altitude_m: float) -> float:
    """How far a fixed-wing's takeoff carries it along its heading to ``altitude_m``: cruise
    airspeed over the climb rate (PX4 FW_AIRSPD_TRIM / FW_T_CLMB_MAX, ArduPlane AIRSPEED_CRUISE
    or TRIM_ARSPD_CM / TECS_CLMB_MAX); 0 for a multicopter, which climbs in place."""
    if plan.airframe == "multicopter":
        return 0.0
    params = dict(plan.params)
    px4 = plan.autopilot == "px4"
    cruise = autopilot_cruise_m_s(params)  # any release's name (ArduPlane renamed it in 4.5)
    # the stubs' defaults: PX4 FW_AIRSPD_TRIM 15 m/s, ArduPlane AIRSPEED_CRUISE 12 m/s
    speed = cruise[1] if cruise is not None else (15.0 if px4 else 12.0)
    climb = params.get("FW_T_CLMB_MAX" if px4 else "TECS_CLMB_MAX", 5.0)
    return speed * altitude_m / max(climb, 0.1)


def vehicle_altitudes(scn: Scenario) -> dict[str, float]:
    """Each vehicle's altitude (m above home): where a ground start takes it."""
    return {v.name: v.altitude_m for v in scn.vehicles}


def for_ground_start(plans: list[StubPlan], scn: Scenario,
                     mission_s: float | None = None) -> list[StubPlan]:
    """The plans of a ground-start run: every stub on the ground, disarmed, at its home; a
    fixed-wing's home (its runway) lies behind its scenario start by its climb-out, so that
    the takeoff ends at the start; its fence is centred on that home (``fence_params``); an
    ArduPlane's takeoff altitude (TKOFF_ALT) is the vehicle's altitude."""
    specs = {v.name: v for v in scn.vehicles}
    out = []
    for p in plans:
        v = specs[p.vehicle]
        x, y, _h, psi = p.start
        back = climb_out_m(p, v.altitude_m)
        home = replace(v, start_x_m=x - back * math.cos(psi), start_y_m=y - back * math.sin(psi),
                       start_h_m=0.0)
        fence = dict(fence_params(p.autopilot, v, scn))
        params = (*(kv for kv in p.params if kv[0] not in fence),
                  *fence_params(p.autopilot, home, scn, mission_s))
        if p.autopilot == "ardupilot" and p.airframe == "fixed-wing":
            params = (*params, ("TKOFF_ALT", float(round(v.altitude_m))))
        plan = replace(p, start=(home.start_x_m, home.start_y_m, 0.0, psi), params=params)
        check_stub_params(plan)
        out.append(plan)
    return out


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


def check_plans(plans: Sequence[StubPlan]) -> None:
    """Refuse duplicate sysids and clashing or occupied ports, before anything starts."""
    problems: list[str] = []
    seen: dict[int, str] = {}
    for p in plans:
        if not 1 <= p.sysid <= 254:
            problems.append(f"{p.vehicle}: sysid {p.sysid} is outside 1..254")
        if p.sysid in seen:
            problems.append(f"{p.vehicle}: sysid {p.sysid} is already used by {seen[p.sysid]}")
        seen.setdefault(p.sysid, p.vehicle)
    claimed: dict[int, str] = {}
    for p in plans:
        for port, what in p.bind_ports():
            if not 1 <= port <= 65535:
                problems.append(f"{what}: port {port} is out of range")
            elif port in claimed:
                problems.append(f"{what}: port {port} is also planned for {claimed[port]}")
            else:
                claimed[port] = what
    for port, what in claimed.items():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((LOOPBACK, port))
            except OSError as exc:
                problems.append(f"{what}: UDP port {LOOPBACK}:{port} is in use "
                                f"({exc.strerror or exc})")
    if problems:
        raise LaunchError("; ".join(problems))


def stub_argv(plan: StubPlan, scn: Scenario, *, epoch_utc: float, time_scale: float,
              frozen: bool, extra: Sequence[str] = ()) -> list[str]:
    o = scn.origin
    x, y, h, psi = plan.start
    argv = [sys.executable, "-m", "sim.stub", "--instance", str(plan.instance),
            "--sysid", str(plan.sysid), "--autopilot", plan.autopilot,
            "--airframe", plan.airframe, "--name", plan.vehicle,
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
    if frozen:
        argv.append("--frozen-until-offboard")
    for name, value in plan.params:
        argv.append(f"--param={name}={value!r}")
    return argv + list(extra)


@dataclass
class FleetRun:
    """The processes of one run, sharing a mission epoch and time scale."""

    scenario: Scenario
    out_dir: Path
    plans: list[StubPlan]
    epoch_utc: float
    time_scale: float = 1.0
    frozen: bool = True
    stub_extra: Sequence[str] = ()
    stub_extra_by_vehicle: dict[str, list[str]] = field(default_factory=dict)
    """Extra stub arguments for single vehicles (faults for tests: outages, refusals)."""
    impair: dict[str, list[str]] = field(default_factory=dict)
    """Per vehicle name: ``sim impair`` options. That vehicle's stub sends to an impairment
    proxy (DIR/impair-<sysid>/, counters in stats.json) that forwards to the companion."""
    processes: list[ManagedProcess] = field(default_factory=list)
    ended_on_purpose: set[str] = field(default_factory=set)
    proxy_ports: dict[str, int] = field(default_factory=dict)
    restarts: list[tuple[str, float, float]] = field(default_factory=list)
    """(process name, mission time it went down, mission time its successor was up)."""
    ground_start: bool = False
    """The stubs start on the ground (``for_ground_start``): once they are up, the launcher
    arms and takes off each over its GCS link (sim.fleet.ground) before it starts the others."""
    airborne_t_s: dict[str, float] = field(default_factory=dict)
    """Ground start: the mission time each vehicle was airborne at its altitude."""
    report: Any = None
    """Where a ground start says what it did (``print``; None: nowhere)."""
    lockstep: bool = False
    """Run on virtual time (sim/fleet/lockstep.py): every participant advances one step at a time
    with the others, as fast as the CPU allows; identical every time."""
    step_mission_s: float = STEP_MISSION_S
    lead_wall_s: float = 2.0
    """Lockstep: virtual wall seconds from the start to the epoch (start-up's lead)."""
    authority: Authority | None = None

    @property
    def jitter_scale(self) -> float:
        """The time scale wall-clock jitter is widened for (1 in lockstep: none to cover)."""
        return 1.0 if self.lockstep else self.time_scale

    def mission_time_s(self) -> float:
        if self.authority is not None:
            return self.authority.mission_time_s()
        return (time.time() - self.epoch_utc) * self.time_scale

    async def _start(self, proc: ManagedProcess) -> None:
        """Start one child (in lockstep: as a participant of the run's authority)."""
        if self.lockstep and proc.participant:
            if self.authority is None:
                self.authority = Authority(
                    epoch_utc=self.epoch_utc, time_scale=self.time_scale,
                    wall_at_start_s=self.epoch_utc - self.lead_wall_s,
                    step_mission_s=self.step_mission_s)
                self.authority.alive = self._alive
                await self.authority.open()
            proc.env = {**os.environ, **self.authority.env_for(proc.name)}
        await proc.start()

    def _alive(self, name: str) -> bool:
        proc = next((p for p in self.processes if p.name == name), None)
        return proc is None or proc.proc is None or proc.running \
            or name in self.ended_on_purpose

    async def at_mission_s(self, mission_s: float) -> None:
        """Until mission time ``mission_s``: in lockstep the run is held there (between two
        steps) until ``release`` or the next ``at_mission_s``, so that an action taken now
        happens at that time exactly; in real time a sleep."""
        if self.authority is not None:
            await self.authority.pause_at(mission_s)
            return
        while (left := mission_s - self.mission_time_s()) > 0:
            await asyncio.sleep(min(left / self.time_scale, 0.05))

    def release(self) -> None:
        """Lockstep: let a run held by ``at_mission_s`` go on (real time: nothing)."""
        if self.authority is not None:
            self.authority.release()

    def add_process(self, process: ManagedProcess) -> None:
        """Another child of the run (a companion, a broker, a target publisher)."""
        self.processes.append(process)

    async def start(self, ready_timeout_s: float = 30.0) -> None:
        """Check the plan, start the impairment proxies, then every stub (sending to its proxy
        where it has one) and the other processes, and wait until all are up; on failure end
        what was started and raise."""
        check_plans(self.plans)
        proxies = [self._proxy_process(p) for p in self.plans if p.vehicle in self.impair]
        self.processes[:0] = proxies
        try:
            for proc in proxies:
                await self._start(proc)
            for plan, proc in zip([p for p in self.plans if p.vehicle in self.impair], proxies,
                                  strict=True):
                self.proxy_ports[plan.vehicle] = _listen_port(
                    await proc.wait_ready(ready_timeout_s))
            stubs = [ManagedProcess(f"stub-{p.sysid} ({p.vehicle})", self.stub_argv(p),
                                    p.log_dir, ready_prefix="READY") for p in self.plans]
            others = self.processes[len(proxies):]
            self.processes[len(proxies):len(proxies)] = stubs
            for proc in stubs if self.ground_start else stubs + others:
                await self._start(proc)
            if self.ground_start:
                await asyncio.gather(*(p.wait_ready(ready_timeout_s) for p in stubs))
                await self._ground_start(others)
            await asyncio.gather(*(p.wait_ready(ready_timeout_s) for p in self.processes))
        except BaseException:
            await self.stop()
            raise

    async def _ground_start(self, others: list[ManagedProcess]) -> None:
        """Take off every stub as a ground operator (sim.fleet.ground), then start ``others`` (the
        companions) just in time to engage before mission time 0, so that the guidance starts
        about where the scenario does; the vehicles hold meanwhile."""
        from sim.fleet.ground import (  # noqa: PLC0415 (only a ground start needs it)
            ENGAGE_LEAD_WALL_S,
            take_off_fleet,
            write_spec,
        )

        ports = {p.gcs_remote for p in self.plans}
        if None in ports or len(ports) != 1:
            raise LaunchError("ground start needs every stub's GCS link on one ground-station "
                              "port")
        gcs_port = int(next(iter(ports)))  # type: ignore[arg-type]
        altitudes = vehicle_altitudes(self.scenario)
        engage_at_s = -ENGAGE_LEAD_WALL_S * self.time_scale
        if self.authority is None:
            self.airborne_t_s = await take_off_fleet(
                self.plans, altitudes, gcs_port, self.mission_time_s, self.time_scale,
                self.report)
            await asyncio.sleep(max(0.0, (engage_at_s - self.mission_time_s())
                                    / self.time_scale))
        else:
            # Lockstep: the operator is a participant of its own (its commands and the stubs'
            # answers counted like every other datagram), held to until mission time
            # engage_at_s; the run is held there while the companions start.
            folder = self.out_dir / "ground"
            folder.mkdir(parents=True, exist_ok=True)
            write_spec(folder / "spec.json", self.plans, altitudes, gcs_port, self.epoch_utc,
                       self.time_scale)
            result = folder / "airborne.json"
            operator = ManagedProcess(
                "ground operator", [sys.executable, "-m", "sim.fleet.ground", "--spec",
                                    str(folder / "spec.json"), "--out", str(result)], folder)
            self.processes.append(operator)
            await self._start(operator)
            at_s = engage_at_s
            await self.authority.pause_at(at_s)
            while self.authority.has_member(operator.name):  # (a slower takeoff than planned)
                at_s += 1.0
                await self.authority.pause_at(at_s)
            self.ended_on_purpose.add(operator.name)
            rc = await operator.stop()
            if rc != 0:
                raise ProcessFailedError(f"ground start failed (code {rc}): "
                                         f"{operator.stderr_tail() or folder}")
            self.airborne_t_s = {str(k): float(v) for k, v in
                                 json.loads(result.read_text(encoding="utf-8")).items()}
            if self.report is not None:
                for line in (folder / "out.log").read_text(encoding="utf-8").splitlines():
                    self.report(line)
        for proc in others:
            await self._start(proc)
        self.release()  # (lockstep: the next step waits for the companions to join)

    def stub_argv(self, plan: StubPlan, *, resume_flight: bool = False) -> list[str]:
        """The stub's command line in this run (to its proxy's port when it has one; with
        ``resume_flight`` a restart mid-flight: no frozen start, picks up its truth.csv)."""
        if plan.vehicle in self.proxy_ports:
            plan = replace(plan, api_remote=self.proxy_ports[plan.vehicle])
        extra = [*self.stub_extra, *self.stub_extra_by_vehicle.get(plan.vehicle, [])]
        if resume_flight:
            extra.append("--resume-flight")
        return stub_argv(plan, self.scenario, epoch_utc=self.epoch_utc,
                         time_scale=self.time_scale, frozen=self.frozen and not resume_flight,
                         extra=extra)

    def _proxy_process(self, plan: StubPlan) -> ManagedProcess:
        """``sim impair`` between this vehicle's stub and the companion's port (api_remote)."""
        folder = plan.log_dir.parent / f"impair-{plan.sysid}"
        argv = [sys.executable, "-m", "sim.cli", "impair", "--listen", f"{LOOPBACK}:0",
                "--forward", f"{LOOPBACK}:{plan.api_remote}", f"--epoch={self.epoch_utc!r}",
                f"--time-scale={self.time_scale!r}", f"--seed={plan.sysid}",
                "--stats", str(folder / "stats.json"), *self.impair[plan.vehicle]]
        return ManagedProcess(f"impair-{plan.sysid} ({plan.vehicle})", argv, folder,
                              ready_prefix="READY")

    async def stop(self) -> None:
        """End every process this run started, by pid: the later ones (companions) first, then
        all stubs together so that their ground truth ends at about the same time."""
        if self.authority is not None:
            self.authority.detach_all()  # on real time from here: they shut down on their own
        others = [p for p in self.processes if not p.name.startswith("stub-")]
        for proc in reversed(others):
            await proc.stop()
        await asyncio.gather(*(p.stop() for p in self.processes if p.name.startswith("stub-")))
        if self.authority is not None:
            self.authority.close()

    def process(self, name_prefix: str) -> ManagedProcess:
        """The process whose name starts with ``name_prefix`` (e.g. "stub-2", "companion")."""
        return next(p for p in self.processes if p.name.startswith(name_prefix))

    async def end_process(self, name_prefix: str) -> None:
        """End one process of the run by pid (a vehicle lost for good, a crash to recover
        from); the run goes on without it."""
        proc = self.process(name_prefix)
        self.ended_on_purpose.add(proc.name)
        if self.authority is not None:
            self.authority.leave(proc.name)
        await proc.stop()

    async def kill_process(self, name_prefix: str) -> None:
        """A crash of one process (SIGKILL by pid: no clean shutdown); the run goes on
        without it."""
        proc = self.process(name_prefix)
        self.ended_on_purpose.add(proc.name)
        if self.authority is not None:
            self.authority.leave(proc.name)
        await proc.kill()

    def child_env(self, name: str) -> dict[str, str] | None:
        """The environment for a short command run against this run (``companion engage``):
        in lockstep it joins the run for its life (so it reads virtual time); None: inherit."""
        if self.authority is None:
            return None
        return {**os.environ, **self.authority.env_for(name)}

    async def restart_process(self, name_prefix: str, *, crash: bool = False,
                              down_s: float = 0.0, ready_timeout_s: float = 30.0,
                              while_down: Callable[[], None] | None = None
                              ) -> ManagedProcess:
        """End one process by pid (SIGTERM; SIGKILL with ``crash``), keep it down for
        ``down_s`` mission seconds, start a new one with the same command line (a stub: the
        same sysid and ports, resuming its flight where the old one left it; a companion:
        without its ``--engage``, as systemd restarts it; ``while_down`` runs before the start)
        and wait until it is up. The new process logs to <its log folder>-restart-<k>; a
        stub's summary.json is kept as summary-<k>.json first (its truth.csv goes on)."""
        index, proc = next((k, p) for k, p in enumerate(self.processes)
                           if p.name.startswith(name_prefix))
        self.ended_on_purpose.add(proc.name)
        down_at = self.mission_time_s()
        if self.authority is not None:
            self.authority.leave(proc.name)  # (and detached: a clean stop runs on real time)
        await (proc.kill() if crash else proc.stop())
        k = 1 + sum(1 for name, _, _ in self.restarts if name == proc.name)
        plan = next((p for p in self.plans if proc.name.startswith(f"stub-{p.sysid} ")), None)
        argv = None
        if plan is not None:
            summary = plan.log_dir / "summary.json"
            if summary.exists():
                summary.rename(plan.log_dir / f"summary-{k}.json")
            argv = self.stub_argv(plan, resume_flight=True)
        elif proc.name == "companion" or proc.name.startswith("companion-"):
            argv = without_engage(proc.argv)
        if self.authority is not None and down_s > 0:
            self.authority.release()
            await self.at_mission_s(down_at + down_s)
        while self.mission_time_s() < down_at + down_s:
            await asyncio.sleep(0.01)
        if while_down is not None:  # (an operator's or a disk's doing while it was down)
            while_down()
        new = proc.again(proc.log_dir.parent / f"{proc.log_dir.name}-restart-{k}", argv)
        self.processes[index] = new
        await self._start(new)
        await new.wait_ready(ready_timeout_s)
        self.release()  # (lockstep: the next step waits for the new process to join)
        self.ended_on_purpose.discard(proc.name)
        self.restarts.append((proc.name, down_at, self.mission_time_s()))
        return new

    async def run_until(self, mission_time_s: float) -> None:
        if self.authority is not None:
            await self.authority.run_until(mission_time_s)
            return
        while (left := mission_time_s - self.mission_time_s()) > 0:
            failed = [p.name for p in self.processes if p.proc is not None and not p.running
                      and p.name not in self.ended_on_purpose]
            if failed:
                raise ProcessFailedError(f"{', '.join(failed)} exited during the run")
            await asyncio.sleep(min(left / self.time_scale, 0.5))

    def merged_trajectory(self, until_s: float | None = None) -> Trajectory:
        """The stubs' ground truth merged (up to ``until_s`` mission seconds: the stubs end one
        after another), target columns from the scenario's true target."""
        parts = [Trajectory.read_csv(p.log_dir / "truth.csv") for p in self.plans
                 if (p.log_dir / "truth.csv").exists()]
        merged = Trajectory.concat(parts)
        if until_s is not None:
            merged = merged.take(merged.t_s <= until_s + 1e-9)
        target = [self.scenario.target.state_at(float(t)) for t in merged.t_s]
        return Trajectory.from_columns(
            t_s=merged.t_s, vehicle=merged.vehicle, x_m=merged.x_m, y_m=merged.y_m,
            h_m=merged.h_m, psi_rad=merged.psi_rad, airspeed_m_s=merged.airspeed_m_s,
            turn_rate_rad_s=merged.turn_rate_rad_s,
            target_x_m=np.array([s.x_m for s in target]),
            target_y_m=np.array([s.y_m for s in target]))

    def write_outputs(self, *, figures: bool = True, until_s: float | None = None
                      ) -> RunOutputs:
        resolved = self.scenario.resolved([p.start[3] for p in self.plans])
        resolved["launch"] = {
            "epoch_utc": self.epoch_utc, "time_scale": self.time_scale, "frozen": self.frozen,
            "stubs": [{"vehicle": p.vehicle, "sysid": p.sysid, "instance": p.instance,
                       "adapter": p.adapter, "airframe": p.airframe, "autopilot": p.autopilot,
                       "api_bind": p.api_bind, "api_remote": p.api_remote,
                       "gcs_bind": p.gcs_bind, "gcs_remote": p.gcs_remote}
                      for p in self.plans]}
        return write_run_outputs(self.out_dir, self.merged_trajectory(until_s), resolved,
                                 figures=figures)


def _listen_port(ready_line: str) -> int:
    """The vehicle-side port from ``READY impair listen=HOST:PORT ...``."""
    for word in ready_line.split():
        if word.startswith("listen="):
            return int(word.rsplit(":", 1)[1])
    raise ProcessFailedError(f"impairment proxy: no listen= in {ready_line!r}")


def companion_config_mapping(scn: Scenario, plans: Sequence[StubPlan], *, epoch_utc: float,
                             time_scale: float, duration_s: float | None,
                             scenario_source: dict[str, Any] | None = None,
                             jitter_scale: float | None = None) -> dict[str, Any]:
    """A companion config that guides the planned stubs through the scenario (one process for
    the whole fleet): links on each stub's API remote port, the scenario's target, obstacles,
    wind and guidance overrides on the 20 Hz companion preset."""
    guidance = dict((scenario_source or {}).get("guidance", {}))
    guidance["preset"] = "companion-20hz"
    raw = scenario_source or {}
    return {
        "mission": {"epoch": repr(epoch_utc), "time_scale": time_scale,
                    **({} if duration_s is None else {"duration_s": duration_s})},
        "origin": scn.origin.model_dump(),
        "vehicles": [{"name": p.vehicle, "link": f"udpin://{LOOPBACK}:{p.api_remote}",
                      "sysid": p.sysid, "adapter": p.adapter, "altitude_m": v.altitude_m,
                      "stub": True}
                     for p, v in zip(plans, scn.vehicles, strict=True)],
        "guidance": guidance,
        "target": raw.get("target", {"start_m": [scn.target.start_state.x_m,
                                                 scn.target.start_state.y_m],
                                     "velocity_m_s": [scn.target.start_state.vx_m_s,
                                                      scn.target.start_state.vy_m_s]}),
        "obstacles": raw.get("obstacles", []),
        "wind_m_s": list(scn.wind_m_s),  # known; drop the key to have it estimated
        "offboard": {"resume": "after-own-loss"},
        # Mission-time watchdogs that still cover the machine's wall-clock jitter at this
        # time scale (the defaults, 0.5 s and 3 s, at time scale 1 and in lockstep, where a
        # stall of the machine stops virtual time too: jitter_scale 1).
        "watchdogs": {"telemetry_timeout_s": widened_s(0.5, jitter := (
                          time_scale if jitter_scale is None else jitter_scale)),
                      "heartbeat_timeout_s": widened_s(3.0, jitter, 2.0),
                      "target_timeout_s": widened_s(2.0, jitter),
                      # the course paths' hold watchdog plays COM_OF_LOSS_T's part
                      "command_hold_s": widened_s(1.0, jitter,
                                                  1.2 * WALL_JITTER_ALLOWANCE_S)},
        "end_of_mission": "hold",
    }


def companion_process(config_path: Path, log_dir: Path, *, dry_run: bool = False,
                      engage: bool = True) -> ManagedProcess:
    """``companion run`` on the launched fleet; ``engage``: as an operator who starts a
    fleet, engage every vehicle (a restart by ``FleetRun.restart_process`` does not: it
    plays systemd, which restarts the unit's command line)."""
    argv = [sys.executable, "-m", "companion.cli", "run", "--config", str(config_path),
            "--log", str(log_dir)]
    if dry_run:
        argv.append("--dry-run")
    if engage:
        argv += [ENGAGE_ARG, "all"]
    return ManagedProcess("companion", argv, log_dir / "process")


ENGAGE_ARG = "--engage"


def without_engage(argv: Sequence[str]) -> list[str]:
    """A command line without its ``--engage X`` options (what a service unit restarts)."""
    out: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
        elif arg == ENGAGE_ARG:
            skip = True
        else:
            out.append(arg)
    return out


async def launch(scn: Scenario, out_dir: Path, *, ports: PortScheme, time_scale: float,
                 duration_s: float | None, frozen: bool, airframe: str | None, lead_s: float,
                 figures: bool, quiet: bool = False, companion: bool = False,
                 scenario_source: dict[str, Any] | None = None, adapter: str | None = None,
                 adapters: Mapping[str, str] | None = None, distributed: bool = False,
                 impair: Mapping[str, Sequence[str]] | None = None,
                 ground_start: bool = False, lockstep: bool = False) -> int:
    """Start the fleet (and with ``companion`` one companion guiding it; with
    ``distributed`` a broker, one companion per vehicle and the target publisher instead),
    run until ``duration_s`` mission seconds or Ctrl-C, end every process, write the outputs.
    Adapters and ``airframe`` as ``plan_stubs``; ``impair``: vehicle -> ``sim impair``
    options of a proxy between its stub and the companion; ``ground_start``: the stubs start
    on the ground and the launcher arms and takes them off first (sim.fleet.ground); ``lockstep``:
    on virtual time (sim/fleet/lockstep.py), as fast as the CPU allows, identical every time."""
    if lockstep and (duration_s is None or not (companion or distributed)):
        raise LaunchError("--lockstep needs --duration and --companion or --distributed (every "
                          "process of a lockstep run is the launcher's)")
    plans = widen_for_time_scale(plan_stubs(scn, out_dir, ports, adapter=adapter,
                                            adapters=adapters, airframe=airframe,
                                            mission_s=duration_s),
                                 1.0 if lockstep else time_scale)
    if ground_start:
        from sim.fleet.ground import ground_start_lead_s  # noqa: PLC0415 (only a ground start)

        if not ports.gcs:
            raise LaunchError("--ground-start: the launcher takes off each vehicle over its "
                              "GCS link; drop --no-gcs")
        plans = for_ground_start(plans, scn, duration_s)
        ground_lead_s = ground_start_lead_s(plans, vehicle_altitudes(scn), time_scale)
        lead_s, frozen = max(lead_s, ground_lead_s), False
        if not quiet:
            print(f"ground start: mission time 0 (the target starts moving) is {lead_s:.1f} s "
                  "(wall) from now, after the slowest takeoff and the companion's "
                  "engagement", flush=True)
    run = FleetRun(scn, out_dir, plans,
                   epoch_utc=LOCKSTEP_EPOCH_UTC if lockstep else time.time() + lead_s,
                   time_scale=time_scale, lead_wall_s=lead_s,
                   frozen=frozen, impair={v: list(o) for v, o in (impair or {}).items()},
                   ground_start=ground_start, report=None if quiet else print,
                   lockstep=lockstep)
    if distributed:
        from sim.fleet.distributed import add_distributed  # noqa: PLC0415 (imports this module)

        out_dir.mkdir(parents=True, exist_ok=True)
        add_distributed(run, plans, scenario_source=scenario_source or {},
                        duration_s=duration_s)
    elif companion:
        out_dir.mkdir(parents=True, exist_ok=True)
        cfg_path = out_dir / "companion.yaml"
        # The companion ends its own mission a little after the stubs' last sample is due.
        mapping = companion_config_mapping(
            scn, plans, epoch_utc=run.epoch_utc, time_scale=time_scale,
            duration_s=None if duration_s is None else duration_s + 1.0,
            scenario_source=scenario_source, jitter_scale=run.jitter_scale)
        cfg_path.write_text(yaml.safe_dump(mapping, sort_keys=False), encoding="utf-8")
        run.add_process(companion_process(cfg_path, out_dir / "companion"))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    interrupted = False
    try:
        await run.start()
        if not quiet:
            stubs = [proc for proc in run.processes if proc.name.startswith("stub-")]
            for p, proc in zip(plans, stubs, strict=False):
                gcs = (f", GCS {p.gcs_bind}->{p.gcs_remote}" if p.gcs_bind is not None else "")
                print(f"{p.vehicle}: sysid {p.sysid}, {p.adapter} ({p.autopilot} {p.airframe}), "
                      f"API {p.api_bind}->{p.api_remote}{gcs}, pid {proc.pid}, logs {p.log_dir}",
                      flush=True)
            for p in plans:
                if p.vehicle in run.proxy_ports:
                    print(f"{p.vehicle}: impairment proxy {LOOPBACK}:{run.proxy_ports[p.vehicle]}"
                          f" -> {p.api_remote} ({' '.join(run.impair[p.vehicle])}), counters "
                          f"in {p.log_dir.parent / f'impair-{p.sysid}' / 'stats.json'}",
                          flush=True)
            if ground_start:
                last = max(run.airborne_t_s.values())
                print(f"ground start: the last vehicle was airborne at mission time "
                      f"{last:.1f} s; mission time 0 is epoch {run.epoch_utc:.3f} UTC",
                      flush=True)
            print(f"fleet up: {len(plans)} stubs, epoch {run.epoch_utc:.3f} UTC, "
                  + ("lockstep" if lockstep else f"time scale {time_scale:g}")
                  + ("" if duration_s is None else f", {duration_s:g} mission s"), flush=True)
        until = math.inf if duration_s is None else duration_s
        runner = asyncio.create_task(run.run_until(until))
        waiter = asyncio.create_task(stop.wait())
        done, _ = await asyncio.wait({runner, waiter}, return_when=asyncio.FIRST_COMPLETED)
        interrupted = waiter in done
        runner.cancel()
        waiter.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await runner
        if runner in done and runner.exception() is not None:
            raise runner.exception()  # type: ignore[misc]
    finally:
        await run.stop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    if duration_s is not None or interrupted:
        outputs = run.write_outputs(figures=figures, until_s=duration_s)
        if not quiet:
            print(f"wrote {out_dir}/: trajectory.csv (stubs' ground truth), "
                  "scenario.resolved.json, metrics.json" + (", figures" if figures else ""))
            print("\n".join(summary_lines(outputs.metrics, outputs.failures)))
    return 130 if interrupted and duration_s is not None else 0
