"""A tiny lockstep participant for tests/test_lockstep.py: ``echo PORT`` answers every datagram
on PORT with its arrival time; ``talk PORT N PERIOD_S`` sends N datagrams (their send times) to
PORT, one every PERIOD_S virtual seconds, and prints each answer as
``sent=<t> arrived=<t> answered=<t>``; ``due`` schedules timers a rounding error ahead of "now",
alone and behind other work, and prints ``scheduled=<t> ran=<t>`` for each; ``hang`` joins and
then never returns to its loop."""

from __future__ import annotations

import asyncio
import sys
import time

from companion import lockstep


class Echo(asyncio.DatagramProtocol):
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        now = asyncio.get_running_loop().time()
        self.transport.sendto(data + f" {now!r}".encode(), addr)  # type: ignore[attr-defined]


class Talk(asyncio.DatagramProtocol):
    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        sent, arrived = data.decode().split()
        now = asyncio.get_running_loop().time()
        print(f"sent={sent} arrived={arrived} answered={now!r}", flush=True)


async def echo(port: int) -> None:
    loop = asyncio.get_running_loop()
    await loop.create_datagram_endpoint(Echo, local_addr=("127.0.0.1", port))
    print("READY", flush=True)
    await asyncio.Event().wait()


async def talk(port: int, n: int, period_s: float) -> None:
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(Talk, local_addr=("127.0.0.1", 0))
    print("READY", flush=True)
    # (not in the step both join in: a datagram sent before the echo has bound is lost, as
    # on any network, and that step is not counted)
    await asyncio.sleep(period_s)
    for _ in range(n):
        transport.sendto(repr(loop.time()).encode(), ("127.0.0.1", port))
        await asyncio.sleep(period_s)
    await asyncio.sleep(period_s)
    print("DONE", flush=True)


async def due() -> None:
    loop = asyncio.get_running_loop()
    print("READY", flush=True)
    await asyncio.sleep(0.05)
    for busy in (False, True, False, True):
        now = loop.time()
        ran = loop.create_future()
        if busy:  # (other work in the loop's pass: asyncio runs a due timer without waiting)
            loop.call_soon(lambda: None)
        loop.call_at(now + 2e-11, lambda f=ran: f.set_result(loop.time()))
        print(f"scheduled={now!r} ran={await ran!r}", flush=True)
        await asyncio.sleep(0.013)


async def hang() -> None:
    print("READY", flush=True)
    await asyncio.sleep(0.5)
    time.sleep(3600)  # blocks the loop: the step never ends


if __name__ == "__main__":
    mode = sys.argv[1]
    lockstep.join_from_env()
    if mode == "echo":
        lockstep.run(echo(int(sys.argv[2])))
    elif mode == "talk":
        lockstep.run(talk(int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])))
    elif mode == "due":
        lockstep.run(due())
    else:
        lockstep.run(hang())
