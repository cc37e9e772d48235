"""The launch of ``sim fleet``: plan the stubs, add the companion (or the distributed
processes), start everything, say what runs where, run until the duration or Ctrl-C, end every
process and write the outputs."""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from companion.analysis.outputs import summary_lines
from companion.exit_codes import ExitCode
from companion.logs import out_folder_problem
from sim.fleet.companion_config import (
    check_companion_config,
    companion_config_mapping,
    companion_process,
    preset_switch,
)
from sim.fleet.distributed import add_distributed, check_distributed
from sim.fleet.errors import LaunchError
from sim.fleet.ground_start import for_ground_start, vehicle_altitudes
from sim.fleet.lockstep import LOCKSTEP_EPOCH_UTC
from sim.fleet.plans import (
    HOST_DIR,
    PortScheme,
    StubPlan,
    check_plans,
    plan_stubs,
    share_links,
    widen_for_time_scale,
)
from sim.fleet.report import Progress, end_lines
from sim.fleet.run import FleetRun
from sim.net import LOOPBACK
from sim.stub.config import JSBSIM
from sim.stub.jsbsim_airframe import DEFAULT_MODEL
from sim.world.scenario import Scenario


def plan_launch(scn: Scenario, out_dir: Path, *, ports: PortScheme, time_scale: float,
                duration_s: float | None, airframe: str | None, lead_s: float = 3.0,
                companion: bool = False, scenario_source: dict[str, Any] | None = None,
                adapter: str | None = None, adapters: Mapping[str, str] | None = None,
                distributed: bool = False, ground_start: bool = False,
                lockstep: bool = False, shared_link: bool = False,
                host_stubs: bool = False, impair: bool = False,
                jsbsim_model: str = DEFAULT_MODEL) -> list[StubPlan]:
    """Everything about a launch that can be known before a process starts, checked whole:
    the numbers (time scale, duration, lead), the stub plans (adapters, airframes, the stubs'
    parameters, sysids, ports, the companion's ports), and the companion config(s) the run
    will write, validated by the companion's own loader. Writes nothing, starts nothing; a
    LaunchError (one problem a line) when the run could not start or the companion would
    refuse its config. Returns the stub plans (``launch`` widens them for a ground start)."""
    problems = []
    if not (math.isfinite(time_scale) and time_scale > 0):
        problems.append(f"--time-scale {time_scale:g}: must be a finite number > 0 (mission "
                        "seconds per wall second)")
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        problems.append(f"--duration {duration_s:g}: must be a finite number > 0 (mission "
                        "seconds)")
    if not (math.isfinite(lead_s) and lead_s >= 0):
        problems.append(f"--lead {lead_s:g}: must be a finite number >= 0 (wall seconds)")
    if problems:
        raise LaunchError("\n".join(problems))
    if lockstep and (duration_s is None or not (companion or distributed)):
        raise LaunchError("--lockstep needs --duration and --companion or --distributed (every "
                          "process of a lockstep run is the launcher's)")
    if shared_link and (not host_stubs or distributed or ground_start or impair):
        raise LaunchError("--shared-link: every vehicle on one socket needs --host-stubs (one "
                          "process holds it), and takes no --distributed (one companion per "
                          "vehicle binds its own link), --ground-start or --impair")
    if ground_start and airframe == JSBSIM:
        raise LaunchError("--ground-start: a JSBSim aircraft starts in the air (no runway "
                          "take-off is modelled); drop --ground-start or --airframe jsbsim")
    if ground_start and not ports.gcs:
        raise LaunchError("--ground-start: the launcher takes off each vehicle over its "
                          "GCS link; drop --no-gcs")
    plans = widen_for_time_scale(plan_stubs(scn, out_dir, ports, adapter=adapter,
                                            adapters=adapters, airframe=airframe,
                                            mission_s=duration_s, jsbsim_model=jsbsim_model),
                                 1.0 if lockstep else time_scale)
    if ground_start:
        plans = for_ground_start(plans, scn, duration_s)
    if shared_link:
        plans = share_links(plans)
    check_plans(plans, companion_binds=companion or distributed)
    if companion or distributed:
        jitter_scale = 1.0 if lockstep else time_scale
        mapping = companion_config_mapping(
            scn, plans, epoch_utc=LOCKSTEP_EPOCH_UTC if lockstep else time.time() + lead_s,
            time_scale=time_scale, duration_s=None if duration_s is None else duration_s + 1.0,
            scenario_source=scenario_source, jitter_scale=jitter_scale)
        if distributed:
            check_distributed(mapping, plans, out_dir, jitter_scale=jitter_scale)
        else:
            check_companion_config(mapping, str(out_dir / "companion.yaml"))
    return plans


