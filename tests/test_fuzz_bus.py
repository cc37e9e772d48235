"""Fuzzing the MQTT payload parser and what consumes the messages it accepts.

Surface: a payload from the broker. ``companion.bus.messages.parse(kind, payload)`` must return
the kind's model or raise :class:`BadMessageError` (category in ``PARSE_CATEGORIES``, a
one-line reason), nothing else, and a returned model holds only finite numbers and survives its
own round trip (what a companion publishes, the others accept). Then the consumers, as a
distributed companion runs them: :class:`companion.bus.inbox.Inbox` (topic, sysid, order, age),
``FleetBus._take`` (neighbour slots, the target tracker, operator commands, obstacle sets),
and every few inputs ``FleetService._apply_bus`` and a service tick (obstacles compiled,
guidance parameters changed, neighbours and the tracked target in the fleet guidance), with
the one own vehicle flying plausible telemetry. Nothing there may raise on an accepted message,
however extreme its values, and the own vehicle's setpoints stay finite.

Operator input (cmd, obstacles) is signed with the harness's operator key after it is
mutated, most of the time, so that the mutations reach the parser and the consumers behind the
MAC check; the rest is unsigned or carries a wrong MAC and must be refused by the inbox.

Inputs are structure-aware: valid payloads of every kind (time stamps about the local mission
time, increasing sequence numbers, so that many get past the inbox), whose values are replaced
by hostile JSON tokens (``NaN``, ``Infinity``, ``1e999``, 400-digit numbers, wrong types,
deep nesting, the range bounds themselves) or whose keys are dropped, duplicated or unknown;
then some are damaged byte by byte, some are random bytes or oversize.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from companion.bus.auth import SIGNED_KINDS, sign_payload
from companion.bus.messages import (
    MAX_POSITION_M,
    MAX_SEQ,
    MAX_SPEED_M_S,
    MAX_TIME_S,
    MODELS,
    PARSE_CATEGORIES,
    BadMessageError,
    BusMessage,
    VehicleState,
    parse,
)
from companion.bus.topics import Kind
from companion.config.companion import CompanionConfig
from companion.fleet.fleet_guidance import TickResult
from companion.fleet.service import FleetService
from tests.helpers.fuzz import (
    DEFAULT_INPUTS,
    SLOW_INPUTS,
    corpus_files,
    fuzz_seed,
    input_count,
    mutate_bytes,
    run_fuzz,
)

KINDS: tuple[Kind, ...] = ("state", "status", "target", "obstacles", "cmd")
KIND_WEIGHTS = (5, 1, 4, 2, 2)
OWN_SYSID = 1
CONSUME_EVERY = 4
"""A service tick (bus applied, guidance run) after every 4th payload."""
FLEET = "fz"
OPERATOR_KEY = bytes(range(100, 132))


class Raw(str):
    """A JSON token written as is (``NaN``, ``1e999``, a broken fragment)."""


HOSTILE_TOKENS = (
    "NaN", "-NaN", "Infinity", "-Infinity", "1e999", "-1e999", "1e308", "-1e308", "-0", "0",
    "0.0", "1", "-1", "1.5", "true", "false", "null", '""', '"x"', "[]", "{}", "[1, 2]",
    "9" * 400, "1" + "0" * 30, "-" + "9" * 25, "1e-400", "4.9e-324", '"NaN"', '"1e999"',
    '"\\u0000"', '"\\ud800"', "[" * 40 + "]" * 40, '{"a": ' * 30 + "1" + "}" * 30,
    str(MAX_POSITION_M), str(-MAX_POSITION_M), str(MAX_POSITION_M * (1 + 1e-15)),
    str(MAX_SPEED_M_S), str(MAX_TIME_S), str(MAX_SEQ), str(MAX_SEQ + 1), "254", "255",
    "-100.0", "100.0", "100.00000000000001", "50", "5000", "49.999999", "2", "-2",
    '"' + "x" * 70 + '"', "1.0", '"hold"', '"set_standoff_radius"',
)


def _dumps(value: Any) -> str:
    """JSON text that keeps :class:`Raw` tokens and duplicate keys (a list of pairs)."""
    if isinstance(value, Raw):
        return str(value)
    if isinstance(value, Pairs):
        return "{" + ", ".join(f"{json.dumps(k)}: {_dumps(v)}" for k, v in value) + "}"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)}: {_dumps(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_dumps(v) for v in value) + "]"
    return json.dumps(value)


class Pairs(list[tuple[str, Any]]):
    """A JSON object as key/value pairs (so that a key may repeat)."""


@dataclass
class BusCase:
    kind: Kind
    topic: str
    payload: bytes


class BusGenerator:
    """Payloads of every kind; ``now_s`` follows the harness's mission clock."""

    def __init__(self, root: str, now_s: Any) -> None:
        self.root = root
        self.now_s = now_s
        self.seq: dict[str, int] = {}
        self.corpus: list[bytes] = []

    def _seq(self, rng: random.Random, source: str) -> int:
        seq = self.seq.get(source, 0) + rng.choice((1, 1, 1, 2, 0, -1, 1000))
        seq = max(seq, 0)
        self.seq[source] = seq
        return seq

    def _t(self, rng: random.Random) -> float:
        return float(self.now_s()) + rng.choice((0.0, -0.1, 0.2, -1.5, 3.0, -30.0, 1e6))

    def _point(self, rng: random.Random, scale: float) -> list[float]:
        return [rng.uniform(-scale, scale), rng.uniform(-scale, scale)]

    def template(self, rng: random.Random, kind: Kind) -> dict[str, Any]:
        far = rng.random() < 0.2
        pos = MAX_POSITION_M if far else 3000.0
        if kind == "state":
            sysid = rng.choice((2, 3, 4, 5, 6, 1, 254))
            return {"v": 1, "sysid": sysid, "name": f"uav{sysid}",
                    "seq": self._seq(rng, f"state/{sysid}"), "t_s": self._t(rng),
                    "x_m": rng.uniform(-pos, pos), "y_m": rng.uniform(-pos, pos),
                    "h_m": rng.uniform(-pos, pos) if far else rng.uniform(50, 150),
                    "vx_m_s": rng.uniform(-MAX_SPEED_M_S, MAX_SPEED_M_S) if far
                    else rng.uniform(-25, 25),
                    "vy_m_s": rng.uniform(-25, 25), "psi_rad": rng.uniform(-100, 100) if far
                    else rng.uniform(-math.pi, math.pi),
                    "phase_rad": rng.choice((None, 1.0, -100.0, 100.0)),
                    "range_m": rng.choice((None, 300.0, 0.0, MAX_POSITION_M)),
                    "lifecycle": rng.choice(("streaming", "offboard", "taken-over", "x")),
                    "fresh": rng.random() < 0.8}
        if kind == "status":
            return {"v": 1, "sysid": rng.choice((2, 3, 1)),
                    "state": rng.choice(("online", "offline")),
                    "t_s": rng.choice((None, self._t(rng)))}
        if kind == "target":
            out: dict[str, Any] = {"v": 1, "seq": self._seq(rng, "target"), "t_s": self._t(rng),
                                   "x_m": rng.uniform(-pos, pos), "y_m": rng.uniform(-pos, pos)}
            if rng.random() < 0.6:
                speed = MAX_SPEED_M_S if far else 15.0
                out["vx_m_s"] = rng.uniform(-speed, speed)
                out["vy_m_s"] = rng.uniform(-speed, speed)
            if rng.random() < 0.5:
                out["sigma_m"] = rng.choice((5.0, 1e-9, MAX_POSITION_M, 0.5))
            return out
        if kind == "cmd":
            cmd = rng.choice(("hold", "resume", "engage", "set_standoff_radius",
                              "set_orbit_sense"))
            value: Any = None
            to: Any = rng.choice(("fleet", OWN_SYSID, 2, 254))
            if cmd == "set_standoff_radius":
                value = rng.choice((50, 5000, 300.0, 49.9))
            elif cmd == "set_orbit_sense":
                value = rng.choice((1, -1, 1.0, 0))
            if value is not None and rng.random() < 0.9:
                to = "fleet"
            return {"v": 1, "fleet": FLEET if rng.random() < 0.95 else "other", "to": to,
                    "seq": self._seq(rng, "cmd"), "t_s": self._t(rng), "cmd": cmd,
                    "value": value}
        obstacles = []
        for k in range(rng.choice((0, 1, 2, 3, 5))):
            ob_kind = rng.choice(("circle", "wall", "polygon"))
            ob: dict[str, Any] = {"id": f"o{k}", "kind": ob_kind}
            if ob_kind == "circle":
                if rng.random() < 0.8:
                    ob["center_m"] = self._point(rng, pos)
                else:
                    ob["center_deg"] = [rng.uniform(-90, 90), rng.uniform(-180, 180)]
                ob["radius_m"] = rng.choice((40.0, 1e-6, 1e6, MAX_POSITION_M))
            else:
                n = rng.choice((2, 3, 4, 8)) if ob_kind == "polygon" else rng.choice((2, 3))
                pts = [self._point(rng, pos) for _ in range(n)]
                roll = rng.random()
                if roll < 0.1:
                    pts = [pts[0]] * n                              # all the same point
                elif roll < 0.2:
                    pts = [[i * 10.0, i * 10.0] for i in range(n)]  # collinear
                elif roll < 0.3:
                    pts = [*pts, pts[-1]]                           # a repeated point
                if rng.random() < 0.8:
                    ob["points_m"] = pts
                else:
                    ob["points_deg"] = [[rng.uniform(-90, 90), rng.uniform(-180, 180)]
                                        for _ in pts]
            if rng.random() < 0.3:
                ob["velocity_m_s"] = self._point(rng, MAX_SPEED_M_S)
            obstacles.append(ob)
        return {"v": 1, "fleet": FLEET, "seq": self._seq(rng, "obstacles"),
                "t_s": self._t(rng), "obstacles": obstacles}

    def _mutate_tree(self, rng: random.Random, value: Any, depth: int = 0) -> Any:
        """Replace a few leaves by hostile tokens; drop, add or repeat keys."""
        if isinstance(value, dict):
            items = list(value.items())
            out = Pairs()
            for k, v in items:
                roll = rng.random()
                if roll < 0.04:
                    continue                                   # drop the key
                if roll < 0.14:
                    out.append((k, Raw(rng.choice(HOSTILE_TOKENS))))
                else:
                    out.append((k, self._mutate_tree(rng, v, depth + 1)))
                if rng.random() < 0.01:
                    out.append((k, Raw(rng.choice(HOSTILE_TOKENS))))  # duplicate key
            if rng.random() < 0.02:
                out.append((rng.choice(("extra", "V", "v ", "")), 1))
            return out
        if isinstance(value, list) and depth < 6:
            return [self._mutate_tree(rng, v, depth + 1) if rng.random() > 0.1
                    else Raw(rng.choice(HOSTILE_TOKENS)) for v in value]
        return value

    def __call__(self, rng: random.Random) -> BusCase:
        kind = rng.choices(KINDS, KIND_WEIGHTS)[0]
        data = self.template(rng, kind)
        roll = rng.random()
        if roll < 0.03:
            payload = rng.randbytes(rng.randint(0, 200))
        elif roll < 0.04:
            payload = (b"[" * rng.choice((100, 1000, 3000, 60000)))[:65536]
        elif roll < 0.05:
            payload = _dumps(data).encode() + b" " * 70000
        else:
            tree = self._mutate_tree(rng, data) if roll < 0.75 else data
            payload = _dumps(tree).encode()
            if rng.random() < 0.15:
                payload = mutate_bytes(rng, payload, self.corpus)
        if kind in SIGNED_KINDS:
            roll = rng.random()
            if roll < 0.92:  # the operator's key, or a wrong one
                with contextlib.suppress(ValueError):  # (not an object: sent unsigned)
                    payload = sign_payload(payload, OPERATOR_KEY if roll < 0.85 else bytes(32))
        topic = self._topic(rng, kind, data)
        if len(self.corpus) < 64:
            self.corpus.append(payload)
        return BusCase(kind, topic, payload)

    def _topic(self, rng: random.Random, kind: Kind, data: dict[str, Any]) -> str:
        if kind in ("state", "status"):
            sysid = data["sysid"] if rng.random() < 0.95 else rng.choice((0, 255, 7, "07"))
            return f"{self.root}/vehicle/{sysid}/{kind}"
        return f"{self.root}/" + {"target": "target/track", "obstacles": "obstacles",
                                  "cmd": "cmd"}[kind]


