"""Free loopback ports (the OS picks them), so that runs (tests, the fault matrix) can overlap."""

from __future__ import annotations

import os
import random
import socket
import time

LOOPBACK = "127.0.0.1"


def free_udp_ports(count: int) -> list[int]:
    """``count`` distinct UDP ports free at the time of the call (bound together, then released)."""
    socks: list[socket.socket] = []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((LOOPBACK, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_udp_port() -> int:
    return free_udp_ports(1)[0]


def free_port_bases(count: int, bases: int = 4) -> list[int]:
    """``bases`` starting ports, each followed by ``count`` free UDP ports (random probing):
    for port schemes like PX4 SITL's (base + instance)."""
    rng = random.Random(os.getpid() ^ time.time_ns())
    for _ in range(200):
        base = rng.randrange(20000, 60000, 10)
        starts = [base + 100 * k for k in range(bases)]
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
