"""``sim fleet --host-stubs``: every stub of a fleet in one ``sim stub --vehicles`` process.

In process: a vehicles entry is the stub's own command line (the same config), bad entries
are one line naming the entry, the host advances before the epoch (a fleet's lead), faults on
one stub of a host are refused. One pair of lockstep paper runs (with and without the host,
on the same ports): the same verdict, truth files where the report reads them, the same
trajectories and companion ticks (2 x 40-130 s on a loaded 2-core machine)."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from sim.fleet.errors import LaunchError
from sim.fleet.plans import PortScheme, host_entry, plan_stubs, stub_argv
from sim.fleet.ports import free_port_bases
from sim.fleet.run import FleetRun
from sim.stub import cli as stub_cli
from sim.stub.config import StartState, StubConfig
from sim.world.scenario import load_scenario
from tests.scenarios import PAPER_RUN_S, PAPER_YAML, ROOT


def _parse_stub(argv: list[str]) -> StubConfig:
    import argparse  # noqa: PLC0415

    parser = argparse.ArgumentParser()
    stub_cli.add_arguments(parser)
    return stub_cli.config_from_args(parser.parse_args(argv))


def test_a_vehicles_entry_gives_each_vehicle_its_own_stubs_config(tmp_path: Path) -> None:
    """Mixed personalities in one host: each vehicle's config from the vehicles file equals
    the one its own ``sim stub`` process would have parsed."""
    scn = load_scenario(PAPER_YAML)
    plans = plan_stubs(scn, tmp_path, PortScheme(), adapters={
        "uav2": "ardupilot-copter", "uav3": "px4-fw-offboard"})
    argvs = [stub_argv(p, scn, epoch_utc=1_767_225_600.0, time_scale=2.0, frozen=True,
                       extra=["--telemetry-outage=300,3"] if p.sysid == 2 else [])[3:]
             for p in plans]
    path = tmp_path / "vehicles.json"
    path.write_text(json.dumps([host_entry(a) for a in argvs]), encoding="utf-8")
    parser = stub_cli._EntryParser()
    stub_cli.add_arguments(parser)
    hosted = stub_cli.vehicle_configs_from_file(parser.parse_args(["--vehicles", str(path)]))
    assert hosted == [_parse_stub(a) for a in argvs]
    assert [c.autopilot for c in hosted] == ["px4", "ardupilot", "px4"]
    assert [c.log_dir for c in hosted] == [tmp_path / f"stub-{k}" for k in (1, 2, 3)]


@pytest.mark.parametrize(("text", "needle"), [
    ("- {sysid: 1, bogus: 3}\n", "entry 0 (sysid 1): unrecognized arguments: --bogus=3"),
    ("- {name: a, start: '1,2'}\n", "entry 0 (a): argument --start"),
    ("- {sysid: 1, count: 2}\n", "entry 0 (sysid 1): count: an option of the whole host"),
    ("- {sysid: 1, param: {NOPE: 1}}\n", "entry 0 (uav1): --param NOPE=1: unknown parameter"),
    ("- {sysid: 1, api-bind: '127.0.0.1:0', no-gcs: true}\n"
     "- {sysid: 1, api-bind: '127.0.0.1:0', no-gcs: true}\n", "sysid 1 is also uav1's"),
    ("{sysid: 1}\n", "expected a list of vehicles"),
])
def test_a_bad_vehicles_file_is_one_line_naming_the_entry(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, needle: str) -> None:
    path = tmp_path / "v.yaml"
    path.write_text(text, encoding="utf-8")
    assert stub_cli.main(["--vehicles", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"--vehicles {path}: " in err and needle in err, err


def test_a_host_advances_before_the_epoch(tmp_path: Path) -> None:
    """A fleet's lead puts the epoch seconds ahead: the host's grid guard skipped negative
    grid indexes, so its vehicles stood still, every pass was due at once and a lockstep
    step never ended."""
    from sim.stub.host import StubHost  # noqa: PLC0415

    epoch = time.time() + 3.0
    host = StubHost([StubConfig(instance=i, sysid=i + 1, name=f"uav{i + 1}",
                                start=StartState(10.0 * i, 0.0, 100.0, 0.0), epoch_utc=epoch)
                     for i in range(2)])
    host.advance(-2.0)
    assert [v.t_s for v in host.vehicles] == [pytest.approx(-2.0)] * 2


@pytest.mark.parametrize("fault", ["restart_process", "end_process", "kill_process"])
def test_a_fault_on_one_stub_of_a_host_is_refused(tmp_path: Path, fault: str) -> None:
    scn = load_scenario(PAPER_YAML)
    run = FleetRun(scn, tmp_path, plan_stubs(scn, tmp_path), epoch_utc=0.0, host_stubs=True)
    with pytest.raises(LaunchError, match=r"--host-stubs: cannot \w+ stub-2 alone") as err:
        asyncio.run(getattr(run, fault)("stub-2"))
    assert len(str(err.value).splitlines()) == 1


def _fleet(out: Path, bases: list[int], *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sim.cli", "fleet", str(PAPER_YAML), "--out", str(out),
         "--companion", "--lockstep", "--duration", f"{PAPER_RUN_S:g}", "--no-figures",
         "--api-bind-base", str(bases[0]), "--api-remote-base", str(bases[1]),
         "--gcs-bind-base", str(bases[2]), "--gcs-remote-port", str(bases[3]), *extra],
        cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)


@pytest.mark.process
def test_the_paper_run_in_one_host_is_the_per_process_run(tmp_path: Path) -> None:
    """The same ports for both (run one after the other), so that the two lockstep runs
    differ only in the stubs' processes."""
    bases = free_port_bases(3)
    done = {mode: _fleet(tmp_path / mode, bases, *extra)
            for mode, extra in (("per", ()), ("host", ("--host-stubs",)))}
    for mode, proc in done.items():
        assert proc.returncode == 0, f"{mode}: {proc.stderr[-2000:]}"
    host = tmp_path / "host"
    assert "3 stubs in one host process" in done["host"].stdout
    assert (host / "stub-host" / "vehicles.json").exists()
    for k in (1, 2, 3):  # where the report and the metrics read them
        assert (host / f"stub-{k}" / "truth.csv").exists()
        assert (host / f"stub-{k}" / "summary.json").exists()
    metrics = {m: json.loads((tmp_path / m / "metrics.json").read_text(encoding="utf-8"))
               for m in done}
    assert metrics["host"]["verdict"] == metrics["per"]["verdict"] == "PASS", \
        (metrics["host"]["failures"], metrics["per"]["failures"])
    for k in (1, 2, 3):
        rows = [_truth_rows(tmp_path / m / f"stub-{k}" / "truth.csv") for m in ("per", "host")]
        assert rows[0] == rows[1], f"stub-{k}: truth.csv differs between the host and its process"
    ticks = [_ticks(tmp_path / m / "companion" / "ticks.jsonl") for m in ("per", "host")]
    assert ticks[0] == ticks[1], "the companion's ticks differ"
    assert (host / "trajectory.csv").read_bytes() == (tmp_path / "per" /
                                                      "trajectory.csv").read_bytes()


