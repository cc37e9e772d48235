"""The fixed-wing course loops: the firmware's laws as the stub flies them (sim.stub.fw_control:
PX4 Guided Course's heading -> lateral acceleration, ArduPlane GUIDED's course error -> bank),
the parameters they read (FW_R_LIM / ROLL_LIMIT_DEG / LIM_ROLL_CD, FW_R_TC / RLL2SRV_TCONST,
GUIDED_P), and the companion's model of the same loops (companion.adapters.course_loop), whose
time constant the course command's lead uses: the stub's kinematic fixed-wing must lag a
turning course by what the companion expects, or the lead is wrong by the difference."""

from __future__ import annotations

import math

import pytest

from companion.adapters import Setpoint, VehicleContext
from companion.adapters.course import ardupilot_plane, px4_fw_course
from companion.adapters.course_loop import (
    ARDUPLANE_COURSE_LOOP,
    PX4_COURSE_GAIN_1_S,
    PX4_COURSE_LOOP,
    course_loop_from_params,
)
from companion.config.geo import GeoOrigin
from companion.frames import GRAVITY_M_S2
from companion.telemetry import TelemetryState
from sim.stub.airframes import Demand, DemandKind, UnicycleAirframe
from sim.stub.config import StartState, StubConfig
from sim.stub.fw_control import ardupilot_guided_roll_rad, px4_course_turn_rate_rad_s
from sim.stub.server import StubServer

STEP_S = 0.02


def test_px4s_law_is_p_sin_error_and_saturates_beyond_90_degrees() -> None:
    p = PX4_COURSE_GAIN_1_S
    assert px4_course_turn_rate_rad_s(0.1, 0.0) == pytest.approx(p * math.sin(0.1))
    assert px4_course_turn_rate_rad_s(-0.1, 0.0) == pytest.approx(-p * math.sin(0.1))
    # beyond 90 degrees the full rate, the shorter way round
    assert px4_course_turn_rate_rad_s(math.radians(120.0), 0.0) == pytest.approx(p)
    assert px4_course_turn_rate_rad_s(math.radians(-120.0), 0.0) == pytest.approx(-p)
    # nearly behind: the sense of the cross product (PX4 turns right on a zero one)
    assert px4_course_turn_rate_rad_s(math.radians(179.0), 0.0) == pytest.approx(p)
    assert px4_course_turn_rate_rad_s(math.radians(181.0), 0.0) == pytest.approx(-p)
    # wrapped: 350 degrees left is 10 degrees right
    assert px4_course_turn_rate_rad_s(math.radians(-5.0), math.radians(5.0)) < 0.0
    assert px4_course_turn_rate_rad_s(math.radians(355.0), math.radians(5.0)) == pytest.approx(
        -p * math.sin(math.radians(10.0)))


def test_arduplanes_law_is_guided_p_times_error_within_its_bank_limit() -> None:
    # GUIDED_P 5000 cdeg/rad: 0.1 rad to the left (counter-clockwise) banks 5 degrees left
    assert math.degrees(ardupilot_guided_roll_rad(0.1, 0.0, 5000.0, math.radians(45.0))) \
        == pytest.approx(-5.0)
    assert math.degrees(ardupilot_guided_roll_rad(-0.1, 0.0, 2500.0, math.radians(45.0))) \
        == pytest.approx(2.5)
    assert ardupilot_guided_roll_rad(2.0, 0.0, 5000.0, math.radians(30.0)) \
        == pytest.approx(-math.radians(30.0))


def test_the_companions_course_loop_time_constants() -> None:
    assert PX4_COURSE_LOOP.time_constant_s(26.0) == pytest.approx(1.0 / 0.8885)
    k = math.radians(50.0)  # GUIDED_P 5000: 50 degrees of bank per radian
    assert ARDUPLANE_COURSE_LOOP.time_constant_s(26.0) == pytest.approx(26.0 / (GRAVITY_M_S2 * k))
    halved = course_loop_from_params("ardupilot", {"GUIDED_P": 2500.0})
    assert halved.time_constant_s(26.0) == pytest.approx(
        2.0 * ARDUPLANE_COURSE_LOOP.time_constant_s(26.0))
    for bad in (math.nan, 0.0, -5.0):  # unusable: the firmware's default
        assert course_loop_from_params("ardupilot", {"GUIDED_P": bad}) == ARDUPLANE_COURSE_LOOP
    assert course_loop_from_params("px4", {}) == PX4_COURSE_LOOP