# -- checks ------------------------------------------------------------------------------------

def _numbers(value: Any) -> list[float]:
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return []
    if isinstance(value, int | float):
        return [float(value)]
    if isinstance(value, dict):
        return [x for v in value.values() for x in _numbers(v)]
    if isinstance(value, list | tuple):
        return [x for v in value for x in _numbers(v)]
    return []


def check_parse(kind: Kind, payload: bytes) -> BusMessage | None:
    """parse()'s contract for one payload; the model or None (a BadMessageError)."""
    try:
        msg = parse(kind, payload)
    except BadMessageError as exc:
        assert exc.category in PARSE_CATEGORIES, exc.category
        reason = str(exc)
        assert reason and "\n" not in reason and "\r" not in reason, repr(reason)
        assert len(reason) <= 300, len(reason)
        assert reason == exc.reason
        return None
    assert type(msg) is MODELS[kind], type(msg)
    numbers = _numbers(msg.model_dump())
    assert all(math.isfinite(x) for x in numbers), f"non-finite in {msg!r}"
    again = parse(kind, msg.to_payload())
    assert again == msg, f"round trip: {msg!r} -> {again!r}"
    return msg


def bus_config(key_file: Path) -> CompanionConfig:
    return CompanionConfig.model_validate({
        "origin": {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0},
        "vehicles": [{"name": "uav1", "link": "udpin://127.0.0.1:14541", "sysid": OWN_SYSID,
                      "adapter": "px4-multicopter", "altitude_m": 100}],
        "target": {"start_m": [-400, 0], "velocity_m_s": [0, 10]},
        "bus": {"url": "mqtt://127.0.0.1:1", "fleet": FLEET, "target_from_bus": True,
                "max_neighbours": 4, "operator_key_file": str(key_file)},
    })


