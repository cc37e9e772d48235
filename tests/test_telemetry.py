"""The companion's telemetry state: fleet-frame placement, units, rejects, staleness."""

from __future__ import annotations

import math

import pytest

from companion.config.geo import GeoOrigin
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.px4_modes import Px4MainMode, pack_custom_mode
from companion.telemetry import TelemetryState

ORIGIN = GeoOrigin()


def _msgs(sysid: int = 3, compid: int = 1):  # type: ignore[no-untyped-def]
    codec = MavlinkCodec(sysid, compid)
    enc = codec.encoder

    def roundtrip(msg):  # type: ignore[no-untyped-def]
        return codec.decode(codec.pack(msg)).messages[0]

    return enc, roundtrip


def test_global_position_is_placed_in_the_fleet_frame() -> None:
    enc, rt = _msgs()
    tel = TelemetryState(3, ORIGIN)
    lat, lon, alt = ORIGIN.to_geodetic(250.0, -120.0, 95.0)
    msg = rt(enc.global_position_int_encode(12_340, round(lat * 1e7), round(lon * 1e7),
                                            round(alt * 1000), 95_000, 500, -200, -100, 9000))
    assert tel.update(msg, 10.0) == "GLOBAL_POSITION_INT"
    p = tel.position
    assert p is not None
    assert p.x_m == pytest.approx(250.0, abs=0.02) and p.y_m == pytest.approx(-120.0, abs=0.02)
    assert p.h_m == pytest.approx(95.0, abs=0.01)
    # NED cm/s (north 5 m/s, east -2 m/s, down -1 m/s) -> ENU
    assert (p.vx_m_s, p.vy_m_s, p.vz_m_s) == pytest.approx((-2.0, 5.0, 1.0))
    assert p.boot_s == pytest.approx(12.34) and p.arrival_s == 10.0


def test_heading_mode_and_staleness() -> None:
    enc, rt = _msgs()
    tel = TelemetryState(3, ORIGIN)
    tel.update(rt(enc.attitude_encode(1000, 0.0, 0.0, 0.0, 0, 0, 0)), 5.0)  # yaw 0 = north
    assert tel.heading_rad == pytest.approx(math.pi / 2)
    assert tel.state_age_s(6.0, 10.0) == math.inf  # no position yet
    tel.update(rt(enc.heartbeat_encode(2, 12, 1 | 128, pack_custom_mode(Px4MainMode.OFFBOARD),
                                       4)), 5.0)
    assert tel.in_offboard and tel.armed
    assert tel.heartbeat_age_s(5.3, 10.0) == pytest.approx(3.0)  # mission seconds at K = 10


def test_the_link_lives_by_its_newest_frame_and_the_heartbeat_bounds_it() -> None:
    """Lost: no frame of the autopilot for the timeout, or no HEARTBEAT for three timeouts;
    frames of other systems or components keep nothing alive."""
    enc, rt = _msgs()
    tel = TelemetryState(3, ORIGIN)
    assert tel.link_lost(0.0, 1.0, 3.0)  # nothing heard
    tel.update(rt(enc.heartbeat_encode(2, 12, 1, 0, 4)), 0.0)
    for t in range(1, 9):  # attitude at 1 Hz, no heartbeat after t = 0
        tel.update(rt(enc.attitude_encode(1000 * t, 0.0, 0.0, 0.0, 0, 0, 0)), float(t))
        assert not tel.link_lost(t + 0.5, 1.0, 3.0), t
    assert tel.link_lost(9.01, 1.0, 3.0)  # heartbeat 9.01 s old: past 3 x 3 s
    assert tel.link_age_s(8.2, 10.0) == pytest.approx(2.0)  # mission seconds at K = 10
    assert tel.link_age_s(10.0, 1.0) == pytest.approx(2.0)
    assert tel.link_lost(11.01, 1.0, 3.0)  # silent for 3.01 s
    other, rt_other = _msgs(sysid=7)
    tel.update(rt_other(other.attitude_encode(0, 0.0, 0.0, 0.0, 0, 0, 0)), 11.0)
    assert tel.link_age_s(11.0, 1.0) == pytest.approx(3.0)  # another system's frame: no


def test_other_systems_components_and_bad_fields_are_not_used() -> None:
    enc, rt = _msgs(sysid=7)
    tel = TelemetryState(3, ORIGIN)
    assert tel.update(rt(enc.heartbeat_encode(2, 12, 1, 0, 4)), 1.0) is None
    assert tel.wrong_sysids[7] == 1  # reported by the connect timeout's error message
    enc3, rt3 = _msgs(sysid=3, compid=191)
    assert tel.update(rt3(enc3.heartbeat_encode(18, 8, 0, 0, 4)), 1.0) is None
    enc1, rt1 = _msgs(sysid=3)
    assert tel.update(rt1(enc1.attitude_encode(0, 0.0, 0.0, float("nan"), 0, 0, 0)), 1.0) is None
    assert tel.update(rt1(enc1.global_position_int_encode(0, 0, 0, 0, 0, 0, 0, 0, 0)),
                      1.0) is None  # (0, 0) is "no fix"
    assert tel.rejects["ATTITUDE"] == 1 and tel.rejects["GLOBAL_POSITION_INT"] == 1
    assert tel.heading_rad is None and tel.position is None
