"""Running the fleet service as a process: signals, stderr logging, exit codes."""

from __future__ import annotations

import asyncio
import gc
import logging
import signal
from collections.abc import Sequence
from pathlib import Path

from companion import lockstep
from companion.config.companion import CompanionConfig
from companion.exit_codes import ExitCode
from companion.fleet.service import FleetService
from companion.fleet.service_restarts import ExistingLogs
from companion.logs import setup_stderr_logging

log = logging.getLogger("companion")


async def _main(service: FleetService) -> int:
    # Everything allocated so far (modules, the MAVLink dialect's classes) lives for the whole
    # run: freezing it keeps the collector's full passes short, so they never stall the loop.
    gc.collect()
    gc.freeze()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        return await service.run(stop)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
            # The service has stopped: a stop asked for from here on (a launcher's or
            # systemd's SIGTERM racing the mission's own end) is already done, and must not
            # kill the last flushes of the logs.
            signal.signal(sig, signal.SIG_IGN)


def run_daemon(config: CompanionConfig, *, source: str, dry_run: bool, log_dir: Path | None,
               engage: Sequence[str] = (), existing_logs: ExistingLogs = "refuse") -> int:
    """``companion run``; ``existing_logs``: what to do with an earlier run's files in
    ``log_dir`` (refuse, ``--resume`` or ``--force``: companion.fleet.service_restarts)."""
    setup_stderr_logging(config.logging.level)
    try:
        service = FleetService(config, dry_run=dry_run, log_dir=log_dir, source=source,
                               engage=engage, existing_logs=existing_logs)
    except ValueError as exc:  # a setting that fails only when used (bus.password_file)
        log.error("%s: %s", source, exc)
        return ExitCode.USAGE  # not restarted by systemd (RestartPreventExitStatus)
    try:
        return lockstep.run(_main(service))
    except Exception:
        log.exception("companion failed")
        return ExitCode.FAILED
