"""The fleet service: one guidance loop for every vehicle, their sessions, watchdogs, logs.

At ``rates.guidance_hz`` (mission time) it runs one FleetGuidance tick for the vehicles with
fresh state, then per vehicle lets the offboard lifecycle decide: fresh guidance is streamed;
stale telemetry sends nothing (so the autopilot's own offboard-loss failsafe acts); a takeover
is never commanded again. Every tick writes one JSONL record per vehicle. Ticks that cannot
keep up are counted as overruns; missed ticks are skipped, never sent in a burst.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import math
import time
from collections.abc import Awaitable, Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from companion import guidance_fast
from companion.adapters.autopilots import (
    FENCE_PARAMS,
    AutopilotProfile,
    ModeResolution,
    resolve_modes,
)
from companion.adapters.course import CourseCommands
from companion.adapters.course_loop import course_loop_from_params
from companion.bus.fleet_bus import FleetBus
from companion.clock import MissionClock, instant_s, monotonic_s, parse_epoch
from companion.config.companion import CompanionConfig
from companion.errors import CompanionError
from companion.estimation.wind import WindSource
from companion.exit_codes import ExitCode
from companion.fleet import preflight
from companion.fleet.fleet_guidance import TickResult, tick_columns, tick_record
from companion.fleet.groups import fleet_groups, group_target_states
from companion.fleet.run_state import (
    AlreadyRunningError,
    RunLock,
    RunState,
)
from companion.fleet.sd_notify import Notifier
from companion.fleet.service_bus import ServiceBus
from companion.fleet.service_restarts import ExistingLogs, ServiceRestarts
from companion.fleet.startup import StartupProgress, start_all
from companion.guidance import ObstacleSet
from companion.logs import FolderInUseError, JsonlLog
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.link import LinkError
from companion.mavlink.shared import SharedLinks
from companion.mavlink.standard_modes import ModeDiscovery
from companion.mavlink.tlog import TlogWriter
from companion.targets import TargetEstimate, TargetState
from companion.tick_log import ABSENT, columns_line
from companion.vehicle.factory import make_session
from companion.vehicle.lifecycle import NOT_COMMANDABLE, Phase
from companion.vehicle.protocol import Session
from companion.vehicle.session import VehicleUnreachableError

log = logging.getLogger("companion")
T = TypeVar("T")

STALL_WALL_S = 0.05
"""A tick this late (wall s) means the process was stalled (see ``_loop``)."""
DRAIN_PASSES = 64
"""Event-loop passes given to queued input after a stall (a datagram per socket each)."""
OVERRUN_EVENT_EVERY_S = 5.0
"""Mission seconds between two ``loop overrun`` events (each counts what came between)."""
ENGAGE_POLL_S = 1.0  # wall seconds between looks for a `companion engage` request

class PreflightRefusedError(CompanionError, RuntimeError):
    pass


@dataclass
class RunStats:
    ticks: int = 0
    overruns: int = 0
    skipped_ticks: int = 0


class FleetService(ServiceRestarts, ServiceBus):
    """Runs the mission for every configured vehicle until stopped or its duration ends."""

    def __init__(self, config: CompanionConfig, *, dry_run: bool = False,
                 log_dir: Path | None = None, source: str = "<config>",
                 clock: MissionClock | None = None,
                 engage: Collection[str] = (),
                 existing_logs: ExistingLogs = "refuse") -> None:
        self.config = config
        self.existing_logs: ExistingLogs = existing_logs
        """An earlier run's files in ``log_dir``: refused, resumed or cleared (_claim_log_dir)."""
        self.engage = frozenset(engage)
        """Vehicles an operator engages at this start (``companion run --engage``)."""
        self.dry_run = dry_run
        self.log_dir = log_dir
        self.source = source
        # Load the compiled guidance before the mission clock starts: "epoch: now" is this
        # instant, and at time scale 10 the second it takes would be 10 mission s without ticks.
        guidance_fast.warm_up()
        self.clock = clock or MissionClock(parse_epoch(config.mission.epoch),
                                           config.mission.time_scale)
        # Target groups (one without ``groups``): each its guidance, target and vehicles.
        self.groups = fleet_groups(config)
        adapters = self.groups.adapters
        self.params = self.groups.params[0]
        self.formulation_note = self.groups.formulation_note
        self.vehicle_params = self.groups.vehicle_params
        self.obstacles = ObstacleSet.compile([o.to_obstacle(config.origin)
                                              for o in config.obstacles])
        self.target = self.groups.targets[0]
        self.stats = RunStats()
        self._overruns_unreported = self._skipped_unreported = 0
        self._next_overrun_event_s = -math.inf
        self.jsonl: JsonlLog | None = None
        self.events: JsonlLog | None = None
        self.tlogs: list[TlogWriter] = []
        self.sessions: list[Session] = []
        # One socket per UDP link several vehicles name (config refuses it for mavsdk).
        shared = config.shared_link_urls()
        self.shared_links = SharedLinks(shared) if shared else None
        for i, (v, adapter) in enumerate(zip(config.vehicles, adapters, strict=True)):
            # (the tlogs are opened with the other logs, once the log folder is ours)
            extra = ({"shared_links": self.shared_links}
                     if v.link_url in shared else {})
            self.sessions.append(make_session(
                v.driver, config=v, index=i, origin=config.origin, clock=self.clock,
                adapter=adapter, offboard=config.offboard,
                watchdogs=config.watchdogs, dry_run=dry_run,
                on_event=self._on_event, **extra))
        self.bus: FleetBus | None = None
        self.notifier = Notifier()  # systemd's READY / WATCHDOG (scripts/companion.service)
        self._tasks: set[asyncio.Task[None]] = set()
        altitudes = [v.altitude_m for v in config.vehicles]
        self.timeouts_s = [config.watchdogs.telemetry_timeout_s] * len(altitudes)
        target_timeout_s = config.watchdogs.target_timeout_s
        if config.bus is not None:
            self.bus = FleetBus(config.bus, config.origin, self.clock,
                                {v.sysid: v.name for v in config.vehicles},
                                self._on_bus_event)
            # Neighbours take the slots after the own vehicles (never commanded).
            altitudes += [0.0] * config.bus.max_neighbours
            self.timeouts_s += [config.bus.neighbour_timeout_s] * config.bus.max_neighbours
            if config.bus.target_from_bus:  # the track is predicted through gaps
                target_timeout_s = max(target_timeout_s, config.bus.target_max_age_s)
        self.guidance = self.groups.guidance(config, self.obstacles, target_timeout_s,
                                             altitudes)
        self._group_names: list[str | None] = (
            [None] * len(self.sessions) if not self.groups.grouped
            else [self.guidance.group_of(i) for i in range(len(self.sessions))])
        self._fence_state: list[str] = ["inside"] * len(self.sessions)
        self.wind = WindSource(config.wind_m_s)
        self._lock: RunLock | None = None
        self._state: RunState | None = None
        self._state_failed = False
        self._engage_polled_s = -math.inf
        self._startup_wall_s: dict[str, dict[str, float]] = {}
        """Per vehicle: wall seconds of its start-up's steps (the "started" event)."""

    # -- the run -----------------------------------------------------------------------------

    async def run(self, stop: asyncio.Event | None = None) -> int:
        stop = stop or asyncio.Event()
        try:
            self._claim_log_dir()
        except AlreadyRunningError as exc:
            log.error("%s", exc)
            return ExitCode.RUNNING
        except FolderInUseError as exc:  # one run, one folder (--resume or --force)
            log.error("%s", exc)
            return ExitCode.USAGE
        except OSError as exc:  # a folder it may not create or write: a deployment error
            log.error("%s: cannot use the log folder: %s", self.log_dir, exc.strerror or exc)
            return ExitCode.USAGE
        self._open_logs()
        self._restore_state()
        try:
            if self.bus is not None:
                await self.bus.start()
            return await self._run(stop)
        finally:
            for s in self.sessions:
                await s.close()
            if self.bus is not None:
                await self.bus.close()
                self._on_bus_event("bus summary", self.bus.stats())
            self._save_state(force=True)
            self._close_logs()
            if self._lock is not None:
                self._lock.release()

    async def _run(self, stop: asyncio.Event) -> int:
        # Until the loop runs, the watchdog is fed by a task: connecting and the pre-flight
        # checks have timeouts of their own.
        keepalive = asyncio.create_task(self._watchdog_until_loop(), name="sd-watchdog")
        try:
            return await self._run_mission(stop, keepalive)
        finally:
            keepalive.cancel()
            self.notifier.stopping()
            self.notifier.close()

    async def _watchdog_until_loop(self) -> None:
        interval = self.notifier.watchdog_interval_s
        if interval is None:
            return
        while True:
            self.notifier.watchdog()
            await asyncio.sleep(interval)

    async def _run_mission(self, stop: asyncio.Event, keepalive: asyncio.Task[None]) -> int:
        try:
            for s in self.sessions:
                await s.open()
        except LinkError as exc:
            log.error("%s", exc)
            return ExitCode.LINK
        code = await self._start_vehicles()
        if code is not None:
            return code
        keepalive.cancel()  # from now on the guidance loop feeds the watchdog
        # What the start-up made (the sessions' state, the parameters) lives for the mission:
        # frozen, as the daemon froze what came before, so that the collector's full passes
        # never walk it (a pass over 200 vehicles' objects is a late tick).
        gc.collect()
        gc.freeze()
        self.notifier.ready()
        if self.formulation_note is not None:
            log.warning("%s", self.formulation_note)
        log.info("mission running", extra={"fields": {
            "vehicles": len(self.sessions), "dry_run": self.dry_run,
            "t_s": round(self.clock.mission_time_s(), 3),
            "guidance_hz": self.config.rates.guidance_hz}})
        await self._loop(stop)
        self.notifier.stopping()  # the end-of-mission action runs under TimeoutStopSec
        if stop.is_set():  # stopped, not finished: a successor picks the vehicles up
            self._save_state(force=True)
            self._state = None
        await asyncio.gather(*(s.end_of_mission(self.config.end_of_mission)
                               for s in self.sessions), return_exceptions=True)
        log.info("mission ended", extra={"fields": {
            "ticks": self.stats.ticks, "overruns": self.stats.overruns,
            "skipped_ticks": self.stats.skipped_ticks}})
        return ExitCode.OK

    async def _start_vehicles(self) -> int | None:
        """Every vehicle's start-up (heartbeat, then ``_set_up``) concurrently, bounded and
        each within its own timeout (companion.fleet.startup); None when all are ready, else
        the exit code: UNREACHABLE when any vehicle did not answer (or ran out of time),
        PREFLIGHT when any refused. Every failed vehicle is logged, not only the first."""
        pre = self.config.preflight

        async def start(s: Session) -> None:
            t0 = monotonic_s()
            await s.wait_connected()
            t1 = monotonic_s()
            await self._set_up(s)
            self._on_event(s, "started", {"connect_wall_s": round(t1 - t0, 3),
                                          "setup_wall_s": round(monotonic_s() - t1, 3),
                                          **self._startup_wall_s.get(s.name, {})})

        progress = StartupProgress(len(self.sessions), enabled=len(self.sessions) > 1)
        failures = await start_all(
            self.sessions, lambda s: s.name, start, concurrency=pre.concurrency,
            timeout_s=self.clock.wall_duration_s(pre.vehicle_timeout_s), progress=progress)
        if len(self.sessions) > 1:
            log.info("vehicles started", extra={"fields": {
                "vehicles": len(self.sessions), "failed": len(failures),
                "concurrency": pre.concurrency, "wall_s": round(progress.elapsed_s(), 3)}})
        unreachable = False
        for failure in failures:
            exc = failure.error
            if isinstance(exc, TimeoutError):
                unreachable = True
                log.error("%s: start-up took longer than preflight.vehicle_timeout_s "
                          "(%g s): failed", failure.name, pre.vehicle_timeout_s)
            elif isinstance(exc, VehicleUnreachableError | PreflightRefusedError):
                unreachable = unreachable or isinstance(exc, VehicleUnreachableError)
                log.error("%s", exc)
            else:
                raise exc
        if not failures:
            return None
        return ExitCode.UNREACHABLE if unreachable else ExitCode.PREFLIGHT

    def _log_fence(self, result: TickResult) -> None:
        """A geofence event per vehicle when its state changes (not every tick)."""
        fence = result.fence
        assert fence is not None
        for i, s in enumerate(self.sessions):
            if not result.fresh[i]:
                continue
            state = next((name for name, flags in (
                ("outside", fence.outside), ("alt_outside", fence.alt_outside),
                ("clamped", fence.clamped), ("alt_clamped", fence.alt_clamped))
                if bool(flags[i])), "inside")
            if state != self._fence_state[i]:
                self._fence_state[i] = state
                self._on_event(s, "geofence", {
                    "state": state, "distance_m": round(float(fence.distance_m[i]), 1),
                    "alt_m": round(float(result.altitudes_m[i]), 1)})

    def _target_estimates(self, t_s: float) -> list[TargetEstimate]:
        """One target per group: each group's scripted target (or the bus's track)."""
        if not self.groups.grouped:
            return [self._target_estimate(t_s)]
        return [TargetEstimate(state, t_s)
                for state in group_target_states(self.groups.targets, t_s)]

    def _target_estimate(self, t_s: float) -> TargetEstimate:
        """The scripted target, or the bus's track (a never-seen track counts as stale from
        mission time -inf, so the fleet loiters where it is until the first detection)."""
        bus = self.bus
        if bus is not None and bus.config.target_from_bus:
            est = bus.tracker.guidance_estimate()
            if est is not None:
                return est
            return TargetEstimate(TargetState(0.0, 0.0, 0.0, 0.0), -math.inf)
        assert self.target is not None
        return TargetEstimate(self.target.state_at(t_s), t_s)

    async def _set_up(self, s: Session) -> None:
        rates = {**self.config.rates.telemetry_hz, **s.adapter.message_rates_hz}
        if not rates.get("EXTENDED_SYS_STATE", 0.0) > 0.0:
            rates["EXTENDED_SYS_STATE"] = 1.0  # the landed state decides engagement
        times = self._startup_wall_s.setdefault(s.name, {})

        def names_of(prof: AutopilotProfile) -> list[str]:
            return list(dict.fromkeys([*prof.preflight_params,
                                       *FENCE_PARAMS.get(prof.family, ())]))

        async def timed(key: str, step: Awaitable[T]) -> T:
            t0 = monotonic_s()
            try:
                return await step
            finally:
                times[key] = round(monotonic_s() - t0, 3)

        async def identified() -> tuple[FirmwareVersion | str | None, ModeDiscovery | None,
                                        ModeResolution]:
            # The release and the vehicle's own mode words first: the control mode the
            # lifecycle asks for and the loss modes it classifies are the vehicle's.
            firmware, discovery = await s.identify()
            resolution = resolve_modes(
                s.adapter.profile, discovery,
                firmware if isinstance(firmware, FirmwareVersion) else None)
            s.use_modes(resolution)
            return firmware, discovery, resolution

        # Rates (SET_MESSAGE_INTERVAL), identification (REQUEST_MESSAGE) and the parameter
        # reads are independent exchanges (an ACK names its command id; the command client
        # serializes each id): all three at once, not one after another.
        asked = names_of(s.adapter.profile)
        try:
            async with asyncio.TaskGroup() as group:
                rates_task = group.create_task(timed("rates_wall_s", s.request_rates(rates)))
                ident_task = group.create_task(timed("identify_wall_s", identified()))
                params_task = group.create_task(timed("params_wall_s", s.read_params(asked)))
        except ExceptionGroup as failed:  # (the first step's error, as one after another)
            raise failed.exceptions[0] from None
        results = rates_task.result()
        if results:
            self._on_event(s, "message rates requested", {"results": results})
        firmware, discovery, resolution = ident_task.result()
        params = params_task.result()
        more = [n for n in names_of(s.adapter.profile) if n not in asked]  # the resolved
        if more:                                                             # profile's own
            params.update(await s.read_params(more))
        legacy = s.adapter.profile.fallback_params(params)  # older firmware's names
        if legacy:
            params.update(await s.read_params(legacy))
        s.apply_preflight(params)
        report = preflight.check(s.adapter, params, self.vehicle_params[self.sessions.index(s)],
                                 autopilot=s.telemetry.autopilot,
                                 vehicle_type=s.telemetry.vehicle_type,
                                 guidance_hz=self.config.rates.guidance_hz,
                                 firmware=firmware, modes=resolution,
                                 # a MAVSDK session flies no command path
                                 unsupported=getattr(s, "unsupported_channels", ()),
                                 accept_flyaway_risk=self.config.preflight.accept_flyaway_risk)
        for warning in report.warnings:
            log.warning("preflight: %s: %s", s.name, warning)
        s.adapter.airspeed_limits = report.airspeed_limits
        if isinstance(s.adapter, CourseCommands):  # its lead: the autopilot's course loop
            s.adapter.course_loop = course_loop_from_params(s.adapter.profile.family, params)
        limits = report.airspeed_limits
        prof = s.adapter.profile
        self._on_event(s, "preflight", {
            "adapter": s.adapter.name, "params": params,
            "firmware": None if firmware is None else str(firmware),
            "mode_source": resolution.source,
            "modes": None if discovery is None else discovery.summary(),
            "control_mode": list(prof.mode_word(prof.control_mode)),
            "hold_mode": list(prof.mode_word(prof.hold_mode)),
            "problems": report.fatal + report.problems, "warnings": report.warnings,
            "airspeed_params": report.airspeed_params,
            "airspeed_commands_m_s": [limits.min_m_s, limits.max_m_s]})
        if report.fatal:
            raise PreflightRefusedError(f"{s.name}: preflight refused: "
                                        f"{'; '.join(report.fatal)}")
        if report.problems and self.config.preflight.on_mismatch == "refuse":
            raise PreflightRefusedError(f"{s.name}: preflight refused: "
                                        f"{'; '.join(report.problems)}")

    async def _loop(self, stop: asyncio.Event) -> None:
        period = 1.0 / self.config.rates.guidance_hz
        duration = self.config.mission.duration_s
        t_next = self.clock.mission_time_s()
        while not stop.is_set():
            if duration is not None and t_next > duration:
                break
            await self._sleep_until(t_next, stop)
            if stop.is_set():
                break
            if self.clock.wall_delay_s(t_next) == 0.0 and (
                    self.clock.mission_time_s() - t_next) / self.clock.time_scale > STALL_WALL_S:
                # This process was not scheduled for a while: read what arrived meanwhile
                # (asyncio reads one datagram per socket and loop pass) before judging the
                # data's age, or a stall of ours would look like stale telemetry.
                for _ in range(DRAIN_PASSES):
                    await asyncio.sleep(0)
            started = monotonic_s()
            cpu_started = time.process_time()
            # The tick is stamped with when it runs, not when it was due: a late tick judges
            # the data's age now, so a record stamped earlier would show a decision made on
            # data that had not arrived by its stamp.
            self._tick(self.clock.mission_time_s())
            self.stats.ticks += 1
            self.notifier.watchdog()  # a stalled loop stops these: systemd restarts us
            elapsed_mission = (monotonic_s() - started) * self.clock.time_scale
            overran = elapsed_mission > period
            if overran:
                self.stats.overruns += 1
                cpu_mission = (time.process_time() - cpu_started) * self.clock.time_scale
                log.warning("loop overrun", extra={"fields": {
                    "t_s": round(t_next, 3), "took_s": round(elapsed_mission, 4),
                    "cpu_s": round(cpu_mission, 4)}})
            t_next += period
            now = self.clock.mission_time_s()
            skipped = 0
            if now > t_next + period:  # fell behind: skip, never burst
                skipped = int((now - t_next) / period)
                self.stats.skipped_ticks += skipped
                t_next += skipped * period
            if overran or skipped:
                self._overrun_event(now, elapsed_mission, skipped)

    def _overrun_event(self, t_s: float, took_s: float, skipped: int) -> None:
        """A ``loop overrun`` event in events.jsonl: at most one per OVERRUN_EVENT_EVERY_S
        (mission), with the overruns and skipped ticks since the last one, so that a machine
        that cannot keep up is on record without an event per tick."""
        self._overruns_unreported += 1
        self._skipped_unreported += skipped
        if t_s < self._next_overrun_event_s:
            return
        self._next_overrun_event_s = t_s + OVERRUN_EVENT_EVERY_S
        if self.events is not None:
            self.events.write({
                "t_s": round(t_s, 3), "vehicle": None, "event": "loop overrun",
                "took_s": round(took_s, 4), "overruns": self._overruns_unreported,
                "skipped_ticks": self._skipped_unreported,
                "overruns_total": self.stats.overruns,
                "skipped_total": self.stats.skipped_ticks})
        self._overruns_unreported = self._skipped_unreported = 0

    async def _sleep_until(self, t_s: float, stop: asyncio.Event) -> None:
        # A plain sleep, not wait_for(stop.wait()): each layer of futures is another pass of
        # the event loop before the tick runs, and every pass first reads a datagram from
        # each ready socket (200 vehicles: several ms of late tick each). The loop checks
        # ``stop`` after the sleep, at most a period later.
        delay = self.clock.wall_delay_s(t_s)
        if delay > 0 and not stop.is_set():
            await asyncio.sleep(delay)

    def _log_tick(self, t_s: float, wall: float, result: TickResult, commandable: list[bool],
                  logged: list[tuple[Any, str, list[int], bool, str | None]]) -> None:
        """The tick's line of ``ticks.jsonl`` (format 2, ``companion.tick_log``: columns built
        from the tick's arrays, no dict per vehicle), or format 1's record per vehicle."""
        assert self.jsonl is not None
        bus = self.bus
        wind = self.wind.record()
        track = (bus.tracker.record(t_s) if bus is not None and bus.config.target_from_bus
                 else None)
        n = len(logged)
        if self.config.logging.tick_format == 1:
            for i, (s, (sent, phase, mode, armed, blocked)) in enumerate(
                    zip(self.sessions, logged, strict=True)):
                record = tick_record(result, i, s.name)
                record.update({
                    "t_s": round(t_s, 4), "wall_s": wall, "sysid": s.config.sysid,
                    "setpoint": sent, "lifecycle": phase, "mode": mode, "armed": armed,
                    "commandable": commandable[i], "blocked": blocked,
                    "watchdog": {"telemetry_stale": not result.fresh[i],
                                 "target_stale": result.target_stale_of(i)},
                    "wind": wind})
                if self._group_names[i] is not None:
                    record["group"] = self._group_names[i]
                if track is not None:
                    record["track"] = track
                self.jsonl.write(record)
            return
        columns, none = tick_columns(result, n)
        columns |= {
            "sysid": [s.config.sysid for s in self.sessions],
            "setpoint": [row[0] for row in logged], "lifecycle": [row[1] for row in logged],
            "mode": [row[2] for row in logged], "armed": [row[3] for row in logged],
            "commandable": commandable[:n], "blocked": [row[4] for row in logged],
            "watchdog.telemetry_stale": [not fresh for fresh in result.fresh[:n]],
            "watchdog.target_stale": [result.target_stale_of(i) for i in range(n)]}
        if any(g is not None for g in self._group_names):
            columns["group"] = [ABSENT if g is None else g for g in self._group_names]
        shared = {"t_s": round(t_s, 4), "wall_s": wall, "wind": wind}
        if track is not None:
            shared["track"] = track
        self.jsonl.write(columns_line([s.name for s in self.sessions], columns, none, shared))

    def _tick(self, t_s: float) -> None:
        for s in self.sessions:
            s.poll_input()  # modes queued by a link's own thread, before positions are used
        now, wall = instant_s()  # logged so that a replay can use the same "now" as this tick
        bus = self.bus
        if bus is not None:
            self._apply_bus(bus)
        if now - self._engage_polled_s >= ENGAGE_POLL_S:
            self._engage_polled_s = now
            self._take_engage_request()
        targets = self._target_estimates(t_s)
        # (a vehicle kept from engaging, on the ground say, holds no slot in the spacing)
        commandable = [s.lifecycle.phase not in NOT_COMMANDABLE and s.lifecycle.blocked is None
                       and s.lifecycle.engaged for s in self.sessions]
        telemetry = [s.telemetry for s in self.sessions]
        wind = self.wind.update(telemetry)
        if bus is not None:
            telemetry = telemetry + bus.neighbours.telemetry()
            commandable = commandable + bus.neighbours.commandable()
        result = self.guidance.tick(t_s, now, self.clock.time_scale, telemetry, targets,
                                    commandable, wind, self.timeouts_s)
        if bus is not None:
            bus.publish_states(t_s, [self._bus_state(bus, result, i, s, t_s)
                                     for i, s in enumerate(self.sessions)])
        if result.fence is not None:
            self._log_fence(result)
        logged: list[tuple[Any, str, list[int], bool, str | None]] = []
        for i, s in enumerate(self.sessions):
            setpoint = result.setpoints[i]
            # A dry run sends nothing: it logs what it would send were the vehicle airborne.
            blocker = (None if self.dry_run
                       else s.telemetry.engage_blocker(monotonic_s(), self.clock.time_scale))
            blocked = None if blocker is None else blocker.reason
            decision = s.lifecycle.decide(t_s, setpoint is not None, blocked,
                                          blocker is not None and blocker.final)
            if (blocked == "disarmed" and s.lifecycle.phase == Phase.READY
                    and s.lifecycle.engaged):
                s.request_arm()  # a stub frozen in the air (never one on the ground)
            if decision.event is not None:
                self._on_event(s, decision.event, {})
            sent: Any = None
            sending = decision.send_setpoint and setpoint is not None
            if sending and setpoint is not None:
                sent = s.send_setpoint(setpoint)
            s.on_tick(t_s, sending)
            if decision.request_offboard:
                s.request_offboard()
            if self.jsonl is not None:  # (as it is now: the phase after this tick's decision)
                logged.append((sent, s.lifecycle.phase.value, list(s.mode_word),
                               s.telemetry.armed, s.lifecycle.blocked))
        if self.jsonl is not None and logged:
            self._log_tick(t_s, wall, result, commandable, logged)
        self._save_state()
