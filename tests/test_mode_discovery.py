"""Mode discovery (the standard modes protocol), the per-firmware fallback table and the
pre-flight's firmware gating (pure logic), and a session's identify at connect (stubs)."""

from __future__ import annotations

import pytest

from companion.adapters import make_adapter
from companion.adapters.autopilots import (
    PX4_COURSE_FW,
    PX4_OFFBOARD_MC,
    ModeResolution,
    resolve_modes,
)
from companion.clock import MissionClock
from companion.config.companion import OffboardConfig, VehicleLinkConfig, WatchdogConfig
from companion.config.geo import GeoOrigin
from companion.fleet.preflight import check
from companion.guidance import GuidanceParams
from companion.mavlink.enums import MavAutopilot
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.px4_modes import GUIDED_COURSE, HOLD, Px4Mode
from companion.mavlink.standard_modes import ModeDiscovery
from companion.vehicle.session import VehicleSession
from sim.fleet.ports import free_udp_port
from sim.stub.px4 import px4_available_modes
from tests.helpers.stub import start_stub

V118, V116 = FirmwareVersion(1, 18, 0), FirmwareVersion(1, 16, 0)


def _discovered(modes: list[tuple[int, int, int, str]]) -> ModeDiscovery:
    d = ModeDiscovery()
    for i, (std, word, props, name) in enumerate(modes, 1):
        d.on_available_modes(len(modes), i, std, word, props, name.encode())
    return d


def _px4(fixed_wing: bool, firmware: FirmwareVersion) -> ModeDiscovery:
    return _discovered([(m.standard_mode, m.custom_mode, m.properties, m.name)
                        for m in px4_available_modes(fixed_wing, firmware)])


def test_collects_until_complete_and_looks_up_by_name_and_standard_mode() -> None:
    d = ModeDiscovery()
    d.on_available_modes(3, 1, 6, 0x04040000, 1, b"")
    d.on_available_modes(3, 3, 0, 0x13040000, 1, b"Guided Course\0\0")
    assert not d.complete
    d.on_available_modes(3, 9, 0, 1, 0, b"bogus")  # index outside 1..3: ignored
    d.on_available_modes(3, 2, 0, HOLD.custom_mode, 1, "Hold")
    assert d.complete
    found = d.by_name("guided_course")
    assert found is not None and found.custom_mode == GUIDED_COURSE.custom_mode
    mission = d.by_standard_mode(6)
    assert mission is not None and mission.custom_mode == 0x04040000
    assert d.by_standard_mode(0) is None and d.by_name("Offboard") is None
    # AVAILABLE_MODES_MONITOR: the first seq is the reference, a new one means ask again
    assert not d.on_monitor(0)
    assert d.complete
    assert d.on_monitor(1)
    assert not d.complete


def test_guided_course_is_resolved_from_the_vehicles_list_not_sub_mode_11() -> None:
    d = _px4(True, V118)
    assert d.number_modes == 28  # PX4 1.18: 20 nav states + 8 external slots
    external1 = next(m for m in d.ordered() if m.custom_mode == Px4Mode(4, 11).custom_mode)
    assert external1.name == "(Mode not available)" and not external1.selectable
    res = resolve_modes(PX4_COURSE_FW, d, V118)
    assert res.source == "discovered" and res.missing is None
    assert res.profile.control_mode == Px4Mode(4, 19).custom_mode
    assert res.profile.hold_mode == HOLD.custom_mode
    # a vehicle that lists no Guided Course: the pre-flight refuses the course path
    res = resolve_modes(PX4_COURSE_FW, _px4(True, V116), V116)
    assert res.missing is not None and "Guided Course" in res.missing


def test_fallback_table_when_the_vehicle_does_not_answer() -> None:
    res = resolve_modes(PX4_COURSE_FW, None, V118)
    assert res.source == "table" and res.missing is None
    assert res.profile.control_mode == GUIDED_COURSE.custom_mode  # AUTO sub 19
    res = resolve_modes(PX4_COURSE_FW, None, V116)
    assert res.missing is not None and "1.18" in res.missing
    incomplete = ModeDiscovery()
    incomplete.on_available_modes(28, 1, 0, 1, 0, b"Manual")
    assert resolve_modes(PX4_OFFBOARD_MC, incomplete, None).source == "table"


