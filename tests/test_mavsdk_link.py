"""The MAVSDK link (companion.vehicle.mavsdk_session, ``driver: mavsdk``) against the stub.

The session tests run MavsdkSession in-process against a multicopter stub process, through a
UDP relay that decodes what MAVSDK sends (identity, type_mask, when the stream stops); they
drive the lifecycle as the fleet service's tick does. The acceptance test (the paper
scenario on the MAVSDK link) is tests/test_mavsdk_paper.py.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import Counter
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from companion.adapters import Setpoint, make_adapter
from companion.clock import MissionClock
from companion.config.companion import OffboardConfig, VehicleLinkConfig, WatchdogConfig
from companion.config.geo import GeoOrigin
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.enums import TYPE_MASK_VELOCITY_YAW, MavCmd, MavResult
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.px4_modes import Px4AutoSubMode, Px4MainMode
from companion.vehicle.factory import make_session
from companion.vehicle.lifecycle import Phase
from companion.vehicle.mavsdk_session import MavsdkSession
from companion.vehicle.session import VehicleUnreachableError
from sim.fleet.ports import free_udp_port
from tests.helpers.mav_client import MavClient
from tests.helpers.stub import PX4_FLEET_PARAMS, StubHandle, start_stub

pytestmark = pytest.mark.process

TICK_S = 0.05
"""The service's tick at its default 20 Hz (mission s; the session tests run at time scale 1)."""


# -- a relay that decodes what MAVSDK sends -------------------------------------------------


