"""Telemetry from a reordering link: an overtaken HEARTBEAT or position is older than what is
known and must never be acted on (a stale mode taken for a takeover, found by the fault
matrix's 100 +- 50 ms jitter), while a reboot's restarted sequence is taken."""

from __future__ import annotations

from companion.config.geo import GeoOrigin
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.px4_modes import Px4AutoSubMode, Px4MainMode
from companion.telemetry import TelemetryState

ORIGIN = GeoOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
OFFBOARD = int(Px4MainMode.OFFBOARD) << 16
LOITER = (4 << 16) | (int(Px4AutoSubMode.LOITER) << 24)


def _frames(count: int, start_seq: int = 0) -> list[MAVLinkMessage]:
    """``count`` HEARTBEATs from sysid 1 / compid 1: the even ones LOITER, the odd ones
    OFFBOARD, with consecutive sequence numbers from ``start_seq``."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.seq = start_seq
    out = []
    for k in range(count):
        msg = mav.heartbeat_encode(2, 12, 1 | 128, OFFBOARD if k % 2 else LOITER, 4)
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        out.append(mavlink2.MAVLink(None).decode(bytearray(buf)))
    return out


def test_an_overtaken_heartbeat_is_dropped_and_counted() -> None:
    t = TelemetryState(sysid=1, origin=ORIGIN)
    old, new = _frames(2)
    assert t.update(new, 1.0) == "HEARTBEAT" and t.in_offboard
    assert t.update(old, 1.01) is None  # arrived after the newer one
    assert t.in_offboard
    assert t.out_of_order["HEARTBEAT"] == 1


def test_sequence_wrap_and_losses_are_in_order() -> None:
    t = TelemetryState(sysid=1, origin=ORIGIN)
    frames = _frames(600, start_seq=200)
    for k, msg in enumerate(frames[::3]):  # two of three lost, across two wraps
        assert t.update(msg, float(k)) == "HEARTBEAT"
    assert t.out_of_order["HEARTBEAT"] == 0


def test_a_reboot_restarting_the_sequence_is_taken() -> None:
    t = TelemetryState(sysid=1, origin=ORIGIN)
    before = _frames(1, start_seq=180)[0]
    assert t.update(before, 1.0) == "HEARTBEAT"
    after = _frames(2, start_seq=0)  # the new process starts at 0: 180 behind
    assert t.update(after[1], 5.0) == "HEARTBEAT"



def test_an_overtaken_position_is_dropped_but_a_reboot_is_taken() -> None:
    t = TelemetryState(sysid=1, origin=ORIGIN)
    fix = {"lat_deg": 47.4, "lon_deg": 8.55, "alt_amsl_m": 600.0, "north_m_s": 1.0,
           "east_m_s": 0.0, "down_m_s": 0.0}
    assert t.record_position(1.0, boot_s=100.2, **fix)
    assert not t.record_position(1.01, boot_s=100.1, **fix)  # overtaken
    assert t.position is not None and t.position.boot_s == 100.2
    assert t.out_of_order["position"] == 1
    assert t.record_position(2.0, boot_s=3.0, **fix)  # rebooted: time_boot_ms from 0
    assert t.position.boot_s == 3.0


def test_a_heartbeat_overtaken_by_other_messages_is_still_taken() -> None:
    """Jitter reorders a heartbeat behind later frames of other kinds all the time (the fault
    matrix's 100 +- 50 ms delay at ~50 frames per second): only an older heartbeat makes it
    old. (A first version compared with any newer frame and lost most heartbeats.)"""
    t = TelemetryState(sysid=1, origin=ORIGIN)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mav.heartbeat_encode(2, 12, 1 | 128, OFFBOARD, 4)
    hb_buf = hb.pack(mav)
    mav.seq = 1
    att = mav.attitude_encode(1000, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0)
    att_buf = att.pack(mav)
    parser = mavlink2.MAVLink(None)
    assert t.update(parser.decode(bytearray(att_buf)), 1.0) == "ATTITUDE"
    assert t.update(parser.decode(bytearray(hb_buf)), 1.01) == "HEARTBEAT"
    assert t.out_of_order["HEARTBEAT"] == 0 and t.in_offboard


def test_an_older_heartbeat_long_after_is_taken() -> None:
    """Beyond the reorder window an apparently older sequence number is wrap-around after
    losses or a reboot, not an overtaken datagram."""
    t = TelemetryState(sysid=1, origin=ORIGIN)
    old, new = _frames(2)
    assert t.update(new, 1.0) == "HEARTBEAT"
    assert t.update(old, 1.0 + 2 * t.reorder_window_s) == "HEARTBEAT"
