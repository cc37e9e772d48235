"""Free loopback ports (the OS picks them), so that runs (tests, the fault matrix) can overlap."""

from __future__ import annotations

import os
import random
import socket
import time
from pathlib import Path

from sim.net import LOOPBACK


def free_udp_ports(count: int) -> list[int]:
    """``count`` distinct UDP ports free at the time of the call (bound together, then
    released), from ``planned_range`` (never the kernel's ephemeral ports, which another
    process's client socket could take before the port is bound again)."""
    rng = random.Random(os.getpid() ^ time.time_ns())
    low, high = planned_range()
    socks: list[socket.socket] = []
    try:
        while len(socks) < count:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind((LOOPBACK, rng.randrange(low, high)))
            except OSError:
                s.close()
                continue
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_udp_port() -> int:
    return free_udp_ports(1)[0]


PLANNED_PORTS_FROM = 20000


def _ephemeral_low() -> int:
    """The first port the kernel hands out for port 0 (a planned port must not be one: another
    process's socket could take it between the probe and the bind)."""
    try:
        text = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text(encoding="ascii")
        low = int(text.split()[0])
    except (OSError, ValueError, IndexError):
        return 32768
    return low if low > PLANNED_PORTS_FROM + 2000 else 60000


def planned_range() -> tuple[int, int]:
    """Where planned port ranges come from: below the kernel's ephemeral ports, and with
    parallel test workers (pytest-xdist's PYTEST_XDIST_WORKER=gwN of PYTEST_XDIST_WORKER_COUNT)
    a slice per worker, so that two runs never probe the same ports."""
    low, high = PLANNED_PORTS_FROM, _ephemeral_low()
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    try:
        index, workers = int(worker.removeprefix("gw")), int(
            os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    except ValueError:
        return low, high
    if workers > 1 and 0 <= index < workers:
        width = (high - low) // workers
        return low + index * width, low + (index + 1) * width
    return low, high


def free_port_bases(count: int, bases: int = 4) -> list[int]:
    """``bases`` starting ports, each followed by ``count`` free UDP ports (random probing):
    for port schemes like PX4 SITL's (base + instance)."""
    rng = random.Random(os.getpid() ^ time.time_ns())
    low, high = planned_range()
    # Bases 100 apart for PX4-sized fleets; a larger fleet's ranges would overlap (at 100
    # vehicles and more every try failed): the next multiple of 100 above count.
    stride = 100 * (1 + count // 100)
    span = stride * (bases - 1) + count + 10
    if span >= high - low:
        raise RuntimeError(f"no free port range: {bases} ranges of {count} ports do not fit "
                           f"in {low}..{high}")
    for _ in range(200):
        base = rng.randrange(low, high - span, 10)
        starts = [base + stride * k for k in range(bases)]
        socks: list[socket.socket] = []
        try:
            for s in starts:
                for port in range(s, s + count):
                    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    socks.append(sock)
                    sock.bind((LOOPBACK, port))
            return starts
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
    raise RuntimeError("no free port range")
