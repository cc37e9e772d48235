"""The multi-vehicle stub host (``sim stub --count N``, sim.stub.host): its port plan, its
batched physics against N single steps, and N vehicles on their own ports, on one shared link
(routed by target_system) and with one truth.csv each."""

from __future__ import annotations

import asyncio
import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.mavlink.dialect import mavlink2
from companion.mavlink.enums import MavCmd, MsgId
from sim.fleet.ports import free_port_bases, free_udp_port
from sim.stub.airframes import (
    Demand,
    DemandKind,
    MulticopterAirframe,
    MulticopterLimits,
    UnicycleAirframe,
    UnicycleLimits,
)
from sim.stub.config import GCS_REMOTE_PORT, StartState, StubConfig
from sim.stub.modes import NavMode
from sim.stub.physics import BatchedKinematics, ScalarPhysics, advance_all
from sim.stub.ports import port_plan
from sim.stub.server import StubServer
from sim.world.kinematics import AirframeLimits, UnicycleFleet
from tests.helpers.mav_client import MavClient
from tests.helpers.processes import REPO_ROOT, ChildProcess, python_module

# -- the port plan --------------------------------------------------------------------------


@pytest.mark.parametrize("count", [3, 99, 100, 200, 450])
def test_free_port_bases_give_disjoint_ranges_for_any_fleet(count: int) -> None:
    """Bases 100 apart overlapped from 100 vehicles on (every try failed: 'no free port
    range' for the 200-vehicle benchmark)."""
    bases = free_port_bases(count)
    ranges = [set(range(b, b + count)) for b in bases]
    assert len(set().union(*ranges)) == 4 * count


def test_port_plan_has_no_collision_in_1000_vehicles() -> None:
    seen: dict[int, str] = {}
    for i in range(1000):
        plan = port_plan(i)
        assert plan.gcs_remote == GCS_REMOTE_PORT
        for what, port in (("api_bind", plan.api_bind), ("api_remote", plan.api_remote),
                           ("gcs_bind", plan.gcs_bind)):
            assert port != GCS_REMOTE_PORT, (i, what)
            assert port not in seen, f"instance {i} {what} {port} is also {seen.get(port)}"
            seen[port] = f"instance {i} {what}"
            assert 1024 < port < 32768  # below the kernel's ephemeral ports
    # PX4 SITL's numbers where they do not clash
    assert port_plan(0) == type(port_plan(0))(14580, 14540, 18570, 14550)
    assert port_plan(39).api_remote == 14579 and port_plan(9).api_remote == 14549
    with pytest.raises(ValueError):
        port_plan(-1)


# -- batched physics ------------------------------------------------------------------------

def _demands(step: int) -> list[Demand]:
    """A spread of demands of every kind, changing over time."""
    a = 0.01 * step
    return [
        Demand(DemandKind.VELOCITY, east_m_s=5 * math.cos(a), north_m_s=3.0, up_m_s=1.0),
        Demand(DemandKind.VELOCITY, east_m_s=-2.0, north_m_s=20.0, h_m=30.0,
               turn_rate_rad_s=0.3),
        Demand(DemandKind.POSITION, x_m=200.0, y_m=-100.0, h_m=50.0),
        Demand(DemandKind.COURSE, course_rad=1.0 + a, speed_m_s=14.0, h_m=80.0),
        Demand(DemandKind.CARROT, x_m=-400.0, y_m=300.0, h_m=60.0),
        Demand(DemandKind.IDLE) if step > 300 else Demand(DemandKind.VELOCITY, up_m_s=2.0,
                                                          heading_rad=2.5),
        Demand(DemandKind.FROZEN),
    ]


def _frames() -> list[MulticopterAirframe | UnicycleAirframe]:
    frames: list[MulticopterAirframe | UnicycleAirframe] = []
    for j in range(7):
        frames.append(MulticopterAirframe(10.0 * j, -3.0 * j, 0.0 if j % 2 else 20.0,
                                          0.5 * j - 1.5, MulticopterLimits()))
        frames.append(UnicycleAirframe(-10.0 * j, 4.0 * j, 0.0 if j == 5 else 100.0,
                                       3.0 - 0.9 * j, UnicycleLimits()))
    return frames


