"""Commanding one vehicle over pymavlink (a part of companion.vehicle.session.VehicleSession):
setpoints the adapter's way, the commands an adapter asks for (course, speed, altitude) in the
background, one in flight per kind, their ACKs checked and refusals logged; the hold watchdog
of paths the autopilot holds without a stream (``watchdogs.command_hold_s``), mode requests,
arming a stub and the end of the mission."""
from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable
from typing import Any

from companion.adapters import CommandSpec, Setpoint, VehicleContext
from companion.clock import MissionClock
from companion.config.companion import OffboardConfig, WatchdogConfig
from companion.config.geo import GeoOrigin
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.enums import (
    MavCmd,
    MavLandedState,
    MavResult,
    MavSeverity,
)
from companion.vehicle.commands import CommandClient, CommandResult
from companion.vehicle.common import SessionCommon
from companion.vehicle.lifecycle import Phase

COMMAND_ACK_TIMEOUT_S = 1.0
"""Mission seconds a held-value command may wait for its ACK before it is sent again."""


class SessionCommanding(SessionCommon):
    """Setpoints, commands and mode requests of a VehicleSession (its fields)."""

    index: int
    origin: GeoOrigin
    clock: MissionClock
    offboard: OffboardConfig
    watchdogs: WatchdogConfig
    dry_run: bool
    commands: CommandClient
    codec: MavlinkCodec
    setpoints_sent: int
    command_refusals: int
    holds_commanded: int
    unsupported_channels: set[str]
    _tasks: list[asyncio.Task[Any]]
    _mode_task: asyncio.Task[Any] | None
    _in_flight: dict[str, tuple[CommandSpec, float, asyncio.Future[int]]]
    _refusals: dict[str, str]
    _stale_since_s: float | None
    _hold_commanded: bool
    _send: Callable[[MAVLinkMessage], bool]

    def context(self) -> VehicleContext:
        return VehicleContext(
            t_s=self.clock.mission_time_s(), encoder=self.codec.encoder,
            target_system=self.config.sysid,
            time_boot_ms=int(self.clock.mission_time_s() * 1000) & 0xFFFFFFFF,
            telemetry=self.telemetry, origin_alt_amsl_m=self.origin.alt_m,
            in_control_mode=self.in_control)

    def send_setpoint(self, setpoint: Setpoint) -> dict[str, Any] | None:
        """Send this tick's setpoint the adapter's way; returns what was (in dry-run: would
        have been) sent, for the tick log, or None when nothing could be sent."""
        out = self.adapter.output(setpoint, self.context())
        if self.dry_run:
            for spec in out.commands:
                self.adapter.command_result(spec, MavResult.ACCEPTED)
            return {"dry_run": True, **out.record}
        # A command path may have nothing due this tick; a stream path must send its stream.
        ok = (not out.stream and not out.commands
              and self.adapter.stale_action == "hold-after-timeout")
        for msg in out.stream:
            ok = self._send(msg) or ok
        for spec in out.commands:
            ok = self._command(spec) or ok
        if ok:
            self.setpoints_sent += 1
        return out.record if ok else None

    def _command(self, spec: CommandSpec) -> bool:
        """Send ``spec`` now (a newer value of a kind supersedes one still waiting for its
        ACK); the ACK's result, or its absence within ``COMMAND_ACK_TIMEOUT_S``, goes back to
        the adapter, which re-sends only what got no answer (its refusal policy)."""
        fut = self.commands.fire(spec.command, *spec.params, frame=spec.frame)
        self._in_flight[spec.key] = (spec, self.clock.mission_time_s(), fut)
        fut.add_done_callback(functools.partial(self._command_done, spec))
        return True

    def _command_done(self, spec: CommandSpec, fut: asyncio.Future[int]) -> None:
        if fut.cancelled():
            return  # superseded by a newer value of the same kind
        current = self._in_flight.get(spec.key)
        if current is not None and current[2] is fut:
            del self._in_flight[spec.key]
        code = fut.result()
        note = self.adapter.command_result(spec, code)
        self._note_result(spec, _result_name(code), note)
        if code == MavResult.UNSUPPORTED and spec.key in getattr(self.adapter, "unsupported",
                                                                 {spec.key}):
            self._channel_unsupported(spec)

    def _note_result(self, spec: CommandSpec, name: str, note: str | None = None) -> None:
        if name != "ACCEPTED":
            self.command_refusals += 1
        if self._refusals.get(spec.key, "ACCEPTED") != name:  # log changes, not every send
            fields: dict[str, Any] = {"command": spec.command,
                                      "params": [round(v, 3) for v in spec.params]}
            if note is not None:
                fields["note"] = note
            self._event(f"{spec.key} command {name}", **fields)
        self._refusals[spec.key] = name

    def _channel_unsupported(self, spec: CommandSpec) -> None:
        """The autopilot lacks one of this path's channels: the guidance cannot be flown
        through it, so stop commanding the vehicle and hand it to the hold mode (once). The
        pre-flight of this session refuses the adapter from now on."""
        first = not self.unsupported_channels
        self.unsupported_channels.add(spec.key)
        if not first or self.lifecycle.phase in (Phase.ENDED, Phase.TAKEN_OVER):
            return
        commanded = self.lifecycle.commanded  # (never one a pilot flies)
        self.lifecycle.end()
        self._event("command path unsupported: no longer commanding", channel=spec.key,
                    command=spec.command, mode=self.profile.hold_mode)
        self.announce(f"{spec.key} command unsupported: hold", MavSeverity.WARNING)
        if commanded and self.in_control and not self.dry_run:
            self._tasks.append(asyncio.create_task(self._set_mode(self.profile.hold_mode),
                                                   name=f"{self.name}-unsupported-hold"))

    def _expire_commands(self, t_s: float) -> None:
        for key, (spec, sent_s, fut) in list(self._in_flight.items()):
            if t_s - sent_s > COMMAND_ACK_TIMEOUT_S and not fut.done():
                del self._in_flight[key]
                fut.cancel()
                self.adapter.command_result(spec, None)
                self._note_result(spec, "NO_ANSWER")

    def on_tick(self, t_s: float, sending: bool) -> None:
        """Every tick, after the lifecycle's decision: command ACK timeouts and the hold
        watchdog of command paths."""
        self._expire_commands(t_s)
        if sending or self.dry_run:
            self._stale_since_s = None
            self._hold_commanded = False
            return
        if self.adapter.stale_action != "hold-after-timeout" or not self.in_control:
            return
        if self.lifecycle.phase != Phase.PAUSED:
            return
        if self._stale_since_s is None:
            self._stale_since_s = t_s
        if (not self._hold_commanded
                and t_s - self._stale_since_s >= self.watchdogs.command_hold_s):
            self._hold_commanded = True
            self.holds_commanded += 1
            self._event("stale data: commanding hold", mode=self.profile.hold_mode)
            self.announce("stale data: hold", MavSeverity.WARNING)
            self._tasks.append(asyncio.create_task(self._set_mode(self.profile.hold_mode),
                                                   name=f"{self.name}-hold"))

    async def _set_mode(self, custom_mode: int) -> CommandResult:
        cmd = self.profile.set_mode(custom_mode, armed=self.telemetry.armed)
        return await self.commands.command_long(cmd.command, *cmd.params)

    def request_offboard(self) -> None:
        """Ask for the control mode in the background (the vehicle is armed and airborne:
        the lifecycle streams and requests only then)."""
        if self.dry_run or (self._mode_task is not None and not self._mode_task.done()):
            return
        self._mode_task = asyncio.create_task(self._enter_offboard(),
                                              name=f"{self.name}-offboard")

    def request_arm(self) -> None:
        """Arm a stub that is in the air but disarmed (a frozen air start), in the
        background. Only for ``stub: true`` with ``offboard.auto_arm``; never on the ground
        (the launcher's ground operator arms and takes off: sim/fleet/ground.py)."""
        if (self.dry_run or not self.config.stub or not self.offboard.auto_arm
                or self.telemetry.landed_state != MavLandedState.IN_AIR
                or (self._mode_task is not None and not self._mode_task.done())):
            return
        self._mode_task = asyncio.create_task(self._arm(), name=f"{self.name}-arm")

    async def _arm(self) -> None:
        res = await self.commands.command_long(MavCmd.COMPONENT_ARM_DISARM, 1)
        self._event("arm", result=_result_name(res.result))
        await self.clock.sleep(self.offboard.retry_interval_s)  # no faster retries

    async def _enter_offboard(self) -> None:
        res = await self._set_mode(self.profile.control_mode)
        self._event(f"{self.profile.control_mode_name} requested",
                    result=_result_name(res.result), attempt=self.lifecycle.requests)

    async def operator_hold(self) -> None:
        """An operator's hold: stop guiding, command the hold mode, wait for resume."""
        commanded = self.lifecycle.commanded  # (never one a pilot flies)
        event = self.lifecycle.operator_hold()
        if event is None:
            return
        if self.dry_run or not commanded:
            self._event(event, result="not commanded")
            return
        res = await self._set_mode(self.profile.hold_mode)
        self._event(event, result=_result_name(res.result))
        self.announce("operator hold")

    async def end_of_mission(self, action: str) -> None:
        """Stop streaming and carry out the end-of-mission action on commanded vehicles."""
        commanded = self.lifecycle.commanded  # (never one a pilot flies)
        self.lifecycle.end()
        if self.dry_run or not commanded or action == "none":
            self._event("end of mission", action="none" if not commanded else action)
            return
        if action == "hold":
            res = await self._set_mode(self.profile.hold_mode)
        else:
            res = await self.commands.command_long(MavCmd.NAV_RETURN_TO_LAUNCH)
        self._event("end of mission", action=action, result=_result_name(res.result))
        self.announce(f"end of mission: {action}")


def _result_name(result: int | None) -> str:
    if result is None:
        return "no answer"
    try:
        return MavResult(result).name
    except ValueError:
        return str(result)
