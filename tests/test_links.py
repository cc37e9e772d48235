"""companion.mavlink.links over real sockets and ptys: udpin/udpout against a stub, TCP against
an in-test MAVLink server (1-byte writes, line noise, a restart), serial through
``sim.serial_bridge`` to a stub, one-line open errors, and the stream parser under noise.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import time
from collections import defaultdict
from collections.abc import AsyncIterator, Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import MavCmd, MavResult
from companion.mavlink.link import LinkError, MavlinkLink
from companion.mavlink.links import UdpMavlinkLink, open_link
from companion.mavlink.serial_link import SerialMavlinkLink
from companion.mavlink.stream import StreamParser, TcpMavlinkLink
from companion.mavlink.url import parse_link_url
from sim.fleet.ports import free_udp_port
from sim.net import LOOPBACK
from tests.helpers.processes import ChildProcess, python_module
from tests.helpers.stub import StubFactory

COMPANION_COMPID = 191
FAST = ("--time-scale", "10")  # stub heartbeats at 10 Hz wall: quicker waits
Predicate = Callable[[MAVLinkMessage], bool]


class Inbox:
    """Collects a link's messages; ``await inbox.wait_for(kind, pred)`` for one to arrive."""

    def __init__(self) -> None:
        self.messages: defaultdict[str, list[MAVLinkMessage]] = defaultdict(list)
        self._event = asyncio.Event()

    def __call__(self, msg: MAVLinkMessage) -> None:
        self.messages[msg.get_type()].append(msg)
        self._event.set()

    def count(self, kind: str) -> int:
        return len(self.messages[kind])

    async def wait_for(self, kind: str, pred: Predicate | None = None,
                       timeout_s: float = 15.0, after: int = 0) -> MAVLinkMessage:
        """The first ``kind`` message (from index ``after`` on) for which ``pred`` holds."""
        deadline = time.monotonic() + timeout_s
        while True:
            for msg in self.messages[kind][after:]:
                if pred is None or pred(msg):
                    return msg
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {kind} within {timeout_s} s; got "
                                   f"{ {k: len(v) for k, v in self.messages.items()} }")
            self._event.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._event.wait(), min(left, 0.2))


async def wait_until(cond: Callable[[], bool], timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError("condition not met in time")
        await asyncio.sleep(0.02)


def companion_heartbeat(codec: MavlinkCodec) -> MAVLinkMessage:
    return codec.encoder.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                                          mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                          mavlink2.MAV_STATE_ACTIVE)


def request_version(codec: MavlinkCodec, sysid: int) -> MAVLinkMessage:
    return codec.encoder.command_long_encode(sysid, 1, MavCmd.REQUEST_MESSAGE, 0,
                                             mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                             0, 0, 0, 0, 0, 0)


def is_autopilot(sysid: int) -> Predicate:
    return lambda m: (m.get_srcSystem(), m.get_srcComponent()) == (sysid, 1)


async def exchange_with_stub(link: MavlinkLink, inbox: Inbox, codec: MavlinkCodec,
                             sysid: int) -> None:
    """Our HEARTBEAT and a COMMAND_LONG out; the stub's HEARTBEAT and the ACK back."""
    await inbox.wait_for("HEARTBEAT", is_autopilot(sysid))
    assert link.send(companion_heartbeat(codec))
    assert link.send(request_version(codec, sysid))
    ack = await inbox.wait_for("COMMAND_ACK", lambda m: m.command == MavCmd.REQUEST_MESSAGE)
    assert ack.result == MavResult.ACCEPTED
    assert (ack.target_system, ack.target_component) == (sysid, COMPANION_COMPID)
    await inbox.wait_for("AUTOPILOT_VERSION")


# -- UDP ---------------------------------------------------------------------------------------