# (Up to the run's end: what a process writes after the launcher detached it, while it shuts
# down on real time, depends on the wall clock.)

def _truth_rows(path: Path) -> list[str]:
    lines = path.read_text(encoding="utf-8").splitlines()
    return [lines[0], *(r for r in lines[1:] if float(r.split(",", 1)[0]) <= PAPER_RUN_S)]


def _ticks(path: Path) -> list[str]:
    return [line for line in path.read_text(encoding="utf-8").splitlines()
            if json.loads(line).get("t_s", 0.0) <= PAPER_RUN_S]


@pytest.mark.process
def test_the_paper_run_on_one_shared_link_meets_the_criteria(tmp_path: Path) -> None:
    """``--host-stubs --shared-link``: one API socket of the host for the three vehicles and
    one udpin link of the companion, routed by sysid; the lockstep paper run passes, every
    vehicle's link hears only its own autopilot."""
    bases = free_port_bases(3)
    proc = _fleet(tmp_path, bases, "--host-stubs", "--shared-link")
    assert proc.returncode == 0, proc.stderr[-2000:]
    cfg = yaml.safe_load((tmp_path / "companion.yaml").read_text(encoding="utf-8"))
    assert {v["link"] for v in cfg["vehicles"]} == {f"udpin://127.0.0.1:{bases[1]}"}
    host_argv = json.loads((tmp_path / "stub-host" / "vehicles.json").read_text("utf-8"))
    assert len({(e["api-bind"], e["api-remote"]) for e in host_argv}) == 1
    metrics = json.loads((tmp_path / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["verdict"] == "PASS", metrics["failures"]
    summaries = [json.loads(line) for line in
                 (tmp_path / "companion" / "events.jsonl").read_text("utf-8").splitlines()
                 if '"link summary"' in line]
    assert sorted(s["vehicle"] for s in summaries) == ["uav1", "uav2", "uav3"]
    for s in summaries:
        assert s["messages_in"] > 0 and s["foreign_frames"] == 0 and s["rejects"] == {}, s


@pytest.mark.process
@pytest.mark.parametrize("extra", [(), ("--host-stubs", "--distributed"),
                                   ("--host-stubs", "--impair", "--loss 0.1")])
def test_a_shared_link_it_cannot_hold_is_refused(tmp_path: Path, extra: tuple[str, ...]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "sim.cli", "fleet", str(PAPER_YAML), "--out", str(tmp_path),
         "--check", "--shared-link", *extra, *(("--companion",) if "--distributed" not in extra
                                                else ())],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2, proc.stdout
    assert proc.stderr.strip().splitlines() == [
        "sim fleet: --shared-link: every vehicle on one socket needs --host-stubs (one process "
        "holds it), and takes no --distributed (one companion per vehicle binds its own link), "
        "--ground-start or --impair"], proc.stderr