def _server(autopilot: str, overrides: dict[str, float] | None = None,
            dynamics: str = "kinematic") -> StubServer:
    return StubServer(StubConfig(sysid=1, name="uav1", autopilot=autopilot, airframe="fixed-wing",
                                 dynamics=dynamics, start=StartState(0.0, 0.0, 100.0, 0.0),
                                 param_overrides=overrides or {}))


@pytest.mark.parametrize(("autopilot", "guided_p"), [("px4", None), ("ardupilot", 5000.0),
                                                     ("ardupilot", 3000.0)])
def test_the_kinematic_fixed_wing_lags_a_turning_course_as_the_companion_models_it(
        autopilot: str, guided_p: float | None) -> None:
    """A course turning at 0.08 rad/s (the orbit's) at 18 m/s: the stub's kinematic fixed-wing,
    flying its firmware's law with the served parameters, lags it by omega x the time constant
    of the companion's CourseLoop for the same parameters (within 3 %)."""
    overrides = {} if guided_p is None else {"GUIDED_P": guided_p}
    server = _server(autopilot, overrides)
    frame = server.vehicle.airframe
    assert isinstance(frame, UnicycleAirframe) and frame.course_law is not None
    assert frame.course_law.autopilot == autopilot
    omega, speed = 0.08, 18.0  # (inside both autopilots' default airspeed limits)
    psi0 = frame.state().psi_rad
    lags = []
    for k in range(round(120.0 / STEP_S)):
        t = k * STEP_S
        course = psi0 + omega * t
        frame.step(Demand(DemandKind.COURSE, h_m=100.0, speed_m_s=speed, course_rad=course),
                   (0.0, 0.0), STEP_S)
        if t > 60.0:
            lags.append(math.remainder(course + omega * STEP_S - frame.state().psi_rad,
                                       math.tau))
    loop = course_loop_from_params(autopilot, overrides)
    expected = omega * loop.time_constant_s(speed)
    lag = sum(lags) / len(lags)
    # (ArduPlane: the bank's tangent, not the bank, sets the turn rate: 1.5 % here)
    assert lag == pytest.approx(expected, rel=0.03), (lag, expected)
    assert max(lags) - min(lags) < 0.01  # steady


@pytest.mark.parametrize(("autopilot", "name", "value", "limit_deg"),
                         [("px4", "FW_R_LIM", 35.0, 35.0),
                          ("ardupilot", "ROLL_LIMIT_DEG", 30.0, 30.0)])
def test_the_served_roll_limit_bounds_the_jsbsim_aircraft_and_changes_in_flight(
        autopilot: str, name: str, value: float, limit_deg: float) -> None:
    pytest.importorskip("jsbsim", reason="the jsbsim extra is not installed")
    from sim.stub.jsbsim_airframe import JsbsimAirframe  # noqa: PLC0415 (after the skip)

    server = _server(autopilot, dynamics="jsbsim")
    frame = server.vehicle.airframe
    assert isinstance(frame, JsbsimAirframe) and frame.course_law.autopilot == autopilot
    default = 50.0 if autopilot == "px4" else 45.0
    assert math.degrees(frame.course_law.roll_limit_rad) == pytest.approx(default)
    assert server.params.set_native(name, value) is None
    server.vehicle._apply_params()  # what every physics step does first
    assert math.degrees(frame.course_law.roll_limit_rad) == pytest.approx(limit_deg)
    rolls = []
    hard = Demand(DemandKind.COURSE, h_m=100.0, speed_m_s=26.0, course_rad=math.pi,
                  turn_rate_max_rad_s=10.0)
    for _ in range(round(20.0 / STEP_S)):
        frame.step(hard, (0.0, 0.0), STEP_S)
        rolls.append(abs(frame.fdm_state()[0]))
    assert math.radians(limit_deg - 3.0) < max(rolls) <= math.radians(limit_deg + 2.0)


