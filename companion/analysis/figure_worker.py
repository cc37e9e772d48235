"""Drawing a run's figures in a child process, started before the run.

Importing matplotlib and drawing the three figures costs a command like ``sim scenario`` about
as much CPU as everything else it does (imports, the compiled kernel, the simulation, metrics,
CSV). A ``FigureWorker`` started first imports matplotlib in a second process while this one
simulates; the trajectory is handed over when it exists (pickled to a temporary file, whose
name goes down a pipe: a 6 MB pickle would block on it while the child is still importing)
and the child draws while this process writes the CSV and JSON files.

Same figures as ``plots.write_figures`` in-process (the child runs its ``figure_jobs``). If
the child cannot be started or fails, ``finish`` draws them in this process: the same files,
or the real error.

Run as ``python -m companion.analysis.figure_worker`` only by ``FigureWorker`` (where it does
not fork).
"""

from __future__ import annotations

import contextlib
import gc
import os
import pickle
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

from companion.analysis.figure_files import FIGURE_FILES
from companion.analysis.trajectory import Trajectory


class FigureWorker:
    """One child that draws one run's figures (``submit`` then ``finish``; ``close`` if
    unused).

    On Linux the child is a fork of this process (it has numpy and the project's modules
    already: 0.4 s of CPU less than a fresh interpreter's imports on the 2-core VM); its
    inherited handles are left alone and it leaves with ``os._exit`` (no exit handlers).
    Elsewhere (no fork, or a fork that is unsafe with system frameworks: macOS) it is a fresh
    ``python -m companion.analysis.figure_worker``."""

    def __init__(self) -> None:
        self._job: tuple[Trajectory, Mapping[str, Any], Path] | None = None
        self._pickle: Path | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._pid: int | None = None  # the fork
        self._line: int | None = None  # the write end of the fork's pipe
        if sys.platform.startswith("linux") and self._start_fork():
            return
        # The child imports this package the way this process did (PYTHONPATH, -m from a
        # checkout, an installed package): this process's sys.path goes along.
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "companion.analysis.figure_worker"],
                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                env=env)
        except OSError:
            self._proc = None

    def _start_fork(self) -> bool:
        try:
            read, write = os.pipe()
        except OSError:
            return False
        try:
            pid = os.fork()
        except OSError:
            os.close(read)
            os.close(write)
            return False
        if pid == 0:  # the child: never returns into the caller's code
            code = 1
            try:
                # A short-lived process: the collector's passes over matplotlib's import
                # and the drawing would only free memory that the exit frees anyway.
                gc.disable()
                os.close(write)
                with os.fdopen(read, "rb") as line:
                    code = _serve(line)
            except BaseException:  # (reported by the exit status: the parent draws)
                code = 1
            finally:
                os._exit(code)
        os.close(read)
        self._pid, self._line = pid, write
        return True

    def submit(self, traj: Trajectory, resolved: Mapping[str, Any], out_dir: Path) -> None:
        """Hand the run over; the child draws while the caller goes on."""
        self._job = (traj, resolved, out_dir)
        if self._proc is None and self._line is None:
            return
        fd, name = tempfile.mkstemp(prefix="figures-", suffix=".pickle")
        self._pickle = Path(name)
        with os.fdopen(fd, "wb") as f:
            pickle.dump((traj, dict(resolved), str(out_dir)), f,
                        protocol=pickle.HIGHEST_PROTOCOL)
        try:
            if self._line is not None:
                os.write(self._line, name.encode() + b"\n")  # (a line: never blocks)
            elif self._proc is not None and self._proc.stdin is not None:
                self._proc.stdin.write(name.encode() + b"\n")  # (communicate() closes it)
                self._proc.stdin.flush()
        except OSError:  # the child is gone: finish() draws in-process
            pass

    def finish(self) -> list[Path]:
        """Wait for the child; the figure paths (drawn here if the child failed)."""
        if self._job is None:
            raise RuntimeError("FigureWorker.finish() before submit()")
        traj, resolved, out = self._job
        ok = False
        if self._pid is not None:
            self._close_line()
            ok = os.waitpid(self._pid, 0)[1] == 0
            self._pid = None
        elif self._proc is not None:
            _, err = self._proc.communicate()
            ok = self._proc.returncode == 0
            self._proc = None
            if not ok and err:
                sys.stderr.write(f"figure worker failed (drawing here instead): "
                                 f"{err.decode(errors='replace').strip().splitlines()[-1]}\n")
        self._remove_pickle()
        if ok:
            return [out / name for name in FIGURE_FILES]
        from companion.analysis.plots import write_figures  # noqa: PLC0415 (matplotlib)

        return write_figures(traj, resolved, out)

    def close(self) -> None:
        """Stop an unused child (nothing submitted, or an error before finish)."""
        if self._pid is not None:
            self._close_line()
            with contextlib.suppress(ProcessLookupError):  # (already gone)
                os.kill(self._pid, signal.SIGKILL)
            os.waitpid(self._pid, 0)
            self._pid = None
        if self._proc is not None:
            self._proc.kill()
            self._proc.communicate()
            self._proc = None
        self._remove_pickle()

    def _close_line(self) -> None:
        if self._line is not None:
            os.close(self._line)
            self._line = None

    def _remove_pickle(self) -> None:
        if self._pickle is not None:
            self._pickle.unlink(missing_ok=True)
            self._pickle = None

    def __enter__(self) -> FigureWorker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _serve(line: IO[bytes]) -> int:
    """The child's work: import matplotlib and warm it up (while the parent simulates), read
    the hand-over file's name from ``line``, draw."""
    from companion.analysis.plots import figure_jobs, warm_up  # noqa: PLC0415

    warm_up()
    name = line.readline().decode().strip()
    if not name:  # the parent closed us unused
        return 0
    with open(name, "rb") as f:
        traj, resolved, out = pickle.load(f)  # (a file our own parent wrote)
    jobs = figure_jobs(traj, resolved, out)
    # The parent has little left to do (metrics, CSV): forks (matplotlib already imported,
    # copy-on-write) draw the range and the phase figures beside this process's trajectories
    # (about 0.27, 0.19 and 0.22 s of CPU each on the 2-core VM).
    forks = [(_fork_and_draw(draw), draw) for draw in jobs[1:]]
    jobs[0]()
    for pid, draw in forks:
        if pid is None or os.waitpid(pid, 0)[1] != 0:  # no fork, or it failed: draw it here
            draw()
    return 0


def _fork_and_draw(draw: Callable[[], Path]) -> int | None:
    """Run ``draw`` in a fork; its pid (None: no fork, the caller draws)."""
    pid = _fork()
    if pid != 0:
        return pid
    code = 0  # the fork: its figure, then out without this process's exit handlers
    try:
        draw()
    except BaseException:  # (reported by the exit status)
        code = 1
    os._exit(code)


def _fork() -> int | None:
    """os.fork(), or None where there is none (Windows) or it fails."""
    if not hasattr(os, "fork"):
        return None
    try:
        return os.fork()
    except OSError:
        return None


if __name__ == "__main__":
    sys.exit(_serve(sys.stdin.buffer))
