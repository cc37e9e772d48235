"""The MAVLink input-path fuzzer of tests/test_fuzz_mavlink*.py (surface, inputs and invariants
are described in tests/test_fuzz_mavlink.py): the datagram generator (:class:`MavGenerator`)
and the settings it shares with the harness (tests/helpers/fuzz_mavlink_harness.py), which feeds
the real link, sessions and service tick."""

from __future__ import annotations

import math
import random
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.mavlink.dialect import mavlink2
from companion.mavlink.signing import Signing
from tests.helpers.fuzz import hostile_float, hostile_int, int_range, mutate_bytes

ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}
ADAPTERS_B = ["px4-multicopter", "px4-fw-offboard", "px4-fw-course", "ardupilot-copter",
              "ardupilot-plane"]
ADAPTERS_A = ["px4-multicopter", "px4-fw-course", "ardupilot-copter", "ardupilot-plane"]
SIGNING_KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))
_TMP = "/dev/shm" if Path("/dev/shm").is_dir() else None
REBUILD_EVERY = 3000
TICK_DT_S = 0.05
TICK_EVERY = 3
"""A guidance tick after every third datagram (a tick costs more than a datagram)."""
PEER = ("127.0.0.1", 14550)

# Custom modes that matter: PX4 OFFBOARD (main 6), PX4 AUTO LOITER (4/3), POSCTL (3), PX4
# Guided Course is AUTO (4) with its own sub mode; ArduCopter GUIDED 4, LOITER 5; ArduPlane
# GUIDED 15, LOITER 12; and garbage.
CUSTOM_MODES = (6 << 16, (4 << 16) | (3 << 24), 3 << 16, (4 << 16) | (10 << 24), 4, 5, 15, 12,
                0, 0xFFFFFFFF)
AUTOPILOTS = (12, 3, 0, 8)     # PX4, ArduPilot, generic, INVALID
VEHICLE_TYPES = (1, 2, 13, 0, 255)

