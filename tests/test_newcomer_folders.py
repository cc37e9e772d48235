"""One run, one folder (issue 16): the commands that mixed two runs in one folder, as tests.

Before: a second `companion run --log DIR` appended to DIR's JSONL logs while it started new
tlogs and a new sidecar, so `companion plot DIR` drew both runs; `companion run --replay LOGDIR`
needed a --config it only warned about and appended to LOGDIR/replay.jsonl inside the
recording; `sim scenario`, `sim fleet` and `sim faults` wrote over an earlier run's files.
Now a used folder is refused (exit 2, one line naming the folder, --force and, for a
companion's log folder, --resume), --force clears it, --resume carries a run on (a restart, as
the systemd unit does), and a replay reads the recording's own config and writes to its own
--out (a --config there may change only the guidance: a what-if)."""

from __future__ import annotations

import hashlib
import json
import logging
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

from companion.cli import main as companion_main
from companion.exit_codes import ExitCode
from companion.fleet.run_state import LOCK_FILE, RunLock
from companion.logs import FolderInUseError, clear_folder, prepare_output_folder
from sim.cli import main as sim_main
from sim.fleet.companion_config import as_restarted, process_log_dir
from sim.fleet.ports import free_port_bases, free_udp_port
from tests.helpers.stub import STUB_AND_PORT_TIME_SCALE, StubHandle, start_stub
from tests.scenarios import PAPER_YAML, ROOT

TIME_SCALE = STUB_AND_PORT_TIME_SCALE


def _cli(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout_s, check=False)


def _companion(*args: str) -> subprocess.CompletedProcess[str]:
    return _cli("companion.cli", *args)


@dataclass
class Ran:
    returncode: int
    stdout: str
    stderr: str


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str]) -> Iterator[Callable[..., Ran]]:
    """The same command lines in this process, where they start nothing (argument checks,
    replays, the kinematic simulator): fast on a loaded machine. ``cli("companion", ...)`` or
    ``cli("sim", ...)``; argparse's exit 2 is returned as a code too. The companion logger is
    put back afterwards (the CLI points it at this test's captured stderr)."""
    logger = logging.getLogger("companion")
    saved = (list(logger.handlers), logger.level, logger.propagate)

    def run(program: str, *args: str) -> Ran:
        capsys.readouterr()
        main = companion_main if program == "companion" else sim_main
        try:
            rc = main(list(args))
        except SystemExit as exc:  # argparse
            rc = int(exc.code or 0)
        out, err = capsys.readouterr()
        return Ran(rc, out, err)
    yield run
    logger.handlers[:], logger.level, logger.propagate = saved


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.strip()]


def _config(path: Path, port: int, duration_s: float = 10.0, **extra: object) -> Path:
    path.write_text(json.dumps({
        "mission": {"epoch": "now", "time_scale": TIME_SCALE, "duration_s": duration_s},
        "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]},
        "vehicles": [{"name": "uav1", "link": f"udpin://127.0.0.1:{port}", "sysid": 1,
                      "stub": True}], **extra}), encoding="utf-8")
    return path


def _unreachable_config(tmp_path: Path) -> Path:
    """A vehicle that never answers, given up after 1 s (exit 4): a start that gets past the
    log folder and ends at once."""
    return _config(tmp_path / "nobody.yaml", free_udp_port(),
                   watchdogs={"connect_timeout_s": 1.0})


def _used_log_folder(tmp_path: Path) -> Path:
    """A log folder an earlier run left (its files as a run writes them)."""
    log_dir = tmp_path / "log"
    log_dir.mkdir()
    (log_dir / "ticks.jsonl").write_text('{"t_s": 0.0, "vehicle": "uav1"}\n', encoding="utf-8")
    (log_dir / "events.jsonl").write_text('{"t_s": 0.0, "event": "connected"}\n',
                                          encoding="utf-8")
    (log_dir / "uav1.signing-timestamp").write_text("123\n", encoding="utf-8")
    return log_dir


