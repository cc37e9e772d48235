"""Stub personalities over real UDP: each autopilot's parameters as it ships them (PX4 byte-wise,
ArduPilot C-cast encoding; ArduPlane's parameter names by firmware release) and ArduPilot's
default stream rates.

Time scale 5 keeps them short; every wait is for a condition with a generous timeout.
"""

from __future__ import annotations

import asyncio

import pytest

from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import MavCmd, MavParamType
from companion.mavlink.params import (
    CAP_PARAM_ENCODE_BYTEWISE,
    CAP_PARAM_ENCODE_C_CAST,
    CAP_PARAM_FLOAT,
    ParamEncoding,
    decode_param_value,
    encode_param_value,
    param_encoding_for,
)
from tests.helpers.mav_client import MavClient
from tests.helpers.personalities import ARDUPILOT, LIGHT, K, R, read_param
from tests.helpers.stub import StubFactory, connect

pytestmark = pytest.mark.process


async def set_param(client: MavClient, sysid: int, name: str, wire: float,
                    ptype: MavParamType) -> MAVLinkMessage:
    waiter = client.expect("PARAM_VALUE", lambda m: m.param_id == name, 5.0)
    await asyncio.sleep(0)
    client.send(mavlink2.MAVLink_param_set_message(sysid, 1, name.encode(), wire, int(ptype)))
    return await waiter


async def capabilities(client: MavClient, sysid: int) -> int:
    waiter = client.expect("AUTOPILOT_VERSION")
    assert (await client.command(sysid, MavCmd.REQUEST_MESSAGE, 148)).result == R.ACCEPTED
    return int((await waiter).capabilities)


@pytest.mark.parametrize(("autopilot", "airframe", "name", "ptype", "value", "new"), [
    ("ardupilot", "multicopter", "DISARM_DELAY", MavParamType.INT8, 10, 7),
    ("ardupilot", "fixed-wing", "AIRSPEED_MIN", MavParamType.INT16, 9, 12),
    ("px4", "multicopter", "COM_RC_IN_MODE", MavParamType.INT32, 3, 2),  # PX4 ships 3
])
async def test_integer_parameter_encoding_per_autopilot(
        stub_factory: StubFactory, client: MavClient, autopilot: str, airframe: str, name: str,
        ptype: MavParamType, value: int, new: int) -> None:
    """ArduPilot puts an INT32 in PARAM_VALUE as float(value) and reads PARAM_SET the same way
    (C-cast); PX4 puts its bytes there. AUTOPILOT_VERSION says so as each one does: PX4 with
    PARAM_ENCODE_BYTEWISE, ArduPilot 4.5 with the deprecated PARAM_FLOAT bit alone."""
    stub = stub_factory(api_remote_port=client.port, airframe=airframe,
                        extra=("--autopilot", autopilot, *LIGHT))
    await connect(client, stub)
    s = stub.sysid
    hb = client.messages["HEARTBEAT"][-1]
    caps = await capabilities(client, s)
    ardupilot = autopilot == "ardupilot"
    encoding = ParamEncoding.C_CAST if ardupilot else ParamEncoding.BYTEWISE
    if ardupilot:
        assert caps & CAP_PARAM_FLOAT
        assert not caps & (CAP_PARAM_ENCODE_BYTEWISE | CAP_PARAM_ENCODE_C_CAST)
    else:
        assert caps & CAP_PARAM_ENCODE_BYTEWISE and not caps & CAP_PARAM_ENCODE_C_CAST
    assert param_encoding_for(caps) is encoding
    assert param_encoding_for(None, int(hb.autopilot)) is encoding

    msg = await read_param(client, s, name)
    assert int(msg.param_type) == ptype  # ArduPilot: the AP_Int8 / AP_Int16 it is declared as
    if ardupilot:
        assert msg.param_value == float(value)  # the number itself, not its bytes
    else:
        assert msg.param_value != float(value) and abs(msg.param_value) < 1e-40  # bytes
    assert decode_param_value(msg.param_value, msg.param_type, encoding) == value

    # PARAM_SET in the autopilot's own encoding: accepted and echoed the same way
    echo = await set_param(client, s, name, encode_param_value(new, ptype, encoding), ptype)
    assert decode_param_value(echo.param_value, echo.param_type, encoding) == new
    if ardupilot:
        assert echo.param_value == float(new)
        # a fractional C-cast value lands on the nearest integer
        echo = await set_param(client, s, name, value + 0.2, ptype)
        assert echo.param_value == float(value)
    read_back = await read_param(client, s, name)
    assert read_back.param_value == echo.param_value
    # a float parameter travels as itself in either encoding
    real = "SIM_MC_TAU" if airframe == "multicopter" else "SIM_FW_TURN_RMAX"
    msg = await read_param(client, s, real)
    assert int(msg.param_type) == MavParamType.REAL32 and 0.0 < msg.param_value < 1.0

