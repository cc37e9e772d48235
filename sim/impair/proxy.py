"""A link impairment proxy: an asyncio UDP relay between a stub autopilot and a companion.

Topology (PX4 SITL style: the stub binds its port and sends to the companion's port; the
companion's ``udpin://`` link answers whoever sends to it)::

    stub --(down)--> [listen: vehicle side]  proxy  [companion side] --(down)--> companion
    stub <--(up)---- [listen: vehicle side]  proxy  [companion side] <--(up)---- companion

* ``down`` = vehicle -> companion (telemetry), ``up`` = companion -> vehicle (commands,
  setpoints). Each direction has its own :class:`Impairment` and its own counters.
* The stub's ``--api-remote`` points at the proxy's vehicle-side port (``listen``). Datagrams
  from the stub are sent from the companion-side socket (``companion_bind``, port 0 = any) to
  ``forward``; whatever arrives on the companion-side socket goes to the stub's address, which
  is given (``vehicle_peer``) or learnt from the most recent datagram on the vehicle side
  (datagrams of the up direction that arrive before any is known are counted ``no_peer``).
* Datagrams are forwarded as opaque bytes (one MAVLink frame per datagram here).

Per datagram, in this order (t = mission time at which the proxy receives it):

1. **outage**: t inside any ``(start_s, duration_s)`` window (``start_s <= t < start_s +
   duration_s``, mission seconds from the epoch) -> dropped (``outage_dropped``);
2. **rate limit**: a token bucket of ``rate_hz`` datagrams per *mission* second holding at
   most ``burst`` tokens (default ``max(1, rate_hz / 10)``, full at start); no token ->
   dropped (``rate_dropped``);
3. **loss** with probability ``loss`` (``lost``);
4. **duplication** with probability ``duplicate``: one extra copy right behind it
   (``duplicated`` counts the extra copies);
5. **reordering** with probability ``reorder``: the datagram is held back and sent right after
   the next datagram of the same direction that gets through (``reordered``); at most one is
   held at a time; a held datagram with no successor within ``reorder_hold_s`` mission
   seconds goes out alone (not counted as reordered);
6. **delay**: ``delay_s`` mission seconds plus jitter, clamped at >= 0. ``jitter="uniform"``
   (default): uniform on ``[-jitter_s, +jitter_s]``; ``jitter="normal"``: Gaussian with
   standard deviation ``jitter_s``. Independent jitter can itself reorder datagrams (as a
   real link would); with ``delay_s = jitter_s = 0`` datagrams go out synchronously, in order.

Mission time is ``(wall - epoch_utc) * time_scale`` (:class:`companion.clock.MissionClock`);
every duration and rate above is mission time, converted to wall time by ``/ time_scale``.
``forwarded`` counts datagrams sent out (duplicates included), ``received`` those that came in.
Random draws come from one ``random.Random`` per direction seeded from (``seed``, direction):
three draws (plus one for jitter when ``jitter_s > 0``) per datagram past the outage and rate
stages, so a run with the same seed and the same datagram sequence makes the same decisions.
Datagrams still delayed or held when the proxy closes are not sent (nor counted as forwarded).

In process: ``async with ImpairmentProxy(listen, forward, down=Impairment(loss=0.3)) as p:``
(``p.listen_port``, ``p.stats()``). Command line: ``sim impair`` (sim/impair/cli.py).
"""

from __future__ import annotations

import asyncio
import math
import random
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from types import TracebackType
from typing import Literal, cast

from companion.clock import MissionClock, wall_s

Address = tuple[str, int]
Direction = Literal["down", "up"]
DIRECTIONS: tuple[Direction, ...] = ("down", "up")
JitterKind = Literal["uniform", "normal"]