class BusHarness:
    """A distributed FleetService (never started: no broker) whose bus gets the payloads."""

    def __init__(self, key_dir: Path) -> None:
        key_file = key_dir / "operator.key"
        key_file.write_bytes(OPERATOR_KEY)
        key_file.chmod(0o600)
        self.service = FleetService(bus_config(key_file), dry_run=False, log_dir=None,
                                    source="fuzz")
        bus = self.service.bus
        assert bus is not None
        self.bus = bus
        self.clock = self.service.clock
        self.inputs = 0
        self.accepted = 0
        self.ticks = 0
        self.setpoints = 0
        self.published: list[VehicleState] = []
        self.recent: list[BusCase] = []
        self.last: TickResult | None = None
        tick = self.service.guidance.tick

        def capture(*args: Any, **kwargs: Any) -> TickResult:
            self.last = tick(*args, **kwargs)
            return self.last

        self.service.guidance.tick = capture  # type: ignore[method-assign]
        bus.publish_states = self._publish  # type: ignore[method-assign]

    def _publish(self, t_s: float, states: list[VehicleState | None]) -> None:
        for s in states:
            if s is not None:
                check_parse("state", s.to_payload())  # what we say, the others accept
                self.published.append(s)

    def _own_telemetry(self, rng_value: float) -> None:
        tel = self.service.sessions[0].telemetry
        now = time.monotonic()
        tel.record_position(now, lat_deg=47.3977 + 0.01 * rng_value, lon_deg=8.5456,
                            alt_amsl_m=590.0, north_m_s=10.0, east_m_s=-5.0, down_m_s=0.0,
                            boot_s=self.ticks * 0.05)
        tel.record_yaw(now, 0.3)
        tel.record_airspeed(18.0)

    def feed(self, case: BusCase) -> str:
        self.inputs += 1
        msg = check_parse(case.kind, case.payload)
        acc = self.bus.inbox.accept(case.topic, case.payload, time.monotonic(),
                                    self.clock.mission_time_s())
        if acc is not None:
            assert msg is not None, "the inbox accepted what parse refused"
            self.accepted += 1
            self.recent.append(case)
            self.bus._take(acc)
        if self.inputs % CONSUME_EVERY == 0:
            self.ticks += 1
            self._own_telemetry(math.sin(self.ticks))
            recent, self.recent = self.recent, []
            try:
                self.service._tick(self.clock.mission_time_s())
            except Exception as exc:
                shown = [(c.kind, c.payload[:300]) for c in recent]
                raise AssertionError(f"the tick failed after accepting {shown}") from exc
            result = self.last
            assert result is not None
            for sp in result.setpoints:
                if sp is not None:
                    self.setpoints += 1
                    values = (sp.east_m_s, sp.north_m_s, sp.up_m_s, sp.turn_rate_rad_s,
                              sp.heading_rad, sp.airspeed_m_s)
                    assert all(math.isfinite(v) for v in values), f"setpoint {sp}"
            if self.ticks % 50 == 0:
                json.dumps(self.bus.stats(), allow_nan=False)
        if msg is None:
            return "rejected"
        return f"accepted:{case.kind}" if acc is not None else f"parsed:{case.kind}"

    async def drain(self) -> None:
        """Run the operator-hold tasks the commands started; none may have failed."""
        tasks = list(self.service._tasks)
        results = await asyncio.gather(*tasks, return_exceptions=True)
        errors = [r for r in results if isinstance(r, BaseException)]
        assert not errors, errors[:3]
        for s in self.service.sessions:
            await s.close()