# -- the helper --------------------------------------------------------------------------------

def test_an_output_folder_is_created_refused_or_cleared(tmp_path: Path) -> None:
    new = tmp_path / "a" / "b"
    assert prepare_output_folder(new) == [] and new.is_dir()
    assert prepare_output_folder(new) == []  # empty: fine again
    (new / "old.csv").write_text("x", encoding="utf-8")
    (new / "sub").mkdir()
    (new / "sub" / "f").write_text("y", encoding="utf-8")
    with pytest.raises(FolderInUseError) as refused:
        prepare_output_folder(new, option="--out")
    message = str(refused.value)
    assert "\n" not in message and str(new) in message and "--force" in message
    assert (new / "old.csv").exists()
    (new / "keep.me").write_text("z", encoding="utf-8")
    # --force clears only what looks like a run's folder (a mistyped --out configs --force)
    with pytest.raises(FolderInUseError, match="holds none of a run's files"):
        prepare_output_folder(new, force=True, keep=("keep.me",))
    assert sorted(p.name for p in new.iterdir()) == ["keep.me", "old.csv", "sub"]
    (new / "sub" / "metrics.json").write_text("{}", encoding="utf-8")  # (one folder down)
    assert prepare_output_folder(new, force=True, keep=("keep.me",)) == ["old.csv", "sub"]
    assert sorted(p.name for p in new.iterdir()) == ["keep.me"]
    (tmp_path / "file").write_text("", encoding="utf-8")
    with pytest.raises(FolderInUseError, match="not a folder"):
        prepare_output_folder(tmp_path / "file")


