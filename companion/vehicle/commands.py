"""The MAVLink command protocol from the companion's side: COMMAND_LONG -> COMMAND_ACK.

:class:`CommandClient` sends a COMMAND_LONG and matches its COMMAND_ACK the way MAVSDK does:
same command id, sent by the target, target fields 0 or ours. It resends after 0.5 s of mission
time (up to 3 retries, never below ``min_wall_timeout_s`` of wall time), waits up to 3 s after
IN_PROGRESS, and serializes calls with the same command id (an ACK names only the id). It owns
no link: it takes a ``send(msg) -> bool`` callable and the codec's ``encoder``, and the link's
owner feeds it every message with :meth:`CommandClient.on_message`. The rules: mavlink-notes 1.6."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from companion.clock import MissionClock, monotonic_s
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.enums import MavCmd, MavModeFlag, MavResult

DEFAULT_TIMEOUT_S = 0.5
DEFAULT_RETRIES = 3
IN_PROGRESS_TIMEOUT_S = 3.0
MIN_WALL_TIMEOUT_S = 0.02
AUTOPILOT_COMPONENT = 1

SendFn = Callable[[MAVLinkMessage], bool]


@dataclass(frozen=True)
class CommandResult:
    """The outcome of one command.

    ``result`` is None when no ACK came at all; codes the project's :class:`MavResult` does
    not name (CANCELLED and later) are kept as plain ints. After IN_PROGRESS with no final
    answer in time, ``result`` stays IN_PROGRESS.
    """

    command: int
    result: MavResult | int | None
    attempts: int
    """COMMAND_LONGs sent (1 + retries used)."""
    elapsed_s: float
    """Mission seconds from the first send to the answer (or to giving up)."""
    progress: int | None = None
    """Last IN_PROGRESS percentage (0-100), None if none or unknown (255)."""
    result_param2: int = 0

    @property
    def accepted(self) -> bool:
        return self.result == MavResult.ACCEPTED

    @property
    def answered(self) -> bool:
        return self.result is not None

    @property
    def result_name(self) -> str:
        """``ACCEPTED``, ``DENIED``, ... ``NO_ANSWER`` (or ``RESULT_<n>`` for other codes)."""
        if self.result is None:
            return "NO_ANSWER"
        if isinstance(self.result, MavResult):
            return self.result.name
        return f"RESULT_{int(self.result)}"


@dataclass
class CommandStats:
    commands: int = 0
    sends: int = 0
    send_failures: int = 0
    """Sends the link refused (closed, reconnecting); the retry schedule carries on."""
    timeouts: int = 0
    """Commands that ended without any answer."""
    acks_matched: int = 0
    acks_unmatched: int = 0
    """ACKs for a command not pending (late duplicates, someone else's commands)."""
    acks_foreign: int = 0
    """ACKs from another system/component, or addressed to another requester."""
    acks_dropped: int = 0
    """Matched ACKs dropped because a pending command's queue was full (an ACK flood): the
    oldest go, so the newest answer (the final one after IN_PROGRESS) is always kept."""


def _result_of(code: int) -> MavResult | int:
    try:
        return MavResult(code)
    except ValueError:
        return code


MAX_QUEUED_ACKS = 16
"""ACKs queued for one pending command. An honest autopilot sends one per send (4 with the
retries) plus a few IN_PROGRESS; beyond that it is a flood, and only the newest matter."""


class _Pending:
    """One command waiting for its ACKs (several: IN_PROGRESS, then the final one)."""

    def __init__(self) -> None:
        self.acks: asyncio.Queue[MAVLinkMessage] = asyncio.Queue(maxsize=MAX_QUEUED_ACKS)

    def put(self, msg: MAVLinkMessage) -> bool:
        """Queue ``msg``; when full drop the oldest first. False if one was dropped."""
        dropped = False
        if self.acks.full():
            self.acks.get_nowait()
            dropped = True
        self.acks.put_nowait(msg)
        return not dropped


class CommandClient:
    """COMMAND_LONG sender with ACK matching, retries and mission-time timeouts (see module)."""

    def __init__(self, send: SendFn, encoder: Any, *, target_system: int,
                 target_component: int = AUTOPILOT_COMPONENT,
                 clock: MissionClock | None = None, time_scale: float | None = None,
                 timeout_s: float = DEFAULT_TIMEOUT_S, retries: int = DEFAULT_RETRIES,
                 in_progress_timeout_s: float = IN_PROGRESS_TIMEOUT_S,
                 min_wall_timeout_s: float = MIN_WALL_TIMEOUT_S) -> None:
        if clock is not None and time_scale is not None and time_scale != clock.time_scale:
            raise ValueError("give a clock or a time scale, not two different ones")
        scale = clock.time_scale if clock is not None else (time_scale or 1.0)
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"time scale must be finite and > 0, got {scale}")
        if retries < 0 or not (timeout_s > 0 and in_progress_timeout_s > 0):
            raise ValueError("retries must be >= 0 and timeouts > 0")
        self._send = send
        self._encoder = encoder
        self.target_system = int(target_system)
        self.target_component = int(target_component)
        self.time_scale = float(scale)
        self._clock = clock
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.in_progress_timeout_s = float(in_progress_timeout_s)
        self.min_wall_timeout_s = float(min_wall_timeout_s)
        self.stats = CommandStats()
        # Keyed by the command ids this client sends (a handful, chosen by the code, never by
        # what arrives), so these stay small; an ACK for any other id is only counted.
        self._pending: dict[int, _Pending] = {}
        self._locks: dict[int, asyncio.Lock] = {}
        self._fired: dict[int, asyncio.Future[int]] = {}

    # -- time --------------------------------------------------------------------------------

    def _mission_now_s(self) -> float:
        if self._clock is not None:
            return self._clock.mission_time_s()
        return monotonic_s() * self.time_scale

    def wall_timeout_s(self, mission_timeout_s: float) -> float:
        """Wall seconds a mission-time timeout lasts (floored at ``min_wall_timeout_s``)."""
        return max(mission_timeout_s / self.time_scale, self.min_wall_timeout_s)

    # -- ACKs --------------------------------------------------------------------------------

    @property
    def pending_commands(self) -> list[int]:
        return list(self._pending)

    def on_message(self, msg: MAVLinkMessage) -> None:
        """Feed every message from the link; COMMAND_ACKs for pending commands are taken."""
        if msg.get_type() != "COMMAND_ACK":
            return
        pending = self._pending.get(int(msg.command))
        fired = self._fired.get(int(msg.command))
        if pending is None and fired is None:
            self.stats.acks_unmatched += 1
            return
        if ((self.target_system != 0 and msg.get_srcSystem() != self.target_system)
                or (self.target_component != 0
                    and msg.get_srcComponent() != self.target_component)):
            self.stats.acks_foreign += 1
            return
        # extension fields: 0 (or absent, which decodes as 0) means "to whom it may concern"
        ack_ts = int(getattr(msg, "target_system", 0) or 0)
        ack_tc = int(getattr(msg, "target_component", 0) or 0)
        if ((ack_ts != 0 and ack_ts != int(self._encoder.srcSystem))
                or (ack_tc != 0 and ack_tc != int(self._encoder.srcComponent))):
            self.stats.acks_foreign += 1
            return
        self.stats.acks_matched += 1
        if pending is not None:
            if not pending.put(msg):
                self.stats.acks_dropped += 1
        elif fired is not None and int(msg.result) != MavResult.IN_PROGRESS:
            del self._fired[int(msg.command)]
            if not fired.done():
                fired.set_result(int(msg.result))

    # -- commands ----------------------------------------------------------------------------

    async def command_long(self, command: int, *params: float) -> CommandResult:
        """Send COMMAND_LONG ``command`` with up to 7 params (missing ones 0) and wait."""
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes 7 params, got {len(params)}")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        cmd = int(command)
        lock = self._locks.setdefault(cmd, asyncio.Lock())
        async with lock:
            return await self._run(cmd, p)

    async def command_int(self, command: int, frame: int, *params: float) -> CommandResult:
        """Send COMMAND_INT ``command`` in MAV_FRAME ``frame``: params 1-4, then x, y (degrees,
        sent as degE7) and z, as in COMMAND_LONG's param order; missing ones 0."""
        if len(params) > 7:
            raise ValueError(f"COMMAND_INT takes 7 params, got {len(params)}")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        cmd = int(command)
        lock = self._locks.setdefault(cmd, asyncio.Lock())
        async with lock:
            return await self._run(cmd, p, frame=int(frame))

    def fire(self, command: int, *params: float, frame: int | None = None
             ) -> asyncio.Future[int]:
        """Send a command whose newest value supersedes the older ones (held course, speed,
        altitude): no retries and no waiting for the previous ACK, so a slow ACK never holds
        back a new value. The future gets the result code of the first final ACK for this
        command id after the send (an ACK names only the id: it stands for the newest value);
        an older future still open is cancelled. The caller times out and re-sends."""
        if len(params) > 7:
            raise ValueError(f"a command takes 7 params, got {len(params)}")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        cmd = int(command)
        old = self._fired.pop(cmd, None)
        if old is not None and not old.done():
            old.cancel()
        fut: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        self._fired[cmd] = fut
        self.stats.commands += 1
        self.stats.sends += 1
        if not self._send(self._encode(cmd, p, 0, frame)):
            self.stats.send_failures += 1
        return fut

    def _encode(self, cmd: int, p: list[float], attempt: int, frame: int | None
                ) -> MAVLinkMessage:
        if frame is None:
            return self._encoder.command_long_encode(
                self.target_system, self.target_component, cmd, min(attempt, 255), *p)
        # COMMAND_INT has no confirmation field: a resend is the same message again.
        return self._encoder.command_int_encode(
            self.target_system, self.target_component, frame, cmd, 0, 0, p[0], p[1], p[2],
            p[3], round(p[4] * 1e7), round(p[5] * 1e7), p[6])

    async def _run(self, cmd: int, p: list[float], frame: int | None = None
                   ) -> CommandResult:
        self.stats.commands += 1
        pending = _Pending()
        self._pending[cmd] = pending
        start_s = self._mission_now_s()
        attempts = 0
        last: MAVLinkMessage | None = None
        progress: int | None = None
        try:
            while True:
                in_progress = last is not None and int(last.result) == MavResult.IN_PROGRESS
                if not in_progress:
                    if attempts > self.retries:
                        break
                    msg = self._encode(cmd, p, attempts, frame)
                    attempts += 1
                    self.stats.sends += 1
                    if not self._send(msg):
                        self.stats.send_failures += 1
                wait_s = self.in_progress_timeout_s if in_progress else self.timeout_s
                try:
                    ack = await asyncio.wait_for(pending.acks.get(), self.wall_timeout_s(wait_s))
                except TimeoutError:
                    if in_progress:
                        break  # no final answer in time: report the last IN_PROGRESS
                    continue
                last = ack
                if int(ack.result) != MavResult.IN_PROGRESS:
                    break
                raw = int(getattr(ack, "progress", 255) or 0)
                progress = None if raw == 255 else raw
        finally:
            with contextlib.suppress(KeyError):
                del self._pending[cmd]
        elapsed_s = self._mission_now_s() - start_s
        if last is None:
            self.stats.timeouts += 1
            return CommandResult(cmd, None, attempts, elapsed_s)
        return CommandResult(cmd, _result_of(int(last.result)), attempts, elapsed_s,
                             progress=progress,
                             result_param2=int(getattr(last, "result_param2", 0) or 0))

    # -- conveniences ------------------------------------------------------------------------

    async def arm(self, arm: bool = True) -> CommandResult:
        """COMPONENT_ARM_DISARM (never the force magic: pre-arm checks stay in charge)."""
        return await self.command_long(MavCmd.COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    async def request_message_interval(self, msg_id: int, hz: float) -> CommandResult:
        """SET_MESSAGE_INTERVAL: ``msg_id`` at ``hz`` (mission Hz; 0 turns the stream off).

        The interval goes out in µs of mission time, as the autopilot keeps its clock.
        """
        if not (math.isfinite(hz) and hz >= 0):
            raise ValueError(f"rate must be finite and >= 0 Hz, got {hz}")
        interval_us = -1 if hz == 0 else round(1e6 / hz)
        return await self.command_long(MavCmd.SET_MESSAGE_INTERVAL, float(msg_id),
                                       float(interval_us))

    async def request_message(self, msg_id: int) -> CommandResult:
        """REQUEST_MESSAGE: ask for one ``msg_id`` now (HOME_POSITION, AUTOPILOT_VERSION)."""
        return await self.command_long(MavCmd.REQUEST_MESSAGE, float(msg_id))

    async def set_mode_px4(self, main: int, sub: int = 0, *, armed: bool = False
                           ) -> CommandResult:
        """DO_SET_MODE with PX4's *unpacked* mode: param1 = CUSTOM_MODE_ENABLED (| SAFETY_ARMED
        when ``armed``, as MAVSDK does), param2 = main mode, param3 = sub mode (notes 0.3)."""
        base = MavModeFlag.CUSTOM_MODE_ENABLED
        if armed:
            base |= MavModeFlag.SAFETY_ARMED
        return await self.command_long(MavCmd.DO_SET_MODE, float(int(base)), float(main),
                                       float(sub))
