"""The bus does not trust its broker's ACL for everything (issue 13, defect 7).

Operator input (cmd, obstacles) is signed with the operator key and checked before use;
commands are addressed to a vehicle or the fleet; a bus obstacle set is merged with the
configured obstacles and stamped with a sequence and a time; ``resume`` over the bus never
lifts ``offboard.resume: never``; and a read-only credential cannot take a companion's
client id (a flood from one vehicle's credential: tests/test_bus_rate_limits.py). The service
tests run a FleetService that is never started (no vehicles, no broker) whose bus gets the
payloads; the broker tests run a real mosquitto.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from companion.bus.auth import OperatorKeyError, read_operator_key, sign_payload, split_signed
from companion.bus.messages import ObstacleList, OperatorCommand
from companion.config.companion import CompanionConfig
from companion.config.obstacles import ObstacleConfig
from companion.exit_codes import ExitCode
from companion.fleet.daemon import run_daemon
from companion.fleet.service import FleetService
from companion.vehicle.lifecycle import OffboardLifecycle, Phase
from sim.fleet.broker import Mosquitto
from tests.helpers.broker import TEST_FLEET, TOPICS, bus_client
from tests.helpers.processes import ChildProcess

KEY = bytes(range(7, 39))


def _key_file(folder: Path, key: bytes = KEY) -> Path:
    path = folder / "operator.key"
    path.write_text(key.hex() + "\n", encoding="ascii")
    path.chmod(0o600)
    return path


def _config(folder: Path, *, key: bool = True, resume: str = "never",
            bus: dict[str, Any] | None = None) -> CompanionConfig:
    return CompanionConfig.model_validate({
        "mission": {"epoch": "now"},
        "vehicles": [{"name": "uav1", "link": "udpin://127.0.0.1:14541", "sysid": 1},
                     {"name": "uav2", "link": "udpin://127.0.0.1:14542", "sysid": 2}],
        "target": {"start_m": [-400, 0], "velocity_m_s": [0, 10]},
        "obstacles": [{"id": "hill", "kind": "circle", "center_m": [600, 950],
                       "radius_m": 60}],
        "offboard": {"resume": resume},
        "bus": {"url": "mqtt://127.0.0.1:1", "fleet": TEST_FLEET,
                **({"operator_key_file": str(_key_file(folder))} if key else {}),
                **(bus or {})}})


class Harness:
    """A FleetService (never started) and what its bus said."""

    def __init__(self, folder: Path, **kwargs: Any) -> None:
        self.service = FleetService(_config(folder, **kwargs), dry_run=True, log_dir=None)
        bus = self.service.bus
        assert bus is not None
        self.bus = bus
        self.events: list[tuple[str, dict[str, Any]]] = []
        bus.on_event = lambda text, fields: self.events.append((text, fields))
        self.service._on_bus_event = bus.on_event  # type: ignore[method-assign]
        self.seq = 0

    def now(self) -> float:
        return self.service.clock.mission_time_s()

    def cmd(self, cmd: str, to: int | str, **kw: Any) -> OperatorCommand:
        self.seq += 1
        fields: dict[str, Any] = {"fleet": TEST_FLEET, "to": to, "seq": self.seq,
                                  "t_s": self.now(), "cmd": cmd, **kw}
        return OperatorCommand(**fields)

    def feed(self, topic: str, payload: bytes) -> bool:
        acc = self.bus.inbox.accept(topic, payload, time.monotonic(), self.now())
        if acc is not None:
            self.bus._take(acc)
        self.service._apply_bus(self.bus)
        return acc is not None

    async def settle(self) -> None:
        await asyncio.gather(*self.service._tasks)

    def phases(self) -> dict[str, Phase]:
        return {s.name: s.lifecycle.phase for s in self.service.sessions}

    def commanding(self) -> None:
        for s in self.service.sessions:
            s.lifecycle.phase = Phase.OFFBOARD

    def drops(self) -> list[str]:
        return [f["category"] for text, f in self.events if text == "bus message dropped"]


def signed(msg: OperatorCommand | ObstacleList, key: bytes = KEY) -> bytes:
    return sign_payload(msg.to_payload(), key)


# -- the MAC -----------------------------------------------------------------------------------


def test_the_signed_payload_format_is_the_body_plus_a_last_mac_member() -> None:
    body = b'{"v":1,"a":2}'
    wire = sign_payload(body, KEY)
    assert wire.startswith(b'{"v":1,"a":2,"mac":"') and wire.endswith(b'"}')
    assert split_signed(wire) == (body, json.loads(wire)["mac"])
    assert split_signed(body) is None
    with pytest.raises(ValueError, match="non-empty JSON object"):
        sign_payload(b"{}", KEY)


def test_operator_key_files_are_checked_like_signing_keys(tmp_path: Path) -> None:
    assert read_operator_key(_key_file(tmp_path)) == KEY
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    raw.chmod(0o600)
    assert read_operator_key(raw) == KEY
    (tmp_path / "open").mkdir()
    open_key = _key_file(tmp_path / "open")
    open_key.chmod(0o644)
    with pytest.raises(OperatorKeyError, match="chmod 600") as info:
        read_operator_key(open_key)
    assert KEY.hex() not in str(info.value)
    with pytest.raises(OperatorKeyError, match="cannot read it"):
        read_operator_key(tmp_path / "missing.key")
    short = tmp_path / "short.key"
    short.write_text("abcd\n")
    short.chmod(0o600)
    with pytest.raises(OperatorKeyError, match="expected 32 raw bytes or 64 hex"):
        read_operator_key(short)


def test_an_unreadable_operator_key_file_is_a_config_error_exit_2(tmp_path: Path) -> None:
    config = _config(tmp_path, bus={"operator_key_file": str(tmp_path / "none.key")})
    assert run_daemon(config, source="test.yaml", dry_run=True, log_dir=None) == ExitCode.USAGE


async def test_operator_commands_must_carry_the_operator_keys_mac(tmp_path: Path) -> None:
    """Unsigned, forged (another key), altered after signing, replayed, older, stale, future
    and another fleet's commands are refused before use, each counted and logged; a valid
    one is applied."""
    h = Harness(tmp_path)
    h.commanding()
    topic = TOPICS.cmd()
    hold = h.cmd("hold", "fleet")
    assert not h.feed(topic, hold.to_payload())                        # unsigned
    assert not h.feed(topic, signed(hold, bytes(32)))                  # forged: another key
    altered = signed(hold).replace(b'"to":"fleet"', b'"to":2      ')
    assert not h.feed(topic, altered)                                  # altered after signing
    other = hold.model_copy(update={"fleet": "other"})
    assert not h.feed(topic, signed(other))                            # another fleet's
    stale = h.cmd("hold", "fleet", t_s=h.now() - 11.0)
    assert not h.feed(topic, signed(stale))                            # older than 10 s
    future = h.cmd("hold", "fleet", t_s=h.now() + 11.0)
    assert not h.feed(topic, signed(future))                           # 11 s ahead
    await h.settle()
    assert set(h.phases().values()) == {Phase.OFFBOARD}, "nothing refused may act"
    assert h.drops() == ["unsigned", "bad mac", "wrong fleet", "stale", "future"]
    assert h.bus.inbox.drops[("cmd", "bad mac")] == 2
    # the forged ones did not advance the sequence: the operator's next one is taken
    valid = h.cmd("hold", "fleet")
    assert h.feed(topic, signed(valid))
    await h.settle()
    assert set(h.phases().values()) == {Phase.OPERATOR_HOLD}
    assert not h.feed(topic, signed(valid))                            # replayed
    assert not h.feed(topic, signed(hold))                             # an older seq
    assert h.drops()[-2:] == ["duplicate", "out-of-order"]
    assert [f["cmd"] for text, f in h.events if text == "operator command"] == ["hold"]


async def test_without_an_operator_key_operator_input_is_refused(tmp_path: Path) -> None:
    h = Harness(tmp_path, key=False)
    h.commanding()
    await h.bus.client.close()  # (never connects: the start only says it once)
    assert not h.bus.operator_key
    assert not h.feed(TOPICS.cmd(), signed(h.cmd("hold", "fleet")))
    obstacles = ObstacleList(fleet=TEST_FLEET, seq=1, t_s=h.now(), obstacles=[])
    assert not h.feed(TOPICS.obstacles(), signed(obstacles))
    assert h.drops() == ["no operator key", "no operator key"]
    assert set(h.phases().values()) == {Phase.OFFBOARD}


async def test_refusals_of_operator_input_are_logged_rate_limited(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    hold = h.cmd("hold", "fleet")
    for _ in range(50):
        h.feed(TOPICS.cmd(), hold.to_payload())
    assert h.drops() == ["unsigned"] and h.bus.inbox.drops[("cmd", "unsigned")] == 50


# -- addressing --------------------------------------------------------------------------------


async def test_a_command_for_one_vehicle_leaves_the_others_alone(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    h.commanding()
    assert h.feed(TOPICS.cmd(), signed(h.cmd("hold", 2)))
    await h.settle()
    assert h.phases() == {"uav1": Phase.OFFBOARD, "uav2": Phase.OPERATOR_HOLD}
    assert h.feed(TOPICS.cmd(), signed(h.cmd("hold", 7)))  # another companion's vehicle
    await h.settle()
    assert h.phases() == {"uav1": Phase.OFFBOARD, "uav2": Phase.OPERATOR_HOLD}
    assert h.feed(TOPICS.cmd(), signed(h.cmd("resume", 2)))
    assert h.phases() == {"uav1": Phase.OFFBOARD, "uav2": Phase.READY}
    assert h.feed(TOPICS.cmd(), signed(h.cmd("hold", "fleet")))
    await h.settle()
    assert set(h.phases().values()) == {Phase.OPERATOR_HOLD}
    applied = [(f["cmd"], f["to"]) for text, f in h.events if text == "operator command"]
    assert applied == [("hold", 2), ("resume", 2), ("hold", "fleet")]
    # engage is addressed like the others (its effect is the lifecycle's)
    assert h.feed(TOPICS.cmd(), signed(h.cmd("engage", 1)))


async def test_a_command_without_an_address_is_refused_with_a_reason(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    h.commanding()
    body = json.dumps({"v": 1, "fleet": TEST_FLEET, "seq": 1, "t_s": h.now(),
                       "cmd": "hold"}).encode()
    assert not h.feed(TOPICS.cmd(), sign_payload(body, KEY))
    await h.settle()
    assert set(h.phases().values()) == {Phase.OFFBOARD}
    (_text, fields), = [(t, f) for t, f in h.events if t == "bus message dropped"]
    assert fields["category"] == "schema" and "to" in fields["reason"]
    assert "\n" not in fields["reason"]
    radius = json.dumps({"v": 1, "fleet": TEST_FLEET, "to": 1, "seq": 2, "t_s": h.now(),
                         "cmd": "set_standoff_radius", "value": 400}).encode()
    assert not h.feed(TOPICS.cmd(), sign_payload(radius, KEY))  # a fleet-wide parameter


async def test_a_bus_engage_engages_a_waiting_vehicle_but_lifts_no_takeover(
        tmp_path: Path) -> None:
    """A vehicle with no valid restart record waits for an operator: the bus's signed, addressed
    engage lets the companion take it; a takeover is not the bus's to lift."""
    h = Harness(tmp_path)
    uav1, uav2 = h.service.sessions
    uav1.lifecycle.engaged = False
    uav2.lifecycle.engaged = False
    uav2.lifecycle.phase = Phase.TAKEN_OVER
    events: list[tuple[str, str]] = []
    h.service._on_event = lambda s, text, fields: events.append((s.name, text))  # type: ignore[method-assign]
    assert h.feed(TOPICS.cmd(), signed(h.cmd("engage", "fleet")))
    assert uav1.lifecycle.engaged and events == [("uav1", "engaged by an operator")]
    assert not uav2.lifecycle.engaged and uav2.lifecycle.phase == Phase.TAKEN_OVER
    # unsigned: refused before use
    uav1.lifecycle.engaged = False
    assert not h.feed(TOPICS.cmd(), h.cmd("engage", 1).to_payload())
    assert not uav1.lifecycle.engaged