async def _fuzz(count: int, key_dir: Path) -> None:
    harness = BusHarness(key_dir)
    generate = BusGenerator(harness.bus.topics.root, harness.clock.mission_time_s)

    root = harness.bus.topics.root + "/"

    def to_bytes(case: BusCase) -> bytes:
        return f"{case.kind}\n{case.topic.removeprefix(root)}\n".encode() + case.payload

    report = run_fuzz("bus", count, fuzz_seed(), generate, harness.feed, to_bytes, ".txt")
    await harness.drain()
    assert report.inputs == count == harness.inputs
    # The fuzzer must reach the consumers, not only the parser's refusals.
    for kind in KINDS:
        assert report.outcomes[f"accepted:{kind}"] > 0, report.outcomes
    assert harness.accepted > count // 20, harness.accepted
    assert harness.setpoints > harness.ticks // 2, (harness.setpoints, harness.ticks)


async def test_fuzz_bus_payloads(tmp_path: Path) -> None:
    """Default tier: 100 000 payloads (FUZZ_INPUTS overrides) through parse and consumers."""
    await _fuzz(input_count(DEFAULT_INPUTS), tmp_path)


@pytest.mark.slow
async def test_fuzz_bus_payloads_slow(tmp_path: Path) -> None:
    await _fuzz(input_count(SLOW_INPUTS), tmp_path)


# -- the regression corpus ---------------------------------------------------------------------

CORPUS = corpus_files("bus")


@pytest.mark.parametrize("path", CORPUS, ids=[p.stem for p in CORPUS])
async def test_bus_corpus(path: Path, tmp_path: Path) -> None:
    """Each kept payload (file: kind on line 1, topic suffix on line 2, then the payload) goes
    through parse and the consumers; ``@NOW@`` in the payload becomes the local mission
    time, so that a kept message can be fresh enough to pass the inbox."""
    kind_line, topic_line, payload = path.read_bytes().split(b"\n", 2)
    kind = kind_line.decode()
    assert kind in KINDS
    harness = BusHarness(tmp_path)
    topic = f"{harness.bus.topics.root}/{topic_line.decode()}"
    for _ in range(CONSUME_EVERY):
        now = f"{harness.clock.mission_time_s():.3f}".encode()
        kept = payload.replace(b"@NOW@", now)
        if kind in SIGNED_KINDS:  # operator input: signed, as the operator's tool would
            kept = sign_payload(kept, OPERATOR_KEY)
        harness.feed(BusCase(kind, topic, kept))
    await harness.drain()
