"""Child processes of a run (stubs now; companions, a broker, a target publisher later).

Each process is started with its own log folder (stdout -> out.log, stderr -> err.log), is
ready once a line with a given prefix appears on its stdout, and is ended by its pid only
(SIGTERM, then SIGKILL after a grace period): never by name.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from companion.config.errors import one_line
from sim.errors import SimError

ERR_TAIL_LINES = 10
"""Lines of a dead child's err.log that the launcher prints."""


class ProcessFailedError(SimError, RuntimeError):
    """A child exited or stayed silent before it was ready."""


@dataclass
class ManagedProcess:
    """One child: argv, where its logs go, and the stdout prefix that means "ready"."""

    name: str
    argv: Sequence[str]
    log_dir: Path
    ready_prefix: str | None = None
    env: dict[str, str] | None = None
    ready_line: str | None = None
    ready_utc: float | None = None
    """Wall time (UTC s) its ready line was read."""
    participant: bool = True
    """Runs our code, so it can join a lockstep run (a broker cannot)."""
    proc: asyncio.subprocess.Process | None = None
    _pump: asyncio.Task[None] | None = field(default=None, repr=False)
    _ready: asyncio.Event = field(default_factory=asyncio.Event, repr=False)

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.returncode is None

    async def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        err = (self.log_dir / "err.log").open("wb")
        try:
            self.proc = await asyncio.create_subprocess_exec(
                *self.argv, stdout=asyncio.subprocess.PIPE, stderr=err,
                stdin=asyncio.subprocess.DEVNULL, env=self.env,
                start_new_session=True)  # Ctrl-C reaches the launcher, which ends us by pid
        finally:
            err.close()
        self._pump = asyncio.create_task(self._copy_stdout(), name=f"{self.name}-stdout")

    async def _copy_stdout(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        with (self.log_dir / "out.log").open("w", encoding="utf-8") as out:
            async for raw in self.proc.stdout:
                line = raw.decode("utf-8", "replace").rstrip("\n")
                out.write(line + "\n")
                out.flush()
                if (self.ready_prefix is not None and self.ready_line is None
                        and line.startswith(self.ready_prefix)):
                    self.ready_line = line
                    self.ready_utc = time.time()
                    self._ready.set()
        self._ready.set()  # EOF: wake waiters; wait_ready checks whether it was a real line

    async def wait_ready(self, timeout_s: float) -> str:
        if self.ready_prefix is None:
            return ""
        try:
            await asyncio.wait_for(self._ready.wait(), timeout_s)
        except TimeoutError:
            raise ProcessFailedError(f"{self.name}: no {self.ready_prefix!r} line within "
                                f"{timeout_s:.0f} s (logs in {self.log_dir})") from None
        if self.ready_line is None:
            rc = None if self.proc is None else await self.proc.wait()
            tail = self.stderr_tail()
            raise ProcessFailedError(f"{self.name}: exited (code {rc}) before it was ready"
                                + (f": {tail}" if tail else f" (logs in {self.log_dir})"))
        return self.ready_line

    def stderr_tail(self, lines: int = 1) -> str:
        """The last ``lines`` lines of its err.log on one line (joined by `` | ``)."""
        return " | ".join(self.stderr_lines(lines))

    def stderr_lines(self, lines: int = ERR_TAIL_LINES) -> list[str]:
        """The last ``lines`` non-empty lines of its err.log (read from the file's last
        64 kB), each cut to one printable line; [] when there are none."""
        path = self.log_dir / "err.log"
        try:
            with path.open("rb") as f:
                f.seek(0, os.SEEK_END)
                size = f.tell()
                f.seek(max(0, size - 65536))
                data = f.read()
        except OSError:
            return []
        text = data.decode("utf-8", "replace").splitlines()
        if size > 65536:
            text = text[1:]  # (the first line read may be cut)
        return [one_line(line.rstrip()) for line in text if line.strip()][-lines:]

    def died(self) -> str:
        """Why it ended, for a run that did not end it: its exit code and its err.log's last
        lines (one per line, indented), or where its logs are."""
        rc = None if self.proc is None else self.proc.returncode
        head = f"{self.name} exited during the run (code {rc})"
        tail = self.stderr_lines()
        if not tail:
            return f"{head}, nothing on its stderr (logs in {self.log_dir})"
        return "\n".join([f"{head}; the last lines of {self.log_dir / 'err.log'}:",
                          *(f"  {line}" for line in tail)])

    async def kill(self) -> int | None:
        """A crash: SIGKILL by pid (no clean shutdown), then reap."""
        if self.proc is None:
            return None
        if self.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGKILL)
        return await self.stop()

    def again(self, log_dir: Path, argv: Sequence[str] | None = None) -> ManagedProcess:
        """A new, not yet started process like this one (a restart), logging to ``log_dir``."""
        return ManagedProcess(self.name, list(self.argv if argv is None else argv), log_dir,
                              ready_prefix=self.ready_prefix, env=self.env,
                              participant=self.participant)

    async def stop(self, grace_s: float = 10.0) -> int | None:
        """End the child by its pid: SIGTERM (clean shutdown), then SIGKILL."""
        if self.proc is None:
            return None
        for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
            if self.proc.returncode is not None:
                break
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, sig)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.proc.wait(), wait_s)
        rc = await self.proc.wait()
        if self._pump is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._pump, 5.0)
        return rc