@pytest.mark.process
async def test_udpin_exchanges_heartbeats_with_stub(stub_factory: StubFactory) -> None:
    port = free_udp_port()
    codec = MavlinkCodec(1, COMPANION_COMPID)
    inbox = Inbox()
    frames: list[tuple[bytes, bool]] = []
    link = await open_link(parse_link_url(f"udpin://{LOOPBACK}:{port}"), codec, name="uav1",
                           on_message=inbox, on_frame=lambda f, out: frames.append((f, out)))
    try:
        assert isinstance(link, UdpMavlinkLink) and link.is_open
        assert not link.send(companion_heartbeat(codec)), "udpin has nobody to answer yet"
        stub = stub_factory(api_remote_port=port, extra=FAST)
        await exchange_with_stub(link, inbox, codec, stub.sysid)
        assert link.stats.messages_in >= 3 and link.stats.messages_out == 2
        assert any(out for _, out in frames) and any(not out for _, out in frames)
        assert sum(1 for _, out in frames if not out) == link.stats.messages_in
    finally:
        await link.close()
    assert not link.is_open
    stub.stop()
    assert stub.summary()["received_by_type"]["HEARTBEAT"] >= 1


@pytest.mark.process
async def test_udpout_reaches_stub_at_a_fixed_address(stub_factory: StubFactory) -> None:
    # the stub's configured remote is a dead port: it answers us because we sent to it
    stub = stub_factory(api_remote_port=free_udp_port(), extra=FAST)
    codec = MavlinkCodec(1, COMPANION_COMPID)
    inbox = Inbox()
    link = await open_link(parse_link_url(f"udpout://{LOOPBACK}:{stub.api_port}"), codec,
                           name="uav1", on_message=inbox)
    try:
        assert link.send(companion_heartbeat(codec))  # a fixed remote: sendable at once
        await exchange_with_stub(link, inbox, codec, stub.sysid)
    finally:
        await link.close()


# -- TCP ---------------------------------------------------------------------------------------

NOISE = b"\x00\xfd\x05\x00\x00garbage\xfe\x10noise\x55" + bytes(range(0xF0, 0x100))
"""Line noise with false MAVLink 2 and 1 headers in it."""


class MavTcpServer:
    """An in-test TCP autopilot: sends heartbeats in 1-byte writes with noise between them,
    and decodes what the client sends with its own stream parser."""

    def __init__(self) -> None:
        self.codec = MavlinkCodec(1, 1)
        self.parser = StreamParser()
        self.received: list[MAVLinkMessage] = []
        self.rejects = 0
        self.connections = 0
        self.server: asyncio.Server | None = None
        self.writers: list[asyncio.StreamWriter] = []
        self.port = 0

    async def start(self, port: int = 0) -> None:
        self.server = await asyncio.start_server(self._serve, LOOPBACK, port)
        self.port = self.server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        assert self.server is not None
        self.server.close()
        for w in self.writers:
            w.close()
        self.writers.clear()
        await self.server.wait_closed()

    def heartbeat(self, custom_mode: int) -> bytes:
        return self.codec.pack(self.codec.encoder.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 1, custom_mode, 3))

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.connections += 1
        self.writers.append(writer)
        feeder = asyncio.create_task(self._feed(writer, generation=self.connections))
        try:
            while data := await reader.read(4096):
                decoded = self.parser.feed(data)
                self.received.extend(decoded.messages)
                self.rejects += len(decoded.rejects)
        except OSError:
            pass
        finally:
            feeder.cancel()
            with contextlib.suppress(asyncio.CancelledError, OSError):
                await feeder

    async def _feed(self, writer: asyncio.StreamWriter, generation: int) -> None:
        seq = 0
        while not writer.is_closing():
            frame = self.heartbeat(generation * 1000 + seq)
            seq += 1
            if seq % 3 == 0:  # a frame split into single bytes, each its own write
                for i in range(len(frame)):
                    writer.write(frame[i:i + 1])
                    await writer.drain()
                    await asyncio.sleep(0.001)
            else:
                writer.write(NOISE + frame[:7])
                await writer.drain()
                await asyncio.sleep(0.005)
                writer.write(frame[7:])
            await writer.drain()
            await asyncio.sleep(0.02)