def test_force_never_clears_the_root_home_or_the_working_directory(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    inner = tmp_path / "run" / "here"
    inner.mkdir(parents=True)
    monkeypatch.chdir(inner)
    for folder in (Path("/"), Path.home(), inner, tmp_path / "run"):
        with pytest.raises(FolderInUseError, match="will not clear"):
            clear_folder(folder)
    assert inner.is_dir()


def test_a_harness_restart_resumes_and_process_logs_live_beside_the_log_folder() -> None:
    argv = ["python", "-m", "companion.cli", "run", "--config", "c.yaml", "--log", "out/c",
            "--engage", "all"]
    assert as_restarted(argv) == [*argv[:-2], "--resume"]
    assert as_restarted(as_restarted(argv)) == as_restarted(argv)
    assert process_log_dir(Path("out/companion")) == Path("out/companion-process")


# -- companion run --log -------------------------------------------------------------------------

@pytest.mark.process
def test_a_second_run_on_a_log_folder_is_refused_force_starts_afresh(
        tmp_path: Path, stub_and_port: tuple[StubHandle, int]) -> None:
    """The failing commands: `companion run --log DIR` twice (then `companion plot DIR` drew
    both runs)."""
    _, port = stub_and_port
    cfg = _config(tmp_path / "c.yaml", port)
    log_dir = tmp_path / "log"
    args = ("run", "--config", str(cfg), "--dry-run", "--log", str(log_dir))
    first = _companion(*args)
    assert first.returncode == ExitCode.OK, first.stderr[-2000:]
    before = _digests(log_dir)
    again = _companion(*args)
    assert again.returncode == ExitCode.USAGE, again.stderr[-2000:]
    lines = _lines(again.stderr)
    assert len(lines) == 1, lines
    assert str(log_dir) in lines[0] and "--resume" in lines[0] and "--force" in lines[0]
    assert _digests(log_dir) == before  # not a byte touched
    forced = _companion(*args, "--force")
    assert forced.returncode == ExitCode.OK, forced.stderr[-2000:]
    names = {p.name for p in log_dir.iterdir()}
    assert {"ticks.jsonl", "events.jsonl", "uav1.tlog", "companion.json"} <= names
    assert not names & {"companion.1.json", "uav1.1.tlog"}  # one run's files only
    starts = [e for e in map(json.loads, (log_dir / "events.jsonl").read_text().splitlines())
              if e.get("event") == "connected"]
    assert len(starts) == 1, starts  # (what `companion plot DIR` draws: this run alone)


@pytest.mark.process
def test_resume_carries_the_run_on_and_force_keeps_the_signing_reservation(
        tmp_path: Path) -> None:
    cfg = _unreachable_config(tmp_path)
    log_dir = _used_log_folder(tmp_path)
    ticks = (log_dir / "ticks.jsonl").read_bytes()
    resumed = _companion("run", "--config", str(cfg), "--log", str(log_dir), "--resume")
    assert resumed.returncode == ExitCode.UNREACHABLE, resumed.stderr[-2000:]  # past the folder
    assert (log_dir / "ticks.jsonl").read_bytes().startswith(ticks)
    assert (log_dir / "events.jsonl").read_text().startswith('{"t_s": 0.0, "event": "connected"}')
    forced = _companion("run", "--config", str(cfg), "--log", str(log_dir), "--force")
    assert forced.returncode == ExitCode.UNREACHABLE, forced.stderr[-2000:]
    assert "cleared an earlier run's files" in forced.stderr
    assert (log_dir / "uav1.signing-timestamp").read_text() == "123\n"
    assert not (log_dir / "ticks.jsonl").exists() or not (
        log_dir / "ticks.jsonl").read_bytes().startswith(ticks)
    assert not (log_dir / "companion.1.json").exists()
    fresh = tmp_path / "fresh"  # --resume on a new folder: a service unit's first start
    first = _companion("run", "--config", str(cfg), "--log", str(fresh), "--resume")
    assert first.returncode == ExitCode.UNREACHABLE, first.stderr[-2000:]


@pytest.mark.process
def test_a_refused_folder_gets_no_lock_file_and_a_held_one_still_exits_6(
        tmp_path: Path) -> None:
    cfg = _unreachable_config(tmp_path)
    log_dir = _used_log_folder(tmp_path)
    before = _digests(log_dir)
    refused = _companion("run", "--config", str(cfg), "--log", str(log_dir))
    assert refused.returncode == ExitCode.USAGE, refused.stderr
    assert _digests(log_dir) == before and not (log_dir / LOCK_FILE).exists()
    lock = RunLock(log_dir)  # a companion running on it: --force must not clear its logs
    lock.acquire()
    try:
        forced = _companion("run", "--config", str(cfg), "--log", str(log_dir), "--force")
    finally:
        lock.release()
    assert forced.returncode == ExitCode.RUNNING, forced.stderr
    assert {k: v for k, v in _digests(log_dir).items() if k != LOCK_FILE} == before


def test_resume_and_force_are_refused_where_they_mean_nothing(
        tmp_path: Path, cli: Callable[..., Ran]) -> None:
    cfg = _unreachable_config(tmp_path)
    both = cli("companion", "run", "--config", str(cfg), "--log", str(tmp_path / "l"),
               "--resume", "--force")
    assert both.returncode == ExitCode.USAGE and "not allowed with" in both.stderr
    no_log = cli("companion", "run", "--config", str(cfg), "--resume")
    assert no_log.returncode == ExitCode.USAGE and "--resume needs --log" in no_log.stderr
    no_config = cli("companion", "run", "--log", str(tmp_path / "l"))
    assert no_config.returncode == ExitCode.USAGE and "--config" in no_config.stderr
    out_not_log = cli("companion", "run", "--config", str(cfg), "--out", str(tmp_path / "l"))
    assert out_not_log.returncode == ExitCode.USAGE and "--replay" in out_not_log.stderr
    assert not (tmp_path / "l").exists()


# -- companion run --replay ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A short dry run's log folder (one for the module: the replays only read it)."""
    folder = tmp_path_factory.mktemp("recording")
    port = free_udp_port()
    stub = start_stub(api_remote_port=port, extra=("--time-scale", f"{TIME_SCALE:g}"))
    try:
        log_dir = folder / "log"
        proc = _companion("run", "--config", str(_config(folder / "rec.yaml", port)),
                          "--dry-run", "--log", str(log_dir))
    finally:
        stub.stop()
    assert proc.returncode == ExitCode.OK, proc.stderr[-2000:]
    yield log_dir


def _recorded_config(recording: Path) -> dict[str, Any]:
    config: dict[str, Any] = json.loads((recording / "companion.json").read_text())["config"]
    return config


@pytest.mark.process
def test_replay_reads_the_recordings_config_and_writes_only_to_its_out(
        recording: Path, tmp_path: Path, cli: Callable[..., Ran]) -> None:
    before = _digests(recording)
    # the failing command: --replay with --config and no folder of its own
    old = cli("companion", "run", "--config", str(recording.parent / "rec.yaml"), "--replay",
              str(recording))
    assert old.returncode == ExitCode.USAGE and "--out" in old.stderr, old.stderr
    old_log = cli("companion", "run", "--replay", str(recording), "--log", str(tmp_path / "r"))
    assert old_log.returncode == ExitCode.USAGE and "--log" in old_log.stderr, old_log.stderr
    inside = cli("companion", "run", "--replay", str(recording), "--out",
                 str(recording / "replay"))
    assert inside.returncode == ExitCode.USAGE and "inside the recording" in inside.stderr
    out = tmp_path / "replay"
    ran = cli("companion", "run", "--replay", str(recording), "--out", str(out))  # no --config
    assert ran.returncode == ExitCode.OK, ran.stderr[-2000:]
    report = json.loads(ran.stdout.strip().splitlines()[-1])
    assert report["ticks"] > 0
    record = json.loads((out / "replay.json").read_text())
    assert record["what_if"] == {} and "the recording's" in record["config"]
    assert record["report"] == report and (out / "replay.jsonl").stat().st_size > 0
    assert _digests(recording) == before  # the recording is only read
    again = cli("companion", "run", "--replay", str(recording), "--out", str(out))
    assert again.returncode == ExitCode.USAGE and len(_lines(again.stderr)) == 1
    assert str(out) in again.stderr and "--force" in again.stderr
    forced = cli("companion", "run", "--replay", str(recording), "--out", str(out), "--force")
    assert forced.returncode == ExitCode.OK, forced.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir()) == ["replay.json", "replay.jsonl"]


