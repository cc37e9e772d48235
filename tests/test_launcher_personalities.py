"""Fleet launcher, one stub personality per vehicle (issue 5): the adapter -> personality table,
the adapters' precedence, each personality's start parameters (names and units), the
``--adapter`` command line and its errors, configs/mixed-fleet.yaml, and a short real run of
the mixed fleet where every stub announces the right autopilot and vehicle type."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any, get_args

import pytest

from companion.adapters import ADAPTER_NAMES
from companion.config.companion import AdapterName
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.params import decode_param_value, param_encoding_for
from sim.fleet.adapters import ADAPTER_STUBS
from sim.fleet.companion_config import companion_config_mapping
from sim.fleet.errors import LaunchError
from sim.fleet.launch_cli import main as launch_main
from sim.fleet.plans import PortScheme, plan_stubs, stub_argv, widen_for_time_scale
from sim.fleet.ports import free_port_bases
from sim.fleet.run import FleetRun
from sim.fleet.runs import fleet_with_companion
from sim.fleet.stub_params import fence_params
from sim.world.scenario import load_scenario_mapping, scenario_from_mapping
from tests.helpers.mav_client import MavClient
from tests.scenarios import PAPER_YAML, ROOT, paper_mapping

MIXED_YAML = ROOT / "configs" / "mixed-fleet.yaml"
PORTS = PortScheme(30000, 30100, 30200, 30300)
"""Plans only: nothing binds these."""

PX4, ARDUPILOT = mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
FIXED_WING, QUADROTOR = mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_TYPE_QUADROTOR
GENERIC = mavlink2.MAV_TYPE_GENERIC  # the paper's unicycle: a stub-only vehicle
MIXED = {"uav1": ("px4-multicopter", "px4", "unicycle", PX4, GENERIC),
         "uav2": ("px4-fw-course", "px4", "fixed-wing", PX4, FIXED_WING),
         "uav3": ("ardupilot-copter", "ardupilot", "multicopter", ARDUPILOT, QUADROTOR),
         "uav4": ("ardupilot-plane", "ardupilot", "fixed-wing", ARDUPILOT, FIXED_WING)}
"""Vehicle -> adapter, stub --autopilot, --airframe, HEARTBEAT autopilot, HEARTBEAT type."""


def _mixed() -> dict[str, Any]:
    return load_scenario_mapping(MIXED_YAML)


def _plans(mapping: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
    scn = scenario_from_mapping(mapping, "test")
    return {p.vehicle: p for p in plan_stubs(scn, Path("/tmp/unused"), PORTS, **kwargs)}


def _argv_options(argv: list[str]) -> tuple[dict[str, str], dict[str, float]]:
    """``--opt value`` (or ``--opt=value``) pairs and ``--param=NAME=VALUE`` of a stub command
    line."""
    opts: dict[str, str] = {}
    params: dict[str, float] = {}
    for k, arg in enumerate(argv):
        if arg.startswith("--param="):
            name, _, value = arg.removeprefix("--param=").partition("=")
            params[name] = float(value)
        elif arg in ("--autopilot", "--airframe", "--name"):
            opts[arg] = argv[k + 1]
        elif arg.startswith("--name="):  # (a name may start with "-")
            opts["--name"] = arg.removeprefix("--name=")
    return opts, params


def test_every_companion_adapter_has_a_stub_personality() -> None:
    assert set(ADAPTER_STUBS) == set(get_args(AdapterName)) == set(ADAPTER_NAMES)
    table = {name: (s.autopilot, s.airframe) for name, s in ADAPTER_STUBS.items()}
    assert table == {"px4-multicopter": ("px4", "unicycle"),
                     "px4-fw-course": ("px4", "fixed-wing"),
                     "px4-fw-offboard": ("px4", "fixed-wing"),
                     "ardupilot-copter": ("ardupilot", "multicopter"),
                     "ardupilot-plane": ("ardupilot", "fixed-wing")}


@pytest.mark.parametrize("adapter", list(ADAPTER_STUBS))
def test_each_adapter_starts_its_personality_with_the_scenario_limits(adapter: str) -> None:
    mapping = paper_mapping()
    mapping["vehicles"][0]["limits"] = {"airspeed_min_m_s": 11.0, "airspeed_max_m_s": 28.0,
                                        "turn_rate_max_rad_s": 0.25, "climb_rate_max_m_s": 4.0}
    scn = scenario_from_mapping(mapping, "test")
    plan = plan_stubs(scn, Path("/tmp/unused"), PORTS, adapter=adapter)[0]
    opts, params = _argv_options(stub_argv(plan, scn, epoch_utc=0.0, time_scale=1.0,
                                           frozen=True))
    stub = ADAPTER_STUBS[adapter]
    assert plan.adapter == adapter
    assert (opts["--autopilot"], opts["--airframe"]) == (stub.autopilot, stub.airframe)
    assert opts["--name"] == "uav1"
    expected = {
        "px4": {"COM_OBL_RC_ACT": 5.0,  # the operator's Hold (stub_params.PX4_FLEET_PARAMS)
                "FW_AIRSPD_MIN": 11.0, "FW_AIRSPD_MAX": 28.0, "FW_AIRSPD_TRIM": 20.0,
                "SIM_FW_TURN_RMAX": 0.25, "FW_T_CLMB_MAX": 4.0},
        "ardupilot-copter": {"SIM_MC_VEL_MAX": 30.0,  # m/s: the guidance's top speed
                             "WPNAV_SPEED": 2000.0, "WPNAV_SPEED_UP": 400.0,  # cm/s
                             "WPNAV_SPEED_DN": 400.0},
        "ardupilot-plane": {"AIRSPEED_MIN": 11.0, "AIRSPEED_MAX": 28.0,       # m/s
                            "AIRSPEED_CRUISE": 20.0,                          # m/s
                            "SIM_FW_TURN_RMAX": 0.25, "TECS_CLMB_MAX": 4.0},
    }
    fence = {k: v for k, v in params.items() if k.startswith(("GF_", "FENCE_"))}
    limits = {k: v for k, v in params.items() if k not in fence}
    assert limits == expected["px4" if stub.autopilot == "px4" else adapter]
    assert plan.params == tuple(params.items())
    assert fence == dict(fence_params(stub.autopilot, scn.vehicles[0], scn))


def test_ardupilot_plane_limits_in_the_names_of_the_stubs_firmware() -> None:
    """Before ArduPilot 4.5 (PR #26025) the launcher writes ARSPD_FBW_MIN/MAX (whole m/s)
    and TRIM_ARSPD_CM (cm/s); from 4.5 AIRSPEED_MIN/MAX and AIRSPEED_CRUISE (m/s)."""
    mapping = paper_mapping()
    mapping["vehicles"][0]["limits"] = {"airspeed_min_m_s": 10.5, "airspeed_max_m_s": 28.5}
    scn = scenario_from_mapping(mapping, "test")
    for firmware, expected in (
            ("4.4.4", {"ARSPD_FBW_MIN": 11.0, "ARSPD_FBW_MAX": 28.0, "TRIM_ARSPD_CM": 2000.0}),
            ("4.5.7", {"AIRSPEED_MIN": 11.0, "AIRSPEED_MAX": 28.0, "AIRSPEED_CRUISE": 20.0}),
            ("4.7.0", {"AIRSPEED_MIN": 11.0, "AIRSPEED_MAX": 28.0, "AIRSPEED_CRUISE": 20.0})):
        plan = plan_stubs(scn, Path("/tmp/unused"), PORTS, adapter="ardupilot-plane",
                          firmwares={"ardupilot": firmware})[0]
        assert plan.firmware == firmware
        assert dict(list(plan.params)[:3]) == expected, firmware
        argv = stub_argv(plan, scn, epoch_utc=0.0, time_scale=1.0, frozen=True)
        assert f"--firmware={firmware}" in argv


def test_px4_multicopter_keeps_the_multicopter_airframe_with_its_own_parameters() -> None:
    mapping = paper_mapping()
    mapping["wind_m_s"] = [3.0, 4.0]
    plans = _plans(mapping, airframe="multicopter")
    for p in plans.values():
        assert (p.adapter, p.autopilot, p.airframe) == ("px4-multicopter", "px4", "multicopter")
        limits = {k: v for k, v in p.params if not k.startswith("GF_")}
        assert limits == pytest.approx({
            "COM_OBL_RC_ACT": 5.0,  # the operator's Hold (stub_params.PX4_FLEET_PARAMS)
            "MPC_XY_VEL_MAX": 30.0 + 5.0,  # the guidance's top airspeed plus the wind
            "MPC_XY_CRUISE": 20.0, "MPC_Z_VEL_MAX_UP": 5.0, "MPC_Z_VEL_MAX_DN": 5.0,
            "MPC_YAWRAUTO_MAX": math.degrees(0.2)})  # deg/s
    # only the px4-multicopter vehicles take --airframe
    mixed = _plans(paper_mapping(), airframe="multicopter", adapters={"uav2": "ardupilot-plane"})
    assert [(p.autopilot, p.airframe) for p in mixed.values()] == [
        ("px4", "multicopter"), ("ardupilot", "fixed-wing"), ("px4", "multicopter")]
    assert [p.airframe for p in _plans(paper_mapping()).values()] == ["unicycle"] * 3


def test_adapter_precedence_cli_vehicle_then_scenario_then_cli_default() -> None:
    mapping = paper_mapping()
    mapping["vehicles"][1]["adapter"] = "ardupilot-copter"
    mapping["vehicles"][2]["adapter"] = "ardupilot-plane"

    def adapters(**kwargs: Any) -> list[str]:
        return [p.adapter for p in _plans(mapping, **kwargs).values()]

    assert adapters() == ["px4-multicopter", "ardupilot-copter", "ardupilot-plane"]
    assert adapters(adapter="px4-fw-course") == [
        "px4-fw-course", "ardupilot-copter", "ardupilot-plane"]
    assert adapters(adapter="px4-fw-course", adapters={"uav3": "px4-fw-offboard"}) == [
        "px4-fw-course", "ardupilot-copter", "px4-fw-offboard"]


def test_mixed_fleet_config_plans_one_personality_per_vehicle() -> None:
    mapping = _mixed()
    scn = scenario_from_mapping(mapping, str(MIXED_YAML))
    plans = widen_for_time_scale(plan_stubs(scn, Path("/tmp/unused"), PORTS), 10.0)
    got = {p.vehicle: (p.adapter, p.autopilot, p.airframe) for p in plans}
    assert got == {v: m[:3] for v, m in MIXED.items()}
    assert [p.sysid for p in plans] == [1, 2, 3, 4]
    params = {p.vehicle: dict(p.params) for p in plans}
    # PX4's offboard-loss timeout is widened for time scale 10; ArduPilot's GUID_TIMEOUT is
    # left at its default (the companion must keep it from firing), and ArduPilot has no
    # COM_OF_LOSS_T.
    assert params["uav1"]["COM_OF_LOSS_T"] == params["uav2"]["COM_OF_LOSS_T"] > 1.0
    assert not any(n in params[v] for v in ("uav3", "uav4")
                   for n in ("COM_OF_LOSS_T", "GUID_TIMEOUT"))
    assert params["uav4"]["AIRSPEED_MIN"] == 10 and params["uav4"]["AIRSPEED_MAX"] == 30
    # the companion config names each vehicle's adapter
    cfg = companion_config_mapping(scn, plans, epoch_utc=0.0, time_scale=10.0,
                                   duration_s=None, scenario_source=mapping)
    assert {v["name"]: v["adapter"] for v in cfg["vehicles"]} == {
        v: m[0] for v, m in MIXED.items()}


def test_mixed_fleet_is_the_paper_scenario_with_four_vehicles() -> None:
    paper, mixed = paper_mapping(), _mixed()
    for key in ("origin", "wind_m_s", "target", "obstacles", "dt_s", "output"):
        assert mixed[key] == paper[key], key
    assert mixed["guidance"] == paper["guidance"]
    assert mixed["vehicles"][:3] == [dict(v, adapter=a) for v, a in zip(
        paper["vehicles"], ("px4-multicopter", "px4-fw-course", "ardupilot-copter"),
        strict=True)]
    scn = scenario_from_mapping(mixed, str(MIXED_YAML))
    assert scn.resolved()["phase_spacing_resolved_deg"] == pytest.approx(90.0)
    assert [v.adapter for v in scn.vehicles] == [m[0] for m in MIXED.values()]


def test_limits_a_stub_would_refuse_are_refused_before_anything_starts() -> None:
    mapping = paper_mapping()
    mapping["vehicles"][2]["limits"] = {"airspeed_min_m_s": 2.0}
    with pytest.raises(LaunchError, match=r"uav3 \(ardupilot-plane: ardupilot fixed-wing "
                                          r"stub\): AIRSPEED_MIN = 2 is outside the stub's "
                                          r"range 5\.\.100"):
        _plans(mapping, adapters={"uav3": "ardupilot-plane"})
    _plans(mapping)  # the PX4 stub flies down to 0.5 m/s
    with pytest.raises(LaunchError, match="--adapter uav9=px4-fw-course: no vehicle 'uav9'"):
        _plans(paper_mapping(), adapters={"uav9": "px4-fw-course"})
    with pytest.raises(LaunchError, match="--adapter uav1=px5: unknown adapter 'px5'"):
        _plans(paper_mapping(), adapters={"uav1": "px5"})
    with pytest.raises(LaunchError, match="no vehicle has the px4-multicopter adapter"):
        _plans(paper_mapping(), adapter="ardupilot-copter", airframe="multicopter")


def test_scenario_rejects_an_unknown_adapter_key() -> None:
    mapping = paper_mapping()
    mapping["vehicles"][0]["adapter"] = "px4-rover"
    with pytest.raises(Exception, match=r"vehicles\[0\]\.adapter"):
        scenario_from_mapping(mapping, "test")


@pytest.mark.parametrize(("args", "message"), [
    (["--adapter", "px5"], "sim fleet: --adapter px5: unknown adapter 'px5' (known: "
                           "px4-multicopter, px4-fw-course, px4-fw-offboard, ardupilot-copter, "
                           "ardupilot-plane)"),
    (["--adapter", "uav7=ardupilot-plane"],
     "sim fleet: --adapter uav7=ardupilot-plane: no vehicle 'uav7' in the scenario "
     "(vehicles: uav1, uav2, uav3)"),
    (["--adapter", "uav2=nope"], "sim fleet: --adapter uav2=nope: unknown adapter 'nope'"),
    (["--adapter", "=px4-fw-course"], "sim fleet: --adapter '=px4-fw-course': expected NAME or "
                                      "VEHICLE=NAME"),
    (["--adapter", "uav1=px4-fw-course", "--adapter", "uav1=ardupilot-plane"],
     "sim fleet: --adapter given twice for uav1 (px4-fw-course, ardupilot-plane)"),
    (["--adapter", "ardupilot-plane", "--airframe", "multicopter"],
     "sim fleet: --airframe multicopter: no vehicle has the px4-multicopter adapter"),
])
def test_cli_adapter_errors_are_one_line_with_exit_2(
        args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = launch_main([str(PAPER_YAML), "--out", str(tmp_path / "run"), "--duration", "1",
                      *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1
    assert err.startswith(message)
    assert not (tmp_path / "run").exists()


@pytest.mark.process
def test_cli_starts_each_vehicle_on_its_personality(tmp_path: Path) -> None:
    """`sim fleet` (scripts/launch_fleet.py) with --adapter and --airframe multicopter: the
    stubs start (unknown or out-of-range parameters would end them) and record what they are.
    (Real time, 3 mission s: `sim fleet --lockstep` needs a companion.)"""
    bases = free_port_bases(3)
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "scripts/launch_fleet.py", str(PAPER_YAML), "--out", str(out),
         "--api-bind-base", str(bases[0]), "--api-remote-base", str(bases[1]),
         "--no-gcs", "--lead", "1", "--no-figures", "--duration", "3", "--time-scale", "10",
         "--airframe", "multicopter", "--adapter", "ardupilot-copter",
         "--adapter", "uav1=px4-multicopter", "--adapter", "uav3=ardupilot-plane"],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "uav1: sysid 1, px4-multicopter (px4 multicopter)" in proc.stdout
    assert "uav3: sysid 3, ardupilot-plane (ardupilot fixed-wing)" in proc.stdout
    stubs = json.loads((out / "scenario.resolved.json").read_text())["launch"]["stubs"]
    want = [("uav1", "px4-multicopter", "px4", "multicopter"),
            ("uav2", "ardupilot-copter", "ardupilot", "multicopter"),
            ("uav3", "ardupilot-plane", "ardupilot", "fixed-wing")]
    assert [(s["vehicle"], s["adapter"], s["autopilot"], s["airframe"]) for s in stubs] == want
    for sysid, (_, _, autopilot, airframe) in enumerate(want, start=1):
        summary = json.loads((out / f"stub-{sysid}" / "summary.json").read_text())
        assert (summary["autopilot"], summary["airframe"]) == (autopilot, airframe)


async def _heartbeat_and_params(run: FleetRun, seen: dict[str, dict[str, Any]]) -> None:
    """Play the companion on each stub's API remote port: its HEARTBEAT, and its start
    parameters read back over PARAM_REQUEST_READ."""

    async def one(plan: Any) -> None:
        client = await MavClient.open(("127.0.0.1", plan.api_bind), local_port=plan.api_remote)
        try:
            hb: MAVLinkMessage = await client.wait_for(
                "HEARTBEAT", lambda m: m.get_srcSystem() == plan.sysid
                and m.get_srcComponent() == 1, timeout_s=20)
            values: dict[str, tuple[float, int]] = {}
            for name, _ in plan.params:
                def named(m: MAVLinkMessage, n: str = name) -> bool:
                    return bool(m.param_id == n)

                waiter = client.expect("PARAM_VALUE", named, 10)
                await asyncio.sleep(0)
                client.send(mavlink2.MAVLink_param_request_read_message(
                    plan.sysid, 1, name.encode(), -1))
                msg = await waiter
                values[name] = (float(msg.param_value), int(msg.param_type))
            seen[plan.vehicle] = {"autopilot": int(hb.autopilot), "type": int(hb.type),
                                  "params": values}
        finally:
            client.close()

    # The run (lockstep) steps on 0.1 mission s at a time while the answers come: the stubs
    # answer on virtual time, this client is not a member of the run.
    task = asyncio.ensure_future(asyncio.gather(*(one(p) for p in run.plans)))
    t_s = 0.0
    while not task.done():
        t_s += 0.1
        assert t_s < 30.0, "the stubs did not answer within the run"
        await run.at_mission_s(t_s)
    task.result()


@pytest.mark.process
def test_mixed_fleet_stubs_start_with_their_personalities(tmp_path: Path) -> None:
    """configs/mixed-fleet.yaml for a few mission seconds at time scale 10 in lockstep, no
    companion."""
    seen: dict[str, dict[str, Any]] = {}
    run = asyncio.run(fleet_with_companion(
        _mixed(), tmp_path, lockstep=True, time_scale=10.0, duration_s=30.0, companion=False,
        during=lambda r: _heartbeat_and_params(r, seen)))
    assert {v: (s["autopilot"], s["type"]) for v, s in seen.items()} == {
        v: m[3:] for v, m in MIXED.items()}
    for plan in run.plans:
        for name, value in plan.params:
            wire, ptype = seen[plan.vehicle]["params"][name]
            encoding = param_encoding_for(None, seen[plan.vehicle]["autopilot"])
            assert decode_param_value(wire, ptype, encoding) == pytest.approx(value), (
                plan.vehicle, name)
        summary = json.loads((plan.log_dir / "summary.json").read_text())
        assert (summary["vehicle"], summary["autopilot"], summary["airframe"]) == (
            plan.vehicle, *MIXED[plan.vehicle][1:3])
        assert summary["guided_timeouts"] == 0