def test_the_autopilots_serve_the_course_loops_parameters() -> None:
    px4 = _server("px4").params
    assert px4.get("FW_R_LIM") == 50.0 and px4.get("FW_R_TC") == pytest.approx(0.4)
    plane = _server("ardupilot")
    assert plane.params.get("ROLL_LIMIT_DEG") == 45.0
    assert plane.params.get("GUIDED_P") == 5000.0
    assert plane.params.get("RLL2SRV_TCONST") == pytest.approx(0.5)
    view = plane.personality.vehicle_params(plane.params)
    assert view.get("FW_R_LIM") == 45.0 and view.get("FW_R_TC") == pytest.approx(0.5)
    assert "FW_R_LIM" not in plane.params  # ArduPlane has no PX4 names on the wire
    old = StubServer(StubConfig(sysid=1, name="uav1", autopilot="ardupilot", airframe="fixed-wing",
                                start=StartState(0.0, 0.0, 100.0, 0.0), firmware="4.4.4",
                                param_overrides={"LIM_ROLL_CD": 3000}))
    assert "ROLL_LIMIT_DEG" not in old.params  # before 4.5: centidegrees
    frame = old.vehicle.airframe
    assert isinstance(frame, UnicycleAirframe) and frame.course_law is not None
    assert math.degrees(frame.course_law.roll_limit_rad) == pytest.approx(30.0)


def test_the_course_adapters_lead_is_the_autopilots_loop() -> None:
    """The course command leads by the loop of the autopilot it flies: PX4's 1.13 s, ArduPlane's
    V / (g K) at the commanded airspeed, with K from the GUIDED_P read at pre-flight."""
    origin = GeoOrigin.model_validate({})
    ctx = VehicleContext(t_s=0.0, encoder=None, target_system=1, time_boot_ms=0,
                         telemetry=TelemetryState(1, origin), origin_alt_amsl_m=0.0,
                         in_control_mode=True)
    h = math.radians(90.0)
    setpoint = Setpoint(20.0 * math.cos(h), 20.0 * math.sin(h), 0.0, 0.0, h, 20.0)
    px4 = px4_fw_course()
    px4.output(setpoint, ctx)
    assert px4.lead.time_constant_s == pytest.approx(1.0 / PX4_COURSE_GAIN_1_S)
    plane = ardupilot_plane()
    plane.output(setpoint, ctx)
    assert plane.lead.time_constant_s == pytest.approx(ARDUPLANE_COURSE_LOOP.time_constant_s(20.0))
    plane.course_loop = course_loop_from_params("ardupilot", {"GUIDED_P": 2500.0})
    plane.output(setpoint, ctx)
    slow = 2.0 * ARDUPLANE_COURSE_LOOP.time_constant_s(20.0)
    assert plane.lead.time_constant_s == pytest.approx(slow)
    # the lead's cap lets a steady turn at the rate limit be led in full
    assert plane.lead.max_deg == pytest.approx(math.degrees(0.2 * slow))


def test_a_course_error_loop_is_led_on_the_ground_course() -> None:
    """ArduPlane banks on the ground course's error: in 8 m/s of wind the command is the
    desired ground course plus atan(omega V / g) / K for the heading's rate omega, not the led
    heading's ground course (which also carries the crab's turning)."""
    origin = GeoOrigin.model_validate({})
    plane = ardupilot_plane()
    wind, airspeed, rate = (0.0, -8.0), 20.0, 0.066
    for k in range(200):
        t = k * 0.05
        ctx = VehicleContext(t_s=t, encoder=None, target_system=1, time_boot_ms=0,
                             telemetry=TelemetryState(1, origin), origin_alt_amsl_m=0.0,
                             in_control_mode=True)
        h = math.radians(90.0) + rate * t  # counter-clockwise
        sp = Setpoint(airspeed * math.cos(h) + wind[0], airspeed * math.sin(h) + wind[1], 0.0,
                      0.0, h, airspeed)
        out = plane.output(sp, ctx)
    lead_deg = math.degrees(ARDUPLANE_COURSE_LOOP.course_error_rad(rate, airspeed))
    led = float(out.record["course_deg"])
    desired = float(out.record["desired_course_deg"])
    assert (led - desired + 180.0) % 360.0 - 180.0 == pytest.approx(-lead_deg, abs=0.05)