@pytest.mark.process
def test_a_replay_config_is_a_what_if_of_the_guidance_only(
        recording: Path, tmp_path: Path, cli: Callable[..., Ran]) -> None:
    config = _recorded_config(recording)
    same = tmp_path / "same.yaml"
    same.write_text(yaml.safe_dump(config), encoding="utf-8")
    ran = cli("companion", "run", "--replay", str(recording), "--config", str(same), "--out",
              str(tmp_path / "same"))
    assert ran.returncode == ExitCode.OK, ran.stderr[-2000:]
    assert json.loads((tmp_path / "same" / "replay.json").read_text())["what_if"] == {}
    what_if = tmp_path / "what-if.yaml"
    guidance = {**config["guidance"], "standoff_radius_m": 150.0}
    what_if.write_text(yaml.safe_dump({**config, "guidance": guidance}), encoding="utf-8")
    ran = cli("companion", "run", "--replay", str(recording), "--config", str(what_if),
              "--out", str(tmp_path / "what-if"))
    assert ran.returncode == ExitCode.OK, ran.stderr[-2000:]
    assert "what-if replay" in ran.stderr
    record = json.loads((tmp_path / "what-if" / "replay.json").read_text())
    assert record["config"] == str(what_if)
    assert record["what_if"] == {"guidance.standoff_radius_m": {
        "recorded": config["guidance"]["standoff_radius_m"], "given": 150.0}}
    vehicles = [dict(v, link="udpin://127.0.0.1:1") for v in config["vehicles"]]
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump({**config, "vehicles": vehicles, "guidance": guidance}),
                     encoding="utf-8")
    refused = cli("companion", "run", "--replay", str(recording), "--config", str(other),
                  "--out", str(tmp_path / "other"))
    assert refused.returncode == ExitCode.USAGE, refused.stderr
    lines = _lines(refused.stderr)
    assert len(lines) == 1 and "vehicles[0].link" in lines[0] and "guidance" in lines[0]
    assert not (tmp_path / "other").exists()


