"""Logs survive real processes (issue 13, defects 2 and 6): a second `companion run` on a live
companion's folder and a restart keep every earlier byte; a full disk (a small tmpfs as the
log folder) stops the logs and not the companion."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.fleet.run_state import LOCK_FILE
from companion.logs import rotated_set
from tests.helpers.processes import ChildProcess, python_module
from tests.helpers.stub import STUB_AND_PORT_TIME_SCALE, StubHandle
from tests.scenarios import ROOT

pytestmark = pytest.mark.process

TIME_SCALE = STUB_AND_PORT_TIME_SCALE
LOGS = ("uav1.tlog", "ticks.jsonl", "events.jsonl", "companion.json")


def _config(tmp_path: Path, port: int, duration_s: float) -> Path:
    cfg = tmp_path / f"companion-{duration_s:g}.yaml"
    cfg.write_text(json.dumps({
        "mission": {"epoch": "now", "time_scale": TIME_SCALE, "duration_s": duration_s},
        "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]},
        "vehicles": [{"name": "uav1", "link": f"udpin://127.0.0.1:{port}", "sysid": 1,
                      "stub": True}]}), encoding="utf-8")
    return cfg


def _run_args(cfg: Path, log_dir: Path, *extra: str) -> list[str]:
    return python_module("companion.cli", "run", "--config", str(cfg), "--dry-run",
                         "--log", str(log_dir), *extra)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.name != LOCK_FILE}


def _wait_for(pred: object, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():  # type: ignore[operator]
        assert time.monotonic() < deadline, what
        time.sleep(0.1)


def test_a_second_instance_and_a_restart_keep_every_byte(
        tmp_path: Path, stub_and_port: tuple[StubHandle, int]) -> None:
    _, port = stub_and_port
    log_dir = tmp_path / "log"
    # 60 mission s (12 s wall): still running when the second instance tries, on a loaded
    # machine too (at 20 s it had sometimes ended, and the second found the lock free)
    first = ChildProcess(_run_args(_config(tmp_path, port, 60.0), log_dir))
    try:
        tlog = log_dir / "uav1.tlog"
        _wait_for(lambda: tlog.exists() and tlog.stat().st_size > 2000
                  and (log_dir / "ticks.jsonl").exists()
                  and (log_dir / "ticks.jsonl").stat().st_size > 0, 40.0,
                  f"the first companion logs; stderr:\n{first.stderr_text}")
        live = _snapshot(log_dir)
        second = subprocess.run(_run_args(_config(tmp_path, port, 20.0), log_dir), cwd=ROOT,
                                capture_output=True, text=True, timeout=60, check=False)
        assert second.returncode == 6, second.stderr
        now = _snapshot(log_dir)
        for name, data in live.items():  # (the first one is still writing: a prefix)
            assert now[name].startswith(data), name
        assert first.proc.wait(timeout=60) == 0, first.stderr_text
    finally:
        first.stop()
    earlier = {name: b"".join(p.read_bytes() for p in rotated_set(log_dir / name))
               for name in LOGS}
    # a restart: --resume carries on the run in the folder (as the systemd unit does)
    restart = subprocess.run(_run_args(_config(tmp_path, port, 10.0), log_dir, "--resume"),
                             cwd=ROOT, capture_output=True, text=True, timeout=90, check=False)
    assert restart.returncode == 0, restart.stderr
    for name in LOGS[:3]:
        data = b"".join(p.read_bytes() for p in rotated_set(log_dir / name))
        assert data.startswith(earlier[name]) and len(data) > len(earlier[name]), name
    assert (log_dir / "uav1.1.tlog").read_bytes() == earlier["uav1.tlog"]
    assert (log_dir / "companion.1.json").read_bytes() == earlier["companion.json"]


def test_a_full_disk_stops_the_logs_not_the_companion(
        tmp_path: Path, stub_and_port: tuple[StubHandle, int]) -> None:
    """Old code: the first ENOSPC propagated out of the tick and the process exited 1."""
    _, port = stub_and_port
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    log_dir = tmp_path / "full"
    log_dir.mkdir()
    mount = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(log_dir)],
                           capture_output=True, text=True, check=False)
    if mount.returncode != 0:
        pytest.skip(f"mount -t tmpfs not permitted here: {mount.stderr.strip()}")
    try:
        duration_s = 40.0  # ~20 kB of logs a mission second: the 256 kB fill up half way
        proc = subprocess.run(_run_args(_config(tmp_path, port, duration_s), log_dir),
                              cwd=ROOT, capture_output=True, text=True, timeout=120,
                              check=False)
        assert proc.returncode == 0, proc.stderr[-3000:]
        stopped = [ln for ln in proc.stderr.splitlines() if " log stopped: " in ln]
        assert stopped and all("ENOSPC" in ln for ln in stopped), proc.stderr[-3000:]
        # one report per log at most
        names = [re.sub(r".* log stopped: (\S+).*", r"\1", ln) for ln in stopped]
        assert len(names) == len(set(names)), stopped
        # the loop ran to the end: a tick every period of the whole mission
        ended = next(ln for ln in proc.stderr.splitlines() if "mission ended" in ln)
        ticks = int(re.search(r"ticks=(\d+)", ended).group(1))  # type: ignore[union-attr]
        assert ticks > 0.9 * duration_s * 20, ended
        events = [json.loads(line) for line in
                  (log_dir / "events.jsonl").read_text(encoding="utf-8").splitlines()
                  if line.endswith("}")]
        logged = [e["log"] for e in events if e.get("event") == "log stopped"]
        # in the events log too, unless it was full itself (then stderr only)
        assert logged or "events.jsonl" in names, events[-5:]
    finally:
        subprocess.run(["umount", str(log_dir)], check=False)
    print(f"stopped logs: {names}; ticks {ticks}", file=sys.stderr)
