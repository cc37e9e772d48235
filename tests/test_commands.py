"""companion.vehicle.commands.CommandClient over real UDP: result codes from a stub (ARM
accepted and refused, modes, rates), no answer -> None after 4 attempts counted on a socket,
increasing confirmation, mission-time timeouts, IN_PROGRESS, foreign ACKs, concurrency.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field

import pytest

from companion.clock import MissionClock
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import MavCmd, MavModeFlag, MavResult, MsgId
from companion.mavlink.link import MavlinkLink
from companion.mavlink.links import open_link
from companion.mavlink.px4_modes import HOLD, OFFBOARD
from companion.mavlink.udp import Address, UdpLink
from companion.mavlink.url import parse_link_url
from companion.vehicle.commands import CommandClient
from sim.fleet.ports import free_udp_port
from sim.net import LOOPBACK
from tests.helpers.stub import StubFactory
from tests.test_links import wait_until

COMPANION = (1, 191)
R = MavResult


def ack(codec: MavlinkCodec, command: int, result: int, *, progress: int = 0,
        target: tuple[int, int] = COMPANION) -> MAVLinkMessage:
    return codec.encoder.command_ack_encode(command, result, progress, 0, *target)


# -- a scripted autopilot ----------------------------------------------------------------------

Reply = tuple[float, UdpLink, MAVLinkMessage]
"""(wall delay, the link to send it from, the message)."""
Policy = Callable[[MAVLinkMessage, int, "FakeAutopilot"], list[Reply]]


@dataclass
class FakeAutopilot:
    """Logs every COMMAND_LONG it gets (with arrival time) and answers as ``policy`` says;
    ``other`` is a second socket with compid 2 for answers from the wrong component."""

    policy: Policy
    link: UdpLink | None = None
    other: UdpLink | None = None
    commands: list[tuple[float, MAVLinkMessage]] = field(default_factory=list)
    replies_sent: list[tuple[float, MAVLinkMessage]] = field(default_factory=list)

    async def open(self) -> None:
        self.link = await UdpLink.open(MavlinkCodec(1, 1), (LOOPBACK, 0), self._on_message)
        self.other = await UdpLink.open(MavlinkCodec(1, 2), (LOOPBACK, 0))

    @property
    def codec(self) -> MavlinkCodec:
        assert self.link is not None
        return self.link.codec

    @property
    def port(self) -> int:
        assert self.link is not None and self.link.local_address is not None
        return self.link.local_address[1]

    def close(self) -> None:
        for link in (self.link, self.other):
            if link is not None:
                link.close()

    def _on_message(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if msg.get_type() != "COMMAND_LONG":
            return
        self.commands.append((time.monotonic(), msg))
        loop = asyncio.get_running_loop()
        for delay_s, via, reply in self.policy(msg, len(self.commands), self):
            loop.call_later(delay_s, self._reply, via, reply, addr)

    def _reply(self, via: UdpLink, reply: MAVLinkMessage, addr: Address) -> None:
        self.replies_sent.append((time.monotonic(), reply))
        via.send_to(reply, addr)

    @property
    def confirmations(self) -> list[int]:
        return [int(m.confirmation) for _, m in self.commands]


def silent(msg: MAVLinkMessage, n: int, ap: FakeAutopilot) -> list[Reply]:
    return []


@dataclass
class Rig:
    link: MavlinkLink
    codec: MavlinkCodec

    def client(self, **kwargs: object) -> CommandClient:
        client = CommandClient(self.link.send, self.codec.encoder, target_system=1,
                               **kwargs)  # type: ignore[arg-type]
        self.link.on_message = client.on_message
        return client


async def udpout_rig(port: int) -> Rig:
    codec = MavlinkCodec(*COMPANION)
    link = await open_link(parse_link_url(f"udpout://{LOOPBACK}:{port}"), codec, name="uav1")
    return Rig(link, codec)


@pytest.fixture
async def fake() -> AsyncIterator[FakeAutopilot]:
    ap = FakeAutopilot(silent)
    await ap.open()
    yield ap
    ap.close()


@pytest.fixture
async def fake_rig(fake: FakeAutopilot) -> AsyncIterator[Rig]:
    rig = await udpout_rig(fake.port)
    yield rig
    await rig.link.close()


async def stub_rig(stub_factory: StubFactory, *extra: str) -> Rig:
    """A companion-side udpin link that a fresh stub streams to (the peer is known once it has
    heard from the stub)."""
    port = free_udp_port()
    codec = MavlinkCodec(*COMPANION)
    link = await open_link(parse_link_url(f"udpin://{LOOPBACK}:{port}"), codec, name="uav1")
    stub_factory(api_remote_port=port, extra=extra)
    await wait_until(lambda: link.stats.messages_in > 0, timeout_s=15.0)
    return Rig(link, codec)


# -- against the stub --------------------------------------------------------------------------

@pytest.mark.process
async def test_result_codes_from_the_stub(stub_factory: StubFactory) -> None:
    rig = await stub_rig(stub_factory)
    client = rig.client()
    try:
        armed = await client.arm()
        assert armed.accepted and armed.result is R.ACCEPTED and armed.answered
        assert armed.attempts >= 1 and armed.elapsed_s >= 0
        assert (await client.set_mode_px4(HOLD.main, HOLD.sub, armed=True)).accepted
        offboard = await client.set_mode_px4(OFFBOARD.main, OFFBOARD.sub, armed=True)
        assert offboard.result is R.TEMPORARILY_REJECTED  # no setpoint stream: PX4 refuses
        unknown_mode = await client.set_mode_px4(99)
        assert unknown_mode.result is R.TEMPORARILY_REJECTED and not unknown_mode.accepted
        assert (await client.request_message_interval(MsgId.ATTITUDE, 5.0)).accepted
        denied = await client.request_message_interval(MsgId.AUTOPILOT_VERSION, 1.0)
        assert denied.result is R.DENIED and denied.result_name == "DENIED"
        assert (await client.command_long(31999)).result is R.UNSUPPORTED
        assert (await client.arm(False)).accepted
        assert client.stats.timeouts == 0 and client.pending_commands == []
    finally:
        await rig.link.close()


@pytest.mark.process
async def test_arm_refused_is_surfaced_not_retried(stub_factory: StubFactory) -> None:
    rig = await stub_rig(stub_factory, "--arm-delay", "1000")
    client = rig.client()
    try:
        refused = await client.arm()
        assert refused.result is R.TEMPORARILY_REJECTED and not refused.accepted
        assert refused.result_name == "TEMPORARILY_REJECTED"
    finally:
        await rig.link.close()


@pytest.mark.process
async def test_concurrent_commands_against_the_stub(stub_factory: StubFactory) -> None:
    rig = await stub_rig(stub_factory)
    client = rig.client()
    try:
        results = await asyncio.gather(
            client.arm(),
            client.request_message_interval(MsgId.ATTITUDE, 10.0),
            client.request_message_interval(MsgId.LOCAL_POSITION_NED, 20.0),  # same id: queued
            client.request_message(MsgId.HOME_POSITION),
            client.set_mode_px4(HOLD.main, HOLD.sub))
        assert [r.result for r in results] == [R.ACCEPTED] * 5
        assert [r.command for r in results] == [MavCmd.COMPONENT_ARM_DISARM,
                                                MavCmd.SET_MESSAGE_INTERVAL,
                                                MavCmd.SET_MESSAGE_INTERVAL,
                                                MavCmd.REQUEST_MESSAGE, MavCmd.DO_SET_MODE]
    finally:
        await rig.link.close()


# -- against a scripted autopilot --------------------------------------------------------------

async def test_no_answer_gives_none_after_four_attempts(fake: FakeAutopilot,
                                                        fake_rig: Rig) -> None:
    client = fake_rig.client()  # time scale 1: 0.5 s per attempt
    start = time.monotonic()
    result = await client.arm()
    wall_s = time.monotonic() - start
    assert result.result is None and not result.answered and result.result_name == "NO_ANSWER"
    assert result.attempts == 4 and len(fake.commands) == 4
    assert fake.confirmations == [0, 1, 2, 3]
    first = fake.commands[0][1]
    assert (first.target_system, first.target_component) == (1, 1)
    assert (first.command, first.param1) == (MavCmd.COMPONENT_ARM_DISARM, 1.0)
    assert result.elapsed_s >= 2.0 and wall_s >= 2.0  # four 0.5 s waits, none cut short
    assert client.stats.timeouts == 1


@pytest.mark.parametrize(("scale", "wall_per_attempt_s"), [(10.0, 0.05), (1000.0, 0.02)])
async def test_timeout_is_mission_time_with_a_wall_floor(
        fake: FakeAutopilot, fake_rig: Rig, scale: float, wall_per_attempt_s: float) -> None:
    clock = MissionClock.starting_now(scale)
    client = fake_rig.client(clock=clock)
    assert client.wall_timeout_s(0.5) == pytest.approx(wall_per_attempt_s)
    start = time.monotonic()
    result = await client.command_long(MavCmd.REQUEST_MESSAGE, 148)
    wall_s = time.monotonic() - start
    assert result.result is None and result.attempts == 4 and len(fake.commands) == 4
    assert wall_s >= 4 * wall_per_attempt_s  # the wall floor held on every attempt
    assert result.elapsed_s == pytest.approx(wall_s * scale, rel=0.2)
    assert fake.confirmations == [0, 1, 2, 3]


async def test_retries_carry_increasing_confirmation(fake: FakeAutopilot,
                                                     fake_rig: Rig) -> None:
    def third_time_lucky(msg: MAVLinkMessage, n: int, ap: FakeAutopilot) -> list[Reply]:
        assert ap.link is not None
        return [(0.0, ap.link, ack(ap.codec, msg.command, R.DENIED))] if n >= 3 else []

    fake.policy = third_time_lucky
    client = fake_rig.client(time_scale=2.0)  # 0.25 s wall per attempt
    result = await client.command_long(MavCmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 500.0)
    assert result.result is R.DENIED and not result.accepted
    assert result.attempts == len(fake.commands) >= 3
    assert fake.confirmations == list(range(result.attempts))
    assert all(m.param7 == 500.0 for _, m in fake.commands)


async def test_in_progress_extends_the_wait_without_resending(fake: FakeAutopilot,
                                                              fake_rig: Rig) -> None:
    def slow(msg: MAVLinkMessage, n: int, ap: FakeAutopilot) -> list[Reply]:
        assert ap.link is not None
        return [(0.0, ap.link, ack(ap.codec, msg.command, R.IN_PROGRESS, progress=40)),
                (0.75, ap.link, ack(ap.codec, msg.command, R.ACCEPTED, progress=100))]

    fake.policy = slow
    client = fake_rig.client(time_scale=2.0)  # normal timeout 0.25 s wall, final at 0.75 s
    result = await client.command_long(MavCmd.NAV_TAKEOFF)
    assert result.result is R.ACCEPTED and result.attempts == 1 and len(fake.commands) == 1
    assert result.progress == 40 and result.elapsed_s >= 1.5


async def test_in_progress_without_a_final_answer(fake: FakeAutopilot, fake_rig: Rig) -> None:
    def stuck(msg: MAVLinkMessage, n: int, ap: FakeAutopilot) -> list[Reply]:
        assert ap.link is not None
        return [(0.0, ap.link, ack(ap.codec, msg.command, R.IN_PROGRESS, progress=255))]

    fake.policy = stuck
    client = fake_rig.client(time_scale=4.0)  # 3 s mission in progress -> 0.75 s wall
    result = await client.command_long(MavCmd.NAV_TAKEOFF)
    assert result.result is R.IN_PROGRESS and result.progress is None
    assert result.attempts == 1 and result.elapsed_s >= 3.0


async def test_acks_from_others_or_for_others_are_ignored(fake: FakeAutopilot,
                                                          fake_rig: Rig) -> None:
    def confusing(msg: MAVLinkMessage, n: int, ap: FakeAutopilot) -> list[Reply]:
        assert ap.link is not None and ap.other is not None
        cmd = int(msg.command)
        return [(0.0, ap.other, ack(ap.other.codec, cmd, R.ACCEPTED)),        # compid 2
                (0.0, ap.link, ack(ap.codec, cmd, R.ACCEPTED, target=(99, 191))),
                (0.0, ap.link, ack(ap.codec, cmd, R.ACCEPTED, target=(1, 190))),
                (0.0, ap.link, ack(ap.codec, cmd + 1, R.ACCEPTED)),            # other command
                (0.1, ap.link, ack(ap.codec, cmd, R.FAILED, target=(0, 0)))]   # broadcast: ours

    fake.policy = confusing
    client = fake_rig.client()
    result = await client.command_long(MavCmd.NAV_LAND)
    assert result.result is R.FAILED and result.attempts == 1
    assert client.stats.acks_foreign == 3 and client.stats.acks_unmatched == 1
    assert client.stats.acks_matched == 1


async def test_same_command_serialized_different_commands_concurrent(
        fake: FakeAutopilot, fake_rig: Rig) -> None:
    def delayed(msg: MAVLinkMessage, n: int, ap: FakeAutopilot) -> list[Reply]:
        assert ap.link is not None
        return [(0.3, ap.link, ack(ap.codec, msg.command, R.ACCEPTED))]

    fake.policy = delayed
    client = fake_rig.client()  # 0.5 s timeout > 0.3 s answer delay
    start = time.monotonic()
    results = await asyncio.gather(
        client.request_message_interval(MsgId.ATTITUDE, 50.0),
        client.request_message_interval(MsgId.GLOBAL_POSITION_INT, 10.0),
        client.arm())
    wall_s = time.monotonic() - start
    assert all(r.accepted and r.attempts == 1 for r in results)
    by_kind = [(int(m.command), m.param1, t) for t, m in fake.commands]
    assert len(by_kind) == 3
    interval_sends = [(p1, t) for c, p1, t in by_kind if c == MavCmd.SET_MESSAGE_INTERVAL]
    arm_send = next(t for c, _, t in by_kind if c == MavCmd.COMPONENT_ARM_DISARM)
    assert [p1 for p1, _ in interval_sends] == [MsgId.ATTITUDE, MsgId.GLOBAL_POSITION_INT]
    first_ack_t = next(t for t, m in fake.replies_sent
                       if m.command == MavCmd.SET_MESSAGE_INTERVAL)
    # the second SET_MESSAGE_INTERVAL waited for the first's ACK; ARM did not wait at all
    assert interval_sends[1][1] >= first_ack_t
    assert arm_send < first_ack_t
    assert wall_s >= 0.6  # two answer delays back to back (elapsed_s excludes the queueing)


def test_set_mode_and_interval_parameters() -> None:
    sent: list[MAVLinkMessage] = []
    codec = MavlinkCodec(*COMPANION)

    def send(msg: MAVLinkMessage) -> bool:
        sent.append(msg)
        return True

    client = CommandClient(send, codec.encoder, target_system=3, time_scale=1000.0)

    async def run() -> None:
        await client.set_mode_px4(OFFBOARD.main, OFFBOARD.sub, armed=True)
        await client.request_message_interval(MsgId.ATTITUDE, 50.0)
        await client.request_message_interval(MsgId.ATTITUDE, 0.0)

    asyncio.run(run())
    mode, rate, off = sent[0], sent[4], sent[8]  # 4 attempts each: nobody answers
    assert (mode.target_system, mode.target_component, mode.command) == (3, 1, 176)
    assert mode.param1 == MavModeFlag.CUSTOM_MODE_ENABLED | MavModeFlag.SAFETY_ARMED
    assert (mode.param2, mode.param3) == (6.0, 0.0)  # unpacked main/sub, not custom_mode
    assert (rate.param1, rate.param2) == (MsgId.ATTITUDE, 20000.0)  # µs
    assert off.param2 == -1.0
    assert sent[0].get_type() == "COMMAND_LONG" and isinstance(sent[0],
                                                              mavlink2.MAVLink_message)
    with pytest.raises(ValueError, match="rate"):
        asyncio.run(client.request_message_interval(MsgId.ATTITUDE, -1.0))
