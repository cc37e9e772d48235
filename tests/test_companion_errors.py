"""Clear errors from `companion run`: an unreachable vehicle, a wrong sysid, a port in use."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from sim.fleet.ports import free_udp_port
from tests.helpers.stub import start_stub
from tests.scenarios import ROOT

pytestmark = pytest.mark.process


def _config(tmp_path: Path, link: str, sysid: int = 1) -> Path:
    cfg = {"mission": {"time_scale": 1.0, "duration_s": 5},
           "vehicles": [{"name": "uav1", "link": link, "sysid": sysid}],
           "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]},
           "watchdogs": {"connect_timeout_s": 2.0}}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _run(cfg: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion.cli", "run", "--config", str(cfg)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)


def _error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if " error " in line]


def test_unreachable_vehicle_is_named_with_its_url(tmp_path: Path) -> None:
    port = free_udp_port()
    proc = _run(_config(tmp_path, f"udpin://127.0.0.1:{port}"))
    assert proc.returncode == 4
    [line] = _error_lines(proc.stderr)
    assert f"uav1 at udpin://127.0.0.1:{port}: no HEARTBEAT from sysid 1 within 2 s" in line


def test_wrong_sysid_says_what_was_heard(tmp_path: Path) -> None:
    port = free_udp_port()
    stub = start_stub(api_remote_port=port, instance=4)  # sysid 5
    try:
        proc = _run(_config(tmp_path, f"udpin://127.0.0.1:{port}", sysid=1))
    finally:
        stub.stop()
    assert proc.returncode == 4
    [line] = _error_lines(proc.stderr)
    assert "no HEARTBEAT from sysid 1" in line and "heard autopilot sysid 5 instead" in line


def test_port_in_use_is_one_line_and_exit_3(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.bind(("127.0.0.1", 0))
        port = squatter.getsockname()[1]
        proc = _run(_config(tmp_path, f"udpin://127.0.0.1:{port}"))
    assert proc.returncode == 3
    [line] = _error_lines(proc.stderr)
    assert f"udpin://127.0.0.1:{port}" in line and "in use" in line
