"""The course adapters' refusal policy (companion.adapters.course) and the pre-flight's reading
of ArduPlane's airspeed parameters under either firmware's names (ArduPilot PR #26025).

A value the vehicle refused is never re-sent: no ACK -> again at once; DENIED / FAILED -> on
that channel's next occasion (value moved past the deadband, or the refresh); UNSUPPORTED ->
the channel is dropped for good and the pre-flight refuses the adapter.
"""

from __future__ import annotations

import asyncio
import itertools
import math

from companion.adapters import Setpoint, VehicleContext
from companion.adapters.autopilots import ARDUPLANE_GUIDED
from companion.adapters.base import AirspeedLimits, CommandSpec
from companion.adapters.course import CourseCommands, ardupilot_plane, px4_fw_course
from companion.clock import MissionClock
from companion.config.companion import OffboardConfig, VehicleLinkConfig, WatchdogConfig
from companion.config.geo import GeoOrigin
from companion.fleet.preflight import autopilot_airspeed_limits, autopilot_cruise_m_s, check
from companion.guidance import GuidanceParams
from companion.mavlink.enums import MavAutopilot, MavResult
from companion.telemetry import TelemetryState
from companion.vehicle.lifecycle import Phase
from companion.vehicle.session import VehicleSession

ORIGIN = GeoOrigin.model_validate({})
TICK_S = 0.05  # 20 Hz guidance


def ctx(t_s: float) -> VehicleContext:
    return VehicleContext(t_s=t_s, encoder=None, target_system=1, time_boot_ms=0,
                          telemetry=TelemetryState(1, ORIGIN), origin_alt_amsl_m=0.0,
                          in_control_mode=True)


def setpoint(course_deg: float = 90.0, airspeed_m_s: float = 20.0,
             altitude_m: float = 100.0) -> Setpoint:
    c = math.radians(course_deg)
    return Setpoint(math.sin(c) * airspeed_m_s, math.cos(c) * airspeed_m_s, 0.0, 0.0, 0.0,
                    airspeed_m_s, altitude_m)


def fly(adapter: CourseCommands, seconds: float, results: dict[str, int | None],
        make: object = None, t0_s: float = 0.0) -> list[CommandSpec]:
    """Tick the adapter for ``seconds``, answering every command with ``results[key]``
    (missing keys: ACCEPTED); returns every command it sent. ``make(t)``: the setpoint
    (default: a constant one)."""
    if make is None:
        make = lambda t: setpoint()  # noqa: E731
    assert callable(make)
    sent: list[CommandSpec] = []
    for k in range(round(seconds / TICK_S)):
        t = t0_s + k * TICK_S
        for spec in adapter.output(make(t), ctx(t)).commands:
            sent.append(spec)
            adapter.command_result(spec, results.get(spec.key, MavResult.ACCEPTED))
    return sent


def count(sent: list[CommandSpec], key: str) -> int:
    return sum(1 for s in sent if s.key == key)


def test_a_refused_airspeed_is_not_resent_in_a_loop() -> None:
    """The old policy forgot a refused value, so it went out again the next tick: 20 FAILED
    commands a second. Now a constant refused demand goes out again only at the refresh."""
    adapter = ardupilot_plane()
    sent = fly(adapter, 10.0, {"airspeed": MavResult.FAILED})
    refresh_s = adapter.airspeed.refresh_s
    assert count(sent, "airspeed") == 1 + math.floor(10.0 / refresh_s - 1e-9)  # 0, 5 s
    assert count(sent, "course") == count(sent, "airspeed")  # accepted: refresh only too


def test_a_refused_value_goes_out_again_on_its_next_occasion() -> None:
    """DENIED (PX4 Guided Course before a velocity estimate): the next course that moved past
    the deadband after the minimum interval is sent, not the refused one again."""
    adapter = px4_fw_course()
    first = fly(adapter, 1.0, {"course": MavResult.DENIED}, lambda t: setpoint(90.0))
    assert count(first, "course") == 1
    turning = fly(adapter, 1.0, {"course": MavResult.DENIED},
                  lambda t: setpoint(90.0 + 20.0 * t), t0_s=1.0)  # 20 deg/s
    # one per minimum interval (0.2 s) while the value keeps moving, never per tick
    assert 4 <= count(turning, "course") <= 5
    assert all(abs(b.params[1] - a.params[1]) > adapter.course.deadband
               for a, b in itertools.pairwise(turning) if a.key == b.key)


def test_no_answer_is_resent_at_once() -> None:
    adapter = ardupilot_plane()
    sent = fly(adapter, 0.5, {"altitude": None})  # every altitude command lost
    assert count(sent, "altitude") == round(0.5 / TICK_S)
    assert count(sent, "course") == 1


def test_unsupported_drops_the_channel_for_good() -> None:
    adapter = ardupilot_plane()
    sent = fly(adapter, 1.0, {"airspeed": MavResult.UNSUPPORTED})
    assert count(sent, "airspeed") == 1 and adapter.unsupported == {"airspeed"}
    adapter.reset()  # the mode was left and entered again: still not sent
    later = fly(adapter, 12.0, {}, lambda t: setpoint(90.0 + t, 10.0 + t), t0_s=1.0)
    assert count(later, "airspeed") == 0 and count(later, "course") > 10


