"""One vehicle's session: its link, telemetry, commands, offboard lifecycle and heartbeat.

The session owns the I/O for one vehicle; the fleet service decides what to send each tick.
The autopilot family's modes come from the adapter's profile (companion.adapters.autopilots): "in
control" means the HEARTBEAT shows the mode the companion commands in (PX4 OFFBOARD or Guided
Course, ArduPilot GUIDED), and the lifecycle's offboard rules apply to that mode. Commands an
adapter asks for (course, speed, altitude) run in the background, one in flight per kind,
their ACKs checked and refusals logged. For paths the autopilot holds without a stream, the
session's watchdog commands the profile's hold mode when data stays stale for
``watchdogs.command_hold_s`` (the part an offboard-loss failsafe plays elsewhere).
The companion identifies as the vehicle's sysid with compid 191 (MAV_COMP_ID_ONBOARD_COMPUTER),
HEARTBEAT type ONBOARD_CONTROLLER, 1 Hz. At connect (``identify``) it asks for AUTOPILOT_VERSION
and the vehicle's mode list (AVAILABLE_MODES, companion.mavlink.standard_modes) with
MAV_CMD_REQUEST_MESSAGE, within ``IDENTIFY_TIMEOUT_S`` mission seconds each; an
AVAILABLE_MODES_MONITOR whose sequence changes makes it ask for the list again. In dry-run it
sends nothing that changes the vehicle: no setpoint, no command, no rate request (heartbeats
and parameter reads only; not even those requests).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.adapters import CommandSpec, SetpointAdapter
from companion.adapters.autopilots import resolve_modes
from companion.clock import MissionClock, instant_s, monotonic_s
from companion.config.companion import OffboardConfig, VehicleLinkConfig, WatchdogConfig
from companion.config.geo import GeoOrigin
from companion.errors import CompanionError
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import (
    AUTOPILOT_COMPID,
    COMPANION_COMPID,
    MavAutopilot,
    MavCmd,
    MavResult,
    MavSeverity,
    MavState,
    MavType,
    MsgId,
)
from companion.mavlink.firmware import FirmwareVersion
from companion.mavlink.link import LinkError, MavlinkLink
from companion.mavlink.links import UdpMavlinkLink, open_link
from companion.mavlink.params import (
    decode_param_value,
    param_encoding_for,
    param_id_to_bytes,
    param_id_to_str,
)
from companion.mavlink.shared import SharedLinks
from companion.mavlink.signing import Signing, SigningKeyError, TimestampStore
from companion.mavlink.standard_modes import (
    MSG_ID_AVAILABLE_MODES,
    REQUEST_ALL_MODES,
    ModeDiscovery,
)
from companion.mavlink.tlog import TlogWriter
from companion.mavlink.udp import PeerPin
from companion.telemetry import HEARTBEAT_REORDER_WINDOW_S, TelemetryState
from companion.vehicle.commands import CommandClient, CommandResult
from companion.vehicle.common import IDENTIFY_TIMEOUT_S, new_lifecycle
from companion.vehicle.lifecycle import OffboardLifecycle
from companion.vehicle.session_commands import SessionCommanding

REDISCOVER_MIN_S = 5.0
"""Mission seconds between two requests for the mode list after AVAILABLE_MODES_MONITOR."""

log = logging.getLogger("companion.vehicle")
MAX_PARAMS = 4096
"""Parameter values kept per vehicle (PX4 has about 1500, ArduPilot about 1200)."""


class VehicleUnreachableError(CompanionError, RuntimeError):
    """No HEARTBEAT from the expected autopilot within the connect timeout."""


@dataclass
class VehicleSession(SessionCommanding):
    """Link + telemetry + commands + lifecycle of one vehicle."""

    config: VehicleLinkConfig
    index: int
    origin: GeoOrigin
    clock: MissionClock
    adapter: SetpointAdapter
    offboard: OffboardConfig
    watchdogs: WatchdogConfig
    dry_run: bool = False
    tlog: TlogWriter | None = None
    signing_state: Path | None = None
    """The signing timestamp reservation's file (companion.mavlink.signing.TimestampStore)."""
    on_event: Callable[[VehicleSession, str, dict[str, Any]], None] | None = None
    link: MavlinkLink | None = None
    shared_links: SharedLinks | None = None
    """The UDP links this vehicle shares with others (companion.mavlink.shared)."""
    telemetry: TelemetryState = field(init=False)
    lifecycle: OffboardLifecycle = field(init=False)
    commands: CommandClient = field(init=False)
    codec: MavlinkCodec = field(init=False)
    setpoints_sent: int = 0
    _params: dict[str, float | int] = field(default_factory=dict)
    _param_waiters: dict[str, asyncio.Future[float | int]] = field(default_factory=dict)
    _tasks: list[asyncio.Task[Any]] = field(default_factory=list)
    _connected: asyncio.Event = field(default_factory=asyncio.Event)
    _mode_task: asyncio.Task[Any] | None = None
    _lost: bool = False
    _arrival_s: float | None = None
    _in_flight: dict[str, tuple[CommandSpec, float, asyncio.Future[int]]] = field(
        default_factory=dict)
    _refusals: dict[str, str] = field(default_factory=dict)
    _stale_since_s: float | None = None
    _hold_commanded: bool = False
    command_refusals: int = 0
    holds_commanded: int = 0
    discovery: ModeDiscovery = field(default_factory=ModeDiscovery)
    _rediscovering: bool = False
    _modes_task: asyncio.Task[Any] | None = None
    _rediscovered_s: float = -math.inf
    firmware: FirmwareVersion | None = None
    """The AUTOPILOT_VERSION release (None: not heard)."""
    _identified: asyncio.Event = field(default_factory=asyncio.Event)
    """Set on AUTOPILOT_VERSION and on each AVAILABLE_MODES (the waiter checks what it needs)."""
    unsupported_channels: set[str] = field(default_factory=set)
    """Command channels the autopilot answered UNSUPPORTED (companion.adapters.course)."""

    def __post_init__(self) -> None:
        self.telemetry = TelemetryState(self.config.sysid, self.origin)
        self.telemetry.reorder_window_s = self.clock.wall_duration_s(HEARTBEAT_REORDER_WINDOW_S)
        self.lifecycle = new_lifecycle(self.adapter, self.offboard, self.watchdogs)
        self.codec = MavlinkCodec(self.config.sysid, COMPANION_COMPID)
        self.commands = CommandClient(self._send, self.codec.encoder,
                                      target_system=self.config.sysid, clock=self.clock)

    # -- I/O ---------------------------------------------------------------------------------

    async def open(self) -> None:
        if self.config.signing is not None:  # MAVLink 2 signing (companion.mavlink.signing)
            try:
                store = (None if self.signing_state is None
                         else TimestampStore(self.signing_state))
                # No unsigned exception here: ArduPilot and PX4 take unsigned RADIO_STATUS
                # from their radio, but the companion uses nothing a radio reports, and any
                # unsigned frame on a signed link is input anyone on the network can forge.
                self.codec.set_signing(Signing.from_config(self.config.signing, store,
                                                           unsigned_msg_ids=frozenset()))
            except SigningKeyError as exc:
                raise LinkError(self.name, self.config.link_url, "signing", str(exc)) from None
        # send only to the autopilot: the peer is pinned from its sysid and compid 1 (signed
        # frames when signing is required); a silent peer may move after heartbeat_timeout_s
        pin = PeerPin(self.config.sysid, AUTOPILOT_COMPID,
                      signed=self.config.signing is not None and self.config.signing.require,
                      hold_wall_s=self.clock.wall_duration_s(self.watchdogs.heartbeat_timeout_s))
        self.link = await open_link(self.config.link_url, self.codec, name=self.name, pin=pin,
                                    shared=self.shared_links)
        if isinstance(self.link, UdpMavlinkLink):
            self.link.udp.on_peer_event = lambda event, fields: self._event(event, **fields)
        stream_parser = getattr(self.link, "parser", None)  # TCP/serial parse on their own
        if stream_parser is not None:
            self.codec.configure_parser(getattr(stream_parser, "_parser", None))
        self.link.on_message = self._on_message
        if self.tlog is not None:
            self.link.on_frame = self._on_frame
        self._tasks.append(asyncio.create_task(self._heartbeat_loop(),
                                               name=f"{self.name}-heartbeat"))

    async def close(self) -> None:
        for _spec, _t, fut in self._in_flight.values():
            fut.cancel()
        if self._modes_task is not None:
            self._tasks.append(self._modes_task)
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if self.link is not None:
            await self.link.close()
            st = self.link.stats
            self._event("link summary", messages_in=st.messages_in, messages_out=st.messages_out,
                        rejects=dict(st.rejects), foreign_frames=st.foreign_frames,
                        peer_contended=st.peer_contended, peer_repins=st.peer_repins)

    def _send(self, msg: MAVLinkMessage) -> bool:
        return self.link is not None and self.link.send(msg)

    @property
    def signing_rejects(self) -> dict[str, int]:
        """Incoming frames dropped for their signature so far (for logs and errors)."""
        rejects = self.link.stats.rejects if self.link is not None else {}
        return {key: int(rejects.get(key, 0)) for key in ("unsigned", "bad_signature")}

    def announce(self, text: str, severity: int = MavSeverity.INFO) -> None:
        """STATUSTEXT to the ground station (not in dry-run)."""
        if self.dry_run:
            return
        self._send(self.codec.encoder.statustext_encode(
            severity, f"{self.name}: {text}"[:50].encode("ascii", "replace")))

    def _on_frame(self, frame: bytes, outgoing: bool) -> None:
        """tlog hook: a received frame is stamped once, and the same instant becomes the
        message's arrival time, so that a replay of the tlog sees what the live run saw."""
        assert self.tlog is not None
        if outgoing:
            self.tlog.write(frame, outgoing=True)
            return
        self._arrival_s, unix_s = instant_s()
        self.tlog.write(frame, unix_s=unix_s)

    def _on_message(self, msg: MAVLinkMessage) -> None:
        now = self._arrival_s if self._arrival_s is not None else monotonic_s()
        self._arrival_s = None
        kind = self.telemetry.update(msg, now)
        mtype = msg.get_type()
        if mtype == "COMMAND_ACK":
            self.commands.on_message(msg)
        elif (mtype == "PARAM_VALUE" and msg.get_srcSystem() == self.config.sysid
              and msg.get_srcComponent() == AUTOPILOT_COMPID):  # asked of (sysid, 1) only
            self._on_param(msg)
        elif (msg.get_srcSystem() == self.config.sysid
              and msg.get_srcComponent() == AUTOPILOT_COMPID  # not a gimbal's or camera's
              and mtype in ("AUTOPILOT_VERSION", "AVAILABLE_MODES", "AVAILABLE_MODES_MONITOR")):
            self._on_identity(msg, mtype)
        if kind == "HEARTBEAT":
            self._connected.set()
            if self._lost:
                self._lost = False
                self._event("heartbeat back")
            in_control = self.in_control
            if not in_control:
                self.adapter.reset()  # course, speed and altitude end with the mode
            event = self.lifecycle.on_heartbeat(self.clock.mission_time_s(), in_control,
                                                self.mode_word)
            if event is not None:
                self._event(event, mode=self.mode_word, armed=self.telemetry.armed)
                self.announce(event, MavSeverity.WARNING if "takeover" in event
                              else MavSeverity.INFO)

    def _on_identity(self, msg: MAVLinkMessage, mtype: str) -> None:
        if mtype == "AUTOPILOT_VERSION":
            self.firmware = FirmwareVersion.from_flight_sw_version(int(msg.flight_sw_version))
        elif mtype == "AVAILABLE_MODES":
            self.discovery.on_available_modes(
                int(msg.number_modes), int(msg.mode_index), int(msg.standard_mode),
                int(msg.custom_mode), int(msg.properties), msg.mode_name)
            if self.discovery.complete and self._rediscovering:
                self._rediscovering = False
                self._modes_changed()
        elif self.discovery.on_monitor(int(msg.seq)) and not self.dry_run:
            # the vehicle's mode list changed (PX4: an external mode registered): ask again,
            # one request at a time and at most every REDISCOVER_MIN_S (a flood of monitor
            # messages must not become a flood of requests)
            self._rediscovering = True
            self._event("mode list changed", seq=int(msg.seq))
            now_s = self.clock.mission_time_s()
            if ((self._modes_task is None or self._modes_task.done())
                    and now_s - self._rediscovered_s >= REDISCOVER_MIN_S):
                self._rediscovered_s = now_s
                self._modes_task = asyncio.create_task(self._request_modes(REQUEST_ALL_MODES),
                                                       name=f"{self.name}-modes")
        self._identified.set()

    def _modes_changed(self) -> None:
        resolution = resolve_modes(self.profile, self.discovery, self.firmware)
        self.use_modes(resolution)
        self.apply_preflight({k: float(v) for k, v in self._params.items()})
        self._event("modes discovered again", modes=self.discovery.summary(),
                    control_mode=list(self.profile.mode_word(self.profile.control_mode)),
                    missing=resolution.missing)

    async def _request_modes(self, index: int) -> CommandResult:
        return await self.commands.command_long(MavCmd.REQUEST_MESSAGE,
                                                float(MSG_ID_AVAILABLE_MODES), float(index))

    async def _wait_identity(self, done: Callable[[], bool]) -> bool:
        deadline = monotonic_s() + self.clock.wall_duration_s(IDENTIFY_TIMEOUT_S)
        while not done():
            left = deadline - monotonic_s()
            if left <= 0:
                return False
            self._identified.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._identified.wait(), left)
        return True

    async def identify(self) -> tuple[FirmwareVersion | str | None, ModeDiscovery | None]:
        """The autopilot's release (or why it is unknown; None in dry-run: not asked) and its
        complete mode list (None: it did not give one, the fallback table applies)."""
        if self.dry_run:
            return None, None
        res = await self.commands.request_message(MsgId.AUTOPILOT_VERSION)
        firmware: FirmwareVersion | str
        if res.accepted and await self._wait_identity(lambda: self.firmware is not None):
            assert self.firmware is not None
            firmware = self.firmware
        else:
            firmware = f"no AUTOPILOT_VERSION, request {res.result_name}"
        res = await self._request_modes(REQUEST_ALL_MODES)
        if not res.accepted:
            return firmware, None
        if (not await self._wait_identity(lambda: self.discovery.complete)
                and self.discovery.number_modes is not None):
            # part of the list was lost on the way: ask for all once more (asking for each
            # missing index would cost a round trip each, and ArduPilot answers only the last
            # of several single-index requests)
            await self._request_modes(REQUEST_ALL_MODES)
            await self._wait_identity(lambda: self.discovery.complete)
        return firmware, (self.discovery if self.discovery.complete else None)

    params_ignored = 0
    """PARAM_VALUEs of new names dropped because MAX_PARAMS were already held."""

    def _on_param(self, msg: MAVLinkMessage) -> None:
        name = param_id_to_str(msg.param_id)
        encoding = param_encoding_for(autopilot=self.telemetry.autopilot)
        try:
            value = decode_param_value(msg.param_value, msg.param_type, encoding)
        except (ValueError, TypeError):
            return
        if name not in self._params and len(self._params) >= MAX_PARAMS:
            # an autopilot (or an attacker) naming ever new parameters: keep what was asked
            self.params_ignored += 1
            if name not in self._param_waiters:
                return
        self._params[name] = value
        waiter = self._param_waiters.pop(name, None)
        if waiter is not None and not waiter.done():
            waiter.set_result(value)

    async def _heartbeat_loop(self) -> None:
        period_s = 1.0  # mission seconds
        while True:
            self._send(self.codec.encoder.heartbeat_encode(
                MavType.ONBOARD_CONTROLLER, MavAutopilot.INVALID, 0, 0, MavState.ACTIVE))
            now = monotonic_s()
            if (self._connected.is_set() and not self._lost
                    and self.telemetry.link_lost(now, self.clock.time_scale,
                                                 self.watchdogs.heartbeat_timeout_s)):
                age = self.telemetry.heartbeat_age_s(now, self.clock.time_scale)
                link_age = self.telemetry.link_age_s(now, self.clock.time_scale)
                self._lost = True
                event = self.lifecycle.on_link_lost()
                self._event(event or "heartbeat lost", age_s=round(age, 2),
                            link_age_s=round(link_age, 2))
            await self.clock.sleep(period_s)

    # -- connection and set-up ---------------------------------------------------------------

    async def wait_connected(self) -> None:
        timeout_wall = self.clock.wall_duration_s(self.watchdogs.connect_timeout_s)
        try:
            await asyncio.wait_for(self._connected.wait(), timeout_wall)
        except TimeoutError:
            heard = sorted(self.telemetry.wrong_sysids)
            hint = (f"; heard autopilot sysid {', '.join(map(str, heard))} instead"
                    if heard else "")
            dropped = self.signing_rejects
            if any(dropped.values()):
                hint += (f"; dropped {dropped['unsigned']} unsigned and "
                         f"{dropped['bad_signature']} badly signed frames")
            contended = self.link.stats.peer_contended if self.link is not None else 0
            if contended:
                hint += (f"; ignored {contended} frames of sysid {self.config.sysid} from "
                         "another address than the link's peer")
            raise VehicleUnreachableError(
                f"{self.name} at {self.config.link}: no HEARTBEAT from sysid "
                f"{self.config.sysid} within {self.watchdogs.connect_timeout_s:g} s{hint}"
            ) from None

    async def request_rates(self, rates_hz: dict[str, float]) -> dict[str, str]:
        """SET_MESSAGE_INTERVAL for each message; returns name -> result (ACKs checked)."""
        if self.dry_run:
            return {}
        results: dict[str, str] = {}
        for name, hz in rates_hz.items():
            msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}", None)
            if msg_id is None:
                results[name] = "unknown message"
                continue
            res = await self.commands.request_message_interval(int(msg_id), hz)
            results[name] = "no answer" if res.result is None else MavResult(res.result).name
            if not res.accepted:
                self._event("rate request not accepted", message=name, result=results[name])
        return results

    async def read_params(self, names: list[str], timeout_s: float = 1.0) -> dict[str, float]:
        """PARAM_REQUEST_READ each name (3 rounds, mission-time timeout, all names of a round
        at once); missing ones absent (an autopilot does not answer a name it lacks)."""
        out: dict[str, float] = {}
        loop = asyncio.get_running_loop()
        pending = list(dict.fromkeys(names))
        for _ in range(3):
            if not pending:
                break
            futs: dict[str, asyncio.Future[float | int]] = {}
            for name in pending:
                futs[name] = self._param_waiters[name] = loop.create_future()
                self._send(self.codec.encoder.param_request_read_encode(
                    self.config.sysid, 1, param_id_to_bytes(name), -1))
            await asyncio.wait(list(futs.values()), timeout=self.clock.wall_duration_s(timeout_s))
            for name, fut in futs.items():
                if fut.done() and not fut.cancelled():
                    out[name] = float(fut.result())
                elif self._param_waiters.get(name) is fut:
                    del self._param_waiters[name]
            pending = [n for n in pending if n not in out]
        return out