async def launch(scn: Scenario, out_dir: Path, *, ports: PortScheme, time_scale: float,
                 duration_s: float | None, frozen: bool, airframe: str | None, lead_s: float,
                 figures: bool, quiet: bool = False, companion: bool = False,
                 scenario_source: dict[str, Any] | None = None, adapter: str | None = None,
                 adapters: Mapping[str, str] | None = None, distributed: bool = False,
                 impair: Mapping[str, Sequence[str]] | None = None,
                 ground_start: bool = False, lockstep: bool = False,
                 force: bool = False, host_stubs: bool = False,
                 shared_link: bool = False, jsbsim_model: str = DEFAULT_MODEL) -> int:
    """Start the fleet (and with ``companion`` one companion guiding it; with
    ``distributed`` a broker, one companion per vehicle and the target publisher instead),
    run until ``duration_s`` mission seconds or Ctrl-C, end every process, write the outputs.
    Adapters and ``airframe`` as ``plan_stubs``; ``impair``: vehicle -> ``sim impair``
    options of a proxy between its stub and the companion; ``ground_start``: the stubs start
    on the ground and the launcher arms and takes them off first (sim.fleet.ground); ``lockstep``:
    on virtual time (sim/fleet/lockstep.py), as fast as the CPU allows, identical every time;
    ``host_stubs``: every stub in one ``sim stub --vehicles`` process (``FleetRun.host_stubs``);
    ``shared_link``: with it, every vehicle on one socket of the host and one companion link.
    The whole plan is checked first (``plan_launch``): a LaunchError before any process.
    Then ``out_dir`` must be new or empty (``force``: cleared), so that ``--force`` never
    clears a folder for a run that cannot start: a LaunchError too."""
    plans = plan_launch(scn, out_dir, ports=ports, time_scale=time_scale,
                        duration_s=duration_s, airframe=airframe, lead_s=lead_s,
                        companion=companion, scenario_source=scenario_source,
                        adapter=adapter, adapters=adapters, distributed=distributed,
                        ground_start=ground_start, lockstep=lockstep,
                        shared_link=shared_link, host_stubs=host_stubs, impair=bool(impair),
                        jsbsim_model=jsbsim_model)
    if (problem := out_folder_problem(out_dir, force=force)) is not None:
        raise LaunchError(problem)
    if companion or distributed:
        # The companions load the compiled guidance from numba's cache at start; on a fresh
        # install the first load compiles it (about a minute), which would outlast the lead
        # and a lockstep run's stall limit. Compile it here, before any clock starts.
        from companion import guidance_fast  # noqa: PLC0415 (numba only with a companion)

        t0 = time.monotonic()
        guidance_fast.warm_up()
        if not quiet and time.monotonic() - t0 > 5.0:
            print(f"compiled the guidance kernels (first run after an install or a change): "
                  f"{time.monotonic() - t0:.0f} s", flush=True)
    if ground_start:
        from sim.fleet.ground import ground_start_lead_s  # noqa: PLC0415 (only a ground start)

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
                   lockstep=lockstep, host_stubs=host_stubs)
    if (companion or distributed) and not quiet and (note := preset_switch(scenario_source)):
        print(note, flush=True)
    if distributed:
        add_distributed(run, plans, scenario_source=scenario_source or {},
                        duration_s=duration_s)
    elif companion:
        cfg_path = out_dir / "companion.yaml"
        # The companion ends its own mission a little after the stubs' last sample is due.
        mapping = companion_config_mapping(
            scn, plans, epoch_utc=run.epoch_utc, time_scale=time_scale,
            duration_s=None if duration_s is None else duration_s + 1.0,
            scenario_source=scenario_source, jitter_scale=run.jitter_scale)
        check_companion_config(mapping, str(cfg_path))
        cfg_path.write_text(yaml.safe_dump(mapping, sort_keys=False), encoding="utf-8")
        run.add_process(companion_process(cfg_path, out_dir / "companion"))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    interrupted = False
    progress = None if quiet else Progress(run, duration_s)
    try:
        await run.start()
        if not quiet:
            stubs = [proc for proc in run.processes if proc.name.startswith("stub-")]
            if host_stubs:  # (one process for all)
                stubs *= len(plans)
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
            print(f"fleet up: {len(plans)} stubs"
                  + (f" in one host process (logs in {out_dir / HOST_DIR})" if host_stubs
                     else "") + f", epoch {run.epoch_utc:.3f} UTC, "
                  + ("lockstep" if lockstep else f"time scale {time_scale:g}")
                  + ("" if duration_s is None else f", {duration_s:g} mission s"), flush=True)
        until = math.inf if duration_s is None else duration_s
        if progress is not None:
            progress.start()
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
        if progress is not None:
            await progress.stop()
        await run.stop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    if duration_s is not None or interrupted:
        outputs = run.write_outputs(figures=figures, until_s=duration_s)
        if not quiet:
            print(f"wrote {out_dir}/: trajectory.csv (stubs' ground truth), "
                  "scenario.resolved.json, metrics.json" + (", figures" if figures else ""))
            print("\n".join(summary_lines(outputs.metrics)))
            print("\n".join(end_lines(run, out_dir, figures=figures)))
    return ExitCode.INTERRUPTED if interrupted and duration_s is not None else ExitCode.OK
