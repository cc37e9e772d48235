"""Child processes for tests: started with a readiness line, always ended by pid.

Never by name, only by pid: each helper ends exactly the process it started (and waits
for it), first with SIGINT so the child can shut down cleanly, then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]


class ChildProcess:
    """A subprocess whose stdout lines are collected by a reader thread."""

    def __init__(self, argv: Sequence[str], *, cwd: Path = REPO_ROOT,
                 env: dict[str, str] | None = None) -> None:
        self.argv = list(argv)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(self.argv, cwd=cwd, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, bufsize=1)
        self._stderr: list[str] = []
        self._threads = [threading.Thread(target=self._read, args=(self.proc.stdout, self.lines),
                                          daemon=True),
                         threading.Thread(target=self._read, args=(self.proc.stderr,
                                                                    self._stderr), daemon=True)]
        for t in self._threads:
            t.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self, stream: object, sink: list[str]) -> None:
        assert stream is not None
        for line in stream:  # type: ignore[attr-defined]
            with self._cond:
                sink.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    @property
    def stderr_text(self) -> str:
        with self._cond:
            return "\n".join(self._stderr)

    def wait_for_line(self, prefix: str, timeout_s: float) -> str:
        """First stdout line starting with ``prefix``; raises if the child dies or times out."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for line in self.lines:
                    if line.startswith(prefix):
                        return line
                if self.proc.poll() is not None:
                    raise RuntimeError(f"{self.argv[:3]} exited {self.proc.returncode} before "
                                       f"{prefix!r}; stderr:\n{self.stderr_text}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no {prefix!r} line within {timeout_s} s; stderr:\n"
                                       f"{self.stderr_text}")
                self._cond.wait(min(left, 0.2))

    def stop(self, timeout_s: float = 10.0) -> int:
        """End the child by pid: SIGINT, then SIGTERM, then SIGKILL. Returns its exit code."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.proc.poll() is not None:
                break
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=timeout_s)
        rc = self.proc.wait()
        for t in self._threads:
            t.join(timeout=2.0)
        return rc


def python_module(module: str, *args: str) -> list[str]:
    """argv that runs ``python -m module args`` with this interpreter."""
    return [sys.executable, "-m", module, *args]


@contextlib.contextmanager
def running(argv: Sequence[str], ready_prefix: str, timeout_s: float = 30.0
            ) -> Iterator[tuple[ChildProcess, str]]:
    """Start a child, wait for its readiness line, end it by pid on exit."""
    child = ChildProcess(argv)
    try:
        line = child.wait_for_line(ready_prefix, timeout_s)
        yield child, line
    finally:
        child.stop()
