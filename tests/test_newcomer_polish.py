"""A newcomer's first steps: ``--help`` of every command, ``companion params``, ``sim fleet``'s
progress, default duration, end summary and preset note, the README's quick start and the
scenario key reference (docs/scenarios.md).

What ``--help`` must be, checked on every ``sim`` and ``companion`` parser built in process:
every subcommand and every argument has a help text and every parser a description; nothing in
a help output is raw reST (no backtick) or an internal note (no TODO/FIXME/XXX, no "issue", no
"docstring", no ``register(``, no path of a source file such as ``sim/fleet/launch.py``); and an
option whose default means something (not None, False or an empty list) shows it.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import os
import pty
import re
import select
import shlex
import subprocess
import sys
import typing
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from pydantic import BaseModel

from companion.cli import HelpFormatter
from companion.cli import build_parser as companion_parser
from companion.cli import main as companion_main
from companion.config.companion import AdapterName
from sim.cli import build_parser as sim_parser
from sim.fleet import launch_cli
from sim.fleet.companion_config import COMPANION_PRESET, preset_switch
from sim.fleet.ports import free_port_bases
from sim.fleet.report import Progress, end_lines, progress_line, snapshot
from sim.stub.config import CLI_AIRFRAMES
from sim.stub.telemetry import STREAM_NAMES
from sim.world.scenario import ScenarioConfig, load_scenario
from sim.world.scenario_cli import ProgressBar
from tests.scenarios import PAPER_YAML, ROOT

INTERNAL = re.compile(r"`|\bTODO\b|\bFIXME\b|\bXXX\b|\bissue\b|docstring|register\(|"
                      r"\b(?:sim|companion|tests|scripts)/[\w/]*\.py\b")
"""What no --help may contain (scripts/launch_fleet.py, the launcher's own name, excepted)."""


def _parsers() -> Iterator[tuple[str, argparse.ArgumentParser, str | None]]:
    """(command path, parser, the help its parent lists it with) for every command."""
    def walk(path: str, parser: argparse.ArgumentParser, listed: str | None
             ) -> Iterator[tuple[str, argparse.ArgumentParser, str | None]]:
        yield path, parser, listed
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                helps = {c.dest: c.help for c in action._choices_actions}
                for name, sub in action.choices.items():
                    yield from walk(f"{path} {name}", sub, helps.get(name))
    yield from walk("sim", sim_parser(), "the simulator")
    yield from walk("companion", companion_parser(), "the product")


PARSERS = list(_parsers())


def _own_actions(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions
            if not isinstance(a, argparse._HelpAction | argparse._SubParsersAction)]


def test_every_command_and_argument_has_help_and_no_internal_notes() -> None:
    assert len(PARSERS) >= 15  # sim (7 commands, operator's 2) and companion (5)
    problems = []
    for path, parser, listed in PARSERS:
        if not listed:
            problems.append(f"{path}: no help in its parent's list")
        if not parser.description:
            problems.append(f"{path}: no description")
        if not issubclass(parser.formatter_class, HelpFormatter):
            problems.append(f"{path}: formatter {parser.formatter_class.__name__}")
        for action in _own_actions(parser):
            if not action.help:
                problems.append(f"{path} {action.option_strings or action.dest}: no help")
        text = parser.format_help().replace("scripts/launch_fleet.py", "")
        problems += [f"{path}: {m.group(0)!r} in --help" for m in INTERNAL.finditer(text)]
    assert not problems, "\n".join(problems)


def test_every_meaningful_default_is_shown() -> None:
    missing = []
    for path, parser, _ in PARSERS:
        formatter = parser.formatter_class(prog=parser.prog)
        for action in _own_actions(parser):
            if (not action.option_strings or action.default in (None, False, [])
                    or action.default is argparse.SUPPRESS):
                continue
            if "default" not in (formatter._get_help_string(action) or "").lower():
                missing.append(f"{path} {action.option_strings[-1]}")
    assert not missing
    stub = next(p for path, p, _ in PARSERS if path == "sim stub").format_help()
    assert "(default: 10.0)" in stub  # --truth-rate


def test_fleet_and_stub_offer_the_same_airframes_and_rate_takes_stream_names() -> None:
    def choices(path: str, flag: str) -> tuple[str, ...]:
        parser = next(p for name, p, _ in PARSERS if name == path)
        action = next(a for a in parser._actions if flag in a.option_strings)
        return tuple(action.choices or ())
    assert choices("sim fleet", "--airframe") == choices("sim stub", "--airframe") == CLI_AIRFRAMES
    stub = next(p for name, p, _ in PARSERS if name == "sim stub")
    text = " ".join(stub.format_help().split())
    assert "--rate STREAM=HZ" in text and "by stream name" in text
    assert all(name in text for name in STREAM_NAMES)
    assert stub.parse_args(["--rate", "heartbeat=2"]).rate == [(0, 2.0)]  # HEARTBEAT's id 0


@pytest.mark.parametrize(("given", "expected"), [([], "scenario"), (["--duration", "5"], 5.0),
                                                 (["--duration", "none"], None)])
def test_fleet_duration_defaults_to_the_scenarios(monkeypatch: pytest.MonkeyPatch,
                                                  tmp_path: Path, given: list[str],
                                                  expected: float | str | None) -> None:
    seen: dict[str, Any] = {}

    async def fake_launch(scn: object, out: Path, **kwargs: Any) -> int:
        seen.update(kwargs)
        return 0

    monkeypatch.setattr(launch_cli, "launch", fake_launch)
    if expected == "scenario":
        expected = load_scenario(PAPER_YAML).duration_s  # 500 s
    assert launch_cli.main([str(PAPER_YAML), "--out", str(tmp_path), *given]) == 0
    assert seen["duration_s"] == expected


def test_fleet_refuses_a_duration_that_is_not_positive(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    with pytest.raises(SystemExit) as exc:
        launch_cli.main([str(PAPER_YAML), "--out", "x", "--duration", "0"])
    assert exc.value.code == 2
    assert "must be > 0 mission seconds or none" in capsys.readouterr().err


def test_the_launcher_says_when_it_switches_the_guidance_preset() -> None:
    note = preset_switch({"guidance": {"preset": "paper", "vortex_gain": 0.3}})
    assert note is not None
    assert f"guidance preset {COMPANION_PRESET} instead of the scenario's paper" in note
    # A loop preset, named or the default, is flown as it is: nothing to say.
    for source in ({}, {"guidance": {}}, {"guidance": {"preset": "companion-20hz"}},
                   {"guidance": {"preset": COMPANION_PRESET}}):
        assert preset_switch(source) is None, source
    source = (ROOT / "sim/fleet/launch.py").read_text(encoding="utf-8")
    assert "preset_switch(scenario_source)" in source  # said before the companion starts


def test_companion_params_prints_the_configs_own_keys(capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    assert companion_main(["params"]) == 0
    out = capsys.readouterr().out
    keys = {line.split()[0]: line.split()[1:] for line in out.splitlines()
            if line and not line[0].isspace()}
    assert "phase_spacing_rad" not in keys
    assert keys["phase_spacing_deg"][0] == "auto"
    assert keys["orbit_sense"][0] == "ccw"
    assert keys["preset"][0] == "phase-pi"  # the default
    assert keys["standoff_radius_m"][:2] == ["300.0", "m"]
    assert keys["turn_rate_max_rad_s"][:2] == ["0.2", "rad/s"]
    assert keys["separation.radius_m"][:2] == ["50.0", "m"]  # separation_min_m
    assert keys["separation.enabled"][0] == "true"  # on outside the paper preset
    assert "SeparationParams(" not in out and "`" not in out
    assert "133 s for 3 vehicles" in " ".join(out.split())  # whole descriptions, not cut
    assert companion_main(["params", "--config", str(PAPER_YAML)]) == 0
    cfg = capsys.readouterr().out
    assert any(line.split()[:2] == ["vortex_gain", "0.3"] for line in cfg.splitlines())


# -- progress ---------------------------------------------------------------------------------
def _fake_run(tmp_path: Path, t_s: float) -> SimpleNamespace:
    """What ``snapshot`` reads of a FleetRun: the paper scenario, its stubs' truth, a
    companion's state file."""
    scn = load_scenario(PAPER_YAML)
    plans = []
    for k, v in enumerate(scn.vehicles):
        folder = tmp_path / f"stub-{k + 1}"
        folder.mkdir()
        target = scn.target.state_at(t_s)
        radius = 300.0 + 10.0 * k  # range errors 0, 10, 20 m
        x, y = (target.x_m + radius, target.y_m) if k == 0 else (
            (target.x_m, target.y_m + radius) if k == 1 else (target.x_m - radius, target.y_m))
        (folder / "truth.csv").write_text(
            "t_s,vehicle,x_m,y_m,h_m,psi_rad,airspeed_m_s,turn_rate_rad_s,target_x_m,target_y_m\n"
            f"{t_s:.3f},{v.name},{x:.4f},{y:.4f},100,0,20,0,,\n", encoding="ascii")
        plans.append(SimpleNamespace(log_dir=folder))
    (tmp_path / "companion").mkdir()
    (tmp_path / "companion" / "state.json").write_text(
        '{"v": 2, "vehicles": {"uav1": {"sysid": 1, "phase": "offboard", "engaged": true}, '
        '"uav2": {"sysid": 2, "phase": "streaming", "engaged": true}}}', encoding="utf-8")
    return SimpleNamespace(scenario=scn, plans=plans, out_dir=tmp_path,
                           processes=[SimpleNamespace(name="companion")],
                           mission_time_s=lambda: t_s)


def test_progress_reads_the_truth_and_the_companions_state(tmp_path: Path) -> None:
    run = _fake_run(tmp_path, 42.0)
    s = snapshot(run)  # type: ignore[arg-type]
    assert (s.t_s, s.vehicles, s.engaged) == (42.0, 3, 1)
    assert s.range_error_m == pytest.approx(20.0, abs=1e-3)
    assert s.phase_error_deg == pytest.approx(60.0, abs=1e-3)  # gaps 90, 90, 180 vs 120
    assert progress_line(s, 600.0) == ("t    42/600 s, engaged 1/3, worst range error 20 m, "
                                       "worst phase error 60 deg")


async def _show(progress: Progress, wall_s: float) -> None:
    progress.start()
    await asyncio.sleep(wall_s)
    await progress.stop()


def test_progress_is_plain_lines_off_a_terminal_and_one_line_on_one(tmp_path: Path) -> None:
    run = _fake_run(tmp_path, 42.0)
    log = io.StringIO()
    plain = Progress(run, 60.0, log)  # type: ignore[arg-type]
    assert not plain.terminal
    asyncio.run(_show(plain, 1.2))
    assert "\r" not in log.getvalue()
    assert log.getvalue().splitlines()[0].startswith("t    42/60 s, engaged 1/3")
    master, slave = pty.openpty()
    try:
        with os.fdopen(slave, "w", closefd=False) as tty:
            shown = Progress(run, 60.0, tty)  # type: ignore[arg-type]
            assert shown.terminal
            asyncio.run(_show(shown, 1.2))
        written = b""
        while select.select([master], [], [], 0.5)[0]:
            written += os.read(master, 4096)
    finally:
        os.close(master)
        os.close(slave)
    text = written.decode()
    assert text.startswith("\rt    42/60 s") and text.count("\r") >= 3
    assert text.endswith("\r\n")  # (the pty's newline) ends the line at the end


def test_the_scenario_progress_bar_writes_carriage_returns_only_to_a_terminal(
        capsys: pytest.CaptureFixture[str]) -> None:
    for fraction in (0.0, 0.5, 1.0):
        ProgressBar("paper: 600 s", True)(fraction)  # stderr captured: not a terminal
    assert capsys.readouterr().err == ""
    bar = ProgressBar("paper: 600 s", True, terminal=True)
    bar(0.5)
    assert capsys.readouterr().err.startswith("\rpaper: 600 s [")


def test_the_end_names_the_folders_and_the_next_commands(tmp_path: Path) -> None:
    run = _fake_run(tmp_path, 10.0)
    (tmp_path / "companion" / "companion.json").write_text("{}", encoding="utf-8")
    lines = end_lines(run, tmp_path, figures=True)  # type: ignore[arg-type]
    text = "\n".join(lines)
    assert f"folders: {tmp_path}/ (trajectory.csv, metrics.json" in text
    assert "stub logs stub-1/, stub-2/, stub-3/" in text
    assert f"companion plot {tmp_path}/companion" in text
    assert (f"companion run --replay {tmp_path}/companion --out {tmp_path}/replay-companion"
            in text)


@pytest.mark.process
def test_sim_fleet_in_a_pipe_shows_plain_progress_lines(tmp_path: Path) -> None:
    """A short real-time run of the stubs alone, stdout a pipe: progress lines without a
    carriage return, then the summary and the folders. (A 6 s lead: three stubs starting at
    once on a loaded 2-core machine took 5.5-6 s to come up, and a fleet up after its mission
    end prints no progress at all; the launcher warns about such a start.)"""
    bases = free_port_bases(3)
    proc = subprocess.run(
        [sys.executable, "-m", "sim.cli", "fleet", str(PAPER_YAML), "--out", str(tmp_path / "r"),
         "--duration", "4", "--time-scale", "2", "--lead", "6", "--no-figures",
         "--api-bind-base", str(bases[0]), "--api-remote-base", str(bases[1]),
         "--gcs-bind-base", str(bases[2]), "--gcs-remote-port", str(bases[3])],
        cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "\r" not in proc.stdout
    progress = [line for line in proc.stdout.splitlines() if line.startswith("t ")]
    assert progress, proc.stdout
    assert all(re.fullmatch(r"t +\d+/4 s, worst range error (-|\d+ m), "
                            r"worst phase error (-|\d+ deg)", line) for line in progress)
    assert f"folders: {tmp_path / 'r'}/" in proc.stdout


# -- README and the scenario key reference ----------------------------------------------------
def test_readme_opens_with_the_two_commands_and_a_quick_start() -> None:
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) < 160
    assert lines[3].startswith("bash scripts/demo ") and lines[4].startswith("bash scripts/test ")
    command = lines[5].split("#")[0]
    assert command.split() == [".venv/bin/sim", "scenario", "configs/paper.yaml", "--out",
                               "out/x"]
    args = sim_parser().parse_args(shlex.split(command)[1:])  # a valid command line
    assert args.command == "scenario" and args.config == Path("configs/paper.yaml")


@pytest.mark.process
def test_the_quick_start_writes_its_run_without_carriage_returns(tmp_path: Path) -> None:
    """The quick start's command, shortened to 60 mission s without figures so that it stays
    quick on a loaded machine; stderr a pipe: no progress bar."""
    proc = subprocess.run(
        [sys.executable, "-m", "sim.cli", "scenario", "configs/paper.yaml", "--out",
         str(tmp_path / "x"), "--set", "duration_s=60", "--no-figures"],
        cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "\r" not in proc.stderr + proc.stdout
    assert (tmp_path / "x" / "metrics.json").exists() and "criteria:" in proc.stdout


def _model_keys(model: type[BaseModel]) -> set[str]:
    """Every key of a pydantic model, nested models' keys included (by their own names)."""
    keys: set[str] = set()
    for name, field in model.model_fields.items():
        keys.add(name)
        stack: list[Any] = [field.annotation]
        while stack:
            tp = stack.pop()
            if isinstance(tp, type) and issubclass(tp, BaseModel):
                keys |= _model_keys(tp)
            stack += list(typing.get_args(tp))
    return keys


def test_the_scenario_reference_lists_every_key_and_adapter() -> None:
    text = (ROOT / "docs" / "scenarios.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"^\| `([a-z_0-9-]+)` \|", text, flags=re.MULTILINE))
    keys = _model_keys(ScenarioConfig)
    assert len(keys) > 60
    assert keys <= listed, sorted(keys - listed)
    assert set(typing.get_args(AdapterName)) <= listed
