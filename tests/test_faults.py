"""The fault matrix (sim/faults/matrix.py), row by row: the paper scenario end to end under a fault,
judged from the stubs' ground truth (issue 7's acceptance).

In lockstep a row takes about as long as any other (60-130 s wall here) except the
distributed broker restart (~400 s: seven processes and the broker's round trips each step):
the default tier runs every row but that one, the slow tier that one. `sim faults --out DIR`
runs them all and prints the table docs/simulation.md quotes.
"""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.analysis.metrics import RANGE_TOLERANCE_M
from sim.faults.catalog import FAULT_NAMES, fault_by_name
from sim.faults.matrix import run_fault
from sim.fleet.errors import LaunchError
from sim.fleet.launch_cli import parse_impair_args
from sim.fleet.ports import free_port_bases
from tests.scenarios import ROOT, paper_mapping

DEFAULT_TIER = ("loss-10", "loss-30", "delay-100ms", "dup-reorder", "outage-3s", "stub-restart",
                "companion-restart", "vehicle-lost")
SLOW_TIER = tuple(n for n in FAULT_NAMES if n not in DEFAULT_TIER)
SETTLE_TIME_MAX_S = 300.0
"""The paper's settle criterion (companion.analysis.metrics.metrics_pass's default)."""


def _row(name: str, out: Path) -> None:
    result = asyncio.run(run_fault(fault_by_name(name), paper_mapping(), out))
    (out / "row.json").write_text(json.dumps(result.__dict__, indent=1, default=str))
    assert result.passed, (result.failures, result.checks)
    fault = fault_by_name(name)
    # the proxy did impair: every impaired vehicle's counters show the fault, both ways
    for vehicle, stats in result.checks.get("proxy", {}).items():
        for direction in ("down", "up"):
            s = stats[direction]
            if name.startswith("loss"):
                want = 0.3 if name == "loss-30" else 0.1
                assert abs(s["lost"] / s["received"] - want) < 0.05, (vehicle, s)
            elif name.startswith("delay"):
                assert s["delayed"] > 0.95 * s["forwarded"], (vehicle, s)
                assert 95 < s["delay_ms_total"] / s["delayed"] < 105, (vehicle, s)
            elif name == "dup-reorder":
                assert s["duplicated"] > 0.15 * s["received"], (vehicle, s)
                assert s["reordered"] > 0.1 * s["received"], (vehicle, s)
            elif name.startswith("outage"):
                assert s["outage_dropped"] > 0, (vehicle, s)
    if fault.at_s is not None and fault.action != "end stub-2":
        assert result.recovery_commanded_s is not None
        assert result.recovery_range_s is not None
    if fault.action == "end stub-2":
        # A lost vehicle drops out and the others re-space (this row is also the companion's
        # lost-vehicle test: in lockstep the same run every time, so it is flown once): the
        # remaining two at 180 deg, judged by the paper's criteria (settled within 300 s) and
        # their final range error.
        assert sorted(result.phase_gap_desired_deg or []) == [180.0, 180.0]
        low, high = result.phase_gap_deg
        assert low is not None and high is not None and 160 <= low <= high <= 200, result
        left = {n: e for n, e in result.range_error_max_m.items() if n != "uav2"}
        assert sorted(left) == ["uav1", "uav3"]
        assert all(e is not None and e <= RANGE_TOLERANCE_M for e in left.values()), left
        settle = [result.settle_s[n] for n in left]
        assert all(t is not None and t <= SETTLE_TIME_MAX_S for t in settle), result.settle_s


@pytest.mark.process
@pytest.mark.parametrize("name", DEFAULT_TIER)
def test_fault_matrix_row(name: str, tmp_path: Path) -> None:
    _row(name, tmp_path)


@pytest.mark.process
@pytest.mark.slow
@pytest.mark.parametrize("name", SLOW_TIER)
def test_fault_matrix_row_slow(name: str, tmp_path: Path) -> None:
    _row(name, tmp_path)


def test_impair_options_are_checked_before_anything_starts() -> None:
    vehicles = ["uav1", "uav2", "uav3"]
    assert parse_impair_args(["--loss 0.1", "uav2=--loss 0.3 --outage 300,3"], vehicles) == {
        "uav1": ["--loss", "0.1"], "uav2": ["--loss", "0.3", "--outage", "300,3"],
        "uav3": ["--loss", "0.1"]}
    assert parse_impair_args(["uav3=--delay 0.1"], vehicles) == {"uav3": ["--delay", "0.1"]}
    with pytest.raises(LaunchError, match="no vehicle 'uav9'"):
        parse_impair_args(["uav9=--loss 0.1"], vehicles)
    with pytest.raises(LaunchError, match="--loss"):
        parse_impair_args(["--loss 1.5"], vehicles)
    with pytest.raises(LaunchError, match="unrecognized"):
        parse_impair_args(["--lose 0.1"], vehicles)


@pytest.mark.process
def test_sim_fleet_puts_a_proxy_between_stub_and_companion(tmp_path: Path) -> None:
    """`sim fleet --companion --lockstep --impair 'uav2=--loss 0.3'`: uav2's datagrams pass
    its proxy (30 % lost, counted both ways), the others go direct, and the run completes."""
    bases = free_port_bases(3)
    proc = subprocess.run(
        [sys.executable, "-m", "sim.cli", "fleet", str(ROOT / "configs" / "paper.yaml"),
         "--out", str(tmp_path), "--companion", "--duration", "40", "--time-scale", "10",
         "--lead", "1", "--no-figures", "--no-gcs", "--api-bind-base", str(bases[0]),
         "--api-remote-base", str(bases[1]), "--impair", "uav2=--loss 0.3", "--lockstep"],
        cwd=ROOT, capture_output=True, check=False, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "uav2: impairment proxy" in proc.stdout
    stats = json.loads((tmp_path / "impair-2" / "stats.json").read_text())
    for direction in ("down", "up"):
        s = stats[direction]
        assert s["received"] > 100 and 0.2 < s["lost"] / s["received"] < 0.4, stats
    assert not (tmp_path / "impair-1").exists()


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.exists() else []


def _gone(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return status == "Z"


@pytest.mark.process
def test_sim_faults_ends_its_processes_on_sigterm(tmp_path: Path) -> None:
    """SIGTERM to `sim faults` mid-row: the row's stubs, proxies and companion are ended by pid
    before it exits (code 130); none is left to run on (they were, before)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim.cli", "faults", "--out", str(tmp_path), "loss-10"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60.0
        while len(children := _children(proc.pid)) < 7:  # 3 proxies, 3 stubs, the companion
            assert proc.poll() is None and time.monotonic() < deadline, children
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted during loss-10" in err
    for _ in range(50):
        if all(_gone(c) for c in children):
            break
        time.sleep(0.1)
    assert [c for c in children if not _gone(c)] == []