@dataclass(frozen=True)
class Impairment:
    """Impairments of one direction. Durations in mission seconds, rates per mission second."""

    loss: float = 0.0
    """Probability that a datagram is lost."""
    delay_s: float = 0.0
    """Mean one-way delay added (mission s)."""
    jitter_s: float = 0.0
    """Uniform half-width or Gaussian sigma of the delay (mission s), see ``jitter``."""
    jitter: JitterKind = "uniform"
    duplicate: float = 0.0
    """Probability that a datagram is sent twice."""
    reorder: float = 0.0
    """Probability that a datagram is held back behind the next one."""
    outages: tuple[tuple[float, float], ...] = ()
    """(start_s, duration_s) windows in mission time during which everything is dropped."""
    rate_hz: float | None = None
    """Datagrams per mission second (token bucket); None = unlimited."""
    burst: float | None = None
    """Token bucket size in datagrams (default max(1, rate_hz / 10))."""
    reorder_hold_s: float = 0.5
    """Longest a reordered datagram waits for a successor (mission s)."""
    seed: int | None = None
    """Random seed of this direction (None: the proxy's seed and the direction name)."""

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            p = getattr(self, name)
            if not (math.isfinite(p) and 0.0 <= p <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {p}")
        for name in ("delay_s", "jitter_s", "reorder_hold_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if self.jitter not in ("uniform", "normal"):
            raise ValueError(f"jitter must be 'uniform' or 'normal', got {self.jitter!r}")
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be finite and > 0, got {self.rate_hz}")
        if self.burst is not None and not (math.isfinite(self.burst) and self.burst >= 1.0):
            raise ValueError(f"burst must be finite and >= 1, got {self.burst}")
        for start, duration in self.outages:
            if not (math.isfinite(start) and math.isfinite(duration) and duration >= 0):
                raise ValueError(f"outage ({start}, {duration}): start finite, duration >= 0")

    @property
    def bucket_size(self) -> float:
        if self.rate_hz is None:
            return math.inf
        return self.burst if self.burst is not None else max(1.0, self.rate_hz / 10.0)

    def in_outage(self, t_s: float) -> bool:
        return any(start <= t_s < start + duration for start, duration in self.outages)


def parse_outage(text: str) -> tuple[float, float]:
    """``START_S,DURATION_S`` (mission seconds) -> (start_s, duration_s)."""
    parts = text.split(",")
    if len(parts) != 2:
        raise ValueError(f"outage must be START_S,DURATION_S, got {text!r}")
    start, duration = float(parts[0]), float(parts[1])
    if not (math.isfinite(start) and math.isfinite(duration) and duration >= 0):
        raise ValueError(f"outage start must be finite and duration >= 0, got {text!r}")
    return start, duration


def parse_hostport(text: str) -> Address:
    """``HOST:PORT`` (port 0 allowed: the OS picks one)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"address must be HOST:PORT, got {text!r}")
    value = int(port)
    if not 0 <= value <= 65535:
        raise ValueError(f"port out of range in {text!r}")
    return host, value


@dataclass
class LaneStats:
    """Counters of one direction (since the proxy started)."""

    received: int = 0
    forwarded: int = 0
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    outage_dropped: int = 0
    rate_dropped: int = 0
    no_peer: int = 0
    send_errors: int = 0
    delayed: int = 0
    """Datagrams (with their copies) scheduled with a delay > 0."""
    delay_ms_total: int = 0
    """Sum of those delays in mission milliseconds (mean = delay_ms_total / delayed)."""


@dataclass
class _Lane:
    """One direction: impairment decisions, scheduling and counters."""

    name: Direction
    imp: Impairment
    rng: random.Random
    clock: MissionClock
    send: Callable[[bytes], bool]
    loop: asyncio.AbstractEventLoop
    stats: LaneStats = field(default_factory=LaneStats)
    _tokens: float = 0.0
    _bucket_t: float | None = None
    _held: list[bytes] | None = None
    _held_delay_s: float = 0.0
    _held_timer: asyncio.TimerHandle | None = None
    _timers: set[asyncio.TimerHandle] = field(default_factory=set)

    def push(self, data: bytes) -> None:
        st = self.stats
        st.received += 1
        imp = self.imp
        t = self.clock.mission_time_s()
        if imp.in_outage(t):
            st.outage_dropped += 1
            return
        if imp.rate_hz is not None:
            size = imp.bucket_size
            if self._bucket_t is None:
                self._tokens = size
            else:
                self._tokens = min(size, self._tokens + (t - self._bucket_t) * imp.rate_hz)
            self._bucket_t = t
            if self._tokens < 1.0:
                st.rate_dropped += 1
                return
            self._tokens -= 1.0
        # One draw per stage and datagram, whatever the probabilities: the same seed gives the
        # same decisions for the same datagram sequence.
        r_loss, r_dup, r_reorder = self.rng.random(), self.rng.random(), self.rng.random()
        delay_s = self._delay_s()
        if r_loss < imp.loss:
            st.lost += 1
            return
        copies = [data]
        if r_dup < imp.duplicate:
            copies.append(data)
            st.duplicated += 1
        if self._held is None and r_reorder < imp.reorder:
            self._held, self._held_delay_s = copies, delay_s
            self._held_timer = self.loop.call_later(
                imp.reorder_hold_s / self.clock.time_scale, self._release_held)
            return
        if self._held is not None:
            copies += self._held
            st.reordered += 1
            self._held = None
            if self._held_timer is not None:
                self._held_timer.cancel()
                self._held_timer = None
        self._schedule(copies, delay_s)

    def _delay_s(self) -> float:
        imp = self.imp
        if imp.jitter_s <= 0.0:
            return imp.delay_s
        if imp.jitter == "normal":
            return max(0.0, self.rng.gauss(imp.delay_s, imp.jitter_s))
        return max(0.0, imp.delay_s + self.rng.uniform(-imp.jitter_s, imp.jitter_s))

    def _release_held(self) -> None:
        self._held_timer = None
        held, self._held = self._held, None
        if held is not None:  # its own delay, drawn when it came in (no draw at timer time)
            self._schedule(held, self._held_delay_s)

    def _schedule(self, copies: list[bytes], delay_s: float) -> None:
        if delay_s <= 0.0:
            self._emit(copies)
            return
        self.stats.delayed += len(copies)
        self.stats.delay_ms_total += round(delay_s * 1000.0) * len(copies)
        handle: asyncio.TimerHandle | None = None

        def fire() -> None:
            assert handle is not None
            self._timers.discard(handle)
            self._emit(copies)

        handle = self.loop.call_later(delay_s / self.clock.time_scale, fire)
        self._timers.add(handle)

    def _emit(self, copies: list[bytes]) -> None:
        for data in copies:
            if self.send(data):
                self.stats.forwarded += 1

    def close(self) -> None:
        for handle in self._timers:
            handle.cancel()
        self._timers.clear()
        if self._held_timer is not None:
            self._held_timer.cancel()
            self._held_timer = None
        self._held = None


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, Address], None]) -> None:
        self.on_datagram = on_datagram
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        self.on_datagram(data, (str(addr[0]), int(cast(int, addr[1]))))

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable: ignore
        pass

    @property
    def address(self) -> Address:
        assert self.transport is not None
        name = self.transport.get_extra_info("sockname")
        return str(name[0]), int(name[1])


class ImpairmentProxy:
    """The proxy in process: ``async with ImpairmentProxy(...) as proxy`` or start()/close()."""

    def __init__(self, listen: Address, forward: Address, *,
                 down: Impairment | None = None, up: Impairment | None = None,
                 epoch_utc: float | None = None, time_scale: float = 1.0, seed: int = 0,
                 companion_bind: Address = ("127.0.0.1", 0),
                 vehicle_peer: Address | None = None) -> None:
        self.listen = listen
        self.forward = forward
        self.companion_bind = companion_bind
        self.vehicle_peer = vehicle_peer
        self.seed = seed
        self.impairments: dict[Direction, Impairment] = {"down": down or Impairment(),
                                                          "up": up or Impairment()}
        self.clock = MissionClock(wall_s() if epoch_utc is None else epoch_utc, time_scale)
        self._vehicle: _Endpoint | None = None
        self._companion: _Endpoint | None = None
        self._lanes: dict[Direction, _Lane] = {}

    # -- lifecycle -------------------------------------------------------------------------

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        for name in DIRECTIONS:
            imp = self.impairments[name]
            rng = random.Random(f"{self.seed}/{name}" if imp.seed is None else imp.seed)
            send = self._send_down if name == "down" else self._send_up
            self._lanes[name] = _Lane(name, imp, rng, self.clock, send, loop)
        _, vehicle = await loop.create_datagram_endpoint(
            lambda: _Endpoint(self._from_vehicle), local_addr=self.listen)
        self._vehicle = vehicle
        try:
            _, companion = await loop.create_datagram_endpoint(
                lambda: _Endpoint(self._from_companion), local_addr=self.companion_bind)
        except BaseException:
            self.close()
            raise
        self._companion = companion

    def close(self) -> None:
        for lane in self._lanes.values():
            lane.close()
        for ep in (self._vehicle, self._companion):
            if ep is not None and ep.transport is not None:
                ep.transport.close()

    async def __aenter__(self) -> ImpairmentProxy:
        await self.start()
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None,
                        exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # -- addresses and counters --------------------------------------------------------------

    @property
    def listen_address(self) -> Address:
        assert self._vehicle is not None, "not started"
        return self._vehicle.address

    @property
    def listen_port(self) -> int:
        """The vehicle-side port (the stub's --api-remote)."""
        return self.listen_address[1]

    @property
    def companion_side_address(self) -> Address:
        assert self._companion is not None, "not started"
        return self._companion.address

    def stats(self) -> dict[str, dict[str, int]]:
        """Counters per direction: ``{"down": {...}, "up": {...}}``."""
        return {name: asdict(lane.stats) for name, lane in self._lanes.items()}

    # -- datagrams ---------------------------------------------------------------------------

    def _from_vehicle(self, data: bytes, addr: Address) -> None:
        self.vehicle_peer = addr
        self._lanes["down"].push(data)

    def _from_companion(self, data: bytes, addr: Address) -> None:
        lane = self._lanes["up"]
        if self.vehicle_peer is None:
            lane.stats.received += 1
            lane.stats.no_peer += 1
            return
        lane.push(data)

    def _send_down(self, data: bytes) -> bool:
        return self._sendto(self._companion, data, self.forward, self._lanes["down"])

    def _send_up(self, data: bytes) -> bool:
        if self.vehicle_peer is None:
            return False
        return self._sendto(self._vehicle, data, self.vehicle_peer, self._lanes["up"])

    @staticmethod
    def _sendto(ep: _Endpoint | None, data: bytes, addr: Address, lane: _Lane) -> bool:
        if ep is None or ep.transport is None or ep.transport.is_closing():
            return False
        try:
            ep.transport.sendto(data, addr)
        except OSError:
            lane.stats.send_errors += 1
            return False
        return True


__all__ = ["DIRECTIONS", "Impairment", "ImpairmentProxy", "LaneStats", "parse_hostport",
           "parse_outage"]
