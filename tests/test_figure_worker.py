"""The figure worker: a child process draws a run's figures while the run goes on, and the
parent draws them itself when the child cannot."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.analysis.figure_files import FIGURE_FILES
from companion.analysis.figure_worker import FigureWorker
from companion.analysis.trajectory import Trajectory


def small_run() -> tuple[Trajectory, dict[str, object]]:
    t = np.arange(0.0, 60.0, 0.1)
    names = np.array(["uav1", "uav2"], dtype=object)
    angle = np.stack([t / 15.0, t / 15.0 + np.pi], axis=1)
    x, y = 300.0 * np.cos(angle), 300.0 * np.sin(angle)
    n = t.size
    traj = Trajectory.from_columns(
        t_s=np.repeat(t, 2), vehicle=np.tile(names, n), x_m=x.ravel(), y_m=y.ravel(),
        h_m=np.full(2 * n, 100.0), psi_rad=(angle + np.pi / 2).ravel(),
        airspeed_m_s=np.full(2 * n, 20.0), turn_rate_rad_s=np.full(2 * n, 20.0 / 300.0),
        target_x_m=np.zeros(2 * n), target_y_m=np.zeros(2 * n))
    resolved = {"standoff_radius_m": 300.0, "phase_spacing_deg": "auto",
                "obstacles": [{"id": "box", "kind": "polygon", "velocity_m_s": [0.0, 1.0],
                               "polygon_m": [[0, 0], [40, 0], [40, 40], [0, 40]]}]}
    return traj, resolved


@pytest.mark.parametrize("platform", ["linux", "darwin"])
def test_the_child_draws_the_three_figures(tmp_path: Path, platform: str,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """A fork on Linux, a fresh interpreter elsewhere."""
    monkeypatch.setattr(sys, "platform", platform)
    traj, resolved = small_run()
    with FigureWorker() as worker:
        assert (worker._pid is not None) == (platform == "linux")
        worker.submit(traj, resolved, tmp_path)
        handed_over = worker._pickle
        assert handed_over is not None and handed_over.exists()
        paths = worker.finish()
    assert paths == [tmp_path / name for name in FIGURE_FILES]
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not handed_over.exists()  # the hand-over file is removed


def _kill_child(worker: FigureWorker) -> None:
    if worker._pid is not None:  # the fork (Linux): finish() reaps it
        os.kill(worker._pid, signal.SIGKILL)
    else:
        assert worker._proc is not None
        worker._proc.kill()
        worker._proc.wait()


def test_a_failed_child_leaves_the_drawing_to_the_parent(tmp_path: Path) -> None:
    traj, resolved = small_run()
    worker = FigureWorker()
    _kill_child(worker)  # the child is gone before the run is handed over
    worker.submit(traj, resolved, tmp_path)
    paths = worker.finish()
    assert [p.name for p in paths] == list(FIGURE_FILES)
    assert all(p.stat().st_size > 0 for p in paths)


def test_an_unused_worker_is_stopped() -> None:
    worker = FigureWorker()
    pid, proc = worker._pid, worker._proc
    worker.close()
    if pid is not None:  # the fork (Linux): reaped
        try:
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            pass
        else:  # pragma: no cover
            raise AssertionError("the fork was not reaped")
    else:
        assert proc is not None and proc.poll() is not None
    worker.close()  # (twice is fine)
