"""Many vehicles on one UDP link (companion.mavlink.shared): frames routed by the sender's
sysid before decoding, each vehicle with its own codec, pin, counters and signing; the config
takes a repeated UDP link as shared and refuses what cannot be shared. The lockstep paper run
over one shared socket of a stub host is in tests/test_fleet_host_stubs.py."""

from __future__ import annotations

import asyncio
import itertools
import socket

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from companion.config.companion import CompanionConfig
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.shared import SharedLinks, split_by_sysid
from companion.mavlink.signing import Signing
from companion.mavlink.udp import PeerPin
from companion.mavlink.url import parse_link_url
from sim.fleet.ports import free_udp_port

KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))


def _heartbeat(sysid: int, compid: int = 1, signing: Signing | None = None) -> bytes:
    codec = MavlinkCodec(sysid, compid, signing=signing)
    return codec.pack(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))


def _position(sysid: int, k: int) -> bytes:
    codec = MavlinkCodec(sysid, 1)
    return codec.pack(mavlink2.MAVLink_global_position_int_message(
        k, 473977420, 85455940, 588000, 100000, k % 100, 0, 0, 9000))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 6), st.booleans(), st.integers(0, 3)), min_size=1,
                max_size=12),
       st.binary(max_size=8))
def test_a_datagram_is_cut_into_runs_of_one_sysid(frames: list[tuple[int, bool, int]],
                                                  tail: bytes) -> None:
    """Any mix of MAVLink 2 (signed or not) and MAVLink 1 frames of several sysids, plus
    trailing bytes: the runs put every byte back in order, each run is whole frames of one
    sysid (the garbage with the run before it), and two runs in a row differ."""
    parts: list[tuple[int, bytes]] = []
    for sysid, signed, kind in frames:
        if kind == 0:  # MAVLink 1: 0xFE, len, seq, sysid, compid, msgid, payload, crc
            frame = bytes([0xFE, 2, 0, sysid, 1, 0, 7, 7, 0xAA, 0xBB])
        else:
            frame = _heartbeat(sysid, signing=Signing(KEY) if signed else None)
            if kind == 2:
                frame = _position(sysid, len(parts))
        parts.append((sysid, frame))
    junk = bytes(b for b in tail if b not in (0xFD, 0xFE))
    data = b"".join(f for _, f in parts) + junk
    runs = list(split_by_sysid(data))
    assert b"".join(r for _, r in runs) == data
    assert all(a[0] != b[0] for a, b in itertools.pairwise(runs))
    expected: list[tuple[int, bytes]] = []
    for sysid, frame in parts:
        if expected and expected[-1][0] == sysid:
            expected[-1] = (sysid, expected[-1][1] + frame)
        else:
            expected.append((sysid, frame))
    if junk:
        expected[-1] = (expected[-1][0], expected[-1][1] + junk)
    assert runs == expected


def test_bytes_that_are_no_frame_first_are_sysid_minus_one() -> None:
    assert list(split_by_sysid(b"\x00\x01" + _heartbeat(3))) == [(-1, b"\x00\x01" +
                                                                   _heartbeat(3))]


