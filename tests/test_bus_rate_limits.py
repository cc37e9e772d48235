"""The bus's per-source rate limit (issue 13, defect 7): the limiter's sources, and a flood
from one vehicle's credential that cannot starve a companion's loop (a real mosquitto)."""

from __future__ import annotations

import asyncio
import os
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from companion.bus.messages import VehicleState
from companion.bus.ratelimit import SourceLimiter
from companion.config.companion import CompanionConfig
from companion.fleet.service import FleetService
from sim.fleet.broker import Mosquitto
from tests.helpers.broker import TEST_FLEET, TOPICS, bus_client
from tests.helpers.processes import ChildProcess

# -- rate limits -------------------------------------------------------------------------------


def test_the_limiter_keys_a_vehicles_whole_subtree_as_one_source() -> None:
    limiter = SourceLimiter(TOPICS, rate_hz=10.0)
    for topic, source in [(TOPICS.state(3), "vehicle/3"), (TOPICS.status(3), "vehicle/3"),
                          (TOPICS.vehicle(3) + "/junk/1", "vehicle/3"),
                          (TOPICS.cmd(), "cmd"), (TOPICS.obstacles(), "obstacles"),
                          (TOPICS.target_track(), "target/track"),
                          (TOPICS.root + "/vehicle/0999/state", "other"),
                          (TOPICS.root + "/vehicle/255/state", "other"), ("x/y", "other")]:
        assert limiter.source_of(topic) == source, topic
    admitted = sum(limiter.admit(TOPICS.vehicle(3) + f"/junk/{i}", 0.0) for i in range(100))
    assert admitted == 10  # the burst: one second's worth
    assert limiter.admit(TOPICS.state(2), 0.0)  # another source is not affected
    assert limiter.admit(TOPICS.state(3), 0.1)  # refilled at 10 per second
    assert not limiter.admit(TOPICS.state(3), 0.1)


FLOODER = """
import json, sys, time
import paho.mqtt.client as mqtt
host, port, password, topic, epoch, seconds = sys.argv[1:7]
c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="uav3",
                protocol=mqtt.MQTTv5)
c.username_pw_set("uav3", password)
c.max_queued_messages_set(0)
c.connect(host, int(port))
c.loop_start()
print("ready", flush=True)
end = time.time() + float(seconds)
seq = 0
while time.time() < end:
    seq += 1
    t = time.time() - float(epoch)
    c.publish(topic, json.dumps({"v": 1, "sysid": 3, "name": "uav3", "seq": seq, "t_s": t,
        "x_m": 50.0, "y_m": 50.0, "h_m": 100.0, "vx_m_s": 1.0, "vy_m_s": 0.0,
        "psi_rad": 0.0, "lifecycle": "offboard", "fresh": True}), qos=0)
print("sent", seq, flush=True)
"""


async def _flooded_loop(tmp_path: Path, broker: Mosquitto, *, rate_hz: float,
                        seconds: float) -> dict[str, Any]:
    """A companion's loop (uav1, 20 Hz) for ``seconds`` while uav3's credential floods its
    state topic and uav2 publishes 10 Hz states: ticks, and uav2's states received."""
    epoch = float(int(time.time()))
    password = tmp_path / "uav1.password"
    password.write_text(broker.password("uav1") + "\n")
    config = CompanionConfig.model_validate({
        "mission": {"epoch": str(epoch)},
        "vehicles": [{"name": "uav1", "link": "udpin://127.0.0.1:14541", "sysid": 1}],
        "target": {"start_m": [-400, 0], "velocity_m_s": [0, 10]},
        "rates": {"guidance_hz": 20},
        "bus": {"url": f"mqtt://{broker.host}:{broker.port}", "fleet": TEST_FLEET,
                "username": "uav1", "password_file": str(password),
                "source_rate_hz": rate_hz}})
    service = FleetService(config, dry_run=True, log_dir=None)
    bus = service.bus
    assert bus is not None
    await bus.start()
    uav2 = bus_client(broker, "uav2", sysid=2)
    await uav2.start()
    assert await bus.client.wait_connected(5.0) and await uav2.wait_connected(5.0)
    flooder = ChildProcess([sys.executable, "-c", FLOODER, broker.host, str(broker.port),
                            broker.password("uav3"), TOPICS.state(3), repr(epoch),
                            str(seconds + 2.0)], env=dict(os.environ))
    stop = asyncio.Event()
    sent2 = 0

    async def neighbour() -> None:
        nonlocal sent2
        while not stop.is_set():
            sent2 += 1
            await uav2.publish_state(VehicleState(
                sysid=2, name="uav2", seq=sent2, t_s=service.clock.mission_time_s(),
                x_m=0.0, y_m=300.0, h_m=100.0, vx_m_s=10.0, vy_m_s=0.0, psi_rad=0.0,
                lifecycle="offboard", fresh=True))
            await asyncio.sleep(0.1)

    try:
        assert flooder.wait_for_line("ready", 20.0) == "ready"
        await asyncio.sleep(1.0)  # the flood is on
        task = asyncio.create_task(neighbour())
        ticks0 = service.stats.ticks
        loop = asyncio.create_task(service._loop(stop))
        await asyncio.sleep(seconds)
        stop.set()
        await loop
        await task
        ticks = service.stats.ticks - ticks0
    finally:
        stop.set()
        flooder.stop()
        await uav2.close()
        await bus.close()
        for s in service.sessions:
            await s.close()
    got2 = next((n.messages for n in bus.neighbours.slots if n.sysid == 2), 0)
    return {"ticks": ticks, "expected": seconds * 20.0, "sent2": sent2, "got2": got2,
            "flood_taken": next((n.messages for n in bus.neighbours.slots if n.sysid == 3), 0),
            "rate_limited": bus.client.stats.rate_limited, "overflow":
            bus.client.stats.queue_overflow, "overruns": service.stats.overruns}


@pytest.mark.process
async def test_a_state_flood_from_one_credential_does_not_starve_the_loop(
        tmp_path: Path, mosquitto: Mosquitto) -> None:
    """uav3's credential publishes its state topic as fast as it can: uav1's companion keeps
    ticking at >= 90 % of 20 Hz and still hears uav2's every 10 Hz state (>= 90 %), because
    the flood is cut to 50 messages per second at arrival."""
    seen = await _flooded_loop(tmp_path, mosquitto, rate_hz=50.0, seconds=5.0)
    assert seen["ticks"] >= 0.9 * seen["expected"], seen
    assert seen["got2"] >= 0.9 * seen["sent2"], seen
    assert seen["rate_limited"] > 0, seen
