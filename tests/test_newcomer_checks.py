"""Issue 16, "Check before starting": the commands a newcomer gets wrong fail at once, in one
plain line each, before any process starts.

- ``sim fleet`` validates the whole plan first (scenario, numbers, ports, the companion config
  it would write, by the companion's own loader): a vehicle name with ``/`` or ``--duration -5``
  is exit 2, one line, and no stub started; a child that dies mid-run is reported with the last
  lines of its err.log.
- ``sim scenario --set 'wind_m_s=[5,0'`` is exit 2 and one line naming the ``--set``; so is a
  value a ``--set`` got wrong.
- Validation messages in plain words: an unknown key suggests the nearest known one; the name
  rule and the heading forms are stated; a NaN is listed with the file's other errors; every line
  keeps the command's prefix; ``companion check-config`` on a scenario says it is one.
- ``sim scenario CONFIG --check`` and ``sim fleet --check`` validate and run nothing.
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from companion.config import ConfigError, load_yaml_mapping, validate
from companion.config.companion import CompanionConfig
from companion.config.names import VEHICLE_NAME_RULE, vehicle_name_problem
from sim.fleet.companion_config import check_companion_config
from sim.fleet.errors import LaunchError
from sim.fleet.launch import launch
from sim.fleet.plans import PortScheme
from sim.fleet.ports import free_port_bases
from sim.fleet.processes import ManagedProcess, ProcessFailedError
from sim.fleet.run import FleetRun
from sim.world.scenario import scenario_from_mapping
from tests.scenarios import PAPER_YAML, ROOT, paper_mapping

EXAMPLE = ROOT / "configs" / "companion-example.yaml"


def _cli(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=60, check=False)


def _sim(*args: str) -> subprocess.CompletedProcess[str]:
    return _cli("sim.cli", *args)


def _ports() -> list[str]:
    bases = free_port_bases(3)
    return ["--api-bind-base", str(bases[0]), "--api-remote-base", str(bases[1]),
            "--gcs-bind-base", str(bases[2]), "--gcs-remote-port", str(bases[3])]


def _scenario(tmp_path: Path, edit: object = None) -> Path:
    mapping = paper_mapping()
    if callable(edit):
        edit(mapping)
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(mapping), encoding="utf-8")
    return path


def _nothing_started(out: Path, stdout: str) -> None:
    """No stub (or companion) folder, no pid printed: the launcher started nothing."""
    started = [p.name for p in out.glob("*")] if out.exists() else []
    assert not [n for n in started if n.startswith(("stub-", "companion", "impair-"))], started
    assert " pid " not in stdout and "fleet up" not in stdout, stdout


def _one_line(proc: subprocess.CompletedProcess[str], prefix: str) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(prefix), lines[0]
    return lines[0]


# -- sim fleet: the whole plan before the first process ------------------------------------------

@pytest.mark.process
def test_fleet_refuses_a_vehicle_name_with_a_slash_before_starting_anything(
        tmp_path: Path) -> None:
    cfg = _scenario(tmp_path, lambda m: m["vehicles"][0].update(name="uav/1"))
    out = tmp_path / "run"
    proc = _sim("fleet", str(cfg), "--out", str(out), "--companion", "--duration", "5",
                "--lead", "1", "--no-figures", *_ports())
    line = _one_line(proc, f"sim fleet: {cfg}: vehicles[0].name: ")
    assert "'uav/1' holds '/'" in line and VEHICLE_NAME_RULE in line, line
    _nothing_started(out, proc.stdout)


@pytest.mark.process
def test_fleet_refuses_a_negative_duration_before_starting_anything(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _sim("fleet", str(PAPER_YAML), "--out", str(out), "--companion", "--duration", "-5",
                "--lead", "1", "--no-figures", *_ports())
    # (refused by the argument parser itself: the option's type is "> 0 mission s or none")
    line = _one_line(proc, "sim fleet: argument --duration: ")
    assert "'-5'" in line and "mission seconds" in line
    _nothing_started(out, proc.stdout)
    assert not out.exists()


@pytest.mark.process
def test_fleet_check_validates_the_plan_and_starts_nothing(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _sim("fleet", str(PAPER_YAML), "--check", "--out", str(out), "--companion",
                "--duration", "30", *_ports())
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"sim fleet: {PAPER_YAML}: ok (3 stubs"), proc.stdout
    assert "its config valid" in proc.stdout and "nothing started" in proc.stdout
    assert not out.exists()
    bad = _sim("fleet", str(PAPER_YAML), "--check", "--time-scale", "0", *_ports())
    _one_line(bad, "sim fleet: --time-scale 0: must be a finite number > 0")


def test_plan_checks_the_companion_config_with_the_companions_loader(tmp_path: Path) -> None:
    """A scenario object that skipped the scenario loader (a test, a script) still cannot start
    a companion that would refuse its config: LaunchError naming the file it would write, and
    no process started."""
    scn = scenario_from_mapping(paper_mapping(), "paper")
    bad = replace(scn, vehicles=(replace(scn.vehicles[0], name="uav/1"), *scn.vehicles[1:]))
    bases = free_port_bases(3)
    out = tmp_path / "run"
    with pytest.raises(LaunchError) as info:
        asyncio.run(launch(bad, out, ports=PortScheme(*bases), time_scale=1.0, duration_s=5.0,
                           frozen=True, airframe=None, lead_s=1.0, figures=False, quiet=True,
                           companion=True, scenario_source=paper_mapping()))
    [line] = str(info.value).splitlines()
    assert line.startswith(f"the companion would refuse {out / 'companion.yaml'}: "
                           "vehicles[0].name: 'uav/1' holds '/'"), line
    assert not out.exists()
    with pytest.raises(LaunchError, match=r"companion\.yaml: mission\.time_scale"):
        mapping = load_yaml_mapping(EXAMPLE)
        mapping["mission"]["time_scale"] = -1
        check_companion_config(mapping, "x/companion.yaml")


@pytest.mark.process
def test_a_child_that_dies_is_reported_with_the_end_of_its_err_log(tmp_path: Path) -> None:
    scn = scenario_from_mapping(paper_mapping(), "paper")
    run = FleetRun(scn, tmp_path, [], epoch_utc=time.time())
    script = ("import sys\nfor i in range(30): print('line', i, file=sys.stderr)\n"
              "print('companion: c.yaml: vehicles[0].name: refused', file=sys.stderr)\n"
              "sys.exit(2)")
    run.add_process(ManagedProcess("companion", [sys.executable, "-c", script],
                                   tmp_path / "companion"))

    async def go() -> None:
        await run.processes[0].start()
        try:
            await run.run_until(20.0)
        finally:
            await run.stop()

    t0 = time.monotonic()
    with pytest.raises(ProcessFailedError) as info:
        asyncio.run(go())
    assert time.monotonic() - t0 < 10
    lines = str(info.value).splitlines()
    assert lines[0] == (f"companion exited during the run (code 2); the last lines of "
                        f"{tmp_path / 'companion' / 'err.log'}:"), lines
    assert lines[-1] == "  companion: c.yaml: vehicles[0].name: refused"
    assert len(lines) == 11 and lines[1] == "  line 21"


# -- sim scenario: --set and --check -------------------------------------------------------------

@pytest.mark.process
def test_scenario_set_with_broken_yaml_is_one_line_naming_the_set(tmp_path: Path) -> None:
    out = tmp_path / "o"
    proc = _sim("scenario", str(PAPER_YAML), "--out", str(out), "--set", "wind_m_s=[5,0")
    line = _one_line(proc, "sim scenario: --set 'wind_m_s=[5,0': ")
    assert "not valid YAML" in line and str(PAPER_YAML) not in line, line
    assert not out.exists()


@pytest.mark.process
def test_an_error_in_a_set_value_names_the_set_not_the_file(tmp_path: Path) -> None:
    proc = _sim("scenario", str(PAPER_YAML), "--check", "--set", "dt_s=-1",
                "--set", "vehicles[0].start.heading=north", "--set", "wind_m_s=[.nan,0]")
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "sim scenario: --set 'wind_m_s=[.nan,0]': wind_m_s[0]: must be a finite number (not "
        "nan: no NaN or infinity)",
        "sim scenario: --set 'dt_s=-1': dt_s: Input should be greater than 0",
        "sim scenario: --set 'vehicles[0].start.heading=north': vehicles[0].start.heading: "
        "heading must be field (along the guidance field at t = 0) or a number of degrees "
        "(ENU, 0 = east, 90 = north), not 'north'"]


@pytest.mark.process
def test_scenario_check_validates_and_runs_nothing(tmp_path: Path) -> None:
    proc = _sim("scenario", str(PAPER_YAML), "--check", "--set", "duration_s=60")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == (f"sim scenario: {PAPER_YAML}: ok (3 vehicles, 60 s at dt "
                                   "0.02 s, 5 obstacles)")
    assert not list(tmp_path.iterdir())
    _one_line(_sim("scenario", str(PAPER_YAML)), "sim scenario: --out DIR is required")


# -- messages in plain words ---------------------------------------------------------------------

@pytest.mark.process
def test_every_problem_is_a_line_with_the_prefix_and_a_nan_does_not_hide_the_others(
        tmp_path: Path) -> None:
    def edit(m: dict) -> None:  # type: ignore[type-arg]
        m["wind_m_s"] = [float("nan"), 0.0]
        m["dt_s"] = -1
        m["vehicles"][1]["altitud_m"] = 110
    cfg = _scenario(tmp_path, edit)
    proc = _sim("scenario", str(cfg), "--check")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"sim scenario: {cfg}: wind_m_s[0]: must be a finite number (not nan: no NaN or "
        "infinity)",
        f"sim scenario: {cfg}: dt_s: Input should be greater than 0",
        f"sim scenario: {cfg}: vehicles[1].altitud_m: unknown key (did you mean altitude_m?)"]


def test_an_unknown_key_suggests_the_nearest_known_one() -> None:
    mapping = paper_mapping()
    mapping["vehicles"][0]["start"]["headng"] = 90
    mapping["target"]["velocty_m_s"] = [0, 1]
    mapping["colour"] = "red"
    with pytest.raises(ConfigError) as info:
        scenario_from_mapping(mapping, "s.yaml")
    lines = str(info.value).splitlines()
    assert "s.yaml: vehicles[0].start.headng: unknown key (did you mean heading?)" in lines
    assert "s.yaml: target.velocty_m_s: unknown key (did you mean velocity_m_s?)" in lines
    assert any(line.startswith("s.yaml: colour: unknown key (the keys here: name, duration_s")
               for line in lines), lines
    companion = load_yaml_mapping(EXAMPLE)
    companion["watchdogs"]["telemetry_timeot_s"] = 1
    with pytest.raises(ConfigError, match=r"c\.yaml: watchdogs\.telemetry_timeot_s: unknown "
                                          r"key \(did you mean telemetry_timeout_s\?\)"):
        validate(CompanionConfig, companion, "c.yaml")


@pytest.mark.parametrize("name", ["uav/1", "../x", ".hidden", "uav 1", "x" * 33, "", "uäv"])
def test_one_name_rule_for_scenarios_and_companion_configs(name: str) -> None:
    """The same name gets the same refusal, the rule stated, from both loaders."""
    problem = vehicle_name_problem(name)
    assert problem is not None and problem.endswith(VEHICLE_NAME_RULE)
    scenario = paper_mapping()
    scenario["vehicles"][0]["name"] = name
    companion = load_yaml_mapping(EXAMPLE)
    companion["vehicles"][0]["name"] = name
    with pytest.raises(ConfigError) as from_scenario:
        scenario_from_mapping(scenario, "f")
    with pytest.raises(ConfigError) as from_companion:
        validate(CompanionConfig, companion, "f")
    expected = f"f: vehicles[0].name: {problem}"
    assert expected in str(from_scenario.value).splitlines()
    assert expected in str(from_companion.value).splitlines()
    for good in ("uav1", "UAV_2", "a-b.c", "-x", "x" * 32):
        assert vehicle_name_problem(good) is None


def test_a_name_that_is_another_vehicles_rotated_log_is_refused_in_a_scenario() -> None:
    mapping = paper_mapping()
    mapping["vehicles"][1]["name"] = "uav1.1"
    with pytest.raises(ConfigError, match=r"names uav1\.1 would clash with the rotated logs"):
        scenario_from_mapping(mapping, "f")


@pytest.mark.parametrize("heading", ["north", [90], True])
def test_the_heading_forms_are_stated(heading: object) -> None:
    mapping = paper_mapping()
    mapping["vehicles"][0]["start"]["heading"] = heading
    with pytest.raises(ConfigError) as info:
        scenario_from_mapping(mapping, "f")
    [line] = str(info.value).splitlines()
    assert line.startswith("f: vehicles[0].start.heading: heading must be field (along the "
                           "guidance field at t = 0) or a number of degrees"), line
    for good in ("field", 90, -45.5, "30"):
        mapping["vehicles"][0]["start"]["heading"] = good
        scenario_from_mapping(mapping, "f")


@pytest.mark.process
def test_check_config_on_a_scenario_file_says_it_is_one() -> None:
    proc = _cli("companion.cli", "check-config", str(PAPER_YAML))
    line = _one_line(proc, f"companion check-config: {PAPER_YAML}: this is a scenario file of "
                           "the simulator")
    assert "not a companion config" in line and "sim fleet --companion" in line
    ok = _cli("companion.cli", "check-config", str(EXAMPLE))
    assert ok.returncode == 0, ok.stderr