async def test_frames_reach_the_vehicle_of_their_sysid_each_with_its_own_signing() -> None:
    """Three vehicles on one udpin socket: uav1 and uav3 unsigned, uav2 requiring signing.
    One datagram with frames of sysids 1, 2 (signed with its key), 3 and 9 (nobody's): each
    vehicle gets its own, sysid 9 is counted and dropped; a frame of sysid 2 signed with
    another key is uav2's reject; each vehicle answers its own pinned peer."""
    port = free_udp_port()
    url = parse_link_url(f"udpin://127.0.0.1:{port}")
    links = SharedLinks({url})
    got: dict[int, list[MAVLinkMessage]] = {1: [], 2: [], 3: []}
    members = {}
    for sysid in (1, 2, 3):
        codec = MavlinkCodec(sysid, 191, signing=Signing(KEY) if sysid == 2 else None)
        member = await links.member(url, codec, sysid, name=f"uav{sysid}",
                                    pin=PeerPin(sysid, 1, signed=sysid == 2))
        member.on_message = lambda msg, addr, link, s=sysid: got[s].append(msg)
        members[sysid] = member
    assert len(links.sockets()) == 1 and members[1].local_address == members[3].local_address
    autopilots = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        for sock in autopilots:
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
        # one "router" address for sysids 1, 2, 9; sysid 3 from its own
        autopilots[0].sendto(_heartbeat(1) + _heartbeat(2, signing=Signing(KEY)) +
                             _heartbeat(9), ("127.0.0.1", port))
        autopilots[1].sendto(_heartbeat(3), ("127.0.0.1", port))
        autopilots[0].sendto(_heartbeat(2, signing=Signing(WRONG_KEY)), ("127.0.0.1", port))
        for _ in range(100):
            if all(got.values()) and members[2].stats.rejects:
                break
            await asyncio.sleep(0.01)
        assert [m.get_srcSystem() for m in got[1]] == [1]
        assert [m.get_srcSystem() for m in got[2]] == [2] and got[2][0].get_signed()
        assert [m.get_srcSystem() for m in got[3]] == [3]
        assert dict(members[2].stats.rejects) == {"bad_signature": 1}
        assert not members[1].stats.rejects and not members[3].stats.rejects
        assert links.sockets()[0].unknown_frames == 1
        assert members[1].pinned == autopilots[0].getsockname()
        assert members[3].pinned == autopilots[1].getsockname()
        # each vehicle's frames go to its own autopilot's address, from the one socket
        members[3].send(mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        await asyncio.sleep(0.05)
        frame = autopilots[1].recv(300)
        assert frame[5] == 3 and frame[6] == 191
        with pytest.raises(BlockingIOError):
            autopilots[0].recv(300)
    finally:
        for sock in autopilots:
            sock.close()
        for member in members.values():
            member.close()
    assert links.sockets()[0].transport is None or links.sockets()[0].transport.is_closing()


async def test_a_shared_port_in_use_is_each_vehicles_link_error() -> None:
    from companion.mavlink.link import LinkError  # noqa: PLC0415
    from companion.mavlink.links import open_link  # noqa: PLC0415

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        url = parse_link_url(f"udpin://127.0.0.1:{taken.getsockname()[1]}")
        links = SharedLinks({url})
        for sysid in (1, 2):
            with pytest.raises(LinkError, match=rf"uav{sysid}: udpin://127.0.0.1:\d+: cannot "
                                                r"bind 127.0.0.1:\d+: Address already in use"):
                await open_link(url, MavlinkCodec(sysid, 191), name=f"uav{sysid}",
                                pin=PeerPin(sysid, 1), shared=links)


def _config(*links: str, driver: str = "pymavlink") -> dict[str, object]:
    return {"mission": {"epoch": "now"}, "origin": {"lat_deg": 47.0, "lon_deg": 8.0},
            "target": {"start_m": [0, 0]},
            "vehicles": [{"name": f"uav{k + 1}", "sysid": k + 1, "link": link,
                          "driver": driver} for k, link in enumerate(links)]}


def test_a_udp_link_named_by_several_vehicles_is_shared() -> None:
    cfg = CompanionConfig.model_validate(_config(
        "udpin://127.0.0.1:14540", "udpin://127.0.0.1:14540", "udpin://127.0.0.1:14541"))
    assert cfg.shared_link_urls() == {parse_link_url("udpin://127.0.0.1:14540")}


@pytest.mark.parametrize(("links", "driver", "needle"), [
    (("tcp://127.0.0.1:5760", "tcp://127.0.0.1:5760"), "pymavlink",
     "vehicles: link tcp://127.0.0.1:5760 is named by uav1, uav2: only a UDP link (udpin/udpout)"
     " can be shared by several vehicles"),
    (("udpin://127.0.0.1:14540", "udpin://127.0.0.1:14540"), "mavsdk",
     "vehicles: link udpin://127.0.0.1:14540 is shared, but uav1, uav2 use driver mavsdk"),
])
def test_what_cannot_be_shared_is_refused_in_one_line(links: tuple[str, ...], driver: str,
                                                      needle: str) -> None:
    with pytest.raises(ValidationError) as err:
        CompanionConfig.model_validate(_config(*links, driver=driver))
    text = str(err.value)
    assert needle in text, text


async def test_a_busy_shared_socket_is_read_many_datagrams_a_wake_up() -> None:
    """asyncio hands a protocol one datagram per socket and loop pass; a DrainingProtocol
    reads what else is queued in the same wake-up (the 200-vehicle shared link fell behind
    without it), and loses none."""
    from companion.mavlink.udp import MAX_DRAIN, DrainingProtocol  # noqa: PLC0415

    class Counting(DrainingProtocol):
        def __init__(self) -> None:
            self.wakeups = 0
            self.got: list[bytes] = []

        def connection_made(self, transport: asyncio.BaseTransport) -> None:
            self.drain_from(transport)

        def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
            self.wakeups += 1
            super().datagram_received(data, addr)

        def handle_datagram(self, data: bytes, addr: tuple[str | object, ...]) -> None:
            self.got.append(data)

    loop = asyncio.get_running_loop()
    transport, proto = await loop.create_datagram_endpoint(Counting, local_addr=("127.0.0.1", 0))
    port = transport.get_extra_info("sockname")[1]
    n = 200  # (what the kernel's default receive buffer holds of small datagrams: ~256)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
        sender.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        for k in range(n):  # queued before the loop runs again
            sender.sendto(k.to_bytes(4, "big"), ("127.0.0.1", port))
    for _ in range(200):
        if len(proto.got) >= n:
            break
        await asyncio.sleep(0.01)
    transport.close()
    assert [int.from_bytes(d, "big") for d in proto.got] == list(range(n))
    assert proto.wakeups <= n // (MAX_DRAIN // 2), proto.wakeups