# -- sim scenario, sim fleet, sim faults ---------------------------------------------------------

def test_sim_scenario_refuses_a_used_out_and_force_clears_it(
        tmp_path: Path, cli: Callable[..., Ran]) -> None:
    out = tmp_path / "scn"
    args = ("scenario", str(PAPER_YAML), "--out", str(out), "--set", "duration_s=5",
            "--quiet", "--no-figures")
    assert cli("sim", *args).returncode == ExitCode.OK
    (out / "stale.txt").write_text("an earlier run", encoding="utf-8")
    before = _digests(out)
    again = cli("sim", *args)
    assert again.returncode == ExitCode.USAGE
    lines = _lines(again.stderr)
    assert len(lines) == 1 and str(out) in lines[0] and "--force" in lines[0], lines
    assert _digests(out) == before
    forced = cli("sim", *args, "--force")
    assert forced.returncode == ExitCode.OK, forced.stderr
    assert not (out / "stale.txt").exists() and (out / "trajectory.csv").exists()


@pytest.mark.process
def test_sim_fleet_refuses_a_used_out_before_anything_starts(
        tmp_path: Path, cli: Callable[..., Ran]) -> None:
    out = tmp_path / "fleet"
    out.mkdir()
    (out / "trajectory.csv").write_text("an earlier run", encoding="utf-8")
    bases = free_port_bases(3)
    args = ("sim.cli", "fleet", str(PAPER_YAML), "--out", str(out), "--duration", "2",
            "--time-scale", "10", "--lead", "1", "--no-figures", "--no-gcs", "--quiet",
            "--api-bind-base", str(bases[0]), "--api-remote-base", str(bases[1]))
    refused = cli("sim", *args[1:])
    assert refused.returncode == ExitCode.USAGE
    lines = _lines(refused.stderr)
    assert len(lines) == 1 and str(out) in lines[0] and "--force" in lines[0], lines
    assert sorted(p.name for p in out.iterdir()) == ["trajectory.csv"]  # no stub started
    forced = _cli(*args, "--force", timeout_s=120.0)
    assert forced.returncode == ExitCode.OK, forced.stderr[-2000:]
    assert (out / "trajectory.csv").read_text() != "an earlier run"
    assert (out / "stub-1" / "truth.csv").exists()


def test_sim_faults_refuses_a_used_out(tmp_path: Path, cli: Callable[..., Ran]) -> None:
    (tmp_path / "faults.json").write_text("[]\n", encoding="utf-8")
    ran = cli("sim", "faults", "--out", str(tmp_path), "loss-10")
    assert ran.returncode == ExitCode.USAGE
    lines = _lines(ran.stderr)
    assert len(lines) == 1 and str(tmp_path) in lines[0] and "--force" in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["faults.json"]


def test_force_refuses_a_folder_no_run_wrote(tmp_path: Path, cli: Callable[..., Ran]) -> None:
    """A mistyped ``--out configs --force`` deletes nothing: --force clears only a folder that
    holds a run's files."""
    out = tmp_path / "configs"
    out.mkdir()
    (out / "paper.yaml").write_text("name: mine\n", encoding="utf-8")
    ran = cli("sim", "scenario", str(PAPER_YAML), "--out", str(out), "--force",
              "--set", "duration_s=5", "--quiet", "--no-figures")
    assert ran.returncode == ExitCode.USAGE
    lines = _lines(ran.stderr)
    assert len(lines) == 1 and "holds none of a run's files" in lines[0], lines
    assert sorted(p.name for p in out.iterdir()) == ["paper.yaml"]
