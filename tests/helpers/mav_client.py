"""A small asyncio MAVLink peer for tests, on the project's own codec and UDP link.

It plays a ground station / companion: sends commands and setpoints, waits for messages
matching a predicate, records arrival times per message type for rate measurements.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import TYPE_MASK_VELOCITY_YAW_RATE
from companion.mavlink.udp import Address, UdpLink

Predicate = Callable[[MAVLinkMessage], bool]


class MavClient:
    """Test peer: ``await MavClient.open(remote=(host, port))``."""

    def __init__(self) -> None:
        self.link: UdpLink | None = None
        self.arrivals: defaultdict[str, list[float]] = defaultdict(list)
        self.messages: defaultdict[str, list[MAVLinkMessage]] = defaultdict(list)
        self._waiters: list[tuple[str, Predicate | None, asyncio.Future[MAVLinkMessage]]] = []
        self.keep = 200
        """Messages kept per type (arrival times are all kept)."""

    @classmethod
    async def open(cls, remote: Address | None = None, *, local_port: int = 0,
                   sysid: int = 255, compid: int = 190) -> MavClient:
        client = cls()
        client.link = await UdpLink.open(MavlinkCodec(sysid, compid), ("127.0.0.1", local_port),
                                         client._on_message, remote=remote, name="client")
        return client

    @property
    def port(self) -> int:
        assert self.link is not None and self.link.local_address is not None
        return self.link.local_address[1]

    @property
    def encoder(self) -> Any:
        assert self.link is not None
        return self.link.codec.encoder

    def close(self) -> None:
        if self.link is not None:
            self.link.close()

    def _on_message(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        kind = msg.get_type()
        self.arrivals[kind].append(time.monotonic())
        kept = self.messages[kind]
        kept.append(msg)
        if len(kept) > self.keep:
            del kept[: len(kept) - self.keep]
        still: list[tuple[str, Predicate | None, asyncio.Future[MAVLinkMessage]]] = []
        for want, pred, fut in self._waiters:
            if fut.done():
                continue
            if want == kind and (pred is None or pred(msg)):
                fut.set_result(msg)
            else:
                still.append((want, pred, fut))
        self._waiters = still

    def expect(self, kind: str, pred: Predicate | None = None,
               timeout_s: float = 10.0) -> asyncio.Future[MAVLinkMessage]:
        """Start waiting now for the next ``kind`` message for which ``pred`` holds.

        Register before sending the request that causes it, then await the result.
        """
        fut: asyncio.Future[MAVLinkMessage] = asyncio.get_running_loop().create_future()
        self._waiters.append((kind, pred, fut))
        return asyncio.ensure_future(asyncio.wait_for(fut, timeout_s))

    async def wait_for(self, kind: str, pred: Predicate | None = None,
                       timeout_s: float = 10.0) -> MAVLinkMessage:
        """The next message of ``kind`` (arriving after the call) for which ``pred`` holds."""
        return await self.expect(kind, pred, timeout_s)

    async def wait_until(self, cond: Callable[[], bool], timeout_s: float = 10.0,
                         poll_s: float = 0.02) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise TimeoutError("condition not met in time")
            await asyncio.sleep(poll_s)

    def send(self, msg: MAVLinkMessage) -> None:
        assert self.link is not None
        self.link.send(msg)

    def send_raw(self, data: bytes, addr: Address) -> None:
        assert self.link is not None and self.link._transport is not None
        self.link._transport.sendto(data, addr)

    async def command(self, target_system: int, command: int, *params: float,
                      use_int: bool = False, timeout_s: float = 3.0, target_component: int = 1,
                      frame: int = 0) -> MAVLinkMessage:
        """Send COMMAND_LONG (or COMMAND_INT) and wait for its COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        if use_int:
            x = 0 if not math.isfinite(p[4]) else int(p[4])
            y = 0 if not math.isfinite(p[5]) else int(p[5])
            msg = mavlink2.MAVLink_command_int_message(target_system, target_component, frame,
                                                       command, 0, 0, p[0], p[1], p[2], p[3],
                                                       x, y, p[6])
        else:
            msg = mavlink2.MAVLink_command_long_message(target_system, target_component, command,
                                                        0, *p)
        waiter = self.expect("COMMAND_ACK", lambda m: int(m.command) == command, timeout_s)
        self.send(msg)
        return await waiter

    async def available_modes(self, target_system: int, timeout_s: float = 3.0
                              ) -> tuple[int, list[MAVLinkMessage]]:
        """REQUEST_MESSAGE(AVAILABLE_MODES, 0 = all): the ACK's result and the modes that came
        (sorted by mode_index; empty unless ACCEPTED)."""
        got: dict[int, MAVLinkMessage] = {}
        done = asyncio.get_running_loop().create_future()

        def collect(m: MAVLinkMessage) -> bool:
            got[int(m.mode_index)] = m
            if len(got) >= int(m.number_modes) and not done.done():
                done.set_result(None)
            return False

        self._waiters.append(("AVAILABLE_MODES", collect, asyncio.get_running_loop()
                              .create_future()))
        ack = await self.command(target_system, mavlink2.MAV_CMD_REQUEST_MESSAGE,
                                 float(mavlink2.MAVLINK_MSG_ID_AVAILABLE_MODES), 0.0)
        if int(ack.result) == mavlink2.MAV_RESULT_ACCEPTED:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(done, timeout_s)
        return int(ack.result), [got[i] for i in sorted(got)]
    async def request_rates(self, target_system: int, rates_hz: dict[str, float]) -> None:
        """SET_MESSAGE_INTERVAL for each message (mission Hz, 0 = off), as a ground station
        asks an ArduPilot for what it reads (ArduCopter streams nothing by default)."""
        for name, hz in rates_hz.items():
            msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
            interval_us = 1e6 / hz if hz > 0 else -1
            ack = await self.command(target_system, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                                     msg_id, interval_us)
            assert int(ack.result) == mavlink2.MAV_RESULT_ACCEPTED, (name, ack)

    def heartbeat(self, mav_type: int = mavlink2.MAV_TYPE_GCS) -> None:
        self.send(mavlink2.MAVLink_heartbeat_message(mav_type, mavlink2.MAV_AUTOPILOT_INVALID,
                                                     0, 0, 0, 3))

    def setpoint(self, target_system: int, *, type_mask: int, frame: int = 1, x: float = 0.0,
                 y: float = 0.0, z: float = 0.0, vx: float = 0.0, vy: float = 0.0,
                 vz: float = 0.0, yaw: float = 0.0, yaw_rate: float = 0.0) -> None:
        self.send(mavlink2.MAVLink_set_position_target_local_ned_message(
            0, target_system, 1, frame, type_mask, x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, yaw,
            yaw_rate))


async def stream_setpoints(client: MavClient, target_system: int, period_s: float,
                           stop: asyncio.Event, **fields: Any) -> int:
    """Send the same setpoint every ``period_s`` wall seconds until ``stop``; returns the count."""
    n = 0
    while not stop.is_set():
        client.setpoint(target_system, **fields)
        n += 1
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), period_s)
    return n


def velocity_stream(client: MavClient, target_system: int, period_s: float = 0.05,
                    vx_m_s: float = 1.0) -> tuple[asyncio.Event, asyncio.Task[int]]:
    """``stream_setpoints`` of a velocity + yaw-rate setpoint (vx only) as a task; set the
    event to end it."""
    stop = asyncio.Event()
    return stop, asyncio.create_task(stream_setpoints(
        client, target_system, period_s, stop, type_mask=TYPE_MASK_VELOCITY_YAW_RATE,
        vx=vx_m_s))
