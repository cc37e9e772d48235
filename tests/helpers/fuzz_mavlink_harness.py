"""The harness of the MAVLink input-path fuzzer (tests/test_fuzz_mavlink*.py): a real fleet
service whose links get the generator's datagrams (tests/helpers/fuzz_mavlink.py), and the
invariants it checks after each one."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.config.companion import CompanionConfig
from companion.fleet.fleet_guidance import TickResult
from companion.fleet.service import FleetService
from companion.mavlink.codec import MavlinkCodec, non_finite_field
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.links import UdpMavlinkLink
from companion.mavlink.signing import Signing
from companion.mavlink.stream import StreamParser
from companion.mavlink.tlog import TlogWriter
from companion.mavlink.udp import UdpLink
from tests.helpers.fuzz_mavlink import (
    ADAPTERS_A,
    ADAPTERS_B,
    ORIGIN,
    PEER,
    REBUILD_EVERY,
    SIGNING_KEY,
    TICK_DT_S,
    TICK_EVERY,
    MavCase,
)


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