def test_batched_step_gives_the_states_of_single_steps() -> None:
    single, batched = _frames(), _frames()
    winds = [(3.0, -1.0) if j % 3 else (0.0, 0.0) for j in range(len(single))]
    physics = BatchedKinematics()
    for step in range(600):
        demands = [_demands(step)[j // 2] for j in range(len(single))]
        for frame, demand, wind in zip(single, demands, winds, strict=True):
            frame.step(demand, wind, 0.02)
        physics.step(0.02, batched, demands, winds)
        for j, (a, b) in enumerate(zip(single, batched, strict=True)):
            assert a.state() == b.state(), (step, j, a.state(), b.state())


def test_the_stub_unicycle_steps_as_the_simulator_s_fleet() -> None:
    """UnicycleAirframe keeps its state as floats and integrates with integrate_unicycles:
    bit for bit sim.world.kinematics.UnicycleFleet.step (the paper's model) on one vehicle,
    through heading wraps, limits and wind."""
    rng = np.random.default_rng(7)
    limits = UnicycleLimits()
    frame = UnicycleAirframe(10.0, -20.0, 100.0, 3.1, limits)
    fleet = UnicycleFleet.at(np.array([10.0]), np.array([-20.0]), np.array([100.0]),
                             np.array([3.1]), np.array([limits.airspeed_trim_m_s]))
    kin = AirframeLimits(limits.airspeed_min_m_s, limits.airspeed_max_m_s,
                         limits.turn_rate_max_rad_s, limits.climb_rate_max_m_s)
    for _ in range(2000):
        airspeed, turn, climb = rng.uniform(0.0, 40.0), rng.uniform(-1.0, 1.0), rng.uniform(-8, 8)
        wind = (float(rng.uniform(-6, 6)), float(rng.uniform(-6, 6)))
        frame._wind = wind
        frame.integrate((airspeed, turn, climb, False), 0.05)
        fleet.step(np.array([airspeed]), np.array([turn]), np.array([climb]), np.array(wind),
                   kin, 0.05)
        s = frame.state()
        assert (s.x_m, s.y_m, s.h_m, s.psi_rad, s.airspeed_m_s, s.turn_rate_rad_s, s.up_m_s) == (
            fleet.x_m[0], fleet.y_m[0], fleet.h_m[0], fleet.psi_rad[0], fleet.airspeed_m_s[0],
            fleet.turn_rate_rad_s[0], fleet.climb_rate_m_s[0])
        assert (s.east_m_s, s.north_m_s) == pytest.approx(tuple(fleet.ground_velocity_m_s[0]),
                                                          abs=1e-12)


def _servers(n: int) -> list[StubServer]:
    out = []
    for i in range(n):
        airframe = ("multicopter", "unicycle", "fixed-wing")[i % 3]
        out.append(StubServer(StubConfig(
            instance=i, sysid=i + 1, name=f"uav{i + 1}", airframe=airframe,
            start=StartState(5.0 * i, 0.0, 0.0 if airframe == "multicopter" else 100.0, 0.3 * i),
            epoch_utc=0.0, wind_m_s=(2.0, 1.0))))
    return out


def test_host_advance_equals_single_vehicles() -> None:
    """The vehicle cores through ``advance_all`` (batched) and each through its own
    ``advance_to`` fly the same: arm, take off, hold, land."""
    single, host = _servers(6), _servers(6)
    for servers in (single, host):
        for s in servers:
            s.vehicle.advance_to(s.vehicle.t_s + 0.5)
    for phase, t_end in (("arm", 20.0), ("land", 40.0), ("end", 60.0)):
        for servers in (single, host):
            for s in servers:
                v = s.vehicle
                if phase == "arm":
                    v.request_arm(force=True)
                    v.request_takeoff(None)
                elif phase == "land":
                    v.request_mode(NavMode.LAND)
        t = max(s.vehicle.t_s for s in host)
        while t < t_end:
            t += 0.07
            for s in single:
                s.vehicle.advance_to(t)
            advance_all([s.vehicle for s in host], t, BatchedKinematics())
            for a, b in zip(single, host, strict=True):
                assert a.vehicle.t_s == b.vehicle.t_s
                assert a.vehicle.state() == b.vehicle.state(), (phase, t, a.config.name)
                assert a.vehicle.mode is b.vehicle.mode
    assert any(s.vehicle.transitions for s in host)
    ScalarPhysics().step(0.02, [host[0].vehicle.airframe], [Demand(DemandKind.FROZEN)],
                         [(0.0, 0.0)])


class _TickingClock:
    """A mission clock a second further on at every reading: the time passes a physics step
    between any two calls, as on a loaded machine between closing two vehicles."""

    def __init__(self, clock: object, t_s: float) -> None:
        self._clock, self._t_s = clock, t_s

    def mission_time_s(self) -> float:
        self._t_s += 1.0
        return self._t_s

    def __getattr__(self, name: str) -> object:
        return getattr(self._clock, name)


def test_closing_a_host_writes_every_truth_file_to_one_time(tmp_path: Path) -> None:
    """Closing vehicle 1 once stepped the whole batch, vehicle 0's truth file already closed
    (ValueError: I/O operation on closed file, exit code 1 at SIGINT): the host advances
    once, then closes each server without advancing."""
    from sim.stub.host import StubHost  # noqa: PLC0415

    epoch = time.time()
    configs = [StubConfig(instance=i, sysid=i + 1, name=f"uav{i + 1}", airframe="unicycle",
                          start=StartState(10.0 * i, 0.0, 100.0, 0.0),
                          epoch_utc=epoch, log_dir=tmp_path / f"uav{i + 1}") for i in range(3)]
    host = StubHost(configs)
    host.advance(5.0)
    clock = _TickingClock(host.clock, 5.0)
    host.clock = clock  # type: ignore[assignment]
    for server in host.servers:
        server.clock = clock  # type: ignore[assignment]
    host.close()
    last = []
    for c in configs:
        assert c.log_dir is not None
        with (c.log_dir / "truth.csv").open(encoding="utf-8") as fh:
            last.append(list(csv.DictReader(fh))[-1]["t_s"])
    assert len(set(last)) == 1 and float(last[0]) == pytest.approx(6.0, abs=0.05), last


# -- processes ------------------------------------------------------------------------------

def _start_host(*args: str) -> tuple[ChildProcess, list[str]]:
    child = ChildProcess(python_module("sim.stub", *args))
    try:
        child.wait_for_line("HOST READY", 30.0)
    except BaseException:
        child.stop()
        raise
    return child, [line for line in child.lines if line.startswith("READY")]


@pytest.mark.process
async def test_vehicles_answer_on_their_own_ports_with_their_own_sysids(tmp_path: Path) -> None:
    n = 3
    remote_base = free_port_bases(n, bases=1)[0]
    clients = [await MavClient.open(local_port=remote_base + i) for i in range(n)]
    child, ready = _start_host("--count", str(n), "--instance", "3", "--no-gcs",
                               "--api-bind", "127.0.0.1:0",
                               "--api-remote", f"127.0.0.1:{remote_base}",
                               "--log", str(tmp_path))
    try:
        assert [line.split()[1] for line in ready] == ["4", "5", "6"]
        api_ports = {int(line.split()[2].removeprefix("api=")) for line in ready}
        assert len(api_ports) == n
        for i, client in enumerate(clients):
            hb = await client.wait_for("HEARTBEAT", timeout_s=15.0)
            assert hb.get_srcSystem() == 4 + i
            assert client.link is not None and client.link.peers
            ack = await client.command(4 + i, MavCmd.REQUEST_MESSAGE, float(MsgId.HOME_POSITION))
            assert ack.get_srcSystem() == 4 + i and int(ack.result) == 0
            assert all(m.get_srcSystem() == 4 + i for m in client.messages["HEARTBEAT"])
    finally:
        assert child.stop() == 0
        for client in clients:
            client.close()
    for i in range(n):
        summary = json.loads((tmp_path / f"uav{4 + i}" / "summary.json").read_text())
        assert summary["sysid"] == 4 + i


@pytest.mark.process
@pytest.mark.parametrize("coalesce", [False, True])
async def test_shared_link_routes_by_target_system(tmp_path: Path, coalesce: bool) -> None:
    """One socket for all; with --coalesce every vehicle's frames of a pass in one datagram."""
    n = 4
    client = await MavClient.open()
    child, ready = _start_host("--count", str(n), "--shared-link", "--no-gcs",
                               *(("--coalesce",) if coalesce else ()),
                               "--api-bind", "127.0.0.1:0",
                               "--api-remote", f"127.0.0.1:{client.port}",
                               "--log", str(tmp_path))
    try:
        ports = {line.split()[2] for line in ready}
        assert len(ports) == 1  # one socket for all
        await client.wait_until(lambda: {m.get_srcSystem() for m in client.messages["HEARTBEAT"]}
                                == set(range(1, n + 1)), timeout_s=15.0)
        assert client.link is not None
        # a command to sysid 3 is answered by sysid 3 only
        acks = client.messages["COMMAND_ACK"]
        ack = await client.command(3, MavCmd.REQUEST_MESSAGE, float(MsgId.HOME_POSITION))
        assert ack.get_srcSystem() == 3
        await asyncio.sleep(0.3)
        assert [m.get_srcSystem() for m in acks] == [3]
        # a parameter read to sysid 2 only
        client.send(mavlink2.MAVLink_param_request_read_message(2, 1, b"MIS_TAKEOFF_ALT", -1))
        value = await client.wait_for("PARAM_VALUE", timeout_s=5.0)
        assert value.get_srcSystem() == 2
        # a broadcast (target 0) reaches every vehicle
        client.send(mavlink2.MAVLink_command_long_message(
            0, 0, MavCmd.REQUEST_MESSAGE, 0, float(MsgId.HOME_POSITION), 0, 0, 0, 0, 0, 0))
        await client.wait_until(lambda: len(acks) == 1 + n, timeout_s=5.0)
        assert sorted(m.get_srcSystem() for m in acks[1:]) == list(range(1, n + 1))
        # one source address for every vehicle's frames
        assert len(client.link.peers) == 1
        stats = client.link.stats
        if coalesce:  # several frames (of several vehicles) per datagram
            assert stats.messages_in > 2 * stats.datagrams_in
        else:
            assert stats.messages_in == stats.datagrams_in
    finally:
        assert child.stop() == 0
        client.close()
    summaries = [json.loads((tmp_path / f"uav{i}" / "summary.json").read_text())
                 for i in range(1, n + 1)]
    assert [s["sysid"] for s in summaries] == list(range(1, n + 1))
    commands = [sum(sum(v.values()) for v in s["commands_by_id"].values()) for s in summaries]
    assert commands == [1, 1, 2, 1]  # sysid 3: its own and the broadcast; the others: that
    assert summaries[1]["received_by_type"]["PARAM_REQUEST_READ"] == 1
    assert "PARAM_REQUEST_READ" not in summaries[0]["received_by_type"]


@pytest.mark.process
def test_one_truth_file_each_at_its_start(tmp_path: Path) -> None:
    starts = tmp_path / "starts.yaml"
    starts.write_text("- 0,0,0,0\n- [100, 50, 0, 1.5]\n- '-20,30,0,-1'\n", encoding="utf-8")
    child, _ = _start_host("--count", "3", "--starts", str(starts), "--no-gcs",
                           "--api-bind", "127.0.0.1:0",
                           "--api-remote", f"127.0.0.1:{free_udp_port()}",
                           "--log", str(tmp_path / "log"), "--time-scale", "5")
    try:
        time.sleep(1.5)
    finally:
        rc = child.stop()
    assert rc == 0, child.stderr_text
    expected = [(0.0, 0.0, 0.0), (100.0, 50.0, 1.5), (-20.0, 30.0, -1.0)]
    for i, (x, y, psi) in enumerate(expected):
        with (tmp_path / "log" / f"uav{i + 1}" / "truth.csv").open(encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) > 5
        assert {r["vehicle"] for r in rows} == {f"uav{i + 1}"}
        last = rows[-1]
        assert (float(last["x_m"]), float(last["y_m"]), float(last["psi_rad"])) == \
            pytest.approx((x, y, psi), abs=1e-3)


@pytest.mark.process
@pytest.mark.parametrize(("text", "needle"), [
    ("- 0,0,0,0\n- 1,2,3\n", "entry 1 ('1,2,3')"),
    ("- 0,0,0,0\n- [1, 2, nan, 0]\n", "entry 1"),
    ("- 0,0,0,0\n", "1 entries for --count 2"),
    ("x: 1\n", "expected a list"),
])
def test_bad_starts_entry_is_one_line_naming_it(tmp_path: Path, text: str, needle: str) -> None:
    starts = tmp_path / "starts.yaml"
    starts.write_text(text, encoding="utf-8")
    proc = subprocess.run([sys.executable, "-m", "sim.stub", "--count", "2", "--starts",
                           str(starts), "--no-gcs"], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=60, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and str(starts) in lines[0], proc.stderr
