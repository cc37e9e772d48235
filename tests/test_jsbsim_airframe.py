"""The JSBSim airframe (sim.stub.jsbsim_airframe): driven through its FCS inputs only, inside
the roll limit and above 1.2 x stall on the FDM's own state, and the stub's refusals."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("jsbsim", reason="the jsbsim extra is not installed (pip install '.[jsbsim]')")

from companion.config.geo import GeoOrigin
from sim.fleet.ports import free_port_bases
from sim.stub.airframes import Demand, DemandKind
from sim.stub.config import StartState, StubConfig
from sim.stub.fw_control import CourseLaw
from sim.stub.host import StubHost
from sim.stub.jsbsim_airframe import (
    AIRCRAFT,
    FCS_INPUTS,
    JsbsimAirframe,
)
from sim.stub.server import StubServer

STEP_S = 0.02
CUB = AIRCRAFT["J3Cub"]


def _cub() -> JsbsimAirframe:
    return JsbsimAirframe(0.0, 0.0, 100.0, 0.0, CUB.limits(), GeoOrigin(), step_s=STEP_S,
                          course_law=CourseLaw("px4", math.radians(45.0)))


def _fly(frame: JsbsimAirframe, demand: Demand, seconds: float,
         rows: list[tuple[float, float, float]],
         wind_m_s: tuple[float, float] = (0.0, 0.0)) -> None:
    for _ in range(round(seconds / STEP_S)):
        frame.step(demand, wind_m_s, STEP_S)  # (the wind the stub's vehicle knows)
        roll, _, _ = frame.attitude()
        s = frame.state()
        rows.append((roll, s.airspeed_m_s, s.h_m))


def _manoeuvres(frame: JsbsimAirframe) -> list[tuple[float, float, float]]:
    """Hard left and right turns at the turn-rate limit, the slowest and fastest airspeeds, a
    climb at the climb limit and a descent: what the guidance may ask."""
    rows: list[tuple[float, float, float]] = []
    lo, hi = CUB.airspeed_min_m_s, CUB.airspeed_max_m_s
    course = Demand(DemandKind.COURSE, h_m=100.0, speed_m_s=lo, course_rad=math.pi)
    _fly(frame, course, 20.0, rows)                                   # a 180-degree turn, slow
    _fly(frame, course._replace(course_rad=0.0, speed_m_s=hi), 20.0, rows)  # back, fast
    _fly(frame, course._replace(course_rad=0.0, h_m=200.0), 60.0, rows)     # climb, slow
    _fly(frame, course._replace(course_rad=0.0, h_m=100.0, speed_m_s=hi), 30.0, rows)
    loiter = Demand(DemandKind.POSITION, x_m=0.0, y_m=0.0, h_m=100.0, speed_m_s=lo)
    _fly(frame, loiter, 60.0, rows)                                   # the loiter circle
    return rows


def test_flies_through_its_flight_control_inputs_only() -> None:
    frame = _cub()
    _manoeuvres(frame)
    assert frame.writes_in_flight == set(FCS_INPUTS)


def test_roll_within_the_limit_and_airspeed_above_stall_on_the_fdm_state() -> None:
    frame = _cub()
    stall = frame.stall_speed_m_s()
    assert stall is not None and 15.0 < stall < 17.5  # J3Cub, ~590 m AMSL
    rows = _manoeuvres(frame)
    roll_max = max(abs(r) for r, _, _ in rows)
    airspeed_min = min(v for _, v, _ in rows)
    assert roll_max <= math.radians(45.0 + 2.0), math.degrees(roll_max)
    assert airspeed_min >= 1.2 * stall, (airspeed_min, stall)
    # it did turn and climb: the test flew the manoeuvres, not level flight
    assert roll_max > math.radians(15.0)
    assert max(h for _, _, h in rows) > 190.0


def test_holds_altitude_and_course_once_settled() -> None:
    frame = _cub()
    rows: list[tuple[float, float, float]] = []
    _fly(frame, Demand(DemandKind.COURSE, h_m=100.0, speed_m_s=23.0, course_rad=0.5), 40.0,
         rows)
    last = rows[-500:]  # the last 10 s
    assert max(abs(h - 100.0) for _, _, h in last) < 3.0
    assert max(abs(v - 23.0) for _, v, _ in last) < 1.5
    heading = frame.state().psi_rad
    assert abs(math.atan2(math.sin(heading - 0.5), math.cos(heading - 0.5))) < math.radians(3)


@pytest.mark.process
@pytest.mark.parametrize("args, needle", [
    (["--airframe", "jsbsim"], "start altitude 0 m"),
    (["--airframe", "jsbsim", "--start", "0,0,100,0", "--model", "NoSuchPlane"],
     "--model NoSuchPlane: not an aircraft the jsbsim package ships"),
    (["--airframe", "jsbsim", "--start", "0,0,100,0", "--model", "c172p"],
     "--model c172p: no airspeeds and climb limit for it yet"),
    (["--airframe", "fixed-wing", "--model", "J3Cub"], "--model needs --airframe jsbsim"),
    (["--airframe", "jsbsim", "--count", "2", "--starts", "STARTS"], "start altitude 0 m"),
])
def test_the_stub_refuses_what_it_cannot_fly(args: list[str], needle: str,
                                            tmp_path: Path) -> None:
    starts = tmp_path / "starts.csv"  # the second vehicle of a host on the ground
    starts.write_text("- [0, 0, 100, 0]\n- [50, 0, 0, 0]\n")
    args = [str(starts) if a == "STARTS" else a for a in args]
    done = subprocess.run([sys.executable, "-m", "sim.stub", "--no-gcs", *args],
                          check=False, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], done.stderr


ROOT = Path(__file__).resolve().parent.parent
PAPER_JSBSIM = ROOT / "configs" / "paper-jsbsim.yaml"


@pytest.mark.process
def test_the_launcher_refuses_a_jsbsim_fleet_it_cannot_fly() -> None:
    # configs/paper.yaml: px4-multicopter vehicles, airspeed limits 10..30 m/s (below stall)
    done = subprocess.run([sys.executable, "scripts/launch_fleet.py", "configs/paper.yaml",
                           "--airframe", "jsbsim", "--check"], cwd=ROOT, check=False,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    err = done.stderr
    for name in ("uav1", "uav2", "uav3"):
        assert f"{name}: adapter px4-multicopter flies no fixed-wing" in err
        assert f"{name}: limits.airspeed 10..30 m/s is outside J3Cub's 22..34" in err
        assert f"{name}: limits.climb_rate_max_m_s 5 is more than J3Cub climbs (2 m/s)" in err


@pytest.mark.process
def test_the_paper_scenario_flown_by_jsbsim_aircraft_in_lockstep(tmp_path: Path) -> None:
    """Three J3Cubs on px4-fw-course, 500 s in lockstep: every one engaged in Guided Course,
    on the circle over the last 100 s (the figures are docs/simulation.md's), and on the FDM's
    own state (fdm.csv) never banked past PX4's 50-degree FW_R_LIM + 2 nor slower than
    1.2 x stall (16.6 m/s: JsbsimAirframe.stall_speed_m_s at 588 m AMSL)."""
    bases = free_port_bases(3)
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "scripts/launch_fleet.py", str(PAPER_JSBSIM), "--airframe", "jsbsim",
         "--companion", "--lockstep", "--out", str(out), "--quiet", "--no-figures",
         "--api-bind-base", str(bases[0]), "--api-remote-base", str(bases[1]),
         "--gcs-bind-base", str(bases[2]), "--gcs-remote-port", str(bases[3])],
        cwd=ROOT, check=False, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    ranges = metrics["criteria"]["range"]["vehicles"]
    assert set(ranges) == {"uav1", "uav2", "uav3"}
    for name, row in ranges.items():
        # measured 14.7-15.5 m (the kinematic fixed-wing: 3.6-4.8 m): docs/simulation.md
        assert row["value"] < 20.0, (name, row)
    for sysid in (1, 2, 3):
        summary = json.loads((out / f"stub-{sysid}" / "summary.json").read_text())
        assert any(t["to_mode"] == "GUIDED_COURSE" for t in summary["mode_transitions"])
        with (out / f"stub-{sysid}" / "fdm.csv").open() as f:
            rows = list(csv.DictReader(f))
        assert len(rows) > 4000
        roll_max = max(abs(float(r["roll_rad"])) for r in rows)
        assert math.radians(15.0) < roll_max <= math.radians(50.0 + 2.0), roll_max
        assert min(float(r["true_airspeed_m_s"]) for r in rows) >= 1.2 * 16.6


def _jsbsim_server(sysid: int = 1) -> StubServer:
    return StubServer(StubConfig(sysid=sysid, name=f"uav{sysid}", airframe="fixed-wing",
                                 dynamics="jsbsim", start=StartState(0.0, 0.0, 100.0, 0.0),
                                 gcs_bind=None, gcs_remote=None))


def test_attitude_telemetry_is_the_fdm_attitude() -> None:
    server = _jsbsim_server()
    frame = server.vehicle.airframe
    assert isinstance(frame, JsbsimAirframe)
    assert server.vehicle.fixed_wing
    server.vehicle.advance_to(2.0)
    _, roll, pitch, yaw, p, q, r = server.telemetry.attitude_values()
    assert (roll, pitch, p, q, r) == frame.body_attitude()[:2] + frame.body_attitude()[3:]
    # level flight holds a nose-up angle of attack: the pitch is above the flight path (the
    # kinematic models derive the pitch from the climb angle: equal to it)
    s = server.vehicle.state()
    assert pitch - math.atan2(s.up_m_s, s.airspeed_m_s) > math.radians(0.5)
    assert math.isfinite(yaw)
    # the personality serves the aircraft's airspeeds (22..28 m/s, cruise 24)
    assert server.vehicle.params.get("FW_AIRSPD_MIN") == CUB.airspeed_min_m_s
    assert server.vehicle.params.get("FW_AIRSPD_TRIM") == CUB.airspeed_cruise_m_s


def test_a_host_mixes_jsbsim_and_batched_kinematic_vehicles() -> None:
    host = StubHost([
        StubConfig(sysid=1, name="uav1", airframe="fixed-wing", dynamics="jsbsim",
                   start=StartState(0.0, 0.0, 100.0, 0.0), gcs_bind=None, gcs_remote=None),
        StubConfig(sysid=2, name="uav2", airframe="fixed-wing",
                   start=StartState(500.0, 0.0, 100.0, 0.0), gcs_bind=None, gcs_remote=None),
    ])
    for v in host.vehicles:
        v.request_arm(force=True)
    k0 = [v.k for v in host.vehicles]
    host.advance((max(k0) + 500) * host.vehicles[0].step_s + 1e-6)
    jsb, kin = (v.state() for v in host.vehicles)
    assert isinstance(host.vehicles[0].airframe, JsbsimAirframe)
    assert host.vehicles[0].k == host.vehicles[1].k == max(k0) + 500  # one grid for both
    # both hold level flight in Hold (loiter about where they started), the Cub at cruise
    assert jsb.airspeed_m_s == pytest.approx(CUB.airspeed_cruise_m_s, abs=1.5)
    assert jsb.h_m == pytest.approx(100.0, abs=5.0)
    assert math.hypot(jsb.x_m, jsb.y_m) > 50.0 and math.hypot(kin.x_m - 500.0, kin.y_m) > 50.0


def _level_airspeeds(turbulence: tuple[str, int] | None, seconds: float = 30.0) -> list[float]:
    limits, trim = CUB.limits(), CUB.airspeed_cruise_m_s
    frame = JsbsimAirframe(0.0, 0.0, 100.0, 0.0, limits, GeoOrigin(), step_s=STEP_S,
                           wind_m_s=(6.0, 0.0), turbulence=turbulence)
    rows: list[tuple[float, float, float]] = []
    _fly(frame, Demand(DemandKind.COURSE, h_m=100.0, speed_m_s=trim, course_rad=0.0), seconds,
         rows, (6.0, 0.0))
    assert frame.writes_in_flight == set(FCS_INPUTS)  # turbulence is set before the flight
    return [v for _, v, _ in rows]


def test_the_steady_wind_carries_the_aircraft() -> None:
    """Ground velocity = air velocity + the wind (JSBSim's atmosphere, set after run_ic)."""
    limits, trim = CUB.limits(), CUB.airspeed_cruise_m_s
    frame = JsbsimAirframe(0.0, 0.0, 100.0, 0.0, limits, GeoOrigin(), step_s=STEP_S,
                           wind_m_s=(6.0, -3.0))
    rows: list[tuple[float, float, float]] = []
    _fly(frame, Demand(DemandKind.COURSE, h_m=100.0, speed_m_s=trim, course_rad=0.0), 40.0,
         rows, (6.0, -3.0))
    s = frame.state()
    air_e = s.airspeed_m_s * math.cos(s.psi_rad)  # (level flight, small sideslip)
    air_n = s.airspeed_m_s * math.sin(s.psi_rad)
    assert s.east_m_s == pytest.approx(air_e + 6.0, abs=0.5)
    assert s.north_m_s == pytest.approx(air_n - 3.0, abs=0.5)
    # the course over ground is the demanded one (east): the crab holds it in the crosswind
    assert abs(math.atan2(s.north_m_s, s.east_m_s)) < math.radians(2.0)
    assert s.psi_rad > math.radians(4.0)  # crabbed north, into the wind blowing south


def test_turbulence_is_seeded_and_felt() -> None:
    calm = _level_airspeeds(None)
    light = _level_airspeeds(("light", 1))
    again = _level_airspeeds(("light", 1))
    other = _level_airspeeds(("light", 2))
    assert light == again  # the seed makes the run
    assert light != other
    spread = [max(v[500:]) - min(v[500:]) for v in (calm, light, other)]
    assert spread[0] < 0.5  # steady wind alone: the airspeed held
    assert spread[1] > 1.0 and spread[2] > 1.0


@pytest.mark.process
def test_turbulence_is_refused_where_nothing_flies_it(tmp_path: Path) -> None:
    stub = subprocess.run([sys.executable, "-m", "sim.stub", "--no-gcs", "--airframe",
                           "fixed-wing", "--turbulence", "light"], check=False,
                          capture_output=True, text=True, timeout=60)
    assert stub.returncode == 2
    assert "--turbulence needs --airframe jsbsim" in stub.stderr
    scenario = tmp_path / "turbulent.yaml"
    scenario.write_text(PAPER_JSBSIM.read_text().replace(
        "wind_m_s: [0, 0]\n", "wind_m_s: [6, 0]\nturbulence: {severity: light, seed: 3}\n"))
    fleet = subprocess.run([sys.executable, "scripts/launch_fleet.py", str(scenario),
                            "--check"], cwd=ROOT, check=False, capture_output=True, text=True,
                           timeout=60)
    assert fleet.returncode == 2
    assert "turbulence: only JSBSim aircraft fly it (--airframe jsbsim)" in fleet.stderr
    jsbsim = subprocess.run([sys.executable, "scripts/launch_fleet.py", str(scenario),
                             "--airframe", "jsbsim", "--check"], cwd=ROOT, check=False,
                            capture_output=True, text=True, timeout=60)
    assert jsbsim.returncode == 0, jsbsim.stderr
    kinematic = subprocess.run([sys.executable, "-m", "sim.cli", "scenario", str(scenario),
                                "--out", str(tmp_path / "out"), "--no-figures"], cwd=ROOT,
                               check=False, capture_output=True, text=True, timeout=120)
    assert kinematic.returncode == 2, kinematic.stderr
    assert "turbulence: the kinematic simulator has no turbulence model" in kinematic.stderr
