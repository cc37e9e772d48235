"""`sim target`: the detection generator (pure), the CLI without a broker, and end to end over
a real Mosquitto (rate, sequence numbers, noise, drop-outs, loss, signals, bad credentials).

Statistical bounds are chi-square / binomial quantiles at ALPHA; the seeds are fixed.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from companion.bus.messages import TargetTrack, parse
from companion.estimation.target_track import TargetTracker, chi2_quantile_even, steady_state_sigmas
from companion.targets import ConstantVelocityTarget, WaypointTarget
from sim.fleet.broker import TARGET, Mosquitto
from sim.tools.target_cli import main as target_main
from sim.tools.target_cli import parse_broker, read_password
from sim.tools.target_publisher import TRUTH_COLUMNS, DetectionGenerator, parse_dropout
from tests.helpers.broker import bus_client
from tests.helpers.processes import REPO_ROOT, ChildProcess, python_module

ALPHA = 1e-3
PAPER = REPO_ROOT / "configs" / "paper.yaml"
PAPER_TARGET = ConstantVelocityTarget((-400.0, 0.0), (0.0, 10.0))


def variance_bounds(n: int, alpha: float = ALPHA) -> tuple[float, float]:
    """Two-sided bounds on (sum of n squared N(0, 1)) / n, n even."""
    return (chi2_quantile_even(1 - alpha / 2, n) / n, chi2_quantile_even(alpha / 2, n) / n)


# -- the generator ---------------------------------------------------------------------------

def test_samples_on_the_mission_time_grid() -> None:
    g = DetectionGenerator(PAPER_TARGET, rate_hz=5.0, noise_m=0.0)
    k0 = g.first_index_at_or_after(12.03)
    assert k0 == 61 and g.time_of(k0) == pytest.approx(12.2)
    assert g.first_index_at_or_after(12.2) == 61  # on the grid: that sample
    samples = g.samples(0, 50)
    assert [d.t_s for d in samples] == pytest.approx([k / 5.0 for k in range(50)])
    assert [d.seq for d in samples] == list(range(50))
    # no noise: the truth, and the message says so (sigma unknown rather than 0)
    assert all((d.meas_x_m, d.meas_y_m) == (d.true_x_m, d.true_y_m) for d in samples)
    msg = g.message(samples[10])
    assert (msg.t_s, msg.x_m, msg.y_m, msg.sigma_m, msg.vx_m_s) == (2.0, -400.0, 20.0, None,
                                                                    None)
    assert DetectionGenerator(PAPER_TARGET, rate_hz=2.0).first_index_at_or_after(-1.2) == -2


def test_noise_statistics() -> None:
    n = 2000
    noise = 5.0
    g = DetectionGenerator(PAPER_TARGET, noise_m=noise, seed=11)
    d = g.samples(0, n)
    ex = np.array([s.meas_x_m - s.true_x_m for s in d])  # type: ignore[operator]
    ey = np.array([s.meas_y_m - s.true_y_m for s in d])  # type: ignore[operator]
    z = 3.29  # two-sided normal quantile at ALPHA
    for e in (ex, ey):
        assert abs(float(e.mean())) <= z * noise / math.sqrt(n)
        lo, hi = variance_bounds(n)
        assert lo <= float(np.mean(e ** 2)) / noise ** 2 <= hi
    assert abs(float(np.corrcoef(ex, ey)[0, 1])) <= z / math.sqrt(n)
    assert abs(float(np.corrcoef(ex[1:], ex[:-1])[0, 1])) <= z / math.sqrt(n)  # white
    # Gaussian tails: the fraction beyond 2 sigma per axis (4.55 %) within its binomial bound
    p = math.erfc(2 / math.sqrt(2))
    frac = float(np.mean(np.abs(ex) > 2 * noise))
    assert abs(frac - p) <= z * math.sqrt(p * (1 - p) / n)


def test_dropouts_and_loss() -> None:
    g = DetectionGenerator(PAPER_TARGET, seed=3, dropouts=((10.0, 5.0), (30.0, 0.5)),
                           loss_p=0.1)
    d = g.samples(0, 1000)
    for s in d:
        in_window = 10.0 <= s.t_s < 15.0 or 30.0 <= s.t_s < 30.5
        assert (s.reason == "dropout") == in_window, s.t_s
        assert (s.seq is None) == in_window
    assert sum(s.reason == "dropout" for s in d) == 25 + 3
    # a drop-out uses no sequence number, a loss does (the receiver sees the gap)
    seqs = [s.seq for s in d if s.seq is not None]
    assert seqs == list(range(len(seqs)))
    lost = sum(s.reason == "loss" for s in d)
    n = len(seqs)
    assert abs(lost - 0.1 * n) <= 3.29 * math.sqrt(0.1 * 0.9 * n)
    with pytest.raises(ValueError):
        g.message(d[50])  # a drop-out has no message
    assert parse_dropout("10,5") == (10.0, 5.0)
    for bad in ("10", "10,0", "a,b", "nan,1"):
        with pytest.raises(ValueError):
            parse_dropout(bad)


def test_seeding() -> None:
    def run(seed: int, k0: int = 0) -> list[tuple[float | None, float | None, str | None]]:
        g = DetectionGenerator(PAPER_TARGET, seed=seed, loss_p=0.3)
        return [(s.meas_x_m, s.meas_y_m, s.reason) for s in g.samples(k0, 200)]

    assert run(5) == run(5)
    assert run(5) != run(6)
    # a sample depends on (seed, k) only, not on when the publisher started
    assert run(5)[100:] == run(5, 100)[:100]
    neg = DetectionGenerator(PAPER_TARGET, seed=5).samples(-3, 3)
    assert len({s.meas_x_m for s in neg}) == 6  # negative k have their own streams


def test_waypoint_target_and_validation() -> None:
    motion = WaypointTarget(((0.0, 0.0), (100.0, 0.0)), 10.0)
    g = DetectionGenerator(motion, noise_m=0.0)
    assert [round(s.true_x_m, 6) for s in g.samples(0, 3)] == [0.0, 2.0, 4.0]
    assert g.sample(100).true_x_m == 100.0  # stopped at the end
    for bad in ({"rate_hz": 0.0}, {"noise_m": -1.0}, {"loss_p": 1.5}, {"rate_hz": math.inf}):
        with pytest.raises(ValueError):
            DetectionGenerator(PAPER_TARGET, **bad)  # type: ignore[arg-type]


# -- the CLI without a broker ------------------------------------------------------------------

def read_truth(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and tuple(rows[0]) == TRUTH_COLUMNS
    return rows


def test_cli_to_stdout_with_truth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = tmp_path / "truth.csv"
    rc = target_main([str(PAPER), "--time-scale", "20", "--duration", "20", "--seed", "2",
                      "--dropout", "5,2", "--loss", "0.1", "--truth", str(truth)])
    assert rc == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("READY target seed=2 rate=5 noise_m=5 ")
    assert out[-1].startswith("DONE samples=")
    msgs = [TargetTrack.model_validate_json(line) for line in out[1:-1]]
    for line in out[1:-1]:
        assert isinstance(parse("target", line.encode()), TargetTrack)  # the wire rules too
    rows = read_truth(truth)
    sent = [r for r in rows if r["dropped"] == "0"]
    assert [float(r["t_s"]) for r in sent] == [m.t_s for m in msgs]
    assert [int(r["seq"]) for r in sent] == [m.seq for m in msgs]
    stats = dict(item.split("=") for item in out[-1].split()[1:])
    assert int(stats["samples"]) == len(rows)
    # 20 s at 5 Hz (a sample more than 5 mission s = 0.25 wall s late is skipped, not sent)
    assert 99 <= len(rows) + int(stats["skipped_late"]) <= 101
    assert len(rows) >= 80
    assert all(r["reason"] == "dropout" for r in rows if 5.0 <= float(r["t_s"]) < 7.0)
    assert {r["reason"] for r in rows} <= {"", "dropout", "loss"}
    for r in sent:  # the truth column is the scenario's target
        t = float(r["t_s"])
        assert (float(r["true_x_m"]), float(r["true_y_m"])) == pytest.approx(
            (-400.0, 10.0 * t), abs=1e-3)


def test_cli_overrides_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = target_main([str(PAPER), "--time-scale", "10", "--duration", "3", "--noise-m", "0",
                      "--set", "target.velocity_m_s=[3,4]"])
    assert rc == 0
    lines = capsys.readouterr().out.splitlines()[1:-1]
    first = json.loads(lines[0])
    assert first["x_m"] == pytest.approx(-400.0 + 3.0 * first["t_s"])
    assert first["sigma_m"] is None
    for argv in ([str(tmp_path / "missing.yaml")],
                 [str(PAPER), "--set", "target.velocity_m_s=fast"],
                 [str(PAPER), "--broker", "mqtt://127.0.0.1:1"],  # no --password-file
                 [str(PAPER), "--time-scale", "0"]):
        assert target_main(argv) == 2
        assert capsys.readouterr().err.startswith("sim target: ")
    with pytest.raises(SystemExit):
        target_main([str(PAPER), "--broker", "http://x"])
    assert parse_broker("mqtt://localhost").port == 1883
    assert parse_broker("mqtts://h:1234").tls
    pw = tmp_path / "pw"
    pw.write_text("secret\n")
    assert read_password(pw, "target") == "secret"
    pw.write_text(json.dumps({"users": {"target": "s2"}}))
    assert read_password(pw, "target") == "s2"
    with pytest.raises(ValueError):
        read_password(pw, "operator")


# -- end to end over mosquitto -----------------------------------------------------------------

def sim_target(broker: Mosquitto, epoch: float, *args: str,
               password_file: Path | None = None) -> ChildProcess:
    return ChildProcess(python_module(
        "sim.cli", "target", str(PAPER), "--broker", f"mqtt://{broker.host}:{broker.port}",
        "--fleet", broker.topics.fleet, "--username", TARGET,
        "--password-file", str(password_file or broker.credentials_path),
        "--epoch", repr(epoch), *args))


class Subscriber:
    """The monitor user on the target topic: messages and their mission arrival times."""

    def __init__(self, broker: Mosquitto, epoch: float, scale: float) -> None:
        self.client = bus_client(broker, "monitor",
                                 subscriptions=[broker.topics.target_track()])
        self.epoch, self.scale = epoch, scale
        self.got: list[tuple[TargetTrack, float]] = []
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Subscriber:
        await self.client.start()
        assert await self.client.wait_connected(10.0), self.client.stats.last_error
        self._task = asyncio.create_task(self._pump())
        return self

    async def _pump(self) -> None:
        async for raw in self.client.messages():
            arrival = (time.time() - self.epoch) * self.scale
            msg = parse("target", raw.payload)
            assert isinstance(msg, TargetTrack)
            self.got.append((msg, arrival))

    async def __aexit__(self, *exc: object) -> None:
        await asyncio.sleep(0.3)  # the last messages in flight
        await self.client.close()
        if self._task is not None:
            await self._task

    @property
    def messages(self) -> list[TargetTrack]:
        return [m for m, _ in self.got]


@pytest.mark.process
async def test_end_to_end_rate_seq_and_noise(mosquitto: Mosquitto, tmp_path: Path) -> None:
    scale, duration = 10.0, 30.0
    epoch = time.time() + 5.0  # mission time 0 after the child's start-up (~1-3 wall s)
    truth = tmp_path / "truth.csv"
    async with Subscriber(mosquitto, epoch, scale) as sub:  # first: it sees every message
        child = sim_target(mosquitto, epoch, "--time-scale", str(scale), "--duration",
                           str(duration), "--seed", "9", "--truth", str(truth))
        try:
            rc = await asyncio.to_thread(child.proc.wait, 60.0)
        finally:
            child.stop()
    got = sub.got
    assert rc == 0, child.stderr_text
    assert child.lines[0].startswith("READY target seed=9")
    assert child.lines[-1].startswith("DONE ")
    msgs = [m for m, _ in got]
    # sequence numbers: consecutive (no loss asked for, none on loopback); times on the grid
    seqs = [m.seq for m in msgs]
    assert seqs == list(range(len(seqs)))  # subscribed before the first: every one arrived
    times = np.array([m.t_s for m in msgs])
    assert np.allclose(np.diff(times), 0.2)
    assert times[0] < 0.0 and times[-1] == pytest.approx(duration)  # until mission time 30
    assert len(msgs) >= 5 * duration
    # rate: 5 per mission second, in the arrivals too
    arrivals = np.array([a for _, a in got])
    span = arrivals[-1] - arrivals[0]
    assert (len(msgs) - 1) / span == pytest.approx(5.0, rel=0.05)
    assert float(np.max(arrivals - times)) < 5.0  # fresh by the receivers' 5 s limit
    # noise against the true target, per axis: chi-square bounds on the variance
    ex = np.array([m.x_m - PAPER_TARGET.state_at(m.t_s).x_m for m in msgs])
    ey = np.array([m.y_m - PAPER_TARGET.state_at(m.t_s).y_m for m in msgs])
    n = len(ex) - len(ex) % 2
    lo, hi = variance_bounds(n)
    for e in (ex[:n], ey[:n]):
        assert lo <= float(np.mean(e ** 2)) / 25.0 <= hi
    assert all(m.sigma_m == 5.0 and m.vx_m_s is None for m in msgs)
    # what the truth CSV says was published is what arrived
    rows = [r for r in read_truth(truth) if r["dropped"] == "0"]
    assert [int(r["seq"]) for r in rows] == seqs
    # and a tracker fed with it converges (the Rayleigh bound of its steady state)
    tracker = TargetTracker()
    for m in msgs:
        tracker.update_from(m)
    est = tracker.predict(msgs[-1].t_s)
    truth_end = PAPER_TARGET.state_at(msgs[-1].t_s)
    ss_pos, _ = steady_state_sigmas(tracker.params, 5.0, 0.2)
    assert math.hypot(est.x_m - truth_end.x_m, est.y_m - truth_end.y_m) <= \
        math.sqrt(2 * math.log(1 / ALPHA)) * ss_pos


@pytest.mark.process
async def test_end_to_end_dropout_loss_and_sigterm(mosquitto: Mosquitto, tmp_path: Path
                                                   ) -> None:
    scale = 10.0
    epoch = time.time() + 5.0  # mission time 0 after the child's start-up (~1-3 wall s)
    truth = tmp_path / "truth.csv"
    pw = tmp_path / "target.pw"
    pw.write_text(mosquitto.password(TARGET) + "\n")
    async with Subscriber(mosquitto, epoch, scale) as sub:
        child = sim_target(mosquitto, epoch, "--time-scale", str(scale), "--seed", "4",
                           "--dropout", "10,4", "--loss", "0.2", "--truth", str(truth),
                           password_file=pw)
        try:
            child.wait_for_line("READY target", 20.0)
            while (time.time() - epoch) * scale < 25.0:
                await asyncio.sleep(0.05)
            child.proc.send_signal(signal.SIGTERM)
            rc = await asyncio.to_thread(child.proc.wait, 10.0)
        finally:
            child.stop()
    got = sub.messages
    assert rc == 0, child.stderr_text
    assert child.lines[-1].startswith("DONE ")
    times = [m.t_s for m in got]
    assert not any(10.0 <= t < 14.0 for t in times)
    assert any(t < 10.0 for t in times) and any(t >= 14.0 for t in times)
    assert any(t < 0.0 for t in times)  # before the epoch too: the target exists then
    rows = read_truth(truth)
    lost = {int(r["seq"]) for r in rows if r["reason"] == "loss"}
    seqs = [m.seq for m in got]
    assert lost and not lost & set(seqs)
    # every seq between the first and last received is either received or marked lost
    assert set(range(seqs[0], seqs[-1] + 1)) == set(seqs) | {s for s in lost
                                                             if seqs[0] < s < seqs[-1]}


@pytest.mark.process
def test_wrong_password_exits_3(mosquitto: Mosquitto, tmp_path: Path) -> None:
    pw = tmp_path / "wrong.pw"
    pw.write_text("not-the-password\n")
    child = sim_target(mosquitto, time.time(), "--connect-timeout", "1.5", password_file=pw)
    try:
        rc = child.proc.wait(timeout=20)
    finally:
        child.stop()
    assert rc == 3
    assert "cannot connect" in child.stderr_text
