"""No secret leaves its file (issue 13 defect 3), and systemd hears the loop (defect 8): one
stub that signs, mosquitto over TLS, one companion with a signing key, a bus password and a
notify socket, run for a few seconds. Every file the run wrote, its stdout and stderr and its
argument list are searched for the password and the key in every spelling."""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import os
import shutil
import socket
import tempfile
import time
from pathlib import Path

import pytest
import yaml

from sim.fleet.broker import make_self_signed_tls
from sim.fleet.ports import free_udp_port
from tests.helpers.broker import BrokerFactory
from tests.helpers.processes import ChildProcess, python_module
from tests.helpers.stub import StubFactory

pytestmark = pytest.mark.process

MISSION_S = 12.0
WATCHDOG_S = 4.0


def _spellings(password: str, key: bytes) -> list[bytes]:
    return [password.encode(), key, key.hex().encode(), key.hex().upper().encode(),
            base64.b64encode(key), base64.b64encode(password.encode())]


def test_a_bus_and_signing_run_leaks_no_secret_and_notifies_systemd(
        tmp_path: Path, broker_factory: BrokerFactory, stub_factory: StubFactory) -> None:
    try:
        tls = make_self_signed_tls(tmp_path / "tls")
    except RuntimeError as exc:  # scripts/setup installs openssl with mosquitto
        pytest.fail(f"{exc}: run scripts/setup (it installs openssl)")
    broker = broker_factory(sysids=[1], tls=tls)
    password = broker.password("uav1")
    key = os.urandom(32)
    secrets = tmp_path / "secrets"
    secrets.mkdir(mode=0o700)
    (secrets / "uav1.key").write_text(key.hex() + "\n")
    (secrets / "bus.pw").write_text(password + "\n")
    (secrets / "operator.key").write_text(broker.operator_key.hex() + "\n")
    for f in secrets.iterdir():
        f.chmod(0o600)
    port = free_udp_port()
    stub_factory(api_remote_port=port, extra=("--signing-key", str(secrets / "uav1.key"),
                                              "--require-signing"))
    out = tmp_path / "out"
    config = {
        "mission": {"duration_s": MISSION_S},
        "vehicles": [{"name": "uav1", "link": f"udpin://127.0.0.1:{port}", "sysid": 1,
                      "stub": True, "signing": {"key_file": str(secrets / "uav1.key")}}],
        "target": {"start_m": [-400, 0], "velocity_m_s": [0, 10]},
        "bus": {"url": f"mqtts://{broker.host}:{broker.port}", "ca_file": str(tls.ca_file),
                "fleet": broker.topics.fleet, "username": "uav1",
                "password_file": str(secrets / "bus.pw"),
                "operator_key_file": str(secrets / "operator.key")}}
    out.mkdir()
    (out / "companion.yaml").write_text(yaml.safe_dump(config))
    folder = tempfile.mkdtemp(prefix="sdn", dir="/tmp")  # AF_UNIX paths: 108 bytes at most
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(os.path.join(folder, "n"))
    notify.settimeout(0.5)
    env = {**os.environ, "NOTIFY_SOCKET": os.path.join(folder, "n"),
           "WATCHDOG_USEC": str(int(WATCHDOG_S * 1e6))}
    child = ChildProcess(python_module("companion.cli", "run", "--config",
                                       str(out / "companion.yaml"), "--log", str(out / "log")),
                         env=env)
    messages: list[tuple[float, str]] = []
    argv = b""
    try:
        deadline = time.monotonic() + MISSION_S + 40.0
        while child.proc.poll() is None and time.monotonic() < deadline:
            if not argv:
                argv = Path(f"/proc/{child.pid}/cmdline").read_bytes()
            with contextlib.suppress(TimeoutError):
                messages.append((time.monotonic(), notify.recv(4096).decode()))
        rc = child.stop()
    finally:
        child.stop()
        notify.close()
        shutil.rmtree(folder, ignore_errors=True)
    stderr = child.stderr_text
    assert rc == 0, stderr[-3000:]

    # systemd's view: READY once the mission runs, the watchdog fed, STOPPING at the end
    texts = [m for _, m in messages]
    assert texts[0] == "WATCHDOG=1" or texts[0].startswith("READY=1"), texts[:3]
    ready = next(i for i, m in enumerate(texts) if m.startswith("READY=1"))
    assert texts[-1] == "STOPPING=1"
    pings = [t for t, m in messages[ready:] if m == "WATCHDOG=1"]
    # a ping each WatchdogSec/4 from the ticks (throttled, never per tick), so that a tick
    # up to a quarter late still keeps them WatchdogSec/2 apart (measured at this end, as
    # systemd does, on a machine that other test runs load)
    gaps = [b - a for a, b in itertools.pairwise(pings)]
    assert len(pings) >= MISSION_S / WATCHDOG_S * 2, texts
    assert sorted(gaps)[len(gaps) // 2] >= WATCHDOG_S / 4 * 0.9, gaps
    assert max(gaps) < WATCHDOG_S / 2, gaps

    # the run really used both secrets: signed telemetry, the bus over TLS
    events = [json.loads(line) for line in (out / "log" / "events.jsonl").read_text()
              .splitlines()]
    summary = next(e for e in events if e["event"] == "bus summary")
    assert summary["client"]["connects"] >= 1, summary
    assert int((out / "log" / "uav1.signing-timestamp").read_text()) > 0

    # and neither secret is anywhere it could be read
    spellings = _spellings(password, key) + _spellings(password, broker.operator_key)[1:]
    outputs = [p for p in (out / "log").rglob("*") if p.is_file()]
    assert {p.name for p in outputs} >= {"companion.json", "events.jsonl", "uav1.tlog"}
    for path in outputs:
        data = path.read_bytes()
        for s in spellings:
            assert s not in data, (path.name, spellings.index(s))
    for blob in (argv, "\n".join(child.lines).encode(), stderr.encode()):
        for s in spellings:
            assert s not in blob, spellings.index(s)
