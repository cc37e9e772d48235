"""The pre-flight's safety rules (issue 12): the adapter must match the airframe the HEARTBEAT
reports (defect 6), and a course path, on which nothing times out on the autopilot, is
flown only inside the autopilot's own fence with an action that ends the flight, unless the
user accepts the fly-away risk in the config (defect 3)."""

from __future__ import annotations

import pytest

from companion.adapters import make_adapter
from companion.fleet import preflight
from companion.guidance import GuidanceParams
from companion.mavlink.dialect import mavlink2

PX4, ARDUPILOT = mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
FW, QUAD, GENERIC = (mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_TYPE_QUADROTOR,
                     mavlink2.MAV_TYPE_GENERIC)
AUTOPILOT = {"px4-multicopter": PX4, "px4-fw-course": PX4, "px4-fw-offboard": PX4,
             "ardupilot-copter": ARDUPILOT, "ardupilot-plane": ARDUPILOT}
PX4_FENCE = {"GF_ACTION": 3.0, "GF_MAX_HOR_DIST": 2000.0, "GF_MAX_VER_DIST": 200.0}
AP_FENCE = {"FENCE_ENABLE": 1.0, "FENCE_TYPE": 3.0, "FENCE_ACTION": 1.0,
            "FENCE_RADIUS": 2000.0, "FENCE_ALT_MAX": 200.0}
AIRSPEEDS = {"FW_AIRSPD_MIN": 10.0, "FW_AIRSPD_MAX": 30.0, "FW_AIRSPD_TRIM": 20.0,
             "ARSPD_FBW_MIN": 10.0, "ARSPD_FBW_MAX": 30.0, "AIRSPEED_MIN": 10.0,
             "AIRSPEED_MAX": 30.0}


def _check(adapter: str, vehicle_type: int | None, params: dict[str, float] | None = None,
           accept: bool = False) -> preflight.PreflightReport:
    fence = PX4_FENCE if AUTOPILOT[adapter] == PX4 else AP_FENCE
    return preflight.check(make_adapter(adapter), {**AIRSPEEDS, **fence, **(params or {})},
                           GuidanceParams(), autopilot=AUTOPILOT[adapter],
                           vehicle_type=vehicle_type, guidance_hz=20.0,
                           accept_flyaway_risk=accept)


@pytest.mark.parametrize("adapter", ["px4-multicopter", "ardupilot-copter"])
def test_a_velocity_adapter_is_refused_on_a_fixed_wing(adapter: str) -> None:
    report = _check(adapter, FW)
    assert len(report.fatal) == 1 and "\n" not in report.fatal[0]
    assert "velocity setpoints" in report.fatal[0] and "MAV_TYPE_FIXED_WING" in report.fatal[0]
    assert _check(adapter, QUAD).fatal == []


@pytest.mark.parametrize("adapter", ["px4-fw-course", "px4-fw-offboard", "ardupilot-plane"])
@pytest.mark.parametrize("vehicle_type", [
    mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_TYPE_HEXAROTOR, mavlink2.MAV_TYPE_OCTOROTOR,
    mavlink2.MAV_TYPE_TRICOPTER, mavlink2.MAV_TYPE_COAXIAL, mavlink2.MAV_TYPE_HELICOPTER])
def test_a_course_adapter_is_refused_on_a_multicopter(adapter: str, vehicle_type: int) -> None:
    report = _check(adapter, vehicle_type)
    assert len(report.fatal) == 1 and "course commands" in report.fatal[0], report.fatal
    assert _check(adapter, FW).fatal == []


def test_the_stubs_unicycle_is_no_airframe_the_rule_knows() -> None:
    """The paper's unicycle reports MAV_TYPE_GENERIC: the demo's px4-multicopter flies it."""
    assert _check("px4-multicopter", GENERIC).fatal == []


@pytest.mark.parametrize(("adapter", "params", "why"), [
    ("px4-fw-course", {"GF_MAX_HOR_DIST": 0.0}, "GF_MAX_HOR_DIST = 0"),
    ("px4-fw-course", {"GF_ACTION": 1.0}, "GF_ACTION = 1"),  # warning only
    ("px4-fw-course", {"GF_ACTION": 4.0}, "GF_ACTION = 4"),  # terminate: a crash
    ("ardupilot-plane", {"FENCE_ENABLE": 0.0}, "FENCE_ENABLE = 0"),
    ("ardupilot-plane", {"FENCE_TYPE": 4.0}, "FENCE_TYPE = 4"),  # Plane's default: polygon
    ("ardupilot-plane", {"FENCE_ACTION": 0.0}, "FENCE_ACTION = 0"),  # report only
    # GUIDED return: a GUIDED aircraft stays GUIDED on the companion's last course
    ("ardupilot-plane", {"FENCE_ACTION": 6.0}, "FENCE_ACTION = 6"),
    ("ardupilot-plane", {"FENCE_ACTION": 7.0}, "FENCE_ACTION = 7"),  # throttle to a pilot
    ("px4-fw-course", {"GF_MAX_HOR_DIST": float("nan")}, "unreadable"),
])
def test_a_course_path_needs_the_autopilots_fence(adapter: str, params: dict[str, float],
                                                  why: str) -> None:
    report = _check(adapter, FW, params)
    assert len(report.fatal) == 1 and why in report.fatal[0], report.fatal
    assert "accept_flyaway_risk" in report.fatal[0]
    accepted = _check(adapter, FW, params, accept=True)
    assert accepted.fatal == [] and len(accepted.warnings) == 1 and why in accepted.warnings[0]
    assert _check(adapter, FW).fatal == [] and _check(adapter, FW).warnings == []


def test_an_unreadable_fence_refuses_a_course_path() -> None:
    report = preflight.check(make_adapter("px4-fw-course"), AIRSPEEDS, GuidanceParams(),
                             autopilot=PX4, vehicle_type=FW, guidance_hz=20.0)
    assert len(report.fatal) == 1 and "unreadable" in report.fatal[0]


@pytest.mark.parametrize("adapter", ["px4-multicopter", "px4-fw-offboard", "ardupilot-copter"])
def test_stream_paths_are_bounded_by_the_loss_failsafe_not_the_fence(adapter: str) -> None:
    """Without any fence: their own loss failsafe (COM_OF_LOSS_T, GUID_TIMEOUT) ends them."""
    params = {"GF_MAX_HOR_DIST": 0.0, "FENCE_ENABLE": 0.0}
    vehicle_type = QUAD if adapter != "px4-fw-offboard" else FW
    assert _check(adapter, vehicle_type, params).fatal == []