CONSUMED = ("HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD", "LOCAL_POSITION_NED",
            "HOME_POSITION", "COMMAND_ACK", "PARAM_VALUE", "STATUSTEXT", "SYS_STATUS",
            "EXTENDED_SYS_STATE", "TIMESYNC", "AUTOPILOT_VERSION", "GPS_RAW_INT", "WIND",
            "POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "ALTITUDE")
WEIGHTS = (6, 8, 8, 4, 2, 1, 3, 2, 1, 1, 3, 1, 1, 1, 1, 1, 1, 1)
"""EXTENDED_SYS_STATE often enough that vehicles count as airborne (the engagement gate needs
an IN_AIR landed state younger than 3 s), so the fuzz reaches the guidance and the sends."""
PARAM_NAMES = (b"COM_OF_LOSS_T", b"COM_OBL_RC_ACT", b"GUID_TIMEOUT", b"FW_AIRSPD_MIN",
               b"FW_AIRSPD_MAX", b"ARSPD_FBW_MIN", b"ARSPD_FBW_MAX", b"TRIM_ARSPD_CM",
               b"MPC_XY_VEL_MAX", b"WPNAV_SPEED")
ACK_COMMANDS = (176, 511, 400, 178, 186, 43000, 213, 20, 512)


# -- generation --------------------------------------------------------------------------------

@dataclass
class _Spec:
    msgname: str
    cls: Any
    names: list[str]
    types: list[str]
    arrays: list[int]


def _spec(name: str) -> _Spec:
    cls = getattr(mavlink2, f"MAVLink_{name.lower()}_message")
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return _Spec(name, cls, list(cls.fieldnames), list(cls.fieldtypes),
                 [lengths[n] for n in cls.fieldnames])


SPECS = {name: _spec(name) for name in CONSUMED}


def _plausible(rng: random.Random, msg: str, name: str, ctype: str, boot_ms: int) -> Any:
    """A value a healthy autopilot would send (None: nothing specific, use the type)."""
    if name in ("time_boot_ms",):
        return boot_ms & 0xFFFFFFFF
    if msg == "GLOBAL_POSITION_INT":
        table: dict[str, Callable[[], int]] = {
            "lat": lambda: int(ORIGIN["lat_deg"] * 1e7) + rng.randint(-300_000, 300_000),
            "lon": lambda: int(ORIGIN["lon_deg"] * 1e7) + rng.randint(-300_000, 300_000),
            "alt": lambda: rng.randint(500_000, 700_000),
            "relative_alt": lambda: rng.randint(0, 200_000),
            "vx": lambda: rng.randint(-3000, 3000), "vy": lambda: rng.randint(-3000, 3000),
            "vz": lambda: rng.randint(-500, 500), "hdg": lambda: rng.randint(0, 35999)}
        return table[name]()
    if msg == "ATTITUDE":
        return rng.uniform(-math.pi, math.pi) if name in ("roll", "pitch", "yaw") \
            else rng.uniform(-0.5, 0.5)
    if msg == "VFR_HUD":
        return {"airspeed": rng.uniform(0, 35), "groundspeed": rng.uniform(0, 40),
                "heading": rng.randint(0, 359), "throttle": rng.randint(0, 100),
                "alt": rng.uniform(400, 700), "climb": rng.uniform(-5, 5)}[name]
    if msg == "EXTENDED_SYS_STATE":
        return {"vtol_state": 0, "landed_state": rng.choice((2, 2, 2, 2, 2, 1, 3, 4))}[name]
    if msg == "HEARTBEAT":
        return {"type": rng.choice(VEHICLE_TYPES), "autopilot": rng.choice(AUTOPILOTS),
                "base_mode": rng.choice((1 | 128, 1, 0, 1 | 128 | 64, 255)),
                "custom_mode": rng.choice(CUSTOM_MODES),
                "system_status": rng.choice((3, 4, 5, 6)), "mavlink_version": 3}[name]
    if msg == "COMMAND_ACK":
        table = {"command": lambda: rng.choice(ACK_COMMANDS),
                 "result": lambda: rng.choice((0, 0, 1, 2, 3, 4, 5, 9, 255)),
                 "target_system": lambda: rng.randint(1, 5),
                 "target_component": lambda: 191}
        return table[name]() if name in table else None
    if msg == "PARAM_VALUE":
        table2: dict[str, Callable[[], Any]] = {
            "param_id": lambda: rng.choice(PARAM_NAMES),
            "param_type": lambda: rng.choice((9, 6, 2, 4, 1, 10)),
            "param_value": lambda: rng.choice((0.5, 1.0, 3.0, 15.0, 25.0, 1200.0))}
        return table2[name]() if name in table2 else None
    if msg == "LOCAL_POSITION_NED":
        return rng.uniform(-2000, 2000)
    if msg == "HOME_POSITION" and name == "altitude":
        return rng.randint(480_000, 500_000)
    return None


def _value(rng: random.Random, spec: _Spec, k: int, hostile_p: float, boot_ms: int) -> Any:
    name, ctype, n = spec.names[k], spec.types[k], spec.arrays[k]
    if ctype == "char":
        if rng.random() < hostile_p:
            return rng.randbytes(rng.randint(0, n))
        plain = _plausible(rng, spec.msgname, name, ctype, boot_ms)
        return plain if plain is not None else b"fuzz"[:n]

    def one() -> Any:
        if rng.random() >= hostile_p:
            plain = _plausible(rng, spec.msgname, name, ctype, boot_ms)
            if plain is not None:
                return plain
        if ctype in ("float", "double"):
            return hostile_float(rng) if rng.random() < 0.8 else rng.uniform(-100, 100)
        lo, hi = int_range(ctype)
        return hostile_int(rng, ctype) if rng.random() < 0.6 else rng.randint(
            max(lo, -100), min(hi, 100))

    if n:
        return [one() for _ in range(n)]
    value = one()
    if ctype in ("float", "double"):
        return float(value)
    lo, hi = int_range(ctype)
    return min(max(int(value), lo), hi)


@dataclass
class MavCase:
    """One input: the datagram, the vehicle whose link receives it, and whether it is made of
    whole unmutated frames (then every frame must decode)."""

    datagram: bytes
    vehicle: int
    frames: int
    clean: bool
    chunk: int = 64
    signed_good: int = 0
    """Frames signed with the fleet's key and a fresh timestamp: a session that requires
    signing takes these ..."""
    signed_maybe: int = 0
    """... and perhaps these (the right key, a timestamp set back: a replay, refused only if
    the session has seen a later one), never the others (unsigned, or a wrong key)."""
    """The stream parser gets the datagram in pieces of at most this many bytes."""


@dataclass
class MavGenerator:
    """Structure-aware datagrams for a fleet of ``vehicles`` (sysid 1..n, compid 1)."""

    vehicles: int
    corpus: list[bytes] = field(default_factory=list)
    boot_ms: list[int] = field(default_factory=list)
    encoders: list[Any] = field(default_factory=list)

    signed: list[Any] = field(default_factory=list)
    last_signing: str = "bad"
    wrongly_signed: list[Any] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.boot_ms = [0] * 8
        self.encoders = [mavlink2.MAVLink(None, 1, 1) for _ in range(8)]
        self.signed = [mavlink2.MAVLink(None, 1, 1) for _ in range(8)]
        self.wrongly_signed = [mavlink2.MAVLink(None, 1, 1) for _ in range(8)]
        for mav in self.signed:
            Signing(SIGNING_KEY).apply(mav, sign_outgoing=True)
        for mav in self.wrongly_signed:
            Signing(WRONG_KEY).apply(mav, sign_outgoing=True)

    def frame(self, rng: random.Random, vehicle: int) -> bytes:
        name = rng.choices(CONSUMED, WEIGHTS)[0]
        spec = SPECS[name]
        hostile_p = rng.choice((0.0, 0.0, 0.05, 0.2, 0.5))
        boot = self.boot_ms[vehicle]
        roll = rng.random()
        if roll < 0.02:
            boot = rng.choice((0, 2**32 - 1, 2**31, boot - 100_000))
        elif roll < 0.9:
            boot += rng.randint(0, 120)
        self.boot_ms[vehicle] = boot
        values = [_value(rng, spec, k, hostile_p, boot) for k in range(len(spec.names))]
        msg = spec.cls(*values)
        sign = rng.random()
        enc = (self.encoders if sign < 0.6 else self.signed if sign < 0.9
               else self.wrongly_signed)[vehicle]
        self.last_signing = "good" if 0.6 <= sign < 0.9 else "bad"
        if enc.signing.sign_outgoing:
            Signing.bump_timestamp(enc)
            if rng.random() < 0.05:  # a replay: the timestamp goes back
                enc.signing.timestamp -= rng.randint(1, 10**6)
                if self.last_signing == "good":
                    self.last_signing = "maybe"
        enc.srcSystem = vehicle + 1 if rng.random() < 0.9 else hostile_int(rng, "uint8_t")
        enc.srcComponent = 1 if rng.random() < 0.9 else rng.choice((0, 191, 190, 255))
        enc.seq = rng.randrange(256) if rng.random() < 0.05 else enc.seq
        return bytes(msg.pack(enc))

    def __call__(self, rng: random.Random) -> MavCase:
        vehicle = rng.randrange(self.vehicles)
        roll = rng.random()
        if roll < 0.03:
            data = rng.randbytes(rng.randint(0, 300))
            case = MavCase(data, vehicle, 0, False)
        else:
            n = rng.choice((1, 1, 1, 2, 3, 4))
            frames = []
            signing: Counter[str] = Counter()
            for _ in range(n):
                frames.append(self.frame(rng, vehicle))
                signing[self.last_signing] += 1
            garbage = rng.random() < 0.1
            if garbage:
                parts: list[bytes] = []
                for f in frames:
                    parts += [rng.randbytes(rng.randint(0, 12)), f]
                data = b"".join(parts)
            else:
                data = b"".join(frames)
            if roll < 0.3:
                data = mutate_bytes(rng, data, self.corpus)
                case = MavCase(data, vehicle, n, False)
            else:
                case = MavCase(data, vehicle, n, not garbage, signed_good=signing["good"],
                               signed_maybe=signing["maybe"])
        case.chunk = rng.choice((1, 7, 64, 300))
        if len(self.corpus) < 64:
            self.corpus.append(case.datagram)
        elif rng.random() < 0.01:
            self.corpus[rng.randrange(64)] = case.datagram
        return case
