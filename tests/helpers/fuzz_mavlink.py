"""The MAVLink input-path fuzzer of tests/test_fuzz_mavlink*.py (surface, inputs and invariants
are described in tests/test_fuzz_mavlink.py): the datagram generator (:class:`MavGenerator`),
the harness that feeds the real link, sessions and service tick (:class:`MavHarness`), and
their settings."""

from __future__ import annotations

import math
import random
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.config.companion import CompanionConfig
from companion.fleet.fleet_guidance import TickResult
from companion.fleet.service import FleetService
from companion.mavlink.codec import MavlinkCodec, non_finite_field
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.links import UdpMavlinkLink
from companion.mavlink.signing import Signing
from companion.mavlink.stream import StreamParser
from companion.mavlink.tlog import TlogWriter
from companion.mavlink.udp import UdpLink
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


# -- the harness: a real service whose links get datagrams ------------------------------------

class FakeTransport:
    """A datagram transport that keeps what the companion sends."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def sendto(self, data: bytes, addr: object = None) -> None:
        self.sent.append(data)

    def is_closing(self) -> bool:
        return False

    def close(self) -> None:
        pass

    def get_extra_info(self, key: str, default: object = None) -> object:
        return ("127.0.0.1", 14540)


def fleet_config(adapters: list[str], fenced: bool) -> CompanionConfig:
    data: dict[str, Any] = {
        "origin": ORIGIN,
        "vehicles": [{"name": f"uav{i + 1}", "link": f"udpin://127.0.0.1:{14541 + i}",
                      "sysid": i + 1, "adapter": a, "altitude_m": 100 + 10 * i}
                     for i, a in enumerate(adapters)],
        "target": {"start_m": [-400, 0], "velocity_m_s": [0, 10]},
        "obstacles": [{"id": "mast", "kind": "circle", "center_m": [0, 300], "radius_m": 40}],
    }
    if fenced:
        data["geofence"] = {"polygon_m": [[-3000, -3000], [3000, -3000], [3000, 3000],
                                          [-3000, 3000]], "alt_min_m": 50, "alt_max_m": 200}
    return CompanionConfig.model_validate(data)


class HandlerError(AssertionError):
    pass


class MavHarness:
    """A FleetService whose sessions' links are real UdpMavlinkLinks over a fake transport."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.configs = [fleet_config(ADAPTERS_B, fenced=False),
                        fleet_config(ADAPTERS_A, fenced=True)]
        self.builds = 0
        self.inputs = 0
        self.t_s = 0.0
        self.checker = MavlinkCodec(255, 190)
        self.stream = StreamParser()
        self.sent_checked = 0
        self.setpoints = 0
        self.service: FleetService
        self.transports: list[FakeTransport] = []
        self.links: list[UdpMavlinkLink] = []
        self.last: TickResult | None = None
        self.error: BaseException | None = None
        self.build()

    @property
    def vehicles(self) -> int:
        return len(self.service.sessions)

    def build(self) -> None:
        cfg = self.configs[self.builds % len(self.configs)]
        self.builds += 1
        if getattr(self, "service", None) is not None:
            self.close()
        self.service = FleetService(cfg, dry_run=False, log_dir=None, source="fuzz")
        self.transports, self.links = [], []
        for i, s in enumerate(self.service.sessions):
            if i == 0 and self.builds % 2 == 0:  # MAVLink 2 signing required (fleet A)
                s.codec.set_signing(Signing(SIGNING_KEY, require=True))
            udp = UdpLink(s.codec, name=s.name)
            transport = FakeTransport()
            udp.connection_made(transport)  # type: ignore[arg-type]
            link = UdpMavlinkLink(s.config.link_url, s.codec, s.name, udp)
            link.on_message = self._guarded(s._on_message)
            if i == 1:  # one vehicle logs a tlog, as with --log: every frame in and out
                s.tlog = TlogWriter(self.folder / f"{s.name}-{self.builds}.tlog")
                link.on_frame = s._on_frame
            s.link = link
            self.transports.append(transport)
            self.links.append(link)
        tick = self.service.guidance.tick

        def capture(*args: Any, **kwargs: Any) -> TickResult:
            self.last = tick(*args, **kwargs)
            return self.last

        self.service.guidance.tick = capture  # type: ignore[method-assign]

    def close(self) -> None:
        """Close the tlog of the current fleet."""
        for s in self.service.sessions:
            if s.tlog is not None:
                s.tlog.close()

    def _guarded(self, handler: Callable[[MAVLinkMessage], None]
                 ) -> Callable[[MAVLinkMessage], None]:
        def call(msg: MAVLinkMessage) -> None:
            try:
                handler(msg)
            except Exception as exc:
                self.error = exc  # the link swallows it: keep it for the failure message
                raise
        return call

    def feed(self, case: MavCase) -> str:
        """One datagram into one vehicle's link, then one tick; raises on a broken invariant."""
        if self.inputs and self.inputs % REBUILD_EVERY == 0:
            self.build()
        self.inputs += 1
        vehicle = case.vehicle % self.vehicles
        link = self.links[vehicle]
        before = link.stats.messages_in
        link.udp.datagram_received(case.datagram, PEER)
        if self.error is not None or link.stats.handler_errors:
            err, self.error = self.error, None
            raise HandlerError(f"the session's handler raised {err!r}") from err
        decoded = link.stats.messages_in - before
        signing = self.service.sessions[vehicle].codec.signing
        if case.clean and signing is None and decoded != case.frames:
            raise AssertionError(f"{case.frames} valid frames, {decoded} decoded")
        if case.clean and signing is not None and not (
                case.signed_good <= decoded <= case.signed_good + case.signed_maybe):
            raise AssertionError(f"signing required: {decoded} of {case.frames} frames taken, "
                                 f"{case.signed_good} well signed, {case.signed_maybe} replayed")
        self._stream(case)
        self._check_telemetry()
        if self.inputs % TICK_EVERY == 0:
            self.t_s += TICK_DT_S
            self.service._tick(self.t_s)
            self._check_tick()
            self._check_sent()
        return f"decoded:{min(decoded, 3)}"

    def _stream(self, case: MavCase) -> None:
        data = case.datagram
        parser = StreamParser() if case.clean else self.stream
        got = 0
        cut = 0
        while cut < len(data):
            got += len(parser.feed(data[cut:cut + case.chunk]).messages)
            cut += case.chunk
        if parser.buffered_bytes > 4096 + 300:
            raise AssertionError(f"stream parser holds {parser.buffered_bytes} bytes")
        if case.clean and got != case.frames:
            raise AssertionError(f"stream parser: {case.frames} valid frames, {got} decoded")

    def _check_telemetry(self) -> None:
        for s in self.service.sessions:
            tel = s.telemetry
            p = tel.position
            if p is not None:
                values = (p.x_m, p.y_m, p.h_m, p.vx_m_s, p.vy_m_s, p.vz_m_s, p.boot_s)
                if not all(math.isfinite(v) for v in values):
                    raise AssertionError(f"{s.name}: non-finite position stored: {p}")
            for name in ("heading_rad", "airspeed_m_s", "home_alt_amsl_m"):
                v = getattr(tel, name)
                if v is not None and not math.isfinite(v):
                    raise AssertionError(f"{s.name}: non-finite {name} stored: {v}")
            if tel.local_ned_m is not None and not all(map(math.isfinite, tel.local_ned_m)):
                raise AssertionError(f"{s.name}: non-finite local position {tel.local_ned_m}")

    def _check_tick(self) -> None:
        result = self.last
        assert result is not None
        for i, sp in enumerate(result.setpoints):
            if sp is None:
                continue
            self.setpoints += 1
            values = (sp.east_m_s, sp.north_m_s, sp.up_m_s, sp.turn_rate_rad_s,
                      sp.heading_rad, sp.airspeed_m_s)
            if not all(math.isfinite(v) for v in values):
                raise AssertionError(f"vehicle {i}: non-finite setpoint {sp}")

    def _check_sent(self) -> None:
        for s, transport in zip(self.service.sessions, self.transports, strict=True):
            if s.link is not None and s.link.stats.send_errors:
                raise AssertionError(f"{s.name}: {s.link.stats.send_errors} frames not encodable")
            for frame in transport.sent:
                decoded = self.checker.decode(frame)
                if len(decoded.messages) != 1 or decoded.rejects:
                    raise AssertionError(f"{s.name}: sent an undecodable frame {frame!r}")
                msg = decoded.messages[0]
                bad = non_finite_field(msg)
                if bad is not None:
                    raise AssertionError(f"{s.name}: sent {msg.get_type()} with non-finite "
                                         f"{bad}: {msg}")
                self.sent_checked += 1
            transport.sent.clear()
