"""The course paths' lead (companion.adapters.base.CourseLead, used by
companion.adapters.course): the air-relative heading is led by its rate times the autopilot's
time constant and commanded as the ground course it gives in the setpoint's wind, and a held
command anticipates half its own hold (docs/guidance.md section 12.4, "Over MAVLink")."""

from __future__ import annotations

import itertools
import math

import pytest

from companion.adapters import Setpoint, VehicleContext
from companion.adapters.base import CourseLead
from companion.adapters.course import px4_fw_course
from companion.config.geo import GeoOrigin
from companion.telemetry import TelemetryState

RATE_DEG_S = 3.8  # the orbit's: 20 m/s on 300 m
TICK_S = 0.05


def _setpoint(t_s: float, wind: tuple[float, float] = (0.0, 0.0),
              airspeed: float = 20.0) -> Setpoint:
    h = math.radians(90.0 + RATE_DEG_S * t_s)  # ENU heading, turning counter-clockwise
    return Setpoint(airspeed * math.cos(h) + wind[0], airspeed * math.sin(h) + wind[1], 0.0,
                    0.0, h, airspeed)


def _course_of(heading_deg: float, airspeed: float, wind: tuple[float, float]) -> float:
    h = math.radians(heading_deg)
    return math.degrees(math.atan2(airspeed * math.cos(h) + wind[0],
                                   airspeed * math.sin(h) + wind[1])) % 360.0


def _angle(a: float, b: float) -> float:
    return (a - b + 180.0) % 360.0 - 180.0


def test_without_wind_the_course_leads_by_rate_times_time_constant() -> None:
    lead = CourseLead()
    for k in range(100):
        sp = _setpoint(k * TICK_S)
        led = lead.setpoint_course_deg(sp, k * TICK_S)
    # the course (clockwise from north) falls while the heading turns counter-clockwise
    assert _angle(led, sp.course_deg) == pytest.approx(-RATE_DEG_S * lead.time_constant_s,
                                                       abs=0.01)


def test_in_wind_the_heading_is_led_and_commanded_as_its_ground_course() -> None:
    wind = (0.0, -8.0)
    lead = CourseLead()
    for k in range(100):
        t = k * TICK_S
        sp = _setpoint(t, wind)
        led = lead.setpoint_course_deg(sp, t)
    heading_deg = math.degrees(sp.heading_rad) + RATE_DEG_S * lead.time_constant_s
    assert led == pytest.approx(_course_of(heading_deg, 20.0, wind), abs=0.01)


def test_a_held_course_anticipates_half_its_hold() -> None:
    lead = CourseLead()
    for k in range(100):
        led = lead.setpoint_course_deg(_setpoint(k * TICK_S), k * TICK_S)
    assert _angle(lead.held_course_deg(led, 0.3), led) == pytest.approx(-RATE_DEG_S * 0.15,
                                                                        abs=0.01)
    assert lead.held_course_deg(led, 0.0) == pytest.approx(led)
    capped = lead.held_course_deg(led, 5.0)  # the refresh: at most hold_max_s anticipated
    assert _angle(capped, led) == pytest.approx(-RATE_DEG_S * lead.hold_max_s / 2, abs=0.01)


def test_the_adapter_sends_the_anticipated_course_and_keeps_its_deadband_on_the_led_one(
        ) -> None:
    adapter = px4_fw_course()
    origin = GeoOrigin.model_validate({})
    sent: list[tuple[float, float, float]] = []  # (t, sent course, led course)
    for k in range(200):
        t = k * TICK_S
        ctx = VehicleContext(t_s=t, encoder=None, target_system=1, time_boot_ms=0,
                             telemetry=TelemetryState(1, origin), origin_alt_amsl_m=0.0,
                             in_control_mode=True)
        out = adapter.output(_setpoint(t), ctx)
        for spec in out.commands:
            if spec.key == "course":
                sent.append((t, spec.params[1], float(out.record["course_deg"])))
                assert out.record["held_course_deg"] == pytest.approx(spec.params[1], abs=0.01)
            adapter.command_result(spec, 0)
    sent = sent[5:]  # (once the lead's rate filter has settled: 0.2 s)
    steps = [b[0] - a[0] for a, b in itertools.pairwise(sent)]
    assert all(s == pytest.approx(0.3) for s in steps), steps  # 1 deg deadband, 3.8 deg/s
    for t, course, led in sent[1:]:
        assert _angle(course, led) == pytest.approx(-RATE_DEG_S * 0.15, abs=0.05), t
