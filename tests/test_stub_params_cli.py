"""Stub parameters without a link: ``--param`` errors of the real ``python -m sim.stub`` process,
the C-cast encoding (ArduPilot) beside the byte-wise one (PX4), and the ArduCopter limits'
mapping onto the vehicle core."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import pytest

from companion.mavlink.enums import MavAutopilot, MavParamType
from companion.mavlink.params import (
    CAP_PARAM_ENCODE_BYTEWISE,
    CAP_PARAM_ENCODE_C_CAST,
    CAP_PARAM_FLOAT,
    ParamEncoding,
    decode_param_value,
    encode_param_value,
    param_encoding_for,
)
from sim.fleet.ports import free_udp_port
from sim.stub.ardupilot import ArduPilotPersonality
from sim.stub.params import ParamStore
from tests.helpers.processes import REPO_ROOT, python_module
from tests.helpers.stub import start_stub

C = ParamEncoding.C_CAST
I32, U8, I16, F32 = (MavParamType.INT32, MavParamType.UINT8, MavParamType.INT16,
                     MavParamType.REAL32)


def run_stub(*args: str) -> subprocess.CompletedProcess[str]:
    argv = python_module("sim.stub", "--no-gcs", "--api-bind", "127.0.0.1:0",
                         "--api-remote", "127.0.0.1:9", *args)
    return subprocess.run(argv, cwd=REPO_ROOT, capture_output=True, text=True, timeout=30,
                          check=False)


@pytest.mark.process
@pytest.mark.parametrize(("args", "words"), [
    (("--autopilot", "ardupilot", "--airframe", "multicopter", "--param", "BOGUS=1"),
     ("--param BOGUS=1", "unknown parameter", "ardupilot multicopter")),
    (("--autopilot", "ardupilot", "--airframe", "multicopter", "--param", "WPNAV_SPED=900"),
     ("WPNAV_SPED", "unknown parameter", "did you mean WPNAV_SPEED?")),
    (("--autopilot", "ardupilot", "--airframe", "multicopter", "--param", "WPNAV_SPEED=5000"),
     ("WPNAV_SPEED=5000", "out of range", "ardupilot multicopter", "20..2000", "cm/s")),
    (("--autopilot", "ardupilot", "--airframe", "fixed-wing", "--param", "GUID_TIMEOUT=2"),
     ("GUID_TIMEOUT", "unknown parameter", "ardupilot fixed-wing")),   # a Copter parameter
    (("--autopilot", "px4", "--param", "WPNAV_SPEED=500"),
     ("WPNAV_SPEED", "unknown parameter", "px4 multicopter")),         # an ArduPilot one
    (("--autopilot", "px4", "--param", "MPC_XY_VEL_MAX=0.01"),
     ("MPC_XY_VEL_MAX=0.01", "out of range", "0.1..50")),
])
@pytest.mark.parametrize("count", [1, 3])
def test_bad_param_override_is_one_line_and_exit_2(args: tuple[str, ...],
                                                    words: tuple[str, ...], count: int) -> None:
    """A single stub and a host of 3 (``--count 3``) refuse it alike."""
    done = run_stub(*args, "--count", str(count))
    assert done.returncode == 2, done
    assert done.stdout == ""  # no READY line
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("sim stub: --param ")
    assert "Traceback" not in done.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])


@pytest.mark.process
@pytest.mark.parametrize("host_count", [0, 3])
def test_good_param_override_still_starts(tmp_path: Path, host_count: int) -> None:
    """The check is not stricter than the table: values on the range's edges start the stub
    (and every vehicle of a host)."""
    stub = start_stub(api_remote_port=free_udp_port(), log_dir=tmp_path / "stub",
                      extra=("--autopilot", "ardupilot", "--param", "WPNAV_SPEED=2000",
                             "--param", "SIM_MC_VEL_MAX=50", "--param", "ATC_RATE_Y_MAX=0"),
                      host_count=host_count)
    try:
        assert stub.sysid == 1
    finally:
        assert stub.stop() == 0
    assert stub.child.stderr_text == ""


def test_c_cast_encoding_beside_bytewise() -> None:
    assert encode_param_value(9, I32, C) == 9.0
    assert encode_param_value(-300, I16, C) == -300.0
    assert encode_param_value(200, U8, C) == 200.0
    assert encode_param_value(0.1, F32, C) == 0.1  # REAL32 is the same in both
    assert encode_param_value(2**24 + 1, I32, C) == float(2**24)  # float32 on the wire
    assert decode_param_value(9.0, I32, C) == 9
    assert decode_param_value(9.4, I32, C) == 9
    assert decode_param_value(-2.6, I32, C) == -3
    assert decode_param_value(0.25, F32, C) == 0.25
    # the default is still byte-wise, and the two differ for integers only
    assert encode_param_value(9, I32) == encode_param_value(9, I32, ParamEncoding.BYTEWISE)
    assert decode_param_value(encode_param_value(9, I32), I32) == 9
    assert encode_param_value(9, I32) != 9.0
    assert decode_param_value(9.0, I32) != 9  # a C-cast value read byte-wise: garbage
    for bad in (math.nan, math.inf, 256.0, -1.0):
        with pytest.raises(ValueError):
            decode_param_value(bad, U8, C)
    with pytest.raises(ValueError):
        encode_param_value(2**31, I32, C)
    with pytest.raises(ValueError):
        decode_param_value(1.0, 77, C)


def test_param_encoding_for() -> None:
    px4_caps = CAP_PARAM_FLOAT | CAP_PARAM_ENCODE_BYTEWISE
    assert param_encoding_for(px4_caps) is ParamEncoding.BYTEWISE
    assert param_encoding_for(CAP_PARAM_FLOAT) is C  # ArduPilot 4.5
    assert param_encoding_for(CAP_PARAM_ENCODE_C_CAST) is C
    assert param_encoding_for(px4_caps, MavAutopilot.ARDUPILOTMEGA) is ParamEncoding.BYTEWISE
    assert param_encoding_for(0, MavAutopilot.ARDUPILOTMEGA) is C
    assert param_encoding_for(None, MavAutopilot.PX4) is ParamEncoding.BYTEWISE
    assert param_encoding_for() is ParamEncoding.BYTEWISE


def test_ardupilot_copter_limits_map_onto_the_core() -> None:
    """SIM_MC_VEL_MAX is the core's horizontal speed cap (default 15 m/s, as before); the yaw
    rate is ATC_SLEW_YAW (cdeg/s, default 60 deg/s) unless ATC_RATE_Y_MAX (deg/s, 0 = off)
    is set and lower; WPNAV_SPEED (cm/s) stays the cruise speed of position demands."""
    ap = ArduPilotPersonality("multicopter")
    store = ParamStore(ap.param_specs("multicopter", 1), ap.param_encoding)
    view = ap.vehicle_params(store)
    assert view.get("MPC_XY_VEL_MAX") == 15.0
    assert view.get("MPC_YAWRAUTO_MAX") == pytest.approx(60.0)
    assert view.get("MPC_XY_CRUISE") == pytest.approx(10.0)  # AC_WPNav WPNAV_WP_SPEED 1000
    store.apply_overrides({"SIM_MC_VEL_MAX": 20.0, "ATC_RATE_Y_MAX": 90.0,
                           "WPNAV_SPEED": 2000.0}, "test")
    assert view.get("MPC_XY_VEL_MAX") == 20.0
    assert view.get("MPC_YAWRAUTO_MAX") == pytest.approx(60.0)  # 90 > the slew limit
    assert view.get("MPC_XY_CRUISE") == pytest.approx(20.0)
    store.apply_overrides({"ATC_RATE_Y_MAX": 30.0, "ATC_SLEW_YAW": 18000.0}, "test")
    assert view.get("MPC_YAWRAUTO_MAX") == pytest.approx(30.0)
    store.apply_overrides({"ATC_RATE_Y_MAX": 0.0}, "test")
    assert view.get("MPC_YAWRAUTO_MAX") == pytest.approx(180.0)
    assert store.encoding is C and ap.param_encoding is C