@pytest.fixture
async def tcp_server() -> AsyncIterator[MavTcpServer]:
    server = MavTcpServer()
    await server.start()
    yield server
    with contextlib.suppress(Exception):
        await server.stop()


async def test_tcp_stream_split_frames_noise_and_reconnect(tcp_server: MavTcpServer) -> None:
    codec = MavlinkCodec(1, COMPANION_COMPID)
    inbox = Inbox()
    url = parse_link_url(f"tcp://{LOOPBACK}:{tcp_server.port}")
    link = await open_link(url, codec, name="uav1", on_message=inbox)
    assert isinstance(link, TcpMavlinkLink)
    try:
        await wait_until(lambda: inbox.count("HEARTBEAT") >= 12)
        modes = [int(m.custom_mode) for m in inbox.messages["HEARTBEAT"]]
        # every frame arrives, in order, whole: split ones, and those behind the noise
        assert modes[:12] == [1000 + i for i in range(12)]
        assert link.stats.rejects["bad_prefix"] > 0, "the noise is counted"
        assert link.send(companion_heartbeat(codec))
        await wait_until(lambda: len(tcp_server.received) >= 1)
        assert tcp_server.received[0].get_srcComponent() == COMPANION_COMPID

        # the autopilot side goes away: the link notices, keeps trying, comes back
        port = tcp_server.port
        await tcp_server.stop()
        await wait_until(lambda: not link.is_open, timeout_s=5.0)
        assert not link.send(companion_heartbeat(codec))
        await asyncio.sleep(0.8)  # at least one failed attempt (first retry after 0.5 s)
        await tcp_server.start(port)
        before = inbox.count("HEARTBEAT")
        await wait_until(lambda: link.is_open, timeout_s=10.0)
        await inbox.wait_for("HEARTBEAT", lambda m: m.custom_mode >= 2000, after=before)
        stats = link.stats
        assert (stats.connects, stats.disconnects) == (2, 1) and stats.connect_failures >= 1
        assert link.send(companion_heartbeat(codec))
        await wait_until(lambda: len(tcp_server.received) >= 2)
    finally:
        await link.close()
    assert not link.is_open


# -- serial (pty bridge) -----------------------------------------------------------------------

@pytest.mark.process
async def test_serial_link_through_pty_bridge_to_stub(stub_factory: StubFactory) -> None:
    bridge_port = free_udp_port()
    stub = stub_factory(api_remote_port=bridge_port, extra=FAST)
    bridge = ChildProcess(python_module("sim.serial_bridge",
                                        "--udp-remote", f"{LOOPBACK}:{stub.api_port}",
                                        "--udp-bind", f"{LOOPBACK}:{bridge_port}"))
    try:
        device = bridge.wait_for_line("READY", 15.0).split()[1]
        assert device.startswith("/dev/")
        codec = MavlinkCodec(1, COMPANION_COMPID)
        inbox = Inbox()
        link = await open_link(parse_link_url(f"serial://{device}:921600"), codec,
                               name="uav1", on_message=inbox)
        assert isinstance(link, SerialMavlinkLink) and link.is_open
        try:
            await exchange_with_stub(link, inbox, codec, stub.sysid)
            assert not any(k.startswith("decode_error") for k in link.stats.rejects)
            # the far end going away is noticed, not fatal
            assert bridge.stop() == 0
            await wait_until(lambda: not link.is_open, timeout_s=5.0)
            assert not link.send(companion_heartbeat(codec))
            assert link.stats.disconnects == 1
        finally:
            await link.close()
    finally:
        bridge.stop()
    assert "pty->udp" in bridge.stderr_text


# -- open errors -------------------------------------------------------------------------------

def one_line(exc: LinkError) -> str:
    text = str(exc)
    assert "\n" not in text, text
    return text


