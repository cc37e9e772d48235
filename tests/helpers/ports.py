"""Free loopback ports for tests: sim.ports (shared with the fault matrix)."""

from sim.ports import LOOPBACK, free_port_bases, free_udp_port, free_udp_ports

__all__ = ["LOOPBACK", "free_port_bases", "free_udp_port", "free_udp_ports"]
