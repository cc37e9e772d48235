"""The systemd unit and the companion's side of it (issue 13 defects 8 and 9): sd_notify's
datagrams on a real AF_UNIX socket, the unit's hardening as systemd-analyze judges it, and a
config error that exits 2 (which the unit does not restart)."""

from __future__ import annotations

import configparser
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from companion.exit_codes import ExitCode
from companion.fleet.sd_notify import WATCHDOG_PINGS_PER_TIMEOUT, Notifier
from tests.scenarios import ROOT

UNIT = ROOT / "scripts" / "companion.service"


@pytest.fixture
def notify_socket() -> Iterator[tuple[socket.socket, str]]:
    # AF_UNIX paths are limited to 108 bytes: a short folder, not pytest's tmp_path
    folder = tempfile.mkdtemp(prefix="sdn", dir="/tmp")
    path = os.path.join(folder, "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(2.0)
    try:
        yield sock, path
    finally:
        sock.close()
        shutil.rmtree(folder, ignore_errors=True)


def _received(sock: socket.socket) -> list[str]:
    out = []
    sock.setblocking(False)
    try:
        while True:
            out.append(sock.recv(4096).decode())
    except BlockingIOError:
        pass
    finally:
        sock.settimeout(2.0)
    return out


def test_ready_watchdog_and_stopping_reach_the_socket(
        notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    notifier = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000"})
    assert notifier.enabled
    assert notifier.watchdog_interval_s == 4.0 / WATCHDOG_PINGS_PER_TIMEOUT
    assert notifier.ready()
    assert sock.recv(4096) == b"READY=1\nSTATUS=mission running"
    # throttled: at most one ping per interval however often the loop calls it
    sent = [notifier.watchdog(now_s=t / 20) for t in range(80)]  # 4 s at 20 Hz
    assert sum(sent) == 4 and sent[0]
    assert _received(sock) == ["WATCHDOG=1"] * 4
    assert notifier.stopping()
    assert sock.recv(4096) == b"STOPPING=1"
    notifier.close()


def test_abstract_socket_address(notify_socket: tuple[socket.socket, str]) -> None:
    name = f"uavc-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(2.0)
    try:
        assert Notifier({"NOTIFY_SOCKET": "@" + name}).ready()
        assert sock.recv(4096).startswith(b"READY=1")
    finally:
        sock.close()


def test_without_systemd_nothing_is_sent_and_nothing_raises(tmp_path: Path) -> None:
    quiet = Notifier({})
    assert not quiet.enabled and not quiet.ready() and not quiet.watchdog()
    # a watchdog meant for another process (WATCHDOG_PID) is not ours to feed
    other = Notifier({"NOTIFY_SOCKET": str(tmp_path / "x"), "WATCHDOG_USEC": "1000000",
                      "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_interval_s is None
    gone = Notifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    assert not gone.ready() and not gone.stopping()  # logged once, never raised


def _unit() -> configparser.RawConfigParser:
    parser = configparser.RawConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string(UNIT.read_text())
    return parser


def test_the_unit_carries_the_hardening_and_restart_policy() -> None:
    unit = _unit()
    svc, head = unit["Service"], unit["Unit"]
    assert svc["Type"] == "notify" and int(svc["WatchdogSec"]) > 0
    assert svc["NoNewPrivileges"] == "yes" and svc["PrivateTmp"] == "yes"
    assert svc["ProtectSystem"] == "strict"
    assert svc["ReadWritePaths"] == "/var/log/uav-companion"
    assert "--log /var/log/uav-companion/" in svc["ExecStart"]
    # a restart carries on the run in its log folder (one run, one folder: without it, exit 2)
    assert svc["ExecStart"].split()[-1] == "--resume"
    assert svc["CapabilityBoundingSet"] == ""
    assert svc["SupplementaryGroups"] == "dialout"
    assert svc["RestrictAddressFamilies"].split() == ["AF_INET", "AF_INET6", "AF_UNIX"]
    assert svc["UMask"] == "0027" and svc["MemoryMax"]
    assert str(ExitCode.USAGE) in svc["RestartPreventExitStatus"].split()
    assert "ExecStartPre" not in svc  # a failed ExecStartPre would be restarted
    assert int(head["StartLimitBurst"]) > 0 and int(head["StartLimitIntervalSec"]) > 0
    assert "time-sync.target" in head["After"].split()
    assert "time-sync.target" in head["Wants"].split()


def _analyzable_copy(tmp_path: Path) -> Path:
    """The unit with /opt/uav-companion pointing at this checkout's companion executable
    (verify checks that ExecStart exists)."""
    exe = Path(sys.executable).with_name("companion")
    if not exe.exists():
        pytest.fail(f"{exe} is not installed: run scripts/setup")
    opt = tmp_path / "opt"
    (opt / ".venv" / "bin").mkdir(parents=True)
    (opt / ".venv" / "bin" / "companion").symlink_to(exe)
    copy = tmp_path / "companion.service"
    copy.write_text(UNIT.read_text().replace("/opt/uav-companion", str(opt)))
    return copy


def _systemd_analyze() -> str:
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.fail("systemd-analyze is not installed: run scripts/setup (it installs Debian's "
                    "systemd)")
    return tool


@pytest.mark.process
def test_systemd_analyze_verify_accepts_the_unit(tmp_path: Path) -> None:
    tool = _systemd_analyze()
    proc = subprocess.run([tool, "verify", str(_analyzable_copy(tmp_path))],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip() == "", proc.stderr  # no warning either


@pytest.mark.process
def test_systemd_analyze_security_score(tmp_path: Path) -> None:
    tool = _systemd_analyze()
    help_text = subprocess.run([tool, "security", "--help"], capture_output=True, text=True,
                               timeout=30, check=False).stdout
    if "--offline" not in help_text:
        pytest.skip("this systemd-analyze has no --offline (systemd < 250)")
    proc = subprocess.run([tool, "security", "--offline=true", "--threshold=30",
                           str(_analyzable_copy(tmp_path))],
                          capture_output=True, text=True, timeout=60, check=False)
    score_line = next(line for line in proc.stdout.splitlines()
                      if "Overall exposure level" in line)
    print(score_line)
    score = float(score_line.split(":")[1].split()[0])
    # 0 = fully locked down, 10 = unprotected; the unit before issue 13 scored 9.2
    assert proc.returncode == 0 and score <= 3.0, proc.stdout[-3000:]


def _run_companion(config: dict[str, object], tmp_path: Path) -> subprocess.CompletedProcess[str]:
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(config))
    return subprocess.run([sys.executable, "-m", "companion.cli", "run", "--config", str(path),
                           "--log", str(tmp_path / "log")], cwd=ROOT, capture_output=True,
                          text=True, timeout=60, check=False)


BASE = {"vehicles": [{"name": "uav1", "link": "udpin://127.0.0.1:1", "sysid": 1}],
        "target": {"start_m": [0, 0], "velocity_m_s": [0, 1]}}


@pytest.mark.process
def test_a_config_error_exits_2(tmp_path: Path) -> None:
    bad = {**BASE, "bus": {"url": "mqtt://10.0.0.1:1883", "fleet": "f"}}
    proc = _run_companion(bad, tmp_path)
    assert proc.returncode == ExitCode.USAGE, proc.stderr
    assert "bus.insecure: true" in proc.stderr


@pytest.mark.process
def test_an_unreadable_password_file_exits_2_not_1(tmp_path: Path) -> None:
    # it used to exit 1 (a crash), which systemd restarts every 5 s
    missing = {**BASE, "bus": {"url": "mqtt://127.0.0.1:1883", "fleet": "f", "username": "u",
                               "password_file": str(tmp_path / "no-such.pw")}}
    proc = _run_companion(missing, tmp_path)
    assert proc.returncode == ExitCode.USAGE, proc.stderr
    assert "bus.password_file" in proc.stderr and "Traceback" not in proc.stderr
