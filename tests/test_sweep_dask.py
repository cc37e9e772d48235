"""sim sweep on Dask (issue 18): a real LocalCluster of two worker processes, one worker's
process killed (SIGKILL, by its pid) while the sweep runs; the sweep still completes, with every
run in the table exactly once, and its rows equal the in-process sweep's."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
import yaml

from sim.sweep.runner import chunk_path, run_dask, run_local
from sim.sweep.spec import load_sweep

distributed = pytest.importorskip("distributed")

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parent.parent
RUNS = 8


def _sweep(tmp_path: Path) -> Path:
    data = {"name": "dask", "scenario": str(ROOT / "configs" / "paper.yaml"),
            "set": {"duration_s": 12}, "seed": 2, "chunk_runs": 1, "repeats": RUNS // 2,
            "axes": [{"key": "guidance.phase_gain_1_s", "values": [0.004, 0.008]},
                     {"key": "wind.speed_m_s", "uniform": [0.0, 3.0]}]}
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def test_sweep_survives_a_killed_worker(tmp_path: Path) -> None:
    path = _sweep(tmp_path)
    sweep = load_sweep(path)
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    client = distributed.Client(cluster)
    killed: list[int] = []

    def kill_one(_chunk: int) -> None:
        if killed:
            return
        # A worker that is flying a chunk now (else any), by its process id.
        pids = client.run(os.getpid)
        busy = [w for w, keys in client.processing().items() if keys and w in pids]
        victim = (busy or sorted(pids))[0]
        os.kill(pids[victim], signal.SIGKILL)
        killed.append(pids[victim])

    try:
        pids_before = set(client.run(os.getpid).values())
        assert len(pids_before) == 2
        summary = run_dask(sweep, tmp_path / "out", client=client, on_chunk=kill_one)
        # The nanny restarts the killed worker: two live workers again, one a new process.
        deadline = time.monotonic() + 60
        pids_after: set[int] = set()
        while time.monotonic() < deadline:
            pids_after = set(client.run(os.getpid, on_error="ignore").values())
            if len(pids_after) == 2 and killed[0] not in pids_after:
                break
            time.sleep(0.5)
    finally:
        client.close()
        cluster.close()
    assert killed and killed[0] in pids_before
    assert killed[0] not in pids_after and len(pids_after) == 2
    rows = summary["rows"]
    assert [r["run"] for r in rows] == list(range(RUNS))  # every run exactly once
    assert all(chunk_path(tmp_path / "out", i).is_file() for i in range(RUNS))

    local = run_local(load_sweep(path), tmp_path / "local")["rows"]
    skip = {"backend"}
    for a, b in zip(rows, local, strict=True):
        assert {k: v for k, v in a.items() if k not in skip} == \
            {k: v for k, v in b.items() if k not in skip}
