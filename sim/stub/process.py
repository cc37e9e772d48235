"""The stub process: one ``StubServer`` on the (lockstep-aware) asyncio loop until SIGINT or
SIGTERM, shut down cleanly even after a bug in its loop; exit code 3 when it cannot bind."""

from __future__ import annotations

import asyncio
import signal
import sys
import traceback
from collections.abc import Callable, Coroutine, Sequence
from typing import Any

from companion import lockstep
from companion.exit_codes import ExitCode
from sim.stub.config import StubConfig
from sim.stub.server import StubServer


async def _until_signal(run: Callable[[asyncio.Event], Coroutine[Any, Any, None]],
                        ready: Sequence[str]) -> int:
    """Print the ready lines, run ``run(stop)`` until it ends or SIGINT/SIGTERM sets
    ``stop``; a bug in the loop still ends cleanly, with exit code FAILED."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    for line in ready:
        print(line, flush=True)
    runner = asyncio.create_task(run(stop))
    stop_wait = asyncio.create_task(stop.wait())
    await asyncio.wait({runner, stop_wait}, return_when=asyncio.FIRST_COMPLETED)
    stop.set()
    runner.cancel()
    try:
        await runner
    except asyncio.CancelledError:
        pass
    except Exception:  # a bug in the loop: still shut down cleanly, but say so
        traceback.print_exc()
        return ExitCode.FAILED
    return ExitCode.OK


async def _main(config: StubConfig) -> int:
    server = StubServer(config)
    try:
        await server.open()
    except OSError as exc:
        print(f"sim stub: cannot bind: {exc}", file=sys.stderr)
        return ExitCode.LINK
    try:
        return await _until_signal(server.run, [server.ready_line()])
    finally:
        server.close()


async def _main_host(configs: list[StubConfig], shared: bool) -> int:
    from sim.stub.host import StubHost  # noqa: PLC0415

    host = StubHost(configs, shared=shared)
    try:
        await host.open()
    except OSError as exc:
        print(f"sim stub: cannot bind: {exc}", file=sys.stderr)
        host.close()
        return ExitCode.LINK
    try:
        return await _until_signal(host.run, [*host.ready_lines(),
                                              f"HOST READY {len(configs)}"])
    finally:
        host.close()


def serve_host(configs: list[StubConfig], shared: bool = False) -> int:
    """Run N stubs in this process until SIGINT/SIGTERM (``sim.stub.host``)."""
    try:
        return lockstep.run(_main_host(configs, shared))
    except KeyboardInterrupt:
        return ExitCode.OK


def serve(config: StubConfig) -> int:
    """Run one stub until SIGINT/SIGTERM; returns the exit code."""
    try:
        return lockstep.run(_main(config))
    except KeyboardInterrupt:
        return ExitCode.OK
