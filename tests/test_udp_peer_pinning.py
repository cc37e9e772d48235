"""UDP peer pinning (companion.mavlink.udp.PeerPin): a vehicle link sends only to the
autopilot, pinned from frames of its sysid and component 1 (signed ones when signing is
required). Real sockets on 127.0.0.1: a fake autopilot, a dozen attacker sockets on other
ports sending frames of other systems, other components, the vehicle's own identity unsigned
(or from another address) and unsigned RADIO_STATUS. The fleet-level flood is in
tests/test_udp_flood_e2e.py.
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from companion.adapters import make_adapter
from companion.clock import MissionClock
from companion.config.companion import (
    OffboardConfig,
    VehicleLinkConfig,
    WatchdogConfig,
)
from companion.config.geo import GeoOrigin
from companion.config.signing import SigningConfig
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import MavAutopilot
from companion.mavlink.links import UdpMavlinkLink
from companion.mavlink.signing import Signing
from companion.mavlink.udp import Address, PeerPin, UdpLink
from companion.vehicle.session import VehicleSession
from sim.net import LOOPBACK

SYSID = 3
KEY = bytes(range(0x40, 0x60))
WRONG_KEY = bytes(range(0xA0, 0xC0))
ATTACKERS = 12
ORIGIN = GeoOrigin(lat_deg=47.0, lon_deg=8.0, alt_m=500.0)
SPOOF_LAT_DEG = 47.1  # 11 km north of the origin


def _heartbeat(codec: MavlinkCodec) -> MAVLinkMessage:
    return codec.encoder.heartbeat_encode(2, MavAutopilot.PX4, 0, 0, 4)  # fixed-wing, PX4


def _position(codec: MavlinkCodec, lat_deg: float) -> MAVLinkMessage:
    return codec.encoder.global_position_int_encode(
        1000, int(lat_deg * 1e7), int(ORIGIN.lon_deg * 1e7), int((ORIGIN.alt_m + 100) * 1000),
        100_000, 1500, 0, 0, 9000)


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, 0))
    s.setblocking(False)
    return s


def _drain(s: socket.socket) -> int:
    n = 0
    while True:
        try:
            s.recv(4096)
        except BlockingIOError:
            return n
        n += 1


async def _until(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        await asyncio.sleep(0.01)


def _attack_frames(signed_link: bool) -> list[bytes]:
    """Decodable frames an attacker can make without the key, one kind per attacker."""
    other_sys = MavlinkCodec(SYSID + 4, 1)
    other_comp = MavlinkCodec(SYSID, 154)  # a gimbal's compid, the vehicle's sysid
    same_id = MavlinkCodec(SYSID, 1)  # the vehicle's identity, unsigned
    wrong_key = MavlinkCodec(SYSID, 1, signing=Signing(WRONG_KEY))
    radio = MavlinkCodec(51, 68)  # a SiK radio's ids
    frames = [
        other_sys.pack(_heartbeat(other_sys)),
        other_sys.pack(_position(other_sys, SPOOF_LAT_DEG)),
        other_comp.pack(_heartbeat(other_comp)),
        other_comp.pack(_position(other_comp, SPOOF_LAT_DEG)),
        same_id.pack(_heartbeat(same_id)),
        same_id.pack(_position(same_id, SPOOF_LAT_DEG)),
        radio.pack(radio.encoder.radio_status_encode(200, 190, 100, 90, 80, 0, 0)),
        same_id.pack(same_id.encoder.radio_status_encode(200, 190, 100, 90, 80, 0, 0)),
    ]
    if signed_link:
        frames.append(wrong_key.pack(_heartbeat(wrong_key)))
    return frames


async def _session(tmp_path: Path, *, signed: bool) -> VehicleSession:
    port_sock = _socket()
    port = port_sock.getsockname()[1]
    port_sock.close()
    signing = None
    if signed:
        key = tmp_path / "uav.key"
        key.write_bytes(KEY)
        key.chmod(0o600)
        signing = SigningConfig(key_file=str(key))
    session = VehicleSession(
        config=VehicleLinkConfig(name="uav1", link=f"udpin://{LOOPBACK}:{port}", sysid=SYSID,
                                 signing=signing),
        index=0, origin=ORIGIN, clock=MissionClock.starting_now(1.0),
        adapter=make_adapter("px4-fw-offboard"), offboard=OffboardConfig(),
        watchdogs=WatchdogConfig())
    await session.open()
    return session


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
async def test_a_flood_from_other_ports_never_moves_the_peer(tmp_path: Path,
                                                             signed: bool) -> None:
    session = await _session(tmp_path, signed=signed)
    assert isinstance(session.link, UdpMavlinkLink)
    local = session.link.local_address
    assert local is not None
    autopilot = _socket()
    attackers = [_socket() for _ in range(ATTACKERS)]
    ap = MavlinkCodec(SYSID, 1, signing=Signing(KEY) if signed else None)
    frames = _attack_frames(signed)
    try:
        autopilot.sendto(ap.pack(_heartbeat(ap)), local)
        autopilot.sendto(ap.pack(_position(ap, ORIGIN.lat_deg)), local)
        await _until(lambda: session.telemetry.position is not None)
        for rnd in range(3):
            for i, s in enumerate(attackers):  # each port: every kind, in a shifted order
                for k in range(len(frames)):
                    s.sendto(frames[(i + k + rnd) % len(frames)], local)
            await asyncio.sleep(0.05)
            autopilot.sendto(ap.pack(_heartbeat(ap)), local)  # the autopilot keeps talking
        await _until(lambda: session.link is not None and
                     session.link.stats.datagrams_in >= 2 + 3 * ATTACKERS * len(frames) + 3)
        _drain(autopilot)
        for s in attackers:
            _drain(s)
        for _ in range(5):
            session._send(session.codec.encoder.heartbeat_encode(18, 8, 0, 0, 4))
        await asyncio.sleep(0.2)
        assert _drain(autopilot) >= 5, "the autopilot must keep receiving what the link sends"
        assert [_drain(s) for s in attackers] == [0] * ATTACKERS, "attackers received frames"
        # the vehicle's telemetry is the autopilot's, not the spoofers'
        pos = session.telemetry.position
        assert pos is not None and abs(pos.y_m) < 1.0, pos
        assert session.telemetry.counts["HEARTBEAT"] == 4
        stats = session.link.stats
        assert stats.peer_repins == 0
        if signed:  # the codec drops everything unsigned or badly signed, RADIO_STATUS too
            assert stats.rejects["unsigned"] == 3 * ATTACKERS * (len(frames) - 1)
            assert stats.rejects["bad_signature"] == 3 * ATTACKERS
        else:
            assert stats.foreign_frames == 3 * ATTACKERS * 5
            assert stats.peer_contended == 3 * ATTACKERS * 3
    finally:
        await session.close()
        for s in [autopilot, *attackers]:
            s.close()


# -- the link itself -------------------------------------------------------------------------

async def _pinned_link(pin: PeerPin, codec: MavlinkCodec,
                       remote: Address | None = None) -> tuple[UdpLink, list[str]]:
    events: list[str] = []
    link = await UdpLink.open(codec, (LOOPBACK, 0), remote=remote, pin=pin, name="uav1")
    link.on_peer_event = lambda event, fields: events.append(event)
    return link, events


async def test_signed_link_repins_at_once_to_a_restarted_autopilot() -> None:
    """An autopilot restarted on a new source port with the same identity, signing: the first
    verified frame from the new port moves the peer (only a key holder can make one)."""
    link, events = await _pinned_link(PeerPin(SYSID, 1, signed=True),
                                      MavlinkCodec(191, 191, signing=Signing(KEY)))
    assert link.local_address is not None
    old, new, replayer = _socket(), _socket(), _socket()
    try:
        ap = MavlinkCodec(SYSID, 1, signing=Signing(KEY))
        frame = ap.pack(_heartbeat(ap))
        old.sendto(frame, link.local_address)
        await _until(lambda: link.pinned == old.getsockname())
        replayer.sendto(frame, link.local_address)  # a replay: refused by its timestamp
        await _until(lambda: link.stats.rejects["bad_signature"] == 1)
        assert link.pinned == old.getsockname()
        restarted = MavlinkCodec(SYSID, 1, signing=Signing(KEY))
        new.sendto(restarted.pack(_heartbeat(restarted)), link.local_address)
        await _until(lambda: link.pinned == new.getsockname())
        assert link.destinations() == [new.getsockname()]
        assert link.stats.peer_repins == 1
        assert events == ["peer pinned", "peer re-pinned"]
    finally:
        link.close()
        for s in (old, new, replayer):
            s.close()


async def test_unsigned_link_repins_only_once_the_peer_fell_silent() -> None:
    link, events = await _pinned_link(PeerPin(SYSID, 1, hold_wall_s=0.3), MavlinkCodec(191, 191))
    assert link.local_address is not None
    old, new = _socket(), _socket()
    ap = MavlinkCodec(SYSID, 1)
    try:
        old.sendto(ap.pack(_heartbeat(ap)), link.local_address)
        await _until(lambda: link.pinned == old.getsockname())
        new.sendto(ap.pack(_heartbeat(ap)), link.local_address)  # while the peer talks
        await _until(lambda: link.stats.peer_contended == 1)
        assert link.destinations() == [old.getsockname()]
        await asyncio.sleep(0.35)  # the old port fell silent (the autopilot restarted)
        new.sendto(ap.pack(_heartbeat(ap)), link.local_address)
        await _until(lambda: link.pinned == new.getsockname())
        assert link.stats.peer_repins == 1 and link.destinations() == [new.getsockname()]
        assert events == ["peer pinned", "foreign frames ignored", "peer re-pinned"]
    finally:
        link.close()
        old.close()
        new.close()


async def test_udpout_learns_nothing_and_takes_the_identity_only_from_its_remote() -> None:
    vehicle = _socket()
    remote = vehicle.getsockname()
    link, _events = await _pinned_link(PeerPin(SYSID, 1), MavlinkCodec(191, 191), remote=remote)
    assert link.local_address is not None
    got: list[tuple[str, Address]] = []
    link.on_message = lambda msg, addr, _link: got.append((msg.get_type(), addr))
    attacker = _socket()
    ap = MavlinkCodec(SYSID, 1)
    try:
        vehicle.sendto(ap.pack(_heartbeat(ap)), link.local_address)
        for frame in _attack_frames(False):
            attacker.sendto(frame, link.local_address)
        await _until(lambda: link.stats.messages_in == 1 + len(_attack_frames(False)))
        assert link.destinations() == [remote]
        # the vehicle's identity from elsewhere is dropped; other identities go to the
        # session's filters (which take none of them as telemetry)
        from_attacker = [kind for kind, addr in got if addr == attacker.getsockname()]
        assert link.stats.peer_contended == 3 and len(from_attacker) == 5
        assert ("HEARTBEAT", remote) in got
    finally:
        link.close()
        vehicle.close()
        attacker.close()


def test_unpinned_links_still_learn_every_sender() -> None:
    """The stub and the ground operator model PX4 SITL, which answers every sender."""
    link = UdpLink(MavlinkCodec(1, 1))
    assert link.pin is None and link.pinned is None
    assert mavlink2.MAVLINK_MSG_ID_RADIO_STATUS in Signing(KEY).unsigned_msg_ids
