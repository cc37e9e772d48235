"""Start a stub autopilot (``python -m sim.stub``) on OS-chosen loopback ports for a test.

The ``stub_factory`` fixture (tests/conftest.py) starts them and ends each by pid after the test;
``StubFactory`` is its type and ``connect`` points a ``MavClient`` at a started stub."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim.fleet.ports import free_udp_port
from sim.fleet.stub_params import PX4_FLEET_PARAMS as LAUNCHER_PX4_FLEET_PARAMS
from tests.helpers.mav_client import MavClient
from tests.helpers.processes import ChildProcess, python_module

STUB_AND_PORT_TIME_SCALE = 5.0
"""The time scale of the ``stub_and_port`` fixture's stub (tests/conftest.py)."""
STUB_KINDS = ("single", "host")
"""The ``stub_kind`` values (tests/conftest.py): one stub process, or vehicle 0 of a host."""
HOST_KIND_COUNT = 2
"""Vehicles of the host a "host" ``stub_kind`` test talks to the first of."""
READY_RE = re.compile(r"READY (\d+) api=(\d+) gcs=(\d+)")


@dataclass
class StubHandle:
    child: ChildProcess
    sysid: int
    api_port: int
    gcs_port: int
    log_dir: Path | None

    @property
    def api_address(self) -> tuple[str, int]:
        return ("127.0.0.1", self.api_port)

    def stop(self) -> int:
        return self.child.stop()

    def summary(self) -> dict[str, Any]:
        assert self.log_dir is not None
        data: dict[str, Any] = json.loads((self.log_dir / "summary.json").read_text())
        return data


PX4_FLEET_PARAMS = tuple(arg for name, value in LAUNCHER_PX4_FLEET_PARAMS
                         for arg in ("--param", f"{name}={value:g}"))
"""A companion-only fleet's offboard-loss setting, as the launcher sets it (PX4's shipped
COM_OBL_RC_ACT 0 is Position, a stick mode)."""


def start_stub(*, api_remote_port: int, instance: int = 0, airframe: str = "multicopter",
               log_dir: Path | None = None, gcs_remote_port: int | None = None,
               extra: tuple[str, ...] = (), ready_timeout_s: float = 30.0,
               host_count: int = 0) -> StubHandle:
    """Stub bound to free ports (``api`` on port 0), sending API traffic to ``api_remote_port``.

    Without ``gcs_remote_port`` the GCS link is off (one link costs less on a loaded machine).
    With ``host_count`` N > 0 a ``sim stub --count N`` host, the handle being its vehicle 0
    (the others send to ``api_remote_port`` + i; ``log_dir`` of the handle: its
    ``uav<sysid>`` directory).
    """
    args = ["--instance", str(instance), "--airframe", airframe,
            "--api-bind", "127.0.0.1:0", "--api-remote", f"127.0.0.1:{api_remote_port}"]
    if gcs_remote_port is None:
        args.append("--no-gcs")
    else:
        args += ["--gcs-bind", f"127.0.0.1:{free_udp_port()}",
                 "--gcs-remote", f"127.0.0.1:{gcs_remote_port}"]
    if log_dir is not None:
        args += ["--log", str(log_dir)]
    if host_count > 0:
        args += ["--count", str(host_count)]
    child = ChildProcess(python_module("sim.stub", *args, *extra))
    try:
        line = child.wait_for_line("READY", ready_timeout_s)
    except BaseException:
        child.stop()
        raise
    match = READY_RE.match(line)
    assert match, line
    sysid = int(match.group(1))
    if host_count > 0:
        child.wait_for_line("HOST READY", ready_timeout_s)
        if log_dir is not None:
            log_dir = log_dir / f"uav{sysid}"
    return StubHandle(child, sysid, int(match.group(2)), int(match.group(3)), log_dir)


StubFactory = Callable[..., StubHandle]
"""The ``stub_factory`` fixture: ``start_stub`` keywords in, a started stub out."""


async def connect(client: MavClient, stub: StubHandle) -> None:
    """Point the client at the stub and wait for its first HEARTBEAT."""
    assert client.link is not None
    client.link.remote = stub.api_address
    await client.wait_for("HEARTBEAT", timeout_s=15.0)
