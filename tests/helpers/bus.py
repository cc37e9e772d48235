"""Bus messages for the tests of tests/test_bus*.py: an operator key, a signed payload, a
vehicle state, one sample message of each kind and malformed state payloads."""

from __future__ import annotations

import json
from typing import Any

from companion.bus.auth import sign_payload
from companion.bus.messages import (
    MAX_PAYLOAD_BYTES,
    BusMessage,
    ObstacleList,
    OperatorCommand,
    TargetTrack,
    VehicleState,
    VehicleStatus,
)
from companion.bus.topics import Kind
from companion.config.obstacles import ObstacleConfig
from tests.helpers.broker import TEST_FLEET

KEY = bytes(range(32))
"""The operator key of the tests without a broker."""


def signed(msg: BusMessage, key: bytes = KEY) -> bytes:
    return sign_payload(msg.to_payload(), key)


def state(sysid: int = 1, seq: int = 0, t_s: float = 0.0, **kw: Any) -> VehicleState:
    fields: dict[str, Any] = {"sysid": sysid, "name": f"uav{sysid}", "seq": seq, "t_s": t_s,
                              "x_m": 100.0, "y_m": -50.5, "h_m": 120.0, "vx_m_s": 18.0,
                              "vy_m_s": -3.0, "psi_rad": 0.2, "phase_rad": 1.0,
                              "range_m": 305.0, "lifecycle": "offboard", "fresh": True}
    fields.update(kw)
    return VehicleState(**fields)


SAMPLES: dict[Kind, BusMessage] = {
    "state": state(),
    "status": VehicleStatus(sysid=1, state="online", t_s=3.5),
    "target": TargetTrack(seq=4, t_s=2.0, x_m=10.0, y_m=20.0, vx_m_s=1.0, vy_m_s=-1.0,
                          sigma_m=5.0),
    "obstacles": ObstacleList(fleet=TEST_FLEET, seq=1, t_s=0.0, obstacles=[
        ObstacleConfig(id="hill", kind="circle", center_m=(600.0, 950.0), radius_m=60.0),
        ObstacleConfig(id="ridge", kind="wall", points_m=[(250.0, 500.0), (250.0, 800.0)]),
        ObstacleConfig(id="convoy", kind="polygon", velocity_m_s=(0.0, 5.0),
                       points_m=[(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)])]),
    "cmd": OperatorCommand(fleet=TEST_FLEET, to="fleet", seq=1, t_s=0.0,
                           cmd="set_standoff_radius", value=350.0),
}


def _state_payload(**override: Any) -> bytes:
    data = json.loads(state().to_payload())
    data.update(override)
    return json.dumps(data).encode()


MALFORMED: list[tuple[str, bytes, str, str]] = [
    ("bad json", b'{"v":1,"sysid":1', "bad json", "Invalid JSON"),
    ("not utf-8", b"\xff\xfe\x00", "bad json", "Invalid JSON"),
    ("not an object", b"[1, 2]", "schema", "not a JSON object"),
    ("string for a number", _state_payload(x_m="100"), "schema", "x_m"),
    ("float for an integer", _state_payload(seq=1.5), "schema", "seq"),
    ("number for a bool", _state_payload(fresh=1), "schema", "fresh"),
    ("unknown key", _state_payload(extra=1), "schema", "extra"),
    ("missing key", json.dumps({"v": 1, "sysid": 1}).encode(), "schema", "name"),
    ("sysid 0", _state_payload(sysid=0), "schema", "sysid"),
    ("NaN", _state_payload(y_m=float("nan")), "non-finite", "y_m"),
    ("Infinity", _state_payload(vx_m_s=float("inf")), "non-finite", "vx_m_s"),
    ("1e999", _state_payload(h_m=1).replace(b'"h_m": 1', b'"h_m": 1e999'), "non-finite",
     "h_m"),
    ("oversize", b'{"v":1,' + b" " * MAX_PAYLOAD_BYTES + b"}", "oversize", "exceeds 4096"),
    ("version 2", _state_payload(v=2), "version", "schema version"),
    ("version true", _state_payload(v=True), "version", "schema version"),
    ("version 1.0", _state_payload(v=1.0), "version", "schema version"),
    ("no version", json.dumps({k: v for k, v in json.loads(state().to_payload()).items()
                               if k != "v"}).encode(), "version", "missing schema version"),
]
"""Malformed state payloads: (id, payload, drop category, a word of the reason)."""