@dataclass
class Relay:
    """UDP relay between a stub (which sends to ``port``) and MAVSDK (listening on
    ``mavsdk_port``); decodes MAVSDK -> stub with the project's codec."""

    mavsdk_port: int
    port: int = 0
    sources: Counter[tuple[int, int]] = field(default_factory=Counter)
    kinds: Counter[str] = field(default_factory=Counter)
    messages: list[tuple[float, MAVLinkMessage]] = field(default_factory=list)
    _codec: MavlinkCodec = field(default_factory=lambda: MavlinkCodec(0, 0))
    _transports: list[asyncio.DatagramTransport] = field(default_factory=list)

    def of(self, kind: str) -> list[tuple[float, MAVLinkMessage]]:
        return [(t, m) for t, m in self.messages if m.get_type() == kind]

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        stub_addr: list[tuple[str, int]] = []
        relay = self

        class FromStub(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                stub_addr[:] = [addr]
                to_stub.sendto(data, ("127.0.0.1", relay.mavsdk_port))  # out via the other socket

        class FromMavsdk(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                now = time.monotonic()
                for msg in relay._codec.decode(data).messages:
                    relay.sources[(msg.get_srcSystem(), msg.get_srcComponent())] += 1
                    relay.kinds[msg.get_type()] += 1
                    relay.messages.append((now, msg))
                if stub_addr:
                    from_stub.sendto(data, stub_addr[0])

        from_stub, _ = await loop.create_datagram_endpoint(FromStub,
                                                           local_addr=("127.0.0.1", 0))
        to_stub, _ = await loop.create_datagram_endpoint(FromMavsdk,
                                                         local_addr=("127.0.0.1", 0))
        self._transports = [from_stub, to_stub]
        self.port = from_stub.get_extra_info("sockname")[1]

    def close(self) -> None:
        for tr in self._transports:
            tr.close()


# -- the session under test, driven like the service's tick ----------------------------------


@dataclass
class Rig:
    session: MavsdkSession
    relay: Relay
    stub: StubHandle
    clock: MissionClock
    events: list[tuple[float, str, dict[str, Any]]]

    def event_names(self) -> list[str]:
        return [e[1] for e in self.events]

    async def tick(self, setpoint: Setpoint | None) -> bool:
        """One service tick for this vehicle; True when a setpoint was handed over."""
        s = self.session
        t = self.clock.mission_time_s()
        # as the service: armed and airborne only
        blocker = s.telemetry.engage_blocker(time.monotonic(), self.clock.time_scale)
        blocked = None if blocker is None else blocker.reason
        decision = s.lifecycle.decide(t, setpoint is not None, blocked,
                                      blocker is not None and blocker.final)
        if blocked == "disarmed" and s.lifecycle.phase == Phase.READY:
            s.request_arm()  # the stub starts frozen in the air, disarmed
        sending = decision.send_setpoint and setpoint is not None
        if sending and setpoint is not None:
            assert s.send_setpoint(setpoint) is not None
        s.on_tick(t, sending)
        if decision.request_offboard:
            s.request_offboard()
        await asyncio.sleep(TICK_S)
        return sending

    async def fly_until(self, setpoint: Setpoint | None, cond: Any, timeout_s: float,
                        what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what}; events {self.event_names()}")
            await self.tick(setpoint)


@contextlib.asynccontextmanager
async def rig(tmp_path: Path, *, sysid: int = 1, stub_sysid: int | None = None,
              dry_run: bool = False, resume: str = "never", connect_timeout_s: float = 15.0,
              gcs_port: int | None = None) -> AsyncIterator[Rig]:
    """A multicopter stub, frozen in the air until OFFBOARD (as the launcher starts it), behind
    a relay, and a MavsdkSession for it (time scale 1)."""
    relay = Relay(free_udp_port())
    await relay.start()
    extra = ["--start=0,0,50,0", "--frozen-until-offboard", *PX4_FLEET_PARAMS]
    if stub_sysid is not None:
        extra += ["--sysid", str(stub_sysid)]
    stub = start_stub(api_remote_port=relay.port, log_dir=tmp_path / "stub", extra=tuple(extra),
                      gcs_remote_port=gcs_port)
    clock = MissionClock.starting_now(1.0)
    events: list[tuple[float, str, dict[str, Any]]] = []
    session = make_session(
        "mavsdk",
        config=VehicleLinkConfig(name="uav1", link=f"udpin://127.0.0.1:{relay.mavsdk_port}",
                                 sysid=sysid, stub=True, driver="mavsdk"),
        index=0, origin=GeoOrigin(), clock=clock, adapter=make_adapter("px4-multicopter"),
        offboard=OffboardConfig(resume=resume),
        watchdogs=WatchdogConfig(connect_timeout_s=connect_timeout_s), dry_run=dry_run,
        on_event=lambda s, text, f: events.append((clock.mission_time_s(), text, f)))
    assert isinstance(session, MavsdkSession)
    try:
        await session.open()
        yield Rig(session, relay, stub, clock, events)
    finally:
        await session.close()
        stub.stop()
        relay.close()


def northeast(speed_m_s: float = 2.0) -> Setpoint:
    """Velocity north-east at ``speed_m_s`` per axis, desired heading north-east (ENU pi/4)."""
    return Setpoint(east_m_s=speed_m_s, north_m_s=speed_m_s, up_m_s=0.0, turn_rate_rad_s=0.0,
                    heading_rad=math.pi / 4, airspeed_m_s=speed_m_s * math.sqrt(2))


# -- the session ----------------------------------------------------------------------------


async def test_mavsdk_session_flies_the_stub_and_stale_data_ends_its_stream(
        tmp_path: Path) -> None:
    async with rig(tmp_path) as r:
        s = r.session
        await s.wait_connected()
        await r.fly_until(None, lambda: s.telemetry.position is not None
                          and s.telemetry.heading_rad is not None
                          and s.telemetry.airspeed_m_s is not None, 10.0, "telemetry")
        tel = s.telemetry
        assert tel.autopilot == 12 and tel.vehicle_type == 2  # PX4, quadrotor
        assert tel.px4_mode == (Px4MainMode.AUTO, Px4AutoSubMode.LOITER) and not tel.armed
        assert tel.position is not None
        assert abs(tel.position.x_m) < 0.5 and abs(tel.position.y_m) < 0.5
        assert tel.position.h_m == pytest.approx(50.0, abs=0.5)
        assert s.lifecycle.phase == Phase.READY

        rates = await s.request_rates({"GLOBAL_POSITION_INT": 25.0, "ATTITUDE": 25.0,
                                       "LOCAL_POSITION_NED": 0.0,
                                       "POSITION_TARGET_LOCAL_NED": 0.0})
        assert rates == {"GLOBAL_POSITION_INT": "SUCCESS", "ATTITUDE": "SUCCESS",
                         "LOCAL_POSITION_NED": "SUCCESS",
                         "POSITION_TARGET_LOCAL_NED": "no MAVSDK setter"}
        intervals = {int(m.param1): m.param2 for _, m in r.relay.of("COMMAND_LONG")
                     if m.command == MavCmd.SET_MESSAGE_INTERVAL}
        assert intervals[33] == pytest.approx(40000.0) and intervals[30] == pytest.approx(40000.0)
        assert intervals[32] == -1.0  # "off" (MAVSDK's 0 would be "default rate")

        params = await s.read_params(["COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_XY_VEL_MAX",
                                      "NO_SUCH_PARAM"], timeout_s=1.0)
        assert params == {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5.0, "MPC_XY_VEL_MAX": 12.0}
        s.apply_preflight(params)
        # the release from MAVSDK's Info plugin (the stub's AUTOPILOT_VERSION), no mode list
        assert await s.identify() == (FirmwareVersion(1, 18, 0), None)
        assert s.lifecycle.loss_timeout_s == 1.0
        assert s.lifecycle.loss_modes == ((Px4MainMode.AUTO, Px4AutoSubMode.LOITER),)

        # Stream, arm, OFFBOARD, fly north-east.
        await r.fly_until(northeast(), lambda: s.lifecycle.phase == Phase.OFFBOARD, 10.0,
                          "offboard confirmed")
        assert tel.in_offboard and tel.armed
        assert ("arm", {"result": "SUCCESS"}) in [(e[1], e[2]) for e in r.events]
        requested = [e[2] for e in r.events if e[1] == "OFFBOARD requested"]
        assert requested and requested[0]["result"] == "SUCCESS"
        assert tel.position is not None
        x0, y0 = tel.position.x_m, tel.position.y_m
        for _ in range(int(3.0 / TICK_S)):
            await r.tick(northeast())
        assert tel.position is not None
        assert tel.position.vx_m_s == pytest.approx(2.0, abs=0.3)
        assert tel.position.vy_m_s == pytest.approx(2.0, abs=0.3)
        assert tel.position.x_m - x0 == pytest.approx(6.0, abs=1.5)
        assert tel.position.y_m - y0 == pytest.approx(6.0, abs=1.5)
        assert tel.heading_rad == pytest.approx(math.pi / 4, abs=0.05)  # absolute yaw held

        # What MAVSDK sent: all as (sysid, 191); HEARTBEAT type ONBOARD_CONTROLLER; the
        # setpoints LOCAL_NED, type_mask 2503 (velocity + absolute yaw), yaw = NED pi/4.
        assert set(r.relay.sources) == {(1, 191)}
        beats = {(m.type, m.autopilot) for _, m in r.relay.of("HEARTBEAT")}
        assert beats == {(18, 8)}
        setpoints = r.relay.of("SET_POSITION_TARGET_LOCAL_NED")
        assert {(m.coordinate_frame, m.type_mask) for _, m in setpoints} == {
            (1, TYPE_MASK_VELOCITY_YAW)}
        last = setpoints[-1][1]
        assert (last.vx, last.vy, last.vz) == pytest.approx((2.0, 2.0, 0.0), abs=1e-5)
        assert last.yaw == pytest.approx(math.pi / 4, abs=1e-5)
        assert (last.target_system, last.target_component) == (1, 1)
        texts = [bytes(m.text).decode() if isinstance(m.text, bytes) else m.text
                 for _, m in r.relay.of("STATUSTEXT")]
        assert any("uav1: offboard confirmed" in t for t in texts)

        # Stale data: nothing is sent, the stream ends at once (MAVSDK would go on re-sending
        # the last setpoint at 20 Hz), and the stub's own offboard-loss failsafe acts.
        assert not await r.tick(None)
        t_stale = time.monotonic()
        await r.fly_until(None, lambda: s.streams_stopped == 1, 2.0, "stream stopped")
        await r.fly_until(None, lambda: s.lifecycle.phase == Phase.HELD, 5.0,
                          "offboard lost (own loss), not resuming")
        for _ in range(10):
            await r.tick(None)
    late = [t for t, _ in r.relay.of("SET_POSITION_TARGET_LOCAL_NED") if t > t_stale + 0.05]
    assert late == []
    assert "setpoint stream stopped" in r.event_names()
    assert "offboard lost after the companion stopped streaming; not resuming" in \
        r.event_names()
    assert not any("takeover" in e for e in r.event_names())
    # The companion commanded no mode change of its own after the stream stopped.
    modes = [m for t, m in r.relay.of("COMMAND_LONG")
             if m.command == MavCmd.DO_SET_MODE and t > t_stale]
    assert modes == []
    summary = r.stub.summary()
    loss = summary["offboard_loss_events"]
    assert len(loss) == 1 and loss[0]["action"] == "hold"
    exit_ = [tr for tr in summary["mode_transitions"] if tr["from_mode"] == "OFFBOARD"]
    assert exit_[0]["to_mode"] == "LOITER" and exit_[0]["reason"] == "offboard_loss"
    assert not [k for k in summary["rejected_by_reason"] if "setpoint" in k]


async def test_resume_after_own_loss_and_end_of_mission_hold(tmp_path: Path) -> None:
    async with rig(tmp_path, resume="after-own-loss") as r:
        s = r.session
        await s.wait_connected()
        await r.fly_until(northeast(), lambda: s.lifecycle.phase == Phase.OFFBOARD, 15.0,
                          "offboard confirmed")
        await r.fly_until(None, lambda: s.lifecycle.phase == Phase.PAUSED
                          and not s.telemetry.in_offboard, 5.0, "own loss")
        await r.fly_until(northeast(), lambda: s.lifecycle.phase == Phase.OFFBOARD, 10.0,
                          "back in offboard")
        assert s.streams_stopped == 1
        requested = [e[2]["result"] for e in r.events if e[1] == "OFFBOARD requested"]
        assert requested[-1] == "SUCCESS" and len(requested) >= 2
        await s.end_of_mission("hold")
        ends = [e[2] for e in r.events if e[1] == "end of mission"]
        assert ends == [{"action": "hold", "result": "SUCCESS"}]
        assert s.streams_stopped == 2
        await r.fly_until(None, lambda: s.telemetry.px4_mode == (
            Px4MainMode.AUTO, Px4AutoSubMode.LOITER), 3.0, "Hold")
        t_end = time.monotonic()
        await asyncio.sleep(0.3)
    assert [t for t, _ in r.relay.of("SET_POSITION_TARGET_LOCAL_NED") if t > t_end] == []
    transitions = [(tr["from_mode"], tr["to_mode"], tr["reason"])
                   for tr in r.stub.summary()["mode_transitions"]]
    assert transitions[-1] == ("OFFBOARD", "LOITER", "command")
    assert ("OFFBOARD", "LOITER", "offboard_loss") in transitions


async def test_a_takeover_is_never_fought(tmp_path: Path) -> None:
    """A ground station switches the vehicle to Hold while the companion streams: the session
    stops its stream and sends no mode command of its own (offboard.stop() would command
    Hold: here the pilot's mode happens to be Hold too, so the commands are what is checked)."""
    gcs = await MavClient.open()
    try:
        async with rig(tmp_path, gcs_port=gcs.port) as r:
            s = r.session
            await s.wait_connected()
            await r.fly_until(northeast(), lambda: s.lifecycle.phase == Phase.OFFBOARD, 15.0,
                              "offboard confirmed")
            assert gcs.link is not None
            gcs.link.remote = ("127.0.0.1", r.stub.gcs_port)
            ack = await gcs.command(1, MavCmd.DO_SET_MODE, 1, Px4MainMode.AUTO,
                                    Px4AutoSubMode.LOITER)
            assert ack.result == MavResult.ACCEPTED
            t_takeover = time.monotonic()
            await r.fly_until(northeast(), lambda: s.lifecycle.phase == Phase.TAKEN_OVER, 5.0,
                              "takeover")
            for _ in range(20):
                assert not await r.tick(northeast())
            await s.end_of_mission("hold")
    finally:
        gcs.close()
    assert s.streams_stopped == 1
    late = [t for t, _ in r.relay.of("SET_POSITION_TARGET_LOCAL_NED") if t > t_takeover + 1.5]
    assert late == []
    modes = [m for t, m in r.relay.of("COMMAND_LONG")
             if m.command == MavCmd.DO_SET_MODE and t > t_takeover]
    assert modes == []
    transitions = [(tr["from_mode"], tr["to_mode"], tr["reason"])
                   for tr in r.stub.summary()["mode_transitions"]]
    assert transitions[-1] == ("OFFBOARD", "LOITER", "command")  # the ground station's


async def test_dry_run_commands_nothing(tmp_path: Path) -> None:
    async with rig(tmp_path, dry_run=True) as r:
        s = r.session
        await s.wait_connected()
        assert await s.request_rates({"GLOBAL_POSITION_INT": 25.0}) == {}
        assert "COM_OF_LOSS_T" in await s.read_params(["COM_OF_LOSS_T"])
        for _ in range(int(2.0 / TICK_S)):
            t = r.clock.mission_time_s()
            decision = s.lifecycle.decide(t, True)
            sent = s.send_setpoint(northeast())
            assert sent is not None and sent["dry_run"] and sent["yaw_deg"] == 45.0
            s.on_tick(t, decision.send_setpoint)
            if decision.request_offboard:
                s.request_offboard()
            await asyncio.sleep(TICK_S)
        await s.end_of_mission("hold")
    summary = r.stub.summary()
    received = summary["received_by_type"]
    assert "SET_POSITION_TARGET_LOCAL_NED" not in received
    # MAVSDK's own read-only requests only (REQUEST_MESSAGE: AUTOPILOT_VERSION, HOME_POSITION).
    assert set(summary["commands_by_id"]) <= {str(int(MavCmd.REQUEST_MESSAGE))}, summary
    assert received.get("HEARTBEAT", 0) > 0
    assert summary["final_state"]["mode"] == "LOITER" and not summary["final_state"]["armed"]


async def test_wrong_sysid_is_unreachable_with_a_hint(tmp_path: Path) -> None:
    async with rig(tmp_path, stub_sysid=7, connect_timeout_s=2.0) as r:
        with pytest.raises(VehicleUnreachableError, match="heard autopilot sysid 7 instead"):
            await r.session.wait_connected()