async def param_answered(client: MavClient, sysid: int, name: str) -> MAVLinkMessage | None:
    """PARAM_VALUE of ``name``, or None when the stub does not answer it (ArduPilot sends
    nothing for a name it lacks): a known parameter read right after it answers first."""
    got: list[MAVLinkMessage] = []
    waiter = client.expect("PARAM_VALUE", lambda m: m.param_id == name, 10.0)
    probe = client.expect("PARAM_VALUE", lambda m: m.param_id == "SIM_FW_TURN_RMAX", 5.0)
    await asyncio.sleep(0)
    client.send(mavlink2.MAVLink_param_request_read_message(sysid, 1, name.encode(), -1))
    client.send(mavlink2.MAVLink_param_request_read_message(sysid, 1, b"SIM_FW_TURN_RMAX", -1))
    await probe
    await asyncio.sleep(0.05)
    if waiter.done():
        got.append(waiter.result())
    else:
        waiter.cancel()
    return got[0] if got else None


@pytest.mark.parametrize(("firmware", "served", "absent"), [
    (None, {"AIRSPEED_MIN": 9.0, "AIRSPEED_MAX": 22.0, "AIRSPEED_CRUISE": 12.0,
            "RTL_ALTITUDE": 100.0, "MAV_SYSID": 1.0},
     ("ARSPD_FBW_MIN", "ARSPD_FBW_MAX", "TRIM_ARSPD_CM", "ALT_HOLD_RTL", "SYSID_THISMAV")),
    ("4.6.3", {"AIRSPEED_MIN": 9.0, "AIRSPEED_CRUISE": 12.0, "SYSID_THISMAV": 1.0},
     ("ARSPD_FBW_MIN", "TRIM_ARSPD_CM", "MAV_SYSID")),
    ("4.4.4", {"ARSPD_FBW_MIN": 9.0, "ARSPD_FBW_MAX": 22.0, "TRIM_ARSPD_CM": 1200.0,
               "ALT_HOLD_RTL": 10000.0, "SYSID_THISMAV": 1.0},
     ("AIRSPEED_MIN", "AIRSPEED_MAX", "AIRSPEED_CRUISE", "RTL_ALTITUDE", "MAV_SYSID")),
])
async def test_ardupilot_plane_parameter_names_by_firmware(
        stub_factory: StubFactory, client: MavClient, firmware: str | None,
        served: dict[str, float], absent: tuple[str, ...]) -> None:
    """ArduPlane 4.5 renamed the airspeed parameters (PR #26025: AIRSPEED_MIN / MAX in m/s,
    AIRSPEED_CRUISE in m/s for TRIM_ARSPD_CM in cm/s, RTL_ALTITUDE in m for ALT_HOLD_RTL in
    cm) and 4.7 SYSID_THISMAV (PR #29617: MAV_SYSID): the stub serves its release's names
    only, and a name that release lacks gets no answer, as from ArduPilot."""
    extra = (*ARDUPILOT, *(("--firmware", firmware) if firmware else ()))
    stub = stub_factory(api_remote_port=client.port, airframe="fixed-wing", extra=extra)
    await connect(client, stub)
    s = stub.sysid
    for name, value in served.items():
        msg = await param_answered(client, s, name)
        assert msg is not None, name
        assert msg.param_value == pytest.approx(value), name
    for name in absent:
        assert await param_answered(client, s, name) is None, name
    stub.stop()
    assert stub.summary()["rejected_by_reason"].get("param_unknown") == len(absent)


@pytest.mark.parametrize(("airframe", "streamed"), [
    ("multicopter", {"HEARTBEAT"}),
    ("fixed-wing", {"HEARTBEAT", "SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT",
                    "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD", "SYSTEM_TIME", "BATTERY_STATUS"}),
])
async def test_ardupilot_default_streams_as_shipped(
        stub_factory: StubFactory, client: MavClient, airframe: str, streamed: set[str]) -> None:
    """ArduCopter's stream rates default to 0 (only HEARTBEAT until a client asks), ArduPlane's
    to 1 Hz per stream group (GCS_MAVLink_Parameters.cpp); EXTENDED_SYS_STATE is in none."""
    stub = stub_factory(api_remote_port=client.port, airframe=airframe, extra=ARDUPILOT)
    await connect(client, stub)
    client.messages.clear()
    await asyncio.sleep(6.0 / K)  # 6 mission seconds
    seen = {kind for kind, msgs in client.messages.items() if msgs}
    assert seen == streamed
    if airframe == "fixed-wing":
        assert 4 <= len(client.messages["GLOBAL_POSITION_INT"]) <= 8  # 1 Hz
    await client.request_rates(stub.sysid, {"EXTENDED_SYS_STATE": 2.0})
    await client.wait_for("EXTENDED_SYS_STATE", timeout_s=5.0)