# -- resume never ------------------------------------------------------------------------------


def test_bus_resume_lifts_an_operator_hold_but_never_resume_never() -> None:
    never = OffboardLifecycle(resume_after_own_loss=False)
    never.phase = Phase.HELD  # held after its own loss, under resume: never
    assert never.operator_resume() is None and never.phase == Phase.HELD
    never.phase = Phase.OPERATOR_HOLD
    assert never.operator_resume() == "operator resume" and never.phase == Phase.READY
    after = OffboardLifecycle(resume_after_own_loss=True)
    after.phase = Phase.HELD
    assert after.operator_resume() == "operator resume" and after.phase == Phase.READY
    taken = OffboardLifecycle(resume_after_own_loss=True)
    taken.phase = Phase.TAKEN_OVER
    assert taken.operator_resume() is None and taken.phase == Phase.TAKEN_OVER


async def test_bus_resume_does_not_lift_held_in_the_service(tmp_path: Path) -> None:
    h = Harness(tmp_path, resume="never")
    uav1, uav2 = h.service.sessions
    uav1.lifecycle.phase = Phase.HELD
    uav2.lifecycle.phase = Phase.OPERATOR_HOLD
    events: list[tuple[str, str]] = []
    h.service._on_event = lambda s, text, fields: events.append((s.name, text))  # type: ignore[method-assign]
    assert h.feed(TOPICS.cmd(), signed(h.cmd("resume", "fleet")))
    assert h.phases() == {"uav1": Phase.HELD, "uav2": Phase.READY}
    assert ("uav1", "operator resume refused: offboard.resume is never") in events