def _report(adapter_name: str, firmware: FirmwareVersion | str | None,
            discovery: ModeDiscovery | None = None) -> tuple[list[str], list[str]]:
    adapter = make_adapter(adapter_name)
    version = firmware if isinstance(firmware, FirmwareVersion) else None
    res = resolve_modes(adapter.profile, discovery, version)
    report = check(adapter, {"FW_AIRSPD_MIN": 10.0, "FW_AIRSPD_MAX": 30.0}, GuidanceParams(),
                   autopilot=int(MavAutopilot.PX4), vehicle_type=1, guidance_hz=20.0,
                   firmware=firmware, modes=res,
                   accept_flyaway_risk=True)  # the fence rule: test_preflight_safety
    return report.fatal, report.problems


def test_preflight_refuses_an_adapter_outside_its_firmware_range() -> None:
    fatal, _ = _report("px4-fw-course", V116)
    assert len(fatal) == 1 and "1.16.0" in fatal[0] and "1.18-1.18" in fatal[0], fatal
    assert _report("px4-fw-course", V118, _px4(True, V118))[0] == []
    assert _report("px4-fw-offboard", V116)[0] == []
    fatal, _ = _report("px4-fw-offboard", FirmwareVersion(1, 14, 0))
    assert len(fatal) == 1 and "1.14.0" in fatal[0]
    # an unknown version is a problem line, not fatal
    fatal, problems = _report("px4-fw-course", "no AUTOPILOT_VERSION, request NO_ANSWER")
    assert fatal == [] and any("firmware version unknown" in p for p in problems)
    # a 1.18 that does not list Guided Course (a custom build) is refused too
    no_course = _discovered([(0, HOLD.custom_mode, 1, "Hold")])
    fatal, _ = _report("px4-fw-course", V118, no_course)
    assert len(fatal) == 1 and "Guided Course" in fatal[0]


async def _identify(autopilot: str, firmware: str
                    ) -> tuple[FirmwareVersion | str | None, ModeDiscovery | None, ModeResolution]:
    port = free_udp_port()
    stub = start_stub(api_remote_port=port, airframe="fixed-wing",
                      extra=("--autopilot", autopilot, "--firmware", firmware,
                             "--time-scale", "5"))
    adapter = make_adapter("px4-fw-course" if autopilot == "px4" else "ardupilot-plane")
    session = VehicleSession(
        config=VehicleLinkConfig(name="uav1", link=f"udpin://127.0.0.1:{port}", sysid=stub.sysid),
        index=0, origin=GeoOrigin(), clock=MissionClock.starting_now(5.0), adapter=adapter,
        offboard=OffboardConfig(), watchdogs=WatchdogConfig(connect_timeout_s=15.0))
    try:
        await session.open()
        await session.wait_connected()
        firmware_found, discovery = await session.identify()
        resolution = resolve_modes(adapter.profile, discovery,
                                   firmware_found if isinstance(firmware_found, FirmwareVersion)
                                   else None)
        return firmware_found, discovery, resolution
    finally:
        await session.close()
        stub.stop()


@pytest.mark.process
async def test_session_discovers_px4_and_falls_back_to_the_table_for_an_old_ardupilot() -> None:
    """At connect the session reads AUTOPILOT_VERSION and AVAILABLE_MODES: PX4 1.18 lists
    Guided Course (sub 19); ArduPlane 4.5 answers REQUEST_MESSAGE(435) FAILED (no handler
    before 4.7), so its GUIDED comes from the fallback table."""
    firmware, discovery, res = await _identify("px4", "1.18.0")
    assert firmware == V118 and discovery is not None and discovery.number_modes == 28
    assert res.source == "discovered"
    assert res.profile.control_mode == GUIDED_COURSE.custom_mode
    firmware, discovery, res = await _identify("ardupilot", "4.5.7")
    assert firmware == FirmwareVersion(4, 5, 7) and discovery is None
    assert res.source == "table" and res.profile.control_mode == 15
    firmware, discovery, res = await _identify("ardupilot", "4.7.0")
    assert discovery is not None and res.source == "discovered"
    guided = discovery.by_name("GUIDED")
    assert guided is not None and guided.custom_mode == 15
