"""Free loopback ports for tests: sim.fleet.ports (shared with the fault matrix)."""

from sim.fleet.ports import free_port_bases, free_udp_port, free_udp_ports
from sim.net import LOOPBACK

__all__ = ["LOOPBACK", "free_port_bases", "free_udp_port", "free_udp_ports"]