# -- obstacles ---------------------------------------------------------------------------------


def _obstacles(h: Harness, seq: int, *ids: str, t_s: float | None = None) -> ObstacleList:
    return ObstacleList(fleet=TEST_FLEET, seq=seq, t_s=h.now() if t_s is None else t_s,
                        obstacles=[ObstacleConfig(id=i, kind="circle",
                                                  center_m=(100.0 * k, 0.0), radius_m=30.0)
                                   for k, i in enumerate(ids)])


def test_bus_obstacles_are_added_to_the_configured_ones(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    topic = TOPICS.obstacles()
    assert h.service.obstacles.count == 1
    assert h.feed(topic, signed(_obstacles(h, 1, "convoy", "tower")))
    assert h.service.obstacles.count == 3 and h.service.guidance.obstacles.count == 3
    # an empty set removes the bus's, never the configured hill
    assert h.feed(topic, signed(_obstacles(h, 2)))
    assert h.service.obstacles.count == 1
    # a set that would replace the configured hill is refused as a whole
    assert h.feed(topic, signed(_obstacles(h, 3, "hill", "tower")))
    assert h.service.obstacles.count == 1
    refused = [f for text, f in h.events if text == "obstacles refused"]
    assert len(refused) == 1 and "hill" in refused[0]["problem"]


def test_stale_replayed_and_unstamped_obstacle_sets_are_refused(tmp_path: Path) -> None:
    h = Harness(tmp_path, bus={"obstacles_max_age_s": 600.0})
    topic = TOPICS.obstacles()
    assert not h.feed(topic, signed(_obstacles(h, 1, "old", t_s=h.now() - 601.0)))
    current = signed(_obstacles(h, 5, "a"))
    assert h.feed(topic, current)
    assert h.service.obstacles.count == 2
    assert not h.feed(topic, current)                                 # replayed
    assert not h.feed(topic, signed(_obstacles(h, 4, "b", t_s=h.now() - 1.0)))  # older seq
    unstamped = json.dumps({"v": 1, "fleet": TEST_FLEET, "obstacles": []}).encode()
    assert not h.feed(topic, sign_payload(unstamped, KEY))           # no time, no sequence
    assert not h.feed(topic, b'{"v":1,"obstacles":[]}')               # the old retained form
    assert h.drops() == ["stale", "duplicate", "out-of-order", "schema", "unsigned"]
    assert h.service.obstacles.count == 2

# -- client ids --------------------------------------------------------------------------------


@pytest.mark.process
async def test_a_read_only_credential_cannot_kick_a_companion_off(tmp_path: Path,
                                                                  mosquitto: Mosquitto) -> None:
    """The broker makes every client id its username (use_username_as_clientid), and the
    companion's id is its username: ``monitor`` connecting with the companion's id gets its own
    and the companion stays connected."""
    password = tmp_path / "uav1.password"
    password.write_text(mosquitto.password("uav1") + "\n")
    config = _config(tmp_path, bus={"url": f"mqtt://{mosquitto.host}:{mosquitto.port}",
                                    "username": "uav1", "password_file": str(password)})
    service = FleetService(config, dry_run=True, log_dir=None)
    bus = service.bus
    assert bus is not None
    assert bus.client.client_id == "uav1"
    await bus.start()
    try:
        assert await bus.client.wait_connected(5.0)
        intruder = bus_client(mosquitto, "monitor", client_id=bus.client.client_id)
        await intruder.start()
        assert await intruder.wait_connected(5.0)
        await asyncio.sleep(1.0)
        assert bus.client.connected and bus.client.stats.disconnects == 0, \
            bus.client.stats.as_dict()
        assert intruder.connected and intruder.stats.disconnects == 0
        await intruder.close()
        # (a listener setting: given too early it would open a default listener on 1883)
        assert "port 1883" not in mosquitto.log_text()
    finally:
        await bus.close()
        for s in service.sessions:
            await s.close()


# -- the operator's tool -----------------------------------------------------------------------


@pytest.mark.process
async def test_sim_operator_signs_and_addresses_what_it_sends(tmp_path: Path,
                                                              mosquitto: Mosquitto) -> None:
    """`sim operator` publishes a signed, addressed command and a stamped obstacle set that a
    companion's inbox (with the operator key) accepts; without --to it refuses to run."""
    from companion.bus.inbox import Inbox  # noqa: PLC0415

    epoch = time.time()
    listener = bus_client(mosquitto, "monitor", subscriptions=[TOPICS.cmd(),
                                                                TOPICS.obstacles()])
    await listener.start()
    assert await listener.wait_connected(5.0)
    obstacles = tmp_path / "obstacles.yaml"
    obstacles.write_text("- {id: tower, kind: circle, center_m: [10, 20], radius_m: 30}\n")
    common = ["--broker", f"mqtt://{mosquitto.host}:{mosquitto.port}", "--fleet", TEST_FLEET,
              "--password-file", str(mosquitto.credentials_path),
              "--key-file", str(mosquitto.operator_key_path), f"--epoch={epoch!r}"]

    def sim(*argv: str) -> tuple[int, str]:
        child = ChildProcess([sys.executable, "-m", "sim.cli", "operator", *argv])
        child.proc.wait(timeout=30.0)
        return child.stop(), child.stderr_text

    try:
        assert (await asyncio.to_thread(sim, "cmd", "hold", "--to", "2", *common))[0] == 0
        assert (await asyncio.to_thread(sim, "obstacles", str(obstacles), *common))[0] == 0
        rc, err = await asyncio.to_thread(sim, "cmd", "hold", *common)
        assert rc == 2 and "--to" in err
        inbox = Inbox(TOPICS, operator_key=mosquitto.operator_key)
        got: list[Any] = []
        async with asyncio.timeout(5.0):
            async for raw in listener.messages():
                acc = inbox.accept(raw.topic, raw.payload, raw.arrival_s, time.time() - epoch)
                assert acc is not None, inbox.stats()
                got.append(acc.message)
                if len(got) == 2:
                    break
    finally:
        await listener.close()
    cmd, obs = got
    assert isinstance(cmd, OperatorCommand) and (cmd.cmd, cmd.to) == ("hold", 2)
    assert isinstance(obs, ObstacleList) and [o.id for o in obs.obstacles] == ["tower"]
