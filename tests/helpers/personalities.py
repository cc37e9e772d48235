"""What tests/test_stub_personalities.py and tests/test_stub_personality_params.py share: the
stub's command lines at time scale 5 and a parameter read."""

from __future__ import annotations

import asyncio

from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import MavResult
from tests.helpers.mav_client import MavClient

R = MavResult
K = 5.0  # time scale
LIGHT = ("--time-scale", str(K), "--rate", "LOCAL_POSITION_NED=10", "--rate", "ATTITUDE=5",
         "--rate", "GLOBAL_POSITION_INT=2", "--rate", "POSITION_TARGET_LOCAL_NED=0")
ARDUPILOT = ("--autopilot", "ardupilot", "--time-scale", str(K))
"""An ArduPilot stub with its firmware's default streams: the test requests what it reads."""


async def read_param(client: MavClient, sysid: int, name: str) -> MAVLinkMessage:
    waiter = client.expect("PARAM_VALUE", lambda m: m.param_id == name, 5.0)
    await asyncio.sleep(0)
    client.send(mavlink2.MAVLink_param_request_read_message(sysid, 1, name.encode(), -1))
    return await waiter