def test_airspeed_refusal_with_unknown_limits_is_logged_not_guessed() -> None:
    adapter = ardupilot_plane()
    spec = adapter.output(setpoint(airspeed_m_s=30.0), ctx(0.0)).commands[1]
    assert spec.key == "airspeed" and spec.params[1] == 30.0  # not clamped: unknown
    note = adapter.command_result(spec, MavResult.FAILED)
    assert note is not None and "limits unknown" in note
    assert adapter.airspeed_limits == AirspeedLimits()  # nothing learnt
    adapter = ardupilot_plane()
    adapter.airspeed_limits = AirspeedLimits(9.0, 22.0)
    spec = adapter.output(setpoint(airspeed_m_s=30.0), ctx(0.0)).commands[1]
    assert spec.params[1] == 22.0  # clamped to what the pre-flight read
    assert adapter.command_result(spec, MavResult.FAILED) is None


GUIDANCE = GuidanceParams()


def preflight(params: dict[str, float], unsupported: tuple[str, ...] = ()) -> object:
    return check(ardupilot_plane(), params, GUIDANCE, autopilot=int(MavAutopilot.ARDUPILOTMEGA),
                 vehicle_type=1, guidance_hz=20.0, unsupported=unsupported,
                 accept_flyaway_risk=True)  # the fence rule: test_preflight_safety


def test_preflight_reads_either_firmwares_airspeed_names() -> None:
    current = {"AIRSPEED_MIN": 9.0, "AIRSPEED_MAX": 22.0, "AIRSPEED_CRUISE": 12.0}
    before_4_5 = {"ARSPD_FBW_MIN": 9.0, "ARSPD_FBW_MAX": 22.0, "TRIM_ARSPD_CM": 1200.0}
    for params, names in ((current, ["AIRSPEED_MIN", "AIRSPEED_MAX", "AIRSPEED_CRUISE"]),
                          (before_4_5, ["ARSPD_FBW_MIN", "ARSPD_FBW_MAX", "TRIM_ARSPD_CM"])):
        assert autopilot_airspeed_limits(params) == AirspeedLimits(9.0, 22.0)
        assert autopilot_cruise_m_s(params) == (names[2], 12.0)  # cm/s -> m/s
        report = preflight(params)
        assert report.airspeed_limits == AirspeedLimits(9.0, 22.0)  # type: ignore[attr-defined]
        assert report.airspeed_params == names  # type: ignore[attr-defined]
        assert not any("unreadable" in p for p in report.problems)  # type: ignore[attr-defined]
    # the profile asks for the current names, and for the old ones only if those are missing
    assert ARDUPLANE_GUIDED.preflight_params == ("AIRSPEED_MIN", "AIRSPEED_MAX",
                                                 "AIRSPEED_CRUISE", "GUIDED_P")
    assert ARDUPLANE_GUIDED.fallback_params(current) == []
    assert ARDUPLANE_GUIDED.fallback_params({}) == ["ARSPD_FBW_MIN", "ARSPD_FBW_MAX",
                                                    "TRIM_ARSPD_CM"]
    problems = preflight({}).problems  # type: ignore[attr-defined]
    assert "AIRSPEED_MIN unreadable (nor ARSPD_FBW_MIN, its name before ArduPilot 4.5)" \
        in problems


def test_preflight_refuses_an_adapter_whose_channel_is_unsupported() -> None:
    report = preflight({"AIRSPEED_MIN": 9.0, "AIRSPEED_MAX": 22.0}, ("course",))
    assert len(report.fatal) == 1  # type: ignore[attr-defined]
    assert "UNSUPPORTED" in report.fatal[0] and "course" in report.fatal[0]  # type: ignore


def test_session_ends_commanding_on_unsupported_and_logs_changes_once() -> None:
    async def scenario() -> None:
        events: list[str] = []
        session = VehicleSession(
            config=VehicleLinkConfig(name="uav1", link="udpin://127.0.0.1:0", sysid=1,
                                     adapter="ardupilot-plane"),
            index=0, origin=ORIGIN, clock=MissionClock(0.0), adapter=ardupilot_plane(),
            offboard=OffboardConfig(), watchdogs=WatchdogConfig(),
            on_event=lambda s, text, fields: events.append(text))
        session.lifecycle.phase = Phase.OFFBOARD
        loop = asyncio.get_running_loop()

        def answer(spec: CommandSpec, result: int) -> None:
            fut: asyncio.Future[int] = loop.create_future()
            fut.set_result(result)
            session._command_done(spec, fut)

        out = session.adapter.output(setpoint(), ctx(0.0))
        course, airspeed = out.commands[0], out.commands[1]
        for _ in range(3):
            answer(airspeed, MavResult.FAILED)
        assert events == ["airspeed command FAILED"]  # once per change of result
        assert session.lifecycle.phase == Phase.OFFBOARD
        answer(course, MavResult.UNSUPPORTED)
        answer(course, MavResult.UNSUPPORTED)
        assert session.unsupported_channels == {"course"}
        assert session.lifecycle.phase == Phase.ENDED
        assert events[1:] == ["course command UNSUPPORTED",
                              "command path unsupported: no longer commanding"]
        await session.close()

    asyncio.run(scenario())


def test_unsupported_after_accepted_is_a_refusal_not_a_missing_channel() -> None:
    """ACKs carry only the command id: an UNSUPPORTED for a channel the autopilot accepted
    before is a late or duplicated ACK, and must not end commanding the vehicle."""
    adapter = ardupilot_plane()
    spec = CommandSpec("course", 43002, (0.0, 90.0, 6.0))
    assert adapter.command_result(spec, int(MavResult.ACCEPTED)) is None
    note = adapter.command_result(spec, int(MavResult.UNSUPPORTED))
    assert note is not None and "refusal" in note and "course" not in adapter.unsupported
    fresh = ardupilot_plane()
    fresh.command_result(spec, int(MavResult.UNSUPPORTED))
    assert "course" in fresh.unsupported
