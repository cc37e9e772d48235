"""Fleet launcher: stubs up on SITL-style ports (free-port equivalents), a port clash refused
before anything starts, clean shutdown with no process left behind, merged outputs."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.mavlink.codec import MavlinkCodec
from sim.fleet.errors import LaunchError
from sim.fleet.plans import PortScheme, check_plans, plan_stubs
from sim.fleet.ports import free_port_bases
from sim.world.scenario import load_scenario
from tests.scenarios import PAPER_YAML, ROOT


def _launcher(out: Path, bases: list[int], *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "scripts/launch_fleet.py", str(PAPER_YAML), "--out", str(out),
         "--api-bind-base", str(bases[0]), "--api-remote-base", str(bases[1]),
         "--gcs-bind-base", str(bases[2]), "--gcs-remote-port", str(bases[3]),
         "--lead", "1", "--no-figures", *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _pids(stdout: str) -> list[int]:
    return [int(line.split("pid ")[1].split(",")[0]) for line in stdout.splitlines()
            if " pid " in line]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is gone for our purposes only once reaped; the launcher reaps its children.
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().split()[2] != "Z"


@pytest.mark.process
def test_three_stubs_up_on_their_ports_then_a_clean_shutdown(tmp_path: Path) -> None:
    bases = free_port_bases(3)
    listeners = []
    for i in range(3):  # the companion side of each API link: 14540+i equivalents
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", bases[1] + i))
        s.settimeout(0.2)
        listeners.append(s)
    # A lead of 5 wall s: three stubs starting at once on a loaded 2-core machine took over
    # 3 s to come up, after a 6 s mission at time scale 3 had ended (the launcher says so
    # now: test_a_stub_up_after_mission_time_0_is_reported).
    proc = _launcher(tmp_path / "run", bases, "--duration", "6", "--time-scale", "3",
                     "--lead", "5")
    try:
        seen: dict[int, int] = {}
        codec = MavlinkCodec(255, 190)
        deadline = time.monotonic() + 40
        while len(seen) < 3 and time.monotonic() < deadline:
            for i, s in enumerate(listeners):
                try:
                    data, addr = s.recvfrom(4096)
                except TimeoutError:
                    continue
                for msg in codec.decode(data).messages:
                    if msg.get_type() == "HEARTBEAT":
                        seen[msg.get_srcSystem()] = addr[1]
                        assert addr[1] == bases[0] + i  # sent from 14580+i to 14540+i
        assert seen == {1: bases[0], 2: bases[0] + 1, 3: bases[0] + 2}
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        for s in listeners:
            s.close()
    assert proc.returncode == 0, err
    pids = _pids(out)
    assert len(pids) == 3
    assert not any(_alive(p) for p in pids)
    run = tmp_path / "run"
    header = (run / "trajectory.csv").read_text().splitlines()[0]
    assert header.startswith("t_s,vehicle,x_m")
    rows = (run / "trajectory.csv").read_text().splitlines()[1:]
    assert {r.split(",")[1] for r in rows} == {"uav1", "uav2", "uav3"}
    assert all(r.split(",")[8] != "" for r in rows)  # target columns filled in
    resolved = json.loads((run / "scenario.resolved.json").read_text())
    assert [s["sysid"] for s in resolved["launch"]["stubs"]] == [1, 2, 3]
    assert (run / "metrics.json").exists()
    for sysid in (1, 2, 3):
        summary = json.loads((run / f"stub-{sysid}" / "summary.json").read_text())
        assert summary  # written at the stub's clean shutdown


@pytest.mark.process
def test_a_stub_up_after_mission_time_0_is_reported(tmp_path: Path) -> None:
    """With no lead the epoch is the launch itself, so every stub comes up after mission time
    0: the launcher names each on stderr with how late it was, keeps it in
    scenario.resolved.json, and the run still ends cleanly."""
    bases = free_port_bases(3)
    proc = _launcher(tmp_path / "run", bases, "--duration", "4", "--time-scale", "2",
                     "--lead", "0")
    try:
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    warned = [line for line in err.splitlines() if line.startswith("launcher: warning: stub-")]
    assert len(warned) == 3, err
    assert all("after mission time 0" in line and "--lead" in line for line in warned)
    resolved = json.loads((tmp_path / "run" / "scenario.resolved.json").read_text())
    late = resolved["launch"]["late_start_wall_s"]
    assert sorted(late) == ["uav1", "uav2", "uav3"]
    assert all(0.0 < v < 30.0 for v in late.values()), late


@pytest.mark.process
def test_port_clash_is_refused_before_anything_starts(tmp_path: Path) -> None:
    bases = free_port_bases(3)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.bind(("127.0.0.1", bases[0] + 1))  # uav2's API port
        proc = _launcher(tmp_path / "run", bases, "--duration", "5")
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert f"uav2 API link: UDP port 127.0.0.1:{bases[0] + 1} is in use" in err
    assert len(err.strip().splitlines()) == 1
    assert not list((tmp_path / "run").glob("stub-*")) if (tmp_path / "run").exists() else True
    assert "pid" not in out


def test_duplicate_sysids_and_planned_clashes_are_refused(tmp_path: Path) -> None:
    scn = load_scenario(PAPER_YAML)
    bases = free_port_bases(3)
    plans = plan_stubs(scn, tmp_path, PortScheme(bases[0], bases[1], bases[2], bases[3]),
                       sysids=[1, 2, 1])
    with pytest.raises(LaunchError, match="uav3: sysid 1 is already used by uav1"):
        check_plans(plans)
    clash = plan_stubs(scn, tmp_path, PortScheme(bases[0], bases[1], bases[0] + 2, bases[3]))
    with pytest.raises(LaunchError,
                       match=r"uav3 API link: port \d+ is also planned for uav1 GCS link"):
        check_plans(clash)


@pytest.mark.process
def test_ctrl_c_is_forwarded_and_every_stub_ends(tmp_path: Path) -> None:
    bases = free_port_bases(3)
    proc = _launcher(tmp_path / "run", bases, "--duration", "none")  # until interrupted
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if line.startswith("fleet up"):
                break
        assert any(line.startswith("fleet up") for line in lines), proc.stderr
        pids = _pids("".join(lines))
        assert len(pids) == 3 and all(_alive(p) for p in pids)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert not any(_alive(p) for p in pids)
    for sysid in (1, 2, 3):
        assert (tmp_path / "run" / f"stub-{sysid}" / "summary.json").exists()
