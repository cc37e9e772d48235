"""``FleetRun``: the processes of one run, sharing a mission epoch and time scale.

It checks the whole plan before it starts anything, gives every process the same mission epoch
(UTC) and time scale, keeps each stub's logs in DIR/stub-<sysid>/, ends every process it
started by its pid, and writes the merged DIR/trajectory.csv (target columns from the
scenario's true target), scenario.resolved.json and metrics.json. More processes (companions, a
broker, a target publisher) join a run through ``FleetRun.add_process``."""

from __future__ import annotations

import asyncio
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.analysis.outputs import RunOutputs, write_run_outputs
from companion.analysis.trajectory import Trajectory
from companion.exit_codes import ExitCode
from sim.fleet.companion_config import as_restarted
from sim.fleet.errors import LaunchError
from sim.fleet.ground_start import vehicle_altitudes
from sim.fleet.lockstep import STEP_MISSION_S, Authority
from sim.fleet.plans import (
    HOST_DIR,
    StubPlan,
    check_plans,
    host_entry,
    links_shared,
    stub_argv,
)
from sim.fleet.processes import ManagedProcess, ProcessFailedError
from sim.net import LOOPBACK
from sim.world.scenario import Scenario

if TYPE_CHECKING:
    from sim.fleet.broker import Mosquitto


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
    late_start_wall_s: dict[str, float] = field(default_factory=dict)
    """Real time: stubs whose ready line came after mission time 0, and by how many wall
    seconds (their ground truth starts that late); empty when the lead was long enough."""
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
    broker: Mosquitto | None = None
    """A distributed run's broker (``sim.fleet.runs.distributed_fleet`` sets it)."""
    host_stubs: bool = False
    """Every stub in one ``sim stub --vehicles`` process (DIR/stub-host/), each vehicle with
    the options, ports and log folder its own process would have had."""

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
        if links_shared(self.plans) and (not self.host_stubs or self.impair
                                         or self.ground_start):
            raise LaunchError("--shared-link: every vehicle on one socket needs --host-stubs "
                              "(one process holds it), and takes no --impair (a proxy is one "
                              "vehicle's link) and no --ground-start")
        proxies = [self._proxy_process(p) for p in self.plans if p.vehicle in self.impair]
        self.processes[:0] = proxies
        try:
            for proc in proxies:
                await self._start(proc)
            for plan, proc in zip([p for p in self.plans if p.vehicle in self.impair], proxies,
                                  strict=True):
                self.proxy_ports[plan.vehicle] = _listen_port(
                    await proc.wait_ready(ready_timeout_s))
            stubs = ([self._host_process()] if self.host_stubs else
                     [ManagedProcess(f"stub-{p.sysid} ({p.vehicle})", self.stub_argv(p),
                                     p.log_dir, ready_prefix="READY") for p in self.plans])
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
        if self.authority is None and not self.ground_start:
            self._note_late_stubs(stubs)

    def _note_late_stubs(self, stubs: list[ManagedProcess]) -> None:
        """A real-time run's epoch is fixed before its processes start: a stub that came up
        after it has no ground truth for the mission time it missed. Said on stderr (and kept
        in scenario.resolved.json), since a run on a loaded machine may need a longer lead."""
        for plan, proc in zip(self.plans, stubs * len(self.plans) if self.host_stubs
                              else stubs, strict=False):
            if proc.ready_utc is not None and proc.ready_utc > self.epoch_utc:
                late_s = proc.ready_utc - self.epoch_utc
                self.late_start_wall_s[plan.vehicle] = round(late_s, 3)
                print(f"launcher: warning: {proc.name} was up {late_s:.2f} s (wall) after "
                      f"mission time 0, so its ground truth starts at mission time "
                      f"{late_s * self.time_scale:.1f} s; give the fleet a longer --lead",
                      file=sys.stderr, flush=True)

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
            if rc != ExitCode.OK:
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

    def _host_process(self) -> ManagedProcess:
        """``sim stub --vehicles``: every stub's own command line as an entry of the host's
        vehicles.json (so sysids, ports, parameters, start states and truth files are the
        single stubs'); the host is one lockstep participant, as a single stub is."""
        folder = self.out_dir / HOST_DIR
        folder.mkdir(parents=True, exist_ok=True)
        entries = [host_entry(self.stub_argv(p)[3:]) for p in self.plans]  # (after -m sim.stub)
        path = folder / "vehicles.json"
        path.write_text(json.dumps(entries, indent=1) + "\n", encoding="utf-8")
        shared = ["--shared-link"] if links_shared(self.plans) else []
        return ManagedProcess(f"{HOST_DIR} ({len(self.plans)} vehicles)",
                              [sys.executable, "-m", "sim.stub", "--vehicles", str(path),
                               *shared],
                              folder, ready_prefix="HOST READY")

    def _refuse_in_host(self, name_prefix: str, what: str) -> None:
        """A fault on one stub of a host would take the others with it: refused."""
        if self.host_stubs and name_prefix.startswith("stub-"):
            raise LaunchError(f"--host-stubs: cannot {what} {name_prefix} alone: every stub "
                              "runs in one host process (drop --host-stubs for faults on one "
                              "stub)")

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
        self._refuse_in_host(name_prefix, "end")
        proc = self.process(name_prefix)
        self.ended_on_purpose.add(proc.name)
        if self.authority is not None:
            self.authority.leave(proc.name, mute=True)  # (silent from this step: lockstep.md)
        await proc.stop()

    async def kill_process(self, name_prefix: str) -> None:
        """A crash of one process (SIGKILL by pid: no clean shutdown); the run goes on
        without it."""
        self._refuse_in_host(name_prefix, "kill")
        proc = self.process(name_prefix)
        self.ended_on_purpose.add(proc.name)
        if self.authority is not None:
            self.authority.leave(proc.name, mute=True)  # (a crash sends nothing after it)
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
        without its ``--engage`` and with ``--resume``, as systemd's unit restarts it;
        ``while_down`` runs before the start)
        and wait until it is up. The new process logs to <its log folder>-restart-<k>; a
        stub's summary.json is kept as summary-<k>.json first (its truth.csv goes on)."""
        self._refuse_in_host(name_prefix, "restart")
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
            argv = as_restarted(proc.argv)  # (--resume: the same log folder, carried on)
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

    def _dead(self) -> list[ManagedProcess]:
        """The children that ended without the run ending them."""
        return [p for p in self.processes if p.proc is not None and not p.running
                and p.name not in self.ended_on_purpose]

    async def run_until(self, mission_time_s: float) -> None:
        """Run until ``mission_time_s``; a child that dies on its own ends it with a
        ProcessFailedError naming each dead child, its exit code and its err.log's last lines."""
        if self.authority is not None:
            try:
                await self.authority.run_until(mission_time_s)
            except ProcessFailedError as exc:
                dead = self._dead()
                if not dead:
                    raise
                raise type(exc)("\n".join([str(exc), *(p.died() for p in dead)])) from None
            return
        while (left := mission_time_s - self.mission_time_s()) > 0:
            failed = self._dead()
            if failed:
                raise ProcessFailedError("\n".join(p.died() for p in failed))
            await asyncio.sleep(min(left / self.time_scale, 0.5))

    def merged_trajectory(self, until_s: float | None = None) -> Trajectory:
        """The stubs' ground truth merged (up to ``until_s`` mission seconds: the stubs end one
        after another), target columns from the scenario's true target."""
        parts = [Trajectory.read_csv(p.log_dir / "truth.csv") for p in self.plans
                 if (p.log_dir / "truth.csv").exists()]
        merged = Trajectory.concat(parts)
        if until_s is not None:
            merged = merged.take(merged.t_s <= until_s + 1e-9)
        # Each vehicle's target is its group's (the scenario's only one without groups).
        motion = {self.scenario.vehicles[i].name: g.target
                  for g, _ in self.scenario.group_scenarios() for i in g.indices}
        target = [motion.get(str(v), self.scenario.target).state_at(float(t))
                  for t, v in zip(merged.t_s, merged.vehicle, strict=True)]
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
            "late_start_wall_s": dict(self.late_start_wall_s),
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