async def test_open_errors_are_one_line_with_url_and_reason() -> None:
    codec = MavlinkCodec(1, COMPANION_COMPID)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind((LOOPBACK, 0))
        port = taken.getsockname()[1]
        with pytest.raises(LinkError) as err:
            await open_link(parse_link_url(f"udpin://{LOOPBACK}:{port}"), codec, name="uav1")
    text = one_line(err.value)
    assert text == (f"uav1: udpin://{LOOPBACK}:{port}: cannot bind {LOOPBACK}:{port}: "
                    "Address already in use")

    with pytest.raises(LinkError) as err:
        await open_link(parse_link_url("serial:///dev/no-such-uart:57600"), codec, name="uav2")
    assert one_line(err.value) == ("uav2: serial:///dev/no-such-uart:57600: cannot open "
                                   "/dev/no-such-uart: No such file or directory")

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as closed:
        closed.bind((LOOPBACK, 0))  # bound, never listening: connections are refused
        tcp_port = closed.getsockname()[1]
        with pytest.raises(LinkError) as err:
            await open_link(parse_link_url(f"tcp://{LOOPBACK}:{tcp_port}"), codec, name="uav3")
    assert one_line(err.value) == (f"uav3: tcp://{LOOPBACK}:{tcp_port}: cannot connect: "
                                   "Connection refused")


async def test_serial_device_in_use_is_refused() -> None:
    master, slave = os.openpty()
    try:
        path = os.ttyname(slave)
        codec = MavlinkCodec(1, COMPANION_COMPID)
        url = parse_link_url(f"serial://{path}:57600")
        first = await open_link(url, codec, name="uav1")
        try:
            with pytest.raises(LinkError) as err:
                await open_link(url, codec, name="uav1")
            assert one_line(err.value).endswith(
                f"cannot open {path}: in use by another process (exclusive lock held)")
            # bytes from the "autopilot" side arrive; garbage is counted, not fatal
            inbox = Inbox()
            first.on_message = inbox
            hb = MavlinkCodec(1, 1)
            os.write(master, b"\xfd\x03garbage" + hb.pack(hb.encoder.heartbeat_encode(
                2, 12, 1, 0, 3)))
            await inbox.wait_for("HEARTBEAT", timeout_s=5.0)
            assert sum(first.stats.rejects.values()) >= 1
        finally:
            await first.close()
    finally:
        os.close(master)
        os.close(slave)


# -- the stream parser -------------------------------------------------------------------------

def _frames(n: int) -> list[bytes]:
    codec = MavlinkCodec(7, 1)
    out = []
    for i in range(n):
        msg = (codec.encoder.heartbeat_encode(2, 12, 1, i, 3) if i % 2 == 0 else
               codec.encoder.attitude_encode(i, 0.1 * i, -0.2, 0.3, 0.0, 0.0, 0.01))
        out.append(codec.pack(msg))
    return out


@settings(max_examples=150, deadline=None)
@given(noise=st.lists(st.binary(max_size=40), min_size=6, max_size=6),
       cuts=st.lists(st.integers(min_value=1, max_value=64), min_size=1, max_size=30))
def test_stream_parser_recovers_every_frame_from_noise_in_any_split(
        noise: list[bytes], cuts: list[int]) -> None:
    frames = _frames(5)
    stream = b"".join(n + f for n, f in zip(noise, [*frames, b""], strict=True))
    stream += bytes(300)  # zeros: completes any false frame the noise started
    parser = StreamParser()
    got: list[MAVLinkMessage] = []
    pos, i = 0, 0
    while pos < len(stream):
        step = cuts[i % len(cuts)]
        got.extend(parser.feed(stream[pos:pos + step]).messages)
        pos += step
        i += 1
    assert [bytes(m.get_msgbuf()) for m in got] == frames
    assert parser.buffered_bytes < 300


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=600))
def test_stream_parser_never_raises(data: bytes) -> None:
    parser = StreamParser()
    for k in range(0, len(data), 17):
        parser.feed(data[k:k + 17])
    parser.feed(b"")
