"""Configuration of one stub process, and the parsers of its command-line values.

Ports follow PX4 SITL (architecture: Processes and ports): instance i has sysid i + 1, the API
link binds 127.0.0.1:14580+i and sends to 127.0.0.1:14540+i, the GCS link binds 18570+i and
sends to 127.0.0.1:14550. Rates and durations are mission time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from companion.config.geo import GeoOrigin
from sim.net import LOOPBACK
from sim.stub.telemetry import STREAM_NAMES

Address = tuple[str, int]

API_BIND_BASE = 14580
API_REMOTE_BASE = 14540
GCS_BIND_BASE = 18570
GCS_REMOTE_PORT = 14550
AIRFRAMES = ("unicycle", "multicopter", "fixed-wing")
JSBSIM = "jsbsim"
"""``--airframe jsbsim`` (sim stub and sim fleet): a fixed-wing flown by a JSBSim aircraft."""
CLI_AIRFRAMES = (*AIRFRAMES, JSBSIM)
"""``--airframe`` choices: ``jsbsim`` is a fixed-wing whose dynamics is a JSBSim aircraft
(``StubConfig.dynamics``), flown through the autopilot's fixed-wing command paths."""
DEFAULT_ORIGIN = GeoOrigin.model_validate({})
"""PX4 SITL's default home (GeoOrigin's defaults)."""
AUTOPILOTS = ("px4", "ardupilot")
ARDUPILOT_AIRFRAMES = ("multicopter", "fixed-wing")
"""Airframes of the ArduPilot personality (Copter, Plane)."""


@dataclass(frozen=True)
class StartState:
    """Start pose in the fleet frame (ENU metres, heading from east CCW)."""

    x_m: float = 0.0
    y_m: float = 0.0
    h_m: float = 0.0
    psi_rad: float = 0.0


@dataclass(frozen=True)
class StubConfig:
    instance: int = 0
    sysid: int = 1
    compid: int = 1
    autopilot: str = "px4"
    airframe: str = "multicopter"
    dynamics: str = "kinematic"
    """``kinematic`` (the airframe's model in sim.stub.airframes) or ``jsbsim`` (fixed-wing only:
    sim.stub.jsbsim_airframe)."""
    fdm_model: str = "J3Cub"
    """The JSBSim aircraft (``--model``) when ``dynamics`` is ``jsbsim``."""
    turbulence: tuple[str, int] | None = None
    """(severity, seed): JSBSim's turbulence (``--turbulence``; jsbsim dynamics only)."""
    firmware: str | None = None
    """The firmware release to stand in for (``--firmware``; None: the personality's default)."""
    name: str = "uav1"
    api_bind: Address = (LOOPBACK, API_BIND_BASE)
    api_remote: Address | None = (LOOPBACK, API_REMOTE_BASE)
    gcs_bind: Address | None = (LOOPBACK, GCS_BIND_BASE)
    gcs_remote: Address | None = (LOOPBACK, GCS_REMOTE_PORT)
    start: StartState = StartState()
    origin: GeoOrigin = DEFAULT_ORIGIN
    epoch_utc: float = 0.0
    time_scale: float = 1.0
    wind_m_s: tuple[float, float] = (0.0, 0.0)
    frozen_until_offboard: bool = False
    refuse_offboard: int = 0
    arm_delay_s: float = 0.0
    log_dir: Path | None = None
    rates_hz: dict[int, float] = field(default_factory=dict)
    """``--rate`` overrides, on every link, of the autopilot's default streams
    (``Personality.default_rates_hz``)."""
    truth_rate_hz: float = 10.0
    physics_step_s: float = 0.02
    param_overrides: dict[str, float] = field(default_factory=dict)
    telemetry_outages: tuple[tuple[float, float], ...] = ()
    """(start_s, duration_s) mission-time windows in which the API link sends no periodic
    messages (telemetry, heartbeats): a test's way to make the companion's data go stale."""
    signing_key: Path | None = None
    """MAVLink 2 signing key file (companion.mavlink.signing): every link signs its output."""
    require_signing: bool = False
    coalesce: bool = False
    """Send the streams due in one pass of the loop packed in one datagram per link
    (``--coalesce``), not a datagram per message (what PX4's mavlink module does: one
    sendto per message, mavlink_main.cpp Mavlink::send_finish)."""
    resume_flight: bool = False
    """Start where the previous process of this vehicle left it (log_dir/truth.csv), armed
    and airborne in the hold mode: a stub restarted mid-flight."""
    """Drop unsigned and badly signed input (counted as ``<link>:unsigned`` and
    ``<link>:bad_signature`` in summary.json's ``rejected_by_reason``); needs signing_key."""


def parse_floats(text: str, count: int, what: str) -> tuple[float, ...]:
    """``"a,b,c"`` -> floats (exactly ``count``, all finite)."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != count:
        raise ValueError(f"{what}: expected {count} comma-separated numbers, got {text!r}")
    values = tuple(float(p) for p in parts)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{what}: numbers must be finite, got {text!r}")
    return values


def parse_start(text: str) -> StartState:
    x, y, h, psi = parse_floats(text, 4, "--start X,Y,H,PSI")
    return StartState(x, y, h, psi)


def parse_origin(text: str) -> GeoOrigin:
    lat, lon, alt = parse_floats(text, 3, "--origin LAT,LON,ALT")
    return GeoOrigin(lat_deg=lat, lon_deg=lon, alt_m=alt)


def parse_address(text: str, default_host: str = LOOPBACK) -> Address:
    """``HOST:PORT`` or ``PORT``."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = default_host, text
    value = int(port)
    if not 0 <= value <= 65535:
        raise ValueError(f"port out of range: {text!r}")
    return (host or default_host, value)


def parse_rate(text: str) -> tuple[int, float]:
    """``MESSAGE=HZ`` (name or numeric id; 0 turns the stream off)."""
    name, sep, hz = text.partition("=")
    if not sep:
        raise ValueError(f"--rate expects MESSAGE=HZ, got {text!r}")
    key = name.strip().upper()
    msg_id = STREAM_NAMES.get(key)
    if msg_id is None:
        if not key.isdigit() or int(key) not in STREAM_NAMES.values():
            raise ValueError(f"--rate: unknown stream {name!r}; known: {sorted(STREAM_NAMES)}")
        msg_id = int(key)
    rate = float(hz)
    if not (math.isfinite(rate) and 0.0 <= rate <= 1000.0):
        raise ValueError(f"--rate: rate must be within 0..1000 Hz, got {hz!r}")
    return msg_id, rate


def parse_param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise ValueError(f"--param expects NAME=VALUE, got {text!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"--param value must be finite, got {text!r}")
    return name.strip().upper(), number
