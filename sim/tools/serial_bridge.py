"""A UDP autopilot seen as a serial one: a pseudo-terminal relayed to a UDP MAVLink peer.

``python -m sim.serial_bridge --udp-remote HOST:PORT [--udp-bind HOST:PORT]`` opens a pty pair
(raw mode: no echo, no line editing), prints ``READY <slave-device-path>`` and relays:

* datagrams arriving on ``--udp-bind`` (from the stub) -> the pty, byte for byte;
* bytes written to the pty (by whoever opened the slave: the companion's serial link) -> parsed
  into MAVLink frames, each frame one datagram to ``--udp-remote`` (the stub's UDP decoder
  takes whole frames per datagram). Line noise between frames is counted and dropped.

The bridge keeps the slave side open itself, so a client may close and reopen the device. It
is all non-blocking asyncio and ends cleanly (exit 0, counters on stderr) on SIGINT/SIGTERM.
Point the stub's ``--api-remote`` at ``--udp-bind`` and ``--udp-remote`` at the stub's
``--api-bind``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import sys
import tty
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import cast

from companion.exit_codes import ExitCode
from companion.mavlink.serial_link import FdWriter
from companion.mavlink.stream import StreamParser
from companion.mavlink.udp import Address
from sim.net import LOOPBACK
from sim.stub.config import API_REMOTE_BASE, parse_address

PTY_BUFFER_BYTES = 4096
"""Datagrams queued for a slow or absent pty reader beyond the kernel's buffer (then dropped:
a serial line delivers nothing late)."""
READ_CHUNK_BYTES = 4096


@dataclass
class BridgeStats:
    datagrams_from_udp: int = 0
    bytes_to_pty: int = 0
    dropped_to_pty: int = 0
    bytes_from_pty: int = 0
    frames_to_udp: int = 0
    rejects: Counter[str] = field(default_factory=Counter)

    def line(self) -> str:
        rejects = ",".join(f"{k}={v}" for k, v in sorted(self.rejects.items())) or "none"
        return (f"serial_bridge: udp->pty {self.datagrams_from_udp} datagrams "
                f"{self.bytes_to_pty} bytes ({self.dropped_to_pty} dropped); pty->udp "
                f"{self.bytes_from_pty} bytes {self.frames_to_udp} frames; rejects {rejects}")


class SerialBridge(asyncio.DatagramProtocol):
    """The relay between one pty master and one UDP socket. Create with :meth:`open`."""

    def __init__(self, remote: Address) -> None:
        self.remote = remote
        self.stats = BridgeStats()
        self.parser = StreamParser()
        self.master_fd = -1
        self.slave_fd = -1
        self.slave_path = ""
        self._transport: asyncio.DatagramTransport | None = None
        self._writer: FdWriter | None = None
        self.local_address: Address | None = None

    @classmethod
    async def open(cls, remote: Address, bind: Address) -> SerialBridge:
        bridge = cls(remote)
        master, slave = os.openpty()
        # raw on the line discipline before anyone opens the slave: an echo would loop the
        # stub's frames straight back to it
        tty.setraw(slave)
        os.set_blocking(master, False)
        bridge.master_fd, bridge.slave_fd = master, slave
        bridge.slave_path = os.ttyname(slave)
        loop = asyncio.get_running_loop()
        try:
            await loop.create_datagram_endpoint(lambda: bridge, local_addr=bind)
        except OSError:
            bridge.close()
            raise
        bridge._writer = FdWriter(master, max_bytes=PTY_BUFFER_BYTES)
        loop.add_reader(master, bridge._on_pty_readable)
        return bridge

    # UDP -> pty
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = cast(asyncio.DatagramTransport, transport)
        sockname = self._transport.get_extra_info("sockname")
        self.local_address = (str(sockname[0]), int(sockname[1]))

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        self.stats.datagrams_from_udp += 1
        if self._writer is not None and self._writer.write(data):
            self.stats.bytes_to_pty += len(data)
        else:
            self.stats.dropped_to_pty += 1

    def error_received(self, exc: Exception) -> None:
        self.stats.rejects["udp_error"] += 1  # ICMP unreachable while the stub is not up

    # pty -> UDP
    def _on_pty_readable(self) -> None:
        try:
            data = os.read(self.master_fd, READ_CHUNK_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # EIO would mean no slave open; the bridge holds one, so rare
            self.stats.rejects["pty_read_error"] += 1
            return
        self.stats.bytes_from_pty += len(data)
        decoded = self.parser.feed(data)
        for reason in decoded.rejects:
            self.stats.rejects[reason] += 1
        transport = self._transport
        if transport is None or transport.is_closing():
            return
        for msg in decoded.messages:
            transport.sendto(bytes(msg.get_msgbuf()), self.remote)
            self.stats.frames_to_udp += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self.master_fd >= 0:
            with contextlib.suppress(ValueError, OSError):
                asyncio.get_running_loop().remove_reader(self.master_fd)
        if self._transport is not None:
            self._transport.close()
        for fd in (self.master_fd, self.slave_fd):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master_fd = self.slave_fd = -1


async def _main(remote: Address, bind: Address) -> int:
    try:
        bridge = await SerialBridge.open(remote, bind)
    except OSError as exc:
        print(f"serial_bridge: cannot bind {bind[0]}:{bind[1]}: {exc.strerror or exc}",
              file=sys.stderr)
        return ExitCode.LINK
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    if bridge.local_address is not None:
        host, port = bridge.local_address
        print(f"serial_bridge: {bridge.slave_path} <-> udp {host}:{port} -> "
              f"{remote[0]}:{remote[1]}", file=sys.stderr, flush=True)
    print(f"READY {bridge.slave_path}", flush=True)
    try:
        await stop.wait()
    finally:
        bridge.close()
        print(bridge.stats.line(), file=sys.stderr, flush=True)
    return ExitCode.OK


def _address(text: str) -> Address:
    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.serial_bridge",
                                     description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--udp-remote", type=_address, required=True, metavar="HOST:PORT",
                        help="where frames from the pty go (the stub's --api-bind)")
    parser.add_argument("--udp-bind", type=_address, default=(LOOPBACK, API_REMOTE_BASE),
                        metavar="HOST:PORT",
                        help="where datagrams for the pty arrive (the stub's --api-remote; "
                             f"default {LOOPBACK}:{API_REMOTE_BASE}, instance 0's)")
    args = parser.parse_args(argv)
    try:
        return asyncio.run(_main(args.udp_remote, args.udp_bind))
    except KeyboardInterrupt:
        return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
