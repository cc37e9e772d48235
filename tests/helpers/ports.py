"""Free loopback ports for tests (the OS picks them; runs can overlap)."""

from __future__ import annotations

import socket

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
