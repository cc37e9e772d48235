"""The stub server: links, message dispatch, the command protocol and offboard setpoints, the
mission-clock loop that advances physics and emits telemetry, and its close. The other small
protocols: ``sim.stub.services``; the process around it: ``sim.stub.process``.

Everything runs on one asyncio loop. Incoming input is checked before it reaches the vehicle
core; whatever is wrong is counted by reason in summary.json and dropped, never raised.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from companion.clock import MissionClock
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import (
    MavCmd,
    MavResult,
    MavSeverity,
    MavType,
    MsgId,
)
from companion.mavlink.udp import Address, UdpLink
from sim.stub.build import make_airframe, make_params, make_personality, make_signing
from sim.stub.config import StartState, StubConfig
from sim.stub.groundtruth import (
    SUMMARY_FILE,
    TRUTH_FILE,
    RunSummary,
    TruthWriter,
    last_truth_row,
    write_summary,
)
from sim.stub.modes import NavMode
from sim.stub.personality import CommandRequest
from sim.stub.services import ProtocolServices
from sim.stub.setpoint import SetpointRejectedError, parse_local_ned_setpoint
from sim.stub.telemetry import StreamTable, TelemetryBuilder
from sim.stub.vehicle import ModeTransition, VehicleCore

HOUSEKEEPING_S = 0.1
"""Longest mission time between two wake-ups (failsafe timers, with every stream off)."""
STALL_WALL_S = 0.05
"""Running this much (wall s) later than planned means the process was not scheduled."""
DRAIN_PASSES = 64
"""Event-loop passes given to queued input after a stall (one datagram each, at most)."""
STATUSTEXT_MIN_GAP_S = 1.0
"""Mission seconds between two STATUSTEXTs of the same text (bad input must not flood)."""
MAX_INTERVAL_US = 100_000_000


class StubServer(ProtocolServices):
    """One stub vehicle on its links."""

    def __init__(self, config: StubConfig) -> None:
        self.config = config
        self.clock = MissionClock(config.epoch_utc, config.time_scale)
        self.personality = make_personality(config.autopilot, config.airframe, config.firmware)
        self.params = make_params(config, self.personality)
        """Each link's default streams: the firmware's, with the ``--rate`` overrides."""
        start_t = self.clock.mission_time_s()
        core_params = self.personality.vehicle_params(self.params)
        pose = config
        if config.resume_flight and config.log_dir is not None:
            last = last_truth_row(config.log_dir / TRUTH_FILE)
            pose = replace(config, start=StartState(last.x_m, last.y_m, last.h_m, last.psi_rad))
        self.vehicle = VehicleCore(
            airframe=make_airframe(pose, core_params), params=core_params,
            personality=self.personality,
            home_x_m=config.start.x_m, home_y_m=config.start.y_m, wind_m_s=config.wind_m_s,
            step_s=config.physics_step_s, start_t_s=start_t,
            frozen_until_offboard=config.frozen_until_offboard,
            refuse_offboard=config.refuse_offboard, arm_delay_s=config.arm_delay_s)
        self.telemetry = TelemetryBuilder(self.vehicle, self.personality, config.origin,
                                          config.airframe, config.sysid)
        self.vehicle.home_alt_amsl_m = self.telemetry.home_alt_m
        self.vehicle.origin = config.origin
        self.summary = RunSummary()
        self.links: list[UdpLink] = []
        self.streams: dict[int, StreamTable] = {}
        self.default_rates_hz: dict[int, dict[int, float]] = {}
        """Each link's boot-time rates (what SET_MESSAGE_INTERVAL 0 goes back to)."""
        self.truth: TruthWriter | None = None
        if config.log_dir is not None:
            self.truth = TruthWriter(config.log_dir / TRUTH_FILE, config.name,
                                     1.0 / config.truth_rate_hz,
                                     append=config.resume_flight,
                                     fdm_state=getattr(self.vehicle.airframe, "fdm_state",
                                                       None))
            self.vehicle.on_step = self.truth.on_step
        self.vehicle.on_mode_change = self._on_mode_change
        if config.resume_flight:
            self.vehicle.resume_in_flight()
        self.vehicle.on_statustext = self._on_statustext
        self._last_text_t: dict[str, float] = {}
        self._wake = asyncio.Event()
        self.coalesce = config.coalesce
        self._catching_up = False
        """After a stall of this process, until the input that waited meanwhile is read: the
        physics catches up without judging the input's age (``_dispatch``)."""
        self._handlers: dict[str, Callable[[MAVLinkMessage, Address, UdpLink], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
        }

    # -- lifecycle -------------------------------------------------------------------------

    async def open(self) -> None:
        c = self.config
        signing = make_signing(c)
        api = await UdpLink.open(MavlinkCodec(c.sysid, c.compid, signing=signing), c.api_bind,
                                 self._dispatch, remote=c.api_remote, name="api")
        self.links.append(api)
        if c.gcs_bind is not None:
            gcs = await UdpLink.open(MavlinkCodec(c.sysid, c.compid, signing=signing),
                                     c.gcs_bind, self._dispatch,
                                     remote=c.gcs_remote, name="gcs")
            self.links.append(gcs)
        self.setup_streams()

    def setup_streams(self) -> None:
        """Each link's boot-time streams (once its links are in ``self.links``)."""
        c = self.config
        for link in self.links:
            rates = {**self.personality.default_rates_hz(link.name), **c.rates_hz}
            self.default_rates_hz[id(link)] = rates
            self.streams[id(link)] = StreamTable.from_rates(rates)

    def ready_line(self) -> str:
        ports = [link.local_address[1] if link.local_address else 0 for link in self.links]
        gcs = ports[1] if len(ports) > 1 else 0
        return f"READY {self.config.sysid} api={ports[0]} gcs={gcs}"

    async def run(self, stop: asyncio.Event) -> None:
        """The mission-clock loop: advance physics, emit what is due, sleep to the next event."""
        while not stop.is_set():
            if self._stalled():
                # This process was stalled (the machine's scheduler): read what arrived
                # meanwhile before judging the setpoints' age, as PX4's receiving thread
                # would have (asyncio reads one datagram per loop pass).
                self._catching_up = True
                for _ in range(DRAIN_PASSES):
                    await asyncio.sleep(0)
            self._catching_up = False
            now = self.clock.mission_time_s()
            self.advance(now, True)
            next_t = self.tick(now)
            self._wake.clear()
            delay = self.clock.wall_delay_s(next_t)
            # A timer that sets the event, not asyncio.wait_for: no task per pass (PX4's
            # ONBOARD rates wake this loop a few hundred times per mission second).
            timer = asyncio.get_running_loop().call_later(max(delay, 0.0), self._wake.set)
            await self._wake.wait()
            timer.cancel()

    def advance(self, t_s: float, judge: bool) -> None:
        """Bring the physics up to mission time ``t_s`` (a host of many vehicles replaces
        this with one batched step of all of them: ``sim.stub.host``)."""
        self.vehicle.advance_to(t_s, judge=judge)

    def tick(self, now: float) -> float:
        """One pass of the loop once the physics is at ``now``: send the streams that are due;
        returns the mission time of the next thing due (stream, offboard timeout, or
        HOUSEKEEPING_S at the latest)."""
        t = self.vehicle.t_s
        next_t = t + HOUSEKEEPING_S
        outages = self.config.telemetry_outages
        silent = bool(outages) and any(a <= t < a + d for a, d in outages)
        builders = self.telemetry.builders
        values_of = self.telemetry.values
        built: dict[int, MAVLinkMessage | None] = {}  # one state: one message for every link
        values: dict[int, tuple[Any, ...]] = {}
        for link in self.links:
            table = self.streams[id(link)]
            mute = silent and link is self.links[0]  # outages are on the API link
            batch: list[MAVLinkMessage] | None = [] if self.coalesce else None
            # Due on mission time, not on the physics grid: a stream faster than the
            # physics step (PX4 ONBOARD ATTITUDE 100 Hz) repeats the latest state.
            for msg_id in table.due(now):
                if mute:
                    continue
                if batch is None and msg_id in values_of:
                    # the hot streams packed from their values: no message object
                    if msg_id not in values:
                        values[msg_id] = values_of[msg_id]()
                    link.send_values(msg_id, values[msg_id])
                    continue
                if msg_id not in built:
                    builder = builders.get(msg_id)
                    built[msg_id] = builder() if builder is not None else None
                msg = built[msg_id]
                if msg is None:
                    continue
                if batch is None:
                    link.send(msg)
                else:
                    batch.append(msg)
            if batch:
                link.send_batch(batch)
            due = table.next_time_s()
            if due is not None:
                next_t = min(next_t, due)
        if self.vehicle.mode is NavMode.OFFBOARD and self.vehicle.setpoint_t_s is not None:
            # wake exactly when the offboard signal would time out
            deadline = (self.vehicle.setpoint_t_s + self.vehicle.params.get("COM_OF_LOSS_T")
                        + 1e-6)
            if deadline > t:
                next_t = min(next_t, deadline + self.config.physics_step_s)
        return next_t

    def _stalled(self) -> bool:
        """The physics lags mission time by more than a loop pass explains (it sleeps at most
        HOUSEKEEPING_S): this process was not scheduled for over STALL_WALL_S, asleep or in the
        middle of a pass (the machine's scheduler)."""
        lag_s = self.clock.mission_time_s() - self.vehicle.t_s
        return lag_s > (HOUSEKEEPING_S + self.config.physics_step_s
                        + STALL_WALL_S * self.clock.time_scale)

    def close(self, *, advance: bool = True) -> None:
        """Bring the physics to now (unless the caller did: a host advances all its vehicles
        once, then closes each), close the links and the truth file, write the summary."""
        if advance:
            self.advance(self.clock.mission_time_s(), True)
        for link in self.links:
            link.close()
        if self.truth is not None:
            self.truth.close()
        if self.config.log_dir is not None:
            write_summary(self.config.log_dir / SUMMARY_FILE, self.summary_payload())

    def summary_payload(self) -> dict[str, Any]:
        for link in self.links:
            for reason, n in link.stats.rejects.items():
                self.summary.rejected[f"{link.name}:{reason}"] = n
        v = self.vehicle
        s = v.state()
        return self.summary.to_dict({
            "sysid": self.config.sysid, "vehicle": self.config.name,
            "autopilot": self.config.autopilot, "airframe": self.config.airframe,
            "time_scale": self.config.time_scale, "end_t_s": v.t_s,
            "mode_transitions": [t.__dict__ for t in v.transitions],
            "offboard_loss_events": [f.__dict__ for f in v.failsafes
                                     if f.kind == "offboard_loss"],
            "failsafe_events": [f.__dict__ for f in v.failsafes],
            "fence_breach_t_s": list(v.fence_breaches),
            "guided_timeouts": len(v.guided_timeouts),
            "guided_timeout_t_s": list(v.guided_timeouts),
            "final_state": {"x_m": s.x_m, "y_m": s.y_m, "h_m": s.h_m, "psi_rad": s.psi_rad,
                            "airspeed_m_s": s.airspeed_m_s, "armed": v.armed,
                            "mode": self.personality.mode_name(v.mode),
                            "finite": all(math.isfinite(x) for x in
                                          (s.x_m, s.y_m, s.h_m, s.psi_rad, s.airspeed_m_s))},
            "links": {link.name: {"datagrams_in": link.stats.datagrams_in,
                                  "messages_in": link.stats.messages_in,
                                  "datagrams_out": link.stats.datagrams_out,
                                  "handler_errors": link.stats.handler_errors}
                      for link in self.links},
        })

    # -- events from the vehicle -------------------------------------------------------------

    def _broadcast(self, msg: MAVLinkMessage) -> None:
        for link in self.links:
            link.send(msg)

    def _on_mode_change(self, event: ModeTransition) -> None:
        # PX4 shows a mode change in the next HEARTBEAT; send that HEARTBEAT now.
        self._broadcast(self.telemetry.heartbeat())

    def _on_statustext(self, severity: int, text: str) -> None:
        t = self.vehicle.t_s
        last = self._last_text_t.get(text)
        if last is not None and t - last < STATUSTEXT_MIN_GAP_S and severity > MavSeverity.CRITICAL:
            return
        self._last_text_t[text] = t
        self._broadcast(mavlink2.MAVLink_statustext_message(severity, text.encode()[:50]))

    # -- dispatch ----------------------------------------------------------------------------

    def _reject(self, reason: str) -> None:
        self.summary.rejected[reason] += 1

    def _targets_us(self, msg: MAVLinkMessage, with_component: bool = True) -> bool:
        """Target check (own sysid or broadcast; autopilot compid or broadcast); counts misses."""
        target_system = int(getattr(msg, "target_system", 0))
        if target_system not in (0, self.config.sysid):
            self._reject("other_system")
            return False
        if with_component:
            target_component = int(getattr(msg, "target_component", 0))
            if target_component not in (0, self.config.compid):
                self._reject("other_component")
                return False
        return True

    def _dispatch(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        kind = msg.get_type()
        self.summary.received[kind] += 1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.config.sysid, self.config.compid):
            self._reject("own_id_echo")  # our own id coming back: a loop or an impostor
            return
        handler = self._handlers.get(kind)
        if handler is None:
            return
        # Bring the physics up to now so the input acts at the right mission time. The first
        # input after a stall of ours catches up without judging the input's age: the
        # setpoints that waited in the socket meanwhile are read before the loop judges.
        if self._stalled():
            self._catching_up = True
        self.advance(self.clock.mission_time_s(), not self._catching_up)
        handler(msg, addr, link)

    def _on_heartbeat(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if int(msg.type) == MavType.GCS:
            self.vehicle.on_gcs_heartbeat()

    # -- commands ----------------------------------------------------------------------------

    def _on_command_long(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if not self._targets_us(msg):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        self._command(CommandRequest(int(msg.command), params, msg.get_srcSystem(),
                                     msg.get_srcComponent()), addr, link)

    def _on_command_int(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if not self._targets_us(msg):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                  msg.z)
        self._command(CommandRequest(int(msg.command), params, msg.get_srcSystem(),
                                     msg.get_srcComponent(), is_int=True, frame=int(msg.frame)),
                      addr, link)

    def _command(self, req: CommandRequest, addr: Address, link: UdpLink) -> None:
        follow_ups: list[MAVLinkMessage] = []
        result = self.personality.handle_command(req, self.vehicle)
        if result is None and req.command == MavCmd.REQUEST_MESSAGE and _as_int(
                req.params[0]) == MsgId.AVAILABLE_MODES:
            result, follow_ups = self._available_modes(req.params[1])
        elif result is None:
            result, follow_up = self._link_command(req, link)
            follow_ups = [] if follow_up is None else [follow_up]
        self.summary.command(req.command, MavResult(result).name, self.vehicle.t_s)
        ack = mavlink2.MAVLink_command_ack_message(req.command, int(result), 0, 0,
                                                   req.source_system, req.source_component)
        link.send_to(ack, addr)
        for msg in follow_ups:
            link.send_to(msg, addr)

    def _available_modes(self, index_param: float) -> tuple[MavResult, list[MAVLinkMessage]]:
        """REQUEST_MESSAGE(AVAILABLE_MODES, index): 0 all, else the 1-based index."""
        modes = self.personality.available_modes()
        if modes is None:
            return self.personality.unknown_message_result, []
        index = _as_int(index_param)
        total = len(modes)
        if index is None or not 0 <= index <= total:
            # PX4 AVAILABLE_MODES.hpp request_message returns false (nothing sent); an
            # ArduPilot accepts and sends nothing (send_available_modes)
            return (MavResult.FAILED if self.personality.name == "px4"
                    else MavResult.ACCEPTED), []
        picked = range(1, total + 1) if index == 0 else (index,)
        return MavResult.ACCEPTED, [mavlink2.MAVLink_available_modes_message(
            total, i, modes[i - 1].standard_mode, modes[i - 1].custom_mode,
            modes[i - 1].properties, modes[i - 1].name.encode()) for i in picked]

    def _link_command(
            self, req: CommandRequest, link: UdpLink) -> tuple[MavResult, MAVLinkMessage | None]:
        """Commands PX4's mavlink module answers itself (per link)."""
        p = req.params
        cmd = req.command
        if cmd == MavCmd.SET_MESSAGE_INTERVAL:
            msg_id = _as_int(p[0])
            interval_us = _as_int(p[1])
            if (msg_id is None or interval_us is None or msg_id not in self.telemetry.builders
                    or msg_id == MsgId.AUTOPILOT_VERSION
                    or not -1 <= interval_us <= MAX_INTERVAL_US):
                return MavResult.DENIED, None
            table = self.streams[id(link)]
            if interval_us == -1:
                interval_s: float | None = None
            elif interval_us == 0:
                rate = self.default_rates_hz[id(link)].get(msg_id, 0.0)
                interval_s = 1.0 / rate if rate > 0 else None
            else:
                interval_s = interval_us * 1e-6
            table.set_interval(msg_id, interval_s, self.vehicle.t_s)
            self._wake.set()
            return MavResult.ACCEPTED, None
        if cmd == MavCmd.GET_MESSAGE_INTERVAL:
            msg_id = _as_int(p[0])
            if msg_id is None or not 0 <= msg_id <= 0xFFFFFF:
                return MavResult.DENIED, None
            interval = self.streams[id(link)].intervals_s.get(msg_id)
            if msg_id not in self.telemetry.builders:
                interval_us = 0
            else:
                interval_us = -1 if interval is None else round(interval * 1e6)
            return MavResult.ACCEPTED, mavlink2.MAVLink_message_interval_message(
                msg_id & 0xFFFF, interval_us)
        if cmd == MavCmd.REQUEST_MESSAGE:
            msg_id = _as_int(p[0])
            builder = self.telemetry.builders.get(msg_id) if msg_id is not None else None
            if builder is None:
                return self.personality.unknown_message_result, None
            msg = builder()
            return (MavResult.ACCEPTED, msg) if msg is not None else (MavResult.FAILED, None)
        if cmd == MavCmd.REQUEST_AUTOPILOT_CAPABILITIES:
            if _as_int(p[0]) != 1:
                return MavResult.DENIED, None
            return MavResult.ACCEPTED, self.telemetry.autopilot_version()
        return MavResult.UNSUPPORTED, None

    def _on_set_mode(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if not self._targets_us(msg, with_component=False):
            return
        mode = self.personality.mode_from_set_mode(int(msg.base_mode), int(msg.custom_mode))
        if mode is None:
            self._reject("set_mode_unknown")
            return
        result = self.vehicle.request_mode(mode)
        self.summary.command(11, f"SET_MODE_{MavResult(result).name}", self.vehicle.t_s)

    # -- offboard ----------------------------------------------------------------------------

    def _on_setpoint(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if not self._targets_us(msg):
            return
        v = self.vehicle
        s = v.state()
        yaw_ned = math.pi / 2 - s.psi_rad  # BODY_NED rotation; wrapping not needed for cos/sin
        try:
            setpoint = parse_local_ned_setpoint(msg, yaw_ned, v.home_x_m, v.home_y_m)
        except SetpointRejectedError as exc:
            self._reject(f"setpoint_{exc.reason}")
            if exc.reason.startswith("unsupported") or exc.reason in ("invalid",
                                                                      "body_position"):
                v.statustext_warning(exc.text)
            return
        used, reason = self.personality.filter_setpoint(setpoint, v)
        if reason is not None:
            # ignored by this autopilot (used None: not even proof of life)
            self._reject(f"setpoint_{reason}")
        if used is not None:
            v.on_setpoint(used)

def _as_int(value: float) -> int | None:
    if not math.isfinite(value) or abs(value) > 2**31:
        return None
    return round(value)
